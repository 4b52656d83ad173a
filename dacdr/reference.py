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
from collections import namedtuple
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numba import njit
from scipy.integrate import solve_ivp

from controllers import BoundProtocol, abi
from dacdr.csr import ADD, SET, csr_arrays, csr_product, matmul_t
from dacdr.disturbance import HarmonicDisturbance, modes_at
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


#: the closed loop as its compiled right-hand side takes it: the graph's two CSR matrices, the
#: model's A, B, E, the disturbance's modes (V, lambda, c: d(t) = Re(V (exp(lambda t) c))), the
#: protocol's real C function and parameter buffers, and work arrays: the followers' xF and q and
#: the leaders' xL (copied out of y), xi and a product's scratch, the messages m and their
#: combination e, the input u, the disturbance d and the rates dq
Arrays = namedtuple("Arrays", "L1 L2 A B E V lam c fn P PC xF xL q xi xi2 m e u d dq")


@njit(cache=True, nogil=True, error_model="numpy")
def _rhs(t, y, out, R):
    """``out = f(t, y)``, the closed loop's right-hand side (:meth:`ClosedLoop.rhs_numpy` in
    numpy): returns -1, or the op (``abi.MESSAGE``, ``CONTROL`` or ``RATES``) whose equations
    raised for some agent (the caller finds which, and the error, by running them in Python)."""
    N, n = R.xF.shape
    M, p = R.xL.shape[0], R.q.shape[1]
    oL, oq = N * n, N * n + M * n
    for i in range(N):
        for j in range(n):
            R.xF[i, j] = y[i * n + j]
        for j in range(p):
            R.q[i, j] = y[oq + i * p + j]
    for i in range(M):
        for j in range(n):
            R.xL[i, j] = y[oL + i * n + j]
    csr_product(R.L1.indptr, R.L1.indices, R.L1.data, R.xF, R.xi, SET)        # xi = L1 xF + L2 xL
    csr_product(R.L2.indptr, R.L2.indices, R.L2.data, R.xL, R.xi2, SET)
    for i in range(N):
        for j in range(n):
            R.xi[i, j] += R.xi2[i, j]
    if R.m.shape[1]:                                                         # e = L1 m(q, xi)
        if abi.batch(R.fn, abi.MESSAGE, R.P, R.PC, t, R.q, R.xi, R.xi, R.m) >= 0:
            return abi.MESSAGE
        csr_product(R.L1.indptr, R.L1.indices, R.L1.data, R.m, R.e, SET)
    if abi.batch(R.fn, abi.CONTROL, R.P, R.PC, t, R.q, R.xi, R.e, R.u) >= 0:
        return abi.CONTROL
    modes_at(R.V, R.lam, R.c, t, R.d)                                        # d(t), exactly
    dxF = out[:oL].reshape((N, n))
    matmul_t(R.xF, R.A, dxF, SET)                                           # A x + B u + E d
    matmul_t(R.u, R.B, dxF, ADD)
    matmul_t(R.d, R.E, dxF, ADD)
    matmul_t(R.xL, R.A, out[oL:oq].reshape((M, n)), SET)
    if p:
        if abi.batch(R.fn, abi.RATES, R.P, R.PC, t, R.q, R.xi, R.e, R.dq) >= 0:
            return abi.RATES
        for i in range(N):
            for j in range(p):
                out[oq + i * p + j] = R.dq[i, j]
    return -1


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
        self._arrays, self._rhs = None, abi.Typed(_rhs)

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
        """f(t, y), compiled (:func:`_rhs`); where an equation raises, the error it raises in Python
        (:func:`simulate_reference` keeps numba's own report of it quiet)."""
        out = np.empty(self.ny)
        if self._arrays is None:
            self._arrays = self._compiled_arrays()
        op = self._rhs(float(t), np.ascontiguousarray(y, float), out, self._arrays)
        return out if op < 0 else self.rhs_numpy(t, y)

    def _compiled_arrays(self) -> Arrays:
        pr, N, n = self.protocol, self.N, self.n
        V, lam, c = self.disturbance.modes()
        fr, _ = pr.functions
        z = lambda *shape: np.zeros(shape)  # noqa: E731
        return Arrays(csr_arrays(self.L1), csr_arrays(self.L2), *(np.ascontiguousarray(a, float) for a in
                      (self.model.A, self.model.B, self.model.E)), np.ascontiguousarray(V, complex),
                      np.ascontiguousarray(lam, complex), np.ascontiguousarray(c, complex), fr, pr.buf, pr.cbuf,
                      z(N, n), z(self.M, n), z(N, self.p), z(N, n), z(N, n), z(N, pr.P), z(N, pr.P), z(N, self.m),
                      z(N, self.disturbance.d0.shape[1]), z(N, self.p))

    def rhs_numpy(self, t, y):
        """f(t, y) in numpy: what :meth:`rhs` computes compiled."""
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
    with abi.quiet():
        sol = solve_ivp(fun, (float(t_eval[0]), float(t_eval[-1])), np.asarray(y0, float), method=method,
                        t_eval=t_eval, jac=loop.jac, rtol=rtol, atol=atol)
    wall = time.perf_counter() - t0
    if not sol.success:
        raise RunError(f"the continuous-time reference failed at t = {sol.t[-1] if len(sol.t) else 0:.6g} s: "
                       f"{sol.message}")
    return ReferenceResult(t=sol.t, y=sol.y.T.copy(), nfev=sol.nfev, njev=sol.njev, nlu=sol.nlu, wall_time_s=wall)
