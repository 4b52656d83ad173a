"""Every bad input of the core issue: exit code 2, one line naming the key or agents, nothing written."""

import copy
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from dacdr.cli import main
from dacdr.tomlio import dumps_toml

pytestmark = pytest.mark.xdist_group("bad_input")   # its module fixtures made once (on one pytest-xdist worker)


@pytest.fixture(scope="module")
def case1(paper_dir):
    return tomllib.loads((paper_dir / "case1.toml").read_text())


def edit(doc, section, key, value):
    doc = copy.deepcopy(doc)
    if value is DELETE:
        doc[section].pop(key)
    else:
        doc.setdefault(section, {})[key] = value
    return doc


DELETE = object()
A_NOSTAB = [[1.0, 0.0], [0.0, -1.0]]

CASES = [
    ("no spanning tree", lambda d: edit(d, "graph", "edges", [[1, 0], [3, 1], [2, 5], [4, 2], [5, 4]]),
     r"followers 2, 4, 5 are not reachable from the leader"),
    ("a mistyped id in an edge", lambda d: edit(d, "graph", "edges", d["graph"]["edges"] + [[5, 12]]),
     r"follower 12 is not reachable from the leader \(.*\); the followers are the agents the edges name, so a "
     r"mistyped id in an edge adds one: graph.followers = \[\.\.\.\] lists them"),
    ("a mistyped receiver", lambda d: edit(d, "graph", "edges", d["graph"]["edges"] + [[12, 5]]),
     r"disturbance.omega has the wrong length; expected 6 \(one per follower \[1, 2, 3, 4, 5, 12\]\), got 5; the "
     r"followers are the agents the edges name"),
    ("edge into a leader", lambda d: edit(d, "graph", "edges", d["graph"]["edges"] + [[0, 3]]),
     r"leader 0 has in-edges \[\[0, 3\]\]"),
    ("a leader listed as a follower", lambda d: edit(d, "graph", "followers", [0, 1, 2, 3, 4, 5]),
     r"agent 0 is listed both as a leader and as a follower$"),
    ("self-loop", lambda d: edit(d, "graph", "edges", d["graph"]["edges"] + [[2, 2]]),
     r"self-loops are not allowed: edges into themselves at agent 2$"),
    ("unknown agent", lambda d: edit(edit(d, "graph", "followers", [1, 2, 3, 4, 5]), "graph", "edges",
                                     d["graph"]["edges"] + [[3, 9]]),
     r"an edge names agent 9, which is neither a leader nor a follower \(graph.edges \[3, 9\], \[receiver, sender\]\)$"),
    ("weights count", lambda d: edit(d, "graph", "weights", [1.0, 1.0]),
     r"graph.weights has the wrong length; expected 7 \(one per edge\), got 2"),
    ("weights <= 0", lambda d: edit(d, "graph", "weights", [1.0, 1.0, -2.0, 1.0, 1.0, 1.0, 1.0]),
     r"graph.weights must be > 0; got -2.0 for edge \[2, 5\]"),
    ("omega count", lambda d: edit(d, "disturbance", "omega", [1.0, 2.0]),
     r"disturbance.omega has the wrong length; expected 5 .*got 2"),
    ("S of mixed sizes", lambda d: edit(edit(d, "disturbance", "omega", DELETE), "disturbance", "S",
                                        [[[0.0, 1.0], [-1.0, 0.0]], [[0.0]]] + [[[0.0, 1.0], [-1.0, 0.0]]] * 3),
     r"disturbance.S has rows of unequal length: disturbance.S\[1\] has 1 entry where disturbance.S\[0\] has 2 "
     r"entries \(one s x s exosystem matrix per follower: \(N, s, s\)\)$"),
    ("S count", lambda d: edit(edit(d, "disturbance", "omega", DELETE), "disturbance", "S", [[[0.0, 1.0], [-1.0, 0.0]]]),
     r"disturbance.S has the wrong number of matrices; expected 5 .*got 1"),
    ("S one matrix for all", lambda d: edit(edit(d, "disturbance", "omega", DELETE), "disturbance", "S",
                                            [[0.0, 1.0], [-1.0, 0.0]]),
     r"disturbance.S should be 3-dimensional \(one s x s exosystem matrix per follower: \(N, s, s\)\); got an array "
     r"of shape \(2, 2\)"),
    ("a string in A", lambda d: edit_matrices(d, A=[[0.0] * 6] * 5 + [[0.0, 0.0, 0.0, 0.0, "1e-3", 0.0]]),
     r"dynamics.A\[5\]\[4\] should be a number: got '1e-3'"),
    ("S off axis", lambda d: edit(edit(d, "disturbance", "omega", DELETE), "disturbance", "S",
                                  [[[0.0, 1.0], [-1.0, 0.0]]] * 3 + [[[-0.5, 1.0], [-1.0, 0.0]]] + [[[0.0, 2.0], [-2.0, 0.0]]]),
     r"Assumption 2 fails: S_i has eigenvalues off the imaginary axis for followers 4"),
    ("S repeated", lambda d: edit(d, "disturbance", "omega", [1.0, 2.0, 0.0, 0.5, 2.5]),
     r"Assumption 2 fails: S_i has repeated eigenvalues for followers 3"),
    ("E outside range", lambda d: edit_matrices(d, E=[[1.0, 0], [0, 0], [0, 0], [0, 0], [0, 1.0], [0, 0]]),
     r"error: \[dynamics\] E is not in the range of B"),
    ("B that steers nothing", lambda d: edit_matrices(d, B=[[0.0] * 3] * 6),
     r"error: \[dynamics\] \(A, B\) is not stabilizable"),
    ("B rows", lambda d: edit_matrices(d, B=[[0.0, 0, 0]] * 2 + [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]),
     r"dynamics.B has the wrong number of rows; expected 6 \(rows of A\), got 5"),
    ("A not square", lambda d: edit_matrices(d, A=[[0.0] * 6] * 5),
     r"dynamics.A must be square; got shape \(5, 6\)"),
    ("not stabilizable", lambda d: edit(edit_matrices(d, A=A_NOSTAB, B=[[0.0], [1.0]], E=[[0.0], [1.0]]),
                                        "disturbance", "omega", [1.0] * 5) | {"disturbance": {"S": [[[0.0]]] * 5}},
     r"error: \[dynamics\] \(A, B\) is not stabilizable"),
    ("LMI fails for the given P", lambda d: edit(d, "protocol", "P", [[1.0 if i == j else 0.0 for j in range(6)] for i in range(6)]),
     r"P does not satisfy the LMI \(6\)"),
    ("c <= 0", lambda d: edit(d, "protocol", "c", 0.0), r"protocol.c should be > 0: got 0.0"),
    ("mu <= 0", lambda d: edit(d, "protocol", "mu", -1.0), r"protocol.mu should be > 0: got -1.0"),
    ("duration <= 0", lambda d: edit(d, "experiment", "duration", -4.0), r"experiment.duration should be > 0: got -4.0"),
    ("lo > hi", lambda d: edit(d, "initial", "x", {"uniform": [10.0, -10.0]}),
     r"initial.x.uniform has lo > hi: got \[10.0, -10.0\]"),
    ("unknown key", lambda d: edit(d, "protocol", "gamma", 1.0),
     r"unknown key protocol.gamma \(protocol 'static' has the parameters rho, observer, allow_below_bound, beside "
     r"the design's c, mu, P and lmi_margin\)$"),
    ("unknown initial key", lambda d: edit(d, "initial", "gamma", 1.0),
     r"unknown key initial.gamma \(known keys of \[initial\]: the plant's x, d and offset, and the states of "
     r"protocol 'static': theta, z\)$"),
    ("unknown section", lambda d: d | {"solver": {"x": 1}}, r"unknown section \[solver\] \(known sections: "),
    ("a misspelt section", lambda d: d | {"protocl": {"rho": 40.0}},
     r"unknown section \[protocl\] \(did you mean protocol\? known sections: experiment, "),
    ("a misspelt key", lambda d: edit(d, "experiment", "duraton", 3.0),
     r"unknown key experiment.duraton \(did you mean experiment.duration\? known keys of \[experiment\]: atol, "),
    ("positions in the hill model", lambda d: edit(d, "dynamics", "positions", [0, 1]),
     r"dynamics.positions is only used with model = \"matrices\"; in the hill model an agent's position is x\[0:3\]$"),
    ("positions beyond the state", lambda d: edit_matrices(d, positions=[0, 6]),
     r"dynamics.positions names entry 6 of a state of 6 \(A is 6 x 6: entries 0 to 5\)$"),
    ("positions twice", lambda d: edit_matrices(d, positions=[1, 1]), r"dynamics.positions names an entry twice: got \[1, 1\]$"),
    ("four positions", lambda d: edit_matrices(d, positions=[0, 1, 2, 3]),
     r"dynamics.positions should be a list of 1 to 3 entries of the state x \(integers from 0, the entries drawn as an "
     r"agent's x, y, z\): got \[0, 1, 2, 3\]$"),
    ("unknown protocol kind", lambda d: edit(d, "protocol", "kind", "pid"),
     r"protocol.kind should be one of 'static', 'adaptive', 'lv', 'none': got 'pid'"),
    ("string for number", lambda d: edit(d, "protocol", "rho", "32"), r"protocol.rho should be a number: got a string"),
    ("rho below bound", lambda d: edit(d, "protocol", "rho", 20.0),
     r"protocol.rho = 20.0 is below Theorem 1's bound 4 c g_max / lambda_0 = 31.2517"),
    ("explicit x shape", lambda d: edit(d, "initial", "x", [[0.0] * 6] * 5),
     r"initial.x has the wrong shape; expected \(6, 6\)"),
    ("a flat list of a vector state", lambda d: edit(d, "initial", "theta", [1.0, 2.0]),
     r"initial.theta should be 2-dimensional \(a row of theta's entries for every follower\); got an array of shape "
     r"\(2,\)$"),
    ("a string for a state", lambda d: edit(d, "initial", "theta", "a"),
     r"initial.theta should be a number \(for every agent and entry\), a list of every agent's values or "
     r"\{ uniform = \[lo, hi\] \}: got a string \('a'\)$"),
    ("rates do not divide", lambda d: edit(edit(d, "experiment", "physics_rate", 1000.0), "experiment", "control_rate", 300.0),
     r"experiment.physics_rate \(1000 Hz\) must be an integer multiple of experiment.control_rate \(300 Hz\)"),
    ("mujoco needs hill", lambda d: edit(edit_matrices(d), "experiment", "plant", "mujoco"),
     r"experiment.plant = 'mujoco' needs dynamics.model = 'hill'"),
    ("inertia not a rigid body's", lambda d: edit(d, "spacecraft", "inertia", [1.0, 1.0, 5.0]),
     r"spacecraft.inertia \[1.0, 1.0, 5.0\] is no rigid body's: .* Ixx \+ Iyy = 2 < Izz = 5"),
    ("alpha <= b", lambda d: edit(edit(edit(edit(d, "protocol", "kind", "adaptive"), "protocol", "rho", DELETE),
                                       "initial", "alpha", [1.0, 5.0, 5.0, 5.0, 0.5]),
                                  "initial", "b", [1.0, 1.0, 1.0, 1.0, 1.0]),
     r"initial alpha_i <= b_i for followers 1, 5; Lemma 4"),
]


