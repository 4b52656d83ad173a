"""The figure and table of the orbit study (docs/orbit.md) from its three campaign directories.

    dacdr sweep experiments/orbit/reference_hill.toml --keep summaries
    dacdr sweep experiments/orbit/scale_eccentricity.toml --keep summaries
    dacdr sweep experiments/orbit/observer_absorbs.toml --keep summaries
    python experiments/orbit/figure.py [--campaigns campaigns] [--out docs/orbit_study.png]

Panel (a): case 2's steady error (the consensus error at 40 s) on the exact orbit against the
formation's distance from the chief, one line per eccentricity (median of the seeds, the band
their range), beside the same runs on the linear Hill terms.  Panel (b): without the paper's
disturbances, the same with the disturbance observer on and off.  Prints the medians as a
Markdown table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import dacdr


def distance(v) -> float:
    """The formation's distance from the chief (m) of an ``initial.offset`` value."""
    v = json.loads(v) if isinstance(v, str) else v
    return float(np.linalg.norm(np.asarray(v, float)[:3]))


def table(frame, by):
    frame = frame[frame["status"].isin(["ok", "diverged"])].copy()
    frame["L"] = frame["initial.offset"].map(distance)
    return frame.groupby(["L", *by])["final_error"].agg(["median", "min", "max", "count"]).reset_index()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaigns", default="campaigns", help="the folder holding the three campaign directories")
    ap.add_argument("--out", default="docs/orbit_study.png")
    args = ap.parse_args()
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = Path(args.campaigns)
    hill = table(dacdr.load_campaign(root / "reference_hill"), [])
    exact = table(dacdr.load_campaign(root / "scale_eccentricity"), ["orbit.eccentricity"])
    bare = table(dacdr.load_campaign(root / "observer_absorbs"), ["orbit.eccentricity", "protocol.observer"])
    floor = 10.0                                       # where offset 0 (case 2 itself, within 10 m) is drawn
    x = lambda L: np.where(np.asarray(L) == 0.0, floor, L)  # noqa: E731

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2), sharey=False)
    a.fill_between(x(hill["L"]), hill["min"], hill["max"], color="0.8", label="hill (linear terms), range")
    a.plot(x(hill["L"]), hill["median"], "k--", label="hill, median")
    for e, g in exact.groupby("orbit.eccentricity"):
        line, = a.plot(x(g["L"]), g["median"], "o-", label=f"two-body, e = {e:g}")
        a.fill_between(x(g["L"]), g["min"], g["max"], color=line.get_color(), alpha=0.15)
    for e, g in bare.groupby("orbit.eccentricity"):
        for obs, h in g.groupby("protocol.observer"):
            b.plot(x(h["L"]), h["median"], "o-" if obs else "s:", color=f"C{int(round(e * 10))}",
                   label=f"e = {e:g}, observer {'on' if obs else 'off'}")
    for ax, title in ((a, "(a) case 2 on the exact orbit"), (b, "(b) no disturbance: the orbit's part only")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("formation's distance from the chief (m; 10 = case 2 itself)")
        ax.set_ylabel("consensus error at 40 s (m)")
        ax.axhline(1e-3, color="r", lw=0.8)
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}\n")
    print("| distance (m) | hill | " + " | ".join(f"e = {e:g}" for e in sorted(exact["orbit.eccentricity"].unique())) + " |")
    print("|---" * (2 + exact["orbit.eccentricity"].nunique()) + "|")
    for L, g in exact.groupby("L"):
        h = hill[hill["L"] == L]["median"]
        print(f"| {L:.0f} | {h.iloc[0]:.3g} | " + " | ".join(f"{v:.3g}" for v in g.sort_values("orbit.eccentricity")["median"]) + " |")
    print("\nno disturbance, observer on / off:")
    for (L, e), g in bare.groupby(["L", "orbit.eccentricity"]):
        on = g[g["protocol.observer"] == True]["median"]    # noqa: E712
        off = g[g["protocol.observer"] == False]["median"]  # noqa: E712
        print(f"| {L:.0f} | {e:g} | {on.iloc[0]:.3g} | {off.iloc[0]:.3g} | {off.iloc[0] / on.iloc[0]:.3g}x |")


if __name__ == "__main__":
    main()
