"""The continuous-time reference against independent solutions."""

from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from controllers import abi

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


@pytest.mark.parametrize("name", ["case1", "case2", "baseline_lv", "containment"])
def test_the_compiled_right_hand_side_is_the_numpy_one(paper_dir, name):
    """The closed loop's right-hand side, compiled (what the solver calls), against the same
    equations in numpy and scipy's sparse products, at random states and times: equal to the last
    few bits (the disturbance's complex sum and the model's products are summed in another
    order); the paper's four protocols: static, adaptive, ref. [30]'s, two leaders."""
    exp = load_experiment(paper_dir / f"{name}.toml").resolve()
    loop, y0 = closed_loop(build_setup(exp))
    rng = np.random.default_rng(3)
    for k in range(8):
        y, t = y0 + rng.normal(0, 1.0, y0.shape) * (k > 0), float(rng.uniform(0, 40))
        want = loop.rhs_numpy(t, y)
        np.testing.assert_allclose(loop.rhs(t, y), want, rtol=4e-15, atol=4e-15 * np.max(np.abs(want)))


def test_an_equation_that_raises_in_the_compiled_right_hand_side_is_told(paper_dir):
    """A protocol of one's own whose theta rate raises at large errors: the compiled right-hand
    side finds it raised, and the error is the equation's own with the protocol, the equation,
    the agent and the time noted, as numpy's gives it; at small errors the two agree."""
    protos = Path(__file__).parent / "failing_protocols.py"
    exp = load_experiment(paper_dir / "case2.toml", [("protocol.class", f"{protos}:MayFail"),
                                                     ("protocol.fail", 1.0)]).resolve()
    loop, y0 = closed_loop(build_setup(exp))
    xF, xL, q = (a.copy() for a in loop.unpack(y0))
    xF[:] = xL[0]                                                    # every follower on the leader
    small = loop.pack(xF, xL, q)
    np.testing.assert_allclose(loop.rhs(0.5, small), loop.rhs_numpy(0.5, small), rtol=4e-15, atol=1e-13)
    xF[3] += 20.0                                                    # follower 4's xi beyond 5
    big = loop.pack(xF, xL, q)
    said = []
    for f in (loop.rhs, loop.rhs_numpy):
        with pytest.raises(RuntimeError, match="this protocol gives up at large errors") as raised, abi.quiet():
            f(1.25, big)                                     # quiet: as simulate_reference calls it
        said.append(raised.value.__notes__)
    assert said[0] == said[1] and "t = 1.25 s" in said[0][-1] and "follower 4," in said[0][-1], said


def test_free_leader_follows_expm(paper_run):
    """The leader is unforced: x_0(t) = expm(A t) x_0(0) (Hill free drift)."""
    run = paper_run("case2")
    from dacdr.models import hill
    A = hill(run.config["dynamics"]["eta0"]).A
    for k in (1000, 4000):
        np.testing.assert_allclose(run.x[k, 0], expm(A * run.t[k]) @ run.x[0, 0], rtol=1e-7, atol=1e-8)
