"""Gain design: the LMI (6)/(22), K, Gamma, the observer gain L, Theorem 1's bound.

.. math::

    A P + P A^T - 2 c B B^T < 0,\\quad P > 0,\\qquad
    K = -B^T P^{-1},\\quad \\Gamma = P^{-1} B B^T P^{-1},\\quad L = \\mu E^T
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dacdr.errors import DesignError
from dacdr.graphs import Digraph
from dacdr.models import LinearModel, check_stabilizable, matching_F

__all__ = ["Design", "solve_lmi", "check_lmi", "design", "theorem1_bound", "bound_applies"]


def theorem1_bound(c: float, g, lambda0: float) -> float:
    """Theorem 1's bound on the static coupling, ``rho >= 4 c g_max / lambda_0`` (Lemma 2's g and
    lambda_0 of the graph, or of one mode of a switching graph)."""
    return 4.0 * float(c) * float(np.max(g)) / float(lambda0)


def bound_applies(params) -> bool:
    """Whether Theorem 1's bound is said beside a design: for a protocol with a static coupling
    ``rho`` among its parameters ``params`` (names); a design's JSON has it always."""
    return "rho" in params


@dataclass(frozen=True)
class Design:
    """Everything the protocols need, with the checks that were made.

    Attributes
    ----------
    c : float
        Feedback coupling gain of (3)/(17).
    P, Pinv : (n, n) ndarray
        LMI solution and its inverse.
    K : (m, n) ndarray
        ``-B^T P^{-1}``.
    Gamma : (n, n) ndarray
        ``P^{-1} B B^T P^{-1}``.
    L : (s, n) ndarray
        Disturbance-observer gain, ``mu E^T``.
    LE : (s, s) ndarray
        ``L E``, symmetric positive definite (Lemma 3).
    F : (m, s) ndarray
        Matching matrix, ``E = B F``.
    g : (N,) ndarray
        Lemma 2, ``(L1^T)^{-1} 1``.
    lambda0 : float
        Lemma 2, ``lambda_min(G L1 + L1^T G)``.
    rho_min : float
        Theorem 1's bound ``4 c g_max / lambda_0``.
    checks : dict
        name -> {"passed": bool, "detail": str}.
    """

    c: float
    P: np.ndarray
    Pinv: np.ndarray
    K: np.ndarray
    Gamma: np.ndarray
    L: np.ndarray
    LE: np.ndarray
    F: np.ndarray
    g: np.ndarray
    lambda0: float
    rho_min: float
    P_source: str
    checks: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready dict (the object printed by ``dacdr design --json``)."""
        return {
            "c": self.c,
            "g": self.g.tolist(),
            "G": np.diag(self.g).tolist(),
            "lambda0": self.lambda0,
            "g_max": float(np.max(self.g)),
            "rho_min": self.rho_min,
            "P": self.P.tolist(),
            "P_source": self.P_source,
            "K": self.K.tolist(),
            "Gamma": self.Gamma.tolist(),
            "L": self.L.tolist(),
            "LE": self.LE.tolist(),
            "F": self.F.tolist(),
            "checks": self.checks,
        }


def check_lmi(model: LinearModel, P: np.ndarray, c: float) -> tuple[float, float]:
    """Independent check of (6): returns (lambda_min(P), lambda_max(A P + P A^T - 2 c B B^T))."""
    A, B = model.A, model.B
    P = np.asarray(P, float)
    Ps = 0.5 * (P + P.T)
    M = A @ Ps + Ps @ A.T - 2.0 * c * B @ B.T
    return float(np.linalg.eigvalsh(Ps)[0]), float(np.linalg.eigvalsh(0.5 * (M + M.T))[-1])


def solve_lmi(model: LinearModel, c: float, *, margin: float = 1e-2) -> np.ndarray:
    """Solve the LMI (6) with cvxpy and Clarabel.

    The strict inequalities are made non-strict with a margin and the scale of P is
    fixed from below:  ``P >= I``, ``A P + P A^T - 2 c B B^T <= -margin I``,
    minimising ``trace(P)`` (a bounded, unique-scale choice).

    Raises
    ------
    DesignError
        When the solver does not report an optimal solution; the status is named.
    """
    import cvxpy as cp

    A, B = model.A, model.B
    n = A.shape[0]
    P = cp.Variable((n, n), symmetric=True)
    cons = [P >> np.eye(n), A @ P + P @ A.T - 2.0 * c * (B @ B.T) << -margin * np.eye(n)]
    prob = cp.Problem(cp.Minimize(cp.trace(P)), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        raise DesignError(f"the LMI (6) solver failed: {exc}") from None
    if prob.status not in ("optimal", "optimal_inaccurate") or P.value is None:
        raise DesignError(
            f"the LMI (6) A P + P A^T - 2 c B B^T < 0, P > 0 is infeasible for c = {c} "
            f"(Clarabel status: {prob.status}); check that (A, B) is stabilizable or change c")
    Pv = 0.5 * (P.value + P.value.T)
    return Pv


def design(model: LinearModel, graph: Digraph, *, c: float, mu: float = 1.0, P=None,
           lmi_margin: float = 1e-2) -> Design:
    """Run every check and compute the gains of Sections III-IV.

    Parameters
    ----------
    model : LinearModel
    graph : Digraph
    c : float
        Coupling gain, > 0.
    mu : float
        ``L = mu E^T``, > 0.
    P : (n, n) array_like, optional
        A given P (e.g. the paper's); it is checked against the LMI and used.
    lmi_margin : float
        Margin that makes the strict LMI non-strict for the solver.
    """
    checks: dict = {}
    if not c > 0:
        raise DesignError(f"protocol.c must be > 0; got {c}")
    if not mu > 0:
        raise DesignError(f"protocol.mu must be > 0; got {mu}")
    check_stabilizable(model)                  # first: a B that cannot steer A is what to say, not E outside it
    checks["stabilizable"] = {"passed": True, "detail": "PBH rank test on every eigenvalue with Re >= 0"}
    F = matching_F(model)
    checks["matching"] = {"passed": True, "detail": f"E = B F with ||B F - E|| = {np.linalg.norm(model.B @ F - model.E):.2e}"}
    n = model.n
    if P is None:
        P = solve_lmi(model, c, margin=lmi_margin)
        source = "cvxpy/Clarabel: min trace(P) s.t. P >= I, AP + PA^T - 2cBB^T <= -margin I"
    else:
        P = np.array(P, dtype=float)
        if P.shape != (n, n):
            raise DesignError(f"protocol.P has the wrong shape; expected ({n}, {n}), got {P.shape}")
        asym = np.max(np.abs(P - P.T))
        if asym > 1e-9 * max(1.0, np.max(np.abs(P))):
            raise DesignError(f"protocol.P must be symmetric; max |P - P^T| = {asym:.3g}")
        source = "experiment file"
    lam_P, lam_M = check_lmi(model, P, c)
    ok = lam_P > 0 and lam_M < 0
    detail = f"lambda_min(P) = {lam_P:.6g}, lambda_max(AP + PA^T - 2cBB^T) = {lam_M:.6g}"
    checks["lmi"] = {"passed": bool(ok), "detail": detail}
    if not ok:
        raise DesignError(f"P does not satisfy the LMI (6) for c = {c}: {detail} (need > 0 and < 0)")
    Pinv = np.linalg.inv(P)
    Pinv = 0.5 * (Pinv + Pinv.T)
    K = -model.B.T @ Pinv
    Gamma = Pinv @ model.B @ model.B.T @ Pinv
    L = mu * model.E.T
    LE = L @ model.E
    lam_LE = np.linalg.eigvalsh(0.5 * (LE + LE.T))
    ok_LE = lam_LE[0] > 0 and np.allclose(LE, LE.T)
    checks["LE_positive_definite"] = {"passed": bool(ok_LE), "detail": f"eigenvalues of L E: {lam_LE.tolist()}"}
    if not ok_LE:
        raise DesignError(f"L E must be symmetric positive definite (Lemma 3); eigenvalues {lam_LE.tolist()}")
    g, lam0 = graph.lemma2()
    checks["assumption_reachable"] = {
        "passed": True,
        "detail": f"every follower is reachable from the leaders {list(graph.leaders)}"}
    rho_min = theorem1_bound(c, g, lam0)
    checks["lemma2"] = {"passed": bool(lam0 > 0 and np.all(g > 0)),
                        "detail": f"g = {np.round(g, 6).tolist()}, lambda0 = {lam0:.6g}"}
    return Design(c=float(c), P=P, Pinv=Pinv, K=K, Gamma=Gamma, L=L, LE=LE, F=F, g=g, lambda0=lam0,
                  rho_min=rho_min, P_source=source, checks=checks)
