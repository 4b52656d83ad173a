"""Sampled-data controller objects: own states, local information, a stiff-stable step.

An :class:`AgentController` holds the packed states ``q_i = [theta_i, z_i, alpha_i, b_i]``
of ``k`` agents (one agent is ``k = 1``; a fleet steps in one call).  At each control
update it is given only what the agents could know:

* ``xi`` (k, n): each agent's measured relative state to its in-neighbours (and leaders),
* ``inbox_theta`` (k, n): the weighted sum of the theta_j its in-neighbours sent,
  ``sum_j a_ij theta_j`` (leaders send theta = 0),
* ``inbox_unom`` (k, m): the same for the neighbours' nominal inputs ([30] baseline
  with the observer only),

and its own in-degree ``sum_j a_ij + a_i0`` (its own edge weights).  It outputs the input
``u_i`` held for the period and advances its own states over the period.

The observers are stiff (NOTES.md §8: Jacobian spectral radius ~1e6 at t = 0), so the
own states are advanced with the 2-stage Radau IIA method (order 3, L-stable), implicit
in the agent's own states with the measurements and the neighbours' messages held for
the period.  The Newton iteration is solved agent by agent in one batched call; when it
does not converge the period is split in 2, 4, ... substeps (still implicit), so no step
size is a stability limit.
"""

from __future__ import annotations

import numpy as np

from controllers.protocols import Protocol

__all__ = ["AgentController", "RADAU_A"]

#: Butcher matrix of the 2-stage Radau IIA method (c = 1/3, 1; stiffly accurate)
RADAU_A = np.array([[5.0 / 12.0, -1.0 / 12.0], [3.0 / 4.0, 1.0 / 4.0]])


class AgentController:
    """Controllers of ``k`` agents running one protocol.

    Parameters
    ----------
    protocol : controllers.Protocol
        Built for these k agents (per-agent S_i and gains).
    q0 : (k, p) ndarray
        Initial packed states.
    in_degree : (k,) ndarray
        Each agent's weighted in-degree, ``sum_j a_ij + a_i0``.
    newton_tol : float
        Newton tolerance, relative to ``1 + |q|``.
    """

    def __init__(self, protocol: Protocol, q0, in_degree, *, newton_tol: float = 1e-11, max_newton: int = 8,
                 max_split: int = 12):
        self.protocol = protocol
        self.q = np.array(q0, dtype=float)
        self.deg = np.asarray(in_degree, float).reshape(-1)
        if self.q.shape != (protocol.k, protocol.layout.p):
            raise ValueError(f"q0 should have shape {(protocol.k, protocol.layout.p)}: got {self.q.shape}")
        if self.deg.shape != (protocol.k,):
            raise ValueError(f"in_degree should have shape ({protocol.k},): got {self.deg.shape}")
        self.newton_tol, self.max_newton, self.max_split = newton_tol, max_newton, max_split
        self.splits = 0            # periods that needed substeps (diagnostics)
        self._unom = np.zeros((protocol.k, protocol.m))

    # ----------------------------------------------------------------- messages
    @property
    def theta(self) -> np.ndarray:
        """The observer states sent to out-neighbours, (k, n)."""
        return self.q[:, self.protocol.layout.theta]

    def nominal(self, xi, inbox_theta) -> np.ndarray:
        """Nominal inputs at the current states (sent to out-neighbours by [30]), (k, m)."""
        return self.protocol.nominal(self.q, xi, self._e(self.q, inbox_theta))

    def _e(self, q, inbox_theta):
        # e_i = sum_j a_ij (theta_i - theta_j) + a_i0 theta_i
        return self.deg[:, None] * q[:, self.protocol.layout.theta] - inbox_theta

    def _w(self, q, xi, e, inbox_unom):
        if not self.protocol.needs_w:
            return None
        return self.deg[:, None] * self.protocol.nominal(q, xi, e) - inbox_unom

    # ------------------------------------------------------------------ output
    def control(self, xi, inbox_theta) -> np.ndarray:
        """(3)/(17): the input to hold over the coming period, (k, m)."""
        return self.protocol.control(self.q, xi, self._e(self.q, inbox_theta))

    def dhat(self, xi) -> np.ndarray:
        """(7): disturbance estimate, (k, s)."""
        return self.protocol.dhat(self.q, xi)

    # -------------------------------------------------------------------- step
    def rates(self, q, xi, inbox_theta, inbox_unom=None):
        e = self._e(q, inbox_theta)
        return self.protocol.rates(q, xi, e, self._w(q, xi, e, inbox_unom))

    def own_jacobian(self, q, xi, inbox_theta) -> np.ndarray:
        """d q' / d q_own with measurements and messages held, (k, p, p)."""
        pr, lay = self.protocol, self.protocol.layout
        e = self._e(q, inbox_theta)
        J = pr.jacobians(q, xi, e)
        Jq = J["Fq"].copy()
        Jq[:, :, lay.theta] += self.deg[:, None, None] * J["Fe"]
        if pr.needs_w:
            dN = J["Nq"].copy()
            dN[:, :, lay.theta] += self.deg[:, None, None] * J["Ne"]
            Jq += self.deg[:, None, None] * np.matmul(J["Fw"], dN)
        return Jq

    def advance(self, dt: float, xi, inbox_theta, inbox_unom=None) -> None:
        """Advance the own states over one control period ``dt`` (s), inputs held."""
        for split in range(self.max_split + 1):
            n_sub = 2 ** split
            h = dt / n_sub
            q = self.q
            ok = True
            for _ in range(n_sub):
                q_new = self._radau_step(q, h, xi, inbox_theta, inbox_unom)
                if q_new is None:
                    ok = False
                    break
                q = q_new
            if ok:
                if split:
                    self.splits += 1
                self.q = q
                return
        raise FloatingPointError(f"the controller's implicit step did not converge even with {2 ** self.max_split} "
                                 f"substeps of a {dt:g} s period")

    def _radau_step(self, q0, h, xi, inbox_theta, inbox_unom):
        k, p = q0.shape
        A = RADAU_A
        J0 = self.own_jacobian(q0, xi, inbox_theta)                  # simplified Newton: J at q0
        eye = np.eye(p)
        M = np.empty((k, 2 * p, 2 * p))
        for a in range(2):
            for b in range(2):
                M[:, a * p:(a + 1) * p, b * p:(b + 1) * p] = (a == b) * eye - h * A[a, b] * J0
        Z = np.zeros((k, 2, p))
        scale = 1.0 + np.abs(q0)
        prev = np.inf
        for _ in range(self.max_newton):
            F1 = self.rates(q0 + Z[:, 0], xi, inbox_theta, inbox_unom)
            F2 = self.rates(q0 + Z[:, 1], xi, inbox_theta, inbox_unom)
            G = Z - h * np.stack([A[0, 0] * F1 + A[0, 1] * F2, A[1, 0] * F1 + A[1, 1] * F2], axis=1)
            dZ = np.linalg.solve(M, -G.reshape(k, 2 * p, 1)).reshape(k, 2, p)
            Z = Z + dZ
            if not np.all(np.isfinite(Z)):
                return None
            err = np.max(np.abs(dZ) / scale[:, None, :])
            if err <= self.newton_tol:
                return q0 + Z[:, 1]
            if err >= prev and err > 1e3 * self.newton_tol:   # not contracting: split the period
                return None
            prev = err
        return None
