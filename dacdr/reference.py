"""Continuous-time linear reference: the whole closed loop as one stiff ODE.

State ``y = [x_F (N n), x_L (M n), q (N p)]`` with followers' and leaders' plant
states and each follower's packed controller state ``q_i`` (its protocol's states).

.. math::

    \\dot x_i = A x_i + B u_i + E d_i(t), \\qquad \\dot x_0 = A x_0, \\qquad \\dot q_i = f(q_i, \\xi_i, e_i, t)

with ``xi = (L1 (x) I) x_F + (L2 (x) I) x_L`` and ``e = (L1 (x) I) m`` for the followers'
messages ``m_i = m(q_i, xi_i)`` (theta_i for the paper's theta protocols, the nominal input
for [30]), evaluated with sparse products (cost linear in the number of edges).  The
disturbance ``d_i(t) = expm(S_i t) d_i(0)`` is exact.  The Jacobian is exact: the protocol's
per-agent partial derivatives (complex step, :mod:`controllers.derive`) chained through the
graph, sparse, so the stiff solver (Radau by default, docs/conventions.md, stiffness) factorises a sparse matrix.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.integrate import solve_ivp

from controllers import BoundProtocol
from dacdr.disturbance import HarmonicDisturbance
from dacdr.errors import RunError
from dacdr.graphs import Digraph
from dacdr.models import LinearModel

__all__ = ["ClosedLoop", "ReferenceResult", "simulate_reference"]


def _block_diag(blocks: np.ndarray) -> sp.bsr_matrix:
    """Block-diagonal sparse matrix from (k, a, b) blocks."""
    k, a, b = blocks.shape
    if a == 0 or b == 0:
        return sp.csr_matrix((k * a, k * b))
    return sp.bsr_matrix((blocks, np.arange(k), np.arange(k + 1)), shape=(k * a, k * b))


@dataclass
class ReferenceResult:
    """Samples of the closed loop at ``t``.

    Attributes
    ----------
    t : (T,) ndarray
    y : (T, ny) ndarray
    nfev, njev, nlu : int
    wall_time_s : float
    """

    t: np.ndarray
    y: np.ndarray
    nfev: int
    njev: int
    nlu: int
    wall_time_s: float


class ClosedLoop:
    """The closed loop of N followers and M leaders on the linear model.

    Parameters
    ----------
    model : LinearModel
    graph : Digraph
    protocol : controllers.BoundProtocol
        Bound to the N followers (ascending id).
    disturbance : HarmonicDisturbance
    """

    def __init__(self, model: LinearModel, graph: Digraph, protocol: BoundProtocol, disturbance: HarmonicDisturbance):
        self.model, self.graph, self.protocol, self.disturbance = model, graph, protocol, disturbance
        n, m = model.n, model.m
        N, M = graph.n_followers, graph.n_leaders
        p, P = protocol.p, protocol.P
        self.n, self.m, self.N, self.M, self.p = n, m, N, M, p
        self.L1 = graph.L1.tocsr()
        self.L2 = graph.L2.tocsr()
        self.ny = N * n + M * n + N * p
        self._sl_xF = slice(0, N * n)
        self._sl_xL = slice(N * n, N * n + M * n)
        self._sl_q = slice(N * n + M * n, self.ny)
        # network maps of the Jacobian, built once
        In = sp.identity(n, format="csr")
        Z = lambda r, c: sp.csr_matrix((r, c))  # noqa: E731
        Lk, L2k = sp.kron(self.L1, In, format="csr"), sp.kron(self.L2, In, format="csr")
        self._dxi = sp.hstack([Lk, L2k, Z(N * n, N * p)], format="csr")
        self._dq = sp.hstack([Z(N * p, N * n + M * n), sp.identity(N * p, format="csr")], format="csr")
        self._LP = sp.kron(self.L1, sp.identity(P, format="csr"), format="csr")    # e = (L1 (x) I) m
        self._IA_F = sp.hstack([sp.kron(sp.identity(N), model.A, format="csr"), Z(N * n, M * n + N * p)], format="csr")
        self._IA_L = sp.hstack([Z(M * n, N * n), sp.kron(sp.identity(M), model.A, format="csr"), Z(M * n, N * p)],
                               format="csr")
        self._IB = sp.kron(sp.identity(N), model.B, format="csr")

    # ------------------------------------------------------------------ packing
    def pack(self, xF, xL, q) -> np.ndarray:
        return np.concatenate([np.ravel(xF), np.ravel(xL), np.ravel(q)])

    def unpack(self, y):
        """Views of y as xF (N, n), xL (M, n), q (N, p); works on (..., ny) too."""
        lead = y.shape[:-1]
        xF = y[..., self._sl_xF].reshape(lead + (self.N, self.n))
        xL = y[..., self._sl_xL].reshape(lead + (self.M, self.n))
        q = y[..., self._sl_q].reshape(lead + (self.N, self.p))
        return xF, xL, q

    def signals(self, xF, xL, q, t: float = 0.0):
        """The followers' relative signals: xi (N, n) and e (N, P), the combination of their
        in-neighbours' messages."""
        pr = self.protocol
        xi = self.L1 @ xF + self.L2 @ xL
        e = self.L1 @ pr.message(q, xi, t) if pr.P else np.zeros((self.N, 0))
        return xi, e

    # --------------------------------------------------------------- dynamics
    def rhs(self, t, y):
        xF, xL, q = self.unpack(y)
        xi, e = self.signals(xF, xL, q, t)
        pr = self.protocol
        u = pr.control(q, xi, e, t)
        A, B, E = self.model.A, self.model.B, self.model.E
        dxF = xF @ A.T + u @ B.T + self.disturbance.at(t) @ E.T
        dxL = xL @ A.T
        dq = pr.rates(q, xi, e, t) if self.p else np.zeros((self.N, 0))
        return np.concatenate([dxF.ravel(), dxL.ravel(), dq.ravel()])

    def jac(self, t, y):
        xF, xL, q = self.unpack(y)
        xi, e = self.signals(xF, xL, q, t)
        J = self.protocol.jacobians(q, xi, e, t)
        bd = _block_diag
        dxi, dq = self._dxi, self._dq
        du = bd(J["Uq"]) @ dq + bd(J["Uxi"]) @ dxi
        dqdot = bd(J["Fq"]) @ dq + bd(J["Fxi"]) @ dxi
        if self.protocol.P:
            de = self._LP @ (bd(J["Mq"]) @ dq + bd(J["Mxi"]) @ dxi)
            du = du + bd(J["Ue"]) @ de
            dqdot = dqdot + bd(J["Fe"]) @ de
        dxF = self._IA_F + self._IB @ du
        return sp.vstack([dxF, self._IA_L, dqdot], format="csc")


