"""Benchmark: logging overhead, the live view's cost, Foxglove message cost, rendering throughput.

Prints, from one run:

* the logging overhead of case 2 on mujoco at 100 Hz, at 5 followers (40 s) and at 1000
  followers (a short horizon), two ways: the time the log's writes take, timed inside the run
  (one run, no run-to-run noise), on top of the rest of its stepping; and the stepping time of the
  run with the log written (as ``dacdr run`` writes it, through Foxglove's SDK) against the same
  run with logging off, alternated, medians (from the first sample to the end, the log's close
  included; without the scene build), as the median of the alternated pairs' ratios;
* the floor: the same samples, just after the run, through the least the issue's channels need
  (each JSON series and the typed ``/tf`` a message through the SDK, nothing else), against the
  rest of the run's stepping and the 10 % and 15 % aims;
* where the writes' time goes inside case 2's run: the same run writing only the twelve JSON
  series, only ``/tf``, only ``/scene`` (each timed in the run as above, the chunks' compression
  included);
* the cost of serving ``--live`` with no client connected: the same logged run with and without
  the SDK's WebSocket server on the log's context, alternated;
* the cost of one ``/tf`` and one ``/scene`` message (the SDK's typed messages, built and
  encoded) at 6 and 1001 agents;
* offscreen rendering throughput at 640x480 in frames/s (render + H.264), overlapped and one
  frame at a time (aim: at least 100 overlapped).

    python benchmarks/bench_logging.py [--horizon-1000 0.3] [--repeats 5] [--video-only]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from dacdr.assembly import build_setup
from dacdr.assets import find_experiment
from dacdr.config import load_experiment, parse_experiment
from dacdr.foxglove import FrameTransformsBuilder, SceneBuilder
from dacdr.graphs import random_digraph
from dacdr.runlog import RunWriter, load_run
from dacdr.runner import simulate


def _writer(path, setup, context=None, cls=RunWriter):
    g = setup.graph
    layout = {"agents": list(g.agents), "leaders": list(g.leaders), "followers": list(g.followers),
              "edges": [list(e) for e in g.edges]}
    return cls(path, config_toml=setup.experiment.to_toml(), design=setup.design.to_dict(), layout=layout,
               context=context)


def stepping(setup, *, log=False, live=None, writer=RunWriter, again=False):
    """One run, its log written or not.  Returns (stepping s from the first sample to the end,
    the log's close included; write s timed inside the run; samples; bytes; the median stepping
    between two samples, s; with ``again``, the run's samples written once more by a new writer
    just after the run, s, else None; with ``again``, the same samples through the floor (the
    series and /tf alone, :class:`_Floor`), s, else None)."""
    with tempfile.TemporaryDirectory() as tmp:
        w = _writer(Path(tmp) / "run.mcap", setup, context=live.context if live is not None else None,
                    cls=writer) if log else None
        spent, first, n, gaps, last, kept = [0.0], [], [0], [], [None], []

        def sink(t, sample):
            t1 = time.perf_counter()
            if not first:
                first.append(t1)            # the first sample: the scene is built, stepping starts
            else:
                gaps.append(t1 - last[0])
            n[0] += 1
            if w is not None:
                w.write_sample(t, sample)
            if live is not None:
                live.pace(t)
            if again:
                kept.append((t, sample))
            last[0] = time.perf_counter()
            spent[0] += last[0] - t1

        simulate(setup, sink=sink)
        t1 = time.perf_counter()
        if w is not None:
            w.close()
        end = time.perf_counter()
        spent[0] += end - t1
        size = (Path(tmp) / "run.mcap").stat().st_size if w is not None else 0
        def rewrite(name, cls):
            w2 = _writer(Path(tmp) / f"{name}.mcap", setup, cls=cls)
            t2 = time.perf_counter()
            for t, sample in kept:
                w2.write_sample(t, sample)
            w2.close()
            return time.perf_counter() - t2

        after, floor = (rewrite("again", writer), rewrite("floor", _Floor)) if again else (None, None)
        return end - first[0], spent[0], n[0], size, statistics.median(gaps), after, floor


def overhead(label, setup, repeats):
    """Logging on against off, alternated; the writes timed inside the logged runs and again
    on the same samples just after each; the stepping between two samples."""
    off, on, share, gap_off, gap_on, after, floor = [], [], [], [], [], [], []
    for _ in range(repeats):
        r = stepping(setup)
        off.append(r[0])
        gap_off.append(r[4])
        step, spent, n, size, gap, again, least = stepping(setup, log=True, again=True)
        on.append(step)
        gap_on.append(gap)
        share.append((spent, step, n))
        after.append(again)
        floor.append(least)
    mo, mn = statistics.median(off), statistics.median(on)
    pairs = statistics.median(b / a for a, b in zip(off, on))
    inside = ", ".join(f"{100 * sp / (st - sp):.1f} %" for sp, st, _ in share)
    per = statistics.median(sp / k for sp, _, k in share)
    print(f"{label:40s} writes timed in the run: {inside} on top of the rest of its stepping "
          f"({per * 1e3:.3f} ms a sample; the same samples written again just after the run "
          f"{statistics.median(a / k for a, (_, _, k) in zip(after, share)) * 1e3:.3f} ms) | "
          f"stepping logged {mn:6.2f} s vs off {mo:6.2f} s: {100 * (mn / mo - 1):+5.1f} %, "
          f"pairs {100 * (pairs - 1):+5.1f} % "
          f"(runs off {', '.join(f'{v:.2f}' for v in off)} | on {', '.join(f'{v:.2f}' for v in on)}) | "
          f"stepping between two samples, medians, logged {', '.join(f'{1e3 * g:.3f}' for g in gap_on)} ms vs off "
          f"{', '.join(f'{1e3 * g:.3f}' for g in gap_off)} ms | {n} samples, {size / 1e6:.1f} MB", flush=True)
    rest = statistics.median((st - sp) / k for sp, st, k in share)
    least = statistics.median(f / k for f, (_, _, k) in zip(floor, share))
    print(f"{label:40s} the floor, the series and /tf alone (orjson and the SDK's Channel.log, the typed /tf, zstd; "
          f"no /scene, no flush, no other Python) on the same samples just after the run: {least * 1e3:.3f} ms a "
          f"sample, {100 * least / rest:.1f} % of the rest of the stepping ({rest * 1e3:.3f} ms a sample; "
          f"10 % of it is {0.1 * rest * 1e3:.3f} ms, 15 % {0.15 * rest * 1e3:.3f} ms)", flush=True)


class _SeriesOnly(RunWriter):
    """The run's writer writing only the JSON series."""

    def write_sample(self, t, sample):
        self._write_series(int(round(t * 1e9)), float(t), sample)


