"""The figures of runs: the paper's Fig. 2 and its panels, for a screen or a paper.

Every figure is drawn in the package's style (``dacdr/dacdr.mplstyle``: sizes for a paper's
two columns, text kept as text in SVG, TrueType in PDF) and written in each format asked
(PNG, PDF, SVG) at the dpi asked, each file whole or not at all.  Every axis names its unit;
every kind of curve is in a legend; a title names the experiment, the plant and every key set
over the file (``--set``, ``--plant``, ``--duration``, ``--seed``).

* ``error_norms``: ||xi_i(t)|| per follower, log scale, with the tolerance (Fig. 2a, 2b), and
  what the run's convergence is judged on (the stacked ||xi||, or the containment error), with
  its convergence time,
* ``alpha_b``: alpha_i thick, b_i thin, and another run's alpha_i dashed (Fig. 2c),
* :func:`plot_fig2`: the three panels of Fig. 2, (a) case 1's errors, (b) case 2's, (c) case 2's
  alpha_i and b_i with the no-filter run's alpha_i dashed, captioned as in the paper.
"""

from __future__ import annotations

import contextlib
import functools
import textwrap
from pathlib import Path

import numpy as np

from dacdr.errors import ConfigError
from dacdr.files import replacing
from dacdr.metrics import error_norms, stacked_error
from dacdr.models import units
from dacdr.readers import is_number

__all__ = ["FORMATS", "STYLE", "check_formats", "styled", "describe", "figure_names", "errors_figure", "adaptive_figure",
           "fig2_figure", "plot_errors", "plot_adaptive", "plot_run", "plot_compare", "plot_fig2", "described"]

#: the formats a figure can be written in
FORMATS = ("png", "pdf", "svg")
#: the package's matplotlib style file
STYLE = Path(__file__).with_name("dacdr.mplstyle")
MANY = 20                      # more followers than this: one legend entry for them all


def check_formats(formats, dpi=None) -> tuple[str, ...]:
    """``formats`` (names or one comma-separated string) as a tuple, checked; ConfigError naming
    what is wrong otherwise."""
    if isinstance(formats, str):
        formats = [f for f in formats.split(",")]
    formats = tuple(f.strip().lower().lstrip(".") for f in formats)
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise ConfigError(f"--format should be one or more of {', '.join(FORMATS)} (comma-separated): "
                          f"got {', '.join(bad) if bad else 'nothing'}")
    if dpi is not None and (not is_number(dpi) or not 10 <= dpi <= 2400):
        raise ConfigError(f"--dpi should be a number of dots per inch in [10, 2400]: got {dpi!r}")
    return tuple(dict.fromkeys(formats))


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


@contextlib.contextmanager
def _style():
    plt = _plt()
    with plt.style.context(str(STYLE)):
        yield plt


