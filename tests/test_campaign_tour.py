"""The README's campaign, run as written, and the report's figures.

* The campaign of the README's tour (step 7), taken from README.md, run with its own commands:
  one point at least converges, the success rate moves with the swept key, and the report holds
  one embedded figure of every metric that varies against it.
* A campaign of seeds alone (no grid): one point, N runs of distinct seeds, the rows those of
  ``dacdr run``, and a report of each metric's distribution.
* :func:`dacdr.campaigns.plots.metric_figure` on a results table: one axes per varying quantity,
  units on the y labels, the swept key on the x labels, numeric or categorical as the key is.
* A campaign of a model of your own: its report and figures in that model's units.
"""

from __future__ import annotations

import base64
import html
import json
import re
import shlex
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dacdr.campaigns.execute import run_campaign
from dacdr.campaigns.results import load_campaign
from dacdr.campaigns.stats import wilson
from dacdr.cli import main

pytestmark = pytest.mark.xdist_group("campaign_tour")   # its module fixtures made once (on one pytest-xdist worker)

ROOT = Path(__file__).resolve().parents[1]

#: the metrics the report draws, with the unit each y label must carry
UNITS = {"convergence_time": "(s)", "final_error": "(m and m/s together)", "max_error": "(m and m/s together)",
         "peak_control": "(m/s^2)", "final_alpha_max": "(dimensionless)"}


def _varying(frame) -> list[str]:
    """The metric columns whose finite values differ between the finished runs."""
    done = frame[frame["status"].isin(["ok", "diverged"])]
    out = []
    for col in UNITS:
        v = pd.to_numeric(done[col], errors="coerce").to_numpy(dtype=float) if col in done else np.zeros(0)
        if np.unique(v[np.isfinite(v)]).size > 1:
            out.append(col)
    return out


def _readme_campaign() -> tuple[str, str, list[list[str]]]:
    """(the file name, the TOML text, the commands) of the README tour's campaign step."""
    text = (ROOT / "README.md").read_text()
    m = re.search(r"^\d+\. \*\*Campaign\.\*\*(.*?)(?=^\S)", text, re.S | re.M)
    assert m, "README.md's tour has no '**Campaign.**' step"
    step = m.group(1)
    fence = re.search(r"```toml\n(.*?)```", step, re.S)
    assert fence, "the campaign step shows no ```toml block"
    toml = "\n".join(line.removeprefix("   ") for line in fence.group(1).splitlines()) + "\n"
    prose = step.replace(fence.group(0), "")
    spans = [" ".join(s.split()) for s in re.findall(r"`([^`]+)`", prose)]
    name = next(s for s in spans if s.endswith(".toml"))
    commands = [shlex.split(s) for s in spans if s.startswith("dacdr ")]
    assert [c[1] for c in commands] == ["sweep", "report"], commands
    return name, toml, commands


@pytest.fixture(scope="module")
def readme_campaign(tmp_path_factory):
    """The README's campaign run as written, in a fresh folder: its file saved under the name the
    README gives, then each of its commands (``dacdr sweep ...``, ``dacdr report ...``)."""
    import os
    name, toml, commands = _readme_campaign()
    here = tmp_path_factory.mktemp("tour")
    (here / name).write_text(toml)
    cwd = os.getcwd()
    os.chdir(here)
    try:
        codes = [main(cmd[1:]) for cmd in commands]
    finally:
        os.chdir(cwd)
    root = here / commands[1][2]
    return toml, codes, root


