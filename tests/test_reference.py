"""The continuous-time reference against independent solutions."""

import numpy as np
import pytest
from scipy.linalg import expm

from dacdr.config import load_experiment
from dacdr.disturbance import HarmonicDisturbance
from dacdr.models import harmonic_S
from dacdr.plants.linear import closed_loop
from dacdr.assembly import build_setup


def test_disturbance_is_the_matrix_exponential():
    rng = np.random.default_rng(0)
    S = np.array([harmonic_S(w) for w in (1.0, 2.0, 0.37)] + [[[0, 1.0], [-4.0, 0]]])
    d0 = rng.uniform(-5, 5, (4, 2))
    dist = HarmonicDisturbance(S, d0)
    for t, tol in ((0.0, 1e-14), (0.3, 1e-12), (7.0, 1e-12), (123.4, 1e-10)):
        # at t = 123.4 s the phase is ~250 rad: scipy's expm itself is only good to ~1e-11 there
        want = np.array([expm(Si * t) @ di for Si, di in zip(S, d0)])
        np.testing.assert_allclose(dist.at(t), want, rtol=tol, atol=tol)
    np.testing.assert_allclose(dist.at_times([0.3, 7.0]), [dist.at(0.3), dist.at(7.0)], rtol=1e-15, atol=1e-15)


def test_estimation_error_follows_eq_11(paper_run):
    """dtilde = dhat - d evolves as expm((blkdiag S_i - L1 (x) LE) t) dtilde(0), eq. (11)."""
    run = paper_run("case1")
    from dacdr.graphs import Digraph
    g = run.config["graph"]
    L1 = Digraph.from_edges(g["leaders"], g["edges"]).L1.toarray()
    S = np.array([harmonic_S(w) for w in run.config["disturbance"]["omega"]])
    LE = np.array(run.design["LE"])
    N, s = S.shape[0], S.shape[1]
    Acl = np.zeros((N * s, N * s))
    for i in range(N):
        Acl[i * s:(i + 1) * s, i * s:(i + 1) * s] = S[i]
    Acl -= np.kron(L1, LE)
    dt = (run.dhat - run.d).reshape(len(run.t), -1)
    for t in (0.5, 2.0, 5.0, 10.0):
        k = int(np.argmin(np.abs(run.t - t)))
        want = expm(Acl * run.t[k]) @ dt[0]
        rel = np.linalg.norm(dt[k] - want) / np.linalg.norm(want)
        assert rel < 1e-6, (t, rel)


@pytest.mark.parametrize("name", ["case1", "case2", "baseline_lv", "containment"])
def test_analytic_jacobian_matches_finite_differences(paper_dir, name):
    exp = load_experiment(paper_dir / f"{name}.toml").resolve()
    loop, y0 = closed_loop(build_setup(exp))
    rng = np.random.default_rng(5)
    y = y0 + rng.normal(0, 0.1, y0.shape)
    J = loop.jac(0.7, y).toarray()
    h = 1e-6
    Jfd = np.empty_like(J)
    for k in range(len(y)):
        e = np.zeros_like(y); e[k] = h
        Jfd[:, k] = (loop.rhs(0.7, y + e) - loop.rhs(0.7, y - e)) / (2 * h)
    assert np.max(np.abs(J - Jfd)) <= 1e-6 * np.max(np.abs(J))


def test_free_leader_follows_expm(paper_run):
    """The leader is unforced: x_0(t) = expm(A t) x_0(0) (Hill free drift)."""
    run = paper_run("case2")
    from dacdr.models import hill
    A = hill(run.config["dynamics"]["eta0"]).A
    for k in (1000, 4000):
        np.testing.assert_allclose(run.x[k, 0], expm(A * run.t[k]) @ run.x[0, 0], rtol=1e-7, atol=1e-8)
