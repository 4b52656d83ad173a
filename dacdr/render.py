"""Offscreen video of a run, rendered from its logged states (never during the physics loop).

``MUJOCO_GL`` is chosen before mujoco is imported: EGL when libEGL is present, OSMesa as
the fallback, and a clear error naming both when neither is.  Frames show the spacecraft
(leaders gold with red markers, followers grey), the communication graph as lines from
sender to receiver with an arrowhead at the receiver, short trails, the sim time, a scale bar
(metres at the formation's depth), and a camera that keeps the formation in view.  They are
encoded to H.264 MP4 by the ffmpeg that imageio-ffmpeg carries.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from dacdr.errors import ConfigError, RunError
from dacdr.files import replacing
from dacdr.gl import select_gl
from dacdr.models import drawn_positions
from dacdr.readers import is_number, is_integer

__all__ = ["render_run", "check_video_options", "frame_formation", "camera_axes", "project"]

AZIMUTH, ELEVATION = 120.0, -25.0      # the camera's direction, degrees (MuJoCo's free camera)
MIN_DISTANCE = 5.0                     # m: the closest the camera comes (a converged formation)
MARGIN = 0.8                           # of the half-frame the formation may fill
BODY_RADIUS = 0.85                     # m: a spacecraft's bounding sphere (hull and panels)
MARKER = 0.006                         # marker radius per metre of camera distance (a few pixels)
HEAD = 25.0                            # degrees: the half-angle of an edge's arrowhead


def camera_axes(azimuth: float, elevation: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward, up and right unit vectors of MuJoCo's free camera at ``azimuth`` and
    ``elevation`` (degrees), as ``mjv_updateCamera`` makes them."""
    az, el = np.radians(azimuth), np.radians(elevation)
    fwd = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    up = np.array([-np.sin(el) * np.cos(az), -np.sin(el) * np.sin(az), np.cos(el)])
    return fwd, up, np.cross(fwd, up)


def frame_formation(pos: np.ndarray, *, fovy: float, aspect: float, azimuth: float = AZIMUTH,
                    elevation: float = ELEVATION, radius: float = BODY_RADIUS, margin: float = MARGIN,
                    min_distance: float = MIN_DISTANCE) -> tuple[np.ndarray, float]:
    """The free camera's ``lookat`` and ``distance`` that frame every agent at ``pos`` (k, 3).

    The look-at point is the centre of the agents' bounding box in the camera's axes, and the
    distance the least at which every agent's bounding sphere (``radius``) lies inside
    ``margin`` of the half-frame, in width (``aspect`` = width / height) and in height (vertical
    field of view ``fovy``, degrees), and not under ``min_distance``.  Both are continuous in
    the positions (a box's centre, a maximum), so the framing of consecutive frames never jumps,
    and they come from this frame's positions alone (no lag)."""
    fwd, up, right = camera_axes(azimuth, elevation)
    R = np.stack([right, up, fwd])                          # world -> camera axes
    q = np.asarray(pos, float) @ R.T
    centre = 0.5 * (q.min(axis=0) + q.max(axis=0))
    lookat = centre @ R
    q = q - centre
    ty = margin * np.tan(np.radians(fovy) / 2)
    tx = ty * aspect
    # a sphere at depth D + z (from the camera) is inside when |x| + r <= tx (D + z), the same in y
    need = np.maximum((np.abs(q[:, 0]) + radius) / tx, (np.abs(q[:, 1]) + radius) / ty) - q[:, 2]
    return lookat, float(max(min_distance, need.max(initial=0.0)))