def simulate_reference(loop: ClosedLoop, y0, t_eval, *, rtol: float = 1e-8, atol: float = 1e-10,
                       method: str = "Radau", progress=None) -> ReferenceResult:
    """Integrate the closed loop with a stiff solver and its analytic sparse Jacobian.

    Parameters
    ----------
    loop : ClosedLoop
    y0 : (ny,) ndarray
    t_eval : (T,) ndarray
        Sample times (s), starting at 0; the solver's dense output gives the samples.
    rtol, atol : float
        Solver tolerances.
    method : str
        A stiff method of ``scipy.integrate.solve_ivp`` ("Radau" or "BDF").
    progress : callable, optional
        Called with the solver's current time (s).

    Raises
    ------
    RunError
        When the solver fails; its message is included.
    """
    t_eval = np.asarray(t_eval, float)
    fun = loop.rhs
    if progress is not None:
        def fun(t, y, _f=loop.rhs):
            progress(t)
            return _f(t, y)
    t0 = time.perf_counter()
    sol = solve_ivp(fun, (float(t_eval[0]), float(t_eval[-1])), np.asarray(y0, float), method=method,
                    t_eval=t_eval, jac=loop.jac, rtol=rtol, atol=atol)
    wall = time.perf_counter() - t0
    if not sol.success:
        raise RunError(f"the continuous-time reference failed at t = {sol.t[-1] if len(sol.t) else 0:.6g} s: "
                       f"{sol.message}")
    return ReferenceResult(t=sol.t, y=sol.y.T.copy(), nfev=sol.nfev, njev=sol.njev, nlu=sol.nlu, wall_time_s=wall)
