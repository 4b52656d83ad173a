"""``dacdr report RUN [RUN ...]``: one HTML page for a lab notebook or a paper draft.

The page holds, for runs side by side: the keys in which their configurations differ
(highlighted), their metrics with units, the ``--compare`` figure (the first run's alpha_i
against each other's, dashed); then for each run its design (matrices that scroll rather than
overflow), its whole configuration (the differing keys highlighted), its real conditions, its
Fig. 2-style plots (embedded as PNG) and its video where there is one.  It is a single
self-contained file (images inlined as base64; videos linked) that fits a page 800 px wide.  The plots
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

from dacdr.assets import shown
from dacdr.design import bound_applies
from dacdr.errors import RunError
from dacdr.figures import figure_names, plot_run
from dacdr.models import metric_units
from dacdr.files import write_text
from dacdr.runlog import load_run

__all__ = ["write_report"]

#: the metrics' rows: key, label ({error} and {u}: the units of the runs' models, :func:`_units`)
_METRICS = (("plant", "plant"), ("protocol", "protocol"), ("observer", "observer"), ("converged", "converged"),
            ("error_kind", "the error measured"), ("convergence_time", "convergence time (s)"),
            ("final_error", "final error ({error})"),
            ("max_error", "largest error ({error})"), ("peak_control", "peak ||u|| ({u})"),
            ("peak_control_time", "peak ||u|| at (s)"), ("final_alpha", "final alpha_i (dimensionless)"),
            ("duration", "duration (s)"), ("wall_time_s", "wall time (s)"), ("interrupted", "interrupted"))


def _units(runs) -> dict:
    """The units the metrics are in (:func:`dacdr.models.metric_units`): the runs' model's, or each
    model's named where the runs are of several."""
    return metric_units(r.config.get("dynamics", {}).get("model", "hill") for r in runs)

_CSS = ("body{font-family:sans-serif;max-width:1100px;margin:1.5em auto;padding:0 1em;color:#222}"
        "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:3px 8px;font-size:13px;"
        "vertical-align:top;overflow-wrap:anywhere}table.m td{border:none;font-family:monospace;text-align:right;"
        "white-space:nowrap}.scroll{overflow-x:auto;max-width:100%}code{overflow-wrap:anywhere}"
        "tr.diff td,tr.diff th{background:#fff3c4}img{max-width:49%;height:auto}img.wide{max-width:100%}"
        "video{max-width:100%;height:auto}h2{border-bottom:1px solid #ccc}"
        ".mats{display:flex;flex-wrap:wrap;gap:0.5em 2em;margin:0.5em 0}.mats>div{max-width:100%}"
        "@media (max-width:900px){img{max-width:100%}}")


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v + 0.0:.4g}"                  # (+ 0.0: no "-0")
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v)
    return html.escape(str(v))


def _matrix(M) -> str:
    """A matrix to 4 significant digits of its largest entry: an entry below 5e-5 of it (an LMI
    solver's round-off, 1e-17 beside 1.66) is written 0."""
    M = np.atleast_2d(np.asarray(M, float))
    scale = float(np.max(np.abs(M))) if M.size and np.all(np.isfinite(M)) else 0.0
    written = np.where(np.abs(M) < 5e-5 * scale, 0.0, M)
    rows = "".join("<tr>" + "".join(f"<td>{x + 0.0: .4g}</td>" for x in row) + "</tr>"     # (+ 0.0: no "-0")
                   for row in written)
    return f"<div class='scroll'><table class='m'>{rows}</table></div>"


def _flatten(doc: dict, prefix: str = "") -> dict:
    """A resolved configuration as dotted key -> value (tables opened, arrays kept whole)."""
    out = {}
    for k, v in doc.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _short(v, limit: int = 8) -> str:
    """A value for a table cell: a long array as its first entries and its length."""
    flat = np.asarray(v, dtype=object).ravel() if isinstance(v, list) else None
    if flat is not None and len(flat) > limit:
        return html.escape(", ".join(_fmt(x) for x in flat[:limit].tolist()) + f", ... ({len(flat)} values)")
    return _fmt(v)


def _differing(flats: list[dict]) -> list[str]:
    """The keys whose values are not the same in every run (a key some run lacks, too)."""
    keys = list(dict.fromkeys(k for f in flats for k in f))
    missing = object()
    return [k for k in keys if len({json.dumps(f.get(k, missing), default=str) for f in flats}) > 1]