def project(camera: np.ndarray, points: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (u right, v down) and depths of world ``points`` (k, 3) seen by a
    rendered frame's camera: a row of :func:`render_run`'s ``cameras`` (the mono average of the
    renderer's two ``mjvGLCamera``: pos, forward, up, then frustum near, top, bottom, centre
    and width, a width of 0 meaning the viewport's aspect, as ``mjr_render`` does)."""
    c = np.asarray(camera, float)
    pos, fwd, up = c[0:3], c[3:6], c[6:9]
    near, top, bottom, centre, half_w = c[9:14]
    right = np.cross(fwd, up)
    r = np.asarray(points, float) - pos
    z = r @ fwd
    xs, ys = near * (r @ right) / z, near * (r @ up) / z
    if half_w <= 0:
        half_w = 0.5 * (top - bottom) * width / height
    u = (xs - (centre - half_w)) / (2 * half_w) * width
    v = (top - ys) / (top - bottom) * height
    return np.column_stack([u, v]), z


def _gl_camera(scn) -> np.ndarray:
    """The renderer's camera as MuJoCo renders a mono frame: the average of its two eyes."""
    a, b = scn.camera[0], scn.camera[1]
    pos = 0.5 * (np.asarray(a.pos) + np.asarray(b.pos))
    fwd = 0.5 * (np.asarray(a.forward) + np.asarray(b.forward))
    up = 0.5 * (np.asarray(a.up) + np.asarray(b.up))
    fr = [0.5 * (getattr(a, f) + getattr(b, f))
          for f in ("frustum_near", "frustum_top", "frustum_bottom", "frustum_center", "frustum_width")]
    return np.concatenate([pos, fwd / np.linalg.norm(fwd), up / np.linalg.norm(up), fr])


def check_video_options(*, width: int = 640, height: int = 480, fps: float = 30.0, speed: float = 4.0) -> None:
    """Raise :class:`ConfigError` unless the frame size is even and positive (H.264 in 4:2:0, which
    players expect, needs even sizes; the frames are not resized) and fps and speed are finite
    and positive.  Cheap: run it before a run whose video is rendered at its end."""
    for name, v in (("width", width), ("height", height)):
        if not is_integer(v) or v <= 0 or v % 2:
            raise ConfigError(f"video {name} should be an even positive number of pixels (H.264 4:2:0 needs even "
                              f"frame sizes): got {v!r}")
    for name, v in (("fps", fps), ("speed", speed)):
        if not is_number(v) or not (math.isfinite(v) and v > 0):
            raise ConfigError(f"video {name} should be a finite number > 0: got {v!r}")


# a 5x7 bitmap font for the time stamp ("t = 12.34 s") and the scale bar ("10 m")
_FONT = {
    "0": ["01110", "10001", "10011", "10101", "11001", "10001", "01110"],
    "1": ["00100", "01100", "00100", "00100", "00100", "00100", "01110"],
    "2": ["01110", "10001", "00001", "00010", "00100", "01000", "11111"],
    "3": ["11110", "00001", "00001", "01110", "00001", "00001", "11110"],
    "4": ["00010", "00110", "01010", "10010", "11111", "00010", "00010"],
    "5": ["11111", "10000", "11110", "00001", "00001", "10001", "01110"],
    "6": ["00110", "01000", "10000", "11110", "10001", "10001", "01110"],
    "7": ["11111", "00001", "00010", "00100", "01000", "01000", "01000"],
    "8": ["01110", "10001", "10001", "01110", "10001", "10001", "01110"],
    "9": ["01110", "10001", "10001", "01111", "00001", "00010", "01100"],
    ".": ["00000", "00000", "00000", "00000", "00000", "01100", "01100"],
    "t": ["01000", "01000", "11100", "01000", "01000", "01001", "00110"],
    "s": ["00000", "00000", "01111", "10000", "01110", "00001", "11110"],
    "=": ["00000", "00000", "11111", "00000", "11111", "00000", "00000"],
    "m": ["00000", "00000", "11010", "10101", "10101", "10001", "10001"],
    " ": ["00000"] * 7,
}


def _stamp_text(img: np.ndarray, text: str, *, x: int = 10, y: int = 10, scale: int = 3) -> None:
    """Draw ``text`` in white with a dark box, in place, top-left at (x, y) pixels."""
    w = (6 * len(text)) * scale + 2 * scale
    h = 9 * scale
    img[y:y + h, x:x + w] = (img[y:y + h, x:x + w] * 0.3).astype(img.dtype)
    cx = x + scale
    for ch in text:
        glyph = _FONT.get(ch, _FONT[" "])
        for r, row in enumerate(glyph):
            for c, bit in enumerate(row):
                if bit == "1":
                    y0, x0 = y + scale + r * scale, cx + c * scale
                    img[y0:y0 + scale, x0:x0 + scale] = 255
        cx += 6 * scale


def _scale_bar(img: np.ndarray, metres_per_pixel: float, *, scale: int = 3) -> float:
    """A bar of a round length (1, 2 or 5 x 10^k m, some tenth to a quarter of the frame's width
    at the formation's depth) and its length written beside it, in place, bottom-left; returns
    the length (m)."""
    height, width = img.shape[:2]
    target = 0.18 * width * metres_per_pixel
    k = math.floor(math.log10(target))
    metres = max((c * 10.0 ** k for c in (1, 2, 5, 10) if c * 10.0 ** k <= 1.4 * target), default=10.0 ** k)
    pixels = int(round(metres / metres_per_pixel))
    x, y = 10, height - 10 - 9 * scale
    label = f"{metres:g} m"
    img[y:y + 9 * scale, x:x + pixels + 2 * scale + 6 * scale * (len(label) + 1)] //= 3
    bar = y + 4 * scale
    img[bar:bar + scale, x + scale:x + scale + pixels] = 255
    img[bar - 2 * scale:bar + 3 * scale, x + scale:x + 2 * scale] = 255           # the bar's two ends
    img[bar - 2 * scale:bar + 3 * scale, x + pixels:x + pixels + scale] = 255
    _stamp_text(img, label, x=x + pixels + 2 * scale, y=y, scale=scale)
    return metres


def _arrowheads(pos: np.ndarray, E: np.ndarray, dist: float, stroke: float) -> tuple[np.ndarray, np.ndarray]:
    """The two strokes of an arrowhead at the receiver's end of each edge ``E`` (sender,
    receiver): from just outside the receiver's body (or its marker, from far) back towards the
    sender, ``stroke`` metres long (at most a quarter of the edge), one either side of the edge in
    the image's plane, :data:`HEAD` degrees off it; (2 len(E), 3) from and to, the first strokes
    of every edge, then the second."""
    fwd, up, _ = camera_axes(AZIMUTH, ELEVATION)
    a, b = pos[E[:, 0]], pos[E[:, 1]]
    dif = b - a
    length = np.sqrt((dif * dif).sum(1))
    u = dif / np.maximum(length, 1e-12)[:, None]
    size = max(BODY_RADIUS, MARKER * dist)
    tip = b - u * np.minimum(size, 0.5 * length)[:, None]
    h = np.minimum(stroke, 0.25 * length)[:, None]
    side = np.cross(u, fwd)
    n = np.sqrt((side * side).sum(1))
    side = np.where(n[:, None] > 1e-9, side / np.maximum(n, 1e-12)[:, None], up)    # an edge along the view: any
    back, out = -u * math.cos(math.radians(HEAD)), side * math.sin(math.radians(HEAD))
    return np.concatenate([tip, tip]), np.concatenate([tip + h * (back + out), tip + h * (back - out)])


class _Decor:
    """Decor geoms (lines from point to point, spheres) written into an ``MjvScene`` in bulk.

    The first geom of a batch is made by MuJoCo itself (``mjv_initGeom``, ``mjv_connector``);
    its bytes are copied to the rest of the batch, and only their size, position, orientation
    and colour are written, as arrays, where MuJoCo's ``mjvGeom`` has them.  The layout is found
    once, from the offsets of the fields the bindings expose (the ints before ``size``, the
    struct's stride); where it cannot be found, :meth:`make` returns None and the geoms are
    made one by one as MuJoCo makes them.  The result is what MuJoCo's own calls write, to float32
    rounding (``tests/test_video_camera.py::test_bulk_decor_is_what_mujoco_writes``).
    """

    _MARKS = (0x5A3C0000, 0x3C5A0000)     # the values the layout probe writes (mark + i for int i)
    _INTS = ("type", "dataid", "objtype", "objid", "category", "matid", "texid", "texuniform", "texcoord", "segid")

    def __init__(self, scn, start: int, stride: int, fields: dict):
        import ctypes
        base = _address(scn.geoms[0].size) + start
        raw = (ctypes.c_uint8 * (stride * scn.maxgeom)).from_address(base)
        self.scn = scn
        self.raw = np.frombuffer(raw, np.uint8).reshape(scn.maxgeom, stride)
        f = self.raw.view(np.float32)
        self.size, self.pos = f[:, fields["size"]:fields["size"] + 3], f[:, fields["pos"]:fields["pos"] + 3]
        self.mat, self.rgba = f[:, fields["mat"]:fields["mat"] + 9], f[:, fields["rgba"]:fields["rgba"] + 4]

    @classmethod
    def make(cls, scn):
        """A writer for ``scn``, or None where the layout of ``mjvGeom`` is not the one expected."""
        import mujoco
        # three geoms: the middle one is probed, and the window read is the stride of bytes before
        # its size, all inside the scene's own array (the first geom's tail and its own head), so
        # nothing outside it can be read; it is zeroed first, since a new scene's geoms are not
        # (a freed earlier probe's marks were found in them)
        probe = mujoco.MjvScene(mujoco.MjModel.from_xml_string("<mujoco/>"), maxgeom=3)
        g0, g1 = probe.geoms[0], probe.geoms[1]
        stride = _address(g1.size) - _address(g0.size)
        base = _address(g1.size)
        ints = cls._INTS
        if stride <= 0 or stride % 4:
            return None
        try:
            import ctypes
            window = np.frombuffer((ctypes.c_uint8 * stride).from_address(base - stride), np.int32)
            window[:] = 0
            offsets = None
            for mark in cls._MARKS:                     # twice, with other values, to be sure
                for i, name in enumerate(ints):
                    setattr(g1, name, mark + i)
                found = []
                for i, name in enumerate(ints):
                    hit = np.flatnonzero(window == mark + i)
                    if len(hit) != 1:
                        return None
                    found.append(4 * int(hit[0]) - stride)
                if offsets is not None and found != offsets:
                    return None
                offsets = found
        except (TypeError, AttributeError, ValueError):
            return None
        start = min(offsets)
        fields = {name: (_address(getattr(g1, name)) - base - start) // 4 for name in ("size", "pos", "mat", "rgba")}
        ends = [fields["mat"] * 4 + 36, fields["rgba"] * 4 + 16, fields["pos"] * 4 + 12]
        if start >= 0 or max(ends) > stride or start % 4:
            return None
        return cls(scn, start, stride, fields)

    def _batch(self, n: int, first) -> int:
        """Slots for n geoms after the scene's (as many as fit), the first made by ``first(geom)``
        (and :func:`_as_decor`) and copied to the others; returns the slot of the first (its
        count: ``self.n``)."""
        s = self.scn.ngeom
        self.n = max(0, min(n, self.scn.maxgeom - s))
        if self.n:
            _as_decor(first(self.scn.geoms[s]))
            self.raw[s + 1:s + self.n] = self.raw[s]
            self.scn.ngeom = s + self.n
        return s

    def lines(self, frm, to, width: float, rgba) -> None:
        """Lines from ``frm`` to ``to`` (n, 3), ``width`` pixels, colours ``rgba`` (4,) or (n, 4): as
        ``mjv_connector(g, mjGEOM_LINE, width, frm, to)`` makes each."""
        import mujoco
        frm, to = np.asarray(frm, float), np.asarray(to, float)
        rgba = np.broadcast_to(np.asarray(rgba, np.float32), (len(frm), 4))
        _one_transparency(rgba)

        def first(g):
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.eye(3).ravel(), rgba[0])
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, width, frm[0], to[0])
            return g
        s = self._batch(len(frm), first)
        n = self.n
        if not n:
            return
        dif = to[:n] - frm[:n]
        length = np.sqrt((dif * dif).sum(1))
        self.size[s:s + n, :2] = width
        self.size[s:s + n, 2] = length
        self.pos[s:s + n] = frm[:n]
        self.mat[s:s + n] = _z_to(dif, length).reshape(n, 9)
        self.rgba[s:s + n] = rgba[:n]

    def spheres(self, pos, radius: float, rgba) -> None:
        """Spheres of ``radius`` at ``pos`` (n, 3), colours ``rgba`` (n, 4): as ``mjv_initGeom`` makes each."""
        import mujoco
        pos = np.asarray(pos, float)
        _one_transparency(rgba)

        def first(g):
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.array([radius] * 3), pos[0], np.eye(3).ravel(),
                                rgba[0])
            return g
        s = self._batch(len(pos), first)
        n = self.n
        if n:
            self.pos[s:s + n] = pos[:n]
            self.rgba[s:s + n] = rgba[:n]


