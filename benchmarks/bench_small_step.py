"""Benchmark: where a testbed step of a small formation goes, from one run.

At 5 followers (bench_testbed's random digraph, 1 kHz physics and control, ``--steps`` periods
from t = 0), prints per step:

* bare: ``mujoco.mj_step`` of the compiled scene (RK4, no callback),
* physics: ``mj_step`` with the plant's C force callback at every RK4 stage (Hill-frame terms,
  disturbance, held thrust, attitude torque), the thrust held: what the testbed's physics costs,
* controllers: the controllers' compiled implicit step alone (the adaptive protocol of Theorem 2
  with the observer), period after period in one compiled call, with the first period's
  measurement and inbox held (the stiff start as in the run: the same states from t = 0),
* the whole testbed period (bench_testbed's "testbed"), on one thread and on two, and on one
  thread with log samples at 10 Hz instead of 100 (a log sample's period is made from Python).

The rest, testbed minus physics minus controllers on one thread, is the period's other work:
sensing, messages, the inputs, thrust allocation, the loop's bookkeeping and the log samples.
Each row is the fastest of ``--repeats`` runs (this machine's speed drifts).

    python benchmarks/bench_small_step.py [--steps 2000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np
from numba import njit

from bench_testbed import document
from controllers import AgentController, kernels
from dacdr.assembly import build_setup, initial_q
from dacdr.config import parse_experiment
from dacdr.plants.mujoco import MujocoPlant
from dacdr.sampled import build_layers, check_rates, run_sampled
from dacdr.threads import for_run


def _setup(N: int, steps: int, log_rate: float = 100.0):
    doc = document(N, steps)
    doc["experiment"]["log_rate"] = log_rate
    setup = build_setup(parse_experiment(doc).resolve())
    e = setup.experiment.experiment
    timing = check_rates(physics_rate=e.physics_rate, control_rate=e.control_rate, log_rate=e.log_rate,
                         duration=e.duration)
    return setup, timing


def testbed(N: int, steps: int, threads: int, log_rate: float = 100.0) -> float:
    """One whole testbed period (s), on ``threads`` threads, log samples at ``log_rate``."""
    setup, timing = _setup(N, steps, log_rate)
    with for_run(threads):
        plant = MujocoPlant(setup, timing)
        with plant:
            t0 = time.perf_counter()
            run_sampled(setup, plant, timing)
            return (time.perf_counter() - t0) / steps


def physics(N: int, steps: int) -> tuple[float, float]:
    """(bare mj_step, mj_step with the plant's C force callback) per step (s)."""
    setup, timing = _setup(N, steps)
    plant = MujocoPlant(setup, timing)
    m = plant.m
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = plant.d.qpos, plant.d.qvel
    mujoco.mj_step(m, d, nstep=10)
    t0 = time.perf_counter()
    mujoco.mj_step(m, d, nstep=steps)
    bare = (time.perf_counter() - t0) / steps
    with plant:
        mujoco.mj_step(plant.m, plant.d, nstep=10)
        t0 = time.perf_counter()
        mujoco.mj_step(plant.m, plant.d, nstep=steps)
        forced = (time.perf_counter() - t0) / steps
    return bare, forced


@njit(nogil=True)
def _periods(n, st, Q, dt, XI, INB, DEG):
    for k in range(n):
        if kernels.advance(kernels.NO_JOB, st, Q, k * dt, dt, XI, INB, DEG) != -1:
            return k
    return n


def controllers(N: int, steps: int) -> float:
    """The controllers' compiled step alone, one thread, per period (s)."""
    setup, timing = _setup(N, steps)
    plant = MujocoPlant(setup, timing)
    layers = build_layers(setup, timing)
    ctrl = AgentController(setup.protocol, initial_q(setup), setup.graph.in_degree)
    xF, xL = plant.measure()
    xi = np.ascontiguousarray(layers.measure(0, xF, xL, ctrl, 0.0), float)
    _, inbox, deg = layers.exchange(0, ctrl, xi, 0.0)
    inbox = np.ascontiguousarray(inbox, float)
    deg = np.ascontiguousarray(ctrl.deg if deg is None else deg, float)
    st = ctrl.stepper(timing.control_dt, threads=1)
    Q = ctrl.q.copy()
    t0 = time.perf_counter()
    done = _periods(steps, st, Q, timing.control_dt, xi, inbox, deg)
    took = time.perf_counter() - t0
    if done != steps:
        raise SystemExit(f"the controllers' step failed in period {done}")
    return took / steps


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("-N", type=int, default=5)
    a = ap.parse_args()
    N, steps = a.N, a.steps
    testbed(N, 20, 1)                      # compiled and loaded before anything is timed
    testbed(N, 20, 2)
    controllers(N, 20)
    rows = {"bare": [], "physics": [], "controllers": [], 1: [], 2: [], "log10": []}
    for _ in range(a.repeats):
        bare, forced = physics(N, steps)
        rows["bare"].append(bare)
        rows["physics"].append(forced)
        rows["controllers"].append(controllers(N, steps))
        for th in (1, 2):
            rows[th].append(testbed(N, steps, th))
        rows["log10"].append(testbed(N, steps, 1, log_rate=10.0))
    best = {k: min(v) for k, v in rows.items()}
    bare, phys, ctl = best["bare"], best["physics"], best["controllers"]
    print(f"{N} followers, {steps} periods of 1 ms from t = 0, us a step (the fastest of {a.repeats}), x bare mj_step")
    print(f"  bare mj_step                       {bare * 1e6:7.1f}")
    print(f"  physics (C force callback)         {phys * 1e6:7.1f}  {phys / bare:5.2f}x")
    print(f"  controllers' step alone            {ctl * 1e6:7.1f}  {ctl / bare:5.2f}x")
    for th in (1, 2):
        print(f"  testbed, {th} thread(s)              {best[th] * 1e6:7.1f}  {best[th] / bare:5.2f}x")
    print(f"  the period's other work (1 thread: testbed - physics - controllers) "
          f"{(best[1] - phys - ctl) * 1e6:7.1f}  {(best[1] - phys - ctl) / bare:5.2f}x")
    lo = best["log10"]
    print(f"  testbed, 1 thread, log samples at 10 Hz instead of 100 {lo * 1e6:7.1f}  {lo / bare:5.2f}x: a log sample "
          f"(its period made from Python, the sample built) costs {(best[1] - lo) / 0.09 * 1e6:6.1f} us (0.09 samples a period fewer)")

if __name__ == "__main__":
    main()
