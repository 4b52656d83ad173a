"""Adaptive gains under measurement noise (../shared/notes/faults.md, Closed forms).

The paper's filtered law, alpha' = k q - k sigma (alpha - b), b' = f (alpha - b), with
q = r^T Gamma r and r = e - xi: with persistent noise in xi, q has a positive mean, delta =
alpha - b settles at k E[q] / (k sigma + f) and alpha and b then both climb at the slope
f k E[q] / (k sigma + f): the filter bounds alpha - b, not alpha.  And E[q] >= tr(Gamma Sigma_xi),
Sigma_xi the noise covariance in xi, since the noise of a period is independent of the rest of
r at the period's start.  The robust variant shipped as a protocol of your own
(experiments/robustness/protocols.py:LeakyAdaptive, leakage toward a fixed value) keeps alpha
bounded under the same noise.

Case 2 on linear-sampled at 1 kHz with the plant converged from the start (every agent at the
leader's state, observers at the truth), noise [0.05 m, 0.005 m/s] on every edge measurement.
"""

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from dacdr.config import parse_experiment
from dacdr.runner import simulate
from dacdr.assembly import build_setup

pytestmark = pytest.mark.xdist_group("adaptive_noise")   # its module fixtures made once (on one pytest-xdist worker)

ROOT = Path(__file__).resolve().parents[1]
NOISE = (0.05, 0.005)


def _run(cls=None, duration=20.0):
    doc = tomllib.loads((ROOT / "experiments" / "paper" / "case2.toml").read_text())
    zero = {"uniform": [0.0, 0.0]}
    doc["initial"] = {"x": zero, "d": zero, "theta": zero, "z": zero, "alpha": {"uniform": [5.0, 5.0]},
                      "b": {"uniform": [1.0, 1.0]}}
    # a log sample every 10th period: q at its start is as good an estimate of E[q] (the noise of
    # one period is independent of the next's), and the other periods run whole in one compiled call
    doc["experiment"].update(duration=duration, log_rate=100.0)
    doc["sensing"] = {"noise": list(NOISE)}
    if cls:
        del doc["protocol"]["kind"]
        doc["protocol"]["class"] = str(ROOT / "experiments" / "robustness" / "protocols.py") + ":" + cls
    setup = build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant="linear-sampled"))
    out, info = simulate(setup)
    assert info["diverged"] is None
    return setup, out


def _q(setup, out):
    """q_i = r_i^T Gamma r_i at the start of every log sample's period, r = e - xi with the xi the
    controllers measured."""
    g, pr = setup.graph, setup.protocol
    A = np.diag(g.L1.diagonal()) - g.L1.toarray()
    th = out["theta"]
    r = g.in_degree[None, :, None] * th - np.einsum("ij,tjn->tin", A, th) - out["xi_measured"]
    return np.einsum("tin,nm,tim->ti", r, setup.design.Gamma, r)


@pytest.fixture(scope="module")
def paper():
    return _run()


def test_filtered_law_drifts_at_the_predicted_slope(paper):
    """Over 10-20 s the plant stays converged (||xi|| ~ 1e-3) while alpha and b both climb; their
    slopes are f k E[q] / (k sigma + f) within 10 % (measured 1-2 % below: within a period the
    observer answers the noise it holds, so q averaged over the period is a little below its value
    at the period's start), and E[q] is at least tr(Gamma Sigma_xi) (one-sided 99 %)."""
    setup, out = paper
    p = setup.experiment.protocol.params
    k, sigma, f = p["k"], p["sigma"], p["filter_rate"]
    t = out["t"]
    late = t >= 10.0
    assert np.max(np.abs(out["xi"][late])) < 0.05                       # converged: noise-sized errors
    q = _q(setup, out)[late]
    Eq = q.mean(axis=0)
    slope = f * k * Eq / (k * sigma + f)
    for name in ("alpha", "b"):
        fit = np.array([np.polyfit(t[late], out[name][late, i], 1)[0] for i in range(q.shape[1])])
        assert np.all(fit > 0)
        np.testing.assert_allclose(fit, slope, rtol=0.10)
    g = setup.graph
    scale = np.zeros(g.n_followers)
    for (i, _), w in zip(g.edges, g.weights):
        scale[g.followers.index(i)] += w * w
    Sigma = np.diag([NOISE[0] ** 2] * 3 + [NOISE[1] ** 2] * 3)
    floor = scale * np.trace(setup.design.Gamma @ Sigma)
    # q of successive periods are all but independent (white noise dominates r): its mean's error
    se = q.std(axis=0, ddof=1) / np.sqrt(len(q))
    assert np.all(Eq > floor - stats.norm.ppf(0.99) * se), (Eq, floor, se)


def test_leakage_keeps_alpha_bounded_under_the_same_noise(paper):
    """LeakyAdaptive (alpha' = ... - leak (alpha - alpha_star)) under the same noise and start:
    its alpha never climbs above its start and falls toward its rest point alpha_star +
    k E[q] / leak, where the paper's law climbs; at 20 s it lies between the rest point and its
    start, below the paper's by more than the paper's own climb over 10-20 s."""
    setup, out = _run("LeakyAdaptive")
    p = setup.experiment.protocol.params
    k = p["k"]
    late = out["t"] >= 10.0
    rest = p["alpha_star"] + k * _q(setup, out)[late].mean(axis=0) / p["leak"]
    a = out["alpha"]
    assert np.all(a <= a[0] + 1e-9)
    assert np.all((rest < a[-1]) & (a[-1] < a[0]))
    _, ref = paper
    climb = ref["alpha"][-1] - ref["alpha"][np.argmax(late)]
    assert np.all(climb > 0) and np.all(ref["alpha"][-1] - a[-1] > climb)