def _as_decor(g):
    """What ``mjv_initGeom`` leaves as it was (its previous contents, or uninitialised memory),
    set as for a decor geom: no object, the decor category, no segment, transparent where its
    alpha is below 1, and no camera distance (``mjv_updateScene`` computed none for it)."""
    import mujoco
    g.objtype, g.objid, g.segid = int(mujoco.mjtObj.mjOBJ_UNKNOWN), -1, -1
    g.category = int(mujoco.mjtCatBit.mjCAT_DECOR)
    g.transparent = int(g.rgba[3] < 1.0)
    g.camdist = g.modelrbound = 0.0
    return g


def _one_transparency(rgba) -> None:
    if len(rgba) and len(set((np.asarray(rgba)[:, 3] < 1.0).tolist())) > 1:
        raise ValueError("a batch of decor geoms is transparent or opaque throughout (alpha < 1 or not)")


def _address(a: np.ndarray) -> int:
    return a.__array_interface__["data"][0]


def _z_to(dif: np.ndarray, length: np.ndarray) -> np.ndarray:
    """The rotations (n, 3, 3) that take the z axis along ``dif`` (n, 3) by the shortest arc, as
    MuJoCo's ``mju_quatZ2Vec`` and ``mju_quat2Mat`` make them: the identity for a zero vector, a
    half turn about x for one along -z."""
    n = len(dif)
    R = np.tile(np.eye(3), (n, 1, 1))
    ok = length >= 1e-15
    v = np.zeros_like(dif)
    v[ok] = dif[ok] / length[ok, None]
    s = np.hypot(v[:, 0], v[:, 1])
    c = v[:, 2]
    turn = ok & (s >= 1e-15)
    k = np.zeros((n, 3))
    k[turn, 0], k[turn, 1] = -v[turn, 1] / s[turn], v[turn, 0] / s[turn]
    K = np.zeros((n, 3, 3))
    K[:, 0, 2], K[:, 1, 2], K[:, 2, 0], K[:, 2, 1] = k[:, 1], -k[:, 0], -k[:, 1], k[:, 0]
    rot = c[:, None, None] * np.eye(3) + s[:, None, None] * K + (1 - c)[:, None, None] * k[:, :, None] * k[:, None, :]
    R[turn] = rot[turn]
    flip = ok & (s < 1e-15) & (c < 0)
    R[flip] = np.diag([1.0, -1.0, -1.0])
    return R


