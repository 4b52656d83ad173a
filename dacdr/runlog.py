"""The run log: ``run.mcap`` written with the mcap writer, read back by :func:`load_run`.

Each logged quantity has its own channel with a JSON schema, one message per log
sample, ``log_time`` = sim time in ns.  Arrays are nested lists, agent-major in
ascending id, so that Foxglove's plot panel can chart ``/followers/xi.xi[2][0]``.
The resolved configuration (TOML), the design (JSON) and the agent layout are MCAP
metadata records.  Floats are written with ``repr`` so they read back bit for bit.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dacdr.errors import RunError

__all__ = ["TOPICS", "RunWriter", "Run", "load_run"]

#: topic -> (field name, who: "agents" or "followers")
TOPICS = {
    "/agents/x": ("x", "agents"),
    "/agents/u": ("u", "agents"),
    "/agents/quat": ("quat", "agents"),
    "/agents/omega": ("omega", "agents"),
    "/agents/thrust": ("thrust", "agents"),
    "/followers/xi": ("xi", "followers"),
    "/followers/error_norm": ("error_norm", "followers"),
    "/followers/theta": ("theta", "followers"),
    "/followers/d": ("d", "followers"),
    "/followers/dhat": ("dhat", "followers"),
    "/followers/alpha": ("alpha", "followers"),
    "/followers/b": ("b", "followers"),
}
_UNITS = {"x": "m, m/s (Hill frame)", "u": "m/s^2 (force per mass)", "quat": "w, x, y, z",
          "omega": "rad/s (body)", "thrust": "N per thruster", "xi": "m, m/s", "error_norm": "m",
          "theta": "m, m/s", "d": "m/s^2", "dhat": "m/s^2", "alpha": "-", "b": "-"}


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


def _nan_to_none(a: np.ndarray):
    if np.isnan(a).any():
        return np.where(np.isnan(a), None, a.astype(object)).tolist()
    return a.tolist()


class RunWriter:
    """Writes ``run.mcap``.

    Parameters
    ----------
    path : path-like
    config_toml : str
        The resolved experiment file.
    design : dict
        As printed by ``dacdr design --json``.
    layout : dict
        ``agents``, ``leaders``, ``followers`` id lists.
    """

    def __init__(self, path, *, config_toml: str, design: dict, layout: dict, extra_metadata: dict | None = None):
        from mcap.writer import CompressionType, Writer

        self._fh = open(path, "wb")
        self._w = Writer(self._fh, compression=CompressionType.ZSTD if _has_zstd() else CompressionType.NONE)
        self._w.start(profile="", library="dacdr")
        self._w.add_metadata("dacdr.config", {"toml": config_toml})
        self._w.add_metadata("dacdr.design", {"json": json.dumps(design)})
        self._w.add_metadata("dacdr.layout", {k: json.dumps(v) for k, v in layout.items()})
        if extra_metadata:
            self._w.add_metadata("dacdr.run", {k: str(v) for k, v in extra_metadata.items()})
        self._channels: dict[str, int] = {}

    def _channel(self, topic: str, ndim: int) -> int:
        if topic not in self._channels:
            name = TOPICS[topic][0]
            sid = self._w.register_schema(name=f"dacdr.{name}", encoding="jsonschema", data=_schema(name, ndim))
            self._channels[topic] = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        return self._channels[topic]

    def write(self, t: np.ndarray, arrays: dict) -> None:
        """Write samples: ``t`` (T,) and arrays (T, ...) keyed by field name."""
        for topic, (name, _) in TOPICS.items():
            if name not in arrays:
                continue
            a = np.asarray(arrays[name], float)
            ch = self._channel(topic, a.ndim - 1)
            for k in range(len(t)):
                ns = int(round(float(t[k]) * 1e9))
                data = json.dumps({"t": float(t[k]), name: _nan_to_none(a[k])}).encode()
                self._w.add_message(channel_id=ch, log_time=ns, publish_time=ns, data=data)

    def close(self) -> None:
        self._w.finish()
        self._fh.close()


def _has_zstd() -> bool:
    try:
        import zstandard  # noqa: F401
        return True
    except ImportError:
        return False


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
    extra: dict = field(default_factory=dict)

    def __getattr__(self, name):
        extra = self.__dict__.get("extra", {})
        if name in extra:
            return extra[name]
        raise AttributeError(name)


def load_run(path) -> Run:
    """Read a run directory (or its ``run.mcap``) into numpy arrays.

    Raises
    ------
    RunError
        When there is no readable log at ``path``.
    """
    from mcap.reader import make_reader

    p = Path(path)
    mcap_path = p / "run.mcap" if p.is_dir() else p
    if not mcap_path.is_file():
        raise RunError(f"no run log at {mcap_path}")
    series: dict[str, list] = {}
    times: dict[str, list] = {}
    meta = {}
    try:
        with open(mcap_path, "rb") as fh:
            reader = make_reader(fh)
            for rec in reader.iter_metadata():
                meta[rec.name] = dict(rec.metadata)
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                if channel.topic not in TOPICS:
                    continue
                name = TOPICS[channel.topic][0]
                obj = json.loads(message.data)
                series.setdefault(name, []).append(obj[name])
                times.setdefault(name, []).append(obj["t"])
    except Exception as exc:  # the mcap reader raises several kinds
        raise RunError(f"cannot read {mcap_path}: {exc}") from None
    if "dacdr.config" not in meta:
        raise RunError(f"{mcap_path} is not a dacdr run (no dacdr.config metadata)")
    arrays = {k: np.array(v, dtype=float) for k, v in series.items()}
    t = np.array(times["x"], dtype=float)
    layout = {k: json.loads(v) for k, v in meta["dacdr.layout"].items()}
    summary = None
    if p.is_dir() and (p / "summary.json").is_file():
        summary = json.loads((p / "summary.json").read_text())
    core = ("x", "u", "xi", "theta", "d", "dhat", "alpha", "b")
    return Run(t=t, **{k: arrays[k] for k in core}, config=tomllib.loads(meta["dacdr.config"]["toml"]),
               design=json.loads(meta["dacdr.design"]["json"]), agents=layout["agents"], leaders=layout["leaders"],
               followers=layout["followers"], summary=summary, path=p,
               extra={k: v for k, v in arrays.items() if k not in core})
