"""The ``linear-sampled`` plant: the linear model discretised exactly under held input.

It runs in the sampled-data loop (:func:`dacdr.sampled.run_sampled`) as the MuJoCo plant does,
with the same controllers, layers and timing, so that the two differ only in the physics.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from dacdr.assembly import Setup, split_initial_x
from dacdr.errors import DivergedError

__all__ = ["LinearSampledPlant"]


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
                self.Phi = Ex[:n, :n].copy()
                Gu0 = Ex[:n, n + s:].copy()
        self.Gd = Gd
        # one input matrix for all where every mass is the nominal one (bit for bit the plant without [mismatch])
        self.Gu = Gu0 if np.all(gain == 1.0) else None
        self._Gu_each = Gu
        self.xF, self.xL = (a.copy() for a in split_initial_x(setup))
        self.followers = setup.graph.followers
        self.t = 0.0
        self.k = 0

        self.u = np.zeros((N, m))

    def measure(self):
        return self.xF.copy(), self.xL.copy()

    def apply(self, uF: np.ndarray, *, period: int | None = None) -> None:
        self.u = np.array(uF, dtype=float)

    def advance(self, dt: float) -> None:
        if abs(dt - self.h) > 1e-12 * self.h:
            raise ValueError(f"this plant was discretised for steps of {self.h} s: got {dt}")
        d = self.dist.at(self.t)
        with np.errstate(over="ignore", invalid="ignore"):      # a state no longer finite is told just below
            Bu = self.u @ self.Gu.T if self.Gu is not None else np.matmul(self._Gu_each, self.u[:, :, None])[:, :, 0]
            self.xF = self.xF @ self.Phi.T + np.matmul(self.Gd, d[:, :, None])[:, :, 0] + Bu
        self.xL = self.xL @ self.Phi.T
        self.k += 1
        self.t = self.k * self.h
        if not np.all(np.isfinite(self.xF)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(self.xF), axis=1))[0])
            raise DivergedError(f"follower {self.followers[bad]}'s state is no longer finite")

    def extras(self) -> dict:
        return {}

    def info(self) -> dict:
        return {"control_rate": round(1.0 / self.h, 9)}
