"""Plants are one registry: a plant of your own is one module and one registration."""

import sys
import textwrap

import numpy as np
import pytest

from dacdr.config import load_experiment
from dacdr.plants import REGISTRY, plant_names
from dacdr.runlog import load_run
from dacdr.runner import RUN_KEYS, run_experiment

TOY = '''
"""A toy plant: the linear model integrated by solve_ivp (DOP853) over each period, the
disturbance d_i(t) taken from the exosystem's exact solution inside the period."""
import numpy as np
from scipy.integrate import solve_ivp

from dacdr.assembly import split_initial_x
from dacdr.plants import register


class ToyPlant:
    def __init__(self, setup, timing):
        self.A, self.B, self.E = setup.plant.model.A, setup.plant.model.B, setup.plant.model.E
        self.dist, self.h = setup.disturbance, timing.control_dt
        self.xF, self.xL = (a.copy() for a in split_initial_x(setup))
        self.u, self.t = np.zeros((len(self.xF), self.B.shape[1])), 0.0
        self.periods = 0

    def measure(self):
        return self.xF.copy(), self.xL.copy()

    def apply(self, uF, *, period=None):
        self.u = np.array(uF, float)

    def advance(self, dt):
        A, B, E, u, n = self.A, self.B, self.E, self.u, self.xF.shape[1]

        def rates(t, y):
            x = y.reshape(-1, n)
            out = x @ A.T
            out[1:] += u @ B.T + self.dist.at(t) @ E.T        # the leader first: no input, no disturbance
            return out.ravel()
        y0 = np.vstack([self.xL, self.xF]).ravel()
        sol = solve_ivp(rates, (self.t, self.t + dt), y0, method="DOP853", rtol=1e-12, atol=1e-12)
        y = sol.y[:, -1].reshape(-1, n)
        self.xL, self.xF = y[:1], y[1:]
        self.periods += 1
        self.t = self.periods * dt

    def extras(self):
        return {}

    def info(self):
        import os
        return {"toy_periods": self.periods, "toy_pid": os.getpid()}


register("toy", "toy_plant:ToyPlant", doc="the linear model by solve_ivp, period by period")
'''


@pytest.fixture
def toy(tmp_path, monkeypatch):
    (tmp_path / "toy_plant.py").write_text(textwrap.dedent(TOY))
    monkeypatch.syspath_prepend(str(tmp_path))
    before = dict(REGISTRY)
    import toy_plant  # noqa: F401  (registers "toy")
    yield tmp_path
    REGISTRY.clear()
    REGISTRY.update(before)
    sys.modules.pop("toy_plant", None)


def test_a_plant_of_your_own_runs_from_an_experiment_file(toy, paper_dir):
    """The toy plant, registered by importing its module, runs case 2 from an experiment file
    that names it (0.2 s); it is the linear model under held input integrated another way, so its
    run agrees with linear-sampled's exact discretisation to the integrator's accuracy."""
    assert "toy" in plant_names()
    text = (paper_dir / "case2.toml").read_text().replace('[experiment]\n', '[experiment]\nplant = "toy"\n', 1)
    (toy / "case2_toy.toml").write_text(text)
    exp = load_experiment(toy / "case2_toy.toml", [("experiment.duration", 0.2)])
    assert exp.experiment.plant == "toy"
    run_experiment(exp, toy / "toy_run", figures=False)
    run_experiment(load_experiment(paper_dir / "case2.toml", [("experiment.duration", 0.2),
                                                             ("experiment.plant", "linear-sampled")]),
                   toy / "ls_run", figures=False)
    mine, ref = load_run(toy / "toy_run"), load_run(toy / "ls_run")
    assert mine.summary["plant"] == "toy" and mine.summary["toy_periods"] == 200
    # every key of the summary but the plant's own is one the plant may not give (RUN_KEYS)
    assert set(mine.summary) - {"toy_periods", "toy_pid"} <= RUN_KEYS, set(mine.summary) - RUN_KEYS
    assert mine.x.shape == ref.x.shape
    scale = np.max(np.abs(ref.x))
    np.testing.assert_allclose(mine.x, ref.x, rtol=0, atol=1e-8 * scale)
    np.testing.assert_allclose(mine.alpha, ref.alpha, rtol=1e-8)


