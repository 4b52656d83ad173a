"""Benchmark: the first run on a fresh machine (numba compiles) against a cached run, from one run.

For the README's main job (``paper/case2``) and a robustness experiment (``robustness/loss``,
on the fault layers' loop), runs ``dacdr run`` in a fresh process with an empty numba cache
(a new ``NUMBA_CACHE_DIR``: what a new machine or a cluster's new node has), then again in a
fresh process on the cache the first one filled, and prints for each the simulation's wall
time (``summary.json``'s ``wall_time_s``: what ``dacdr run`` prints as ``wall``) and the
whole process's.  The first run is measured twice, on two empty caches: as ``dacdr run`` makes it
(where a second core is free, ``dacdr warm --beside`` in a second process compiles the row step,
then the loop for later runs, while the run steps its periods from Python: :mod:`dacdr.warm`) and with that turned off (``DACDR_WARM=0``: everything compiled in the run's
own process, one thing after the other).  ``--vs DIR`` runs the same in another checkout (``PYTHONPATH=DIR``, e.g.
``git worktree add /tmp/before <commit>``) beside each, so that the cached runs are compared
on the same machine at the same time; ``--threads N`` sets ``NUMBA_NUM_THREADS`` for all.
``--together N`` then starts N first runs of each experiment at once on one empty cache (a user's
runs side by side on a new machine, each with its own seed), where the processes sharing the cache
compile each function once (:func:`controllers.numba_cache.compile_once`), and prints each one's
simulation wall and when the last one ended.

    python benchmarks/bench_first_run.py [--vs DIR] [--threads N] [--only case2] [--together N]
                                         [--experiment literature/li2015 ...]

``--experiment NAME`` measures a shipped experiment (``dacdr experiments``) instead (or, with
``--only``, beside those); each first run prints the periods the compiled loop ran (a long run
takes the loop once the process beside it has compiled it: :mod:`dacdr.warm`).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = {"case2": "paper/case2", "loss": "robustness/loss"}
_CLI = "import sys; from dacdr.cli import main; sys.exit(main(sys.argv[1:]))"


def _env(tree: Path, cache: str, threads: int | None, warm: bool) -> dict:
    """The environment of ``dacdr run`` from ``tree`` on the numba ``cache`` (``warm=False``:
    ``DACDR_WARM=0``; ``threads``: ``NUMBA_NUM_THREADS``)."""
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=cache, DACDR_WARM="1" if warm else "0")
    if threads is not None:
        env["NUMBA_NUM_THREADS"] = str(threads)
    return env


def run(tree: Path, experiment: str, cache: str, out: Path, threads: int | None, warm: bool = True) -> tuple:
    """(simulation wall, process wall, the periods the compiled loop ran) of ``dacdr run
    experiment`` from ``tree`` on ``cache`` (``warm=False``: with ``DACDR_WARM=0``)."""
    env = _env(tree, cache, threads, warm)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _CLI, "run", experiment, "--out", str(out)], cwd=tree, env=env,
                          capture_output=True, text=True)
    took = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"dacdr run {experiment} in {tree} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    summary = json.loads((out / "summary.json").read_text())
    return summary["wall_time_s"], took, summary.get("compiled_periods")


def together(tree: Path, experiment: str, cache: str, out: str, n: int, threads: int | None) -> tuple[list, float]:
    """``n`` first runs of ``experiment`` from ``tree`` started at once on the empty ``cache``, seeds
    1 to n: (their simulation walls, when the last one ended, s)."""
    env = _env(tree, cache, threads, True)
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-c", _CLI, "run", experiment, "--out", f"{out}-{i}", "--set",
                               f"experiment.seed={i}"], cwd=tree, env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True) for i in range(1, n + 1)]
    for p in procs:
        err = p.communicate()[1]
        if p.returncode != 0:
            raise SystemExit(f"dacdr run {experiment} in {tree} failed ({p.returncode}):\n{err[-2000:]}")
    took = time.perf_counter() - t0
    return [json.loads(Path(f"{out}-{i}/summary.json").read_text())["wall_time_s"] for i in range(1, n + 1)], took


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vs", type=Path, help="another checkout to measure beside this one")
    ap.add_argument("--threads", type=int)
    ap.add_argument("--only", choices=sorted(EXPERIMENTS), action="append")
    ap.add_argument("--experiment", action="append", metavar="NAME",
                    help="a shipped experiment (dacdr experiments), instead of the two unless --only too")
    ap.add_argument("--together", type=int, default=0, help="N first runs at once on one empty cache")
    a = ap.parse_args()
    trees = [("this tree", ROOT)] + ([("--vs", a.vs.resolve())] if a.vs else [])
    print(f"numba threads: {a.threads or 'default'}; simulation wall (process wall), s")
    names = [EXPERIMENTS[k] for k in a.only or ([] if a.experiment else EXPERIMENTS)] + (a.experiment or [])
    with tempfile.TemporaryDirectory(prefix="bench-first-") as tmp:
        for name in names:
            for label, tree in trees:
                out = f"{tmp}/{name.replace('/', '-')}-{id(tree)}"
                alone = run(tree, name, tempfile.mkdtemp(dir=tmp, prefix="numba-"), Path(f"{out}-alone"),
                            a.threads, warm=False)
                cache = tempfile.mkdtemp(dir=tmp, prefix="numba-")
                first = run(tree, name, cache, Path(f"{out}-first"), a.threads)
                cached = run(tree, name, cache, Path(f"{out}-cached"), a.threads)
                print(f"{name:18s} {label:10s} first {first[0]:6.2f} ({first[1]:6.2f}, the loop ran "
                      f"{first[2]} periods)   first, DACDR_WARM=0 {alone[0]:6.2f} ({alone[1]:6.2f})   "
                      f"cached {cached[0]:6.2f} ({cached[1]:6.2f})", flush=True)
        for name in names if a.together else ():
            for label, tree in trees:
                walls, took = together(tree, name, tempfile.mkdtemp(dir=tmp, prefix="numba-"),
                                       f"{tmp}/{name.replace('/', '-')}-{id(tree)}-together", a.together, a.threads)
                print(f"{name:18s} {label:10s} {a.together} first runs at once: "
                      f"{' '.join(f'{w:6.2f}' for w in walls)}, the last ended after {took:6.2f}", flush=True)


if __name__ == "__main__":
    main()
