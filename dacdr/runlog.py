"""The run log: ``run.mcap`` written through Foxglove's SDK, read back by :func:`load_run`.

One writer, the SDK's (``foxglove.open_mcap``), for every channel, each bound to the run's
own ``foxglove.Context`` (so that runs side by side in one process never mix):

* the Foxglove channels of :mod:`dacdr.foxglove` (``/tf``, ``/scene``, ``/log``), the SDK's typed
  channels and messages: conforming to Foxglove's schemas by construction (protobuf);
* each logged quantity of :data:`TOPICS` on a JSON channel, one message per log sample:
  ``{"t": sim time s, "<name>": nested lists, agent-major in ascending id}``, so that Foxglove's
  plot panel can chart ``/followers/error_norm.error_norm[2]`` and any MCAP tool reads it.
  Encoded by orjson: floats in their shortest round-trip form, so they read back bit for bit;
  NaN (and +-inf) become JSON null.

``log_time`` = sim time in ns.  The resolved configuration (TOML), the design (JSON), the agent
layout and the package versions are MCAP metadata records; the experiment file and the MJCF
are attachments.  Chunks are zstd-compressed at :data:`ZSTD_LEVEL` (the SDK's
``compression_level``).  The same context can feed a live view: :mod:`dacdr.live` serves it over
Foxglove's WebSocket protocol while the run writes.

Crash safety: the writer streams samples as the run makes them and flushes a complete
chunk at least every ``flush_sim_s`` of sim time and every ``flush_wall_s`` of wall time,
so a killed run leaves a file readable up to its last flush; :func:`load_run` streams
such a torn file to its last valid chunk and warns how much it recovered.  It reads the logs
of the writer before this one (mcap's, all JSON) as well.
"""

from __future__ import annotations

import json
import logging
import mmap
import re
import struct
import threading
import time
from contextlib import contextmanager
import tomllib
import warnings
import zlib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import orjson

from dacdr.assets import shown, shown_class
from dacdr.errors import RunError
from dacdr.files import not_written
from dacdr.readers import is_integer

__all__ = ["TOPICS", "RunWriter", "Run", "AgentSeries", "load_run", "read_layout", "run_metadata", "TornLogWarning",
           "ZSTD_LEVEL"]

#: topic -> (field name, who: "agents" or "followers")
TOPICS = {
    "/agents/x": ("x", "agents"),
    "/agents/u": ("u", "agents"),
    "/agents/quat": ("quat", "agents"),
    "/agents/omega": ("omega", "agents"),
    "/agents/thrust": ("thrust", "agents"),
    "/agents/thrust_command": ("thrust_command", "agents"),
    "/followers/xi": ("xi", "followers"),
    "/followers/xi_measured": ("xi_measured", "followers"),
    "/followers/error_norm": ("error_norm", "followers"),
    "/followers/theta": ("theta", "followers"),
    "/followers/d": ("d", "followers"),
    "/followers/dhat": ("dhat", "followers"),
    "/followers/alpha": ("alpha", "followers"),
    "/followers/b": ("b", "followers"),
}
CORE = ("x", "u", "xi", "theta", "d", "dhat", "alpha", "b")
#: field name -> who it is logged for ("agents" or "followers"); a protocol's other states and
#: outputs (``/followers/NAME``) are the followers'
WHO = {name: who for name, who in TOPICS.values()}
#: of CORE, the paper's protocols' quantities: NaN in a run whose protocol has none of that name
PROTOCOL_CORE = ("theta", "dhat", "alpha", "b")
_UNITS = {"x": "m, m/s (Hill frame)", "u": "m/s^2 (commanded force per mass)", "quat": "w, x, y, z",
          "omega": "rad/s (body)", "thrust": "N per thruster (applied, after saturation; period average)",
          "thrust_command": "N per thruster (the allocation's command)", "xi": "m, m/s (exact, over the run's graph)",
          "xi_measured": "m, m/s (what the controllers measured: [sensing] errors and delay, the graph of the period)",
          "error_norm": "||xi_i||", "theta": "m, m/s", "d": "m/s^2", "dhat": "m/s^2", "alpha": "-", "b": "-"}


_F8 = np.dtype(np.float64)


class TornLogWarning(UserWarning):
    """A run log ended before its footer (killed run): only a prefix was recovered."""


@lru_cache(maxsize=None)
def _schema(fieldname: str, ndim: int, unit: str = "") -> bytes:
    item = {"type": "number"}
    for _ in range(ndim):
        item = {"type": "array", "items": item}
    return json.dumps({
        "type": "object",
        "title": f"dacdr.{fieldname}",
        "properties": {"t": {"type": "number", "description": "sim time, s"},
                       fieldname: dict(item, description=unit or _UNITS.get(fieldname, ""))},
    }).encode()


def _ns(t: float) -> int:
    """Sim time (s) as an MCAP log time (ns)."""
    return int(round(float(t) * 1e9))


#: zstd level of the log's chunks, compressed on the writing thread (``compression_threads=0``).
#: Measured with the SDK's writer on these logs (writes alone, 1000 followers): level 1 takes
#: 10.2 ms a sample against 17.6 ms at level 3, for 8.6 against 8.8 MB; zstd's worker threads
#: (the SDK's default) 11.2 ms; lz4 9.3 ms but 15.6 MB (``benchmarks/bench_logging.py``).
ZSTD_LEVEL = 1


