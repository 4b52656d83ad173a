"""Benchmark: logging overhead, JSON vs protobuf encoding, and rendering throughput.

Prints, from one run:

* the time the paper's case 2 on mujoco spends writing its streaming log at 100 Hz, timed
  inside the run, as a share of the rest of the run and of its stepping alone (from the
  first sample on, without building the scene), at 5 followers (40 s) and at 1000
  followers (a short horizon), beside the same run with logging off;
* the cost and size of one /tf sample (foxglove.FrameTransforms) encoded as JSON (as dicts,
  and from the template dacdr writes with: the same bytes) and as protobuf
  (foxglove-schemas-protobuf), when that package is installed;
* offscreen rendering throughput at 640x480 in frames/s (render only, and render + H.264).

    python benchmarks/bench_logging.py [--horizon-1000 0.3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from dacdr.assets import find_experiment
from dacdr.config import load_experiment, parse_experiment
from dacdr.foxglove import FrameTransformsEncoder, frame_transforms
from dacdr.graphs import random_digraph
from dacdr.runlog import RunWriter, load_run
from dacdr.runner import simulate
from dacdr.setup import build_setup


def _writer(path, setup):
    g = setup.graph
    layout = {"agents": list(g.agents), "leaders": list(g.leaders), "followers": list(g.followers),
              "edges": [list(e) for e in g.edges]}
    return RunWriter(path, config_toml=setup.experiment.to_toml(), design=setup.design.to_dict(), layout=layout)


def overhead(label, setup):
    """The time the run spends writing its log, timed inside the run (one run, no run-to-run
    noise), beside a run with logging off (whose wall time differs by noise and warm-up too)."""
    t0 = time.perf_counter()
    simulate(setup)
    off = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        w = _writer(Path(tmp) / "run.mcap", setup)
        spent, first = [0.0], []

        def sink(t, sample):
            t1 = time.perf_counter()
            if not first:
                first.append(t1)            # the first sample: the scene is built, stepping starts
            w.write_sample(t, sample)
            spent[0] += time.perf_counter() - t1

        t0 = time.perf_counter()
        simulate(setup, sink=sink)
        t1 = time.perf_counter()
        w.close()
        spent[0] += time.perf_counter() - t1
        on = time.perf_counter() - t0
        stepping = t1 - first[0]
        size = (Path(tmp) / "run.mcap").stat().st_size
    print(f"{label:44s} log writes {spent[0]:6.2f} s of the run's {on:6.2f} s: {100 * spent[0] / (on - spent[0]):5.1f} % "
          f"on top ({100 * spent[0] / (stepping - spent[0]):5.1f} % on top of its stepping alone, {stepping:5.2f} s from "
          f"the first sample) | {w.samples} samples, {spent[0] / w.samples * 1e3:.3f} ms each | {size / 1e6:.1f} MB "
          f"| logging off {off:6.2f} s", flush=True)


def big_setup(N, horizon):
    g = random_digraph(N, extra_in_degree=2, seed=0, window=10)
    rng = np.random.default_rng(0)
    doc = {"experiment": {"name": f"log-{N}", "duration": horizon, "plant": "mujoco", "log_rate": 100.0},
           "dynamics": {"model": "hill"}, "graph": {"leaders": [0], "edges": [list(e) for e in g.edges]},
           "disturbance": {"omega": rng.uniform(0.5, 2.5, N).tolist()},
           "protocol": {"kind": "adaptive", "c": 14 / 17}}
    return build_setup(parse_experiment(doc).resolve())


def encodings():
    try:
        from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    except ImportError:
        print("protobuf: foxglove-schemas-protobuf not installed; JSON only")
        FrameTransforms = None
    for N in (5, 1000):
        agents = list(range(N + 1))
        x = np.random.default_rng(0).normal(size=(N + 1, 6))
        q = np.tile([1.0, 0, 0, 0], (N + 1, 1))
        reps = 200 if N < 100 else 20
        t0 = time.perf_counter()
        for _ in range(reps):
            js = frame_transforms(0.5, agents, x, q)
        tj = (time.perf_counter() - t0) / reps
        enc = FrameTransformsEncoder(agents)
        t0 = time.perf_counter()
        for _ in range(reps):
            jt = enc(0.5, x, q)
        tt = (time.perf_counter() - t0) / reps
        assert jt == js
        line = (f"/tf sample, {N + 1:5d} agents: JSON as dicts {tj * 1e3:7.3f} ms, from the template (what the log "
                f"writes, the same bytes) {tt * 1e3:7.3f} ms ({tj / tt:4.1f}x), {len(js):8d} B")
        tj = tt
        if FrameTransforms is not None:
            t0 = time.perf_counter()
            for _ in range(reps):
                msg = FrameTransforms()
                for k, a in enumerate(agents):
                    tf = msg.transforms.add()
                    tf.timestamp.FromNanoseconds(500_000_000)
                    tf.parent_frame_id, tf.child_frame_id = "world", f"agent_{a}"
                    tf.translation.x, tf.translation.y, tf.translation.z = x[k, :3]
                    tf.rotation.w, tf.rotation.x, tf.rotation.y, tf.rotation.z = q[k]
                pb = msg.SerializeToString()
            tp = (time.perf_counter() - t0) / reps
            line += f" | protobuf {tp * 1e3:7.3f} ms, {len(pb):8d} B  (JSON/protobuf time {tj / tp:4.2f}x, " \
                    f"size {len(js) / len(pb):4.2f}x before zstd)"
        print(line, flush=True)


def rendering(run_dir):
    from dacdr.render import render_run
    run = load_run(run_dir)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        info = render_run(run, Path(tmp) / "v.mp4", width=640, height=480, max_frames=120)
        dt = time.perf_counter() - t0
    print(f"rendering 640x480 (EGL {info['gl']}), render + H.264: {info['frames'] / dt:6.1f} frames/s "
          f"({info['frames']} frames, scene build included)")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon-1000", type=float, default=0.3)
    args = ap.parse_args()
    case2 = load_experiment(find_experiment("paper/case2")).resolve(plant="mujoco")
    overhead("paper case 2 on mujoco, 5 followers, 40 s", build_setup(case2))
    overhead(f"random digraph, 1000 followers, {args.horizon_1000:g} s", big_setup(1000, args.horizon_1000))
    encodings()
    with tempfile.TemporaryDirectory() as tmp:
        from dacdr.runner import run_experiment
        out = run_experiment(case2, Path(tmp) / "r", duration=8.0, figures=False)
        rendering(out)


if __name__ == "__main__":
    main()
