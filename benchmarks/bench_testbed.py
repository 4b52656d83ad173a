"""Benchmark: per-step cost of the whole MuJoCo testbed against a bare mj_step.

For 5, 100 and 1000 followers (random local digraphs, the adaptive protocol of
Theorem 2 with the observer, 1 kHz physics and control), prints from one run:

* bare: ``mujoco.mj_step`` of the same compiled scene (RK4, no callback), timed before and
  after the testbed, the faster of the two,
* testbed: one control period of the whole loop: physics with the Hill-frame forces,
  disturbance and thrust at every RK4 stage (the C callback; C mj_step run on one of the
  controllers' threads, which then takes its share of their step), sensing,
  communication, every controller's implicit step, thruster allocation and log samples
  (100 Hz; the periods between them run whole in one compiled call, dacdr/testbed/loop.py),

and their ratio, the time to build the plant and its scene (from the template of
:mod:`dacdr.testbed.scene`) beside composing every spacecraft with dm_control's mjcf as the
builder did before, then the wall time of the paper's case 2 (40 s at 1 kHz) on ``mujoco``, and
that wall time at the default threads (:mod:`dacdr.threads`), at one and at numba's count, on
an idle machine and with two busy processes beside it (aim: default at most 1.5x one thread
under load, and no slower than numba's count idle).

Every N runs the same window (``--steps`` control periods from t = 0, 0.6 s by default), so
the stiff start (the first ~10 periods, where agents split their periods: ~0.1 s of extra
controller time at 1000 followers) weighs the same in each ratio; the first and last thirds
of the window are printed beside the whole.

    python benchmarks/bench_testbed.py [--steps 600] [--skip-case2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import mujoco

from dacdr.assets import find_experiment
from dacdr.config import load_experiment, parse_experiment
from dacdr.graphs import random_digraph
from dacdr.runner import simulate
from dacdr.sampled import check_rates, run_sampled
from dacdr.assembly import build_setup
from dacdr.plants.mujoco import MujocoPlant


def document(N: int, steps: int, seed: int = 0) -> dict:
    """The benchmark's experiment of N followers over ``steps`` periods of 1 ms (a TOML document)."""
    g = random_digraph(N, extra_in_degree=2, seed=seed, window=10)
    rng = np.random.default_rng(seed)
    return {
        "experiment": {"name": f"bench-{N}", "duration": steps / 1000.0, "seed": seed, "plant": "mujoco",
                       "physics_rate": 1000.0, "control_rate": 1000.0, "log_rate": 100.0},
        "dynamics": {"model": "hill", "eta0": 0.001},
        "graph": {"leaders": [0], "edges": [list(e) for e in g.edges]},
        "disturbance": {"omega": rng.uniform(0.5, 2.5, N).tolist()},
        "protocol": {"kind": "adaptive", "c": 14 / 17},
    }


def experiment(N: int, steps: int, seed: int = 0):
    return build_setup(parse_experiment(document(N, steps, seed)).resolve())


def bench(N: int, steps: int, quiet: bool = False) -> None:
    setup = experiment(N, steps)
    e = setup.experiment.experiment
    timing = check_rates(physics_rate=e.physics_rate, control_rate=e.control_rate, log_rate=e.log_rate,
                         duration=e.duration)
    t0 = time.perf_counter()
    plant = MujocoPlant(setup, timing)
    build = time.perf_counter() - t0
    # bare mj_step on a copy of the same compiled scene and state, no callback installed
    m = plant.m
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = plant.d.qpos, plant.d.qvel
    mujoco.mj_step(m, d, nstep=10)

    def bare_step() -> float:
        t0 = time.perf_counter()
        mujoco.mj_step(m, d, nstep=steps)
        return (time.perf_counter() - t0) / steps

    bare = bare_step()
    stamps = []
    with plant:
        t0 = time.perf_counter()
        run_sampled(setup, plant, timing, progress=lambda t: stamps.append((t, time.perf_counter())))
        full = (time.perf_counter() - t0) / steps
    # timed before and after the testbed, the faster kept: this machine's speed drifts by tens
    # of percent over seconds, and a slow bare step would flatter the ratio
    bare = min(bare, bare_step())
    # the first third (the stiff transient: controllers split periods) and the last third
    ts = np.array(stamps)
    third = len(ts) // 3
    first = (ts[third, 1] - ts[0, 1]) / ((ts[third, 0] - ts[0, 0]) * 1000.0)
    last = (ts[-1, 1] - ts[-1 - third, 1]) / ((ts[-1, 0] - ts[-1 - third, 0]) * 1000.0)
    if quiet:
        return
    composed = compose_every_spacecraft(setup)
    print(f"N = {N:5d} followers ({len(setup.graph.edges):5d} edges): bare mj_step {bare * 1e3:8.3f} ms | testbed "
          f"{full * 1e3:8.3f} ms per step overall, ratio {full / bare:6.1f}x | first third {first * 1e3:8.3f} ms "
          f"({first / bare:6.1f}x), last third {last * 1e3:8.3f} ms ({last / bare:6.1f}x)   "
          f"(plant built in {build:.2f} s; its scene from the template {scene_time(setup):.2f} s, composing every "
          f"spacecraft with mjcf {composed:.2f} s)", flush=True)


