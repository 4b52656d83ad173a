"""``dacdr report DIR`` of a campaign: success rates, every metric against every key, the failures.

For each swept key, the runs are grouped by its value (values of a random, lhs or sobol sampler
in five quantile bins): a table of the success rate (converged) with its Wilson 95 % score
interval (:mod:`dacdr.campaigns.stats`) and the medians, and a figure of the success rate and of
each metric that varies across the runs against the key (:func:`dacdr.campaigns.plots.metric_figure`).
A campaign of one point (seeds alone) gets the distribution of each metric over its runs instead
(:func:`dacdr.campaigns.plots.distribution_figure`).  For the first two keys, a heat map of the
success rate.  The failed and timed-out runs are listed with the command that reruns each.  One
self-contained HTML file (figures inlined), written under a hidden name and renamed.
"""

from __future__ import annotations

import base64
import html
import io
import shlex
import tomllib
from pathlib import Path

import numpy as np

from dacdr.campaigns.stats import finished, groups, success_rate, wilson
from dacdr.assets import shown
from dacdr.errors import RunError
from dacdr.figures import styled
from dacdr.files import write_text
from dacdr.readers import is_integer

__all__ = ["write_campaign_report", "campaign_models", "wilson", "groups"]


@styled
def _png(fig, *, alt: str, ident: str | None = None, wide: bool = False) -> str:
    """``fig`` as an inlined PNG ``<img>`` (and closed)."""
    import matplotlib.pyplot as plt
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    attrs = f" alt='{html.escape(alt, quote=True)}'"
    if ident:
        attrs += f" id='{html.escape(ident, quote=True)}'"
    if wide:
        attrs += " class='wide'"
    return f"<img{attrs} src='data:image/png;base64,{base64.b64encode(buf.getvalue()).decode()}'>"


def _median(rows, column: str, fmt: str = ".3f") -> str:
    import pandas as pd
    v = pd.to_numeric(rows[column], errors="coerce").dropna() if column in rows else []
    return "-" if len(v) == 0 else format(float(v.median()), fmt)


def _rate_cells(r) -> str:
    return (f"<td>{r.n}</td><td>{r.successes}</td><td>{r.rate:.3f}</td><td>[{r.lo:.3f}, {r.hi:.3f}]</td>"
            if r.n else "<td>0</td><td>0</td><td>-</td><td>-</td>")


def _head(model) -> str:
    """A table's head cells after the key's, in the units of ``[dynamics] model`` (or models)."""
    from dacdr.models import metric_units
    u = metric_units(model)
    return ("<th>runs</th><th>failed or timed out</th><th>diverged</th><th>finished</th><th>converged</th><th>rate</th>"
            f"<th>Wilson 95 %</th><th>median convergence time (s)</th><th>median final error ({html.escape(u['error'])})"
            f"</th><th>median peak control ({html.escape(u['u'])})</th>")


def campaign_models(campaign: dict) -> tuple[str, ...]:
    """The ``[dynamics] model`` names of a resolved campaign's runs (``campaign.toml``), sorted: the
    value set for every run, else those a grid sweeps, else the experiment's."""
    from dacdr.models import model_names
    sw = campaign["sweep"]
    if "dynamics.model" in sw.get("set", {}):
        return model_names(str(sw["set"]["dynamics.model"]))
    swept = sw.get("grid", {}).get("dynamics.model", [])            # a name: a grid's, never a range's
    if swept:
        return model_names(swept)
    return model_names(str(campaign.get("experiment", {}).get("dynamics", {}).get("model", "hill")))


def _medians(rows) -> str:
    return (f"<td>{_median(rows, 'convergence_time')}</td><td>{_median(rows, 'final_error', '.3e')}</td>"
            f"<td>{_median(rows, 'peak_control', '.4g')}</td>")


def _row_cells(rows) -> str:
    """A table row's cells for the runs ``rows`` (every status): how many, how many failed or timed
    out and diverged, then the success rate and the medians of the finished ones (ok or diverged)."""
    status = rows["status"]
    done = finished(rows)
    return (f"<td>{len(rows)}</td><td>{int(status.isin(['failed', 'timeout']).sum())}</td>"
            f"<td>{int((status == 'diverged').sum())}</td>{_rate_cells(success_rate(done))}{_medians(done)}")


