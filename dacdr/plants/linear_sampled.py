"""The ``linear-sampled`` plant: the linear model discretised exactly under held input.

It runs in the sampled-data loop (:func:`dacdr.sampled.run_sampled`) as the MuJoCo plant does,
with the same controllers, layers and timing, so that the two differ only in the physics.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit
from scipy.linalg import expm

from controllers.abi import Typed
from dacdr.assembly import Setup, split_initial_x
from dacdr.csr import SET, matmul_t
from dacdr.disturbance import modes_at
from dacdr.errors import DivergedError

__all__ = ["LinearSampledPlant"]

#: what the compiled period of :class:`LinearSampledPlant` takes: Phi (n, n), the followers' Gd
#: (N, n, s) and input matrices Gu (N, n, m) (each one's, or the one of all as (1, n, m)), the
#: disturbance's modes (V, lambda, c: d(t) = Re(V (exp(lambda t) c))), and work arrays: d (N, s),
#: the followers' next states a (N, n) and the leaders' b (M, n)
Period = namedtuple("Period", "Phi Gd Gu V lam c d a b")


@njit(cache=True, nogil=True, error_model="numpy")
def _step(xF, xL, u, t, K):
    """One period from t: xF <- xF Phi^T + Gd d(t) + Gu u, xL <- xL Phi^T, in place; returns the
    first follower row whose state is no longer finite, or -1."""
    N, n = xF.shape
    s, m = K.Gd.shape[2], u.shape[1]
    one = K.Gu.shape[0] == 1
    modes_at(K.V, K.lam, K.c, t, K.d)                       # d(t_k), exactly
    for i in range(N):
        g = 0 if one else i
        for r in range(n):
            a = 0.0
            for j in range(n):
                a += xF[i, j] * K.Phi[r, j]
            b = 0.0
            for j in range(s):
                b += K.Gd[i, r, j] * K.d[i, j]
            bu = 0.0
            for j in range(m):
                bu += K.Gu[g, r, j] * u[i, j]
            K.a[i, r] = a + b + bu
    bad = -1
    for i in range(N):
        for r in range(n):
            xF[i, r] = K.a[i, r]
            if bad < 0 and not np.isfinite(xF[i, r]):
                bad = i
    matmul_t(xL, K.Phi, K.b, SET)                          # the leaders: xL Phi^T
    for i in range(xL.shape[0]):
        for r in range(n):
            xL[i, r] = K.b[i, r]
    return bad


class LinearSampledPlant:
    """The linear model discretised exactly under held input, with the harmonic
    disturbance integrated exactly.

    Over a period h, per follower,

    .. math::

        \\exp\\left(\\begin{bmatrix} A & E & B_i \\\\ 0 & S_i & 0 \\\\ 0 & 0 & 0\\end{bmatrix} h\\right)
        = \\begin{bmatrix} \\Phi & \\Gamma_{d,i} & \\Gamma_{u,i} \\\\ \\cdot & \\cdot & \\cdot \\end{bmatrix},
        \\qquad x_{k+1} = \\Phi x_k + \\Gamma_{d,i} d_i(t_k) + \\Gamma_{u,i} u_k

    with ``d_i(t_k)`` from the exact exosystem solution.  A, S_i and ``B_i = B m / m_i`` are the
    plant's (:mod:`dacdr.faults.mismatch`): the design's unless ``[mismatch]`` says otherwise.
    """

    def __init__(self, setup: Setup, timing):
        """``timing``: the run's :class:`~dacdr.sampled.Timing`, or its control period (s)."""
        control_dt = float(getattr(timing, "control_dt", timing))
        truth = setup.plant
        model, S = truth.model, truth.disturbance.S
        n, m, s = model.n, model.m, model.s
        N = S.shape[0]
        self.h = control_dt
        self.dist = setup.disturbance
        foll = ~np.isin(setup.graph.agents, setup.graph.leaders)
        gain = setup.experiment.spacecraft.mass / truth.mass[foll]      # m_nominal / m_i: force m u on mass m_i
        Gd = np.empty((N, n, s))
        Gu = np.empty((N, n, m))
        for i in range(N):
            Mx = np.zeros((n + s + m, n + s + m))
            Mx[:n, :n], Mx[:n, n:n + s], Mx[:n, n + s:] = model.A, model.E, model.B
            Mx[n:n + s, n:n + s] = S[i]
            Ex = expm(Mx * control_dt)
            Gd[i] = Ex[:n, n:n + s]
            Gu[i] = Ex[:n, n + s:] * gain[i]
            if i == 0:
                Phi, Gu0 = Ex[:n, :n].copy(), Ex[:n, n + s:].copy()
        # one input matrix for all where every mass is the nominal one (bit for bit the plant without [mismatch])
        if np.all(gain == 1.0):
            Gu = Gu0[None]
        self.xF, self.xL = (np.array(a, dtype=float, order="C") for a in split_initial_x(setup))
        self.followers = setup.graph.followers
        self.t = 0.0
        self.k = 0
        self.u = np.zeros((N, m))
        V, lam, c = self.dist.modes()
        self._period = Period(np.ascontiguousarray(Phi), np.ascontiguousarray(Gd), np.ascontiguousarray(Gu),
                              *(np.ascontiguousarray(a, complex) for a in (V, lam, c)), np.zeros((N, s)),
                              np.zeros((N, n)), np.zeros_like(self.xL))
        self._step = Typed(_step)

    def measure(self):
        return self.xF.copy(), self.xL.copy()

    def apply(self, uF: np.ndarray, *, period: int | None = None) -> None:
        self.u = np.array(uF, dtype=float, order="C")

    def advance(self, dt: float) -> None:
        if abs(dt - self.h) > 1e-12 * self.h:
            raise ValueError(f"this plant was discretised for steps of {self.h} s: got {dt}")
        bad = self._step(self.xF, self.xL, self.u, self.t, self._period)      # compiled: _step
        self.k += 1
        self.t = self.k * self.h
        if bad >= 0:
            raise DivergedError(f"follower {self.followers[bad]}'s state is no longer finite")

    def extras(self) -> dict:
        return {}

    def info(self) -> dict:
        return {"control_rate": round(1.0 / self.h, 9)}