def edit_matrices(d, **mats):
    d = copy.deepcopy(d)
    from dacdr.models import hill
    m = hill(0.001)
    dyn = {"model": "matrices", "A": m.A.tolist(), "B": m.B.tolist(), "E": m.E.tolist()}
    dyn.update(mats)
    d["dynamics"] = dyn
    if "B" in mats or "A" in mats or "E" in mats:
        d["protocol"].pop("P", None)
    return d


@pytest.mark.parametrize("label, change, match", CASES, ids=[c[0] for c in CASES])
def test_bad_input_exit_2_one_line_nothing_written(tmp_path, capsys, case1, label, change, match):
    import re
    f = tmp_path / "bad.toml"
    f.write_text(dumps_toml(change(case1)))
    out = tmp_path / "run"
    code = main(["run", str(f), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("dacdr: error: ")
    assert re.search(match, lines[0]), lines[0]
    assert "Traceback" not in err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [f]           # no partial directory either


def test_allow_below_bound_runs_the_static_protocol(tmp_path, case1):
    d = edit(edit(case1, "protocol", "rho", 20.0), "protocol", "allow_below_bound", True)
    f = tmp_path / "below.toml"
    f.write_text(dumps_toml(edit(d, "experiment", "duration", 0.5)))
    assert main(["run", "--no-figures", str(f), "--out", str(tmp_path / "run"), "--plant", "linear"]) == 0
    assert (tmp_path / "run" / "summary.json").is_file()


def test_invalid_toml_and_missing_file(tmp_path, capsys):
    f = tmp_path / "broken.toml"
    f.write_text("[experiment\nname = 1\n")
    assert main(["design", str(f)]) == 2
    err = capsys.readouterr().err
    assert f"{f} is not valid TOML" in err and len(err.strip().splitlines()) == 1
    f.write_text('[protocol]\nrho = 32.0\nrho = 40.0\n')          # a key twice: the line TOML stops at is said
    assert main(["design", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [f"dacdr: error: {f} is not valid TOML: Cannot overwrite a value (at line 3, "
                                        "column 11): rho = 40.0"], err
    assert main(["run", str(tmp_path / "nope.toml")]) == 2
    assert "cannot read experiment file" in capsys.readouterr().err


def test_out_directory_not_empty_refused(tmp_path, capsys, paper_dir):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(["run", str(paper_dir / "case1.toml"), "--out", str(out), "--duration", "0.1"]) == 2
    assert "already exists and is not empty" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_bad_arguments_exit_2(capsys, paper_dir):
    assert main(["run", str(paper_dir / "case1.toml"), "--duration", "-1"]) == 2
    assert "--duration should be > 0" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["run", str(paper_dir / "case1.toml"), "--plant", "analog"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "got 'analog'" in err
    assert "argument --plant: should be one of 'linear', 'linear-sampled', 'mujoco'" in err


def test_console_script_prints_one_line_no_traceback(tmp_path, case1):
    f = tmp_path / "bad.toml"
    f.write_text(dumps_toml(edit(case1, "protocol", "c", "fast")))
    proc = subprocess.run([sys.executable, "-m", "dacdr.cli", "design", str(f)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "dacdr: error: protocol.c should be a number: got a string ('fast')"
    assert proc.stdout == ""


@pytest.mark.parametrize("plant, who", [("linear-sampled", "follower 1's state is no longer finite"),
                                        ("mujoco", "MuJoCo found an acceleration that is not finite or is huge "
                                                   r"\(spacecraft 1\) and reset its state")])
def test_a_diverging_run_stops_says_where_and_keeps_its_log(tmp_path, paper_dir, capsys, plant, who):
    """The [30] baseline with unlimited thrust bursts (claim 4) and, sampled at 1 kHz, diverges within
    5 ms: the run stops there with one line naming the period and the agent (exit code 1, no
    traceback, no numpy warning before it; on mujoco before MuJoCo's reset of the state would restart the run from t = 0), and
    keeps its log, summary and a /log event."""
    import json
    import re
    import warnings

    from dacdr.runlog import load_run
    pytest.importorskip("mujoco")
    doc = tomllib.loads((paper_dir / "baseline_lv.toml").read_text())
    doc["experiment"].update(plant=plant, duration=0.05, log_rate=1000.0)
    doc["spacecraft"] = {"max_thrust": 1e12}
    f = tmp_path / "lv.toml"
    f.write_text(dumps_toml(doc))
    out = tmp_path / "run"
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)          # the one line says it: no numpy warning before it
        assert main(["run", "--no-figures", str(f), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert re.search(r"dacdr: the run diverged: unstable in the control period from t = 0\.00\d s: " + who, err), err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["diverged"] and not summary["converged"]
    run = load_run(out)
    t_end = float(re.search(r"from t = ([0-9.]+) s", err).group(1))
    assert run.t[-1] == pytest.approx(t_end) and len(run.t) == round(t_end * 1000) + 1   # every sample before it
    assert np.all(np.isfinite(run.x))
    from foxglove_official import log_entries
    logs = log_entries(out / "run.mcap")
    assert any(level == 4 and m.startswith("diverged: unstable in the control period") for _, level, m in logs)


def test_a_leader_no_follower_hears_is_one_warning_line(tmp_path):
    """A leader named in ``graph.leaders`` that no edge leaves (a typo, an edge forgotten) runs, as
    it takes no part, but is said in one warning line by ``dacdr design`` (and a run); W's column of
    it is zero; the shipped containment, whose leaders are all heard, says nothing."""
    import json
    cmd = [sys.executable, "-m", "dacdr.cli", "design", "--json", "paper/containment"]
    done = subprocess.run(cmd + ["--set", "graph.leaders=[0, 1, 2, 9]"], capture_output=True, text=True,
                          cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stderr.strip().splitlines() == [
        "dacdr: warning: leader 9 is heard by no follower (no edge [follower, leader]): it takes no part in the "
        "run (its column of W is zero)"], done.stderr
    W = np.array(json.loads(done.stdout)["containment"]["W"])
    assert W.shape == (6, 4) and np.all(W[:, 3] == 0.0)
    plain = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path)
    assert plain.returncode == 0 and plain.stderr == "", plain.stderr


def test_design_refuses_what_the_run_refuses_and_takes_the_plant_the_run_would(tmp_path, capsys):
    """A model of your own (``model = "matrices"``) in a file that runs on mujoco: ``dacdr design``
    refuses it in the very line ``dacdr run`` gives (exit 2, nothing written), and with
    ``--plant linear-sampled`` designs it, as ``dacdr run --plant linear-sampled`` runs it; a plant
    given to ``design`` is checked as the run's (its rates)."""
    from conftest import own_model_experiment
    doc = own_model_experiment({"model": "matrices", "A": [[0.0, 1.0], [0.0, 0.0]], "B": [[0.0], [1.0]],
                                "E": [[0.0], [1.0]]}, disturbance={"S": [[[0.0]]] * 5})
    doc["experiment"]["plant"] = "mujoco"
    f = tmp_path / "own.toml"
    f.write_text(dumps_toml(doc))
    said = {}
    for cmd in (["design", str(f)], ["run", str(f), "--out", str(tmp_path / "run")]):
        assert main(cmd) == 2
        said[cmd[0]] = capsys.readouterr().err.strip().splitlines()
    assert said["design"] == said["run"] and len(said["design"]) == 1, said
    assert said["design"][0].startswith("dacdr: error: experiment.plant = 'mujoco' needs dynamics.model = 'hill'")
    assert list(tmp_path.iterdir()) == [f]
    assert main(["design", str(f), "--plant", "linear-sampled"]) == 0
    out = capsys.readouterr().out
    assert "[ok] lemma2" in out and "[fail]" not in out, out
    doc["experiment"].update(control_rate=300.0)                        # 1000 / 300: not whole
    f.write_text(dumps_toml(doc))
    assert main(["design", str(f), "--plant", "linear-sampled"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "control_rate" in err[0], err
