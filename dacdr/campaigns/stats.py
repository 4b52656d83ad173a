"""A campaign table's statistics: which runs count, the success rate and its Wilson interval, groups.

A run counts when it finished (``status`` ok or diverged: a diverged run is a result; a failed or
timed-out one is not); it is a success when it converged.  The report's tables and figures all
take the rate from :func:`success_rate`, so the rule is written once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Z95", "wilson", "finished", "SuccessRate", "success_rate", "groups", "is_numeric"]

Z95 = 1.959963984540054


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a success rate (lo, hi).

    .. math:: \\frac{p + z^2/2n \\pm z\\sqrt{p(1-p)/n + z^2/4n^2}}{1 + z^2/n}

    The normal approximation breaks at 0 % and 100 %; this one does not."""
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    d = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, centre - half), min(1.0, centre + half)


def finished(frame):
    """The rows of the runs that finished (ok or diverged)."""
    return frame[frame["status"].isin(["ok", "diverged"])]


@dataclass(frozen=True)
class SuccessRate:
    """Converged runs among ``n`` finished ones: the rate and its Wilson 95 % interval."""

    n: int
    successes: int
    rate: float
    lo: float
    hi: float


def success_rate(rows) -> SuccessRate:
    """The success (converged) rate of the finished runs among ``rows``."""
    done = finished(rows)
    n = len(done)
    s = int(done["converged"].astype(bool).sum()) if n else 0
    lo, hi = wilson(s, n)
    return SuccessRate(n, s, s / n if n else float("nan"), lo, hi)


def is_numeric(col) -> bool:
    """Whether a swept key's column holds numbers (booleans are categories)."""
    import pandas as pd
    return bool(pd.api.types.is_numeric_dtype(col) and not pd.api.types.is_bool_dtype(col))


def groups(frame, key: str, continuous: bool):
    """(label, rows) per value of ``key`` (sorted where the values sort; a random, lhs or sobol
    sampler's values in five quantile bins)."""
    col = frame[key]
    if not continuous:
        vals = list(dict.fromkeys(col.tolist()))
        try:
            vals = sorted(vals)
        except TypeError:
            pass
        return [(str(v), frame[col == v]) for v in vals]
    edges = np.unique(np.quantile(col.astype(float), np.linspace(0, 1, 6)))
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (col >= a) & ((col < b) if b < edges[-1] else (col <= b))
        out.append((f"[{a:.4g}, {b:.4g}{']' if b == edges[-1] else ')'}", frame[sel]))
    return out
