"""The video's camera keeps every agent in view, in every frame.

Each frame's camera is the renderer's own (the two ``mjvGLCamera`` of its scene after
``mjv_updateScene``, averaged as MuJoCo renders a mono frame); every agent's logged position at
that frame is projected through it and must land inside the picture, in front of the camera.
The projection itself is checked against the rendered pixels: where it puts a spacecraft, the
frame is not the background.
"""

import numpy as np
import pytest

pytest.importorskip("mujoco")

from dacdr.config import load_experiment  # noqa: E402
from dacdr.overrides import parse_set  # noqa: E402
from dacdr.render import render_run, project  # noqa: E402
from dacdr.runlog import load_run  # noqa: E402
from dacdr.runner import run_experiment  # noqa: E402

EXPERIMENTS = __import__("pathlib").Path(__file__).resolve().parents[1] / "experiments"
W, H = 160, 120


def _inside(run, info):
    """The largest |offset from the centre| / half-frame over every agent of every frame, and
    the nearest depth (m)."""
    worst, nearest = 0.0, np.inf
    for k, cam in zip(info["samples"], info["cameras"]):
        uv, z = project(cam, run.x[k, :, :3], W, H)
        nearest = min(nearest, float(z.min()))
        worst = max(worst, float(np.max(np.abs(uv - [W / 2, H / 2]) / [W / 2, H / 2])))
    return worst, nearest


def _frames(path):
    import imageio_ffmpeg
    gen = imageio_ffmpeg.read_frames(str(path))
    next(gen)
    return [np.frombuffer(f, np.uint8).reshape(H, W, 3) for f in gen]


def _run(tmp_path, path, sets=()):
    out = tmp_path / "run"
    run_experiment(load_experiment(path, [parse_set(s) for s in sets]), out, figures=False)
    return load_run(out)


def _big(tmp_path):
    """A 1000-follower random digraph on linear-sampled, 0.25 s."""
    from conftest import big_experiment
    from dacdr.tomlio import dumps_toml
    (tmp_path / "big.toml").write_text(dumps_toml(big_experiment(0.25)[0]))
    return _run(tmp_path, tmp_path / "big.toml")


CASES = {
    "case1": lambda tmp, paper_run: paper_run("case1", "mujoco"),
    "case2": lambda tmp, paper_run: paper_run("case2", "mujoco"),
    "containment": lambda tmp, paper_run: paper_run("containment", "mujoco"),
    "robustness/switching": lambda tmp, paper_run: _run(tmp, EXPERIMENTS / "robustness" / "switching.toml"),
    # an orbit experiment: case 2 on the exact two-body orbit, 577 m off the reference, e = 0.1
    "orbit": lambda tmp, paper_run: _run(tmp, EXPERIMENTS / "paper" / "case2.toml", [
        "dynamics.eta0=7e-4", 'orbit.gravity="two-body"', "orbit.eccentricity=0.1",
        "initial.offset=[577.35, 577.35, 577.35, 0.808, 0.0, 0.0]"]),
    "1000 followers": lambda tmp, paper_run: _big(tmp),
}


@pytest.mark.parametrize("case", list(CASES))
def test_every_agent_is_inside_every_frame(tmp_path, paper_run, case):
    """Every agent, projected with each frame's own camera, lies inside 80 % of the half-frame
    (the framing's margin, less the spacecraft's size) and in front of the camera, in every
    frame; the camera moves smoothly: from one frame to the next its distance changes by at most
    a quarter, and no agent moves across more than a tenth of the picture."""
    run = CASES[case](tmp_path, paper_run)
    speed = 1.0 if case == "1000 followers" else 4.0                   # 8 frames of the 0.25 s
    info = render_run(run, tmp_path / "v.mp4", width=W, height=H, speed=speed)
    assert info["frames"] == len(info["cameras"]) == int(np.floor(run.t[-1] / speed * 30)) + 1
    worst, nearest = _inside(run, info)
    assert worst < 0.8 and nearest > 0, (worst, nearest)
    dist, look = info["distance"], info["lookat"]
    # the renderer's camera is where the framing put it: lookat - distance * forward
    np.testing.assert_allclose(info["cameras"][:, :3], look - dist[:, None] * info["cameras"][:, 3:6],
                               rtol=1e-5, atol=1e-4 * dist.max())
    assert dist.min() >= 5.0 - 1e-9                                   # the minimum distance
    assert np.all(np.abs(np.diff(dist)) <= 0.25 * dist[:-1]), np.max(np.abs(np.diff(dist)) / dist[:-1])
    # no jumps: from one frame to the next no agent moves across more than a tenth of the picture
    uv = np.stack([project(cam, run.x[k, :, :3], W, H)[0] for k, cam in zip(info["samples"], info["cameras"])])
    jump = np.max(np.abs(np.diff(uv, axis=0)) / [W, H])
    assert jump <= 0.1, jump