def test_the_readmes_campaign_shows_something(readme_campaign):
    """Every run ok; at least one point converges in some seed and the success rate differs
    between points; the report's table gives each point's rate and Wilson interval, and it
    holds one embedded PNG against the swept key that names every metric that varies."""
    import tomllib
    toml, codes, root = readme_campaign
    assert codes == [0, 0]
    doc = tomllib.loads(toml)["sweep"]
    (key, values), = doc["grid"].items()
    frame = load_campaign(root)
    assert len(frame) == len(values) * doc["seeds"] and set(frame["status"]) == {"ok"}
    assert sorted(set(frame[key])) == sorted(values)
    rates = {}
    page = (root / "report.html").read_text()
    import dacdr
    assert str(Path(dacdr.__file__).resolve().parent.parent) not in page and "site-packages" not in page
    for v in values:
        g = frame[frame[key] == v]
        s, n = int(g["converged"].sum()), len(g)
        rates[v] = s / n
        lo, hi = wilson(s, n)
        assert (f"<tr><td>{v}</td><td>{n}</td><td>0</td><td>0</td><td>{n}</td><td>{s}</td><td>{s / n:.3f}</td>"
                f"<td>[{lo:.3f}, {hi:.3f}]</td>") in page
    assert max(rates.values()) > 0.0, rates
    assert min(rates.values()) < max(rates.values()), f"the success rate does not move with {key}: {rates}"
    varying = _varying(frame)
    assert {"convergence_time", "final_error", "peak_control"} <= set(varying), varying
    img = re.search(rf"<img alt='([^']*)' id='metrics-{re.escape(key)}'[^>]*src='data:image/png;base64,([^']+)'", page)
    assert img, f"no figure metrics-{key} in the report"
    alt = html.unescape(img.group(1))
    assert alt.startswith(f"against {key}: success rate")
    assert [c for c in UNITS if c in alt.split(", ")] == varying, alt
    assert base64.b64decode(img.group(2)).startswith(b"\x89PNG\r\n\x1a\n")


def test_a_campaign_of_seeds_alone(tmp_path, capsys):
    """``seeds = 4`` and no grid: one point, four runs of the seeds SeedSequence([0, 0, r]) (the
    rule of any point), distinct initial draws; a row's metrics are those of ``dacdr run`` with its
    seed; the report has the success rate over the runs and each varying metric's distribution."""
    path = tmp_path / "mc.toml"
    path.write_text('[sweep]\nexperiment = "paper/case2"\nseeds = 4\n[sweep.set]\n'
                    '"experiment.plant" = "linear-sampled"\n"experiment.duration" = 1.0\n')
    root, counts = run_campaign(path, tmp_path / "camp", workers=0, keep="summaries", progress=False)
    assert counts == {"ok": 4}
    frame = load_campaign(root)
    expected = [int(np.random.SeedSequence([0, 0, r]).generate_state(1, np.uint64)[0] >> np.uint64(1))
                for r in range(4)]
    assert list(frame["seed"]) == expected and frame["seed"].is_unique
    assert list(frame["point"]) == [0] * 4 and list(frame["replicate"]) == [0, 1, 2, 3]
    assert frame["max_error"].is_unique                     # each seed its own initial states
    row = frame.iloc[2]
    out = tmp_path / "one"
    assert main(["run", "paper/case2", "--set", "experiment.duration=1.0", "--set", 'experiment.plant="linear-sampled"',
                 "--seed", str(row["seed"]), "--out", str(out)]) == 0
    own = json.loads((out / "summary.json").read_text())
    for k in ("converged", "final_error", "max_error", "peak_control"):
        assert row[k] == own[k], k
    assert main(["report", str(root)]) == 0
    capsys.readouterr()
    page = (root / "report.html").read_text()
    s = int(frame["converged"].sum())
    lo, hi = wilson(s, 4)
    assert "(no swept key: one point)" in page
    assert f"<tr><td>4</td><td>0</td><td>0</td><td>4</td><td>{s}</td><td>{s / 4:.3f}</td><td>[{lo:.3f}, {hi:.3f}]</td>" \
        in page
    img = re.search(r"<img alt='([^']*)' id='distributions'[^>]*src='data:image/png;base64,([^']+)'", page)
    assert img and html.unescape(img.group(1)) == "over the seeds: " + ", ".join(_varying(frame))
    assert base64.b64decode(img.group(2)).startswith(b"\x89PNG")


