"""The real conditions as a whole: zero faults are no faults, every fault has its own random
stream, the resolved configuration reruns bit for bit, model mismatch and failing agents."""

import copy
import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from dacdr.config import parse_experiment
from dacdr.faults.network import Network
from dacdr.faults.sensing import Sensing
from dacdr.faults.spec import LinkSpec, Loss, NetworkSpec, SensingSpec
from dacdr.runner import simulate
from dacdr.assembly import build_setup

ROOT = Path(__file__).resolve().parents[1]

ZERO = {
    "sensing": {"noise": [0.0, 0.0], "bias": [0.0, 0.0], "walk": {"std": [0.0, 0.0], "tau": 5.0},
                "quantum": [0.0, 0.0], "delay": 0.0},
    "network": {"delay": 0.0, "jitter": {"uniform": [0.0, 0.0]}, "loss": 0.0, "on_loss": "hold",
                "link": [{"edge": [3, 1], "loss": {"gilbert_elliott": {"p": 0.1, "r": 0.5, "loss_bad": 0.0}},
                          "down": []}]},
    "thrusters": {"misalignment_deg": 0.0, "magnitude_error": 0.0, "noise": 0.0, "min_impulse": 0.0,
                  "modulation": "continuous"},
    "mismatch": {"mass": 0.0, "inertia": 0.0, "omega": 0.0, "eta0": 0.0},
}


def _doc(case="case2", **experiment):
    doc = tomllib.loads((ROOT / "experiments" / "paper" / f"{case}.toml").read_text())
    doc["experiment"].update(experiment)
    return doc


def _simulate(doc, plant):
    out, info = simulate(build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant=plant)))
    return out, info


@pytest.mark.parametrize("plant", ["linear-sampled", "mujoco"])
@pytest.mark.parametrize("case", ["case2", "baseline_lv"])
def test_zero_faults_equal_no_faults_bit_for_bit(plant, case):
    """A file whose every fault is zero (every key of [sensing], [network] with a per-link override,
    [thrusters] and [mismatch] given, all zero) runs bit for bit as the same file without them:
    states, inputs, observer states and, on mujoco, thrust and attitude; 0.3 s from t = 0 (the stiff
    start, where agents split periods), the [30] baseline too (its messages are nominal inputs)."""
    doc = _doc(case, duration=0.3)
    ref, _ = _simulate(doc, plant)
    faulty = {**copy.deepcopy(doc), **copy.deepcopy(ZERO)}
    if plant == "linear-sampled":
        del faulty["thrusters"]                    # said in a warning there, and no different
    out, info = _simulate(faulty, plant)
    for key in ref:
        np.testing.assert_array_equal(out[key], ref[key], err_msg=key)
    assert info["links"] and all(ln["lost"] == 0 for ln in info["links"])


def test_each_fault_draws_from_its_own_stream():
    """Adding a fault, or an edge, leaves every other draw unchanged: the sensing noise on an edge is
    the same with and without a network fault and with an edge added elsewhere; a link's losses are
    the same when another link gets a loss of its own or jitter is added; the thrusters' draws and
    the agents' masses do not move when noise is added."""
    from dacdr.graphs import Digraph
    from dacdr.faults.actuation import Thrusters
    g1 = Digraph.from_edges([0], [(1, 0), (2, 1), (3, 2), (3, 1)])
    g2 = Digraph.from_edges([0], [(1, 0), (2, 1), (3, 2), (3, 1), (2, 3)])   # one more edge
    x = np.zeros((4, 6))

    def noise(graph, **kw):
        s = Sensing(graph, 1e-3, SensingSpec(noise=(0.1, 0.01)), seed=7, **kw)
        return np.stack([s.measure(k, x[1:], x[:1]) for k in range(200)])

    a, b = noise(g1), noise(g2)
    # followers 1 and 3 have the same in-edges in both graphs: the same noise, bit for bit
    np.testing.assert_array_equal(a[:, [0, 2]], b[:, [0, 2]])
    assert not np.array_equal(a[:, 1], b[:, 1])                              # follower 2 has an edge more

    def losses(spec):
        net = Network(g1, 1e-3, spec, seed=7)
        col = [list(g1.edges).index(e) for e in net.links]
        return np.stack([net.route(k)[col] for k in range(2000)]), net.links

    base = NetworkSpec(LinkSpec(loss=Loss("bernoulli", 0.3), on_loss="zero"))
    more = NetworkSpec(base.default, {(3, 2): LinkSpec(loss=Loss("gilbert_elliott", 0.2, 0.2), on_loss="zero")})
    jit = NetworkSpec(LinkSpec(loss=Loss("bernoulli", 0.3), on_loss="zero", jitter=(0.0, 0.0)))
    (l0, links), (l1, _), (l2, _) = losses(base), losses(more), losses(jit)
    same = [c for c, e in enumerate(links) if e != (3, 2)]
    np.testing.assert_array_equal(l0[:, same], l1[:, same])
    assert not np.array_equal(l0[:, links.index((3, 2))], l1[:, links.index((3, 2))])
    np.testing.assert_array_equal(l0, l2)
    # thrusters and masses: their own streams, whatever else is configured
    doc = _doc(duration=1.0)
    doc["thrusters"] = {"misalignment_deg": 2.0, "magnitude_error": 0.05}
    doc["mismatch"] = {"mass": 0.2}
    s0 = build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant="mujoco"))
    doc["sensing"] = {"noise": [0.1, 0.01]}
    doc["network"] = {"loss": 0.2}
    s1 = build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant="mujoco"))
    np.testing.assert_array_equal(s0.plant.mass, s1.plant.mass)
    pos, ax = np.eye(3)[[0] * 12], np.eye(3)[[1] * 12]
    t0 = Thrusters(s0.experiment.conditions.thrusters, s0.graph.agents, pos, ax, 10.0, 1e-3, seed=1)
    t1 = Thrusters(s1.experiment.conditions.thrusters, s1.graph.agents, pos, ax, 10.0, 1e-3, seed=1)
    np.testing.assert_array_equal(t0.axes, t1.axes)
    np.testing.assert_array_equal(t0.scale, t1.scale)