def render_run(run, path, *, width: int = 640, height: int = 480, fps: float = 30.0, speed: float = 4.0,
               trail_s: float = 3.0, max_frames: int | None = None, overlap: bool = True) -> dict:
    """Render ``run`` (a :class:`dacdr.runlog.Run`) to an MP4 at ``path``.

    Parameters
    ----------
    width, height : int
        Frame size in pixels, even (the model's offscreen buffer is enlarged to fit).
    fps : float
        Frames per second of the video.
    speed : float
        Sim seconds per video second.
    trail_s : float
        Length of the trails, sim seconds.
    overlap : bool
        Render a frame while the frames before it are handed to the encoder (a thread writes
        them to ffmpeg, which encodes in its own process), and write the overlays (edges,
        trails, markers) in bulk (:class:`_Decor`).  False: every frame drawn, read and written
        one at a time and every overlay geom made by MuJoCo's own calls: the same frames
        (``tests/test_video_camera.py::test_overlapped_frames_are_those_drawn_one_at_a_time``).

    Returns
    -------
    dict
        ``frames``, ``width``, ``height``, ``fps``, ``gl`` (the backend), ``samples`` (the log
        sample each frame shows, (frames,)), ``cameras`` (frames, 14): each frame's camera as
        the renderer used it (see :func:`project`), and the framing asked of it, ``lookat``
        (frames, 3) and ``distance`` (frames,), m.

    The camera looks along a fixed direction and frames every agent at each frame's own
    positions (:func:`frame_formation`): no agent leaves the picture, however far the formation
    travels or however tight it converges.  Each agent also carries a marker sphere that grows
    with the camera's distance, so a spacecraft a kilometre away is a few pixels, not none.
    Space is black and edges are not smoothed: the scene's skybox (a gradient from near black to
    black) and multisampling are left out of the video; in Mesa's software renderer they took
    9 ms of a frame's 11.5 ms (the frame alone: 2.2 ms without them).

    The video is written beside ``path`` under a hidden name and renamed when complete, so a
    failure leaves no file and an existing video at ``path`` stays until the new one replaces it.
    """
    check_video_options(width=width, height=height, fps=fps, speed=speed)
    path = Path(path)
    if path.is_dir():
        raise RunError(f"the video path {path} is a directory; give a file name such as {path / 'video.mp4'}")
    gl = select_gl()
    import mujoco

    m, d, look = _video_scene(run)
    idx = _frame_samples(run, speed, fps, max_frames)
    m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), width)       # the framebuffer fits the frame
    m.vis.global_.offheight = max(int(m.vis.global_.offheight), height)
    m.vis.quality.offsamples = 0          # no multisampling: its resolve took 4 ms a frame in Mesa
    try:
        renderer = mujoco.Renderer(m, height, width)
    except Exception as exc:
        raise RunError(f"cannot create a {width}x{height} offscreen renderer with MUJOCO_GL={gl}: "
                       + " ".join(str(exc).split())) from None
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        renderer.close()
        raise RunError(f"cannot create the folder of {path}: {exc.strerror}") from None
    cameras, framing = np.zeros((len(idx), 14)), np.zeros((len(idx), 4))
    decor = _Decor.make(renderer.scene) if overlap else None
    with replacing(path, what="the video", suffix=path.suffix or ".mp4") as tmp, renderer, \
            _Encoder(tmp, width, height, fps, slots=4 if overlap else 1) as enc:
        for frame, k in enumerate(idx):
            img = enc.buffer()
            cameras[frame], framing[frame] = _draw(renderer, run, look, k, width, height, trail_s, decor, img)
            enc.send(img)
    return {"frames": len(idx), "width": width, "height": height, "fps": fps, "gl": gl, "samples": idx,
            "cameras": cameras, "lookat": framing[:, :3], "distance": framing[:, 3]}