def test_the_metric_figure_on_a_results_table(tmp_path):
    """A 2 x 2 campaign (plant x sigma, one seed, 1 s: no run converges, so there is no
    convergence time to draw): against sigma, one axes for the success rate and one per varying
    metric, each y label with its unit, each x label the key, the rates at the swept values and
    one series per plant; against the plant, categorical ticks named by the plants."""
    from dacdr.campaigns.plots import metric_figure
    path = tmp_path / "c.toml"
    path.write_text('[sweep]\nexperiment = "paper/case2"\nseeds = 1\n[sweep.set]\n"experiment.duration" = 1.0\n'
                    '[sweep.grid]\n"experiment.plant" = ["linear", "linear-sampled"]\n"protocol.sigma" = [0.0, 1.0]\n')
    root, counts = run_campaign(path, tmp_path / "camp", workers=0, keep="summaries", progress=False)
    assert counts == {"ok": 4}
    frame = load_campaign(root)
    varying = _varying(frame)
    assert "convergence_time" not in varying and {"final_error", "peak_control"} <= set(varying)
    keys = ["experiment.plant", "protocol.sigma"]

    fig = metric_figure(frame, "protocol.sigma", keys=keys)
    axes = fig.axes
    assert len(axes) == 1 + len(varying)
    assert axes[0].get_ylabel() == "success rate (converged; Wilson 95 %)"
    for ax, col in zip(axes[1:], varying):
        assert ax.get_ylabel().endswith(UNITS[col]), (col, ax.get_ylabel())
    assert all(ax.get_xlabel() == "protocol.sigma" for ax in axes)
    assert list(axes[0].get_xticks()) == [0.0, 1.0]               # numeric: at the values
    assert [t.get_text() for t in axes[0].get_legend().get_texts()] == ["linear", "linear-sampled"]
    final = axes[1 + varying.index("final_error")]
    medians = [ln for ln in final.get_lines() if ln.get_marker() == "o"]
    assert len(medians) == 2                                    # one line per plant
    for ln, plant in zip(medians, ("linear", "linear-sampled")):
        g = frame[frame["experiment.plant"] == plant].sort_values("protocol.sigma")
        np.testing.assert_allclose(ln.get_ydata(), g["final_error"].to_numpy())
    rate_lines = [ln for ln in axes[0].get_lines() if ln.get_marker() == "o"]
    assert all(np.all(ln.get_ydata() == 0.0) for ln in rate_lines)   # none converged in 1 s

    fig2 = metric_figure(frame, "experiment.plant", keys=keys)
    assert len(fig2.axes) == 1 + len(varying)
    for ax in fig2.axes:
        assert ax.get_xlabel() == "experiment.plant"
        assert [t.get_text() for t in ax.get_xticklabels()] == ["linear", "linear-sampled"]
        assert list(ax.get_xticks()) == [0, 1]
    # a key named without its table, as a user might: the swept keys, as the campaign file names them
    with pytest.raises(KeyError, match=r"the campaign's table has no column 'sigma'; its swept keys are "
                                       r"experiment.plant, protocol.sigma \("):
        metric_figure(frame, "sigma", keys=keys)
    import matplotlib.pyplot as plt
    plt.close(fig)
    plt.close(fig2)


