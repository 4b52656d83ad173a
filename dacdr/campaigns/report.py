"""``dacdr report DIR`` of a campaign: success rates, distributions, a heat map, the failures.

For each swept key, the runs are grouped by its value (values of a random, lhs or sobol sampler
in five quantile bins): the success rate (converged) with its Wilson 95 % score interval (the
normal approximation breaks at 0 % and 100 %), and the distributions of convergence time, peak
control and final alpha (the largest over followers).  For the first two keys, a heat map of the
success rate.  The failed and timed-out runs are listed with the command that reruns each.  One
self-contained HTML file (figures inlined), written under a hidden name and renamed.
"""

from __future__ import annotations

import base64
import html
import io
import math
import shlex
import tomllib
from pathlib import Path

import numpy as np

from dacdr.errors import RunError
from dacdr.files import write_text

__all__ = ["write_campaign_report", "wilson", "groups"]

Z95 = 1.959963984540054


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a success rate (lo, hi)."""
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    d = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, centre - half), min(1.0, centre + half)


def groups(frame, key: str, continuous: bool):
    """(label, rows) per value of ``key`` (or per quantile bin of it)."""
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


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return f"<img src='data:image/png;base64,{base64.b64encode(buf.getvalue()).decode()}'>"


def _rate_figure(key, rows):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.6, 3.4), constrained_layout=True)
    x = np.arange(len(rows))
    rate = [r[2] for r in rows]
    lo = [max(0.0, r[2] - r[3]) for r in rows]           # the interval's ends about the rate (rounding: >= 0)
    hi = [max(0.0, r[4] - r[2]) for r in rows]
    ax.errorbar(x, rate, yerr=[lo, hi], fmt="o", capsize=4)
    ax.set_xticks(x, [r[0] for r in rows], rotation=30, ha="right", fontsize=8)
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel(key)
    ax.set_ylabel("converged (Wilson 95 %)")
    ax.grid(True, alpha=0.3)
    return _png(fig)


def _box_figure(key, grouped, column, label):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    data = [g[column].dropna().astype(float).to_numpy() if column in g else np.zeros(0) for _, g in grouped]
    if not any(len(d) for d in data):
        return ""
    fig, ax = plt.subplots(figsize=(5.6, 3.4), constrained_layout=True)
    ax.boxplot([d if len(d) else [np.nan] for d in data], showfliers=True)
    for i, d in enumerate(data, start=1):
        ax.plot(np.full(len(d), i) + np.random.default_rng(i).uniform(-0.12, 0.12, len(d)), d, ".", alpha=0.5, ms=3)
    ax.set_xticks(np.arange(1, len(grouped) + 1), [g[0] for g in grouped], rotation=30, ha="right", fontsize=8)
    ax.set_xlabel(key)
    ax.set_ylabel(label)
    ax.grid(True, alpha=0.3)
    return _png(fig)


def _heat_figure(frame, keys, continuous):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ga = groups(frame, keys[0], continuous)
    gb = groups(frame, keys[1], continuous)
    rate = np.full((len(gb), len(ga)), np.nan)
    for i, (_, sa) in enumerate(ga):
        for j, (_, sb) in enumerate(gb):
            both = sa.index.intersection(sb.index)
            sel = frame.loc[both]
            done = sel[sel["status"].isin(["ok", "diverged"])]
            if len(done):
                rate[j, i] = float(done["converged"].astype(bool).mean())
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
    fig.colorbar(im, ax=ax, label="converged")
    return _png(fig)


def _rerun(campaign: dict, row, keys) -> str:
    sw = campaign["sweep"]
    parts = ["dacdr", "run", sw["experiment"]]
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
    if isinstance(v, (np.integer, int)) and not isinstance(v, bool):
        return str(int(v))
    import tomli_w
    return tomli_w.dumps({"x": v}).split("=", 1)[1].strip()


def write_campaign_report(root, out) -> Path:
    """Write the report of the campaign directory ``root`` to ``out`` (an .html file)."""
    from dacdr.campaigns.results import load_campaign
    root, out = Path(root), Path(out)
    if out.is_dir():
        raise RunError(f"--out {out} is a directory; give the report's file name, such as {out / 'report.html'}")
    campaign = tomllib.loads((root / "campaign.toml").read_text())
    frame = load_campaign(root)
    sw = campaign["sweep"]
    continuous = sw["sampler"] != "grid"
    keys = sorted(sw["grid"] if not continuous else sw["ranges"])
    counts = frame["status"].fillna("pending").value_counts().to_dict()
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>dacdr campaign report</title><style>",
             "body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:3px 8px;font-size:13px}"
             "img{max-width:49%}h2{border-bottom:1px solid #ccc}code{font-size:12px}",
             "</style></head><body>", "<h1>dacdr campaign report</h1>",
             f"<p>{html.escape(str(root))}: {len(frame)} runs of <code>{html.escape(sw['experiment'])}</code>, "
             f"sampler {html.escape(sw['sampler'])}, master seed {sw['seed']}, seeds {html.escape(str(sw['seeds']))}; "
             + ", ".join(f"{html.escape(str(k))}: {v}" for k, v in sorted(counts.items())) + "</p>"]
    if sw.get("set"):
        parts.append("<p>for every run: " + ", ".join(f"<code>{html.escape(k)} = {html.escape(_toml_value(v))}</code>"
                                                     for k, v in sw["set"].items()) + "</p>")
    done = frame[frame["status"].isin(["ok", "diverged"])]
    for key in keys:
        grouped = groups(done, key, continuous) if len(done) else []
        rows = []
        for label, g in grouped:
            n = len(g)
            s = int(g["converged"].astype(bool).sum()) if n else 0
            lo, hi = wilson(s, n)
            rows.append((label, n, s / n if n else float("nan"), lo, hi, s))
        parts.append(f"<h2>{html.escape(key)}</h2><table><tr><th>{html.escape(key)}</th><th>runs</th><th>converged</th>"
                     "<th>rate</th><th>Wilson 95 %</th><th>median convergence time (s)</th></tr>")
        for (label, g), (_, n, rate, lo, hi, s) in zip(grouped, rows):
            ct = g["convergence_time"].dropna()
            parts.append(f"<tr><td>{html.escape(label)}</td><td>{n}</td><td>{s}</td><td>{rate:.3f}</td>"
                         f"<td>[{lo:.3f}, {hi:.3f}]</td><td>{'-' if ct.empty else f'{ct.median():.3f}'}</td></tr>")
        parts.append("</table>")
        if rows:
            parts.append(_rate_figure(key, rows))
            for col, label in (("convergence_time", "convergence time (s)"), ("peak_control", "peak ||u|| (m/s^2)"),
                               ("final_alpha_max", "final alpha (largest)")):
                parts.append(_box_figure(key, grouped, col, label))
    if len(keys) >= 2 and len(done):
        parts.append(f"<h2>{html.escape(keys[0])} x {html.escape(keys[1])}</h2>")
        parts.append(_heat_figure(done, keys[:2], continuous))
    bad = frame[frame["status"].isin(["failed", "timeout"])]
    parts.append(f"<h2>Failed runs ({len(bad)})</h2>")
    if len(bad):
        parts.append("<table><tr><th>run</th><th>point</th><th>status</th><th>error</th><th>rerun</th></tr>")
        for _, row in bad.iterrows():
            parts.append(f"<tr><td>{row['run_id']}</td><td>{int(row['point'])}</td><td>{row['status']}</td>"
                         f"<td>{html.escape(str(row['error']))}</td><td><code>{html.escape(_rerun(campaign, row, keys))}"
                         "</code></td></tr>")
        parts.append("</table>")
    parts.append("</body></html>")
    return write_text(out, "\n".join(parts), what="the report")
