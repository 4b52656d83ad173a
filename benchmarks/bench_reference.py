"""Benchmark: the sparse continuous-time reference against a plain dense-Kronecker solve_ivp.

Prints, from one run, wall times and ratios for the paper's Case 2 (40 s) and for
random digraphs of 10, 100 and 1000 followers (adaptive protocol, Theorem 2): "local"
digraphs, where each follower hears agents near it in id (a formation hearing its
neighbours), and "expander" digraphs with senders drawn from the whole fleet.  On
expanders a sparse LU fills in (cost superlinear in N); the 1000-follower expander runs
only with --expander-1000.  The
dense baseline writes the same closed loop with np.kron matrices and integrates it
with LSODA at the same tolerances, without a Jacobian (finite differences inside
LSODA).  Both solutions are compared at the end time, so the ratio is between
equally accurate answers.

    python benchmarks/bench_reference.py [--horizon 5] [--dense-max 100] [--expander-1000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.integrate import solve_ivp

from dacdr.assets import find_experiment
from dacdr.config import load_experiment
from dacdr.design import design
from dacdr.disturbance import HarmonicDisturbance
from dacdr.graphs import random_digraph
from dacdr.models import harmonic_S, hill
from dacdr.plants.linear import closed_loop
from dacdr.reference import ClosedLoop, simulate_reference
from dacdr.assembly import build_setup, initial_q, split_initial_x
from controllers import make_protocol


def dense_rhs_factory(loop: ClosedLoop):
    """The closed loop in dense Kronecker form (what a first implementation writes)."""
    pr, m = loop.protocol, loop.model
    N, M, n, s = loop.N, loop.M, loop.n, pr.s
    L1, L2 = loop.L1.toarray(), loop.L2.toarray()
    IN = np.eye(N)
    Lk, L2k = np.kron(L1, np.eye(n)), np.kron(L2, np.eye(n))
    IA, IAl, IB, IE = np.kron(IN, m.A), np.kron(np.eye(M), m.A), np.kron(IN, m.B), np.kron(IN, m.E)
    IAcl, IPinv, IGam = np.kron(IN, pr.Acl), np.kron(IN, pr.Pinv), np.kron(IN, pr.Gamma)
    IcK, IF, IL = np.kron(IN, pr.c * pr.K), np.kron(IN, pr.F), np.kron(IN, pr.L)
    Sblk = np.zeros((N * s, N * s))
    Mblk = np.zeros((N * s, N * n))
    for i in range(N):
        Sblk[i * s:(i + 1) * s, i * s:(i + 1) * s] = pr.S[i]
        Mblk[i * s:(i + 1) * s, i * n:(i + 1) * n] = pr.M[i]
    LBcK = np.kron(IN, pr.LB @ (pr.c * pr.K))
    k, sig, rf = pr.k_gain, pr.sigma, pr.filter_rate
    p = pr.layout.p
    dist = loop.disturbance

    def rhs(t, y):
        xF, xL = y[:N * n], y[N * n:N * n + M * n]
        q = y[N * n + M * n:].reshape(N, p)
        th, z, al, b = q[:, :n].ravel(), q[:, n:n + s].ravel(), q[:, n + s], q[:, n + s + 1]
        xi = Lk @ xF + L2k @ xL
        e = Lk @ th
        r = e - xi
        beta = (r * (IPinv @ r)).reshape(N, n).sum(1)
        rGr = (r * (IGam @ r)).reshape(N, n).sum(1)
        dth = IAcl @ th + np.kron(np.diag(al + beta), pr.BK) @ r            # (18)
        dal = k * rGr - k * sig * (al - b)                                   # (19)
        db = rf * (al - b)                                                   # (21)
        dz = Sblk @ z + Mblk @ xi - LBcK @ e                                 # (7)
        dhat = z + IL @ xi
        u = IcK @ th - IF @ dhat
        dxF = IA @ xF + IB @ u + IE @ dist.at(t).ravel()
        dxL = IAl @ xL
        dq = np.concatenate([dth.reshape(N, n), dz.reshape(N, s), dal[:, None], db[:, None]], axis=1)
        return np.concatenate([dxF, dxL, dq.ravel()])

    return rhs


def random_loop(N: int, seed: int = 0, window=None):
    graph = random_digraph(N, extra_in_degree=2, seed=seed, window=window)
    model = hill(0.001)
    c = 14 / 17
    des = design(model, graph, c=c)
    rng = np.random.default_rng(seed)
    S = np.array([harmonic_S(w) for w in rng.uniform(0.5, 2.5, N)])
    pr = make_protocol("adaptive", A=model.A, B=model.B, K=des.K, Pinv=des.Pinv, Gamma=des.Gamma, L=des.L,
                       F=des.F, c=c, S=S, k_gain=1.0, sigma=0.5, filter_rate=1.0)
    dist = HarmonicDisturbance(S, rng.uniform(-5, 5, (N, 2)))
    loop = ClosedLoop(model, graph, pr, dist)
    q = pr.layout.pack(rng.uniform(-10, 10, (N, 6)), rng.uniform(-10, 10, (N, 2)), rng.uniform(3, 10, N),
                       rng.uniform(0, 2, N))
    y0 = loop.pack(rng.uniform(-10, 10, (N, 6)), rng.uniform(-10, 10, (1, 6)), q)
    return loop, y0, len(graph.edges)


def bench(label, loop, y0, T, rtol, atol, dense_ok, method="Radau"):
    t_eval = np.array([0.0, T])
    res = simulate_reference(loop, y0, t_eval, rtol=rtol, atol=atol, method=method)
    ws = res.wall_time_s
    line = f"{label:40s} ny={loop.ny:6d}  sparse {method}+jac {ws:8.2f} s (nfev {res.nfev:6d}, nlu {res.nlu:4d})"
    if dense_ok:
        rhs = dense_rhs_factory(loop)
        t0 = time.perf_counter()
        sol = solve_ivp(rhs, (0.0, T), y0, method="LSODA", rtol=rtol, atol=atol, t_eval=t_eval)
        wd = time.perf_counter() - t0
        diff = np.max(np.abs(sol.y[:, -1] - res.y[-1])) / np.max(np.abs(res.y[-1]))
        line += f" | dense LSODA {wd:8.2f} s (nfev {sol.nfev})  ratio {wd / ws:6.1f}x  rel diff {diff:.1e}"
    else:
        line += " | dense LSODA not run (its (ny x ny) finite-difference Jacobian: ny^2 doubles, ny rhs calls each)"
    print(line, flush=True)
    return ws


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=float, default=5.0, help="simulated seconds for the random digraphs")
    ap.add_argument("--window", type=int, default=10, help="id window of the local digraphs' senders")
    ap.add_argument("--method", default="Radau", choices=("Radau", "BDF"))
    ap.add_argument("--expander-1000", action="store_true", help="also run the 1000-follower expander")
    ap.add_argument("--dense-max", type=int, default=100, help="largest N for which the dense baseline runs")
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--atol", type=float, default=1e-10)
    args = ap.parse_args()
    exp = load_experiment(find_experiment("paper/case2")).resolve()
    loop, y0 = closed_loop(build_setup(exp))
    print(f"rtol {args.rtol:g}, atol {args.atol:g}; dense = np.kron closed loop, LSODA, no Jacobian")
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
            print(f"{kind}: 100 -> 1000 followers: edges x{e3 / e1:.1f}, sparse wall time x{w3 / w1:.1f}")


if __name__ == "__main__":
    main()
