"""Imported first by the fork server that the workers of a campaign's own cluster are forked from
(:func:`dacdr.campaigns.execute._start_method`): Ctrl-C at the terminal reaches that server too,
and is left to the campaign's driver, which closes the cluster, so the server ignores it (also
while it imports the rest of what it preloads), and so do the workers forked from it.  Imported
nowhere else."""

import signal

signal.signal(signal.SIGINT, signal.SIG_IGN)
