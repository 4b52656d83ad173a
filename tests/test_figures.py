"""Figures fit for a paper: PDF and SVG as well as PNG, parsed back; units on every axis, every
kind of curve in a legend, titles naming the plant and what was set, checked on the matplotlib
objects; the paper's Fig. 2 as its three captioned panels."""

import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from dacdr import figures
from dacdr.cli import main
from dacdr.runlog import load_run

pytestmark = pytest.mark.xdist_group("figures")   # its module fixtures made once (on one pytest-xdist worker)

UNIT = re.compile(r"\(([^()]|\([^()]*\))+\)\s*$")      # ends with "(unit)"


@pytest.fixture(scope="module")
def nofilter(tmp_path_factory, paper_dir):
    """Case 2 without its filter on linear-sampled, 2 s, with k set over the file."""
    out = tmp_path_factory.mktemp("figs") / "nofilter"
    assert main(["run", str(paper_dir / "case2_nofilter.toml"), "--out", str(out), "--duration", "2",
                 "--set", 'experiment.plant="linear-sampled"', "--set", "protocol.k=2.0"]) == 0
    return out


def _axes(fig):
    return [ax for ax in fig.axes if ax.get_visible()]


def _legend_texts(ax):
    return [t.get_text() for leg in [*(c for c in ax.get_children() if type(c).__name__ == "Legend")]
            for t in leg.get_texts()]


def test_plot_writes_png_pdf_and_svg_that_parse_back(tmp_path, mujoco_run, capsys):
    from PIL import Image
    from pypdf import PdfReader
    out = tmp_path / "figs"
    assert main(["plot", str(mujoco_run), "--out", str(out), "--format", "png,pdf,svg", "--dpi", "150"]) == 0
    printed = capsys.readouterr().out.split()
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(f"{s}.{f}" for s in ("error_norms", "alpha_b") for f in ("png", "pdf", "svg"))
    assert len(printed) == 6
    for stem in ("error_norms", "alpha_b"):
        png = Image.open(out / f"{stem}.png")
        png.verify()
        assert Image.open(out / f"{stem}.png").info["dpi"] == pytest.approx((150, 150), abs=0.5)
        pdf = PdfReader(out / f"{stem}.pdf")
        assert len(pdf.pages) == 1
        text = pdf.pages[0].extract_text()
        assert "t (s)" in text and "paper-case2 on mujoco" in text, text[:400]
        root = ET.parse(out / f"{stem}.svg").getroot()
        assert root.tag == "{http://www.w3.org/2000/svg}svg"
        svg_text = " ".join(t for t in root.itertext())
        assert "t (s)" in svg_text                                  # text kept as text
    # the PNG's pixel width follows the dpi: 150 dpi gives twice 75 dpi's (the same figure, tight box)
    out2 = tmp_path / "figs75"
    assert main(["plot", str(mujoco_run), "--out", str(out2), "--dpi", "75"]) == 0
    w150, w75 = Image.open(out / "error_norms.png").size[0], Image.open(out2 / "error_norms.png").size[0]
    assert w150 == pytest.approx(2 * w75, rel=0.02)


