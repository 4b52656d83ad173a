"""The run pipeline: run directory, log contents, bit-for-bit re-runs, packaging, layering."""

import json
import subprocess
import sys
import warnings

import numpy as np
import pytest

from dacdr.cli import main
from dacdr.runlog import load_run

FIELDS = ("x", "u", "xi", "theta", "d", "dhat", "alpha", "b")


def test_resolved_config_reproduces_the_run_bit_for_bit(tmp_path, paper_dir, capsys):
    first = tmp_path / "first"
    assert main(["run", "--no-figures", str(paper_dir / "case2.toml"), "--out", str(first), "--duration", "6",
                 "--plant", "linear"]) == 0
    resolved = first / "config.resolved.toml"
    text = resolved.read_text()
    assert "uniform" not in text and "seed = 1" in text and "duration = 6.0" in text and 'plant = "linear"' in text
    second = tmp_path / "second"
    assert main(["run", "--no-figures", str(resolved), "--out", str(second)]) == 0
    a, b = load_run(first), load_run(second)
    np.testing.assert_array_equal(a.t, b.t)
    for f in FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True), f
    assert (second / "config.resolved.toml").read_text().split("\n", 1)[1] == text.split("\n", 1)[1]
    sa, sb = a.summary, b.summary
    for key in ("final_error", "peak_control", "final_alpha", "final_b", "convergence_time"):
        assert sa[key] == sb[key]
    assert sa["interrupted"] is False and sa["diverged"] is None        # the keys a sampled plant's summary has
    # a different seed draws different states
    third = tmp_path / "third"
    assert main(["run", "--no-figures", str(paper_dir / "case2.toml"), "--out", str(third), "--duration", "1",
                 "--seed", "2", "--plant", "linear"]) == 0
    assert not np.array_equal(load_run(third).x[0], a.x[0])


@pytest.mark.parametrize("plant", ["mujoco", "linear-sampled"])
def test_sampled_runs_reproduce_bit_for_bit(tmp_path, paper_dir, plant):
    pytest.importorskip("mujoco")
    first, second = tmp_path / "a", tmp_path / "b"
    assert main(["run", "--no-figures", str(paper_dir / "case2.toml"), "--out", str(first), "--duration", "1",
                 "--plant", plant]) == 0
    assert main(["run", "--no-figures", str(first / "config.resolved.toml"), "--out", str(second)]) == 0
    a, b = load_run(first), load_run(second)
    assert a.summary["plant"] == b.summary["plant"] == plant
    for f in FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True), f


def test_main_job_defaults_to_mujoco(paper_dir):
    from dacdr.config import load_experiment
    assert load_experiment(paper_dir / "case2.toml").experiment.plant == "mujoco"


def test_run_directory_and_log_contents(paper_run):
    run = paper_run("case2")
    T = len(run.t)
    assert T == 4001 and run.t[1] - run.t[0] == pytest.approx(0.01)          # log_rate 100 Hz, 40 s
    assert run.x.shape == (T, 6, 6) and run.u.shape == (T, 6, 3)
    assert run.xi.shape == run.theta.shape == (T, 5, 6)
    assert run.d.shape == run.dhat.shape == (T, 5, 2)
    assert run.alpha.shape == run.b.shape == (T, 5)
    assert run.agents == [0, 1, 2, 3, 4, 5] and run.leaders == [0]
    np.testing.assert_array_equal(run.u[:, 0], 0.0)                         # the leader is unforced
    # the logged xi is the relative state of the logged x through the graph (1)
    L = np.array([[0, 0, 0, 0, 0, 0], [-1, 2, 0, 0, 0, -1], [0, 0, 1, 0, 0, -1], [0, -1, -1, 2, 0, 0],
                  [0, 0, 0, -1, 1, 0], [0, 0, 0, 0, -1, 1]], float)
    np.testing.assert_allclose(run.xi, np.einsum("ij,tjk->tik", L, run.x)[:, 1:], rtol=1e-12, atol=1e-9)
    for key in ("g", "lambda0", "rho_min", "P", "K", "Gamma", "L", "F", "checks"):
        assert key in run.design
    assert run.config["experiment"]["name"] == "paper-case2"
    s = run.summary
    for key in ("converged", "convergence_time", "final_error", "peak_control", "final_alpha", "final_b",
                "wall_time_s", "plant"):
        assert key in s
    assert s["plant"] == "linear"
    assert s["final_alpha"] == pytest.approx(run.alpha[-1].tolist())
    assert s["peak_control"] == pytest.approx(np.max(np.linalg.norm(run.u, axis=2)))


def test_figures_written_and_compare(tmp_path, paper_dir, capsys):
    a, b = tmp_path / "filtered", tmp_path / "nofilter"
    assert main(["run", str(paper_dir / "case2.toml"), "--out", str(a), "--duration", "3", "--plant", "linear"]) == 0
    assert main(["run", str(paper_dir / "case2_nofilter.toml"), "--out", str(b), "--duration", "3",
                 "--plant", "linear"]) == 0
    assert (a / "figures" / "error_norms.png").stat().st_size > 10_000
    assert (a / "figures" / "alpha_b.png").stat().st_size > 10_000
    capsys.readouterr()
    assert main(["plot", str(a), "--compare", str(b)]) == 0
    printed = capsys.readouterr().out.split()
    cmp = [p for p in printed if "alpha_b_vs_" in p]
    assert cmp and (a / "figures" / "alpha_b_vs_paper-case2-nofilter.png").stat().st_size > 10_000
    import matplotlib.image as mpimg
    img = mpimg.imread(a / "figures" / "error_norms.png")
    assert img.shape[0] > 300 and img.std() > 0.05                      # a real picture, not blank


