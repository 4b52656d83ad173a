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

__all__ = ["render_run", "check_video_options"]


def check_video_options(*, width: int = 640, height: int = 480, fps: float = 30.0, speed: float = 4.0) -> None:
    """Raise :class:`ConfigError` unless the frame size is even and positive (H.264 in 4:2:0, which
    players expect, needs even sizes; the frames are not resized) and fps and speed are finite
    and positive.  Cheap: run it before a run whose video is rendered at its end."""
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0 or v % 2:
            raise ConfigError(f"video {name} should be an even positive number of pixels (H.264 4:2:0 needs even "
                              f"frame sizes): got {v!r}")
    for name, v in (("fps", fps), ("speed", speed)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not (math.isfinite(v) and v > 0):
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
        ``frames``, ``width``, ``height``, ``fps``, ``gl`` (the backend).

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
                        physics_dt=1e-3)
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
    cam.azimuth, cam.elevation = 120.0, -25.0
    look, dist = None, None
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
                    centre = pos.mean(axis=0)
                    extent = max(2.0, float(np.max(np.linalg.norm(pos - centre, axis=1))))
                    look = centre if look is None else 0.8 * look + 0.2 * centre         # smoothed camera
                    dist = 3.0 * extent if dist is None else 0.9 * dist + 0.1 * 3.0 * extent
                    cam.lookat[:] = look
                    cam.distance = dist
                    renderer.update_scene(d, camera=cam)
                    scn = renderer.scene
                    lw = max(1.0, width / 320)
                    for i, j in edges:                                               # sender j -> receiver i
                        if scn.ngeom >= scn.maxgeom:
                            break
                        g = scn.geoms[scn.ngeom]
                        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3),
                                            np.eye(3).ravel(), np.array([0.3, 0.7, 1.0, 0.9], np.float32))
                        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, lw, pos[row[j]], pos[row[i]])
                        scn.ngeom += 1
                    lo = max(0, k - int(trail_s / max(run.t[1] - run.t[0], 1e-9)))
                    hist = run.x[lo:k + 1:max(1, (k + 1 - lo) // 20), :, :3]
                    for a in range(n_agents):                                          # trails
                        colour = np.array([0.95, 0.75, 0.15, 0.7] if agents[a] in leaders else [0.8, 0.8, 0.9, 0.5],
                                          np.float32)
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
    return {"frames": frames, "width": width, "height": height, "fps": fps, "gl": gl}
