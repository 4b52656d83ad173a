"""The run log: ``run.mcap`` written with the mcap writer, read back by :func:`load_run`.

Each logged quantity has its own channel with a JSON schema, one message per log
sample, ``log_time`` = sim time in ns.  Arrays are nested lists, agent-major in
ascending id, so that Foxglove's plot panel can chart ``/followers/error_norm.error_norm[2]``.
Beside them, the Foxglove channels of :mod:`dacdr.foxglove` (``/tf``, ``/scene``, ``/log``).
The resolved configuration (TOML), the design (JSON), the agent layout and the package
versions are MCAP metadata records; the experiment file and the MJCF are attachments.
Messages are encoded with orjson (arrays straight from numpy): floats in their shortest
round-trip form, so they read back bit for bit; NaN (and +-inf) become JSON null.  Chunks
are zstd-compressed at level 1 (:class:`_ZstdLevel1`).

Crash safety: the writer streams samples as the run makes them and flushes a complete
chunk at least every ``flush_sim_s`` of sim time and every ``flush_wall_s`` of wall time,
so a killed run leaves a file readable up to its last flush; :func:`load_run` streams
such a torn file to its last valid chunk and warns how much it recovered.
"""

from __future__ import annotations

import json
import struct
import threading
import time
import tomllib
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import orjson

from dacdr.errors import RunError
from dacdr import foxglove

__all__ = ["TOPICS", "RunWriter", "Run", "load_run", "TornLogWarning"]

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
_UNITS = {"x": "m, m/s (Hill frame)", "u": "m/s^2 (commanded force per mass)", "quat": "w, x, y, z",
          "omega": "rad/s (body)", "thrust": "N per thruster (applied, after saturation; period average)",
          "thrust_command": "N per thruster (the allocation's command)", "xi": "m, m/s (exact, over the run's graph)",
          "xi_measured": "m, m/s (what the controllers measured: [sensing] errors and delay, the graph of the period)",
          "error_norm": "||xi_i||", "theta": "m, m/s", "d": "m/s^2", "dhat": "m/s^2", "alpha": "-", "b": "-"}


class TornLogWarning(UserWarning):
    """A run log ended before its footer (killed run): only a prefix was recovered."""


@lru_cache(maxsize=None)
def _schema(fieldname: str, ndim: int) -> bytes:
    item = {"type": "number"}
    for _ in range(ndim):
        item = {"type": "array", "items": item}
    return json.dumps({
        "type": "object",
        "title": fieldname,
        "properties": {"t": {"type": "number", "description": "sim time, s"},
                       fieldname: dict(item, description=_UNITS.get(fieldname, ""))},
    }).encode()


def _ns(t: float) -> int:
    """Sim time (s) as an MCAP log time (ns)."""
    return int(round(float(t) * 1e9))


#: zstd level of the log's chunks (mcap's writer would use zstandard's default, 3)
ZSTD_LEVEL = 1
_zstd_lock = threading.RLock()


class _ZstdAtLevel:
    """Stands for the ``zstandard`` module in ``mcap.writer`` (which calls
    ``zstandard.compress(chunk_data)``), compressing at :data:`ZSTD_LEVEL`; the rest is the module's."""

    def __init__(self, module):
        self._module = module

    def compress(self, data):
        return self._module.compress(data, ZSTD_LEVEL)

    def __getattr__(self, name):
        return getattr(self._module, name)


class _ZstdLevel1:
    """While a :class:`RunWriter` writes (``with _zstd_level_1:``), mcap's writer compresses
    chunks at level 1.

    Measured on these logs (case 2 at 5 followers; 1000 followers): level 1 is faster than
    level 3 and its files are smaller too (0.133 -> 0.117 ms a sample and 9.8 -> 9.2 MB;
    15.1 -> 9.8 ms a sample and 18.2 -> 17.5 MB).  mcap's Writer has no level setting, so
    ``mcap.writer.zstandard`` is swapped for :class:`_ZstdAtLevel` for the duration and put
    back (re-entrant; a lock keeps concurrent writers from restoring each other's swap; what
    anyone else writes with mcap meanwhile is valid zstd either way).  Where mcap no longer
    calls it so, nothing changes: its own level is used."""

    def __init__(self):
        self._mw = None
        self._saved = []

    def __enter__(self):
        _zstd_lock.acquire()
        mw = self._mw
        if mw is None:
            import mcap.writer as mw
            self._mw = mw
        real = getattr(mw, "zstandard", None)
        if real is None or isinstance(real, _ZstdAtLevel):
            self._saved.append(None)
        else:
            self._saved.append(real)
            mw.zstandard = _ZstdAtLevel(real)
        return self

    def __exit__(self, *exc):
        real = self._saved.pop()
        if real is not None:
            self._mw.zstandard = real
        _zstd_lock.release()
        return False