def _design(d: dict, params) -> list[str]:
    """The design ``d`` of a run whose protocol has the parameters ``params`` (names)."""
    parts = []
    values = [(k, label) for k, label in (("c", "c"), ("g", "g"), ("lambda0", "lambda0"),
                                          ("rho_min", "rho_min = 4 c g_max / lambda0"))
              if k in d and (k != "rho_min" or bound_applies(params))]
    if values:
        parts.append("<p>" + ", ".join(f"{label} = {_fmt(d[k])}" for k, label in values)
                     + (f"; P from {html.escape(str(d['P_source']))}" if "P_source" in d else "") + "</p>")
    mats = [k for k in ("P", "K", "Gamma") if d.get(k) is not None]
    if mats:
        parts.append("<div class='mats'>" + "".join(f"<div><b>{k}</b>{_matrix(d[k])}</div>" for k in mats)
                     + "</div>")                # side by side where they fit, else one under the other
    if d.get("checks"):
        parts.append("<table><tr><th>check</th><th>ok</th><th>detail</th></tr>" + "".join(
            f"<tr><td>{html.escape(k)}</td><td>{_fmt(v['passed'])}</td><td>{html.escape(v['detail'])}</td></tr>"
            for k, v in d["checks"].items()) + "</table>")
    return parts


_LINK_COLUMNS = (("edge", "link [receiver, sender]"), ("sent", "sent"), ("delivered", "delivered"), ("lost", "lost"),
                 ("discarded", "discarded (late)"), ("longest_loss_burst", "longest loss burst"),
                 ("mean_age_s", "mean age (s)"), ("max_age_s", "max age (s)"))


def _conditions(summary: dict) -> list[str]:
    """The run's real conditions: the faults that were active and each link's statistics."""
    out = []
    faults = summary.get("faults")
    if faults:
        out.append("<h3>Real conditions</h3><table><tr><th>layer</th><th>as run</th></tr>")
        for name, value in faults.items():      # (the layer's name whole: the settings wrap beside it)
            out.append(f"<tr><td style='white-space:nowrap'>{html.escape(name)}</td>"
                       f"<td>{html.escape(_settings(value))[:4000]}</td></tr>")
        out.append("</table>")
    for line in summary.get("conditions_not_applied", []):
        out.append(f"<p>not applied: {html.escape(line)}</p>")
    links = summary.get("links")
    if links:
        out.append("<h3>Links</h3><table><tr>" + "".join(f"<th>{h}</th>" for _, h in _LINK_COLUMNS) + "</tr>")
        for ln in links:
            out.append("<tr>" + "".join(f"<td>{_fmt(ln.get(key))}</td>" for key, _ in _LINK_COLUMNS) + "</tr>")
        out.append("</table><p class='note'>A link for every edge between followers: a leader sends no messages "
                   "(the edges from a leader are measured, not sent on).</p>")
    return out


def _settings(value, prefix: str = "") -> str:
    """A layer's settings as run, ``key = value`` each, nested keys dotted, those not set (null,
    empty) left out; "none" where nothing is set."""
    if not isinstance(value, dict):
        return json.dumps(value)
    pairs = []
    for k, v in value.items():
        if v is None or v == [] or v == {}:
            continue
        if isinstance(v, dict):
            pairs.append(_settings(v, f"{prefix}{k}."))
        elif isinstance(v, list) and all(isinstance(x, dict) for x in v):      # one entry a table: each in ( )
            pairs.append(f"{prefix}{k} = " + "; ".join(f"({_settings(x)})" for x in v))
        else:
            pairs.append(f"{prefix}{k} = {json.dumps(v)}")
    return ", ".join(p for p in pairs if p) or ("" if prefix else "none")


def run_figures(run, src, scratch) -> list[Path]:
    """The run's plots: its own ``figures/`` when complete and newer than its log, else drawn
    into ``scratch``."""
    src = Path(src)
    log = src / "run.mcap" if src.is_dir() else src
    own = [src / "figures" / name for name in figure_names(run)] if src.is_dir() else []
    if own and all(f.is_file() and f.stat().st_mtime >= log.stat().st_mtime for f in own):
        return own
    return plot_run(run, scratch)


def _img(png: Path, cls: str = "") -> str:
    b64 = base64.b64encode(png.read_bytes()).decode()
    return f"<img{f' class={cls!r}' if cls else ''} alt='{html.escape(png.stem)}' src='data:image/png;base64,{b64}'>"