def test_the_resolved_configuration_reruns_bit_for_bit(tmp_path):
    """A run with noise, delay, Gilbert-Elliott loss, switching, thruster faults, mismatch and a
    failing agent: its config.resolved.toml, run again, gives the same log bit for bit."""
    import dacdr
    from dacdr.config import load_experiment
    from dacdr.runner import run_experiment
    doc = _doc(duration=1.0, control_rate=100.0, physics_rate=1000.0)
    doc["sensing"] = {"noise": [0.01, 0.001], "delay": 0.02}
    doc["network"] = {"delay": 0.01, "jitter": {"uniform": [0.0, 0.02]},
                      "loss": {"gilbert_elliott": {"p": 0.1, "r": 0.3}},
                      "link": [{"edge": [3, 1], "down": [[0.2, 0.4]], "on_loss": "zero"}]}
    doc["graph"].update(dwell=0.5, switch=[{"at": 0.5, "edges": [[1, 0], [1, 5], [2, 5], [3, 1], [4, 3], [5, 4]]}])
    doc["thrusters"] = {"misalignment_deg": 0.5, "magnitude_error": 0.02, "noise": 0.01, "min_impulse": 1e-4,
                        "modulation": "pwm", "fault": [{"agent": 3, "thruster": 4, "mode": "stuck-on", "at": 0.6}]}
    doc["spacecraft"] = {"max_thrust": 100.0}
    doc["mismatch"] = {"mass": 0.1, "inertia": 0.1, "omega": 0.05, "eta0": 0.2}
    doc["faults"] = {"agent": [{"agent": 4, "at": 0.7, "mode": "dead"}]}
    src = tmp_path / "all.toml"
    from dacdr.tomlio import dumps_toml
    src.write_text(dumps_toml(doc))
    first = run_experiment(load_experiment(src), tmp_path / "first", plant="mujoco", figures=False)
    again = run_experiment(load_experiment(first / "config.resolved.toml"), tmp_path / "again", figures=False)
    a, b = dacdr.load_run(first), dacdr.load_run(again)
    for key in ("x", "u", "xi", "theta", "dhat", "alpha", "b", "thrust", "thrust_command", "quat", "xi_measured"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    s = json.loads((first / "summary.json").read_text())
    assert s["links"] == json.loads((again / "summary.json").read_text())["links"]
    assert set(s["faults"]) == {"sensing", "network", "switching", "thrusters", "mismatch", "agents"}


@pytest.mark.parametrize("mismatch", [{"mass": 0.3}, {"eta0": 50.0, "omega": -0.2}])
def test_mujoco_and_linear_sampled_agree_under_mismatch(mismatch):
    """The two sampled plants make the same plant of [mismatch]: mass (the allocation's nominal
    m u on each agent's own mass; linear-sampled: B m / m_i), the orbit rate and the disturbance
    frequencies: case 2 for 5 s, positions within 1e-6 of the largest (as without mismatch)."""
    doc = _doc(duration=5.0)
    doc["mismatch"] = mismatch
    mj, _ = _simulate(doc, "mujoco")
    ls, _ = _simulate(doc, "linear-sampled")
    base, _ = _simulate(_doc(duration=5.0), "linear-sampled")
    scale = np.max(np.abs(ls["x"][..., :3]))
    assert np.max(np.abs(mj["x"][..., :3] - ls["x"][..., :3])) < 1e-6 * scale
    assert np.max(np.abs(ls["x"][..., :3] - base["x"][..., :3])) > 1e-3 * scale          # it does something


def test_omega_mismatch_is_the_plants_disturbance():
    """mismatch.omega = 0.1: the plant's (and the log's) disturbance is expm(1.1 S_i t) d_i(0)."""
    doc = _doc(duration=3.0)
    doc["mismatch"] = {"omega": 0.1}
    setup = build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant="linear-sampled"))
    out, _ = simulate(setup)
    d0 = setup.initial["d"]
    for k in (0, 100, 300):
        want = np.stack([expm(1.1 * setup.S[i] * out["t"][k]) @ d0[i] for i in range(len(d0))])
        np.testing.assert_allclose(out["d"][k], want, rtol=1e-12, atol=1e-12)