_zstd_level_1 = _ZstdLevel1()


_MESSAGE = struct.Struct("<BQHIQQ")     # MCAP message record: opcode, length, channel, sequence, log, publish


class _Messages:
    """Appends messages of one log time to an ``mcap.writer.Writer``'s open chunk, in one write.

    What ``Writer.add_message`` does per message (a record, the chunk's message index, the
    file's statistics), done for a whole sample at once: ``add_message`` costs ~10 us of Python
    a message, and a sample is 14 of them. Uses the writer's private chunk builder and
    statistics; where this mcap version lays them out otherwise, ``ok`` is False and the
    writer goes through ``add_message``. The records are the same byte for byte (a test
    checks), except that a chunk outgrowing the writer's ``chunk_size`` (1 MiB: a sample of
    1000 agents is ~1.2 MB) is closed after the sample rather than after the message
    that crossed the size.
    """

    def __init__(self, w):
        from mcap.records import MessageIndex

        class _MessageIndex(MessageIndex):
            def write(self, stream):                        # MessageIndex.write, the pairs at once
                stream.start_record(0x07)
                stream.write2(self.channel_id)
                stream.write4(len(self.records) * 16)
                stream.write(np.asarray(self.records, dtype="<u8").tobytes())
                stream.finish_record()

        self._w, self._MessageIndex = w, _MessageIndex
        self._cb = getattr(w, "_Writer__chunk_builder", None)
        self._stats = getattr(w, "_Writer__statistics", None)
        self._finalize = getattr(w, "_Writer__maybe_finalize_chunk", None)
        rw = getattr(self._cb, "record_writer", None)
        self.ok = (self._stats is not None and self._finalize is not None and rw is not None
                   and hasattr(rw, "_buffer") and all(hasattr(self._cb, a) for a in (
                       "message_indices", "num_messages", "message_start_time", "message_end_time"))
                   and all(hasattr(self._stats, a) for a in (
                       "message_count", "message_start_time", "message_end_time", "channel_message_counts")))

    def add(self, ns: int, msgs) -> None:
        """``msgs``: [(channel id, data bytes)], all at log time ``ns`` (publish time the same)."""
        if not self.ok:
            for cid, data in msgs:
                self._w.add_message(channel_id=cid, log_time=ns, publish_time=ns, data=data)
            return
        cb, st = self._cb, self._stats
        buf = cb.record_writer._buffer
        offset = buf.tell()
        parts, indices, counts = [], cb.message_indices, st.channel_message_counts
        for cid, data in msgs:
            head = _MESSAGE.pack(5, 22 + len(data), cid, 0, ns, ns)
            index = indices.get(cid)
            if not index:
                index = indices[cid] = self._MessageIndex(channel_id=cid, records=[])
            index.records.append((ns, offset))
            offset += len(head) + len(data)
            parts += (head, data)
            counts[cid] += 1
        buf.write(b"".join(parts))
        n = len(msgs)
        cb.message_start_time = ns if cb.num_messages == 0 else min(cb.message_start_time, ns)
        cb.message_end_time = max(cb.message_end_time, ns)
        cb.num_messages += n
        st.message_start_time = ns if st.message_count == 0 else min(st.message_start_time, ns)
        st.message_end_time = max(st.message_end_time, ns)
        st.message_count += n
        self._finalize()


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
    """

    def __init__(self, path, *, config_toml: str, design: dict, layout: dict, metadata: dict | None = None,
                 attachments: dict | None = None, flush_sim_s: float = 1.0, flush_wall_s: float = 1.0,
                 scene_every_s: float = 0.1, graphs=None, events=()):
        from mcap.writer import CompressionType, Writer

        self._fh = open(path, "wb")
        self._w = Writer(self._fh, compression=CompressionType.ZSTD)         # at ZSTD_LEVEL: _ZstdLevel1
        self._w.start(profile="", library="dacdr")
        self._w.add_metadata("dacdr.config", {"toml": config_toml})
        self._w.add_metadata("dacdr.design", {"json": json.dumps(design)})
        self._w.add_metadata("dacdr.layout", {k: json.dumps(v) for k, v in layout.items()})
        self._w.add_metadata("dacdr.run", {k: str(v) for k, v in (metadata or {}).items()})
        for name, (media, data) in (attachments or {}).items():
            self._w.add_attachment(create_time=time.time_ns(), log_time=0, name=name, media_type=media, data=data)
        self._w.flush()
        self._messages = _Messages(self._w)
        self.layout = layout
        # the Foxglove messages from templates: byte for byte foxglove.frame_transforms and scene_update
        self._tf = foxglove.FrameTransformsEncoder(layout["agents"])
        encoders: dict = {}                 # one per distinct graph (a schedule may alternate a few)
        self._scenes = []
        for t0, edges in graphs or [(0.0, layout["edges"])]:
            key = tuple(map(tuple, edges))
            if key not in encoders:
                encoders[key] = foxglove.SceneUpdateEncoder(layout["agents"], layout["leaders"], edges)
            self._scenes.append((float(t0), encoders[key]))
        self._graph = 0                     # the graph of the last /scene
        self._events = sorted(events, key=lambda ev: ev[0])
        self._channels: dict[str, int] = {}
        self.flush_sim_s, self.flush_wall_s = flush_sim_s, flush_wall_s
        self._last_flush_t, self._last_flush_wall = 0.0, time.monotonic()
        self._scene_every, self._next_scene = scene_every_s, 0.0
        self.samples = 0
        self.flushed_until = None       # sim time of the last sample made durable

    def _channel(self, topic: str, schema_name: str, schema: bytes) -> int:
        if topic not in self._channels:
            sid = self._w.register_schema(name=schema_name, encoding="jsonschema", data=schema)
            self._channels[topic] = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        return self._channels[topic]

    def _add(self, topic, schema_name, schema, t, data: bytes):
        with _zstd_level_1:
            self._messages.add(_ns(t), [(self._channel(topic, schema_name, schema), data)])

    def write_sample(self, t: float, sample: dict) -> None:
        """One log sample: arrays of one time keyed by field name (x, u, xi, ...)."""
        with _zstd_level_1:
            self._write_sample(t, sample)

    def _write_sample(self, t: float, sample: dict) -> None:
        msgs = []
        channels, tt = self._channels, float(t)
        for topic, (name, _) in TOPICS.items():
            if name not in sample:
                continue
            a = np.ascontiguousarray(sample[name], float)
            cid = channels.get(topic)
            if cid is None:
                cid = self._channel(topic, f"dacdr.{name}", _schema(name, a.ndim))
            msgs.append((cid, orjson.dumps({"t": tt, name: a}, option=orjson.OPT_SERIALIZE_NUMPY)))
        x = np.asarray(sample["x"])
        msgs.append((self._channel("/tf", "foxglove.FrameTransforms", _fox_schema("foxglove.FrameTransforms")),
                     self._tf(t, x, sample.get("quat"))))
        graph = self._graph
        while graph + 1 < len(self._scenes) and self._scenes[graph + 1][0] <= t + 1e-12:
            graph += 1
        if t >= self._next_scene - 1e-12 or graph != self._graph:     # a switch is drawn when it happens
            msgs.append((self._channel("/scene", "foxglove.SceneUpdate", _fox_schema("foxglove.SceneUpdate")),
                         self._scenes[graph][1](t, x)))
            self._next_scene = t + self._scene_every
            self._graph = graph
        while self._events and self._events[0][0] <= t + 1e-12:
            te, level, text = self._events.pop(0)
            self._messages.add(_ns(te), [(self._channel("/log", "foxglove.Log", _fox_schema("foxglove.Log")),
                                          foxglove.log_message(te, level, text))])
        self._messages.add(_ns(t), msgs)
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
        self._add("/log", "foxglove.Log", _fox_schema("foxglove.Log"), t, foxglove.log_message(t, level, message))

    def flush(self, t: float | None = None) -> None:
        """Close the current chunk and push it to the file."""
        with _zstd_level_1:
            self._w.flush()
        self._last_flush_wall = time.monotonic()
        if t is not None:
            self._last_flush_t = t
            self.flushed_until = t

    def close(self) -> None:
        with _zstd_level_1:
            self._w.finish()
        self._fh.close()


@lru_cache(maxsize=None)
def _fox_schema(name: str) -> bytes:
    return json.dumps(foxglove.SCHEMAS[name]).encode()


@dataclass
class Run:
    """A run read back: arrays in ascending agent id, configuration and design.

    Attributes
    ----------
    t : (T,) ndarray, s
    x : (T, n_agents, n) ndarray
    u : (T, n_agents, m) ndarray
    xi, theta : (T, n_followers, n) ndarray
    d, dhat : (T, n_followers, s) ndarray
    alpha, b : (T, n_followers) ndarray (NaN where the protocol has none)
    config : dict
        The resolved experiment file.
    design : dict
        Same keys as ``dacdr design --json``.
    summary : dict or None
        ``summary.json`` when a run directory was given.
    torn : bool
        True when the log ended before its footer and only a prefix was recovered.
    quat (T, n_agents, 4), omega (T, n_agents, 3), thrust (T, n_agents, 12)
        On the mujoco plant.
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

    def __getattr__(self, name):
        extra = self.__dict__.get("extra", {})
        if name in extra:
            return extra[name]
        raise AttributeError(name)