class _SinkErrors(logging.Filter):
    """The SDK's MCAP sink does not raise when a message cannot be written (the disk full, a file
    size limit): it logs a warning on ``foxglove.log_sink_set`` for that message and every one
    after it.  This filter takes those warnings off the logger (one line of ours instead of one
    per message) and tells every open :class:`RunWriter`, which raises at the end of its sample.
    A process writes one log at a time (a warning does not say whose file it is)."""

    LOGGER = "foxglove.log_sink_set"

    def __init__(self):
        super().__init__()
        self.writers: set = set()

    def filter(self, record) -> bool:
        msg = record.getMessage()
        if "McapError" not in msg:
            return True
        m = re.search(r'message: "([^"]+)"', msg)
        for w in self.writers:
            if w.sink_error is None or (m and w.sink_error.startswith("McapError")):
                w.sink_error = m.group(1) if m else msg
        return False

    def add(self, writer) -> None:
        if not self.writers:
            logging.getLogger(self.LOGGER).addFilter(self)
        self.writers.add(writer)

    def remove(self, writer) -> None:
        self.writers.discard(writer)
        if not self.writers:
            logging.getLogger(self.LOGGER).removeFilter(self)


_SINK_ERRORS = _SinkErrors()

#: this thread's SDK context and its JSON channels, for the logs written without a live view
_PER_THREAD = threading.local()


def _thread_context(foxglove) -> tuple:
    """(the SDK context, {(topic, schema name, schema): channel}) the logs of this thread share.

    The SDK's Python ``Channel`` keeps every channel it made, closed or not, for the life of the
    process, with its context: a context and JSON channels of their own for each run grew a
    campaign's worker by some 20 kB a run (``benchmarks/bench_campaign.py --memory-only``).  The
    logs of one thread are written one after the other, so they share one context and reuse a
    channel of the same topic and schema; an MCAP file holds only the channels logged to while it
    is open, so a log holds its own run's channels alone (``tests/test_foxglove.py``).  A thread
    of its own per concurrent log (a Dask worker's threads) keeps them apart; a second log opened
    in a thread while its first is open gets a context of its own (``None`` for the channels: its
    own, closed with it).  :meth:`RunWriter.close` gives the shared one back."""
    state = getattr(_PER_THREAD, "state", None)
    if state is None:
        state = _PER_THREAD.state = (foxglove.Context(), {})
    if getattr(_PER_THREAD, "busy", False):
        return foxglove.Context(), None
    _PER_THREAD.busy = True
    return state


