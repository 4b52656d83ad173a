"""The Foxglove channels of a run: the formation in the 3D panel, events in the log panel.

Messages are the typed messages of Foxglove's own SDK (``foxglove-sdk``:
:mod:`foxglove.messages`), so they conform to Foxglove's published schemas by construction
and Foxglove draws them without plugins (the SDK writes them as protobuf, its schema in the
log):

* ``/tf`` (``foxglove.FrameTransforms``): world (the Hill frame) to ``agent_<id>`` for every
  spacecraft, and world to ``formation`` (at the centre of the agents' bounding box, axes of the
  world: the frame the layout's 3D panel follows), at every log sample,
* ``/scene`` (``foxglove.SceneUpdate``): per spacecraft, in its own frame, a cube (leaders gold,
  followers grey), its id as a text label and its net thrust as an arrow; in the world frame,
  the communication edges active at that time as a line list from sender to receiver,
* ``/log`` (``foxglove.Log``): events such as switches, faults and the convergence verdict.

This module only builds messages; :mod:`dacdr.runlog` owns the channels and the writer.
"""

from __future__ import annotations

import numpy as np
from foxglove.messages import (ArrowPrimitive, Color, CubePrimitive, FrameTransform, FrameTransforms,
                               KeyValuePair, LinePrimitive, LinePrimitiveLineType, Log, LogLevel, Point3, Pose,
                               Quaternion, SceneEntity, SceneUpdate, TextPrimitive, Timestamp, Vector3)

from dacdr.models import drawn_positions

__all__ = ["LOG_LEVELS", "stamp", "FrameTransformsBuilder", "SceneBuilder", "log_message", "thrust_arrows", "layout"]

LOG_LEVELS = {"debug": LogLevel.Debug, "info": LogLevel.Info, "warning": LogLevel.Warning, "error": LogLevel.Error,
              "fatal": LogLevel.Fatal}

LEADER = Color(r=0.95, g=0.75, b=0.15, a=1.0)
FOLLOWER = Color(r=0.78, g=0.8, b=0.84, a=1.0)
EDGE = Color(r=0.3, g=0.7, b=1.0, a=0.8)
THRUST = Color(r=1.0, g=0.35, b=0.2, a=1.0)
LABEL = Color(r=1.0, g=1.0, b=1.0, a=1.0)


def stamp(t: float) -> Timestamp:
    """Sim time (s) as a Foxglove timestamp (the log's time base: sim time in ns)."""
    ns = int(round(float(t) * 1e9))
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _identity() -> Pose:
    return Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


FORMATION = "formation"


class FrameTransformsBuilder:
    """``/tf`` for a fixed list of agents: world -> ``agent_<id>``, and world -> ``formation``
    (the centre of the agents' bounding box, not turned), last.

    ``__call__(t, x, quat)``: ``x`` (n_agents, n) states, drawn at :func:`dacdr.models.drawn_positions`
    of their entries ``positions`` (the positions in m in Hill's frame), ``quat``
    (n_agents, 4) attitudes w, x, y, z, or None for identity (the linear plants)."""

    def __init__(self, agents, positions=None):
        self.frames = [f"agent_{a}" for a in agents]
        self.positions = positions

    def __call__(self, t: float, x: np.ndarray, quat: np.ndarray | None) -> FrameTransforms:
        ts = stamp(t)
        p = drawn_positions(x, self.positions)
        pos = p.tolist()
        if quat is None:
            rots = [Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)] * len(self.frames)
        else:
            rots = [Quaternion(x=qx, y=qy, z=qz, w=qw) for qw, qx, qy, qz in np.asarray(quat, float).tolist()]
        cx, cy, cz = (0.5 * (p.min(axis=0) + p.max(axis=0))).tolist()
        return FrameTransforms(transforms=[
            FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id=c,
                           translation=Vector3(x=px, y=py, z=pz), rotation=r)
            for c, (px, py, pz), r in zip(self.frames, pos, rots)] + [
            FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id=FORMATION,
                           translation=Vector3(x=cx, y=cy, z=cz), rotation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))])


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of quaternions (k, 4), w first."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=1)


def thrust_arrows(accel: np.ndarray, quat: np.ndarray | None, scale: float):
    """Length (m) and body-frame orientation (w, x, y, z) of each agent's thrust arrow.

    An arrow of Foxglove points along its pose's x axis; drawn in the agent's frame it must be
    turned by ``conj(q_body) q_dir``, where ``q_dir`` turns x onto the world-frame direction of
    ``accel`` (k, 3), m/s^2.  Length: ``scale * |accel|``.  Returns (k,), (k, 4)."""
    a = np.asarray(accel, float)
    norm = np.linalg.norm(a, axis=1)
    d = a / np.where(norm > 0, norm, 1.0)[:, None]
    # the shortest turn from e_x onto d: (1 + d_x, e_x x d) normalised; opposite d: a half turn about z
    q = np.column_stack([1.0 + d[:, 0], np.zeros(len(d)), -d[:, 2], d[:, 1]])
    qn = np.linalg.norm(q, axis=1)
    back = qn < 1e-9
    q[back] = (0.0, 0.0, 0.0, 1.0)
    qn[back] = 1.0
    q /= qn[:, None]
    if quat is not None:
        qb = np.asarray(quat, float)
        q = _qmul(qb * np.array([1.0, -1.0, -1.0, -1.0]), q)
    return scale * norm, q