def styled(fn):
    """``fn`` (which draws or saves figures) run in the package's style, and only there."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with _style():
            return fn(*args, **kwargs)
    return wrapper


def _colors(n):
    cmap = _plt().get_cmap("tab10")
    return [cmap(i % 10) for i in range(n)]


def _value(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, list) and len(v) > 4:
        return f"[{', '.join(_value(x) for x in v[:3])}, ...]"
    if isinstance(v, list):
        return f"[{', '.join(_value(x) for x in v)}]"
    return str(v)


def describe(run) -> str:
    """``NAME on PLANT``, and ``set: KEY = VALUE, ...`` for what was set over the file."""
    summary = run.summary or {}
    plant = summary.get("plant") or run.config["experiment"].get("plant", "?")
    text = f"{run.config['experiment']['name']} on {plant}"
    overrides = {k: v for k, v in (summary.get("overrides") or {}).items() if k != "experiment.plant"}
    if overrides:
        text += "; set: " + ", ".join(f"{k} = {_value(v)}" for k, v in overrides.items())
    return text


def _folder(run) -> str:
    """The name of the folder a run was read from (its directory, or its run.mcap's)."""
    if run.path is None:
        return "?"
    p = Path(run.path)
    return p.parent.name if p.suffix == ".mcap" else p.name


def described(runs) -> list[str]:
    """:func:`describe` of each of ``runs``, with its folder's name where two would read the same
    (copies of one file, run under one name with other conditions)."""
    texts = [describe(r) for r in runs]
    return [f"{t} ({_folder(r)})" if texts.count(t) > 1 else t for t, r in zip(texts, runs)]


def _title(ax, run, what: str, width: int = 80):
    ax.set_title("\n".join(textwrap.wrap(f"{describe(run)}: {what}", width)), loc="left")


def _xi_unit(run) -> str:
    """The unit of ||xi_i||: positions and velocities together on the Hill model."""
    return units(run.config.get("dynamics", {}).get("model", "hill"))["error"]


def _save(fig, stem: Path, formats, dpi) -> list[Path]:
    """``fig`` to ``stem.<format>`` for each format, in the style (its savefig and font settings
    hold only inside it), each file whole or not at all; closes the figure."""
    out = []
    try:
        with _style():
            for fmt in formats:
                path = stem.with_suffix(f".{fmt}")
                with replacing(path, what="the figure", suffix=f".{fmt}") as tmp:
                    fig.savefig(tmp, format=fmt, dpi=dpi if dpi is not None else "figure" if fmt != "png" else None)
                out.append(path)
    finally:
        _plt().close(fig)
    return out


def _errors_axes(ax, run, *, legend: bool = True, metric: bool = False):
    """||xi_i(t)|| per follower and the tolerance (the paper's Fig. 2a, 2b); ``metric``: with what
    the run's convergence is judged on beside them, the stacked ||xi|| (tracking) or the stacked
    containment error (several leaders), and the convergence time."""
    err = error_norms(run.xi)
    many = err.shape[1] > MANY
    for i, (fid, c) in enumerate(zip(run.followers, _colors(len(run.followers)))):
        ax.semilogy(run.t, np.maximum(err[:, i], 1e-16), color=c, lw=0.5 if many else 1.1,
                    label=None if many else rf"$\|\xi_{{{fid}}}\|$")
    if many:
        ax.plot([], [], color="0.4", lw=0.8, label=rf"$\|\xi_i\|$, each of {err.shape[1]} followers")
    summary = (run.summary or {}) if metric else {}
    judged, what = _judged(run) if metric else (None, "")
    containment = judged is not None and _kind(run) != "tracking"
    if judged is not None:
        ax.semilogy(run.t, np.maximum(judged, 1e-16), color="k", lw=1.6,
                    label=what + (", the containment error" if containment else ", every follower stacked"))
    tol = run.config["experiment"]["tolerance"]
    ax.axhline(tol, color="k", ls=":", lw=0.8, label=f"tolerance {tol:g}")
    ct = summary.get("convergence_time")
    if ct is not None:
        ax.axvline(ct, color="k", ls="--", lw=0.8, label=f"converged, t = {ct:g} s")
    ax.set_xlabel("t (s)")
    # the y axis names the containment error where it is drawn beside the ||xi_i||
    ax.set_ylabel((r"$\|\xi_i\|$, the containment error" if containment else r"$\|\xi_i\|$") + f" ({_xi_unit(run)})")
    if legend:
        ax.legend(ncol=2 if not many else 1, loc="best")     # where it covers least of the curves


def _adaptive_axes(ax, run, *, compare=None, compare_label="no filter", legend: bool = True, who: bool = True):
    """alpha_i thick, b_i thin (``compare``'s alpha_i dashed) on ``ax``; ``legend``: the line kinds'
    legend, with (``who``) the followers' colours beside it."""
    from matplotlib.lines import Line2D
    plt = _plt()
    cols = _colors(len(run.followers))
    many = len(run.followers) > MANY
    has_b = not np.all(np.isnan(run.b))
    for i, c in enumerate(cols):
        ax.plot(run.t, run.alpha[:, i], color=c, lw=0.8 if many else 2.2)
        if has_b:
            ax.plot(run.t, run.b[:, i], color=c, lw=0.4 if many else 0.8)
        if compare is not None:
            ax.plot(compare.t, compare.alpha[:, i], color=c, lw=0.6 if many else 1.3, ls="--")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\alpha_i$, $b_i$ (dimensionless)" if has_b else r"$\alpha_i$ (dimensionless)")
    if not legend:
        return
    kinds = [Line2D([], [], color="0.3", lw=2.2, label=r"$\alpha_i$ (thick)")]
    if has_b:
        kinds.append(Line2D([], [], color="0.3", lw=0.8, label=r"$b_i$, the filter (thin)"))
    if compare is not None:
        kinds.append(Line2D([], [], color="0.3", lw=1.3, ls="--", label=rf"$\alpha_i$, {compare_label} (dashed)"))
    # the legends above the curves, in headroom of their own: inside the axes they covered the
    # gains' first seconds, where alpha_i starts highest (tests/test_figures.py)
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + 0.45 * (hi - lo))
    first = ax.legend(handles=kinds, loc="upper left")
    if who and not many:
        ax.add_artist(first)
        who = [Line2D([], [], color=c, lw=2.0, label=f"follower {fid}") for fid, c in zip(run.followers, cols)]
        ax.legend(handles=who, loc="upper right", ncol=2 if len(who) > 3 else 1, fontsize="small")
    plt.setp(first.get_texts(), fontsize="small")