class _Floor(RunWriter):
    """The least a sample's log can cost through the SDK with the issue's channels: the JSON
    series and the typed /tf, each a message, and nothing else (no /scene, no events, no flush)."""

    def write_sample(self, t, sample):
        ns = int(round(t * 1e9))
        self._write_series(ns, float(t), sample)
        self._tf_channel.log(self._tf(t, sample["x"], sample.get("quat")), log_time=ns)


class _TfOnly(RunWriter):
    """... only /tf."""

    def write_sample(self, t, sample):
        self._tf_channel.log(self._tf(t, sample["x"], sample.get("quat")), log_time=int(round(t * 1e9)))


class _SceneOnly(RunWriter):
    """... only /scene (every 0.1 s)."""

    def write_sample(self, t, sample):
        if t >= self._next_scene - 1e-12:
            self._scene_channel.log(self._scenes[0][1](t, sample["x"], sample.get("quat"), sample.get("thrust_accel")),
                                    log_time=int(round(t * 1e9)))
            self._next_scene = t + self._scene_every


def parts(setup, repeats):
    """The writes timed inside the run: all of them, and the series, /tf and /scene alone."""
    shares = {}
    for _ in range(repeats):
        for label, cls in (("all", RunWriter), ("series", _SeriesOnly), ("/tf", _TfOnly), ("/scene", _SceneOnly)):
            step, spent, n, *_ = stepping(setup, log=True, writer=cls)
            shares.setdefault(label, []).append((spent, step - spent, n))
    print("case 2 (5 followers, 40 s), the writes timed in the run, on top of the rest of its stepping: "
          + " | ".join(f"{label} {statistics.median(100 * sp / st for sp, st, _ in v):4.1f} % "
                       f"({statistics.median(sp / k for sp, _, k in v) * 1e6:5.0f} us a sample)"
                       for label, v in shares.items()), flush=True)


def live_cost(setup, repeats):
    """--live with no client: the same logged run with and without the SDK's server, alternated:
    the writes (and the server's time broadcast) timed inside the run, and the stepping."""
    from dacdr.live import LiveView
    plain, served = [], []
    for _ in range(repeats):
        plain.append(stepping(setup, log=True))
        with LiveView(port=0) as live:
            served.append(stepping(setup, log=True, live=live))

    def med(runs, k):
        return statistics.median(r[k] for r in runs)
    wp, ws = med(plain, 1), med(served, 1)
    sp, ss = med(plain, 0), med(served, 0)
    print(f"--live, no client, case 2 (5 followers, 40 s): writes timed in the run {wp:5.2f} s plain, {ws:5.2f} s "
          f"served (+{100 * (ws - wp) / (sp - wp):4.1f} % of the run's other stepping; {', '.join(f'{r[1]:.2f}' for r in plain)}"
          f" | {', '.join(f'{r[1]:.2f}' for r in served)}) | stepping {sp:5.2f} s plain, {ss:5.2f} s served "
          f"({100 * (ss / sp - 1):+5.1f} %; runs {', '.join(f'{r[0]:.2f}' for r in plain)} | "
          f"{', '.join(f'{r[0]:.2f}' for r in served)})", flush=True)


