"""Campaigns: parameter sweeps and Monte Carlo over an experiment, on Dask distributed.

:mod:`dacdr.campaigns.spec` reads a campaign file and expands it into runs (points, seeds, ids),
:mod:`dacdr.campaigns.execute` runs them (at least once, losing nothing, resumable),
:mod:`dacdr.campaigns.results` keeps the tables, :mod:`dacdr.campaigns.report` writes the report.
"""
