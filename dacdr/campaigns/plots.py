"""The campaign report's figures: each metric that varies, against a swept key or over the seeds.

:func:`metric_figure` (a sweep): one axes per quantity against one swept key, the success rate
first (converged among the finished runs, with its Wilson 95 % interval:
:func:`dacdr.campaigns.stats.success_rate`), then each metric of :data:`METRICS` that varies
across the finished runs.  The key is on the x axis: numeric where its values are numbers (on a
log scale where they are positive, three or more and span a decade), categorical otherwise (a
class path, a plant, a table).  Every run is a dot and the median per value a line; a grid's other
swept keys are series (pooled when their combinations are more than :data:`MAX_SERIES`); a
random, lhs or sobol sampler's runs are dots at their own values, with the median and the rate
per quantile bin.  :func:`distribution_figure` (a campaign of one point, such as seeds alone): a
histogram of each metric over the runs, each run a tick under it.

The figures are returned open (matplotlib, Agg backend); whoever saves them closes them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dacdr.campaigns.stats import finished, groups, is_numeric, success_rate
from dacdr.figures import styled

__all__ = ["Metric", "METRICS", "MAX_SERIES", "error_note", "SUCCESS_LABEL", "varying_metrics",
           "metric_figure", "distribution_figure"]

#: more combinations of the other swept keys than this, and a panel pools them
MAX_SERIES = 6
#: how far apart the series (and, a third of it, a value's runs) are drawn at a value, in the
#: smallest gap between the values
SPREAD = 0.08

SUCCESS_LABEL = "success rate (converged; Wilson 95 %)"


def error_note(model="hill") -> str:
    """What the error metrics of runs of ``[dynamics] model`` (a name, or several) are, for a caption."""
    from dacdr.models import metric_units
    parts = metric_units(model)["error_words"]
    return (f"final error and max error: the 2-norm of every follower's error stacked, {parts}: of xi_i = x_i - x_0 "
            "when tracking, of x_F - (W (x) I) x_L for containment")


@dataclass(frozen=True)
class Metric:
    """A column of the results table drawn in the report, with the words and unit of its axis."""

    column: str
    name: str           # "{err}" stands for the error's symbol (||ξ||, or the containment error)
    unit: str           # "error" and "u" stand for the model's units (:func:`dacdr.models.metric_units`)
    log: bool           # a log scale where every value is > 0 and they span a decade

    def label(self, frame=None, model="hill") -> str:
        """The axis label, with the error's symbol of ``frame``'s runs and the units of
        ``[dynamics] model`` (a name, or several: :func:`dacdr.models.metric_units`)."""
        from dacdr.models import metric_units
        err = "||ξ||"
        if frame is not None and "error_kind" in frame and len(frame):
            kinds = set(frame["error_kind"].dropna().astype(str))
            if kinds and all(k.startswith("containment") for k in kinds):
                err = "||x_F - (W⊗I) x_L||"
        return f"{self.name.format(err=err)} ({metric_units(model).get(self.unit, self.unit)})"


METRICS = (
    Metric("convergence_time", "convergence time", "s", False),
    Metric("final_error", "final error {err}", "error", True),
    Metric("max_error", "max error {err}", "error", True),
    Metric("peak_control", "peak control ||u||", "u", False),
    Metric("final_alpha_max", "final alpha, largest", "dimensionless", False),
)


def _log(metric: Metric, vals: np.ndarray) -> bool:
    """A log scale for a metric that asks for one, when its values are > 0 and span a decade."""
    return bool(metric.log and len(vals) and vals.min() > 0 and vals.max() / vals.min() >= 10.0)


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _values(rows, column: str) -> np.ndarray:
    """The finite values of a column (missing ones, such as the convergence time of a run that did
    not converge, left out)."""
    import pandas as pd
    if column not in rows:
        return np.zeros(0)
    v = pd.to_numeric(rows[column], errors="coerce").to_numpy(dtype=float)
    return v[np.isfinite(v)]


def varying_metrics(frame) -> list[Metric]:
    """The metrics of :data:`METRICS` whose finite values differ between the finished runs."""
    done = finished(frame)
    return [m for m in METRICS if np.unique(_values(done, m.column)).size > 1]


# ----------------------------------------------------------------------------- the x axis
class _XAxis:
    """Where a swept key's value goes on the x axis: numeric (linear or log) or categorical."""

    def __init__(self, col, continuous: bool):
        self.continuous = continuous
        vals = list(dict.fromkeys(col.tolist()))
        self.numeric = continuous or is_numeric(col)
        self.names = {}                     # a numeric value's tick label: as the tables write it (0.0, 2)
        if self.numeric:
            self.names = {float(v): str(v) for v in vals}
            vals = sorted(float(v) for v in vals)
        else:
            try:
                vals = sorted(vals)
            except TypeError:
                pass
        self.values = vals
        self.log = (self.numeric and len(vals) >= 3 and vals[0] > 0 and vals[-1] / vals[0] >= 10.0)
        if not self.numeric:
            self.step = 1.0
        else:
            u = np.log10(vals) if self.log else np.asarray(vals)
            gaps = np.diff(u)
            self.step = float(gaps.min()) if len(gaps) else (abs(float(u[0])) or 1.0) * 0.5

    def at(self, v, shift: float = 0.0) -> float:
        """The position of value ``v``, moved by ``shift`` steps (the smallest gap between values)."""
        if not self.numeric:
            return self.values.index(v) + shift
        if self.log:
            return float(v) * 10.0 ** (shift * self.step)
        return float(v) + shift * self.step

    def setup(self, ax, key: str) -> None:
        from matplotlib.ticker import NullLocator
        ax.set_xlabel(key)
        if self.log:
            ax.set_xscale("log")
        if not self.numeric:
            ax.set_xticks(range(len(self.values)), [str(v) for v in self.values], rotation=20 if len(self.values) > 3
                          else 0, ha="right" if len(self.values) > 3 else "center", fontsize=8)
            ax.set_xlim(-0.5, len(self.values) - 0.5)
        elif not self.continuous and len(self.values) <= 8:
            ax.set_xticks(self.values, [self.names.get(v, f"{v:g}") for v in self.values])
            ax.xaxis.set_minor_locator(NullLocator())