def test_a_plant_of_your_own_named_by_its_file_runs_from_the_command_line(tmp_path, paper_dir, capsys, monkeypatch):
    """``experiment.plant = "toy_plant.py:toy"`` (a file beside the experiment file, which registers
    the plant): ``dacdr run`` in a fresh process imports it and runs case 2 on it; the resolved
    file names the file by its absolute path and reruns the same from another folder; a file that
    registers no such plant, or is not there, and a module that is not there (with the file's form
    as a hint) are refused in one line with exit code 2.  ``--plant toy_plant.py:toy`` (relative to
    the folder the command runs in) runs the shipped case 2 on it, the same numbers."""
    import json
    import subprocess
    import sys
    (tmp_path / "toy_plant.py").write_text(textwrap.dedent(TOY))
    text = (paper_dir / "case2.toml").read_text().replace("[experiment]\n", '[experiment]\nplant = "toy_plant.py:toy"\n', 1)
    (tmp_path / "case2_toy.toml").write_text(text)
    cli = [sys.executable, "-m", "dacdr.cli", "run", "--no-figures", "--duration", "0.05"]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    done = subprocess.run([*cli, str(tmp_path / "case2_toy.toml"), "--out", str(tmp_path / "run")], cwd=elsewhere,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"dacdr: running plant code from {(tmp_path / 'toy_plant.py').resolve()}" in done.stderr, done.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["plant"] == "toy" and summary["toy_periods"] == 50
    resolved = (tmp_path / "run" / "config.resolved.toml").read_text()
    assert f'plant = "{(tmp_path / "toy_plant.py").resolve()}:toy"' in resolved
    again = subprocess.run([*cli, str(tmp_path / "run" / "config.resolved.toml"), "--out", str(tmp_path / "again")],
                           cwd=elsewhere, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    a, b = load_run(tmp_path / "run"), load_run(tmp_path / "again")
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    # the refusals: of a file that is imported and registers no such plant in a fresh process (the
    # import would register its plant in this one), of the others here, as `dacdr run` refuses them
    (tmp_path / "bad.toml").write_text(text.replace("toy_plant.py:toy", "toy_plant.py:other"))
    bad = subprocess.run([*cli, str(tmp_path / "bad.toml"), "--out", str(tmp_path / "bad")], cwd=elsewhere,
                         capture_output=True, text=True, timeout=600)
    errors = [ln for ln in bad.stderr.strip().splitlines() if not ln.startswith("dacdr: running plant code")]
    assert bad.returncode == 2 and len(errors) == 1 and "toy_plant.py registers no plant 'other'" in errors[0], bad.stderr
    assert not (tmp_path / "bad").exists()
    from dacdr.cli import main
    args = ["run", "--no-figures", "--duration", "0.05"]
    monkeypatch.chdir(elsewhere)
    for plant, said in [("missing.py:toy", "experiment.plant: no file"),
                        ("no_such_module:toy", "a file is named with its .py: 'no_such_module.py:toy'")]:
        (tmp_path / "bad.toml").write_text(text.replace("toy_plant.py:toy", plant))
        capsys.readouterr()
        assert main([*args, str(tmp_path / "bad.toml"), "--out", str(tmp_path / "bad")]) == 2
        errors = [ln for ln in capsys.readouterr().err.strip().splitlines() if not ln.startswith("dacdr: running plant code")]
        assert len(errors) == 1 and errors[0].startswith("dacdr: error: ") and said in errors[0], errors
        assert not (tmp_path / "bad").exists()
    # --plant FILE.py:NAME on the shipped case 2, the file taken from the folder the command runs in
    flag = subprocess.run([*cli, str(paper_dir / "case2.toml"), "--plant", "toy_plant.py:toy", "--out",
                           str(tmp_path / "flag")], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert flag.returncode == 0, flag.stderr[-2000:]
    c = load_run(tmp_path / "flag")
    assert json.loads((tmp_path / "flag" / "summary.json").read_text())["plant"] == "toy"
    assert np.array_equal(a.x, c.x) and np.array_equal(a.u, c.u)
    monkeypatch.chdir(tmp_path)
    for plant, said in [("toy", "argument --plant: should be one of 'linear', 'linear-sampled', 'mujoco', or FILE.py"),
                        ("missing.py:toy", "argument --plant: no file missing.py (a relative path is taken from this "
                                           "folder)")]:
        capsys.readouterr()
        with pytest.raises(SystemExit) as stop:           # argparse's refusal: exit 2 after its one line
            main([*args, str(paper_dir / "case2.toml"), "--plant", plant, "--out", str(tmp_path / "bad")])
        err = capsys.readouterr().err
        assert stop.value.code == 2 and len(err.strip().splitlines()) == 1 and said in err, err
        assert not (tmp_path / "bad").exists()


_MEASURE = "return self.xF.copy(), self.xL.copy()"
_INFO = 'return {"toy_periods": self.periods, "toy_pid": os.getpid()}'
_PLANT = "dacdr: error: the plant 'toy' (toy_plant.ToyPlant): "


@pytest.mark.parametrize("old, new, said", [
    (_MEASURE, "return self.xF[:, :3].copy(), self.xL.copy()",
     "measure() gave the followers' states of shape (5, 3); expected (5, 6) (one row for every follower, n = 6 states)"),
    (_MEASURE, "return self.xF.copy(), np.vstack([self.xL, self.xL])",
     "measure() gave the leaders' states of shape (2, 6); expected (1, 6) (one row for every leader, n = 6 states)"),
    (_MEASURE, "return np.vstack([self.xL, self.xF])",
     "measure() gave a ndarray of shape (6, 6); expected two arrays, the followers' states (5, 6) and the leaders' "
     "(1, 6): return xF, xL"),
    (_INFO, 'return {"final_error": 1.0, "converged": True, "toy_periods": self.periods}',
     "info() gives 'converged', 'final_error', which the run's summary.json says itself; give the plant's own under "
     "other names (the run's keys: dacdr.runner.RUN_KEYS)")], ids=["followers", "leaders", "one array", "info"])
def test_a_plant_that_gives_the_wrong_shapes_is_one_line(tmp_path, paper_dir, capsys, monkeypatch, old, new, said):
    """A plant of your own whose ``measure()`` gives the followers' states of the wrong shape (three
    columns, not the model's six), the leaders' of one too many rows, or one array where it gives two,
    or whose ``info()`` gives keys the run's summary writes itself (which would overwrite the run's
    numbers): ``dacdr run`` stops before its first period with one line that names the plant, its
    class and what it gave and what was expected, exit code 2, nothing written."""
    assert old in TOY
    (tmp_path / "toy_plant.py").write_text(textwrap.dedent(TOY).replace(old, new))
    monkeypatch.chdir(tmp_path)
    from dacdr.cli import main
    capsys.readouterr()
    before = dict(REGISTRY)
    try:
        code = main(["run", "--no-figures", "--duration", "0.05", str(paper_dir / "case2.toml"), "--plant",
                     "toy_plant.py:toy", "--out", str(tmp_path / "run")])
    finally:                                   # the file's import registered "toy" in this process
        REGISTRY.clear()
        REGISTRY.update(before)
        sys.modules.pop("toy_plant", None)
    errors = [ln for ln in capsys.readouterr().err.strip().splitlines() if not ln.startswith("dacdr: running")]
    assert code == 2 and errors == [_PLANT + said], errors
    assert not (tmp_path / "run").exists()


def test_a_campaign_on_a_plant_of_your_own_runs_it_in_its_worker_processes(tmp_path, paper_dir):
    """A campaign (2 points, on 2 worker processes of a local Dask cluster) of an experiment file
    whose ``experiment.plant`` names a file of its own: each worker, a fresh process, imports the
    module from the run's resolved file and runs the plant (its process id is not the driver's),
    and each row has the numbers of ``dacdr run`` of the same point and seed."""
    import json
    import os
    from dacdr.campaigns.execute import run_campaign
    from dacdr.campaigns.results import load_campaign
    (tmp_path / "toy_plant.py").write_text(textwrap.dedent(TOY))
    text = (paper_dir / "case2.toml").read_text().replace("[experiment]\n", '[experiment]\nplant = "toy_plant.py:toy"\n', 1)
    (tmp_path / "case2_toy.toml").write_text(text)
    (tmp_path / "sweep.toml").write_text('[sweep]\nexperiment = "case2_toy.toml"\nseeds = 1\n'
                                         '[sweep.set]\n"experiment.duration" = 0.05\n'
                                         '[sweep.grid]\n"protocol.sigma" = [0.0, 1.0]\n')
    before = dict(REGISTRY)
    try:
        root, counts = run_campaign(tmp_path / "sweep.toml", tmp_path / "camp", workers=2, progress=False)
        assert counts == {"ok": 2}, counts
        frame = load_campaign(root)
        for _, row in frame.iterrows():
            said = json.loads((root / "runs" / row["run_id"] / "summary.json").read_text())
            assert said["plant"] == "toy" and said["toy_periods"] == 50 and said["toy_pid"] != os.getpid()
            alone = run_experiment(load_experiment(tmp_path / "case2_toy.toml", [
                ("experiment.duration", 0.05), ("protocol.sigma", float(row["protocol.sigma"])),
                ("experiment.seed", int(row["seed"]))]), tmp_path / f"alone-{row['run_id']}", figures=False)
            ref = json.loads((alone / "summary.json").read_text())
            assert said["toy_pid"] != ref["toy_pid"]
            for key in ("final_error", "peak_control", "final_alpha"):
                assert said[key] == ref[key], key
    finally:
        REGISTRY.clear()
        REGISTRY.update(before)
        sys.modules.pop("toy_plant", None)


def test_a_plant_says_whether_it_runs_whole_periods_compiled():
    """The registry's ``whole_periods`` (what ``dacdr run`` decides to compile ahead on, before the
    plant's module is imported) is what the plant's class offers: ``compile_periods``."""
    for kind in REGISTRY.values():
        offers = kind.sampled and hasattr(kind.load(), "compile_periods")
        assert kind.whole_periods == offers, kind.name
    assert [k.name for k in REGISTRY.values() if k.whole_periods] == ["mujoco"]


def test_an_unregistered_plant_is_refused_with_the_known_ones(tmp_path, paper_dir):
    from dacdr.errors import ConfigError
    with pytest.raises(ConfigError, match=r"experiment.plant should be one of 'linear', 'linear-sampled', 'mujoco'"):
        load_experiment(paper_dir / "case2.toml", [("experiment.plant", "toy")])


class _NoExtras:
    """A sampled plant's class that forgot ``extras``."""

    def __init__(self, setup, timing):
        pass

    def measure(self):
        pass

    def apply(self, uF, *, period=0):
        pass

    def advance(self, dt):
        pass

    def info(self):
        return {}


class _Plain(_NoExtras):
    def extras(self):
        return {}


class _NoPeriod(_Plain):
    """A plant whose apply takes no period (the loop calls apply(u, period=k))."""

    def apply(self, uF):
        pass


class _NoStep(_Plain):
    """A plant whose advance takes no step length."""

    def advance(self):
        pass


@pytest.mark.parametrize("target, said", [
    ("no_such_module_xyz:ToyPlant", "plant 'broken' is registered as 'no_such_module_xyz:ToyPlant', which cannot be "
                                    "loaded: ModuleNotFoundError: No module named 'no_such_module_xyz' "
                                    "(register(NAME, 'module:Class') names the module as it is imported"),
    ("test_plants_registry:ToyPlnt", "which cannot be loaded: AttributeError: module 'test_plants_registry' has no "
                                     "attribute 'ToyPlnt'"),
    ("test_plants_registry:_NoExtras", "plant 'broken' (test_plants_registry:_NoExtras) has no extras: a sampled "
                                       "plant's class has measure, apply, advance, extras, info"),
    ("test_plants_registry:_NoPeriod", "plant 'broken' (test_plants_registry:_NoPeriod): its apply(uF) cannot be called "
                                       "as apply(u, period=k): a sampled plant's methods are measure(), apply(u, *, "
                                       "period), advance(dt), extras(), info() (dacdr.plants.SampledPlant)"),
    ("test_plants_registry:_NoStep", "plant 'broken' (test_plants_registry:_NoStep): its advance() cannot be called as "
                                     "advance(dt)")])
def test_a_registration_that_cannot_be_loaded_is_refused_before_anything_is_written(tmp_path, capsys, paper_dir,
                                                                                    monkeypatch, target, said):
    """A registration whose module is not there, whose class is misspelt, whose class lacks a
    method the sampled-data loop calls or has one that cannot be called as the loop calls it: ``dacdr run`` says so in one line, exit code 2, before the
    run directory is made (no traceback from inside the run)."""
    from dacdr.cli import main
    from dacdr.plants import Plant
    monkeypatch.setitem(REGISTRY, "broken", Plant("broken", target))
    code = main(["run", str(paper_dir / "case2.toml"), "--set", 'experiment.plant="broken"', "--out",
                 str(tmp_path / "run")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("dacdr: error: ") and said in err[0], err
    assert list(tmp_path.iterdir()) == []