def big_setup(N, horizon):
    g = random_digraph(N, extra_in_degree=2, seed=0, window=10)
    rng = np.random.default_rng(0)
    doc = {"experiment": {"name": f"log-{N}", "duration": horizon, "plant": "mujoco", "log_rate": 100.0},
           "dynamics": {"model": "hill"}, "graph": {"leaders": [0], "edges": [list(e) for e in g.edges]},
           "disturbance": {"omega": rng.uniform(0.5, 2.5, N).tolist()},
           "protocol": {"kind": "adaptive", "c": 14 / 17}}
    return build_setup(parse_experiment(doc).resolve())


def messages():
    """/tf and /scene: the SDK's typed messages built from a sample, and encoded."""
    for N in (5, 1000):
        g = random_digraph(N, extra_in_degree=2, seed=0, window=10)
        agents = list(g.agents)
        rng = np.random.default_rng(0)
        x = rng.normal(size=(N + 1, 6))
        q = rng.normal(size=(N + 1, 4))
        q /= np.linalg.norm(q, axis=1)[:, None]
        a = rng.normal(size=(N + 1, 3))
        tf, sc = FrameTransformsBuilder(agents), SceneBuilder(agents, g.leaders, [list(e) for e in g.edges])
        reps = 200 if N < 100 else 10
        out = []
        for build in (lambda: tf(0.5, x, q), lambda: sc(0.5, x, q, a)):
            t0 = time.perf_counter()
            for _ in range(reps):
                msg = build()
            tb = (time.perf_counter() - t0) / reps
            t0 = time.perf_counter()
            for _ in range(reps):
                data = msg.encode()
            out.append((tb, (time.perf_counter() - t0) / reps, len(data)))
        (tb, te, n), (sb, se, m) = out
        print(f"{N + 1:5d} agents ({len(g.edges)} edges): /tf built {tb * 1e3:7.3f} ms, encoded {te * 1e3:6.3f} ms, "
              f"{n:8d} B | /scene built {sb * 1e3:7.3f} ms, encoded {se * 1e3:6.3f} ms, {m:8d} B", flush=True)


def rendering(run_dir, frames: int = 300):
    """Frames a second at 640x480, rendered and encoded to H.264, with the overlap (the default)
    and one at a time with every overlay geom made by MuJoCo's calls (``overlap=False``); the
    scene build, the renderer and ffmpeg's start included."""
    from dacdr.render import render_run
    run = load_run(run_dir)
    rates = {}
    with tempfile.TemporaryDirectory() as tmp:
        render_run(run, Path(tmp) / "warm.mp4", width=640, height=480, max_frames=5)
        for overlap in (True, False):
            t0 = time.perf_counter()
            info = render_run(run, Path(tmp) / f"v{overlap}.mp4", width=640, height=480, max_frames=frames,
                              overlap=overlap)
            rates[overlap] = info["frames"] / (time.perf_counter() - t0)
        same = (Path(tmp) / "vTrue.mp4").read_bytes() == (Path(tmp) / "vFalse.mp4").read_bytes()
    print(f"rendering 640x480 (EGL {info['gl']}), render + H.264, {info['frames']} frames of case 2: "
          f"{rates[True]:6.1f} frames/s overlapped, {rates[False]:6.1f} one at a time "
          f"({rates[True] / rates[False]:.2f}x; the two files {'identical' if same else 'differ'})", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon-1000", type=float, default=0.3)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--video-only", action="store_true", help="only the rendering rate")
    args = ap.parse_args()
    case2 = load_experiment(find_experiment("paper/case2")).resolve(plant="mujoco")
    if not args.video_only:
        logging_costs(case2, args)
    with tempfile.TemporaryDirectory() as tmp:
        from dacdr.runner import run_experiment
        # 40 s at the video's default 4x: 300 frames, so that the rate is the frames' own, not the start's
        out = run_experiment(case2, Path(tmp) / "r", duration=40.0, figures=False)
        rendering(out)


def logging_costs(case2, args):
    overhead("paper case 2 on mujoco, 5 followers, 40 s", build_setup(case2), args.repeats)
    parts(build_setup(case2), 2)
    overhead(f"random digraph, 1000 followers, {args.horizon_1000:g} s", big_setup(1000, args.horizon_1000), 2)
    live_cost(build_setup(case2), args.repeats)
    messages()


if __name__ == "__main__":
    main()