def test_a_campaign_of_a_model_of_your_own_is_reported_in_its_units(tmp_path):
    """A campaign of a 1-D double integrator (``model = "matrices"``): the report's table heads,
    captions and figure labels say the units of x and of u, not Hill's m, m/s and m/s^2; the models
    are the one set for every run, else those swept (each unit then named with its model, as the
    report of runs names them), else the experiment's."""
    import tomllib

    from conftest import own_model_experiment
    from dacdr.campaigns.plots import metric_figure, varying_metrics
    from dacdr.campaigns.report import campaign_models
    from dacdr.campaigns.stats import finished
    from dacdr.tomlio import dumps_toml
    doc = own_model_experiment({"model": "matrices", "A": [[0.0, 1.0], [0.0, 0.0]], "B": [[0.0], [1.0]],
                                "E": [[0.0], [1.0]]}, disturbance={"S": [[[0.0]]] * 5})
    (tmp_path / "own.toml").write_text(dumps_toml(doc))
    path = tmp_path / "c.toml"
    path.write_text(f'[sweep]\nexperiment = "{tmp_path / "own.toml"}"\nseeds = 1\n[sweep.set]\n'
                    '"experiment.duration" = 0.3\n"experiment.plant" = "linear-sampled"\n'
                    '[sweep.grid]\n"protocol.sigma" = [0.0, 1.0]\n')
    root, counts = run_campaign(path, tmp_path / "camp", workers=0, keep="summaries", progress=False)
    assert counts == {"ok": 2}
    campaign = tomllib.loads((root / "campaign.toml").read_text())
    assert campaign_models(campaign) == ("matrices",)
    from dacdr.campaigns.report import write_campaign_report
    page = re.sub(r"src='data:image/png;base64,[^']+'", "", write_campaign_report(root, root / "r.html").read_text())
    page = html.unescape(page)
    assert "<th>median final error (units of x)</th><th>median peak control (units of u)</th>" in page
    assert "every entry of x together (units of x)" in page and "m/s" not in page, page
    frame = load_campaign(root)
    fig = metric_figure(finished(frame), "protocol.sigma", keys=["protocol.sigma"], model="matrices")
    labels = [ax.get_ylabel() for ax in fig.axes[1:]]
    assert len(labels) == len(varying_metrics(finished(frame))) and labels, labels
    for label, m in zip(labels, varying_metrics(finished(frame))):
        assert label.endswith({"s": "(s)", "error": "(units of x)", "u": "(units of u)",
                               "dimensionless": "(dimensionless)"}[m.unit]), label
    import matplotlib.pyplot as plt
    plt.close(fig)
    # the model of every run, set, swept or the experiment's
    base = {"experiment": {"dynamics": {"model": "hill"}}}
    assert campaign_models({**base, "sweep": {"set": {"dynamics.model": "matrices"}}}) == ("matrices",)
    both = campaign_models({**base, "sweep": {"grid": {"dynamics.model": ["matrices", "hill"]}}})
    assert both == ("hill", "matrices")
    assert campaign_models({**base, "sweep": {"grid": {"protocol.c": [1.0]}}}) == ("hill",)
    # several models: each unit named with its model, in the table heads, the labels and the captions
    from dacdr.campaigns.plots import METRICS, error_note
    from dacdr.campaigns.report import _head
    from dacdr.models import metric_units
    from dacdr.report import _units
    assert "<th>median final error (m and m/s together in hill; units of x in matrices)</th>" in _head(both)
    assert "<th>median peak control (m/s^2 in hill; units of u in matrices)</th>" in _head(both)
    peak = next(m for m in METRICS if m.column == "peak_control")
    assert peak.label(None, both) == "peak control ||u|| (m/s^2 in hill; units of u in matrices)", peak.label(None, both)
    assert "every entry of x together (m and m/s together in hill; units of x in matrices)" in error_note(both)
    runs = [type("Run", (), {"config": {"dynamics": {"model": m}}})() for m in ("matrices", "hill")]
    said = _units(runs)                                                   # the report of runs says the same
    assert (said["error"], said["u"]) == ("m and m/s together in hill; units of x in matrices",
                                          "m/s^2 in hill; units of u in matrices"), said
    # in a caption's words: Hill's positions and velocities and its acceleration where every run is of it
    assert "positions (m) and velocities (m/s) together" in error_note("hill")
    assert (metric_units("hill")["u_words"], metric_units(both)["u_words"]) == ("m/s^2, an acceleration", said["u"])
