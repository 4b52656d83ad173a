"""``dacdr report RUN [RUN ...]``: one HTML page for a lab notebook or a paper draft.

The page holds the design of the first run, a metrics table of every run side by side,
the Fig. 2-style plots of each run (embedded as PNG) and its video where there is one.
It is a single self-contained file (images inlined as base64; videos linked).  The plots
are the run's own ``figures/`` where ``dacdr run`` left them (every one there, none older
than the log); otherwise they are drawn afresh in a temporary folder: a report never writes
into the runs it reads.
"""

from __future__ import annotations

import base64
import html
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from dacdr.errors import RunError
from dacdr.figures import figure_names, plot_run
from dacdr.files import write_text
from dacdr.runlog import load_run

__all__ = ["write_report"]

_METRICS = (("plant", "plant"), ("protocol", "protocol"), ("observer", "observer"), ("converged", "converged"),
            ("convergence_time", "convergence time (s)"), ("final_error", "final error"),
            ("peak_control", "peak ||u|| (m/s^2)"), ("final_alpha", "final alpha"), ("wall_time_s", "wall time (s)"),
            ("interrupted", "interrupted"))


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v)
    return html.escape(str(v))


def _matrix(M) -> str:
    rows = "".join("<tr>" + "".join(f"<td>{x: .4f}</td>" for x in row) + "</tr>" for row in np.atleast_2d(M))
    return f"<table class='m'>{rows}</table>"


_LINK_COLUMNS = (("edge", "link [receiver, sender]"), ("sent", "sent"), ("delivered", "delivered"), ("lost", "lost"),
                 ("discarded", "discarded (late)"), ("longest_loss_burst", "longest loss burst"),
                 ("mean_age_s", "mean age (s)"), ("max_age_s", "max age (s)"))


def _conditions(summary: dict) -> list[str]:
    """The run's real conditions: the faults that were active and each link's statistics."""
    out = []
    faults = summary.get("faults")
    if faults:
        out.append("<h3>Real conditions</h3><table><tr><th>what</th><th>as run</th></tr>")
        for name, value in faults.items():
            out.append(f"<tr><td>{html.escape(name)}</td><td><code>{html.escape(json.dumps(value))[:4000]}</code></td></tr>")
        out.append("</table>")
    for line in summary.get("conditions_not_applied", []):
        out.append(f"<p>not applied: {html.escape(line)}</p>")
    links = summary.get("links")
    if links:
        out.append("<h3>Links</h3><table><tr>" + "".join(f"<th>{h}</th>" for _, h in _LINK_COLUMNS) + "</tr>")
        for ln in links:
            out.append("<tr>" + "".join(f"<td>{_fmt(ln.get(key))}</td>" for key, _ in _LINK_COLUMNS) + "</tr>")
        out.append("</table>")
    return out


def run_figures(run, src, scratch) -> list[Path]:
    """The run's plots: its own ``figures/`` when complete and newer than its log, else drawn
    into ``scratch``."""
    src = Path(src)
    log = src / "run.mcap" if src.is_dir() else src
    own = [src / "figures" / name for name in figure_names(run)] if src.is_dir() else []
    if own and all(f.is_file() and f.stat().st_mtime >= log.stat().st_mtime for f in own):
        return own
    return plot_run(run, scratch)


def write_report(runs, out) -> Path:
    """Write ``out`` (an .html file) for the run directories ``runs``; its folder is made where
    missing, and the page is written under a hidden name and renamed when complete."""
    out = Path(out)
    if out.is_dir():
        raise RunError(f"--out {out} is a directory; give the report's file name, such as {out / 'report.html'}")
    loaded = [load_run(r) for r in runs]
    first = loaded[0]
    d = first.design
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>dacdr report</title><style>",
             "body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:3px 8px;"
             "font-size:13px}table.m td{border:none;font-family:monospace;text-align:right}"
             "img{max-width:49%}h2{border-bottom:1px solid #ccc}",
             "</style></head><body>", "<h1>dacdr report</h1>",
             f"<p>{len(loaded)} run(s): " + ", ".join(html.escape(str(r)) for r in runs) + "</p>",
             f"<h2>Design ({html.escape(first.config['experiment']['name'])})</h2>",
             f"<p>c = {d['c']:.6g}, g = {_fmt(d['g'])}, lambda0 = {d['lambda0']:.6g}, "
             f"rho_min = 4 c g_max / lambda0 = {d['rho_min']:.6g}; P from {html.escape(d['P_source'])}</p>",
             "<table><tr><th>P</th><th>K</th><th>Gamma</th></tr><tr>"
             f"<td>{_matrix(d['P'])}</td><td>{_matrix(d['K'])}</td><td>{_matrix(d['Gamma'])}</td></tr></table>",
             "<table><tr><th>check</th><th>passed</th><th>detail</th></tr>" + "".join(
                 f"<tr><td>{html.escape(k)}</td><td>{_fmt(v['passed'])}</td><td>{html.escape(v['detail'])}</td></tr>"
                 for k, v in d["checks"].items()) + "</table>",
             "<h2>Metrics</h2><table><tr><th>metric</th>" + "".join(
                 f"<th>{html.escape(r.config['experiment']['name'])}</th>" for r in loaded) + "</tr>"]
    for key, label in _METRICS:
        parts.append(f"<tr><td>{label}</td>" + "".join(
            f"<td>{_fmt((r.summary or {}).get(key))}</td>" for r in loaded) + "</tr>")
    parts.append("</table>")
    for k, (r, src) in enumerate(zip(loaded, runs)):
        parts.append(f"<h2>{html.escape(r.config['experiment']['name'])}</h2>")
        parts += _conditions(r.summary or {})
        with tempfile.TemporaryDirectory(prefix="dacdr-report-") as scratch:
            for png in run_figures(r, src, scratch):
                b64 = base64.b64encode(png.read_bytes()).decode()
                parts.append(f"<img alt='{png.stem}' src='data:image/png;base64,{b64}'>")
        video = Path(src) / "video.mp4"
        if video.is_file():
            rel = os.path.relpath(video, out.parent)
            parts.append(f"<p><video controls width='640' src='{html.escape(rel)}'></video></p>")
    parts.append("</body></html>")
    return write_text(out, "\n".join(parts), what="the report")
