"""The sensing layer: what each follower measures of its relative states, ideal or not.

Each relative measurement is made per edge of the graph active in the period: ``x_i - x_j``
for every in-neighbour j, ``x_i - x_0`` for a leader.  With ``[sensing]`` (pairs are
(position, velocity), the same value on each of the three components) edge e's measurement
in control period k is

.. math::

    m_{e,k} = Q\\big(x_i - x_j + n_{e,k} + b_e + w_{e,k}\\big),\\qquad
    \\xi_i = \\sum_j a_{ij} m_{ij} + a_{i0} m_{i0}

* ``n``: white Gaussian noise, ``noise`` the std per component and period,
* ``b``: a constant bias, ``bias = [pos, vel]`` as given, or ``bias = { std = [..] }`` drawn
  once per edge,
* ``w``: a first-order Gauss-Markov walk of stationary std ``walk.std`` and time constant
  ``walk.tau``: ``w_0 ~ N(0, std^2)``, ``w_k = phi w_{k-1} + std sqrt(1 - phi^2) nu_k`` with
  ``phi = exp(-h / tau)`` (exact sampling of the continuous process at the period h),
* ``Q``: rounding to the nearest multiple of ``quantum`` (per component; 0: none),
* ``delay`` (s, rounded up to a whole number d of periods): the controllers in period k get
  the relative states measured in period k - d (with that period's errors), summed over the
  edges of their neighbourhood in period k; before the first measurement arrives (k < d) they
  get xi = 0, as a delay line that starts empty.

An edge whose link has no usable message in the period (``on_loss = "zero"``, or before the
link's first message: :mod:`dacdr.faults.network`) is left out of the follower's xi as it is
out of its e: the follower runs the protocol on the neighbourhood it has that period, as on a
switching graph, so that each edge's term ``a_ij ((theta_i - theta_j) - (x_i - x_j))`` is
whole or absent.

With independent edge noise of covariance Sigma, the noise in xi_i has covariance
``(sum_j a_ij^2 + a_i0^2) Sigma``: an agent with more in-neighbours sees more noise.  Without
quantisation the edge errors are added to the exact sum ``L1 x_F + L2 x_L`` (so a zero error
leaves it bit for bit as without ``[sensing]``); with it, xi is built from the edge
measurements.  Every draw comes from the edge's own stream (:mod:`dacdr.faults.streams`).

This module is the one place these semantics are written: both sampled plants run it, from
Python at a log sample's period and inside the compiled loop of whole periods
(:mod:`dacdr.testbed.loop`) otherwise, the same compiled :func:`sense` each time.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from controllers.abi import Typed
from dacdr.csr import ADD, SET, csr_arrays, csr_product
from dacdr.faults import streams
from dacdr.faults.spec import period_at

__all__ = ["Sensing", "SensingArrays", "sense", "sense_exact"]

#: the sensing layer's arrays, as :func:`sense` takes them: what is on (noisy, walking, quant,
#: delayed, biased, dropping, switching), the modes' first periods, the run's graph (L1, L2:
#: :class:`dacdr.csr.CSR`), the edges (receiver and sender rows, from a leader, weight per mode
#: (modes, edges)), the edges' stream keys, the white and walk stds (2 n,), the biases (edges, n),
#: the walks' states (edges, n), their phi and drive (n,), the quanta (n,), the delay lines
#: (d + 1, N or M, n) and the last period sensed (1,)
SensingArrays = namedtuple("SensingArrays", (
    "noisy", "walking", "quant", "delayed", "biased", "dropping", "switching", "mode_start", "L1", "L2", "e_recv",
    "e_send", "e_lead", "e_w", "keys_noise", "keys_walk", "std", "bias", "walk", "phi", "drive", "quantum",
    "ring_followers", "ring_leaders", "last"))


@njit(cache=True, error_model="numpy", nogil=True)
def _mode(k, mode_start):
    """The mode of control period k: the last whose first period is <= k (mode_start ascending;
    two modes starting in the same period: the later one)."""
    if mode_start.shape[0] == 1:
        return 0
    lo, hi = 0, mode_start.shape[0]             # the first index whose start is > k (np.searchsorted's "right")
    while lo < hi:
        mid = (lo + hi) // 2
        if mode_start[mid] <= k:
            lo = mid + 1
        else:
            hi = mid
    return max(lo - 1, 0)


@njit(cache=True, error_model="numpy", nogil=True)
def _put(ring, slot, x):
    """ring[slot] = x, entry by entry (a slice assignment's shape check would compile numba's
    error formatting: seconds of a first run)."""
    for r in range(x.shape[0]):
        for c in range(x.shape[1]):
            ring[slot, r, c] = x[r, c]


@njit(cache=True, error_model="numpy", nogil=True)
def _zero(X):
    """X[:, :] = 0, entry by entry (as :func:`_put`)."""
    for r in range(X.shape[0]):
        for c in range(X.shape[1]):
            X[r, c] = 0.0


@njit(cache=True, error_model="numpy", nogil=True)
def sense_exact(k, xF, xL, S, XI, DROP):
    """:func:`sense` without the edges' own errors (noise, walk, bias, quantum), for a layer that
    has none of them (delays, losses and switching graphs alone), compiled without their code: the
    delay line, then the exact relative states over the period's graph without the edges DROP
    leaves out (zero where the edges' measurements are quantised: :func:`sense` forms those).
    Returns the period the states were measured in, or -1 where nothing measured has arrived yet
    (XI zero): an int64, as the compiled loop calls it through its address."""
    mode_start, e_recv, e_send, e_lead, e_w = S.mode_start, S.e_recv, S.e_send, S.e_lead, S.e_w
    quant, delayed, dropping, switching, last = S.quant, S.delayed, S.dropping, S.switching, S.last
    m = _mode(k, mode_start)
    n = XI.shape[1]
    last[0] = k
    km = k                                        # the period the relative states were measured in
    if delayed:
        ringF, ringL = S.ring_followers, S.ring_leaders
        D = ringF.shape[0] - 1
        _put(ringF, k % (D + 1), xF)
        _put(ringL, k % (D + 1), xL)
        if k < D:                                 # nothing measured has arrived yet
            _zero(XI)
            return -1
        km = k - D
        xF = ringF[km % (D + 1)]
        xL = ringL[km % (D + 1)]
    if not quant and not switching:                # one graph: L1 x_F + L2 x_L over its CSR rows
        csr_product(S.L1.indptr, S.L1.indices, S.L1.data, xF, XI, SET)
        csr_product(S.L2.indptr, S.L2.indices, S.L2.data, xL, XI, ADD)
        if dropping:
            for e in range(e_recv.shape[0]):
                if DROP[e]:
                    i, j = e_recv[e], e_send[e]
                    for c in range(n):
                        XI[i, c] -= e_w[m, e] * (xF[i, c] - (xL[j, c] if e_lead[e] else xF[j, c]))
    else:
        _zero(XI)
        if not quant:                              # the graph of the period, edge by edge
            for e in range(e_recv.shape[0]):
                a_e = e_w[m, e]
                if a_e == 0.0 or DROP[e]:
                    continue
                i, j = e_recv[e], e_send[e]
                for c in range(n):
                    XI[i, c] += a_e * (xF[i, c] - (xL[j, c] if e_lead[e] else xF[j, c]))
    return km


@njit(cache=True, error_model="numpy", nogil=True)
def sense(k, xF, xL, S, XI, DROP):
    """The controllers' xi (N, n) of control period ``k`` into XI, from the measured states xF
    (N, n) and xL (M, n); S: the layer's arrays (:attr:`Sensing.compiled`); DROP (edges,): the
    edges the communication layer leaves out this period (no usable message on the link).
    Called once per period, in order (the walk and the delay line are states).  Returns 0 (a
    function of an int64 result: the compiled loop calls it through its address)."""
    km = sense_exact(k, xF, xL, S, XI, DROP)
    if km < 0:
        return np.int64(0)
    e_recv, e_send, e_lead, e_w = S.e_recv, S.e_send, S.e_lead, S.e_w
    std, bias, walk, phi, drive, quantum = S.std, S.bias, S.walk, S.phi, S.drive, S.quantum
    noisy, walking, quant, biased = S.noisy, S.walking, S.quant, S.biased
    m = _mode(k, S.mode_start)
    n = XI.shape[1]
    if S.delayed:
        D = S.ring_followers.shape[0] - 1
        xF = S.ring_followers[km % (D + 1)]
        xL = S.ring_leaders[km % (D + 1)]
    if noisy or walking or quant or biased:
        w = np.empty(8, np.uint64)
        nu = np.zeros((2, n))                          # the edge's walk and white-noise normals
        for e in range(e_recv.shape[0]):
            a_e = e_w[m, e]
            skip = a_e == 0.0 or DROP[e]
            # one place draws both streams: the walk's (every edge, active or not) and the noise's
            for src in range(2):
                if (src == 0 and not walking) or (src == 1 and (skip or not noisy)):
                    continue
                k0 = S.keys_walk[e, 0] if src == 0 else S.keys_noise[e, 0]
                k1 = S.keys_walk[e, 1] if src == 0 else S.keys_noise[e, 1]
                used = streams.start(w, km, k0, k1)
                for c in range(n):
                    nu[src, c], used = streams.normal(w, used, km, k0, k1)
            if walking:
                for c in range(n):
                    walk[e, c] = std[n + c] * nu[0, c] if km == 0 else phi * walk[e, c] + drive[c] * nu[0, c]
            if skip:
                continue
            i, j, lead = e_recv[e], e_send[e], e_lead[e]
            for c in range(n):
                v = bias[e, c]
                if walking:
                    v += walk[e, c]
                if noisy:
                    v += std[c] * nu[1, c]
                if quant:
                    v += xF[i, c] - (xL[j, c] if lead else xF[j, c])
                    if quantum[c] > 0.0:
                        v = quantum[c] * np.round(v / quantum[c])
                XI[i, c] += a_e * v
    return np.int64(0)


class Sensing:
    """The sensing layer of a run: ``measure(k, xF, xL)`` the controllers' xi of period k,
    ``xi(xF, xL)`` the exact relative states over the run's graph (the union of a schedule's).

    Parameters
    ----------
    schedule : dacdr.faults.switching.Schedule or dacdr.graphs.Digraph
        The graphs (a Digraph: one graph throughout).
    control_dt : float
        The control period (s): mode starts and the delay in periods.
    spec : dacdr.faults.spec.SensingSpec, optional
        ``[sensing]``; None: exact measurements.
    seed : int
        The run seed (the edges' streams).
    n : int
        State dimension (6 in the Hill frame: position, velocity).
    """

    def __init__(self, schedule, control_dt: float = 1.0, spec=None, *, seed: int = 0, n: int = 6,
                 dropping: bool = False, positions=None):
        from dacdr.faults.switching import Schedule, Mode
        if not isinstance(schedule, Schedule):
            schedule = Schedule((Mode(0, 0.0, schedule, ()),), schedule, None)
        self.schedule = schedule
        g = schedule.union
        self.L1, self.L2 = g.L1.tocsr(), g.L2.tocsr()
        # (indptr, indices, data) of the run's graph (also the compiled loop's)
        self.L1_csr, self.L2_csr = csr_arrays(self.L1), csr_arrays(self.L2)
        N = g.n_followers
        mode_start = schedule.start_periods(control_dt)

        # the edges of the union, each with its weight in each mode
        edges, W = schedule.link_weights()
        row = {a: r for r, a in enumerate(g.followers)}
        lrow = {a: r for r, a in enumerate(g.leaders)}
        e_recv = np.array([row[i] for i, _ in edges], np.int64)
        e_lead = np.array([j in lrow for _, j in edges], np.bool_)
        e_send = np.array([lrow[j] if j in lrow else row[j] for _, j in edges], np.int64)
        E = len(edges)
        sp = spec
        noise = sp is not None and sp.noise is not None and any(sp.noise)
        walking = sp is not None and sp.walk_std is not None and any(sp.walk_std)
        # a [position, velocity] pair per entry of x: the first for the entries ``positions`` names
        # (``[dynamics] positions``; Hill's x[0:3]), the second for the others
        is_pos = np.zeros(n, np.bool_)
        is_pos[list(range(min(3, n)) if positions is None else positions)] = True

        def per_entry(pair):
            return np.where(is_pos, float(pair[0]), float(pair[1]))
        quantum = np.zeros(n)
        if sp is not None and sp.quantum is not None:
            quantum[:] = per_entry(sp.quantum)
        quant = bool(np.any(quantum > 0))
        std = np.zeros(2 * n)                     # [white (n), walk (n)]
        if noise:
            std[:n] = per_entry(sp.noise)
        phi, drive = 0.0, np.zeros(n)
        if walking:
            std[n:] = per_entry(sp.walk_std)
            phi = math.exp(-control_dt / sp.walk_tau)
            drive = std[n:] * math.sqrt(1.0 - phi * phi)
        bias = np.zeros((E, n))
        if sp is not None and sp.bias is not None:
            bias[:, :] = per_entry(sp.bias)
        if sp is not None and sp.bias_std is not None and any(sp.bias_std):
            scale = per_entry(sp.bias_std)
            for r, (i, j) in enumerate(edges):
                bias[r] = scale * streams.generator(seed, "sensing.bias", i, j).standard_normal(n)
        biased = bool(np.any(bias != 0.0))
        d = period_at(sp.delay if sp is not None else 0.0, control_dt)
        self.delay_periods = d
        self.edges = edges
        self.ideal = not (noise or biased or walking or quant or d > 0 or schedule.switching or dropping)
        self.compiled = SensingArrays(
            noisy=noise, walking=walking, quant=quant, delayed=d > 0, biased=biased, dropping=dropping,
            switching=schedule.switching, mode_start=mode_start, L1=self.L1_csr, L2=self.L2_csr, e_recv=e_recv,
            e_send=e_send, e_lead=e_lead, e_w=np.ascontiguousarray(W), keys_noise=streams.keys(seed, "sensing.noise", edges),
            keys_walk=streams.keys(seed, "sensing.walk", edges), std=std, bias=bias, walk=np.zeros((E, n)),
            phi=float(phi), drive=drive, quantum=quantum, ring_followers=np.zeros((d + 1, N, n)),
            ring_leaders=np.zeros((d + 1, g.n_leaders, n)), last=np.full(1, -1, np.int64))
        self.N, self.n = N, n
        self.no_drop = np.zeros(E, np.bool_)
        #: the compiled function of a period (:func:`sense`; :func:`sense_exact` where no edge's
        #: measurement has an error of its own: what a run compiles of this layer)
        self.function = sense if noise or walking or quant or biased else sense_exact
        self._sense = Typed(self.function)          # the arrays keep their types
        self._products = (Typed(csr_product), Typed(csr_product))       # xi's, at every period: typed once

    def measure(self, k: int, xF, xL, drop=None) -> np.ndarray:
        """The controllers' xi (N, n) of control period ``k`` (once per period, in order), without
        the edges ``drop`` (edges,) bool (:meth:`dacdr.faults.network.Network.route`)."""
        if self.ideal and (drop is None or not drop.any()):
            return self.xi(xF, xL)           # the graph's CSR products: what sense() does then, not compiled with it
        out = np.empty((self.N, self.n))
        xF, xL = np.ascontiguousarray(xF, float), np.ascontiguousarray(xL, float)
        drop = self.no_drop if drop is None else drop
        self._sense(int(k), xF, xL, self.compiled, out, drop)
        return out

    def xi(self, xF, xL) -> np.ndarray:
        """(N, n): the exact sum_j a_ij (x_i - x_j) + a_i0 (x_i - x_0) over the run's graph."""
        xF, xL = np.ascontiguousarray(xF, float), np.ascontiguousarray(xL, float)
        out = np.empty((self.L1.shape[0], xF.shape[1]))
        followers, leaders = self._products
        followers(*self.L1_csr, xF, out, False)
        leaders(*self.L2_csr, xL, out, True)
        return out
