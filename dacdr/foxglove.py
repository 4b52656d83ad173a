"""Foxglove channels of ``run.mcap``: the formation in the 3D panel, events in the log panel.

Messages are JSON with the schema names Foxglove knows (``foxglove.FrameTransforms``,
``foxglove.SceneUpdate``, ``foxglove.Log``), so Foxglove draws them without plugins:

* ``/tf`` (FrameTransforms): world (the Hill frame) to ``agent_<id>`` for every spacecraft,
* ``/scene`` (SceneUpdate): a cube per spacecraft in its own frame (leaders gold, followers
  grey) and the communication graph as lines from sender to receiver in the world frame,
* ``/log`` (Log): events such as convergence, saturation and warnings.
"""

from __future__ import annotations

import numpy as np
import orjson

__all__ = ["SCHEMAS", "frame_transforms", "FrameTransformsEncoder", "SceneUpdateEncoder", "scene_update", "log_message", "LOG_LEVELS"]

LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in ("r", "g", "b", "a")}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}

SCHEMAS = {
    "foxglove.FrameTransforms": {
        "title": "foxglove.FrameTransforms", "type": "object",
        "properties": {"transforms": {"type": "array", "items": {
            "type": "object", "properties": {
                "timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
                "translation": _VEC3, "rotation": _QUAT}}}},
    },
    "foxglove.SceneUpdate": {
        "title": "foxglove.SceneUpdate", "type": "object",
        "properties": {
            "deletions": {"type": "array", "items": {"type": "object"}},
            "entities": {"type": "array", "items": {"type": "object", "properties": {
                "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
                "lifetime": _TIME, "frame_locked": {"type": "boolean"},
                "cubes": {"type": "array", "items": {"type": "object", "properties": {
                    "pose": _POSE, "size": _VEC3, "color": _COLOR}}},
                "lines": {"type": "array", "items": {"type": "object", "properties": {
                    "type": {"type": "integer"}, "pose": _POSE, "thickness": {"type": "number"},
                    "scale_invariant": {"type": "boolean"}, "points": {"type": "array", "items": _VEC3},
                    "color": _COLOR}}},
                "texts": {"type": "array", "items": {"type": "object"}},
            }}},
        },
    },
    "foxglove.Log": {
        "title": "foxglove.Log", "type": "object",
        "properties": {"timestamp": _TIME, "level": {"type": "integer"}, "message": {"type": "string"},
                       "name": {"type": "string"}, "file": {"type": "string"}, "line": {"type": "integer"}},
    },
}


def _stamp(t: float) -> dict:
    ns = int(round(float(t) * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _v(p) -> dict:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def frame_transforms(t: float, agents, x: np.ndarray, quat: np.ndarray | None) -> bytes:
    """World -> agent_<id> for every agent; ``x`` (n_agents, 6), ``quat`` (n_agents, 4) w, x, y, z.

    The message built as a dict and encoded by orjson: what :class:`FrameTransformsEncoder`
    writes byte for byte, faster."""
    st = _stamp(t)
    tfs = []
    for k, a in enumerate(agents):
        q = quat[k] if quat is not None else (1.0, 0.0, 0.0, 0.0)
        tfs.append({"timestamp": st, "parent_frame_id": "world", "child_frame_id": f"agent_{a}",
                    "translation": _v(x[k, :3]),
                    "rotation": {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])}})
    return orjson.dumps({"transforms": tfs})



class FrameTransformsEncoder:
    """:func:`frame_transforms` for a fixed list of agents, byte for byte, without building a
    dict per agent: the message's fixed text is made once, and a sample's 7 numbers per agent
    are encoded by one orjson call over a numpy array and slotted in (orjson writes a float64
    array's elements as it writes Python floats; a test checks the bytes against
    :func:`frame_transforms`), the time stamp put in where the fixed text holds a NUL byte
    (JSON text has none).  1001 agents: about 4x cheaper."""

    def __init__(self, agents):
        agents = list(agents)
        self.n = len(agents)
        frags = [b'{"transforms":[']
        for k, a in enumerate(agents):
            frags[-1] += (b',' if k else b'') + b'{"timestamp":\x00,"parent_frame_id":"world","child_frame_id":' \
                + orjson.dumps(f"agent_{a}") + b',"translation":{"x":'
            frags += [b',"y":', b',"z":', b'},"rotation":{"x":', b',"y":', b',"z":', b',"w":', b'}}']
        frags[-1] += b']}'
        self._parts = [b""] * (14 * self.n + 1)
        self._parts[0::2] = frags            # 7 n + 1 pieces around the 7 n numbers
        self._vals = np.empty((self.n, 7))   # a sample's numbers, every column filled per call

    def __call__(self, t: float, x: np.ndarray, quat: np.ndarray | None) -> bytes:
        if self.n == 0:
            return b'{"transforms":[]}'
        v = self._vals
        v[:, :3] = np.asarray(x)[:, :3]
        if quat is not None:
            quat = np.asarray(quat)
            v[:, 3:6] = quat[:, 1:4]
            v[:, 6] = quat[:, 0]
        else:
            v[:, 3:] = (0.0, 0.0, 0.0, 1.0)
        self._parts[1::2] = orjson.dumps(v.reshape(-1), option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",")
        return b"".join(self._parts).replace(b"\x00", orjson.dumps(_stamp(t)))


