"""A live view of a running experiment: the run's channels served over Foxglove's WebSocket
protocol by the SDK's own server (``foxglove.start_server``), while the run writes its log.

The server shares the run's ``foxglove.Context`` with the log's writer, so a client sees the
same channels (``/tf``, ``/scene``, ``/log`` and the per-agent JSON series) with the same
messages, from the moment it subscribes.  With no client connected the server is only a
sink that nobody subscribed to.  It advertises the ``time`` capability and, while a client
holds a subscription, broadcasts the sim time at every log sample, so Foxglove's clock follows
the simulation.

In Foxglove: *Open connection* -> *Foxglove WebSocket* -> ``ws://localhost:8765``.
"""

from __future__ import annotations

import errno
import time

from dacdr.errors import ConfigError

__all__ = ["LiveView", "DEFAULT_PORT"]

DEFAULT_PORT = 8765


class _Subscriptions:
    """The SDK server's listener: how many subscriptions its clients hold now."""

    def __init__(self):
        self.count = 0

    def on_subscribe(self, client, channel) -> None:
        self.count += 1

    def on_unsubscribe(self, client, channel) -> None:     # also on a disconnect, per subscription
        self.count = max(self.count - 1, 0)


class LiveView:
    """The SDK's WebSocket server for one run.

    Parameters
    ----------
    host : str
        Interface to listen on (``127.0.0.1``: this machine only; ``0.0.0.0``: every interface).
    port : int
        TCP port; 0 picks a free one (:attr:`port` says which).
    realtime : float, optional
        Pace simulated time to ``realtime`` times the wall clock (1: real time); None: as fast
        as the run goes.

    Raises
    ------
    ConfigError
        When the port cannot be listened on (in use, or not allowed), or ``realtime`` is not
        a positive number; before anything of the run is made.
    """

    def __init__(self, *, host: str = "127.0.0.1", port: int = DEFAULT_PORT, realtime: float | None = None,
                 name: str = "dacdr"):
        import foxglove
        from foxglove.websocket import Capability

        if realtime is not None and not (realtime > 0 and realtime != float("inf")):
            raise ConfigError(f"--realtime should be a positive number (times the wall clock): got {realtime!r}")
        if not (0 <= int(port) <= 65535):
            raise ConfigError(f"--port should be a TCP port, 0 to 65535: got {port!r}")
        _can_listen(host, int(port))
        self.context = foxglove.Context()
        self.realtime = realtime
        self._subscriptions = _Subscriptions()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=int(port), context=self.context,
                                                 capabilities=[Capability.Time], server_listener=self._subscriptions)
        except RuntimeError as exc:
            why = str(exc).split(": ", 1)[-1]
            raise ConfigError(f"--live cannot listen on {host}:{port}: {why}; choose another --port") from None
        self.host, self.port = host, self._server.port
        self._t0_wall = None

    @property
    def url(self) -> str:
        return f"ws://{'localhost' if self.host in ('127.0.0.1', '0.0.0.0', '::') else self.host}:{self.port}"

    def pace(self, t: float) -> None:
        """At each log sample (sim time ``t``, s): tell the clients the time and, with
        ``realtime``, wait until the wall clock has caught up with it."""
        now = time.monotonic()
        if self._t0_wall is None:
            self._t0_wall = now - (t / self.realtime if self.realtime else 0.0)
        if self.realtime:
            ahead = self._t0_wall + t / self.realtime - now
            if ahead > 0:
                time.sleep(ahead)
        if self._subscriptions.count:           # the time only matters to a client taking data
            self._server.broadcast_time(int(round(t * 1e9)))

    def close(self) -> None:
        """Stop the server (clients are disconnected); harmless twice."""
        server, self._server = self._server, None
        if server is not None:
            server.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _can_listen(host: str, port: int) -> None:
    """ConfigError saying why, unless a server can listen on ``host:port`` (port 0: any is free).
    The SDK's server says only "Timed out" of a port in use, after seconds of retrying."""
    import socket
    if port == 0:
        return
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        family, _, _, _, address = infos[0]
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)      # as a server's socket is
            s.bind(address)
    except OSError as exc:
        why, other = exc.strerror or str(exc), "--host (an address of this machine)"
        if exc.errno == errno.EADDRINUSE:
            why, other = "the port is in use (another server listens on it)", "--port"
        raise ConfigError(f"--live cannot listen on {host}:{port}: {why}; choose another {other}") from None