def _series(done, key: str, keys, continuous: bool):
    """(label, rows) per combination of the other swept keys of a grid, or one pooled series."""
    others = [k for k in (keys or []) if k != key and k in done and done[k].nunique() > 1]
    if continuous or not others:
        return [("", done)], None
    combos = list(dict.fromkeys(tuple(r) for r in done[others].itertuples(index=False, name=None)))
    try:
        combos = sorted(combos)
    except TypeError:
        pass
    if len(combos) > MAX_SERIES:
        return [(f"pooled over {', '.join(others)}", done)], None
    out = []
    for c in combos:
        sel = np.ones(len(done), bool)
        for k, v in zip(others, c):
            sel &= (done[k] == v).to_numpy()
        out.append((", ".join(str(v) for v in c), done[sel]))             # as the tables write them
    return out, ", ".join(others)


def _by_x(rows, key: str, axis: _XAxis, continuous: bool):
    """(x, rows) per value of the key (per quantile bin, at the bin's median value, for a
    random, lhs or sobol sampler)."""
    if continuous:
        return [(float(np.median(g[key].astype(float))), g) for _, g in groups(rows, key, True) if len(g)]
    return [(v, rows[rows[key] == v]) for v in axis.values if (rows[key] == v).any()]


@styled
def metric_figure(frame, key: str, *, keys=None, continuous: bool = False, model="hill"):
    """The success rate and every varying metric of the finished runs of ``frame`` against ``key``.

    Parameters
    ----------
    frame : pandas.DataFrame
        A campaign's results table (:func:`dacdr.campaigns.results.load_campaign`).
    key : str
        The swept key on the x axis (a column of ``frame``).
    keys : list of str, optional
        Every swept key of the campaign: a grid's other keys are series.
    continuous : bool
        The values came from a random, lhs or sobol sampler (bins, not values).
    model : str or sequence of str
        The runs' ``[dynamics] model`` (or models): the units of the labels
        (:func:`dacdr.models.metric_units`).

    Returns
    -------
    matplotlib.figure.Figure
        One axes per quantity: the success rate, then each of :func:`varying_metrics` in the order
        of :data:`METRICS`; each x label is ``key``, each y label names the quantity and its unit.
    """
    import pandas as pd
    plt = _plt()
    if key not in frame.columns:
        swept = [c for c in frame.columns if "." in c]          # the swept keys: protocol.sigma, network.delay
        raise KeyError(f"the campaign's table has no column {key!r}; its swept keys are "
                       f"{', '.join(swept) or 'none'} (key is one of them, as the campaign file names it)")
    done = finished(frame)
    metrics = varying_metrics(done)
    axis = _XAxis(done[key], continuous)
    series, legend_title = _series(done, key, keys, continuous)
    n = 1 + len(metrics)
    ncols = 2 if n > 1 else 1
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.6 * ncols, 3.1 * nrows), constrained_layout=True, squeeze=False)
    for extra in axes.flat[n:]:
        fig.delaxes(extra)
    colors = plt.get_cmap("tab10")
    m = len(series)
    # several series at a value are drawn a little apart (within a tenth of the smallest gap between
    # values, the caption says so), so that their bars and dots can be told apart
    shifts = [0.0] if m == 1 or continuous else list(np.linspace(-SPREAD, SPREAD, m))

    ax = axes.flat[0]
    for i, (label, rows) in enumerate(series):
        pts = [(x if continuous else axis.at(x, shifts[i]), success_rate(g))
               for x, g in _by_x(rows, key, axis, continuous)]
        pts = [(x, r) for x, r in pts if r.n]
        if not pts:
            continue
        xs = [x for x, _ in pts]
        rate = np.array([r.rate for _, r in pts])
        lo, hi = np.array([r.lo for _, r in pts]), np.array([r.hi for _, r in pts])
        yerr = [np.maximum(0.0, rate - lo), np.maximum(0.0, hi - rate)]      # the interval's ends about the rate
        ax.errorbar(xs, rate, yerr=yerr, fmt="o-", capsize=3, lw=1.0, ms=4, color=colors(i % 10), label=label or None)
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel(SUCCESS_LABEL)
    if legend_title or series[0][0]:                  # the series, or what was pooled
        ax.legend(title=legend_title, fontsize=7, title_fontsize=7)

    for ax, metric in zip(axes.flat[1:n], metrics):
        for i, (label, rows) in enumerate(series):
            c = colors(i % 10)
            xs_med, med = [], []
            for x, g in _by_x(rows, key, axis, continuous):
                vals = _values(g, metric.column)
                if not len(vals):
                    continue
                if continuous:                                # each run at its own value
                    y = pd.to_numeric(g[metric.column], errors="coerce").to_numpy(dtype=float)
                    ok = np.isfinite(y)
                    ax.plot(g[key].astype(float).to_numpy()[ok], y[ok], ".", color=c, alpha=0.45, ms=4)
                else:
                    spread = np.linspace(-SPREAD / 3, SPREAD / 3, len(vals)) if len(vals) > 1 else np.zeros(1)
                    ax.plot([axis.at(x, shifts[i] + s) for s in spread], vals, ".", color=c, alpha=0.45, ms=4)
                xs_med.append(x if continuous else axis.at(x, shifts[i]))
                med.append(float(np.median(vals)))
            if med:
                ax.plot(xs_med, med, "o-", color=c, lw=1.2, ms=4, label=label or None)
        _finish_y(ax, done, metric)
        ax.set_ylabel(metric.label(done, model))
    for ax in axes.flat[:n]:
        axis.setup(ax, key)
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{key}: {len(done)} finished runs (dots), median per value (line)", fontsize=10)
    return fig