def test_every_axis_has_a_unit_and_every_curve_kind_a_legend(mujoco_run, nofilter, paper_dir, tmp_path):
    run, other = load_run(mujoco_run), load_run(nofilter)
    figs = {"errors": figures.errors_figure(run), "adaptive": figures.adaptive_figure(run),
            "compare": figures.adaptive_figure(run, compare=other, compare_label="no filter"),
            "fig2": figures.fig2_figure(run, run, other)}
    for name, fig in figs.items():
        for ax in _axes(fig):
            for label in (ax.get_xlabel(), ax.get_ylabel()):
                assert UNIT.search(label), (name, label)
    errors = _legend_texts(figs["errors"].axes[0])
    ct = run.summary["convergence_time"]
    assert [f"$\\|\\xi_{{{i}}}\\|$" for i in run.followers] + ["$\\|\\xi\\|$, every follower stacked", "tolerance 0.001"] \
        + ([f"converged, t = {ct:g} s"] if ct is not None else []) == errors
    # the stacked line is what the run's convergence is judged on: ||xi|| of every follower stacked
    from dacdr.metrics import stacked_error
    stacked = next(ln for ln in figs["errors"].axes[0].get_lines() if ln.get_label().endswith("stacked"))
    np.testing.assert_allclose(stacked.get_ydata(), np.maximum(stacked_error(run.xi), 1e-16), rtol=1e-15)
    np.testing.assert_allclose(stacked.get_ydata()[-1], run.summary["final_error"], rtol=1e-12)
    run.summary = {**run.summary, "convergence_time": 1.5}       # and where it converged, when: a dashed line
    fig = figures.errors_figure(run)
    assert _legend_texts(fig.axes[0])[-1] == "converged, t = 1.5 s"
    assert any(ln.get_linestyle() == "--" and list(ln.get_xdata()) == [1.5, 1.5] for ln in fig.axes[0].get_lines())
    figures._plt().close(fig)
    kinds = " ".join(_legend_texts(figs["compare"].axes[0]))
    assert "(thick)" in kinds and "(thin)" in kinds and "no filter (dashed)" in kinds
    assert all(f"follower {i}" in kinds for i in run.followers)
    # the curves drawn are the kinds the legend names: thick alpha, thin b, dashed alpha of the other
    lines = [ln for ln in figs["compare"].axes[0].get_lines() if len(ln.get_xdata())]
    styles = {(ln.get_linewidth(), ln.get_linestyle()) for ln in lines}
    assert styles == {(2.2, "-"), (0.8, "-"), (1.3, "--")}
    np.testing.assert_array_equal(lines[2].get_ydata(), other.alpha[:, 0])
    for fig in figs.values():
        figures._plt().close(fig)


def test_a_containment_runs_error_figure_draws_the_containment_error(paper_run):
    """Of a run of several leaders, the error figure draws what its convergence is judged on, the
    stacked containment error ||x_F - (W (x) I) x_L|| (W of its graph, Lemma 5), beside each
    follower's ||xi_i||: it ends at the summary's final error and is first below the tolerance
    from the convergence time on."""
    run = paper_run("containment")
    fig = figures.errors_figure(run)
    line = next(ln for ln in fig.axes[0].get_lines() if "containment error" in ln.get_label())
    y, t = np.asarray(line.get_ydata()), run.t
    np.testing.assert_allclose(y[-1], run.summary["final_error"], rtol=1e-12)
    ct, tol = run.summary["convergence_time"], run.config["experiment"]["tolerance"]
    assert ct is not None and np.all(y[t >= ct] < tol) and y[t < ct][-1] >= tol
    assert f"converged, t = {ct:g} s" in _legend_texts(fig.axes[0])
    assert fig.axes[0].get_ylabel().startswith(r"$\|\xi_i\|$, the containment error (")     # the axis names both
    figures._plt().close(fig)
    fig = figures.errors_figure(paper_run("case2"))                  # one leader: the axis is ||xi_i|| alone
    assert fig.axes[0].get_ylabel().startswith(r"$\|\xi_i\|$ (")
    figures._plt().close(fig)


