"""Bad real conditions: exit code 2, one line naming the key, nothing written."""

import copy
import tomllib

import pytest

from conftest import assert_run_refused
from dacdr.cli import main
from dacdr.tomlio import dumps_toml


@pytest.fixture(scope="module")
def case2(paper_dir):
    return tomllib.loads((paper_dir / "case2.toml").read_text())


def put(doc, section, **keys):
    doc = copy.deepcopy(doc)
    doc.setdefault(section, {}).update(keys)
    return doc


GE = {"gilbert_elliott": {"p": 0.05, "r": 0.3}}
CASES = [
    ("loss above 1", lambda d: put(d, "network", loss=1.5),
     r"network.loss is a probability and should be in \[0, 1\]: got 1.5"),
    ("GE p below 0", lambda d: put(d, "network", loss={"gilbert_elliott": {"p": -0.1, "r": 0.3}}),
     r"network.loss.gilbert_elliott.p is a probability and should be in \[0, 1\]: got -0.1"),
    ("GE loss_bad above 1", lambda d: put(d, "network", loss={"gilbert_elliott": {"p": 0.1, "r": 0.3, "loss_bad": 1.2}}),
     r"network.loss.gilbert_elliott.loss_bad is a probability and should be in \[0, 1\]: got 1.2"),
    ("GE frozen", lambda d: put(d, "network", loss={"gilbert_elliott": {"p": 0.0, "r": 0.0}}),
     r"network.loss.gilbert_elliott: p \+ r should be > 0"),
    ("link loss above 1", lambda d: put(d, "network", link=[{"edge": [3, 1], "loss": 2.0}]),
     r"network.link\[0\].loss is a probability and should be in \[0, 1\]: got 2.0"),
    ("negative message delay", lambda d: put(d, "network", delay=-0.01), r"network.delay should be >= 0: got -0.01"),
    ("negative link delay", lambda d: put(d, "network", link=[{"edge": [3, 1], "delay": -1.0}]),
     r"network.link\[0\].delay should be >= 0: got -1.0"),
    ("negative jitter", lambda d: put(d, "network", jitter={"uniform": [-0.01, 0.02]}),
     r"network.jitter.uniform should be \[lo, hi\] with 0 <= lo <= hi \(s\): got \[-0.01, 0.02\]"),
    ("negative measurement delay", lambda d: put(d, "sensing", delay=-0.5), r"sensing.delay should be >= 0: got -0.5"),
    ("negative noise", lambda d: put(d, "sensing", noise=[-0.1, 0.0]),
     r"sensing.noise should be >= 0 \(a deviation or a step\): got \[-0.1, 0.0\]"),
    ("negative walk std", lambda d: put(d, "sensing", walk={"std": [0.1, -0.01], "tau": 10.0}),
     r"sensing.walk.std should be >= 0"),
    ("walk without tau", lambda d: put(d, "sensing", walk={"std": [0.1, 0.01]}),
     r"sensing.walk should be \{ std = \[pos, vel\], tau = T \}"),
    ("negative quantum", lambda d: put(d, "sensing", quantum=[0.01, -0.001]), r"sensing.quantum should be >= 0"),
    ("negative thruster noise", lambda d: put(d, "thrusters", noise=-0.1), r"thrusters.noise should be >= 0: got -0.1"),
    ("negative magnitude error", lambda d: put(d, "thrusters", magnitude_error=-0.02),
     r"thrusters.magnitude_error should be >= 0: got -0.02"),
    ("negative impulse bit", lambda d: put(d, "thrusters", min_impulse=-1e-3), r"thrusters.min_impulse should be >= 0"),
    ("link not in the graph", lambda d: put(d, "network", link=[{"edge": [2, 4], "delay": 0.1}]),
     r"network.link\[0\].edge = \[2, 4\] is not an edge of the graph"),
    ("link from a leader", lambda d: put(d, "network", link=[{"edge": [1, 0], "loss": 0.5}]),
     r"network.link\[0\].edge = \[1, 0\] is a leader's edge: leaders send no messages"),
    ("link twice", lambda d: put(d, "network", link=[{"edge": [3, 1]}, {"edge": [3, 1]}]),
     r"network.link\[1\].edge = \[3, 1\] is overridden twice"),
    ("outage backwards", lambda d: put(d, "network", link=[{"edge": [3, 1], "down": [[5.0, 2.0]]}]),
     r"network.link\[0\].down\[0\] should be \[t0, t1\] with 0 <= t0 < t1: got \[5.0, 2.0\]"),
    ("outage after the run", lambda d: put(d, "network", link=[{"edge": [3, 1], "down": [[50.0, 60.0]]}]),
     r"network.link\[0\].down\[0\] = \[50.0, 60.0\] is outside the run"),
    ("switch after the run", lambda d: put(d, "graph", switch=[{"at": 50.0, "edges": [[1, 0], [2, 1]]}]),
     r"graph.switch\[0\].at = 50.0 is outside the run"),
    ("switch at t = 0", lambda d: put(d, "graph", switch=[{"at": 0.0, "edges": [[1, 0], [2, 1]]}]),
     r"graph.switch\[0\].at = 0.0 is outside the run: a switch should come after t = 0"),
    ("switch with an unknown agent", lambda d: put(d, "graph", switch=[{"at": 5.0, "edges": [[1, 0], [9, 1]]}]),
     r"graph.switch\[0\].edges name agents 9, which are no agents of \[graph\]"),
    ("switches out of order", lambda d: put(d, "graph", switch=[{"at": 5.0, "edges": [[1, 0]]},
                                                               {"at": 3.0, "edges": [[1, 0]]}]),
     r"graph.switch\[1\].at = 3.0 should come after graph.switch\[0\].at = 5.0"),
    ("dwell without a schedule", lambda d: put(d, "graph", dwell=1.0), r"graph.dwell is the window of the switching check"),
    ("thruster out of range", lambda d: put(d, "thrusters", fault=[{"agent": 2, "thruster": 12, "mode": "off", "at": 1.0}]),
     r"thrusters.fault\[0\].thruster = 12 is out of range: each spacecraft has 12 thrusters, 0 .. 11"),
    ("thruster fault of an unknown agent",
     lambda d: put(d, "thrusters", fault=[{"agent": 9, "thruster": 0, "mode": "off", "at": 1.0}]),
     r"thrusters.fault\[0\].agent = 9 is no agent of the graph \(agents: 0, 1, 2, 3, 4, 5\)"),
    ("thruster fault mode", lambda d: put(d, "thrusters", fault=[{"agent": 2, "thruster": 0, "mode": "stuck", "at": 1.0}]),
     r"thrusters.fault\[0\].mode should be one of 'off', 'stuck-on': got 'stuck'"),
    ("thruster fault after the run",
     lambda d: put(d, "thrusters", fault=[{"agent": 2, "thruster": 0, "mode": "off", "at": 41.0}]),
     r"thrusters.fault\[0\].at = 41.0 is outside the run"),
    ("agent fault of an unknown agent", lambda d: put(d, "faults", agent=[{"agent": 9, "at": 1.0, "mode": "dead"}]),
     r"faults.agent\[0\].agent = 9 is no agent of the graph"),
    ("agent fault of a leader", lambda d: put(d, "faults", agent=[{"agent": 0, "at": 1.0, "mode": "silent"}]),
     r"faults.agent\[0\].agent = 0 is a leader"),
    ("misalignment of 90 degrees", lambda d: put(d, "thrusters", misalignment_deg=90.0),
     r"thrusters.misalignment_deg should be below 90 .*got 90.0"),
    ("mass spread of 1", lambda d: put(d, "mismatch", mass=1.0), r"mismatch.mass is a relative spread .*got 1.0"),
    ("orbit rate offset of -1", lambda d: put(d, "mismatch", eta0=-1.0), r"mismatch.eta0 is a relative offset .*got -1.0"),
    ("unknown key", lambda d: put(d, "sensing", nosie=[0.1, 0.01]), r"unknown key sensing.nosie"),
    ("a message delay in ms", lambda d: put(d, "network", delay=60.0),
     r"network.delay = 60 s is not shorter than the run \(experiment.duration = 40 s\): no message would arrive "
     r"\(delays are in s\)$"),
    ("a measurement delay of the run's length", lambda d: put(d, "sensing", delay=40.0),
     r"sensing.delay = 40 s is not shorter than the run \(experiment.duration = 40 s\): no measurement would arrive"),
    ("a link's delay and jitter past the run",
     lambda d: put(d, "network", link=[{"edge": [3, 1], "delay": 39.0, "jitter": {"uniform": [2.0, 3.0]}}]),
     r"network.link\[0\].delay \+ jitter's lower bound = 41 s is not shorter than the run"),
    ("thruster fault of a leader",
     lambda d: put(d, "thrusters", fault=[{"agent": 0, "thruster": 0, "mode": "stuck-on", "at": 1.0}]),
     r"thrusters.fault\[0\].agent = 0 is a leader: a leader flies its own reference and does not thrust"),
    ("an inclination in degrees", lambda d: put(d, "orbit", inclination=98.0),
     r"orbit.inclination should be in \[0, pi\] rad: got 98 \(the angles of \[orbit\] are in radians: 98 degrees is "
     r"1.71042 rad\)$"),
    ("faults on the linear plant", lambda d: put(put(d, "sensing", noise=[0.1, 0.01]), "experiment", plant="linear"),
     r"experiment.plant = 'linear' is the ideal continuous-time reference and takes no real conditions; got "
     r"sensing.noise"),
]