class SceneBuilder:
    """``/scene`` for fixed agents, leaders and edges (one builder per graph of a schedule).

    Parameters
    ----------
    agents, leaders : lists of ids
    edges : list of [receiver, sender]
    size : float
        Edge of the spacecraft cubes, m.
    arrow_scale : float
        Thrust arrows are ``arrow_scale * |a|`` long (m per m/s^2), ``a`` the net thrust per mass
        in the Hill frame.
    positions : list of int, optional
        The entries of a state drawn as the position (``[dynamics] positions``,
        :func:`dacdr.models.drawn_positions`); None: the first three.

    ``__call__(t, x, quat, accel)``: states ``x`` (n_agents, n), drawn as the transforms are, attitudes (or None),
    net thrust per mass (n_agents, 3) or None (no arrows).  Everything that does not change
    (cubes, labels, colours, the edges' indices) is made once."""

    def __init__(self, agents, leaders, edges, *, size: float = 0.3, arrow_scale: float = 0.1, positions=None):
        agents = list(agents)
        self.positions = positions
        lead = set(leaders)
        self.size, self.arrow_scale = float(size), float(arrow_scale)
        row = {a: k for k, a in enumerate(agents)}
        self._frames = [f"agent_{a}" for a in agents]
        self._ids = [f"spacecraft_{a}" for a in agents]
        cube = {c: [CubePrimitive(pose=_identity(), size=Vector3(x=size, y=size, z=size), color=c)]
                for c in (LEADER, FOLLOWER)}
        self._cubes = [cube[LEADER if a in lead else FOLLOWER] for a in agents]
        above = Pose(position=Vector3(x=0.0, y=0.0, z=0.8 * size), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
        self._texts = [[TextPrimitive(pose=above, billboard=True, font_size=14.0, scale_invariant=True, color=LABEL,
                                      text=str(a))] for a in agents]
        self._meta = [[KeyValuePair(key="agent", value=str(a)),
                       KeyValuePair(key="role", value="leader" if a in lead else "follower")] for a in agents]
        self._indices = [row[j] if k == 0 else row[i] for i, j in edges for k in (0, 1)]   # sender, receiver
        self._origin = Vector3(x=0.0, y=0.0, z=0.0)

    def __call__(self, t: float, x: np.ndarray, quat: np.ndarray | None = None,
                 accel: np.ndarray | None = None) -> SceneUpdate:
        ts = stamp(t)
        n = len(self._frames)
        arrows = [[] for _ in range(n)]
        if accel is not None:
            length, q = thrust_arrows(accel, quat, self.arrow_scale)
            s, origin = self.size, self._origin
            for k, L, (w, qx, qy, qz) in zip(range(n), length.tolist(), q.tolist()):
                if L > 1e-3 * s:            # (a null arrow is none)
                    arrows[k] = [ArrowPrimitive(pose=Pose(position=origin, orientation=Quaternion(x=qx, y=qy, z=qz, w=w)),
                                                shaft_length=0.75 * L, shaft_diameter=0.12 * s, head_length=0.25 * L,
                                                head_diameter=0.3 * s, color=THRUST)]
        ents = [SceneEntity(timestamp=ts, frame_id=f, id=i, frame_locked=True, metadata=m, cubes=c, texts=tx, arrows=ar)
                for f, i, m, c, tx, ar in zip(self._frames, self._ids, self._meta, self._cubes, self._texts, arrows)]
        lines = []
        if self._indices:             # (empty indices would mean "every point, in pairs")
            pts = [Point3(x=p[0], y=p[1], z=p[2]) for p in drawn_positions(x, self.positions).tolist()]
            lines = [LinePrimitive(type=LinePrimitiveLineType.LineList, pose=_identity(), thickness=2.0,
                                   scale_invariant=True, points=pts, color=EDGE, indices=self._indices)]
        ents.append(SceneEntity(timestamp=ts, frame_id="world", id="graph", frame_locked=False, lines=lines))
        return SceneUpdate(entities=ents)


def log_message(t: float, level: str, message: str, *, name: str = "dacdr") -> Log:
    """An event for Foxglove's log panel; ``level`` one of :data:`LOG_LEVELS`."""
    return Log(timestamp=stamp(t), level=LOG_LEVELS[level], message=message, name=name)


def layout(followers, *, title: str = "dacdr", distance: float = 60.0) -> str:
    """A Foxglove layout (JSON) for a run's channels, made with the SDK's :mod:`foxglove.layouts`:
    the 3D panel on the formation (``/scene``, the camera following the ``formation`` frame of
    ``/tf`` in position, ``distance`` m away, the world's axes kept), plots of ``||xi_i||`` and
    ``alpha_i`` for every follower in ``followers`` (ids, ascending: the order of the log's
    arrays), and the ``/log`` panel.  Import it in Foxglove with *Layouts -> Import from file*."""
    import foxglove.layouts as fl

    followers = list(followers)

    def series(field: str, symbol: str):
        return [fl.PlotSeries(value=f"/followers/{field}.{field}[{k}]", label=f"{symbol} {a}")
                for k, a in enumerate(followers)]

    three_d = fl.ThreeDeePanel(title=f"{title}: the formation (Hill frame)", config=fl.ThreeDeeConfig(
        follow_tf=FORMATION, follow_mode="follow-position",
        camera_state=fl.ThreeDeeCameraState(distance=float(distance), perspective=True, phi=60.0, theta_offset=30.0,
                                            far=1e6),
        topics={"/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))
    xi = fl.PlotPanel(title="||xi_i|| (m, m/s)", config=fl.PlotConfig(paths=series("error_norm", "||xi||"),
                                                                       show_legend=True))
    alpha = fl.PlotPanel(title="alpha_i", config=fl.PlotConfig(paths=series("alpha", "alpha"), show_legend=True))
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=1, content=xi), fl.SplitItem(proportion=1, content=alpha),
        fl.SplitItem(proportion=0.6, content=fl.LogPanel(title="events (/log)"))])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1.4, content=three_d), fl.SplitItem(proportion=1, content=right)])).to_json()