def _caption(metrics, model, *, against: bool = True) -> str:
    from dacdr.campaigns.plots import error_note
    from dacdr.models import metric_units
    note = error_note(model)
    words = ["Each dot a run, the line the median per value; where several series share a value they are drawn a "
             "little apart, the runs of a value too (within a tenth of the gap between values), so that they can be "
             "told apart. Success rate: the converged among the finished (ok or diverged) runs, bars its Wilson 95 % "
             "interval." if against else
             "Success rate (in the title): the converged among the finished (ok or diverged) runs, with its Wilson "
             "95 % interval; each tick under a histogram a run."]
    if any(m.column == "convergence_time" for m in metrics):
        words.append("Convergence time: of the runs that converged.")
    if any(m.column in ("final_error", "max_error") for m in metrics):
        words.append(note[0].upper() + note[1:] + "; a dotted line marks the tolerance (where it fits "
                     "the axis).")
    if any(m.column == "peak_control" for m in metrics):
        words.append("Peak control: the largest ||u_i|| of any follower (" + metric_units(model)["u_words"] + ").")
    return "<p class='note'>" + html.escape(" ".join(words)) + "</p>"


@styled
def _heat_figure(frame, keys, continuous):
    """The success rate over the first two keys' values (or bins)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dacdr.campaigns.plots import SUCCESS_LABEL
    ga = groups(frame, keys[0], continuous)
    gb = groups(frame, keys[1], continuous)
    rate = np.full((len(gb), len(ga)), np.nan)
    for i, (_, sa) in enumerate(ga):
        for j, (_, sb) in enumerate(gb):
            r = success_rate(frame.loc[sa.index.intersection(sb.index)])
            if r.n:
                rate[j, i] = r.rate
    fig, ax = plt.subplots(figsize=(5.6, 4.2), constrained_layout=True)
    im = ax.imshow(rate, origin="lower", vmin=0, vmax=1, cmap="viridis", aspect="auto")
    for j in range(rate.shape[0]):
        for i in range(rate.shape[1]):
            if np.isfinite(rate[j, i]):
                ax.text(i, j, f"{rate[j, i]:.2f}", ha="center", va="center", color="w" if rate[j, i] < 0.6 else "k",
                        fontsize=8)
    ax.set_xticks(np.arange(len(ga)), [g[0] for g in ga], rotation=30, ha="right", fontsize=8)
    ax.set_yticks(np.arange(len(gb)), [g[0] for g in gb], fontsize=8)
    ax.set_xlabel(keys[0])
    ax.set_ylabel(keys[1])
    fig.colorbar(im, ax=ax, label=SUCCESS_LABEL.split(";")[0] + ")")
    return _png(fig, alt=f"success rate over {keys[0]} x {keys[1]}", ident=f"heat-{keys[0]}-{keys[1]}")


def _rerun(campaign: dict, row, keys) -> str:
    sw = campaign["sweep"]
    parts = ["dacdr", "run", shown(sw["experiment"])]
    for k, v in list(sw.get("set", {}).items()) + [(k, row[k]) for k in keys]:
        parts += ["--set", f"{k}={_toml_value(v)}"]
    parts += ["--seed", str(int(row["seed"]))]
    return shlex.join(parts)


def _toml_value(v) -> str:
    import json
    if isinstance(v, str):
        try:                                             # a table or a list written as JSON in the table
            v = json.loads(v)
        except ValueError:
            return json.dumps(v)
    if isinstance(v, (np.floating, float)):
        return repr(float(v))
    if is_integer(v):
        return str(int(v))
    import tomli_w
    return tomli_w.dumps({"x": v}).split("=", 1)[1].strip()


def _metric_section(done, key, keys, continuous, model) -> list[str]:
    """The figure of the success rate and every varying metric against ``key``, and its caption."""
    from dacdr.campaigns.plots import metric_figure, varying_metrics
    metrics = varying_metrics(done)
    alt = f"against {key}: success rate" + "".join(f", {m.column}" for m in metrics)
    fig = metric_figure(done, key, keys=keys, continuous=continuous, model=model)
    return [_png(fig, alt=alt, ident=f"metrics-{key}", wide=True), _caption(metrics, model)]


def _seeds_section(frame, done, model) -> list[str]:
    """A campaign of one point: the success rate over its runs and each metric's distribution."""
    from dacdr.campaigns.plots import distribution_figure, varying_metrics
    parts = [f"<h2>Over the seeds ({len(done)} finished runs)</h2><table><tr>{_head(model)}</tr>",
             f"<tr>{_row_cells(frame)}</tr></table>"]
    metrics = varying_metrics(done)
    fig = distribution_figure(done, model)
    if fig is not None:
        alt = "over the seeds: " + ", ".join(m.column for m in metrics)
        parts += [_png(fig, alt=alt, ident="distributions", wide=True), _caption(metrics, model, against=False)]
    return parts