def _finish_y(ax, done, metric: Metric, *, vertical: bool = False) -> None:
    """A log scale where the metric asks for it and every value is > 0; the tolerance on the
    final error."""
    vals = _values(done, metric.column)
    log = _log(metric, vals)
    if log:
        (ax.set_xscale if vertical else ax.set_yscale)("log")
    if metric.column == "final_error" and "tolerance" in done:     # where it does not squash the values
        tol = _values(done, "tolerance")
        if len(tol) and np.unique(tol).size == 1 and (log or vals.min() <= tol[0] <= vals.max()):
            (ax.axvline if vertical else ax.axhline)(tol[0], color="k", ls=":", lw=0.8, label=f"tolerance {tol[0]:g}")
            ax.legend(fontsize=7)


@styled
def distribution_figure(frame, model="hill"):
    """Each varying metric of the finished runs of ``frame`` over its runs (a campaign of one point),
    labelled in the units of ``[dynamics] model``.

    Returns
    -------
    matplotlib.figure.Figure or None
        One axes per metric of :func:`varying_metrics`: a histogram (log-spaced bins for the
        errors), each run a tick at the bottom; the x label names the metric and its unit, the
        title gives the success rate with its Wilson 95 % interval.  None when no metric varies.
    """
    plt = _plt()
    from matplotlib.ticker import MaxNLocator
    done = finished(frame)
    metrics = varying_metrics(done)
    if not metrics:
        return None
    n = len(metrics)
    ncols = 2 if n > 1 else 1
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.6 * ncols, 3.1 * nrows), constrained_layout=True, squeeze=False)
    for extra in axes.flat[n:]:
        fig.delaxes(extra)
    for ax, metric in zip(axes.flat, metrics):
        vals = _values(done, metric.column)
        nb = int(np.clip(round(math.sqrt(len(vals))), 5, 30))
        bins = np.geomspace(vals.min(), vals.max(), nb + 1) if _log(metric, vals) else nb
        ax.hist(vals, bins=bins, color="tab:blue", alpha=0.6)
        ax.plot(vals, np.zeros(len(vals)), "|", color="k", ms=10, alpha=0.7, clip_on=False)
        _finish_y(ax, done, metric, vertical=True)
        ax.set_xlabel(metric.label(done, model))
        ax.set_ylabel("runs")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(True, alpha=0.3)
        if metric.column == "convergence_time":
            ax.set_title(f"of the {len(vals)} of {len(done)} runs that converged", fontsize=8)
    r = success_rate(done)
    fig.suptitle(f"{len(done)} finished runs: converged {r.successes}/{r.n} = {r.rate:.2f}, Wilson 95 % "
                 f"[{r.lo:.2f}, {r.hi:.2f}]", fontsize=10)
    return fig