def _frame_samples(run, speed: float, fps: float, max_frames) -> np.ndarray:
    """The log sample each frame shows."""
    n_frames = int(np.floor(float(run.t[-1]) / speed * fps)) + 1
    if max_frames is not None:
        n_frames = min(n_frames, max_frames)
    return np.searchsorted(run.t, np.arange(n_frames) * speed / fps - 1e-12).clip(0, len(run.t) - 1)


def _video_scene(run):
    """The run's scene (model, data) and what every frame looks with: a dict of the camera, the
    colours, the edges and the agents' rows."""
    import mujoco

    from dacdr.testbed.scene import build_scene

    cfg = run.config
    sc = cfg.get("spacecraft", {})
    agents, leaders = list(run.agents), list(run.leaders)
    scene = build_scene(agents, leaders, mass=sc.get("mass", 1.0), inertia=sc.get("inertia", [0.1, 0.1, 0.1]),
                        physics_dt=1e-3, materials=3 * len(agents) <= 999)
    m = scene.model
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.azimuth, cam.elevation = AZIMUTH, ELEVATION
    row = {a: k for k, a in enumerate(agents)}
    edges = np.array([[row[j], row[i]] for i, j in cfg["graph"]["edges"]], int).reshape(-1, 2)  # sender, receiver
    lead = np.array([a in leaders for a in agents])
    look = {"cam": cam, "edges": edges, "quat": run.extra.get("quat"), "fovy": float(m.vis.global_.fovy),
            "extent": float(m.stat.extent), "model": m, "data": scene.data,
            "colours": np.where(lead[:, None], [0.95, 0.75, 0.15, 1.0], [0.8, 0.8, 0.9, 1.0]).astype(np.float32),
            "trail_colours": np.where(lead[:, None], [0.95, 0.75, 0.15, 0.7], [0.8, 0.8, 0.9, 0.5]).astype(np.float32)}
    return m, scene.data, look