def test_two_runs_of_one_experiment_are_told_apart_in_the_comparison(mujoco_run, nofilter, tmp_path, monkeypatch):
    """The dashed run of a comparison is named by its experiment; where both runs are of the same
    one (the same file on two plants), by its plant and what was set, as the titles name it; where
    that reads the same too (one file run twice), by its folder, in the figure's name as well."""
    run, other = load_run(mujoco_run), load_run(nofilter)
    labels = []
    real = figures.adaptive_figure

    def recorded(*a, compare_label="no filter", **kw):
        fig = real(*a, compare_label=compare_label, **kw)
        labels.append([t for t in _legend_texts(fig.axes[0]) if "(dashed)" in t])
        return fig
    monkeypatch.setattr(figures, "adaptive_figure", recorded)
    import shutil
    again = load_run(shutil.copytree(mujoco_run, tmp_path / "again"))       # the same file, run into another folder
    paths = figures.plot_compare(run, again, tmp_path)
    figures.plot_compare(run, other, tmp_path)
    assert labels == [["$\\alpha_i$, paper-case2 on mujoco; set: experiment.duration = 2 (again) (dashed)"],
                      ["$\\alpha_i$, paper-case2-nofilter (dashed)"]], labels
    assert [p.name for p in paths] == ["error_norms_vs_again.png", "alpha_b_vs_again.png"]
    assert figures.described([run, again, other]) == [
        f"paper-case2 on mujoco; set: experiment.duration = 2 ({mujoco_run.name})",
        "paper-case2 on mujoco; set: experiment.duration = 2 (again)", figures.describe(other)]


def test_titles_name_the_plant_and_what_was_set(mujoco_run, nofilter):
    run, other = load_run(mujoco_run), load_run(nofilter)
    assert figures.describe(run) == "paper-case2 on mujoco; set: experiment.duration = 2"
    assert figures.describe(other) == ("paper-case2-nofilter on linear-sampled; set: protocol.k = 2, "
                                       "experiment.duration = 2")
    fig = figures.errors_figure(other)
    title = fig.axes[0].get_title(loc="left").replace("\n", " ")
    assert title.startswith("paper-case2-nofilter on linear-sampled; set: protocol.k = 2") and "error norms" in title
    figures._plt().close(fig)


def test_fig2_is_the_papers_three_captioned_panels(tmp_path, mujoco_run, nofilter, capsys):
    from pypdf import PdfReader
    assert main(["fig2", str(mujoco_run), str(mujoco_run), str(nofilter), "--out", str(tmp_path), "--format",
                 "pdf"]) == 0
    text = PdfReader(tmp_path / "fig2.pdf").pages[0].extract_text()
    for caption in ("(a) Case 1", "(b) Case 2", "(c) Case 2"):
        assert caption in text
    fig = figures.fig2_figure(load_run(mujoco_run), load_run(mujoco_run), load_run(nofilter))
    axes = _axes(fig)
    assert len(axes) == 3 and [ax.get_yscale() for ax in axes] == ["log", "log", "linear"]
    figures._plt().close(fig)


