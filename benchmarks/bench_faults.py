"""Benchmark: the cost of the real conditions on the MuJoCo testbed, per step.

For 5, 100 and 1000 followers (the random local digraphs of ``bench_testbed.py``, the adaptive
protocol of Theorem 2 with the observer, 1 kHz physics and control), prints from one run the
wall time per control period of

* the fault-free testbed, and
* the same experiment with sensor noise on every edge measurement (``[sensing] noise``), a
  message delay of 5 periods and Gilbert-Elliott loss (p = 0.05, r = 0.3) on every link
  (``[network]``): every edge draws 6 normals a period and every link a loss a message,

and their ratio (the aim at 1000 followers: at most 1.15x).  Both run the same window
(``--steps`` periods from t = 0) from the same initial state, alternately ``--repeat`` times
(this machine's speed drifts by tens of percent over seconds); the best of each is compared.

    python benchmarks/bench_faults.py [--steps 600] [--repeat 3]
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np

from bench_testbed import document
from dacdr.config import parse_experiment
from dacdr.sampled import check_rates, run_sampled
from dacdr.assembly import build_setup
from dacdr.plants.mujoco import MujocoPlant

FAULTS = {
    "sensing": {"noise": [0.01, 0.001]},
    "network": {"delay": 0.005, "loss": {"gilbert_elliott": {"p": 0.05, "r": 0.3}}},
}


def documents(N: int, steps: int, seed: int = 0) -> tuple[dict, dict]:
    """The fault-free experiment of N followers (bench_testbed's) and the same with FAULTS."""
    doc = document(N, steps, seed)
    return doc, {**copy.deepcopy(doc), **copy.deepcopy(FAULTS)}


def per_step(doc: dict, steps: int) -> float:
    """Wall time (s) of one control period of the whole testbed over the window."""
    setup = build_setup(parse_experiment(copy.deepcopy(doc)).resolve())
    e = setup.experiment.experiment
    timing = check_rates(physics_rate=e.physics_rate, control_rate=e.control_rate, log_rate=e.log_rate,
                         duration=e.duration)
    with MujocoPlant(setup, timing) as plant:
        t0 = time.perf_counter()
        run_sampled(setup, plant, timing)
        wall = time.perf_counter() - t0
        assert plant.compiled_periods > 0.9 * steps         # the fault layer runs inside the compiled loop
    return wall / steps


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=600, help="control periods (1 ms) from t = 0, for every N")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    from controllers import kernels
    print(f"controllers: compiled step, {kernels.threads()} numba thread(s); faults: {FAULTS}")
    for doc in documents(5, 20):                          # load the compiled kernels before timing anything
        per_step(doc, 20)
    for N in (5, 100, 1000):
        ideal, faulty = documents(N, args.steps)
        edges, links = len(ideal["graph"]["edges"]), sum(1 for i, j in ideal["graph"]["edges"] if j != 0)
        best = {"ideal": np.inf, "faulty": np.inf}
        for _ in range(args.repeat):
            best["ideal"] = min(best["ideal"], per_step(ideal, args.steps))
            best["faulty"] = min(best["faulty"], per_step(faulty, args.steps))
        print(f"N = {N:5d} followers ({edges:5d} edge measurements, {links:5d} links): fault-free "
              f"{best['ideal'] * 1e3:7.3f} ms per step, with noise + delay + Gilbert-Elliott {best['faulty'] * 1e3:7.3f} "
              f"ms: ratio {best['faulty'] / best['ideal']:.3f}x", flush=True)


if __name__ == "__main__":
    main()