def _read_records(fh):
    """Stream every record; returns (metadata, series, times, torn)."""
    from mcap.records import Channel, Footer, Message, Metadata
    from mcap.stream_reader import StreamReader

    meta, series, times, channels = {}, {}, {}, {}
    torn = True
    try:
        for rec in StreamReader(fh, validate_crcs=True).records:
            if isinstance(rec, Metadata):
                meta[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Channel):
                channels[rec.id] = rec.topic
            elif isinstance(rec, Message):
                topic = channels.get(rec.channel_id)
                if topic in TOPICS:
                    name = TOPICS[topic][0]
                    try:
                        obj = orjson.loads(rec.data)
                    except orjson.JSONDecodeError:              # logs written before orjson: Infinity
                        obj = json.loads(rec.data)
                    series.setdefault(name, []).append(obj[name])
                    times.setdefault(name, []).append(obj["t"])
            elif isinstance(rec, Footer):
                torn = False
    except Exception:  # a truncated record: keep everything before it
        torn = True
    return meta, series, times, torn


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
    mcap_path = p / "run.mcap" if p.is_dir() else p
    if not mcap_path.is_file():
        raise RunError(f"no run log at {mcap_path}")
    with open(mcap_path, "rb") as fh:
        meta, series, times, torn = _read_records(fh)
    if "dacdr.config" not in meta or "dacdr.layout" not in meta:
        raise RunError(f"{mcap_path} is not a readable dacdr run (no dacdr.config metadata)")
    if "x" not in series:
        raise RunError(f"{mcap_path} holds no samples (the run ended before its first flush)")
    # the common prefix of every quantity (a torn chunk can end between two topics of a sample)
    T = min(len(v) for v in series.values())
    arrays = {k: np.array(v[:T], dtype=float) for k, v in series.items()}
    t = np.array(times["x"][:T], dtype=float)
    if torn:
        warnings.warn(f"{mcap_path} ends before its footer (the run was killed): recovered {T} samples, "
                      f"t = 0 .. {t[-1]:.6g} s", TornLogWarning, stacklevel=2)
    layout = {k: json.loads(v) for k, v in meta["dacdr.layout"].items()}
    summary = None
    if p.is_dir() and (p / "summary.json").is_file():
        summary = json.loads((p / "summary.json").read_text())
    cfg = tomllib.loads(meta["dacdr.config"]["toml"])
    return Run(t=t, **{k: arrays[k] for k in CORE}, config=cfg, design=json.loads(meta["dacdr.design"]["json"]),
               agents=layout["agents"], leaders=layout["leaders"], followers=layout["followers"], summary=summary,
               path=p, torn=torn, metadata=meta.get("dacdr.run", {}),
               extra={k: v for k, v in arrays.items() if k not in CORE})