def test_the_projection_lands_on_the_rendered_spacecraft(tmp_path, mujoco_run):
    """At t = 0 of case 2 (spacecraft metres apart), the pixels around every agent's projected
    position are brighter than the black background around the frame's edges."""
    run = load_run(mujoco_run)
    info = render_run(run, tmp_path / "v.mp4", width=W, height=H, speed=4.0, max_frames=1)
    frame = _frames(tmp_path / "v.mp4")[0].astype(int).sum(axis=2)
    uv, _ = project(info["cameras"][0], run.x[info["samples"][0], :, :3], W, H)
    background = np.median(np.concatenate([frame[-5:].ravel(), frame[:, -5:].ravel()]))
    for u, v in uv:
        patch = frame[max(0, int(v) - 2):int(v) + 3, max(0, int(u) - 2):int(u) + 3]
        assert patch.max() > background + 60, (u, v, patch.max(), background)


_GEOM_FIELDS = ("type", "dataid", "objtype", "objid", "category", "matid", "texid", "texuniform", "texcoord", "segid",
                "emission", "specular", "shininess", "reflectance", "transparent", "castshadow", "label", "camdist",
                "modelrbound")


def test_decor_layout_is_found_every_time():
    """The layout of ``mjvGeom`` is found on every try, and the same, even where the memory of a
    new probe held the probe's own marks before: a new scene's geoms are not zeroed, and memory
    freed by an earlier probe, its marks still in it, once made a try fail (seen in CI; 3 of 3000
    tries in one process). Here two scenes whose every geom holds the marks are freed before each
    of 1500 tries (without the probe's zeroing of its window, a try in the first few hundred fails)."""
    import mujoco
    from dacdr.render import _Decor

    m = mujoco.MjModel.from_xml_string("<mujoco/>")
    scn = mujoco.MjvScene(m, maxgeom=10)
    first = _Decor.make(scn)
    assert first is not None, "the layout of mjvGeom was not found"
    marks = getattr(_Decor, "_MARKS", (1000,))
    for k in range(1500):
        poison = [mujoco.MjvScene(m, maxgeom=3) for _ in range(2)]
        for j, p in enumerate(poison):
            mark = marks[(k + j) % len(marks)]
            for g in p.geoms:
                for i, name in enumerate(getattr(_Decor, "_INTS", ())):
                    setattr(g, name, mark + i)
        del poison, p, g
        d = _Decor.make(scn)
        assert d is not None, f"the layout of mjvGeom was not found on try {k + 1}"
        assert d.raw.shape == first.raw.shape and _address(d.size) == _address(first.size)
        assert _address(d.rgba) == _address(first.rgba) and _address(d.mat) == _address(first.mat)


def _address(a):
    return a.__array_interface__["data"][0]


def test_bulk_decor_is_what_mujoco_writes():
    """Lines and spheres written in bulk (one geom made by MuJoCo, copied, then its size, position,
    orientation and colour written as arrays) are, field by field, what ``mjv_initGeom`` and
    ``mjv_connector`` make of each (and the decor fields they leave as they were): along +z,
    along -z, of length zero, and random ones."""
    import mujoco
    from dacdr.render import _Decor, _as_decor

    m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    rng = np.random.default_rng(3)
    frm = rng.normal(size=(40, 3)) * 50
    to = frm + rng.normal(size=(40, 3)) * 20
    to[0] = frm[0] + [0, 0, 7.0]            # along +z
    to[1] = frm[1] + [0, 0, -3.0]           # along -z
    to[2] = frm[2]                          # zero length
    rgba = rng.uniform(size=(40, 4)).astype(np.float32)
    rgba[:, 3] = np.minimum(rgba[:, 3], 0.99)          # the lines all transparent
    opaque = rng.uniform(size=(5, 4)).astype(np.float32)
    opaque[:, 3] = 1.0                                  # the markers opaque
    bulk, ref = mujoco.MjvScene(m, maxgeom=100), mujoco.MjvScene(m, maxgeom=100)
    decor = _Decor.make(bulk)
    assert decor is not None, "the layout of mjvGeom was not found"
    decor.spheres(frm[:5], 0.7, opaque)
    decor.lines(frm, to, 2.0, rgba)
    for a in range(5):
        mujoco.mjv_initGeom(ref.geoms[ref.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, np.array([0.7] * 3), frm[a],
                            np.eye(3).ravel(), opaque[a])
        _as_decor(ref.geoms[ref.ngeom])
        ref.ngeom += 1
    for a in range(40):
        g = ref.geoms[ref.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.eye(3).ravel(), rgba[a])
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, 2.0, frm[a], to[a])
        _as_decor(g)
        ref.ngeom += 1
    assert bulk.ngeom == ref.ngeom == 45
    for i in range(45):
        a, b = bulk.geoms[i], ref.geoms[i]
        for name in _GEOM_FIELDS:
            assert getattr(a, name) == getattr(b, name), (i, name)
        for name in ("size", "pos", "rgba", "texrepeat"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=f"{i} {name}")
        np.testing.assert_allclose(a.mat, b.mat, rtol=0, atol=2e-7, err_msg=str(i))
    # a batch larger than the room left: as many as fit, the scene's count at its maxgeom
    decor.lines(frm, to, 2.0, rgba)
    decor.lines(frm, to, 2.0, rgba)
    assert bulk.ngeom == 100


