"""Run metrics for ``summary.json``: consensus/containment error, convergence time, peaks."""

from __future__ import annotations

import numpy as np

__all__ = ["error_norms", "containment_error", "stacked_error", "convergence_time", "summarize", "RunningSummary"]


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
        if np.isfinite(n.sum()):         # no norm is infinite (the usual case, one call: a log sample's)
            return n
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


class RunningSummary:
    """:func:`summarize`'s metrics made sample by sample, in constant memory: what a run that
    streams its log keeps of its samples (their stacked error's running facts, the peak of the
    control, the last sample), instead of every sample (``benchmarks/soak.py``: one orbit of
    case 2 held 6.5 kB a log sample).  :meth:`result` equals :func:`summarize` of the same samples
    stacked, number for number (``tests/test_metrics.py``; the soak checks it against the log).

    Parameters are :func:`summarize`'s.
    """

    def __init__(self, *, tolerance: float, containment: bool, agents, leaders, W=None, states=()):
        self.tolerance, self.containment = tolerance, containment
        self.agents, self.leaders, self.W, self.states = np.asarray(agents), leaders, W, tuple(states)
        self.n = 0
        self._ct = None                  # the first time of the last run of samples below tolerance
        self._pending = False            # the last sample was above it: the next one below starts a run
        self._max = None                 # the largest error (NaN once one is NaN, as np.max)
        self._peak = None                # (value, time, agent row) of the largest control norm
        self._last_err = None
        self._last: dict = {}

    def add(self, t: float, sample: dict) -> None:
        """One log sample (arrays of one time, as the log takes them)."""
        if self.containment:
            e = float(stacked_error(containment_error(np.asarray(sample["x"])[None], self.agents, self.leaders,
                                                      self.W))[0])
        else:
            e = float(stacked_error(np.asarray(sample["xi"])[None])[0])
        if e >= self.tolerance:          # as convergence_time (a NaN error counts as below, as there)
            self._ct, self._pending = None, True
        elif self._pending or self.n == 0:
            self._ct, self._pending = float(t), False
        if self._max is None or (not np.isnan(self._max) and (np.isnan(e) or e > self._max)):
            self._max = e                # as np.max: the first NaN stays
        unorm = _norms(sample["u"])
        j = int(np.argmax(unorm))
        v = float(unorm[j])
        best = self._peak[0] if self._peak is not None else None
        if best is None or (not np.isnan(best) and (np.isnan(v) or v > best)):
            self._peak = (v, float(t), j)
        self._last_err = e
        self._last = {k: np.asarray(sample[k]) for k in ("alpha", "b", *self.states) if k in sample}
        self.n += 1

    def result(self) -> dict:
        """The metrics of :func:`summarize` (at least one sample added)."""
        if self.n == 0:
            raise ValueError("no sample was added")
        last = self._last
        alpha, b = last.get("alpha"), last.get("b")
        v, t_peak, j = self._peak
        return {
            "converged": self._ct is not None,
            "convergence_time": self._ct,
            "final_error": self._last_err,
            "max_error": self._max,
            "error_kind": ("containment: ||x_F - (W (x) I) x_L||" if self.containment else "tracking: ||xi|| stacked"),
            "tolerance": self.tolerance,
            "peak_control": v,
            "peak_control_time": t_peak,
            "peak_control_agent": int(self.agents[j]),
            "final_alpha": None if alpha is None or np.all(np.isnan(alpha)) else alpha.tolist(),
            "final_b": None if b is None or np.all(np.isnan(b)) else b.tolist(),
            "final_states": {k: last[k].tolist() for k in self.states if k in last and np.ndim(last[k]) == 1},
        }
