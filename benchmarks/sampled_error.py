"""Sampled-data error against the control period (a measurement script, not a test).

The paper's case 2 on a sampled plant (``linear-sampled`` by default: it agrees with
``mujoco`` to 1e-12 and is faster) against the continuous-time reference started from the
same state, at control rates from 500 Hz to 20 kHz.  For each rate it prints the error
(max over time and agents of the position error, divided by the largest reference
position) and the error times the rate in kHz, which is constant where the error is
proportional to the period.  It does so twice: from t = 0, and restarted from the
continuous reference's state at ``--restart`` seconds (every agent's x, theta, z, d,
alpha, b), past the first control periods.  Then, at 1 and 10 kHz, it restarts from the
reference's state with parts of it replaced by the sampled run's at ``--restart``, to show
which part carries what is not proportional from t = 0.

    python benchmarks/sampled_error.py [--duration 3] [--restart 0.01] [--plant linear-sampled]
"""

from __future__ import annotations

import argparse
import copy

import numpy as np

from dacdr.assets import find_experiment
from dacdr.config import load_experiment, parse_experiment
from dacdr.runner import simulate
from dacdr.assembly import build_setup, initial_from_log


def _run(doc: dict, plant: str, rate: float | None = None) -> dict:
    doc = copy.deepcopy(doc)
    if rate is not None:
        doc["experiment"].update(physics_rate=rate, control_rate=rate)
    return simulate(build_setup(parse_experiment(doc).resolve(plant=plant)))[0]


def _sweep(doc: dict, plant: str, rates, label: str) -> None:
    ref = _run(doc, "linear")
    scale = np.max(np.abs(ref["x"][..., :3]))
    print(f"\n{label}")
    print(f"{'rate (Hz)':>10} {'error':>10} {'error * rate/kHz':>17} {'vs previous':>12}")
    prev = None
    for rate in rates:
        out = _run(doc, plant, rate)
        err = float(np.max(np.abs(out["x"][..., :3] - ref["x"][..., :3])) / scale)
        ratio = f"{prev / err:.2f}x" if prev is not None else ""
        print(f"{rate:10.0f} {err:10.3e} {err * rate / 1e3:17.3e} {ratio:>12}")
        prev = err


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--restart", type=float, default=0.01, help="restart time (s), past the first periods")
    ap.add_argument("--plant", default="linear-sampled", choices=["linear-sampled", "mujoco"])
    ap.add_argument("--rates", default="500,1000,2000,4000,10000,20000")
    args = ap.parse_args(argv)
    rates = [float(r) for r in args.rates.split(",")]
    base = copy.deepcopy(load_experiment(find_experiment("paper/case2")).doc)
    base["experiment"].update(duration=args.duration, log_rate=100.0)
    _sweep(base, args.plant, rates, f"case 2 from t = 0, {args.duration:g} s on {args.plant}")

    head = copy.deepcopy(base)
    head["experiment"].update(duration=args.restart, log_rate=1.0 / args.restart)
    setup0 = build_setup(parse_experiment(head).resolve(plant="linear"))
    r0, _ = simulate(setup0)
    later = copy.deepcopy(base)
    later["initial"] = initial_from_log(setup0, r0)
    _sweep(later, args.plant, rates, f"restarted from the reference's state at t = {args.restart:g} s")
    _carriers(head, setup0, later, args.plant, args.restart)


def _carriers(head: dict, setup0, later: dict, plant: str, t_r: float) -> None:
    """Which part of the sampled run's state at t_r carries what is not proportional: restart
    from the reference's state with some parts replaced by the sampled run's at t_r."""
    ref_ini = later["initial"]
    sampled = {rate: initial_from_log(setup0, _run(head, plant, rate)) for rate in (1000.0, 10000.0)}
    ref = _run(later, "linear")
    scale = np.max(np.abs(ref["x"][..., :3]))
    dev = {rate: np.max(np.abs(np.subtract(sampled[rate]["theta"], ref_ini["theta"]))) for rate in sampled}
    print(f"\nmax |theta - theta_ref| at t = {t_r:g} s: {dev[1000.0]:.3e} at 1 kHz, {dev[10000.0]:.3e} at 10 kHz "
          f"({dev[1000.0] / dev[10000.0]:.2f}x)")
    print(f"restarted at t = {t_r:g} s from the reference's state with these parts the sampled run's")
    print(f"{'sampled parts':>24} {'1 kHz':>10} {'10 kHz':>10} {'ratio':>7}")
    for parts in ((), ("x",), ("theta",), ("z",), ("alpha", "b"), ("x", "theta", "z", "alpha", "b")):
        errs = []
        for rate in (1000.0, 10000.0):
            doc = copy.deepcopy(later)
            doc["initial"] = {k: (sampled[rate][k] if k in parts else v) for k, v in ref_ini.items()}
            out = _run(doc, plant, rate)
            errs.append(float(np.max(np.abs(out["x"][..., :3] - ref["x"][..., :3])) / scale))
        print(f"{', '.join(parts) or 'none':>24} {errs[0]:10.3e} {errs[1]:10.3e} {errs[0] / errs[1]:6.2f}x")


if __name__ == "__main__":
    main()
