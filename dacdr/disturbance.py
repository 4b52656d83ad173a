"""Harmonic disturbances ``d_i' = S_i d_i``, evaluated exactly.

Under Assumption 2 every S_i has distinct imaginary eigenvalues, so it is
diagonalisable, ``S_i = V_i diag(lambda_i) V_i^{-1}``, and

.. math::

    d_i(t) = e^{S_i t} d_i(0) = \\mathrm{Re}\\left(V_i\\, e^{\\lambda_i t} \\odot V_i^{-1} d_i(0)\\right)

which costs one complex exponential per mode: no ODE, no step-size error.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["HarmonicDisturbance", "modes_at", "row_at"]


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def row_at(V, lam, c, t, i, out):
    """``out = d_i(t)`` (s,), row ``i`` of :func:`modes_at` (the MuJoCo plant's stage forces call it
    for each follower)."""
    for r in range(out.shape[0]):
        acc = 0.0 + 0.0j
        for j in range(out.shape[0]):
            acc += V[i, r, j] * (np.exp(lam[i, j] * t) * c[i, j])
        out[r] = acc.real


@njit(cache=True, nogil=True, error_model="numpy")
def modes_at(V, lam, c, t, out):
    """``out = d(t)`` (N, s) from the modes of :meth:`HarmonicDisturbance.modes`, compiled: what
    :meth:`HarmonicDisturbance.at` computes, summed over the modes in order (the compiled
    right-hand side of the reference and the linear-sampled plant's period call it)."""
    for i in range(out.shape[0]):
        row_at(V, lam, c, t, i, out[i])


class HarmonicDisturbance:
    """Exact exosystem trajectories of N followers.

    Parameters
    ----------
    S : (N, s, s) ndarray
        Exosystem matrices.
    d0 : (N, s) ndarray
        Initial disturbance states.
    """

    def __init__(self, S, d0):
        self.S = np.asarray(S, float)
        self.d0 = np.asarray(d0, float)
        lam, V = np.linalg.eig(self.S)                       # (N, s), (N, s, s)
        self._lam = lam
        self._V = V
        self._c = np.linalg.solve(V, self.d0.astype(complex)[..., None])[..., 0]  # V^{-1} d0

    def modes(self):
        """``(V, lambda, c)`` with ``d_i(t) = Re(V_i (exp(lambda_i t) * c_i))``: (N, s, s), (N, s), (N, s) complex."""
        return self._V, self._lam, self._c

    def at(self, t: float) -> np.ndarray:
        """d(t), shape (N, s)."""
        return np.einsum("kij,kj->ki", self._V, np.exp(self._lam * t) * self._c).real

    def at_times(self, t) -> np.ndarray:
        """d at each time of ``t`` (T,), shape (T, N, s)."""
        t = np.asarray(t, float)
        ph = np.exp(self._lam[None] * t[:, None, None]) * self._c[None]
        return np.einsum("kij,tkj->tki", self._V, ph).real