_EDGE_RGBA = np.array([0.3, 0.7, 1.0, 0.9], np.float32)


def _draw(renderer, run, look, k: int, width: int, height: int, trail_s: float, decor, img):
    """Draw log sample ``k`` into ``img`` (height, width, 3); returns the camera as the renderer
    used it and the framing asked of it (lookat, distance)."""
    import mujoco

    m, d, cam = look["model"], look["data"], look["cam"]
    n_agents = len(run.agents)
    drawn = run.layout.get("positions")              # (None, a log without it: the first three)
    pos = drawn_positions(run.x[k], drawn)
    d.qpos.reshape(n_agents, 7)[:, :3] = pos
    d.qpos.reshape(n_agents, 7)[:, 3:] = look["quat"][k] if look["quat"] is not None else [1.0, 0.0, 0.0, 0.0]
    mujoco.mj_kinematics(m, d)
    at, dist = frame_formation(pos, fovy=look["fovy"], aspect=width / height)
    cam.lookat[:] = at
    cam.distance = dist
    # the clipping planes around the formation (MuJoCo's are in units of the extent)
    depth = float(np.max(np.abs((pos - at) @ camera_axes(AZIMUTH, ELEVATION)[0]))) + BODY_RADIUS
    m.vis.map.znear = max(0.01, 0.5 * (dist - depth)) / look["extent"]
    m.vis.map.zfar = 2.0 * (dist + depth) / look["extent"]
    renderer.update_scene(d, camera=cam)
    scn = renderer.scene
    camera = _gl_camera(scn)
    lw = max(1.0, width / 320)
    r = MARKER * dist
    per_pixel = 2.0 * dist * math.tan(math.radians(look["fovy"]) / 2) / height      # m at the formation's depth
    head = width / 50 * per_pixel                                                  # an arrowhead's stroke
    E = look["edges"]
    # trails: up to 20 segments each, fewer where the scene's geoms would not hold every
    # agent's (1000 spacecraft), so that no agent's trail is left out
    room = scn.maxgeom - scn.ngeom - (n_agents if r > 0.1 else 0) - 3 * len(E)      # an edge: a line, its arrowhead
    segments = min(20, max(0, room) // n_agents)
    lo = max(0, k - int(trail_s / max(run.t[1] - run.t[0], 1e-9)))
    hist = drawn_positions(run.x[lo:k + 1:max(1, -(-(k + 1 - lo) // max(segments, 1)))], drawn)
    if decor is not None:
        if r > 0.1:                                  # markers once a hull is a few pixels
            decor.spheres(pos, r, look["colours"])
        decor.lines(pos[E[:, 0]], pos[E[:, 1]], lw, _EDGE_RGBA)
        if len(E):
            decor.lines(*_arrowheads(pos, E, dist, head), lw, _EDGE_RGBA)
        if segments > 0 and len(hist) > 1:           # agent by agent, segment by segment
            frm = hist[:-1].transpose(1, 0, 2).reshape(-1, 3)
            to = hist[1:].transpose(1, 0, 2).reshape(-1, 3)
            decor.lines(frm, to, lw, np.repeat(look["trail_colours"], len(hist) - 1, axis=0))
    else:
        _draw_one_by_one(scn, pos, r, E, hist if segments > 0 else hist[:1], lw, look, dist, head)
    renderer.render(out=img)
    _stamp_text(img, f"t = {run.t[k]:.2f} s", scale=max(2, height // 160))
    _scale_bar(img, per_pixel, scale=max(2, height // 160))
    return camera, (*at, dist)


def _draw_one_by_one(scn, pos, r, E, hist, lw, look, dist, head) -> None:
    """The overlays as MuJoCo's own calls make them, geom by geom (what :class:`_Decor` writes in bulk)."""
    import mujoco

    def add(kind, size, at, rgba):
        if scn.ngeom >= scn.maxgeom:
            return None
        g = scn.geoms[scn.ngeom]
        mujoco.mjv_initGeom(g, kind, size, at, np.eye(3).ravel(), rgba)
        _as_decor(g)
        scn.ngeom += 1
        return g

    if r > 0.1:
        for a in range(len(pos)):
            add(mujoco.mjtGeom.mjGEOM_SPHERE, np.array([r, r, r]), pos[a], look["colours"][a])
    for sender, receiver in E:
        g = add(mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), _EDGE_RGBA)
        if g is not None:
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, lw, pos[sender], pos[receiver])
    if len(E):
        for frm, to in zip(*_arrowheads(pos, E, dist, head)):
            g = add(mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), _EDGE_RGBA)
            if g is not None:
                mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, lw, frm, to)
    for a in range(len(pos)):
        for s in range(len(hist) - 1):
            g = add(mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), look["trail_colours"][a])
            if g is not None:
                mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, lw, hist[s, a], hist[s + 1, a])


class _Encoder:
    """H.264 through the ffmpeg of imageio-ffmpeg, fed from a thread: :meth:`buffer` gives a free
    frame buffer (of ``slots``), :meth:`send` queues it, and the thread writes it to ffmpeg's pipe
    (without the interpreter lock) while the next frame is drawn.  With one slot every frame
    waits for its own write: one at a time."""

    def __init__(self, path, width: int, height: int, fps: float, slots: int):
        import queue
        import threading

        import imageio_ffmpeg

        # macro_block_size 2: even sizes pass unchanged (16 would pad 1080 to 1088)
        self.writer = imageio_ffmpeg.write_frames(str(path), (width, height), fps=fps, codec="libx264", quality=7,
                                                  macro_block_size=2, ffmpeg_log_level="error")
        self.path = path
        self.free, self.full = queue.Queue(), queue.Queue()
        for _ in range(slots):
            self.free.put(np.empty((height, width, 3), np.uint8))
        self.error = None
        self.thread = threading.Thread(target=self._feed, name="dacdr-video-encoder", daemon=True)

    def __enter__(self):
        self.writer.send(None)
        self.thread.start()
        return self

    def _feed(self):
        while True:
            img = self.full.get()
            if img is None:
                return
            try:
                if self.error is None:
                    self.writer.send(img)
            except BaseException as exc:          # reported by the drawing thread at its next frame
                self.error = exc
            self.free.put(img)

    def buffer(self) -> np.ndarray:
        img = self.free.get()
        if self.error is not None:
            raise self.error
        return img

    def send(self, img) -> None:
        self.full.put(img)

    def __exit__(self, *exc):
        self.full.put(None)
        self.thread.join()
        self.writer.close()
        if self.error is not None and exc[0] is None:
            raise self.error
        if exc[0] is None and not (Path(self.path).is_file() and Path(self.path).stat().st_size > 0):
            raise RunError(f"ffmpeg wrote no video to {self.path}")
        return False