@pytest.mark.parametrize("label, change, match", CASES, ids=[c[0] for c in CASES])
def test_bad_conditions_exit_2_one_line_nothing_written(tmp_path, capsys, case2, label, change, match):
    assert_run_refused(tmp_path, capsys, change(case2), match)


def test_faults_on_the_linear_plant_from_the_command_line(tmp_path, capsys, case2):
    """--plant linear on a file with real conditions is refused too, naming every key given (a
    switching schedule's too)."""
    f = tmp_path / "net.toml"
    f.write_text(dumps_toml(put(put(case2, "network", delay=0.01, loss=0.1), "mismatch", mass=0.1)))
    assert main(["run", str(f), "--plant", "linear", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("dacdr: error: experiment.plant = 'linear' is the ideal continuous-time reference and takes no "
                   "real conditions; got network.delay, network.loss, mismatch.mass: run them on 'linear-sampled' or "
                   "'mujoco'")
    assert list(tmp_path.iterdir()) == [f]
    # a switching schedule: every key of it named
    assert main(["run", "robustness/switching", "--plant", "linear", "--out", str(tmp_path / "run")]) == 2
    assert capsys.readouterr().err.strip() == (
        "dacdr: error: experiment.plant = 'linear' is the ideal continuous-time reference and takes no real "
        "conditions; got graph.switch, graph.dwell, graph.repeat: run them on 'linear-sampled' or 'mujoco'")
    assert list(tmp_path.iterdir()) == [f]


def test_times_and_delays_are_checked_against_the_duration_given_on_the_command_line(tmp_path, capsys, case2):
    """``dacdr run --duration 5`` checks an agent's fault time and a delay against the 5 s run it
    makes, as ``--set experiment.duration=5`` does: one line that says the run's 5 s, not the file's
    40 s."""
    for change, said in [
        (lambda d: put(d, "faults", agent=[{"agent": 3, "at": 8.0, "mode": "dead"}]),
         "faults.agent[0].at = 8.0 is outside the run: it should be in [0, 5) (experiment.duration = 5 s)"),
        (lambda d: put(d, "network", delay=6.0),
         "network.delay = 6 s is not shorter than the run (experiment.duration = 5 s): no message would arrive "
         "(delays are in s)")]:
        f = tmp_path / "bad.toml"
        f.write_text(dumps_toml(change(case2)))
        assert main(["run", str(f), "--duration", "5", "--out", str(tmp_path / "run")]) == 2
        assert capsys.readouterr().err.strip().splitlines() == [f"dacdr: error: {said}"]
        assert list(tmp_path.iterdir()) == [f]


def test_a_file_on_the_linear_plant_runs_its_conditions_on_the_plant_given_on_the_command_line(tmp_path, capsys, case2):
    """A file that says ``plant = "linear"`` and has real conditions is refused as it is, and runs
    them with ``--plant linear-sampled`` (the file checked as the run it makes)."""
    doc = put(put(case2, "sensing", noise=[0.01, 0.001]), "experiment", plant="linear")
    f = tmp_path / "lin.toml"
    f.write_text(dumps_toml(doc))
    assert main(["run", str(f), "--duration", "0.1", "--no-figures", "--out", str(tmp_path / "refused")]) == 2
    assert "takes no real conditions; got sensing.noise" in capsys.readouterr().err
    assert main(["run", str(f), "--plant", "linear-sampled", "--duration", "0.1", "--no-figures", "--out",
                 str(tmp_path / "run")]) == 0
    import json
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["plant"] == "linear-sampled" and summary["faults"]["sensing"]["noise"] == [0.01, 0.001]


@pytest.mark.parametrize("plant", ["linear", "linear-sampled"])
def test_spacecraft_on_a_plant_without_bodies_is_one_warning_naming_the_keys_set(case2, plant):
    """``[spacecraft]`` describes the mujoco plant's bodies: on a linear plant, which moves the
    model's states by the input itself, a run says so in one warning line (and in what it lists as
    not applied) naming the keys set to other than their defaults; a key at its default, no
    ``[spacecraft]`` at all, or the mujoco plant say nothing of it."""
    import warnings

    from dacdr.assembly import ConditionsWarning, build_setup
    from dacdr.config import parse_experiment

    def said(doc, plant):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            setup = build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant=plant, duration=0.1))
        lines = [str(w.message) for w in caught
                 if issubclass(w.category, ConditionsWarning) and "[spacecraft]" in str(w.message)]
        assert lines == [x for x in setup.not_applied if "[spacecraft]" in x]
        return lines

    doc = put(case2, "spacecraft", mass=1.0, max_thrust=10.0, drag_area=[2.0] * 6)    # mass = 1.0: the default
    assert said(doc, plant) == [
        f"[spacecraft] (spacecraft.max_thrust, spacecraft.drag_area) describes the mujoco plant's bodies; {plant} "
        "moves the model's states by the input itself and applies none of it"]
    assert said(put(case2, "spacecraft", mass=1.0), plant) == []
    assert said(case2, plant) == []
    assert said(doc, "mujoco") == []