def scene_time(setup) -> float:
    """The scene of ``setup`` built as the plant builds it (s)."""
    from dacdr.testbed.scene import build_scene
    t0 = time.perf_counter()
    build_scene(setup.graph.agents, setup.graph.leaders, mass=1.0, inertia=(0.1, 0.1, 0.1), physics_dt=1e-3,
                positions=setup.initial["x"][:, :3])
    return time.perf_counter() - t0


def compose_every_spacecraft(setup) -> float:
    """The same scene as the builder before the template made it: every spacecraft composed with
    dm_control's mjcf, compiled by its Physics (s)."""
    from dm_control import mjcf

    from dacdr.testbed.callbacks import suspended
    from dacdr.testbed.scene import compose_xml
    t0 = time.perf_counter()
    xml = compose_xml(setup.graph.agents, setup.graph.leaders, mass=1.0, inertia=(0.1, 0.1, 0.1), physics_dt=1e-3,
                      positions=setup.initial["x"][:, :3])
    with suspended():
        mjcf.Physics.from_xml_string(xml_string=xml)
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=600, help="control periods (1 ms) from t = 0, for every N")
    ap.add_argument("--skip-case2", action="store_true")
    args = ap.parse_args()
    from controllers import kernels
    print(f"controllers: compiled step, {kernels.threads()} numba thread(s); forces: C callback; physics: C mj_step "
          f"on one of the controllers' threads beside their step; bare mj_step: one thread")
    for warm in (5, 40):            # load the compiled kernels (numba's cache) before timing anything
        bench(warm, 20, quiet=True)
    for N in (5, 100, 1000):
        bench(N, args.steps)
    if not args.skip_case2:
        exp = load_experiment(find_experiment("paper/case2")).resolve(plant="mujoco")
        t0 = time.perf_counter()
        setup = build_setup(exp)
        t1 = time.perf_counter()
        simulate(setup)
        t2 = time.perf_counter()
        print(f"paper case 2 on mujoco (40 s at 1 kHz): {t2 - t1:.1f} s wall (design and setup before it "
              f"{t1 - t0:.1f} s)")
        case2_threads()


def case2_threads(busy: int = 2):
    """Case 2's wall time at the default threads (dacdr.threads: the free cores), at one and at
    numba's count (what every run took before the default followed the free cores), idle and
    with ``busy`` processes that spin beside it."""
    import subprocess
    import sys

    from dacdr.overrides import parse_set
    from dacdr.threads import maximum

    def wall(threads):
        sets = [] if threads is None else [parse_set(f"experiment.threads={threads}")]
        setup = build_setup(load_experiment(find_experiment("paper/case2"), sets).resolve(plant="mujoco"))
        t0 = time.perf_counter()
        _, info = simulate(setup)
        return time.perf_counter() - t0, info["threads"]

    print(f"paper case 2 on mujoco, wall s (threads taken): default, one thread, numba's {maximum()}")
    for label, n in (("idle", 0), (f"{busy} busy processes", busy)):
        spin = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
        try:
            time.sleep(0.5 if n else 0.0)
            (d, dn), (o, _), (m, _) = wall(None), wall(1), wall(maximum())
        finally:
            for p in spin:
                p.kill()
                p.wait()
        print(f"  {label:18s} default {d:6.2f} ({dn})  one {o:6.2f}  numba's {m:6.2f}   default / one {d / o:.2f}x")

if __name__ == "__main__":
    main()
