"""The sensing layer's errors against their closed forms (../shared/notes/faults.md).

Runs on linear-sampled with the states frozen (the kind "none" protocol, every state and
disturbance 0: the plant stays at rest), so the controllers' xi (logged as xi_measured) is
the measurement error itself.  Families of checks are at 99 % as a whole (Bonferroni).
"""

import copy
import tomllib
from pathlib import Path

import numpy as np
from scipy import stats

from dacdr.config import parse_experiment
from dacdr.runner import simulate
from dacdr.assembly import build_setup

ROOT = Path(__file__).resolve().parents[1]
WEIGHTS = [1.0, 0.5, 2.0, 1.5, 0.7, 1.2, 0.9]           # on case 2's edges, so that a_ij^2 matters


def _frozen(sensing: dict, periods: int = 20_000):
    doc = tomllib.loads((ROOT / "experiments" / "paper" / "case2.toml").read_text())
    doc["graph"]["weights"] = WEIGHTS
    doc["protocol"] = {"kind": "none", "c": doc["protocol"]["c"], "P": doc["protocol"]["P"]}
    doc["initial"] = {"x": {"uniform": [0.0, 0.0]}, "d": {"uniform": [0.0, 0.0]}}
    doc["experiment"].update(duration=periods / 1000.0, log_rate=1000.0, seed=5)
    doc["sensing"] = sensing
    setup = build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant="linear-sampled"))
    out, _ = simulate(setup)
    assert np.all(out["x"] == 0.0) and np.all(out["xi"] == 0.0)           # nothing moved
    return setup, out["xi_measured"]


def _scale(setup) -> np.ndarray:
    """sum_j a_ij^2 + a_i0^2 of each follower, from the graph's edges."""
    g = setup.graph
    s = np.zeros(g.n_followers)
    for (i, _), w in zip(g.edges, g.weights):
        s[g.followers.index(i)] += w * w
    return s