class RunWriter:
    """Writes ``run.mcap`` as the run goes.

    Parameters
    ----------
    path : path-like
    config_toml : str
        The resolved experiment file.
    design : dict
        As printed by ``dacdr design --json``.
    layout : dict
        ``agents``, ``leaders``, ``followers`` id lists and ``edges``.
    metadata : dict, optional
        More ``dacdr.run`` metadata (plant, versions, git revision).
    attachments : dict, optional
        name -> (media type, bytes).
    flush_sim_s, flush_wall_s : float
        Flush a complete chunk at least this often in sim time and in wall time (s).
    scene_every_s : float
        Period of the ``/scene`` updates (s of sim time).
    graphs : list of (float, list), optional
        A switching schedule: (start time s, edges [receiver, sender]) of each graph in time
        order; ``/scene`` draws the edges active at each time (default: ``layout["edges"]``).
    events : list of (float, str, str), optional
        (time s, level, message) of what happens at known times (switches, outages, faults),
        written to ``/log`` as the samples pass them.
    context : foxglove.Context, optional
        The SDK context the channels are made in (a live view's server may be serving it);
        a new one by default.
    arrow_scale : float
        Length of the thrust arrows on ``/scene``, m per m/s^2.
    """

    def __init__(self, path, *, config_toml: str, design: dict, layout: dict, metadata: dict | None = None,
                 attachments: dict | None = None, flush_sim_s: float = 1.0, flush_wall_s: float = 1.0,
                 scene_every_s: float = 0.1, graphs=None, events=(), context=None, arrow_scale: float = 0.1):
        import foxglove
        from foxglove.channels import FrameTransformsChannel, LogChannel, SceneUpdateChannel
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        from dacdr import foxglove as fox

        self._foxglove = foxglove
        self.path = Path(path)
        # a live view's context (its clients see this run's channels come and go), or this thread's
        self._ctx, self._shared = (context, None) if context is not None else _thread_context(foxglove)
        self._closed = False
        self.sink_error = None             # what the SDK's sink could not write (_SinkErrors)
        _SINK_ERRORS.add(self)
        try:
            with self._storage():
                self._mcap = foxglove.open_mcap(path, allow_overwrite=True, context=self._ctx,
                                                writer_options=MCAPWriteOptions(compression=MCAPCompression.Zstd,
                                                                                compression_level=ZSTD_LEVEL,
                                                                                compression_threads=0, profile=""))
        except BaseException:
            if self._shared is not None:                 # the thread's context is free again
                _PER_THREAD.busy = False
            raise
        self._channels: dict = {}           # topic -> the SDK's JSON channel
        self._tf_channel = FrameTransformsChannel("/tf", context=self._ctx)
        self._scene_channel = SceneUpdateChannel("/scene", context=self._ctx)
        self._log_channel = LogChannel("/log", context=self._ctx)
        try:
            with self._storage():
                self._mcap.write_metadata("dacdr.config", {"toml": config_toml})
                self._mcap.write_metadata("dacdr.design", {"json": json.dumps(design)})
                self._mcap.write_metadata("dacdr.layout", {k: json.dumps(v) for k, v in layout.items()})
                self._mcap.write_metadata("dacdr.run", {k: str(v) for k, v in (metadata or {}).items()})
                for name, (media, data) in (attachments or {}).items():
                    self._mcap.attach(log_time=0, create_time=time.time_ns(), name=name, media_type=media, data=data)
                self._mcap.flush()
        except BaseException:
            try:                            # the channels leave a live view; the first error is the one to tell
                self.close()
            except RunError:
                pass
            raise
        self.layout = layout
        self._tf = fox.FrameTransformsBuilder(layout["agents"], layout.get("positions"))
        builders: dict = {}                 # one per distinct graph (a schedule may alternate a few)
        self._scenes = []
        for t0, edges in graphs or [(0.0, layout["edges"])]:
            key = tuple(map(tuple, edges))
            if key not in builders:
                builders[key] = fox.SceneBuilder(layout["agents"], layout["leaders"], edges, arrow_scale=arrow_scale,
                                                 positions=layout.get("positions"))
            self._scenes.append((float(t0), builders[key]))
        self._log_message = fox.log_message
        self._graph = 0                     # the graph of the last /scene
        self._events = sorted(events, key=lambda ev: ev[0])
        self._series_plan, self._series_keys = [], -1
        self.flush_sim_s, self.flush_wall_s = flush_sim_s, flush_wall_s
        self._last_flush_t, self._last_flush_wall = 0.0, time.monotonic()
        self._scene_every, self._next_scene = scene_every_s, 0.0
        self.samples = 0
        self.flushed_until = None       # sim time of the last sample made durable

    @property
    def context(self):
        """The SDK context of the run's channels."""
        return self._ctx

    @contextmanager
    def _storage(self):
        """The SDK's failure to write the file (it says ``I/O error`` and not why) as a
        :class:`~dacdr.errors.StorageError` that says why (:func:`dacdr.files.not_written`)."""
        try:
            yield
        except OSError as exc:
            raise not_written(exc, self.path, "the log") from None
        except RuntimeError as exc:
            if isinstance(exc, RunError) or "MCAP error" not in str(exc):
                raise
            raise not_written(self._sink_oserror(), self.path, "the log") from None
        if self.sink_error is not None:
            raise not_written(self._sink_oserror(), self.path, "the log")

    def _sink_oserror(self):
        """The sink's failure as an OSError where its warning said why (None where not)."""
        e = self.sink_error
        return OSError(0, e) if e is not None and not e.startswith("McapError") else None

    def _json_channel(self, topic: str, name: str, ndim: int):
        ch = self._channels.get(topic)
        if ch is None:
            fg = self._foxglove
            unit = self.layout.get("units", {}).get(name) or _UNITS.get(name, "")
            key = (topic, f"dacdr.{name}", _schema(name, ndim, unit))
            ch = self._shared.get(key) if self._shared is not None else None
            if ch is None:
                ch = fg.Channel(topic, message_encoding="json", context=self._ctx,
                                schema=fg.Schema(name=key[1], encoding="jsonschema", data=key[2]))
                if self._shared is not None:
                    self._shared[key] = ch
            self._channels[topic] = ch
        return ch

    def _series(self, sample: dict) -> list:
        """(field name, its JSON channel's ``log``) of every quantity of :data:`TOPICS` in ``sample``
        and of every state and output of the protocol (``/followers/NAME``)."""
        plan = []
        known = set()
        for topic, (name, _) in TOPICS.items():
            a = sample.get(name)
            known.add(name)
            if a is not None:
                plan.append((name, self._json_channel(topic, name, np.ndim(a)).log))
        for name in list(self.layout.get("states", ())) + list(self.layout.get("outputs", ())):
            a = sample.get(name)
            if name not in known and a is not None:
                plan.append((name, self._json_channel(f"/followers/{name}", name, np.ndim(a)).log))
        return plan

    def _write_series(self, ns: int, t: float, sample: dict) -> None:
        """A sample's quantities of :data:`TOPICS`, each a message on its JSON channel."""
        if len(sample) != self._series_keys:            # the first sample (or a new set of quantities)
            self._series_plan, self._series_keys = self._series(sample), len(sample)
        dumps, numpy, f8 = orjson.dumps, orjson.OPT_SERIALIZE_NUMPY, _F8
        for name, log in self._series_plan:
            a = sample.get(name)
            if a is None:
                continue
            if type(a) is not np.ndarray or a.dtype != f8 or not a.flags.c_contiguous:
                a = np.ascontiguousarray(a, float)      # (orjson writes C-ordered float64 as is)
            log(dumps({"t": t, name: a}, option=numpy), log_time=ns)

    def write_sample(self, t: float, sample: dict) -> None:
        """One log sample: arrays of one time keyed by field name (x, u, xi, ...); ``quat`` and
        ``thrust_accel`` (net thrust per mass, Hill frame) when the plant has them."""
        with self._storage():
            self._write_sample(t, sample)

    def _write_sample(self, t: float, sample: dict) -> None:
        ns = _ns(t)
        self._write_series(ns, float(t), sample)
        x, quat = sample["x"], sample.get("quat")
        self._tf_channel.log(self._tf(t, x, quat), log_time=ns)
        graph = self._graph
        while graph + 1 < len(self._scenes) and self._scenes[graph + 1][0] <= t + 1e-12:
            graph += 1
        if t >= self._next_scene - 1e-12 or graph != self._graph:     # a switch is drawn when it happens
            accel = sample.get("thrust_accel")
            if accel is None:
                u = np.asarray(sample["u"]) if "u" in sample else None
                accel = u if u is not None and u.ndim == 2 and u.shape[1] == 3 else None
            self._scene_channel.log(self._scenes[graph][1](t, x, quat, accel), log_time=ns)
            self._next_scene = t + self._scene_every
            self._graph = graph
        while self._events and self._events[0][0] <= t + 1e-12:
            te, level, text = self._events.pop(0)
            self._log_channel.log(self._log_message(te, level, text), log_time=_ns(te))
        self.samples += 1
        now = time.monotonic()
        if t - self._last_flush_t >= self.flush_sim_s - 1e-12 or now - self._last_flush_wall >= self.flush_wall_s:
            self.flush(t)

    def write(self, t: np.ndarray, arrays: dict) -> None:
        """Many samples: ``t`` (T,) and arrays (T, ...) keyed by field name."""
        for k in range(len(t)):
            self.write_sample(float(t[k]), {name: a[k] for name, a in arrays.items()})

    def event(self, t: float, level: str, message: str) -> None:
        """An event on ``/log`` (foxglove.Log): convergence, saturation, warnings."""
        with self._storage():
            self._log_channel.log(self._log_message(t, level, message), log_time=_ns(t))

    def flush(self, t: float | None = None) -> None:
        """Close the current chunk and push it to the file."""
        with self._storage():
            self._mcap.flush()
        self._last_flush_wall = time.monotonic()
        if t is not None:
            self._last_flush_t = t
            self.flushed_until = t

    def _close_channels(self) -> None:
        """The run's channels closed (a live view's clients see them go); the JSON channels this
        thread's logs share stay open for the next log, and the shared context is given back."""
        own = self._channels.values() if self._shared is None else ()
        for ch in (*own, self._tf_channel, self._scene_channel, self._log_channel):
            ch.close()
        if self._shared is not None:
            _PER_THREAD.busy = False

    def close(self) -> None:
        """Finish the file (summary, footer) and close the run's channels (a live view's
        clients see them go)."""
        if self._closed:
            return
        self._closed = True
        if self.sink_error is not None:                 # the file is lost: its end is not written
            _SINK_ERRORS.remove(self)
            try:
                self._mcap.close()
            except RuntimeError:
                pass
            self._close_channels()
            return
        try:
            with self._storage():
                self._mcap.close()
        finally:
            _SINK_ERRORS.remove(self)
            self._close_channels()


