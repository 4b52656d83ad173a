"""The paper's claims 1-5 (docs/conventions.md, the claims), each with numbers, on every plant that can run them."""

import numpy as np
import pytest

PLANTS = ["linear", "mujoco"]


def stacked(xi):
    return np.sqrt(np.sum(xi.reshape(xi.shape[0], -1) ** 2, axis=1))


@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("case", ["case1", "case2"])
def test_claims_1_2_consensus_error_vanishes(paper_run, case, plant):
    run = paper_run(case, plant)
    err = stacked(run.xi)
    tol = run.config["experiment"]["tolerance"]
    assert err[0] > 10.0                                  # starts far from consensus
    assert run.summary["converged"] and err[-1] < tol
    # it stays below the tolerance after the convergence time, which the slow graph puts at ~25 s
    ct = run.summary["convergence_time"]
    assert 15.0 < ct < 35.0
    assert np.all(err[run.t >= ct] < tol)
    # every follower individually, and x_i - x_0 itself (xi = (L1 (x) I) delta is a bijection)
    assert np.all(np.linalg.norm(run.xi[-1], axis=1) < tol)
    assert np.max(np.abs(run.x[-1, 1:] - run.x[-1, 0])) < 10 * tol


@pytest.mark.parametrize("plant", PLANTS)
def test_claim_3_alpha_tracks_b_and_filter_lowers_alpha(paper_run, plant):
    run = paper_run("case2", plant)
    nof = paper_run("case2_nofilter", plant)
    last5 = run.t >= run.t[-1] - 5.0
    # alpha_i, b_i converge to constants (drift over the last 5 s) and alpha_i -> b_i
    assert np.max(np.ptp(run.alpha[last5], axis=0)) < 1e-6
    assert np.max(np.ptp(run.b[last5], axis=0)) < 1e-6
    assert np.max(np.abs(run.alpha[-1] - run.b[-1])) < 1e-6
    # Lemma 4: alpha_i - b_i >= (alpha_i(0) - b_i(0)) exp(-(k sigma + rho_i) t) > 0 (to rounding)
    p = run.config["protocol"]
    rate = p["k"] * p["sigma"] + p["filter_rate"]
    bound = (run.alpha[0] - run.b[0]) * np.exp(-rate * run.t)[:, None]
    assert np.all(run.alpha - run.b >= bound - 1e-9)
    assert np.all((run.alpha - run.b)[run.t <= 10.0] > 0)
    # with the filter every follower's alpha ends lower than without it
    assert np.all(run.alpha[-1] < nof.alpha[-1])
    assert np.all(nof.alpha[-1] - run.alpha[-1] > 0.5)
    # the no-filter gain is non-decreasing (19) with sigma = 0
    assert np.all(np.diff(nof.alpha, axis=0) >= -1e-9)


@pytest.mark.parametrize("plant", PLANTS)
def test_claim_4_lv_baseline_input_bursts(paper_run, plant):
    lv = paper_run("baseline_lv", plant)
    c2 = paper_run("case2", plant)
    peak_lv = np.max(np.linalg.norm(lv.u, axis=2))
    peak_c2 = np.max(np.linalg.norm(c2.u, axis=2))
    assert peak_lv > 1e3 * peak_c2                       # three orders of magnitude
    assert lv.summary["peak_control"] == pytest.approx(peak_lv)
    # same draws of x: the two runs start from the same formation
    np.testing.assert_array_equal(lv.x[0], c2.x[0])


FLOOR = 1.0  # m: stated floor of the stacked error with the observer off (measured ~10.4 m)


@pytest.mark.parametrize("plant", PLANTS)
def test_claim_5_without_observer_error_stays(paper_run, plant):
    run = paper_run("case1_noobserver", plant)
    err = stacked(run.xi)
    assert not run.summary["converged"]
    assert np.min(err[run.t >= 20.0]) > FLOOR
    with_obs = paper_run("case1", plant)
    assert stacked(with_obs.xi)[-1] < 1e-3 * FLOOR


@pytest.mark.parametrize("plant", PLANTS)
def test_containment_followers_reach_the_hull(paper_run, plant):
    """Theorem 3: the followers go to (W (x) I) x_L, W = -L1^-1 L2 of the graph, made here from
    the file's edges (not the code's); at the end each follower is also the mean of its
    in-neighbours, the fixed point that puts it in the leaders' convex hull."""
    run = paper_run("containment", plant)
    W = _W(run)
    # the run's own design (its log's, as dacdr design --json gives it) has the same W
    assert run.design["containment"]["leaders"] == run.leaders
    np.testing.assert_allclose(run.design["containment"]["W"], W, rtol=0, atol=1e-12)
    lead = np.isin(run.agents, run.leaders)
    target = np.einsum("ij,tjk->tik", W, run.x[:, lead])
    err = stacked(run.x[:, ~lead] - target)
    assert err[0] > 10.0
    assert err[-1] < run.config["experiment"]["tolerance"]
    assert run.summary["converged"]
    # the target is in the convex hull: W >= 0 with unit rows
    assert np.all(W >= -1e-12) and np.allclose(W.sum(axis=1), 1.0)
    rows = {a: k for k, a in enumerate(run.agents)}
    x_end = run.x[-1]
    for i in run.followers:
        senders = [j for r, j in run.config["graph"]["edges"] if r == i]
        mean = np.mean([x_end[rows[j]] for j in senders], axis=0)
        assert np.linalg.norm(x_end[rows[i]] - mean) < run.config["experiment"]["tolerance"], i


def _W(run):
    """-L1^-1 L2 from the file's edges ([receiver, sender], unit weights), the leaders' columns."""
    g = run.config["graph"]
    agents = sorted({a for e in g["edges"] for a in e} | set(g["leaders"]))
    row = {a: k for k, a in enumerate(agents)}
    L = np.zeros((len(agents), len(agents)))
    for i, j in g["edges"]:
        L[row[i], row[j]] -= 1.0
        L[row[i], row[i]] += 1.0
    f = [row[a] for a in agents if a not in g["leaders"]]
    ld = [row[a] for a in agents if a in g["leaders"]]
    return -np.linalg.solve(L[np.ix_(f, f)], L[np.ix_(f, ld)])
