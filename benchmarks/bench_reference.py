"""Benchmark: the continuous-time reference, its right-hand side compiled against the same in numpy.

Prints, from one run, wall times and ratios for the paper's Case 2 (40 s) and for random digraphs
of 10, 100 and 1000 followers (the adaptive protocol of Theorem 2, as case 2 has it): "local"
digraphs, where each follower hears agents near it in id (a formation hearing its neighbours), and
"expander" digraphs with senders drawn from the whole fleet.  On expanders a sparse LU fills in
(cost superlinear in N); the 1000-follower expander runs only with --expander-1000.

Each row integrates the same closed loop three ways at the same tolerances: Radau with the analytic
sparse Jacobian and the compiled right-hand side (what ``dacdr run --plant linear`` does), the same
with the right-hand side in numpy and scipy's sparse products (``ClosedLoop.rhs_numpy``), and, up
to ``--dense-max`` followers, LSODA on the numpy right-hand side without a Jacobian (finite
differences inside LSODA: what a first implementation writes).  The solutions are compared at the
end time, so the ratios are between equally accurate answers.

    python benchmarks/bench_reference.py [--horizon 5] [--dense-max 100] [--expander-1000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.integrate import solve_ivp

from dacdr.assembly import build_setup
from dacdr.assets import find_experiment
from dacdr.config import load_experiment, parse_experiment
from dacdr.graphs import random_digraph
from dacdr.plants.linear import closed_loop
from dacdr.reference import simulate_reference


def random_loop(N: int, seed: int = 0, window=None):
    """Case 2's protocol on a random digraph of N followers (one leader): the closed loop, its
    initial state and the number of edges."""
    graph = random_digraph(N, extra_in_degree=2, seed=seed, window=window)
    rng = np.random.default_rng(seed)
    doc = {"experiment": {"name": f"random-{N}", "duration": 1.0, "plant": "linear"}, "dynamics": {"model": "hill"},
           "graph": {"leaders": [0], "edges": [list(e) for e in graph.edges]},
           "disturbance": {"omega": rng.uniform(0.5, 2.5, N).tolist()},
           "protocol": {"kind": "adaptive", "c": 14 / 17}}
    loop, y0 = closed_loop(build_setup(parse_experiment(doc).resolve()))
    return loop, y0, len(graph.edges)


def bench(label, loop, y0, T, rtol, atol, dense_ok, method="Radau"):
    t_eval = np.array([0.0, T])
    res = simulate_reference(loop, y0, t_eval, rtol=rtol, atol=atol, method=method)
    ws = res.wall_time_s
    compiled = loop.rhs
    loop.rhs = loop.rhs_numpy                            # this loop's right-hand side in numpy
    try:
        slow = simulate_reference(loop, y0, t_eval, rtol=rtol, atol=atol, method=method)
    finally:
        loop.rhs = compiled
    diff = np.max(np.abs(slow.y[-1] - res.y[-1])) / np.max(np.abs(res.y[-1]))
    line = (f"{label:40s} ny={loop.ny:6d}  {method}+jac compiled {ws:7.2f} s (nfev {res.nfev:6d}) | numpy "
            f"{slow.wall_time_s:7.2f} s: {slow.wall_time_s / ws:5.2f}x (rel diff {diff:.1e})")
    if dense_ok:
        t0 = time.perf_counter()
        sol = solve_ivp(loop.rhs_numpy, (0.0, T), y0, method="LSODA", rtol=rtol, atol=atol, t_eval=t_eval)
        wd = time.perf_counter() - t0
        diff = np.max(np.abs(sol.y[:, -1] - res.y[-1])) / np.max(np.abs(res.y[-1]))
        line += f" | LSODA, no Jacobian {wd:7.2f} s: {wd / ws:6.1f}x (rel diff {diff:.1e})"
    else:
        line += " | LSODA not run (its finite-difference Jacobian: ny rhs calls each)"
    print(line, flush=True)
    return ws


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=float, default=5.0, help="simulated seconds for the random digraphs")
    ap.add_argument("--window", type=int, default=10, help="id window of the local digraphs' senders")
    ap.add_argument("--method", default="Radau", choices=("Radau", "BDF"))
    ap.add_argument("--expander-1000", action="store_true", help="also run the 1000-follower expander")
    ap.add_argument("--dense-max", type=int, default=100, help="largest N for which LSODA without a Jacobian runs")
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--atol", type=float, default=1e-10)
    args = ap.parse_args()
    exp = load_experiment(find_experiment("paper/case2")).resolve()
    loop, y0 = closed_loop(build_setup(exp))
    loop.rhs(0.0, y0)                                    # compiled (or read from numba's cache) before timing
    print(f"rtol {args.rtol:g}, atol {args.atol:g}")
    bench("paper case 2 (40 s, N = 5)", loop, y0, 40.0, args.rtol, args.atol, True, args.method)
    for kind, window in (("local", args.window), ("expander", None)):
        walls = {}
        for N in (10, 100, 1000):
            if kind == "expander" and N == 1000 and not args.expander_1000:
                print(f"{kind} digraph N = 1000: skipped (pass --expander-1000; sparse LU fill-in, minutes)")
                continue
            loop, y0, n_edges = random_loop(N, window=window)
            walls[N] = (bench(f"{kind} digraph N = {N} ({n_edges} edges, {args.horizon:g} s)", loop, y0,
                              args.horizon, args.rtol, args.atol, N <= args.dense_max, args.method), n_edges)
        if 1000 in walls:
            (w1, e1), (w3, e3) = walls[100], walls[1000]
            print(f"{kind}: 100 -> 1000 followers: edges x{e3 / e1:.1f}, wall time x{w3 / w1:.1f}")


if __name__ == "__main__":
    main()
