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

__all__ = ["SCHEMAS", "frame_transforms", "scene_update", "log_message", "LOG_LEVELS"]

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
    """World -> agent_<id> for every agent; ``x`` (n_agents, 6), ``quat`` (n_agents, 4) w, x, y, z."""
    st = _stamp(t)
    tfs = []
    for k, a in enumerate(agents):
        q = quat[k] if quat is not None else (1.0, 0.0, 0.0, 0.0)
        tfs.append({"timestamp": st, "parent_frame_id": "world", "child_frame_id": f"agent_{a}",
                    "translation": _v(x[k, :3]),
                    "rotation": {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])}})
    return orjson.dumps({"transforms": tfs})


LEADER = {"r": 0.95, "g": 0.75, "b": 0.15, "a": 1.0}
FOLLOWER = {"r": 0.78, "g": 0.8, "b": 0.84, "a": 1.0}
EDGE = {"r": 0.3, "g": 0.7, "b": 1.0, "a": 0.8}
_IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def scene_update(t: float, agents, leaders, edges, x: np.ndarray, *, size: float = 0.3) -> bytes:
    """Spacecraft cubes (in their own frames) and graph edges sender -> receiver (world frame)."""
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


def log_message(t: float, level: str, message: str, *, name: str = "dacdr") -> bytes:
    return orjson.dumps({"timestamp": _stamp(t), "level": LOG_LEVELS[level], "message": message, "name": name,
                         "file": "", "line": 0})
