"""Offscreen video of a run, rendered from its logged states (never during the physics loop).

``MUJOCO_GL`` is chosen before mujoco is imported: EGL when libEGL is present, OSMesa as
the fallback, and a clear error naming both when neither is.  Frames show the spacecraft
(leaders gold with red markers, followers grey), the communication graph as lines from
sender to receiver, short trails, the sim time, and a camera that keeps the formation in
view.  They are encoded to H.264 MP4 by the ffmpeg that imageio-ffmpeg carries.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from dacdr.errors import ConfigError, RunError
from dacdr.files import replacing
from dacdr.gl import select_gl
from dacdr.readers import is_number, is_integer

__all__ = ["render_run", "check_video_options", "frame_formation", "camera_axes", "project"]

AZIMUTH, ELEVATION = 120.0, -25.0      # the camera's direction, degrees (MuJoCo's free camera)
MIN_DISTANCE = 5.0                     # m: the closest the camera comes (a converged formation)
MARGIN = 0.8                           # of the half-frame the formation may fill
BODY_RADIUS = 0.85                     # m: a spacecraft's bounding sphere (hull and panels)
MARKER = 0.006                         # marker radius per metre of camera distance (a few pixels)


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


# a 5x7 bitmap font for the time stamp ("t = 12.34 s")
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


def render_run(run, path, *, width: int = 640, height: int = 480, fps: float = 30.0, speed: float = 4.0,
               trail_s: float = 3.0, max_frames: int | None = None) -> dict:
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

    The video is written beside ``path`` under a hidden name and renamed when complete, so a
    failure leaves no file and an existing video at ``path`` stays until the new one replaces it.
    """
    check_video_options(width=width, height=height, fps=fps, speed=speed)
    path = Path(path)
    if path.is_dir():
        raise RunError(f"the video path {path} is a directory; give a file name such as {path / 'video.mp4'}")
    gl = select_gl()
    import mujoco
    import imageio_ffmpeg

    from dacdr.testbed.scene import build_scene

    cfg = run.config
    sc = cfg.get("spacecraft", {})
    agents, leaders = list(run.agents), list(run.leaders)
    scene = build_scene(agents, leaders, mass=sc.get("mass", 1.0), inertia=sc.get("inertia", [0.1, 0.1, 0.1]),
                        physics_dt=1e-3, materials=3 * len(agents) <= 999)
    m, d = scene.model, scene.data
    edges = cfg["graph"]["edges"]
    row = {a: k for k, a in enumerate(agents)}
    t_end = float(run.t[-1])
    n_frames = int(np.floor(t_end / speed * fps)) + 1
    if max_frames is not None:
        n_frames = min(n_frames, max_frames)
    t_frames = np.arange(n_frames) * speed / fps
    idx = np.searchsorted(run.t, t_frames - 1e-12).clip(0, len(run.t) - 1)
    quat = run.extra.get("quat")
    n_agents = len(agents)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.azimuth, cam.elevation = AZIMUTH, ELEVATION
    fovy, extent = float(m.vis.global_.fovy), float(m.stat.extent)
    colours = np.array([[0.95, 0.75, 0.15, 1.0] if a in leaders else [0.8, 0.8, 0.9, 1.0] for a in agents],
                       np.float32)
    trail_colours = np.array([[0.95, 0.75, 0.15, 0.7] if a in leaders else [0.8, 0.8, 0.9, 0.5] for a in agents],
                             np.float32)
    cameras, framing = np.zeros((len(idx), 14)), np.zeros((len(idx), 4))
    m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), width)       # the framebuffer fits the frame
    m.vis.global_.offheight = max(int(m.vis.global_.offheight), height)
    try:
        renderer = mujoco.Renderer(m, height, width)
    except Exception as exc:
        raise RunError(f"cannot create a {width}x{height} offscreen renderer with MUJOCO_GL={gl}: "
                       + " ".join(str(exc).split())) from None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        renderer.close()
        raise RunError(f"cannot create the folder of {path}: {exc.strerror}") from None
    frames = 0
    with replacing(path, what="the video", suffix=path.suffix or ".mp4") as tmp:
        # macro_block_size 2: even sizes pass unchanged (16 would pad 1080 to 1088)
        writer = imageio_ffmpeg.write_frames(str(tmp), (width, height), fps=fps, codec="libx264", quality=7,
                                             macro_block_size=2, ffmpeg_log_level="error")
        try:
            with renderer:
                writer.send(None)
                for k in idx:
                    pos = run.x[k, :, :3]
                    d.qpos.reshape(n_agents, 7)[:, :3] = pos
                    d.qpos.reshape(n_agents, 7)[:, 3:] = quat[k] if quat is not None else [1.0, 0.0, 0.0, 0.0]
                    mujoco.mj_kinematics(m, d)
                    look, dist = frame_formation(pos, fovy=fovy, aspect=width / height)
                    cam.lookat[:] = look
                    cam.distance = dist
                    # the clipping planes around the formation (MuJoCo's are in units of the extent)
                    depth = float(np.max(np.abs((pos - look) @ camera_axes(AZIMUTH, ELEVATION)[0]))) + BODY_RADIUS
                    m.vis.map.znear = max(0.01, 0.5 * (dist - depth)) / extent
                    m.vis.map.zfar = 2.0 * (dist + depth) / extent
                    renderer.update_scene(d, camera=cam)
                    scn = renderer.scene
                    cameras[frames] = _gl_camera(scn)
                    framing[frames] = (*look, dist)
                    lw = max(1.0, width / 320)
                    r = MARKER * dist
                    if r > 0.1:                                  # markers once a hull is a few pixels
                        for a in range(n_agents):
                            if scn.ngeom >= scn.maxgeom:
                                break
                            mujoco.mjv_initGeom(scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                                                np.array([r, r, r]), pos[a], np.eye(3).ravel(), colours[a])
                            scn.ngeom += 1
                    for i, j in edges:                                               # sender j -> receiver i
                        if scn.ngeom >= scn.maxgeom:
                            break
                        g = scn.geoms[scn.ngeom]
                        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3),
                                            np.eye(3).ravel(), np.array([0.3, 0.7, 1.0, 0.9], np.float32))
                        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, lw, pos[row[j]], pos[row[i]])
                        scn.ngeom += 1
                    # trails: up to 20 segments each, fewer where the scene's geoms would not hold
                    # every agent's (1000 spacecraft), so that no agent's trail is left out
                    segments = min(20, (scn.maxgeom - scn.ngeom) // n_agents)
                    lo = max(0, k - int(trail_s / max(run.t[1] - run.t[0], 1e-9)))
                    hist = run.x[lo:k + 1:max(1, -(-(k + 1 - lo) // max(segments, 1))), :, :3]
                    for a in range(n_agents if segments > 0 else 0):
                        colour = trail_colours[a]
                        for s in range(len(hist) - 1):
                            if scn.ngeom >= scn.maxgeom:
                                break
                            g = scn.geoms[scn.ngeom]
                            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3),
                                                np.eye(3).ravel(), colour)
                            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, lw, hist[s, a], hist[s + 1, a])
                            scn.ngeom += 1
                    img = renderer.render().copy()
                    _stamp_text(img, f"t = {run.t[k]:.2f} s", scale=max(2, height // 160))
                    writer.send(np.ascontiguousarray(img))
                    frames += 1
        finally:
            writer.close()
        if not (tmp.is_file() and tmp.stat().st_size > 0):
            raise RunError(f"ffmpeg wrote no video to {path}")
    return {"frames": frames, "width": width, "height": height, "fps": fps, "gl": gl, "samples": idx[:frames],
            "cameras": cameras[:frames], "lookat": framing[:frames, :3], "distance": framing[:frames, 3]}
