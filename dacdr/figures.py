"""The paper's Fig. 2 from runs: error norms on a log scale, alpha_i thick and b_i thin."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dacdr.metrics import error_norms

__all__ = ["plot_run", "plot_compare"]


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _colors(n):
    plt = _plt()
    cmap = plt.get_cmap("tab10")
    return [cmap(i % 10) for i in range(n)]


def plot_errors(run, path, *, title=None) -> Path:
    """Fig. 2a/2b: ||xi_i(t)|| per follower, log scale."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.0), constrained_layout=True)
    err = error_norms(run.xi)
    many = err.shape[1] > 20
    for i, (fid, c) in enumerate(zip(run.followers, _colors(len(run.followers)))):
        ax.semilogy(run.t, np.maximum(err[:, i], 1e-16), color=c, lw=0.6 if many else 1.2,
                    label=None if many else rf"$\|\xi_{{{fid}}}\|$")
    tol = run.config["experiment"]["tolerance"]
    ax.axhline(tol, color="k", ls=":", lw=0.8, label=f"tolerance {tol:g}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\|\xi_i\|$")
    ax.set_title(title or f"{run.config['experiment']['name']}: consensus error norms")
    ax.grid(True, which="both", alpha=0.3)
    if not many:
        ax.legend(fontsize=8, ncol=2)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_adaptive(run, path, *, compare=None, title=None, compare_label="no filter") -> Path:
    """Fig. 2c: alpha_i thick, b_i thin; with ``compare`` its alpha_i dashed (``compare_label``)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.0), constrained_layout=True)
    cols = _colors(len(run.followers))
    for i, (fid, c) in enumerate(zip(run.followers, cols)):
        ax.plot(run.t, run.alpha[:, i], color=c, lw=2.2, label=rf"$\alpha_{{{fid}}}$")
        if not np.all(np.isnan(run.b[:, i])):
            ax.plot(run.t, run.b[:, i], color=c, lw=0.8)
        if compare is not None:
            ax.plot(compare.t, compare.alpha[:, i], color=c, lw=1.4, ls="--")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\alpha_i$ (thick), $b_i$ (thin)" + (f", {compare_label} (dashed)" if compare is not None else ""))
    ax.set_title(title or f"{run.config['experiment']['name']}: adaptive couplings")
    ax.grid(True, alpha=0.3)
    if len(run.followers) <= 20:
        ax.legend(fontsize=8, ncol=2)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def figure_names(run) -> list[str]:
    """The files :func:`plot_run` writes for this run."""
    return ["error_norms.png"] + ([] if np.all(np.isnan(run.alpha)) else ["alpha_b.png"])


def plot_run(run, outdir) -> list[Path]:
    """All figures of a run into ``outdir``."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    plot = {"error_norms.png": plot_errors, "alpha_b.png": plot_adaptive}
    return [plot[name](run, outdir / name) for name in figure_names(run)]


def plot_compare(run, other, outdir) -> list[Path]:
    """Fig. 2c with ``other`` (e.g. the no-filter run) dashed beside ``run``."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    name = other.config["experiment"]["name"]
    return [plot_adaptive(run, outdir / f"alpha_b_vs_{name}.png", compare=other, compare_label=name,
                          title=f"{run.config['experiment']['name']} (solid) vs {name} (dashed)")]
