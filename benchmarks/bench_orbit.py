"""Benchmark: the exact orbit's forces against the linear Hill terms, per physics step.

For 5, 100 and 1000 followers (the random local digraphs of ``bench_testbed.py``, at rest,
no thrust), prints from one run the wall time of one physics step (MuJoCo's RK4, the compiled
force callback at each of its four stages) with

* ``[orbit] gravity = "hill"``: today's linear Hill terms, and
* ``gravity = "two-body-j2"`` with drag (``drag = { density, scale_height }``, per-agent
  drag areas) and the gravity-gradient torque: per body and stage the exact differential
  gravity, J2 and drag, the frame's Coriolis, Euler and centrifugal terms and the fictitious
  and gravity-gradient torques; the chief integrated alongside,

and their ratio (the aim at 1000 followers: at most 1.2x); also one control period of the whole
testbed (the adaptive protocol, 1 kHz physics and control) for each.  Both run the same steps
from the same state, alternately ``--repeat`` times (this machine's speed drifts by tens of
percent over seconds); the best of each is compared.

    python benchmarks/bench_orbit.py [--steps 400] [--repeat 5]
"""

from __future__ import annotations

import argparse
import copy
import time

import mujoco
import numpy as np

from bench_testbed import document
from dacdr.config import parse_experiment
from dacdr.sampled import check_rates, run_sampled
from dacdr.assembly import build_setup
from dacdr.testbed.callbacks import native_active
from dacdr.plants.mujoco import MujocoPlant

EXACT = {"gravity": "two-body-j2", "eccentricity": 0.05, "inclination": 0.9, "raan": 0.3, "arg_perigee": 0.2,
         "drag": {"density": 1e-12, "scale_height": 6.0e4}, "gravity_gradient_torque": True}


def documents(N: int, steps: int) -> dict:
    doc = document(N, steps)
    doc["spacecraft"] = {"inertia": [0.1, 0.12, 0.15],
                         "drag_area": np.linspace(1.0, 1.01, N + 1).tolist(), "drag_coefficient": 2.2}
    return {"hill": {**copy.deepcopy(doc), "orbit": {"gravity": "hill"}},
            "two-body-j2 + drag": {**copy.deepcopy(doc), "orbit": copy.deepcopy(EXACT)}}


def plant_of(doc):
    setup = build_setup(parse_experiment(copy.deepcopy(doc)).resolve())
    e = setup.experiment.experiment
    timing = check_rates(physics_rate=e.physics_rate, control_rate=e.control_rate, log_rate=e.log_rate,
                         duration=e.duration)
    return setup, timing


def physics_step(doc: dict, steps: int) -> float:
    """Wall time (s) of one physics step: mj_step with the C force callback, no thrust."""
    setup, timing = plant_of(doc)
    with MujocoPlant(setup, timing) as plant:
        assert native_active()
        mujoco.mj_step(plant.m, plant.d, nstep=5)
        t0 = time.perf_counter()
        mujoco.mj_step(plant.m, plant.d, nstep=steps)
        return (time.perf_counter() - t0) / steps


def testbed_period(doc: dict, steps: int) -> float:
    """Wall time (s) of one control period of the whole testbed (run_sampled)."""
    setup, timing = plant_of(doc)
    with MujocoPlant(setup, timing) as plant:
        t0 = time.perf_counter()
        run_sampled(setup, plant, timing)
        return (time.perf_counter() - t0) / steps


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400, help="physics steps (1 ms) per timing, for every N")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    for doc in documents(5, 20).values():              # load the compiled kernels before timing anything
        physics_step(doc, 20)
        testbed_period(doc, 20)
    print(f"exact: {EXACT}")
    for N in (5, 100, 1000):
        docs = documents(N, args.steps)
        best = {k: [np.inf, np.inf] for k in docs}
        for _ in range(args.repeat):
            for k, doc in docs.items():
                best[k][0] = min(best[k][0], physics_step(doc, args.steps))
                best[k][1] = min(best[k][1], testbed_period(doc, args.steps))
        (h, ht), (x, xt) = best["hill"], best["two-body-j2 + drag"]
        print(f"N = {N:5d} followers: physics step (mj_step, forces at 4 RK4 stages) hill {h * 1e6:8.1f} us, "
              f"two-body-j2 + drag {x * 1e6:8.1f} us: ratio {x / h:.3f}x; whole testbed period "
              f"{ht * 1e3:7.3f} ms vs {xt * 1e3:7.3f} ms: {xt / ht:.3f}x", flush=True)


if __name__ == "__main__":
    main()