def write_campaign_report(root, out) -> Path:
    """Write the report of the campaign directory ``root`` to ``out`` (an .html file)."""
    from dacdr.campaigns.results import load_campaign
    root, out = Path(root), Path(out)
    if out.is_dir():
        raise RunError(f"--out {shown(out)} is a directory; give the report's file name, such as "
                       f"{shown(out / 'report.html')}")
    campaign = tomllib.loads((root / "campaign.toml").read_text())
    frame = load_campaign(root)
    sw = campaign["sweep"]
    continuous = sw["sampler"] != "grid"
    keys = sorted(sw["grid"] if not continuous else sw["ranges"])
    model = campaign_models(campaign)
    counts = frame["status"].fillna("pending").value_counts().to_dict()
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>dacdr campaign report</title><style>",
             "body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:3px 8px;font-size:13px}"
             "img{max-width:49%}img.wide{max-width:100%}h2{border-bottom:1px solid #ccc}code{font-size:12px}"
             ".note{font-size:13px;color:#555}",
             "</style></head><body>", "<h1>dacdr campaign report</h1>",
             f"<p>{html.escape(shown(root))}: {len(frame)} runs of <code>{html.escape(shown(sw['experiment']))}</code>, "
             f"sampler {html.escape(sw['sampler'])}{'' if keys else ' (no swept key: one point)'}, "
             f"master seed {sw['seed']}, seeds {html.escape(str(sw['seeds']))}; "
             + ", ".join(f"{html.escape(str(k))}: {v}" for k, v in sorted(counts.items())) + "</p>"]
    if sw.get("set"):
        parts.append("<p>for every run: " + ", ".join(f"<code>{html.escape(k)} = {html.escape(_toml_value(v))}</code>"
                                                     for k, v in sw["set"].items()) + "</p>")
    done = finished(frame)
    ran = frame[frame["status"].notna()]
    for key in keys:                  # a row for every value, its failed runs counted (a value where all failed too)
        grouped = groups(ran, key, continuous) if len(ran) else []
        parts.append(f"<h2>{html.escape(key)}</h2><table><tr><th>{html.escape(key)}</th>{_head(model)}</tr>")
        for label, g in grouped:
            parts.append(f"<tr><td>{html.escape(label)}</td>{_row_cells(g)}</tr>")
        parts.append("</table>")
        if len(groups(done, key, continuous) if len(done) else []) >= 2:
            parts += _metric_section(done, key, keys, continuous, model)
    if len(keys) >= 2 and len(done):
        parts.append(f"<h2>{html.escape(keys[0])} x {html.escape(keys[1])}</h2>")
        parts.append(_heat_figure(done, keys[:2], continuous))
    if frame["point"].nunique() == 1 and len(done):
        parts += _seeds_section(ran, done, model)
    bad = frame[frame["status"].isin(["failed", "timeout"])]
    parts.append(f"<h2>Failed runs ({len(bad)})</h2>")
    if not len(bad):
        parts.append("<p>None: every run finished (ok, or diverged: a result, counted above).</p>")
    else:
        parts.append("<table><tr><th>run</th><th>point</th><th>status</th><th>error</th><th>rerun</th></tr>")
        for _, row in bad.iterrows():
            parts.append(f"<tr><td>{row['run_id']}</td><td>{int(row['point'])}</td><td>{row['status']}</td>"
                         f"<td>{html.escape(str(row['error']))}</td><td><code>{html.escape(_rerun(campaign, row, keys))}"
                         "</code></td></tr>")
        parts.append("</table>")
    parts.append("</body></html>")
    return write_text(out, "\n".join(parts), what="the report")