def test_failing_agents(tmp_path):
    """Agent 4 falls silent at 2 s and agent 2 dies at 3 s (case 2 on mujoco, 5 s): 4's out-link
    (to 5) sends nothing from 2 s (follower 5 then holds 4's last message, of growing age), 2's
    out-link (to 3) nothing from 3 s, and 2 stops thrusting (its input and thrust are 0)."""
    doc = _doc(duration=5.0)
    doc["faults"] = {"agent": [{"agent": 4, "at": 2.0, "mode": "silent"}, {"agent": 2, "at": 3.0, "mode": "dead"}]}
    out, info = _simulate(doc, "mujoco")
    links = {tuple(ln["edge"]): ln for ln in info["links"]}
    assert links[5, 4]["sent"] == 2000 and links[3, 2]["sent"] == 3000 and links[1, 5]["sent"] == 5001
    assert links[5, 4]["max_age_s"] == pytest.approx(3.001)            # its message of 1.999 s, held until 5 s
    a2 = [0, 1, 2, 3, 4, 5].index(2)
    late = out["t"] >= 3.0
    assert np.all(out["u"][late, a2] == 0.0) and np.all(out["thrust"][late, a2] == 0.0)
    assert np.any(out["u"][~late, a2] != 0.0)


def test_report_shows_the_links_and_the_faults(tmp_path):
    """dacdr report of a run with real conditions has its faults and a row per link."""
    from dacdr.config import load_experiment
    from dacdr.report import write_report
    from dacdr.runner import run_experiment
    out = run_experiment(load_experiment(ROOT / "experiments" / "robustness" / "loss.toml"), tmp_path / "run",
                         plant="linear-sampled", duration=12.0, figures=False)
    page = write_report([out], tmp_path / "report.html").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert "<h3>Links</h3>" in page and "<h3>Real conditions</h3>" in page and "gilbert_elliott" in page
    # each setting as key = value, nested keys dotted, a list of tables an entry each, what is not set left out
    net = summary["faults"]["network"]
    assert net["default"]["jitter"] is None and net["links"][0]["down"] == [[5.0, 10.0]]
    row = re.search(r"<tr><td[^>]*>network</td><td>(.*?)</td></tr>", page).group(1)
    assert row.startswith("default.delay = 0.0, default.loss.kind = &quot;gilbert_elliott&quot;, default.loss.p = 0.05")
    assert "links = (edge = [3, 1], delay = 0.0, loss.kind = " in row and "down = [[5.0, 10.0]])" in row
    assert "jitter" not in row and "null" not in row
    first = summary["links"][0]
    assert f"<td>{first['edge'][0]}, {first['edge'][1]}</td><td>{first['sent']}</td>" in page


@pytest.mark.parametrize("name", sorted(p.stem for p in (ROOT / "experiments" / "robustness").glob("*.toml")))
def test_shipped_robustness_experiments_run(name):
    """Every shipped experiments/robustness file says what it shows in its comment, and runs: its
    first 0.2 s on mujoco (the file as it is, so that what happens later stays in the run), every
    layer inside the compiled loop of whole periods."""
    from dacdr.assets import find_experiment
    from dacdr.config import load_experiment
    from dacdr.sampled import check_rates, run_sampled
    from dacdr.plants.mujoco import MujocoPlant
    path = find_experiment(f"robustness/{name}")
    text = path.read_text()
    assert text.startswith("# ") and "# Shows:" in text
    exp = load_experiment(path)
    assert not exp.conditions.ideal
    import warnings

    from dacdr.faults.switching import SwitchingWarning
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        setup = build_setup(exp.resolve(plant="mujoco"))
    # the one file that switches among graphs without a spanning tree each says so, and that
    # their union over a window has one (the joint condition its comment is about)
    said = [str(w.message) for w in caught if issubclass(w.category, SwitchingWarning)]
    assert [w.category for w in caught if not issubclass(w.category, SwitchingWarning)] == []
    if name == "switching":
        assert len(said) == 1 and "have no spanning tree by itself" in said[0] and "window has one" in said[0], said
    else:
        assert said == []
    e = setup.experiment.experiment
    timing = check_rates(physics_rate=e.physics_rate, control_rate=e.control_rate, log_rate=e.log_rate, duration=0.2)
    with MujocoPlant(setup, timing) as plant:
        result = run_sampled(setup, plant, timing)
        assert result.diverged is None and result.outputs["t"][-1] == pytest.approx(0.2)
        assert plant.compiled_periods > 0              # every protocol, of your own too, runs compiled