def write_report(runs, out) -> Path:
    """Write ``out`` (an .html file) for the run directories ``runs``; its folder is made where
    missing, and the page is written under a hidden name and renamed when complete."""
    from dacdr.figures import described, plot_compare

    out = Path(out)
    if out.is_dir():
        raise RunError(f"--out {shown(out)} is a directory; give the report's file name, such as "
                       f"{shown(out / 'report.html')}")
    loaded = [load_run(r) for r in runs]
    names = [html.escape(d) for d in described(loaded)]
    flats = [_flatten(r.config) for r in loaded]
    differ = _differing(flats) if len(loaded) > 1 else []
    parts = ["<!doctype html><html><head><meta charset='utf-8'>"
             "<meta name='viewport' content='width=device-width, initial-scale=1'>"
             f"<title>dacdr report</title><style>{_CSS}</style></head><body>", "<h1>dacdr report</h1>",
             f"<p>{len(loaded)} run(s): " + ", ".join(html.escape(shown(r)) for r in runs) + "</p>"]
    head = "<tr><th>key</th>" + "".join(f"<th>run {k + 1}: {n}</th>" for k, n in enumerate(names)) + "</tr>"
    if len(loaded) > 1:
        parts.append("<h2>How the runs differ</h2>")
        if differ:
            parts.append(f"<p>{len(differ)} key(s) of the resolved configurations differ:</p><div class='scroll'>"
                         f"<table id='differ'>{head}" + "".join(
                             f"<tr class='diff'><td><code>{html.escape(k)}</code></td>"
                             + "".join(f"<td>{_short(f.get(k))}</td>" for f in flats) + "</tr>" for k in differ)
                         + "</table></div>")
        else:
            parts.append("<p>Their resolved configurations are the same.</p>")
    parts.append("<h2>Metrics</h2><div class='scroll'><table id='metrics'><tr><th>metric</th>" + "".join(
        f"<th>run {k + 1}: {n}</th>" for k, n in enumerate(names)) + "</tr>")
    unit = _units(loaded)
    own = dict.fromkeys(k for r in loaded for k in ((r.summary or {}).get("final_states") or {}) if k != "alpha")
    rows = [(key, label.format(**unit), (lambda s, key=key: s.get(key))) for key, label in _METRICS]
    rows += [(f"final_{k}", f"final {k}_i (a state of the protocol)", (lambda s, k=k: (s.get("final_states") or {}).get(k)))
             for k in own]                    # a protocol's own scalar states (alpha has its row above)
    for key, label, value in rows:
        values = [value(r.summary or {}) for r in loaded]
        cls = " class='diff'" if len(loaded) > 1 and len({json.dumps(v) for v in values}) > 1 else ""
        parts.append(f"<tr{cls}><td>{label}</td>" + "".join(f"<td>{_fmt(v)}</td>" for v in values) + "</tr>")
    parts.append("</table></div>")
    with tempfile.TemporaryDirectory(prefix="dacdr-report-") as scratch:
        compared = []
        for k, other in enumerate(loaded[1:], start=2):
            try:
                compared += [(k, p) for p in plot_compare(loaded[0], other, Path(scratch) / f"compare{k}")]
            except RunError as exc:                # errors of two kinds, and no gains of both to draw
                parts.append(f"<p>run 1 against run {k}: no figure of both ({html.escape(str(exc))})</p>")
        if compared:
            parts.append("<h2>Compared</h2>")
            for k, png in compared:
                parts.append(f"<p>run 1 (solid) against run {k} (dashed): <code>{html.escape(png.stem)}</code></p>"
                             + _img(png, "wide compare"))
        for k, (r, src, flat) in enumerate(zip(loaded, runs, flats), start=1):
            parts.append(f"<h2>Run {k}: {names[k - 1]}</h2><p><code>{html.escape(shown(src))}</code></p>")
            parts.append("<h3>Design</h3>")
            parts += _design(r.design or {}, (r.config or {}).get("protocol", {}))
            parts.append(f"<details><summary>Configuration ({len(flat)} keys"
                         + (f", {sum(key in flat for key in differ)} differing, highlighted" if differ else "")
                         + ")</summary><div class='scroll'><table class='config'><tr><th>key</th><th>value</th></tr>"
                         + "".join(f"<tr{' class=diff' if key in differ else ''}><td><code>{html.escape(key)}</code>"
                                   f"</td><td>{_short(v)}</td></tr>" for key, v in flat.items())
                         + "</table></div></details>")
            parts += _conditions(r.summary or {})
            with tempfile.TemporaryDirectory(prefix="dacdr-report-") as own:
                for png in run_figures(r, src, own):
                    parts.append(_img(png))
            video = Path(src) / "video.mp4"
            if video.is_file():
                rel = os.path.relpath(video, out.parent)
                parts.append(f"<p><video controls width='640' src='{html.escape(rel)}'></video></p>")
    parts.append("</body></html>")
    return write_text(out, "\n".join(parts), what="the report")
