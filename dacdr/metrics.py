"""Run metrics for ``summary.json``: consensus/containment error, convergence time, peaks."""

from __future__ import annotations

import numpy as np

__all__ = ["error_norms", "containment_error", "stacked_error", "convergence_time", "summarize"]


def error_norms(xi: np.ndarray) -> np.ndarray:
    """Per-follower consensus error norms ||xi_i||: (T, N) from (T, N, n), or (N,) from (N, n)."""
    return np.linalg.norm(xi, axis=-1)


def containment_error(x: np.ndarray, agents, leaders, W: np.ndarray) -> np.ndarray:
    """x_F - (W (x) I) x_L, (T, N, n), followers and leaders in ascending id."""
    ids = np.asarray(agents)
    lead = np.isin(ids, leaders)
    return x[:, ~lead] - np.einsum("ij,tjk->tik", W, x[:, lead])


def _norms(a: np.ndarray) -> np.ndarray:
    """2-norms over the last axis, ``sqrt(sum(a**2))`` as numpy computes them, except where the
    squares overflow while the entries are finite (the last samples of a diverging run): there
    the entries are scaled by their largest first, so the norm is the finite number it is."""
    a = np.asarray(a, float)
    with np.errstate(over="ignore"):
        n = np.sqrt(np.sum(a * a, axis=-1))
    redo = np.isinf(n) & np.all(np.isfinite(a), axis=-1)
    if redo.any():
        b = a[redo]
        s = np.max(np.abs(b), axis=-1, keepdims=True)
        n[redo] = s[:, 0] * np.sqrt(np.sum((b / s) ** 2, axis=-1))
    return n


def stacked_error(err: np.ndarray) -> np.ndarray:
    """Stacked 2-norm over followers and components, (T,)."""
    return _norms(np.asarray(err, float).reshape(len(err), -1))


def convergence_time(t: np.ndarray, err: np.ndarray, tol: float):
    """First time after which ``err`` stays below ``tol``; None when it does not end below."""
    above = np.flatnonzero(err >= tol)
    if len(above) == 0:
        return float(t[0])
    last = above[-1]
    if last + 1 >= len(t):
        return None
    return float(t[last + 1])


def summarize(t, out: dict, *, tolerance: float, containment: bool, agents, leaders, W=None, states=()) -> dict:
    """The metrics of ``summary.json`` from logged arrays; ``states``: the protocol's, whose
    final values (scalar ones) it reports."""
    if containment:
        err = stacked_error(containment_error(out["x"], agents, leaders, W))
        kind = "containment: ||x_F - (W (x) I) x_L||"
    else:
        err = stacked_error(out["xi"])
        kind = "tracking: ||xi|| stacked"
    ct = convergence_time(t, err, tolerance)
    unorm = _norms(out["u"])
    k_peak = np.unravel_index(np.argmax(unorm), unorm.shape)
    last = {k: np.asarray(out[k][-1]) for k in ("alpha", "b") if k in out}
    alpha, b = last.get("alpha"), last.get("b")
    finals = {k: out[k][-1].tolist() for k in states if k in out and np.ndim(out[k]) == 2}
    return {
        "converged": ct is not None,
        "convergence_time": ct,
        "final_error": float(err[-1]),
        "max_error": float(np.max(err)),
        "error_kind": kind,
        "tolerance": tolerance,
        "peak_control": float(unorm[k_peak]),
        "peak_control_time": float(t[k_peak[0]]),
        "peak_control_agent": int(np.asarray(agents)[k_peak[1]]),
        "final_alpha": None if alpha is None or np.all(np.isnan(alpha)) else alpha.tolist(),
        "final_b": None if b is None or np.all(np.isnan(b)) else b.tolist(),
        "final_states": finals,
    }
