"""Benchmark: a protocol of your own (the numpy path) against the built-in one (compiled step).

Prints, from one run each, the wall time of the paper's case 1 and case 2 on ``linear-sampled``
at 1 kHz over ``--duration`` seconds (the stiff first periods included) with the built-in
protocol and with a subclass that changes nothing (so it runs on the vectorised numpy path of
the same method), their ratio, the Radau steps the numpy path took, and how far apart the two
runs' positions are (relative to the largest position).

    python benchmarks/bench_custom_protocol.py [--duration 2]
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import time
from pathlib import Path

import numpy as np

from controllers import AgentController
from dacdr.assets import find_experiment
from dacdr.config import load_experiment, parse_experiment
from dacdr.runner import simulate
from dacdr.assembly import build_setup

SOURCE = '''from controllers import AdaptiveObserver, StaticCoupling


class SameStatic(StaticCoupling):
    """The built-in static protocol, as a protocol of your own."""


class SameAdaptive(AdaptiveObserver):
    """The built-in adaptive protocol, as a protocol of your own."""
'''


def _timed(doc: dict) -> tuple[dict, float]:
    setup = build_setup(parse_experiment(doc).resolve(plant="linear-sampled"))
    t0 = time.perf_counter()
    out, _ = simulate(setup)
    return out, time.perf_counter() - t0


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=2.0)
    args = ap.parse_args(argv)
    steps = [0]
    radau = AgentController._radau_step

    def counted(self, *a, **k):
        steps[0] += 1
        return radau(self, *a, **k)

    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "same.py").write_text(SOURCE)
        for case, cls in (("case1", "SameStatic"), ("case2", "SameAdaptive")):
            doc = copy.deepcopy(load_experiment(find_experiment(f"paper/{case}")).doc)
            doc["experiment"].update(duration=args.duration)
            _timed(doc)                                        # warm-up: numba's cache, imports
            built_in, t_built_in = _timed(doc)
            doc["protocol"]["class"] = str(Path(tmp) / "same.py") + ":" + cls
            AgentController._radau_step = counted
            try:
                steps[0] = 0
                mine, t_mine = _timed(doc)
            finally:
                AgentController._radau_step = radau
            pos = np.max(np.abs(mine["x"][..., :3] - built_in["x"][..., :3])) / np.max(np.abs(built_in["x"][..., :3]))
            periods = int(round(args.duration * 1000.0))
            print(f"{case} on linear-sampled, {args.duration:g} s at 1 kHz: built-in (compiled) {t_built_in:6.2f} s, "
                  f"{cls} (numpy path) {t_mine:6.2f} s: {t_mine / t_built_in:5.1f}x | numpy path: {steps[0]} Radau "
                  f"steps in {periods} periods | positions apart {pos:.1e}", flush=True)


if __name__ == "__main__":
    main()