LEADER = {"r": 0.95, "g": 0.75, "b": 0.15, "a": 1.0}
FOLLOWER = {"r": 0.78, "g": 0.8, "b": 0.84, "a": 1.0}
EDGE = {"r": 0.3, "g": 0.7, "b": 1.0, "a": 0.8}
_IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def scene_update(t: float, agents, leaders, edges, x: np.ndarray, *, size: float = 0.3) -> bytes:
    """Spacecraft cubes (in their own frames) and graph edges sender -> receiver (world frame).

    The message built as dicts and encoded by orjson: what :class:`SceneUpdateEncoder` writes
    byte for byte, faster."""
    st = _stamp(t)
    lead = set(leaders)
    ents = []
    for a in agents:
        ents.append({"timestamp": st, "frame_id": f"agent_{a}", "id": f"spacecraft_{a}", "frame_locked": True,
                     "lifetime": {"sec": 0, "nsec": 0},
                     "cubes": [{"pose": _IDENTITY, "size": {"x": size, "y": size, "z": size},
                                "color": LEADER if a in lead else FOLLOWER}]})
    row = {a: k for k, a in enumerate(agents)}
    pts = []
    for i, j in edges:                            # [receiver, sender]
        pts += [_v(x[row[j], :3]), _v(x[row[i], :3])]
    ents.append({"timestamp": st, "frame_id": "world", "id": "graph", "frame_locked": False,
                 "lifetime": {"sec": 0, "nsec": 0},
                 "lines": [{"type": 2, "pose": _IDENTITY, "thickness": 2.0, "scale_invariant": True,
                            "points": pts, "color": EDGE}]})      # type 2: LINE_LIST
    return orjson.dumps({"deletions": [], "entities": ents})



class SceneUpdateEncoder:
    """:func:`scene_update` for fixed agents, leaders and edges, byte for byte: everything but the
    time stamp and the edges' end points is made once (the cubes sit in the agents' own frames);
    a sample's end points are gathered by numpy, encoded by one orjson call and slotted in, the
    stamp put in where the fixed text holds a NUL byte.  1000 agents and 2757 edges: ~9 ms a
    message as dicts."""

    def __init__(self, agents, leaders, edges, *, size: float = 0.3):
        agents = list(agents)
        row = {a: k for k, a in enumerate(agents)}
        self._rows = np.array([[row[j], row[i]] for i, j in edges], dtype=np.int64).reshape(-1)  # sender, receiver
        # the message with no edge points, its stamps marked, cut where the points go
        marked = scene_update(0.0, agents, leaders, [], np.zeros((len(agents), 3)), size=size)
        marked = marked.replace(b'"timestamp":{"sec":0,"nsec":0}', b'"timestamp":\x00')
        head, tail = marked.split(b'"points":[]')
        n = 3 * len(self._rows)
        if n == 0:
            self._parts = None
            self._whole = marked
            return
        frags = [head + b'"points":[{"x":']
        for k in range(len(self._rows)):
            frags += [b',"y":', b',"z":', b'},{"x":' if k + 1 < len(self._rows) else b'}]' + tail]
        self._parts = [b""] * (2 * n + 1)
        self._parts[0::2] = frags

    def __call__(self, t: float, x: np.ndarray) -> bytes:
        stamp = orjson.dumps(_stamp(t))
        if self._parts is None:
            return self._whole.replace(b"\x00", stamp)
        pts = np.ascontiguousarray(np.asarray(x)[self._rows, :3], float).reshape(-1)
        self._parts[1::2] = orjson.dumps(pts, option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",")
        return b"".join(self._parts).replace(b"\x00", stamp)


def log_message(t: float, level: str, message: str, *, name: str = "dacdr") -> bytes:
    return orjson.dumps({"timestamp": _stamp(t), "level": LOG_LEVELS[level], "message": message, "name": name,
                         "file": "", "line": 0})