def _containment_error(run):
    """The stacked ||x_F - (W (x) I) x_L|| of a run of several leaders (W of its graph, Lemma 5),
    (T,); None where its file no longer makes a graph."""
    from dacdr.assembly import build_graph
    from dacdr.config import parse_experiment
    from dacdr.errors import DacdrError
    from dacdr.metrics import containment_error
    try:
        W = build_graph(parse_experiment(run.config)).containment_weights
    except (DacdrError, KeyError, ValueError):
        return None
    return stacked_error(containment_error(run.x, run.agents, run.leaders, W))


def errors_figure(run, *, title=None):
    """Fig. 2a/2b as a matplotlib Figure: ||xi_i(t)|| per follower, log scale, the tolerance, with
    what the run's convergence is judged on (:func:`_errors_axes`) and its convergence time."""
    with _style() as plt:
        fig, ax = plt.subplots()
        _errors_axes(ax, run, metric=True)
        ax.set_title(title, loc="left") if title else _title(ax, run, "consensus error norms")
    return fig


def _kind(run) -> str:
    """The kind of error the run's summary judges convergence on: ``"tracking"`` (the default) or
    ``"containment"``."""
    return str((run.summary or {}).get("error_kind", "tracking")).split(":")[0]


def _judged(run):
    """What the run's convergence is judged on, (T,), and its name: the stacked ||xi|| (tracking),
    or with several leaders the stacked containment error (None where its graph cannot be made)."""
    if _kind(run) == "tracking":
        return stacked_error(run.xi), r"$\|\xi\|$"
    return _containment_error(run), r"$\|x_F - (W \otimes I) x_L\|$"


def errors_compare_figure(run, other, *, names=("", ""), title=None):
    """Two runs' errors on one log scale, each as its convergence is judged (the stacked ||xi|| or
    the containment error): ``run`` solid, ``other`` dashed, with each one's tolerance and
    convergence time; ``names`` label the two in the legend."""
    with _style() as plt:
        fig, ax = plt.subplots()
        tolerances = []
        for r, ls, c, name in ((run, "-", "C0", names[0]), (other, "--", "C3", names[1])):
            err, what = _judged(r)
            if err is not None:
                ax.semilogy(r.t, np.maximum(err, 1e-16), color=c, ls=ls, lw=1.6, label=f"{what}, {name}")
            ct = (r.summary or {}).get("convergence_time")
            if ct is not None:
                ax.axvline(ct, color=c, ls=":", lw=0.9, label=f"converged, t = {ct:g} s")
            tolerances.append(r.config["experiment"]["tolerance"])
        for tol in dict.fromkeys(tolerances):
            ax.axhline(tol, color="k", ls=":", lw=0.8, label=f"tolerance {tol:g}")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"error ({_xi_unit(run)})")
        ax.legend(loc="lower left", fontsize="small")       # errors fall from the upper left: free there
        ax.set_title(title, loc="left") if title else _title(ax, run, "the errors compared")
    return fig


def adaptive_figure(run, *, compare=None, title=None, compare_label="no filter"):
    """Fig. 2c as a Figure: alpha_i thick, b_i thin; with ``compare`` its alpha_i dashed."""
    with _style() as plt:
        fig, ax = plt.subplots()
        _adaptive_axes(ax, run, compare=compare, compare_label=compare_label)
        ax.set_title(title, loc="left") if title else _title(ax, run, "adaptive couplings")
    return fig


def plot_errors(run, path, *, title=None, formats=None, dpi=None) -> list[Path]:
    """:func:`errors_figure` written to ``path`` (its suffix replaced) in each format (PNG by default)."""
    return _save(errors_figure(run, title=title), Path(path), formats or ("png",), dpi)


def plot_adaptive(run, path, *, compare=None, title=None, compare_label="no filter", formats=None,
                  dpi=None) -> list[Path]:
    """:func:`adaptive_figure` written to ``path`` in each format."""
    return _save(adaptive_figure(run, compare=compare, title=title, compare_label=compare_label), Path(path),
                 formats or ("png",), dpi)


def _has_alpha(run) -> bool:
    return not np.all(np.isnan(run.alpha))


def figure_names(run, formats=("png",)) -> list[str]:
    """The files :func:`plot_run` writes for this run."""
    stems = ["error_norms"] + (["alpha_b"] if _has_alpha(run) else [])
    return [f"{s}.{f}" for s in stems for f in formats]


def plot_run(run, outdir, *, formats=("png",), dpi=None) -> list[Path]:
    """Every figure of a run into ``outdir``, in each of ``formats``."""
    formats = check_formats(formats, dpi)
    outdir = Path(outdir)
    paths = plot_errors(run, outdir / "error_norms", formats=formats, dpi=dpi)
    if _has_alpha(run):
        paths += plot_adaptive(run, outdir / "alpha_b", formats=formats, dpi=dpi)
    return paths


