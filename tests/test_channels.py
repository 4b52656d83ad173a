"""The links' channels against their closed forms (../shared/notes/faults.md), over 1e5 messages.

Loss indicators are read from what the communication layer decides for each period: with
``on_loss = "zero"`` and no delay, a link's edge is left out of the period exactly when its
message was lost (``Network.route``).  Every interval below is a 99 % interval.
"""

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from dacdr.config import parse_experiment
from dacdr.faults.network import Network
from dacdr.faults.spec import LinkSpec, Loss, NetworkSpec
from dacdr.graphs import Digraph
from dacdr.runner import simulate
from dacdr.assembly import build_setup

ROOT = Path(__file__).resolve().parents[1]
Z99 = stats.norm.ppf(0.995)
GRAPH = Digraph.from_edges([0], [(1, 0), (2, 1), (3, 2), (3, 1)])          # links (2, 1), (3, 1), (3, 2)


def _indicators(loss: Loss, periods: int, seed: int = 0) -> tuple[np.ndarray, Network]:
    """(periods, links) bool: the message of each period on each link was lost."""
    net = Network(GRAPH, 1e-3, NetworkSpec(LinkSpec(loss=loss, on_loss="zero")), seed=seed, payload=6)
    col = {e: c for c, e in enumerate(GRAPH.edges)}
    cols = [col[e] for e in net.links]
    lost = np.empty((periods, len(cols)), bool)
    for k in range(periods):
        lost[k] = net.route(k)[cols]
    return lost, net


def test_bernoulli_loss_within_its_binomial_interval():
    n, p = 100_000, 0.1
    lost, net = _indicators(Loss("bernoulli", p), n)
    lo, hi = stats.binom.interval(0.99, n, p)
    for c in range(lost.shape[1]):
        assert lo <= lost[:, c].sum() <= hi, (c, lost[:, c].sum(), lo, hi)
    # the layer's own counts are the same losses
    assert [s["lost"] for s in net.link_stats()] == lost.sum(axis=0).tolist()
    assert all(s["sent"] == n for s in net.link_stats())


def _markov_interval(mean: float, rho: float, n: int) -> float:
    """Half-width of the 99 % interval of the mean of n samples of a two-state chain's indicator
    (variance pi (1 - pi), lag-k correlation rho^k)."""
    return Z99 * np.sqrt(mean * (1 - mean) / n * (1 + rho) / (1 - rho))


def test_gilbert_elliott_stationary_loss_run_length_and_correlation():
    """loss_good = 0, loss_bad = 1: the loss indicator is the chain's state: its mean is
    p / (p + r), its bad runs are geometric with mean 1 / r, and its lag-1 autocorrelation is
    1 - p - r (Bartlett: the estimate's variance (1 - rho^2) / n)."""
    n, p, r = 200_000, 0.05, 0.3
    lost, _ = _indicators(Loss("gilbert_elliott", p, r, 1.0, 0.0), n, seed=1)
    pi, rho = p / (p + r), 1.0 - p - r
    for c in range(lost.shape[1]):
        x = lost[:, c].astype(float)
        assert abs(x.mean() - pi) < _markov_interval(pi, rho, n), (c, x.mean(), pi)
        # runs of losses
        edges = np.diff(np.concatenate([[0], x, [0]]))
        runs = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
        m = len(runs)
        sd = np.sqrt((1 - r) / r**2 / m)                    # geometric: variance (1 - r) / r^2
        assert abs(runs.mean() - 1 / r) < Z99 * sd, (c, runs.mean(), 1 / r)
        xc = x - x.mean()
        r1 = np.dot(xc[1:], xc[:-1]) / np.dot(xc, xc)
        assert abs(r1 - rho) < Z99 * np.sqrt((1 - rho**2) / n), (c, r1, rho)


def test_gilbert_elliott_stationary_loss_with_partial_losses():
    """loss_bad = 0.8, loss_good = 0.02: the loss fraction is (r loss_good + p loss_bad) / (p + r)."""
    n, p, r, lb, lg = 200_000, 0.1, 0.4, 0.8, 0.02
    lost, _ = _indicators(Loss("gilbert_elliott", p, r, lb, lg), n, seed=2)
    expect = (r * lg + p * lb) / (p + r)
    # a hidden-Markov indicator: variance f (1 - f) and lag-k covariance (lb - lg)^2 pi (1 - pi) rho^k
    pi, rho = p / (p + r), 1.0 - p - r
    var = expect * (1 - expect) + 2.0 * (lb - lg) ** 2 * pi * (1 - pi) * rho / (1 - rho)
    half = Z99 * np.sqrt(var / n)
    for c in range(lost.shape[1]):
        assert abs(lost[:, c].mean() - expect) < half, (c, lost[:, c].mean(), expect)


def test_loss_on_two_links_is_uncorrelated():
    """Each link draws from its own stream: the cross-correlation of two links' loss indicators is
    0 within its 99 % interval (two independent chains: variance (1 + rho^2) / (1 - rho^2) / n)."""
    n, p, r = 200_000, 0.05, 0.3
    lost, _ = _indicators(Loss("gilbert_elliott", p, r), n, seed=3)
    rho = 1.0 - p - r
    a, b = (lost[:, c].astype(float) for c in (0, 1))
    a -= a.mean()
    b -= b.mean()
    cc = np.dot(a, b) / np.sqrt(np.dot(a, a) * np.dot(b, b))
    assert abs(cc) < Z99 * np.sqrt((1 + rho**2) / (1 - rho**2) / n), cc


def test_a_run_counts_its_losses_per_link():
    """A real run (linear-sampled, case 2's graph, Bernoulli 0.1 on every link, 17 s at 1 kHz: 1e5
    messages over its 6 links): summary.json's per-link counts are whole and the loss fraction of
    all of them is within its binomial interval; with hold, every period's message in use is at
    most the longest loss burst old."""
    doc = tomllib.loads((ROOT / "experiments" / "paper" / "case2.toml").read_text())
    doc["experiment"].update(duration=17.0, log_rate=10.0)
    doc["network"] = {"loss": 0.1}
    out, info = simulate(build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant="linear-sampled")))
    links = info["links"]
    assert [ln["edge"] for ln in links] == [[1, 5], [2, 5], [3, 1], [3, 2], [4, 3], [5, 4]]
    sent = sum(ln["sent"] for ln in links)
    lost = sum(ln["lost"] for ln in links)
    assert sent == 6 * 17_001 and sent >= 1e5
    lo, hi = stats.binom.interval(0.99, sent, 0.1)
    assert lo <= lost <= hi
    for ln in links:
        assert ln["delivered"] + ln["lost"] + ln["discarded"] == ln["sent"]
        assert ln["max_age_s"] == pytest.approx(ln["longest_loss_burst"] * 1e-3)