def test_noise_in_xi_has_the_covariance_of_its_edges():
    """White noise of std (pos, vel) on every edge measurement: the noise in xi_i has mean 0 and
    covariance (sum_j a_ij^2 + a_i0^2) diag(pos^2 I3, vel^2 I3), entry by entry within the family's
    99 % intervals (means: normal; variances: chi-square; correlations: normal, 1 / sqrt(n))."""
    pos, vel = 0.02, 0.003
    setup, noise = _frozen({"noise": [pos, vel]})
    n, N, dim = noise.shape
    sigma = np.array([pos] * 3 + [vel] * 3)
    scale = _scale(setup)
    assert sorted(set(np.round(scale, 6))) != [1.0]                       # more in-neighbours, more noise
    checks = N * (dim + dim + dim * (dim - 1) // 2)
    a = 0.01 / checks
    z = stats.norm.ppf(1 - a / 2)
    lo, hi = stats.chi2.ppf(a / 2, n - 1), stats.chi2.ppf(1 - a / 2, n - 1)
    for i in range(N):
        sd = np.sqrt(scale[i]) * sigma
        x = noise[:, i]
        assert np.all(np.abs(x.mean(axis=0)) < z * sd / np.sqrt(n)), i
        var = x.var(axis=0, ddof=1)
        assert np.all((lo <= (n - 1) * var / sd**2) & ((n - 1) * var / sd**2 <= hi)), (i, var / sd**2)
        corr = np.corrcoef(x.T)[np.triu_indices(dim, 1)]
        assert np.all(np.abs(corr) < z / np.sqrt(n)), (i, corr)


def test_gauss_markov_walk_has_its_stationary_std_and_correlation():
    """walk = { std, tau }: sampled exactly at the period h, each edge's walk is an AR(1) of
    coefficient phi = exp(-h / tau) and stationary std ``std`` from its first sample on; xi_i's
    walk has variance scale_i std^2 and lag-1 autocorrelation phi (99 % intervals, per follower
    and component; the sample variance of an AR(1) mean-zero process has relative standard error
    sqrt(2 (1 + phi^2) / ((1 - phi^2) n)))."""
    std, tau = [0.01, 0.002], 0.01                     # 10 ms: 10 periods, so 20 000 periods hold ~2000 of them
    setup, walk = _frozen({"walk": {"std": std, "tau": tau}})
    n, N, dim = walk.shape
    phi = np.exp(-1e-3 / tau)
    sigma = np.array([std[0]] * 3 + [std[1]] * 3)
    scale = _scale(setup)
    a = 0.01 / (2 * N * dim)
    z = stats.norm.ppf(1 - a / 2)
    rel = np.sqrt(2 * (1 + phi**2) / ((1 - phi**2) * n))
    for i in range(N):
        x = walk[:, i]
        ratio = x.var(axis=0) / (scale[i] * sigma**2)
        assert np.all(np.abs(ratio - 1.0) < z * rel), (i, ratio)
        xc = x - x.mean(axis=0)
        r1 = np.sum(xc[1:] * xc[:-1], axis=0) / np.sum(xc * xc, axis=0)
        assert np.all(np.abs(r1 - phi) < z * np.sqrt((1 - phi**2) / n)), (i, r1)


def test_quantised_measurements_and_bias():
    """quantum = [q_p, q_v] with a bias: every edge measurement is the true relative state plus the
    bias rounded to the quantum, so with the states at rest xi_i is exactly
    sum_j a_ij Q(bias) + a_i0 Q(bias), the same every period."""
    q, bias = [0.01, 0.001], [0.0234, -0.0041]
    setup, xi = _frozen({"quantum": q, "bias": bias}, periods=50)
    w_sum = np.zeros(setup.graph.n_followers)
    for (i, _), w in zip(setup.graph.edges, setup.graph.weights):
        w_sum[setup.graph.followers.index(i)] += w
    qb = np.array([q[0] * np.round(bias[0] / q[0])] * 3 + [q[1] * np.round(bias[1] / q[1])] * 3)
    np.testing.assert_allclose(xi, np.broadcast_to(w_sum[:, None] * qb, xi.shape), rtol=1e-12, atol=0)
    assert qb[0] == 0.02 and qb[3] == -0.004


def test_a_layer_without_errors_of_its_own_runs_its_exact_function_and_measures_the_closed_form():
    """With a delay, links that drop and a graph that switches but no noise, walk, bias or quantum,
    the layer runs :func:`sense_exact` (compiled without the errors' code), and every period's xi
    is the closed form: zero until the first measurement arrives, then
    sum_j a_ij (x_i - x_j) + a_i0 (x_i - x_0) over the edges of the period's graph whose link
    delivered, of the states measured d periods before (to 1e-12: another order of the sums), and
    bit for bit what the full :func:`sense` gives on the same layer; on one graph too (its CSR
    products, then the dropped edges taken out)."""
    from controllers.abi import Typed
    from dacdr.faults.sensing import Sensing, sense, sense_exact
    from dacdr.faults.spec import SensingSpec
    from dacdr.faults.switching import Mode, Schedule
    from dacdr.graphs import Digraph
    g1 = Digraph.from_edges([0], [(1, 0), (2, 1), (3, 2), (3, 1)], weights=[1.0, 0.5, 2.0, 1.5])
    g2 = Digraph.from_edges([0], [(1, 0), (2, 1), (3, 2), (3, 1), (2, 3)], weights=[1.0, 0.5, 2.0, 1.5, 0.7])
    rng = np.random.default_rng(11)
    d, periods = 3, 120
    xF, xL = rng.standard_normal((periods, 3, 6)), rng.standard_normal((periods, 1, 6))
    for schedule in (g1, Schedule((Mode(0, 0.0, g1, ()), Mode(1, 0.05, g2, ())), g2, None)):
        modes = [(0, g1)] if schedule is g1 else [(0, g1), (50, g2)]
        exact, full = (Sensing(schedule, 1e-3, SensingSpec(delay=d * 1e-3), dropping=True) for _ in range(2))
        assert exact.function is sense_exact
        full._sense = Typed(sense)
        drops = rng.random((periods, len(exact.edges))) < 0.3
        for k in range(periods):
            a = exact.measure(k, xF[k], xL[k], drops[k])
            np.testing.assert_array_equal(a, full.measure(k, xF[k], xL[k], drops[k]))
            want = np.zeros((3, 6))
            if k >= d:
                g = [gr for start, gr in modes if start <= k][-1]
                x = {0: xL[k - d][0], 1: xF[k - d][0], 2: xF[k - d][1], 3: xF[k - d][2]}
                for (i, j), w in zip(g.edges, g.weights):
                    if not drops[k][exact.edges.index((i, j))]:
                        want[i - 1] += w * (x[i] - x[j])
            np.testing.assert_allclose(a, want, rtol=0, atol=1e-12)


def test_a_position_and_velocity_pair_applies_by_the_models_positions():
    """``[sensing] noise``, ``bias`` (given or drawn) and ``walk`` give a [position, velocity] pair:
    the first for the entries of x that ``[dynamics] positions`` names, the second for the others,
    on a model of any size (a 2-D double integrator, x = (px, py, vx, vy), positions [0, 1]; an
    oscillator, x = (q, q'), positions [0]), as Hill's x[0:3] and x[3:6].  One edge of weight 1: the
    measured xi of zero states is the edge's error itself."""
    from dacdr.faults.sensing import Sensing
    from dacdr.faults.spec import SensingSpec
    from dacdr.graphs import Digraph
    g = Digraph.from_edges([0], [(1, 0)])
    for n, positions in ((4, (0, 1)), (2, (0,)), (6, None)):
        want = np.where(np.isin(np.arange(n), (0, 1, 2) if positions is None else positions), 0.01, 0.02)
        zF, zL = np.zeros((1, n)), np.zeros((1, n))
        s = Sensing(g, 1e-3, SensingSpec(noise=(0.01, 0.02)), seed=3, n=n, positions=positions)
        white = np.stack([s.measure(k, zF, zL)[0] for k in range(4000)])
        np.testing.assert_allclose(white.std(axis=0), want, rtol=0.05)          # 4000 draws: ~1.1 % of std
        s = Sensing(g, 1e-3, SensingSpec(bias=(0.01, 0.02)), n=n, positions=positions)
        np.testing.assert_array_equal(s.measure(0, zF, zL)[0], want)
        s = Sensing(g, 1e-3, SensingSpec(bias_std=(0.01, 0.02)), seed=3, n=n, positions=positions)
        drawn = s.measure(0, zF, zL)[0]
        assert drawn.shape == (n,) and np.all(drawn != 0.0)
        s = Sensing(g, 1e-3, SensingSpec(walk_std=(0.01, 0.02), walk_tau=1e-3), seed=3, n=n, positions=positions)
        walk = np.stack([s.measure(k, zF, zL)[0] for k in range(4000)])      # tau = one period: near white
        np.testing.assert_allclose(walk.std(axis=0), want, rtol=0.1)