def test_a_run_without_figures_has_everything_else_and_dacdr_plot_draws_them_later(tmp_path, paper_dir, capsys):
    """``dacdr run --no-figures`` writes the run directory without ``figures/`` (the same summary as
    a run with them), and ``dacdr plot`` draws them from it afterwards, byte for byte the PNGs a
    run with figures writes (matplotlib's Agg writes no date into a PNG)."""
    a, b = tmp_path / "bare", tmp_path / "with"
    args = ["run", str(paper_dir / "case2.toml"), "--duration", "1", "--plant", "linear"]
    assert main([*args, "--no-figures", "--out", str(a)]) == 0 and main([*args, "--out", str(b)]) == 0
    assert sorted(p.name for p in a.iterdir()) == ["config.resolved.toml", "run.mcap", "summary.json"]
    same = ("converged", "convergence_time", "final_error", "max_error", "peak_control", "final_alpha")
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    assert all(sa[k] == sb[k] for k in same)
    assert main(["plot", str(a)]) == 0
    for name in ("error_norms.png", "alpha_b.png"):
        assert (a / "figures" / name).read_bytes() == (b / "figures" / name).read_bytes(), name
    capsys.readouterr()


def test_design_json_cli(capsys, paper_dir):
    assert main(["design", str(paper_dir / "case1.toml"), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["g"] == [5.0, 10.0, 9.0, 17.0, 16.0]
    assert round(d["lambda0"], 4) == 1.7919
    assert d["checks"]["theorem1_bound"]["passed"] and d["checks"]["lmi"]["passed"]
    assert main(["design", str(paper_dir / "case1.toml")]) == 0
    assert "rho_min      31.2517" in capsys.readouterr().out
    # Theorem 1's bound printed where the protocol has its rho (the static coupling's), not beside others
    assert main(["design", str(paper_dir / "case2.toml")]) == 0
    assert "rho_min" not in capsys.readouterr().out


def test_installed_copy_finds_its_experiments(tmp_path, monkeypatch, capsys):
    from dacdr.assets import find_experiment, list_experiments
    monkeypatch.chdir(tmp_path)                       # no experiments/ folder here
    names = list_experiments()
    for n in ("paper/case1", "paper/case2", "paper/case2_nofilter", "paper/case1_noobserver",
              "paper/containment", "paper/baseline_lv"):
        assert n in names
    p = find_experiment("experiments/paper/case2.toml")
    assert p.is_file() and p.name == "case2.toml"
    assert main(["design", "paper/case2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["g"] == [5.0, 10.0, 9.0, 17.0, 16.0]


def test_import_dacdr_does_not_import_mujoco():
    code = ("import sys, dacdr, dacdr.reference, dacdr.runner, dacdr.cli, controllers; "
            "print(any(m == 'mujoco' or m.startswith('mujoco.') or m.startswith('dm_control') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_summary_norms_of_huge_finite_inputs_are_finite():
    """The last samples of a diverging run hold inputs whose squares overflow: the summary's
    norms are the finite numbers they are (3-4-5 at 1e200), numpy's own norms bit for bit elsewhere,
    inf where an entry is inf."""
    from dacdr.metrics import stacked_error, summarize
    rng = np.random.default_rng(3)
    T, agents = 6, [0, 1, 2]
    out = {"u": rng.normal(size=(T, 3, 3)), "xi": rng.normal(size=(T, 2, 6)), "alpha": np.ones((T, 2)),
           "b": np.ones((T, 2)), "x": rng.normal(size=(T, 3, 6))}
    plain = np.linalg.norm(out["u"], axis=2)
    out["u"][4, 1] = (3e200, 4e200, 0.0)
    out["xi"][5, 0, :2] = (6e200, 8e200)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s = summarize(np.arange(T) * 0.1, out, tolerance=1e-3, containment=False, agents=agents, leaders=[0])
        err = stacked_error(out["xi"])
    assert s["peak_control"] == pytest.approx(5e200, rel=1e-15) and s["peak_control_agent"] == 1
    assert s["final_error"] == pytest.approx(1e201, rel=1e-15)
    np.testing.assert_array_equal(err[:5], np.sqrt(np.sum(out["xi"][:5].reshape(5, -1) ** 2, axis=1)))
    keep = np.ones((T, 3), bool)
    keep[4, 1] = False
    out["u"][2, 2, 0] = np.inf
    keep[2, 2] = False
    s = summarize(np.arange(T) * 0.1, out, tolerance=1e-3, containment=False, agents=agents, leaders=[0])
    assert s["peak_control"] == np.inf
    from dacdr.metrics import _norms
    np.testing.assert_array_equal(_norms(out["u"])[keep], plain[keep])