def test_overlapped_frames_are_those_drawn_one_at_a_time(tmp_path, mujoco_run):
    """Case 2 rendered with the overlap (a thread feeding the encoder, overlays in bulk) and one
    frame at a time with MuJoCo's own calls for every overlay geom: the decoded frames agree
    within the encoder's noise, and the frames move (the comparison is not of blank frames)."""
    run = load_run(mujoco_run)
    a = render_run(run, tmp_path / "a.mp4", width=W, height=H, speed=1.0, max_frames=40)
    b = render_run(run, tmp_path / "b.mp4", width=W, height=H, speed=1.0, max_frames=40, overlap=False)
    fa, fb = _frames(tmp_path / "a.mp4"), _frames(tmp_path / "b.mp4")
    assert len(fa) == len(fb) == a["frames"] == b["frames"] == 40
    np.testing.assert_array_equal(a["cameras"], b["cameras"])
    for k, (x, y) in enumerate(zip(fa, fb)):
        diff = np.abs(x.astype(int) - y.astype(int))
        assert diff.mean() < 0.5 and diff.max() <= 24, (k, diff.mean(), diff.max())
    assert np.abs(fa[0].astype(int) - fa[-1].astype(int)).mean() > 1.0


def test_each_edge_has_an_arrowhead_at_its_receiver():
    """An edge's arrowhead: two strokes from a tip on the edge, just outside the receiver's body
    (or its marker, seen from far), back towards the sender, HEAD degrees either side of the edge
    and in the picture's plane (the two ends differ across the view, not along it); a stroke is
    at most a quarter of its edge, and an edge of no length has a head of no length."""
    from dacdr.render import AZIMUTH, BODY_RADIUS, ELEVATION, HEAD, MARKER, _arrowheads, camera_axes
    rng = np.random.default_rng(7)
    pos = rng.uniform(-20.0, 20.0, (6, 3))
    pos[5] = pos[4]                                              # two agents on top of each other
    E = np.array([[0, 1], [1, 2], [3, 0], [2, 4], [4, 5]])        # (sender, receiver)
    fwd = camera_axes(AZIMUTH, ELEVATION)[0]
    for dist, stroke in ((10.0, 0.8), (2000.0, 30.0)):
        frm, to = _arrowheads(pos, E, dist, stroke)
        size = max(BODY_RADIUS, MARKER * dist)
        for e, (s, r) in enumerate(E):
            edge = pos[r] - pos[s]
            length = np.linalg.norm(edge)
            tip, a, b = frm[e], to[e], to[len(E) + e]
            np.testing.assert_array_equal(frm[len(E) + e], tip)
            if length == 0:
                np.testing.assert_allclose([a, b], [pos[r], pos[r]], atol=1e-12)
                continue
            u = edge / length
            h = min(stroke, 0.25 * length)
            np.testing.assert_allclose(tip, pos[r] - u * min(size, 0.5 * length), atol=1e-9)
            for end in (a, b):
                np.testing.assert_allclose(np.linalg.norm(end - tip), h, rtol=1e-9)
                np.testing.assert_allclose((end - tip) @ u, -h * np.cos(np.radians(HEAD)), rtol=1e-9)
            np.testing.assert_allclose((a - b) @ fwd, 0.0, atol=1e-9)       # across the picture
            np.testing.assert_allclose((a - tip) + (b - tip), -2 * h * np.cos(np.radians(HEAD)) * u, atol=1e-9)


def test_the_scale_bar_is_as_long_as_its_metres_at_the_formations_depth(tmp_path, mujoco_run):
    """The bar at the bottom left of a frame is as many pixels long as a round number of metres
    (1, 2 or 5 x 10^k) at the depth the camera looks at: that length measured by projecting two
    points that far apart across the view through the frame's own camera."""
    run = load_run(mujoco_run)
    w, h = 320, 240
    info = render_run(run, tmp_path / "v.mp4", width=w, height=h, speed=4.0, max_frames=1)
    import imageio_ffmpeg
    gen = imageio_ffmpeg.read_frames(str(tmp_path / "v.mp4"))
    next(gen)
    frame = np.frombuffer(next(gen), np.uint8).reshape(h, w, 3).astype(int).sum(axis=2)
    rows = frame[h - 40:, :w // 2] > 600                            # white: the bar and its label
    runs = [np.diff(np.flatnonzero(np.diff(np.concatenate([[0], r, [0]]))))[::2] for r in rows.astype(int)]
    bar = max(int(r.max()) for r in runs if len(r))                 # the bar: the longest white run of a row
    cam, at = info["cameras"][0], info["lookat"][0]
    right = np.cross(cam[3:6], cam[6:9])
    uv, _ = project(cam, np.array([at - right / 2, at + right / 2]), w, h)
    per_metre = float(np.linalg.norm(uv[1] - uv[0]))
    metres = bar / per_metre
    k = np.floor(np.log10(metres))
    lead = metres / 10 ** k
    assert min(abs(lead - c) / c for c in (1.0, 2.0, 5.0, 10.0)) < 0.06, (bar, per_metre, metres)
