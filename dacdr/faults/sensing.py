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
  the xi measured in period k - d (with the graph of then); before the first one arrives
  (k < d) they get xi = 0, as a delay line that starts empty.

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

import numpy as np
from numba import njit

from dacdr.csr import csr_arrays, csr_product
from dacdr.faults import streams

__all__ = ["Sensing", "sense"]


@njit(cache=True, error_model="numpy", nogil=True)
def _mode(k, mode_start):
    m = 0
    for j in range(1, mode_start.shape[0]):
        if mode_start[j] <= k:
            m = j
    return m


@njit(cache=True, error_model="numpy", nogil=True)
def sense(k, xF, xL, S, XI):
    """The controllers' xi (N, n) of control period ``k`` into XI, from the measured states xF
    (N, n) and xL (M, n); S: the layer's arrays (:attr:`Sensing.compiled`).  Called once per
    period, in order (the walk and the delay line are states)."""
    (flags, mode_start, p1, i1, d1, o1, p2, i2, d2, o2, e_recv, e_send, e_lead, e_w, keys_n, keys_w, std, bias,
     walk, phi, drive, quantum, ring, last) = S
    noisy, walking, quant, delayed, biased = flags[0], flags[1], flags[2], flags[3], flags[4]
    m = _mode(k, mode_start)
    N, n = XI.shape
    out = ring[k % ring.shape[0]] if delayed else XI
    if not quant:
        a, b = o1[m], o1[m + 1]
        csr_product(p1[m], i1[a:b], d1[a:b], xF, out, False)
        a, b = o2[m], o2[m + 1]
        csr_product(p2[m], i2[a:b], d2[a:b], xL, out, True)
    else:
        for i in range(N):
            for c in range(n):
                out[i, c] = 0.0
    if noisy or walking or quant or biased:
        w = np.empty(8, np.uint64)
        err = np.empty(n)
        for e in range(e_recv.shape[0]):
            if walking:                              # the walk moves on every edge, active or not
                used = streams.start(w, k, keys_w[e, 0], keys_w[e, 1])
                for c in range(n):
                    nu, used = streams.normal(w, used, k, keys_w[e, 0], keys_w[e, 1])
                    walk[e, c] = std[n + c] * nu if k == 0 else phi * walk[e, c] + drive[c] * nu
            a_e = e_w[m, e]
            if a_e == 0.0:
                continue
            for c in range(n):
                err[c] = bias[e, c] + (walk[e, c] if walking else 0.0)
            if noisy:
                used = streams.start(w, k, keys_n[e, 0], keys_n[e, 1])
                for c in range(n):
                    nu, used = streams.normal(w, used, k, keys_n[e, 0], keys_n[e, 1])
                    err[c] += std[c] * nu
            i = e_recv[e]
            j = e_send[e]
            if quant:
                for c in range(n):
                    v = xF[i, c] - (xL[j, c] if e_lead[e] else xF[j, c]) + err[c]
                    if quantum[c] > 0.0:
                        v = quantum[c] * np.round(v / quantum[c])
                    out[i, c] += a_e * v
            else:
                for c in range(n):
                    out[i, c] += a_e * err[c]
    last[0] = k
    if delayed:
        d = ring.shape[0] - 1
        if k >= d:
            XI[:, :] = ring[(k - d) % ring.shape[0]]
        else:
            XI[:, :] = 0.0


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

    def __init__(self, schedule, control_dt: float = 1.0, spec=None, *, seed: int = 0, n: int = 6):
        from dacdr.faults.switching import Schedule, Mode
        if not isinstance(schedule, Schedule):
            schedule = Schedule((Mode(0, 0.0, schedule, ()),), schedule, None)
        self.schedule = schedule
        g = schedule.union
        self.L1, self.L2 = g.L1.tocsr(), g.L2.tocsr()
        # (indptr, indices, data) of the run's graph (also the compiled loop's)
        self.L1_csr, self.L2_csr = csr_arrays(self.L1), csr_arrays(self.L2)
        N = g.n_followers
        modes = schedule.modes
        mode_start = schedule.start_periods(control_dt)
        per1 = [csr_arrays(m.graph.L1) for m in modes]
        per2 = [csr_arrays(m.graph.L2) for m in modes]

        def stack(per):
            ptr = np.stack([p[0] for p in per]).astype(np.int64)
            off = np.cumsum([0] + [len(p[1]) for p in per]).astype(np.int64)
            return (ptr, np.concatenate([p[1] for p in per]).astype(np.int64),
                    np.concatenate([p[2] for p in per]).astype(float), off)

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
        quantum = np.zeros(n)
        if sp is not None and sp.quantum is not None:
            quantum[:3], quantum[3:] = sp.quantum[0], sp.quantum[1]
        quant = bool(np.any(quantum > 0))
        std = np.zeros(2 * n)                     # [white (n), walk (n)]
        if noise:
            std[:3], std[3:n] = sp.noise[0], sp.noise[1]
        phi, drive = 0.0, np.zeros(n)
        if walking:
            std[n:n + 3], std[n + 3:] = sp.walk_std[0], sp.walk_std[1]
            phi = math.exp(-control_dt / sp.walk_tau)
            drive = std[n:] * math.sqrt(1.0 - phi * phi)
        bias = np.zeros((E, n))
        if sp is not None and sp.bias is not None:
            bias[:, :3], bias[:, 3:] = sp.bias[0], sp.bias[1]
        if sp is not None and sp.bias_std is not None and any(sp.bias_std):
            scale = np.array([sp.bias_std[0]] * 3 + [sp.bias_std[1]] * 3)
            for r, (i, j) in enumerate(edges):
                bias[r] = scale * streams.generator(seed, "sensing.bias", i, j).standard_normal(n)
        biased = bool(np.any(bias != 0.0))
        d = int(math.ceil((sp.delay if sp is not None else 0.0) / control_dt - 1e-9))
        self.delay_periods = d
        self.edges = edges
        self.ideal = not (noise or biased or walking or quant or d > 0 or schedule.switching)
        self.compiled = (np.array([noise, walking, quant, d > 0, biased], np.bool_), mode_start, *stack(per1), *stack(per2),
                         e_recv, e_send, e_lead, np.ascontiguousarray(W), streams.keys(seed, "sensing.noise", edges),
                         streams.keys(seed, "sensing.walk", edges), std, bias, np.zeros((E, n)), float(phi), drive,
                         quantum, np.zeros((d + 1, N, n)), np.full(1, -1, np.int64))
        self.N, self.n = N, n

    def measure(self, k: int, xF, xL) -> np.ndarray:
        """The controllers' xi (N, n) of control period ``k`` (once per period, in order)."""
        out = np.empty((self.N, self.n))
        sense(int(k), np.ascontiguousarray(xF, float), np.ascontiguousarray(xL, float), self.compiled, out)
        return out

    def xi(self, xF, xL) -> np.ndarray:
        """(N, n): the exact sum_j a_ij (x_i - x_j) + a_i0 (x_i - x_0) over the run's graph."""
        xF, xL = np.ascontiguousarray(xF, float), np.ascontiguousarray(xL, float)
        out = np.empty((self.L1.shape[0], xF.shape[1]))
        csr_product(*self.L1_csr, xF, out, False)
        csr_product(*self.L2_csr, xL, out, True)
        return out
