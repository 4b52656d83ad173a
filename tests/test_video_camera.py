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
    """A 1000-follower random digraph on linear-sampled, 0.5 s."""
    from conftest import big_experiment
    from dacdr.tomlio import dumps_toml
    (tmp_path / "big.toml").write_text(dumps_toml(big_experiment(0.5)[0]))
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
    speed = 2.0 if case == "1000 followers" else 4.0                   # 8 frames of the 0.5 s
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