def compare_name(other, run=None, what: str = "alpha_b") -> str:
    """The stem of a figure of :func:`plot_compare`: ``alpha_b_vs_<the other run's name>``
    (``what``: ``error_norms`` for the errors'), or where ``run`` has that name too,
    ``..._vs_<the other run's folder>``."""
    name = other.config["experiment"]["name"]
    if run is not None and run.config["experiment"]["name"] == name:
        name = _folder(other)
    return f"{what}_vs_{name}"


def plot_compare(run, other, outdir, *, formats=("png",), dpi=None) -> list[Path]:
    """``other`` dashed beside ``run``: their errors (:func:`errors_compare_figure`, where both
    measure the same error) and Fig. 2c's gains (where both have alpha_i, of the same followers).
    RunError where neither can be drawn, saying why."""
    from dacdr.errors import RunError
    formats = check_formats(formats, dpi)
    mine, theirs = described([run, other])
    kinds = [_kind(run), _kind(other)]
    no_errors = None if kinds[0] == kinds[1] else f"the errors are of two kinds ({kinds[0]} against {kinds[1]})"
    no_gains = None
    if not (_has_alpha(run) and _has_alpha(other)):
        which = run if not _has_alpha(run) else other
        no_gains = (f"the gains figure draws alpha_i of both runs: {which.config['experiment']['name']} has none "
                    f"(protocol {(which.summary or {}).get('protocol', '?')})")
    elif len(other.followers) != len(run.followers):
        no_gains = (f"the gains figure needs runs of the same followers: {len(run.followers)} against "
                    f"{len(other.followers)}")
    out = []
    if no_errors is None:
        out += _save(errors_compare_figure(run, other, names=(f"{mine} (solid)", f"{theirs} (dashed)"), title="\n".join(
            textwrap.wrap(f"{mine} (solid) vs {theirs} (dashed): the errors", 80))),
            Path(outdir) / compare_name(other, run, "error_norms"), formats, dpi)
    if no_gains is None:
        name = other.config["experiment"]["name"]
        if name == run.config["experiment"]["name"]:          # two runs of one experiment: the plant or what was set
            name = theirs
        out += plot_adaptive(run, Path(outdir) / compare_name(other, run), compare=other, compare_label=name,
                             formats=formats, dpi=dpi, title="\n".join(textwrap.wrap(
                                 f"{mine} (solid) vs {theirs} (dashed): adaptive couplings", 80)))
    if not out:
        raise RunError(f"no figure compares these runs: {no_errors}; {no_gains}")
    return out


def fig2_figure(case1, case2, nofilter):
    """The paper's Fig. 2 in one Figure, three panels side by side, captioned as the paper's:
    (a) case 1's ||xi_i||, (b) case 2's, (c) case 2's alpha_i (thick) and b_i (thin) with the
    no-filter run's alpha_i dashed."""
    with _style() as plt:
        fig, axes = plt.subplots(1, 3, figsize=(10.0, 3.6))
        _errors_axes(axes[0], case1)
        _errors_axes(axes[1], case2)
        # the followers' colours are panels (a) and (b)'s: their legends name them
        _adaptive_axes(axes[2], case2, compare=nofilter, compare_label="no filter", who=False)
        n1, n2 = len(case1.followers), len(case2.followers)
        captions = [rf"(a) Case 1: norm of consensus error $\xi_i$, " + "i = 1, ..., ".replace(" ", "\u00a0") + f"{n1}",
                    rf"(b) Case 2: norm of consensus error $\xi_i$, " + "i = 1, ..., ".replace(" ", "\u00a0") + f"{n2}",
                    r"(c) Case 2: the adaptive coupling $\alpha_i$ and filter state $b_i$"]
        for ax, cap in zip(axes, captions):                      # the captions under the panels
            ax.text(0.5, -0.2, "\n".join(textwrap.wrap(cap, 50)), transform=ax.transAxes, ha="center", va="top")
        fig.suptitle("; ".join(dict.fromkeys(describe(r) for r in (case1, case2, nofilter))), fontsize=8)
    return fig


def plot_fig2(case1, case2, nofilter, path, *, formats=("png",), dpi=None) -> list[Path]:
    """:func:`fig2_figure` written to ``path`` in each of ``formats``."""
    formats = check_formats(formats, dpi)
    for run, what in ((case1, "case 1"), (case2, "case 2"), (nofilter, "the no-filter run")):
        if run is not case1 and not _has_alpha(run):
            from dacdr.errors import RunError
            raise RunError(f"Fig. 2c draws alpha_i: {what}, {run.config['experiment']['name']}, has none")
    return _save(fig2_figure(case1, case2, nofilter), Path(path), formats, dpi)