@dataclass
class Run:
    """A run read back (:func:`load_run`): every logged series as an array with a leading time
    axis, and the run's configuration, design and summary.

    The agent axis: ``x``, ``u`` and the other series of every agent are indexed by
    :attr:`agents`, all agents in ascending id, leaders included (row ``k`` is agent
    ``run.agents[k]``); ``xi``, ``theta``, ``d``, ``dhat``, ``alpha``, ``b``, ``error_norm`` and
    every state and output of the protocol are the followers' alone, indexed by
    :attr:`followers` (ascending follower id).  ``run.agent(ID)`` picks one agent's rows of
    every series by its id (:meth:`agent`).

    With ``[dynamics] model = "hill"`` (the paper's, every shipped experiment) ``n = 6``,
    ``m = 3``, ``s = 2``, and a state (``x``, ``xi``, ``theta``) is position (m) then velocity
    (m/s) in the Hill frame of the chief: its axes are (minus along-track, radial outward, orbit
    normal), the paper's order of :func:`dacdr.models.hill` and MuJoCo's world axes.  With
    ``model = "matrices"`` the sizes and units are those of the file's A, B and E.

    Attributes
    ----------
    t : (T,) ndarray, s
        Sim time of each log sample (``experiment.log_rate`` apart).
    x : (T, n_agents, n) ndarray, m and m/s
        Every agent's state: ``x[:, k, :3]`` position, ``x[:, k, 3:]`` velocity of agent
        ``agents[k]``; on mujoco the bodies' (the plant's truth).
    u : (T, n_agents, m) ndarray, m/s^2
        The input the plant took, force per mass on the Hill axes; zero for a leader.
    xi : (T, n_followers, n) ndarray, m and m/s
        The consensus error ``xi_i = sum_j a_ij (x_i - x_j)`` over every in-neighbour j of
        follower i (leaders included) in the run's graph, exact (what the controllers measured
        is ``xi_measured``, in :attr:`extra`, logged with ``[sensing]``).
    theta : (T, n_followers, n) ndarray, m and m/s
        The observer state theta_i of (4) / (18); NaN where the protocol has none.
    d : (T, n_followers, s) ndarray, m/s^2
        The plant's disturbance d_i (exosystem ``d' = S_i d``; ``E d`` acts on the first two
        accelerations).
    dhat : (T, n_followers, s) ndarray, m/s^2
        The disturbance observer's estimate (7); NaN where the protocol has none.
    alpha, b : (T, n_followers) ndarray, dimensionless
        The adaptive coupling alpha_i (19) and its low-pass filtered b_i (21); NaN where the
        protocol has none.
    error_norm : (T, n_followers) ndarray
        ``||xi_i||`` (m and m/s together), in :attr:`extra` (``run.error_norm``).
    quat, omega, thrust, thrust_command : (T, n_agents, 4), (T, n_agents, 3), (T, n_agents, 12)
        On the mujoco plant, in :attr:`extra`: attitude (w, x, y, z, body to Hill frame),
        body angular rate (rad/s), thrust per thruster (N, applied after saturation, the period's
        average; ``thrust_command`` the allocation's command, with ``[thrusters]``).
    extra : dict
        The series beyond the fields above, each also an attribute (``run.z``): those of the
        plant and every other state and output of the protocol, (T, n_followers, ...), with
        the units of :attr:`layout` ``["units"]``.
    states, outputs : dict
        Every state (output) of the run's protocol by its name, (T, n_followers) or
        (T, n_followers, size).
    agents, leaders, followers : list of int
        Agent ids, ascending.
    config : dict
        The resolved experiment file.
    design : dict
        The keys of ``dacdr design --json`` (a containment's W in ``["containment"]["W"]``) but its
        ``protocol``, which :attr:`config` and :attr:`layout` hold.
    summary : dict or None
        ``summary.json`` when a run directory was given.
    path : Path
        What was read.
    torn : bool
        True when the log ended before its footer and only a prefix was recovered.
    metadata : dict
        The plant, the package versions and the git revision of the run.
    layout : dict
        The run's agents, leaders, followers, edges ([receiver, sender]), and its protocol's
        states, outputs and their units.

    Examples
    --------
    >>> run = load_run("runs/paper-case2-...")            # doctest: +SKIP
    >>> run.agent(3).x[-1, :3]                            # agent 3's final position, m  # doctest: +SKIP
    >>> run.agent(3).alpha                                # its alpha_i (a follower's)  # doctest: +SKIP
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    xi: np.ndarray
    theta: np.ndarray
    d: np.ndarray
    dhat: np.ndarray
    alpha: np.ndarray
    b: np.ndarray
    config: dict
    design: dict
    agents: list
    leaders: list
    followers: list
    summary: dict | None = None
    path: Path | None = None
    torn: bool = False
    metadata: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    #: the run's layout: agents, leaders, followers, edges, and the protocol's states and outputs
    layout: dict = field(default_factory=dict)

    def __getattr__(self, name):
        extra = self.__dict__.get("extra", {})
        if name in extra:
            return extra[name]
        if name.startswith("_") or "extra" not in self.__dict__:
            raise AttributeError(name)
        raise AttributeError(f"a run has no {name!r}: its series are {', '.join(['t', *self.series])}; run.name and "
                             "run.plant say what ran, run.summary and run.config hold its summary.json and its "
                             "resolved experiment file")

    @property
    def name(self) -> str | None:
        """The experiment's name (``experiment.name``), as the run's first printed line says it."""
        return self.config.get("experiment", {}).get("name")

    @property
    def plant(self) -> str | None:
        """The plant the run ran on (``experiment.plant``)."""
        return self.config.get("experiment", {}).get("plant") or self.metadata.get("plant")

    def __dir__(self):
        """The attributes, and every series of :attr:`extra` by its name (a protocol's own states
        and outputs, the plant's), as a shell's completion lists them."""
        return sorted({*super().__dir__(), *self.extra})

    def _protocol(self, key: str) -> dict:
        names = self.layout.get(key)
        if names is None:                     # a log written before the protocol's names were kept
            cand = ("theta", "alpha", "b") if key == "states" else ("dhat",)
            names = [k for k in cand if not np.all(np.isnan(getattr(self, k)))]
        return {n: (self.extra[n] if n in self.extra else getattr(self, n)) for n in names}

    @property
    def states(self) -> dict:
        """The protocol's states by name."""
        return self._protocol("states")

    @property
    def outputs(self) -> dict:
        """The protocol's outputs by name."""
        return self._protocol("outputs")

    @property
    def series(self) -> dict:
        """Every logged series by its name but ``t``: the fields x .. b, then :attr:`extra`."""
        return {**{k: getattr(self, k) for k in CORE}, **self.extra}

    def agent(self, agent_id) -> "AgentSeries":
        """One agent's rows of every series, by its id.

        Parameters
        ----------
        agent_id : int
            An id of :attr:`agents` (a leader's or a follower's).

        Returns
        -------
        AgentSeries
            ``.x`` (T, n), ``.u`` (T, m) and the plant's other per-agent series for any agent;
            for a follower also ``.xi`` (T, n), ``.theta``, ``.d``, ``.dhat``, ``.alpha`` (T,),
            ``.b``, ``.error_norm`` and every state and output of the protocol.  ``.index`` is
            the agent's row of ``run.x`` (``run.agents.index(agent_id)``), ``.follower_index``
            its row of ``run.xi`` (None for a leader).  The arrays are views of the run's.

        Raises
        ------
        ValueError
            When the run has no agent of that id.
        """
        if not is_integer(agent_id):
            raise TypeError(f"agent_id should be an agent id (an integer): got {agent_id!r:.40}")
        aid = int(agent_id)
        if aid not in self.agents:
            raise ValueError(f"agent {aid} is not in this run: its agents are {_ids(self.agents)}")
        row = self.agents.index(aid)
        frow = self.followers.index(aid) if aid in self.followers else None
        rows = {}
        for name, a in self.series.items():
            if WHO.get(name, "followers") == "agents":
                rows[name] = a[:, row]
            elif frow is not None:
                rows[name] = a[:, frow]
        return AgentSeries(id=aid, leader=frow is None, index=row, follower_index=frow, t=self.t, series=rows)

    def _absent(self) -> set:
        """The paper's quantities the run's protocol has not (read back as NaN)."""
        if "states" not in self.layout:
            return set()
        return set(PROTOCOL_CORE) - set(self.layout["states"]) - set(self.layout.get("outputs", ()))

    def __repr__(self) -> str:
        e, p = self.config.get("experiment", {}), self.config.get("protocol", {})
        where = f"  ({shown(self.path)})" if self.path is not None else ""
        protocol = p.get("kind") or shown_class(p.get("class", "?"))
        lines = [f"Run {self.name or '?'!r}{where}",
                 f"  plant      {self.plant or '?'}; protocol {protocol}",
                 f"  agents     {len(self.agents)}: {len(self.leaders)} leader(s) {_ids(self.leaders)}; "
                 f"{len(self.followers)} follower(s) {_ids(self.followers)}"]
        T = len(self.t)
        span = f"t = {self.t[0]:g} .. {self.t[-1]:g} s" if T else "none"
        rate = f", {e['log_rate']:g} Hz" if isinstance(e.get("log_rate"), (int, float)) else ""
        lines.append(f"  samples    {T} ({span}{rate})" + ("; torn: a killed run's prefix" if self.torn else ""))
        if self.summary:
            s = self.summary
            ct, fe = s.get("convergence_time"), s.get("final_error")
            lines.append(f"  summary    converged={s.get('converged')}  convergence_time="
                         f"{'-' if ct is None else f'{ct:.3f} s'}  final_error={'-' if fe is None else f'{fe:.3e}'}"
                         + (f"  diverged: {s['diverged']}" if s.get("diverged") else ""))
        absent = self._absent()
        items = [f"t {self.t.shape}"] + [f"{k} {np.shape(a)}" + (" NaN" if k in absent else "")
                                        for k, a in self.series.items()]
        rows, line = [], ""
        for item in items:
            if line and len(line) + 2 + len(item) > 88:
                rows.append(line)
                line = item
            else:
                line = f"{line}  {item}" if line else item
        rows.append(line)
        if len(rows) > 8:
            rows = rows[:7] + [f"... and {sum(r.count(' (') for r in rows[7:])} more (run.series)"]
        lines += [f"  {'series' if k == 0 else '':10s} {r}" for k, r in enumerate(rows)]
        lines.append("  (agent axis: run.agents for x, u; run.followers for the others; run.agent(ID) picks one)")
        return "\n".join(lines)


@dataclass(frozen=True, repr=False)
class AgentSeries:
    """One agent's series of a run (:meth:`Run.agent`): each of the run's series at the agent's
    row, the time axis first, as attributes (``.x`` (T, n), ``.xi`` (T, n), ``.alpha`` (T,)).

    Attributes
    ----------
    id : int
    leader : bool
    index : int
        Its row of ``run.x``, ``run.u`` (in ``run.agents``).
    follower_index : int or None
        Its row of ``run.xi`` and the followers' other series (in ``run.followers``); None for
        a leader.
    t : (T,) ndarray, s
    series : dict
        name -> (T, ...) ndarray: a leader has the per-agent series (x, u; quat, omega, thrust
        on mujoco), a follower the followers' too.
    """

    id: int
    leader: bool
    index: int
    follower_index: int | None
    t: np.ndarray
    series: dict

    def __getattr__(self, name):
        series = self.__dict__.get("series", {})
        if name in series:
            return series[name]
        if name.startswith("_") or "series" not in self.__dict__:
            raise AttributeError(name)
        role = "a leader" if self.leader else "a follower"
        raise AttributeError(f"agent {self.id} ({role}) has no series {name!r}; it has {', '.join(series)}")

    def __dir__(self):
        """The attributes, and every series of the agent by its name."""
        return sorted({*super().__dir__(), *self.series})

    def __repr__(self) -> str:
        role = "leader" if self.leader else f"follower (row {self.follower_index} of run.xi)"
        shapes = "  ".join(f"{k} {np.shape(a)}" for k, a in self.series.items())
        return f"agent {self.id}: {role}, row {self.index} of run.x; {len(self.t)} samples; {shapes}"


def _ids(ids) -> str:
    """Agent ids for a message: all of a few, the range of many consecutive ones."""
    ids = [int(i) for i in ids]
    if len(ids) <= 8:
        return ", ".join(map(str, ids)) or "none"
    if ids == list(range(ids[0], ids[-1] + 1)):
        return f"{ids[0]}..{ids[-1]}"
    return ", ".join(map(str, ids[:3])) + ", ..., " + ", ".join(map(str, ids[-2:]))


_MAGIC = b"\x89MCAP0\r\n"
#: MCAP's opcodes of the records a run's log is read for (the others are stepped over)
_FOOTER, _CHANNEL, _MESSAGE, _CHUNK, _METADATA, _DATA_END = 0x02, 0x04, 0x05, 0x06, 0x0C, 0x0F
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_RECORD_LIMIT = 4 * 2 ** 30                     # the mcap package's StreamReader's limit of a record


class _Torn(Exception):
    """The log ends, or is damaged, inside a record."""


def _string(buf, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    if pos + 4 + n > len(buf):
        raise _Torn
    return str(buf[pos + 4:pos + 4 + n], "utf-8"), pos + 4 + n


def _string_map(buf, pos: int) -> dict:
    (size,) = _U32.unpack_from(buf, pos)
    pos, end, out = pos + 4, pos + 4 + size, {}
    while pos < end:
        k, pos = _string(buf, pos)
        out[k], pos = _string(buf, pos)
    return out


def _chunk_data(buf, body: int) -> bytes:
    """A Chunk record's records, decompressed, their CRC checked where the chunk has one."""
    size, crc = _U64.unpack_from(buf, body + 16)[0], _U32.unpack_from(buf, body + 24)[0]
    compression, pos = _string(buf, body + 28)
    (n,) = _U64.unpack_from(buf, pos)
    data = buf[pos + 8:pos + 8 + n]
    if compression == "zstd":
        import zstandard
        data = zstandard.decompress(data, size)
    elif compression == "lz4":
        import lz4.frame
        data = lz4.frame.decompress(data)
    elif compression:
        raise _Torn
    else:
        data = bytes(data)
    if crc and zlib.crc32(data) != crc:
        raise _Torn
    return data


def _read_records(fh):
    """Every record of the MCAP file ``fh``; returns (metadata, series, times, torn).

    The records are read here, with :mod:`struct` over the file's bytes (mapped, not read into
    memory), as the mcap package's ``StreamReader(validate_crcs=True)`` reads them (the magic at
    both ends, every chunk's and the data section's CRC; a log that ends or is damaged inside a
    record is torn, and what came before it is kept), less its Python object for every record:
    some 3x faster on a run's log, whose messages are most of its records
    (``tests/test_logging_video.py`` holds the two readers against each other on whole, torn and
    damaged logs)."""
    meta, series, times, names = {}, {}, {}, {}
    torn = True

    def records(buf, start: int, stop: int, top: bool) -> bool:
        """The records of buf[start:stop]; True once the footer is read."""
        nonlocal torn
        pos = start
        while pos < stop:
            if pos + 9 > stop:
                raise _Torn
            op, (length,) = buf[pos], _U64.unpack_from(buf, pos + 1)
            body, end = pos + 9, pos + 9 + length
            if length > _RECORD_LIMIT or end > stop:
                raise _Torn
            if op == _MESSAGE:
                name = names.get(_U16.unpack_from(buf, body)[0])
                if name is not None:
                    data = buf[body + 22:end]
                    try:
                        obj = orjson.loads(data)
                    except orjson.JSONDecodeError:          # logs written before orjson: Infinity
                        obj = json.loads(bytes(data))
                    series.setdefault(name, []).append(obj[name])
                    times.setdefault(name, []).append(obj["t"])
            elif op == _CHANNEL:
                topic, _ = _string(buf, body + 4)
                names[_U16.unpack_from(buf, body)[0]] = _series_name(topic)
            elif top and op == _CHUNK:
                data = _chunk_data(buf, body)
                records(data, 0, len(data), False)
            elif top and op == _METADATA:
                name, at = _string(buf, body)
                meta[name] = _string_map(buf, at)
            elif top and op == _DATA_END:
                (crc,) = _U32.unpack_from(buf, body)
                if crc and zlib.crc32(buf[:pos]) != crc:
                    raise _Torn
            elif top and op == _FOOTER:
                torn = False
                if buf[end:end + 8] != _MAGIC:
                    torn = True
                return True
            pos = end
        return False

    try:
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm, memoryview(mm) as buf:
            if buf[:8] == _MAGIC:
                records(buf, 8, len(buf), True)
    except Exception:  # a truncated or damaged record (an empty file too): keep everything before it
        torn = True
    return meta, series, times, torn


def _series_name(topic):
    """The quantity a topic holds: those of :data:`TOPICS`, and ``/followers/NAME`` (a state or
    output of the protocol); None for the others (``/tf``, ``/scene``, ``/log``)."""
    if topic in TOPICS:
        return TOPICS[topic][0]
    if isinstance(topic, str) and topic.startswith("/followers/") and topic.count("/") == 2:
        return topic.rsplit("/", 1)[1]
    return None


def _log_path(p: Path) -> Path:
    """The ``run.mcap`` of a run directory, or ``p`` itself; RunError where there is none."""
    mcap_path = p / "run.mcap" if p.is_dir() else p
    if not mcap_path.is_file():
        config = p / "config.resolved.toml"
        if p.is_dir() and (p / "summary.json").is_file() and config.is_file():   # a campaign's --keep summaries
            raise RunError(f"no run log at {shown(mcap_path)}: the run was kept as its summary only (a campaign's "
                           f"--keep summaries); dacdr run {shown(config)} runs it again with its log")
        raise RunError(f"no run log at {shown(mcap_path)}")
    return mcap_path


def read_layout(path) -> tuple[dict, str]:
    """The agent layout (``agents``, ``leaders``, ``followers``, ``edges``) and the experiment's
    name of a run directory or ``run.mcap``, from its first records (a torn log too)."""
    from mcap.records import Metadata
    from mcap.stream_reader import StreamReader

    mcap_path = _log_path(Path(path))
    meta = {}
    with open(mcap_path, "rb") as fh:
        try:
            for rec in StreamReader(fh).records:
                if isinstance(rec, Metadata):
                    meta[rec.name] = dict(rec.metadata)
                    if "dacdr.layout" in meta and "dacdr.config" in meta:
                        break
        except Exception:  # a truncated record: what came before it is all there is
            pass
    if "dacdr.layout" not in meta or "dacdr.config" not in meta:
        raise RunError(f"{shown(mcap_path)} is not a readable dacdr run (no dacdr.layout metadata)")
    name = tomllib.loads(meta["dacdr.config"]["toml"]).get("experiment", {}).get("name", "dacdr")
    return {k: json.loads(v) for k, v in meta["dacdr.layout"].items()}, name


def load_run(path) -> Run:
    """Read a run directory (or its ``run.mcap``) into numpy arrays.

    A log cut short by a killed run is streamed to its last valid chunk; a
    :class:`TornLogWarning` says how much was recovered.

    Raises
    ------
    RunError
        When there is no readable log at ``path``.
    """
    p = Path(path)
    mcap_path = _log_path(p)
    with open(mcap_path, "rb") as fh:
        meta, series, times, torn = _read_records(fh)
    if "dacdr.config" not in meta or "dacdr.layout" not in meta:
        raise RunError(f"{shown(mcap_path)} is not a readable dacdr run (no dacdr.config metadata)")
    if "x" not in series:
        raise RunError(f"{shown(mcap_path)} holds no samples (the run ended before its first flush)")
    # the common prefix of every quantity (a torn chunk can end between two topics of a sample)
    T = min(len(v) for v in series.values())
    arrays = {k: np.array(v[:T], dtype=float) for k, v in series.items()}
    t = np.array(times["x"][:T], dtype=float)
    if torn:
        warnings.warn(f"{shown(mcap_path)} ends before its footer (the run was killed): recovered {T} samples, "
                      f"t = 0 .. {t[-1]:.6g} s", TornLogWarning, stacklevel=2)
    layout = {k: json.loads(v) for k, v in meta["dacdr.layout"].items()}
    summary = None
    if p.is_dir() and (p / "summary.json").is_file():
        summary = json.loads((p / "summary.json").read_text())
    cfg = tomllib.loads(meta["dacdr.config"]["toml"])
    T_, N, n, s = len(t), arrays["xi"].shape[1], arrays["xi"].shape[2], arrays["d"].shape[2]
    shapes = {"theta": (T_, N, n), "dhat": (T_, N, s), "alpha": (T_, N), "b": (T_, N)}
    for k in PROTOCOL_CORE:                        # a protocol without them: NaN, as the paper's logged before
        if k not in arrays:
            arrays[k] = np.full(shapes[k], np.nan)
    return Run(t=t, **{k: arrays[k] for k in CORE}, config=cfg, design=json.loads(meta["dacdr.design"]["json"]),
               agents=layout["agents"], leaders=layout["leaders"], followers=layout["followers"], summary=summary,
               path=p, torn=torn, metadata=meta.get("dacdr.run", {}), layout=layout,
               extra={k: v for k, v in arrays.items() if k not in CORE})


def run_metadata(plant: str, source: str) -> dict:
    """Package versions and the git revision, for the log's metadata."""
    return {"plant": plant, "source": source, **_versions()}


@lru_cache(maxsize=1)
def _versions() -> dict:
    """The versions of the packages a run uses and the git revision of this source, read once a
    process, at its first run (a campaign's worker runs many)."""
    import importlib.metadata as md
    import subprocess

    meta = {}
    for pkg in ("dacdr", "numpy", "scipy", "cvxpy", "clarabel", "mcap", "mujoco", "dm-control", "matplotlib"):
        try:
            meta[f"version.{pkg}"] = md.version(pkg)
        except md.PackageNotFoundError:
            meta[f"version.{pkg}"] = "not installed"
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True,
                             text=True, timeout=5)
        meta["git_revision"] = rev.stdout.strip() if rev.returncode == 0 else "unknown (not a git checkout)"
    except (OSError, subprocess.SubprocessError):
        meta["git_revision"] = "unknown"
    return meta