@pytest.mark.parametrize("args, match", [
    (["--format", "png,gif"], r"--format should be one or more of png, pdf, svg \(comma-separated\): got gif"),
    (["--dpi", "5"], r"--dpi should be a number of dots per inch in \[10, 2400\]: got 5.0"),
])
def test_bad_figure_options_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, mujoco_run, args, match):
    out = tmp_path / "figs"
    assert main(["plot", str(mujoco_run), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(match, err[0]), err
    assert not out.exists()


def _covered(fig, panel: int = 0) -> list[int]:
    """For each legend of the figure's axes ``panel``, how many points of its curves (not the
    tolerance's or a time's straight line) it covers (drawn); -1 for a legend that overlaps another."""
    from matplotlib.legend import Legend
    fig.canvas.draw()
    ax = fig.axes[panel]
    pts = np.concatenate([ax.transData.transform(np.column_stack(ln.get_data())) for ln in ax.get_lines()
                          if len(ln.get_xdata()) > 2])
    boxes = [a.get_window_extent() for a in ax.get_children() if isinstance(a, Legend)]
    return [-1 if any(b.overlaps(o) for o in boxes if o is not b) else
            int(np.sum((pts[:, 0] >= b.x0) & (pts[:, 0] <= b.x1) & (pts[:, 1] >= b.y0) & (pts[:, 1] <= b.y1)))
            for b in boxes]


def test_the_gains_legends_cover_no_curve(mujoco_run, nofilter, paper_run):
    """The adaptive gains' figure, alone and with a run compared (dashed), and case 2's whole 40 s:
    its two legends (line kinds, followers) cover no point of any curve nor each other (they
    covered alpha_i's first seconds, where the gains start highest, and a compared run's dashed
    lines); in the paper's Fig. 2 the narrow panel (c) has the line kinds' legend alone (the
    followers' colours are those panels (a) and (b) name), covering no curve either."""
    import matplotlib.pyplot as plt
    run, other = load_run(mujoco_run), load_run(nofilter)
    case2, nof = paper_run("case2", "mujoco"), paper_run("case2_nofilter", "mujoco")
    for fig, panel, legends in ((figures.adaptive_figure(run), 0, 2),
                                (figures.adaptive_figure(run, compare=other), 0, 2),
                                (figures.adaptive_figure(case2, compare=nof), 0, 2),
                                (figures.fig2_figure(paper_run("case1", "mujoco"), case2, nof), 2, 1)):
        try:
            assert _covered(fig, panel) == [0] * legends
        finally:
            plt.close(fig)


@pytest.mark.parametrize("case", ["case1", "case2", "containment", "case1_noobserver"])
def test_the_error_figures_legend_covers_no_curve(paper_run, case):
    """The error figure of each of the paper's runs on mujoco: its legend covers no point of any
    curve; without the observer, whose errors stay high, the upper right it took covered 4887."""
    import matplotlib.pyplot as plt
    fig = figures.errors_figure(paper_run(case, "mujoco"))
    try:
        assert _covered(fig) == [0]
    finally:
        plt.close(fig)


def test_compare_draws_both_runs_errors_as_each_is_judged(tmp_path, paper_run):
    """``plot --compare``'s figure of the errors: each run's stacked error as its summary judges
    convergence (case 2 and its no-filter run, 40 s on mujoco), solid and dashed, their final
    values those of summary.json, each convergence time marked, the legend over no curve; runs
    whose errors are of two kinds (a containment beside a tracking error) are refused in one line
    that says why, as no figure compares them."""
    import matplotlib.pyplot as plt
    from dacdr.errors import RunError
    run, other = paper_run("case2", "mujoco"), paper_run("case2_nofilter", "mujoco")
    fig = figures.errors_compare_figure(run, other, names=("a", "b"))
    try:
        ax = fig.axes[0]
        curves = [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 2]
        assert [ln.get_linestyle() for ln in curves] == ["-", "--"]
        for ln, r in zip(curves, (run, other)):
            assert ln.get_ydata()[-1] == pytest.approx(r.summary["final_error"], rel=1e-12)
        marks = sorted(ln.get_xdata()[0] for ln in ax.get_lines() if len(ln.get_xdata()) == 2 and ln.get_xdata()[0] ==
                       ln.get_xdata()[1])
        assert marks == sorted([run.summary["convergence_time"], other.summary["convergence_time"]])
        from matplotlib.legend import Legend
        fig.canvas.draw()
        box = [a for a in ax.get_children() if isinstance(a, Legend)][0].get_window_extent()
        pts = np.concatenate([ax.transData.transform(np.column_stack(ln.get_data())) for ln in curves])
        assert not np.any((pts[:, 0] >= box.x0) & (pts[:, 0] <= box.x1) & (pts[:, 1] >= box.y0) & (pts[:, 1] <= box.y1))
    finally:
        plt.close(fig)
    names = [p.name for p in figures.plot_compare(run, other, tmp_path)]
    assert names == ["error_norms_vs_paper-case2-nofilter.png", "alpha_b_vs_paper-case2-nofilter.png"]
    with pytest.raises(RunError, match=r"^no figure compares these runs: the errors are of two kinds \(tracking against "
                                       r"containment\); the gains figure needs runs of the same followers: 5 against 6$"):
        figures.plot_compare(run, paper_run("containment", "mujoco"), tmp_path)
