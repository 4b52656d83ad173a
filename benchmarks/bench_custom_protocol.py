"""Benchmark: a protocol of your own against the built-in one, per step; a new protocol's first compile.

The paper's adaptive protocol re-declared in a user file from the public description alone (the
same equations; tests/test_custom_protocol.py shows it gives the built-in's run bit for bit) runs
beside the built-in adaptive protocol on

* case 2 (5 followers) and bench_testbed.py's random local digraph of 1000 followers,
* on ``linear-sampled`` and on ``mujoco`` (1 kHz physics and control),
* ideal, and with bench_faults.py's conditions (noise on every edge measurement, a 5-period
  message delay, Gilbert-Elliott loss on every link),

each pair alternately ``--repeat`` times from the same initial state over the same window
(``--steps`` periods from t = 0; this machine's speed drifts by tens of percent over seconds), the
best of each compared: the per-step times and their ratio are printed (aim: at most 1.2x).

Then the first use of a protocol never compiled before (a copy of the file with a new class
name): in a fresh process, whose generic compiled code (the step, the loops) is in numba's cache,
the time building its setup takes (its equations checked in Python, then its two C functions
compiled and cached), and the same a second time in that process (read back).  Aim: at most 10 s.

    python benchmarks/bench_custom_protocol.py [--steps 600] [--repeat 2] [--skip-1000]
"""

from __future__ import annotations

import argparse
import copy
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

from bench_faults import FAULTS
from bench_testbed import document
from dacdr.assembly import build_setup
from dacdr.assets import find_experiment
from dacdr.config import parse_experiment
from dacdr.sampled import check_rates, run_sampled
from dacdr.tomlio import load_toml

#: the built-in adaptive protocol (controllers/paper.py) as a user writes it from docs/protocols.md
#: (the file tests/test_custom_protocol.py runs bit for bit against the built-in)
SOURCE = (Path(__file__).resolve().parents[1] / "tests" / "my_adaptive.py").read_text()

FIRST_USE = '''
import sys, time
from dacdr.config import load_experiment
from dacdr.assembly import build_setup
exp = load_experiment(sys.argv[1]).resolve(plant="linear-sampled")
t0 = time.perf_counter()
build_setup(exp)
t1 = time.perf_counter()
build_setup(exp)
print(t1 - t0, time.perf_counter() - t1)
'''


def case2(steps: int) -> dict:
    doc = load_toml(find_experiment("paper/case2"))
    doc["experiment"].update(duration=steps / 1000.0, physics_rate=1000.0, control_rate=1000.0)
    return doc


def mine(doc: dict, path: Path, name: str = "MyAdaptive") -> dict:
    out = copy.deepcopy(doc)
    p = out["protocol"]
    out["protocol"] = {"class": f"{path}:{name}", **{k: v for k, v in p.items() if k != "kind"}}
    return out


def per_step(doc: dict, plant: str, steps: int) -> float:
    """Wall time (s) of one control period over the window (the plant built before the clock)."""
    setup = build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant=plant))
    e = setup.experiment.experiment
    timing = check_rates(physics_rate=e.physics_rate, control_rate=e.control_rate, log_rate=e.log_rate,
                         duration=e.duration)
    if plant == "mujoco":
        from dacdr.plants.mujoco import MujocoPlant
        with MujocoPlant(setup, timing) as p:
            t0 = time.perf_counter()
            run_sampled(setup, p, timing)
            wall = time.perf_counter() - t0
            assert p.compiled_periods > 0.8 * steps or steps < 100
    else:
        from dacdr.plants.linear_sampled import LinearSampledPlant
        p = LinearSampledPlant(setup, timing.control_dt)
        t0 = time.perf_counter()
        run_sampled(setup, p, timing)
        wall = time.perf_counter() - t0
    return wall / steps


def pair(builtin: dict, own: dict, plant: str, steps: int, repeat: int) -> tuple[float, float]:
    """The best per-step time of each, run in turn (A B, then B A, ...) after a short run of each."""
    for doc in (builtin, own):
        short = copy.deepcopy(doc)
        short["experiment"]["duration"] = 0.02
        per_step(short, plant, 20)
    a, b = [], []
    for r in range(repeat):
        for which in ((0, 1) if r % 2 == 0 else (1, 0)):
            (a if which == 0 else b).append(per_step(builtin if which == 0 else own, plant, steps))
    return min(a), min(b)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=600, help="control periods (1 ms) from t = 0")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--skip-1000", action="store_true")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "mine.py"
        path.write_text(SOURCE)
        sizes = [(5, case2)] + ([] if args.skip_1000 else [(1000, lambda s: document(1000, s))])
        for N, make in sizes:
            base = make(args.steps)
            for label, doc in (("ideal", base), ("noise, delay, loss", {**copy.deepcopy(base), **copy.deepcopy(FAULTS)})):
                for plant in ("linear-sampled", "mujoco"):
                    t_b, t_m = pair(doc, mine(doc, path), plant, args.steps, args.repeat)
                    print(f"N = {N:4d}  {plant:15s} {label:19s}: built-in {t_b * 1e3:8.4f} ms, yours {t_m * 1e3:8.4f} ms "
                          f"per step: {t_m / t_b:5.2f}x", flush=True)
        # the first use of a protocol never compiled before, in a fresh process
        fresh = f"Fresh{uuid.uuid4().hex[:8]}"
        (Path(tmp) / "fresh.py").write_text(SOURCE.replace("class MyAdaptive(", f"class {fresh}("))
        exp = Path(tmp) / "fresh.toml"
        from dacdr.tomlio import dumps_toml
        exp.write_text(dumps_toml(mine(case2(100), Path(tmp) / "fresh.py", fresh)))
        res = subprocess.run([sys.executable, "-c", FIRST_USE, str(exp)], capture_output=True, text=True, check=True)
        first, again = (float(v) for v in res.stdout.split()[-2:])
        print(f"a new protocol's first use (a fresh process, the generic code cached): its setup took {first:.1f} s "
              f"(checks and its compile); again in that process {again:.2f} s")


if __name__ == "__main__":
    main()
