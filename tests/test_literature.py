"""Protocols from the literature, shipped in experiments/literature/ through the public description
alone: what their papers claim, checked.

* Li, Wen, Duan and Ren (IEEE TAC 2015), the node-based fully distributed adaptive protocol:
  consensus with the leader on case 1's directed graph with no graph constant in the protocol, each
  d_i settling at a finite value; the continuous reference against the test's own integration of
  the paper's equations; on mujoco, where the thrusters saturate, still consensus.
* Event-triggered communication of the paper's static protocol: convergence within a stated bound
  with a small fraction of the messages, counted per link in summary.json; with c0 = c1 = 0 the
  periodic protocol bit for bit; the compiled loop's triggers are the Python loop's, bit for bit.
"""

import copy
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from dacdr.cli import main
from dacdr.tomlio import dumps_toml

ROOT = Path(__file__).resolve().parents[1]
LIT = ROOT / "experiments" / "literature"


def _doc(name, **experiment):
    doc = tomllib.loads((LIT / f"{name}.toml").read_text())
    doc["experiment"].update(experiment)
    doc["protocol"]["class"] = str(LIT / doc["protocol"]["class"].split(":")[0]) + ":" + \
        doc["protocol"]["class"].split(":")[1]
    return doc


def _simulate(doc, plant=None):
    from dacdr.assembly import build_setup
    from dacdr.config import parse_experiment
    from dacdr.runner import simulate
    setup = build_setup(parse_experiment(copy.deepcopy(doc), source=str(LIT / "x.toml")).resolve(plant=plant))
    out, info = simulate(setup)
    return out, info, setup


def _li_ode(setup, t_eval):
    """Li et al.'s closed loop written out by the test: x_0' = A x_0, x_i' = A x_i + B u_i,
    u_i = (d_i + xi_i^T P^-1 xi_i) K xi_i, d_i' = tau xi_i^T Gamma xi_i, xi = L1 x_F + L2 x_L."""
    A, B = setup.model.A, setup.model.B
    K, Pinv, Gamma = setup.design.K, setup.design.Pinv, setup.design.Gamma
    g = setup.graph
    L1, L2 = g.L1.toarray(), g.L2.toarray()
    N, M, n = g.n_followers, g.n_leaders, A.shape[0]
    tau = np.broadcast_to(np.asarray(setup.experiment.protocol.params["tau"], float), (N,))
    x0 = setup.initial["x"]
    lead = np.isin(g.agents, g.leaders)

    def f(t, y):
        xF, xL, d = y[:N * n].reshape(N, n), y[N * n:(N + M) * n].reshape(M, n), y[(N + M) * n:]
        xi = L1 @ xF + L2 @ xL
        rho = np.einsum("ia,ab,ib->i", xi, Pinv, xi)
        u = (d + rho)[:, None] * (xi @ K.T)
        return np.concatenate([(xF @ A.T + u @ B.T).ravel(), (xL @ A.T).ravel(),
                               tau * np.einsum("ia,ab,ib->i", xi, Gamma, xi)])

    y0 = np.concatenate([x0[~lead].ravel(), x0[lead].ravel(), setup.initial["d_i"]])
    sol = solve_ivp(f, (t_eval[0], t_eval[-1]), y0, method="LSODA", t_eval=t_eval, rtol=1e-12, atol=1e-12)
    assert sol.success, sol.message
    xF = sol.y[:N * n].T.reshape(-1, N, n)
    return xF, sol.y[(N + M) * n:].T


def test_li2015_reaches_consensus_and_agrees_with_its_own_equations():
    """On linear (the continuous reference, rtol = atol = 1e-11): the followers reach the leader
    (error below 1e-3; measured at 137.7 s: case 1's graph is slow, lambda_min(L1) ~ 0.08), each d_i
    rises from 1 and settles (the last 30 s change it by < 1e-6 relative; measured 1.18-1.50), and
    the run's positions and d_i agree with the test's own integration of Li et al.'s equations to
    1e-8 relative (measured ~1e-10)."""
    doc = _doc("li2015", rtol=1e-11, atol=1e-11)
    out, info, setup = _simulate(doc, plant="linear")
    t = out["t"]
    err = np.sqrt(np.sum(out["xi"] ** 2, axis=(1, 2)))
    assert err[-1] < 1e-3 and err[0] > 10.0
    d = out["d_i"]
    assert np.all(np.isfinite(d)) and np.all(np.diff(d, axis=0) >= -1e-12) and np.all(d[-1] > 1.1)
    late = t >= t[-1] - 30.0
    assert np.max(np.abs(d[-1] - d[late][0]) / d[-1]) < 1e-6
    xF, dd = _li_ode(setup, t)
    lead = np.isin(setup.graph.agents, setup.graph.leaders)
    x = out["x"][:, ~lead]
    assert np.max(np.abs(x - xF)) / np.max(np.abs(xF)) < 1e-8
    assert np.max(np.abs(d - dd)) / np.max(np.abs(dd)) < 1e-8


def test_li2015_on_mujoco_saturates_its_thrusters_and_still_heads_for_consensus(tmp_path):
    """From case 1's initial states its input rho_i K xi_i is quadratic in the error (31,000 m/s^2
    at t = 0): the thrusters (1000 N a spacecraft of 1 kg) saturate in the first periods, the d_i
    rise higher than on linear meanwhile (the error stays larger while the input is clipped), and
    the formation then heads for consensus as on linear: over the first 40 s (the whole 150 s of
    experiments/literature/li2015.toml take a minute here) the error falls from 61 to below 0.1
    (measured 0.064; linear 0.071) and the d_i settle.  The whole run, measured: error below
    1e-3 from 116 s, d_i 1.20-3.02 (linear: 137.7 s, 1.18-1.50; docs/protocols.md)."""
    pytest.importorskip("mujoco")
    from dacdr.runlog import load_run
    out = tmp_path / "run"
    assert main(["run", "--no-figures", str(LIT / "li2015.toml"), "--out", str(out), "--duration", "40"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["plant"] == "mujoco" and s["compiled_periods"] > 0.99 * 40_000 and s["diverged"] is None
    assert s["saturated_control_periods"] > 0 and s["peak_control"] > 1e4
    run = load_run(out)
    err = np.sqrt(np.sum(run.xi ** 2, axis=(1, 2)))
    assert err[0] > 60.0 and err[-1] < 0.1
    late = run.t >= 30.0
    assert np.max(np.abs(run.d_i[-1] - run.d_i[late][0]) / run.d_i[-1]) < 1e-3
    assert np.all(run.d_i[-1] > 1.1) and np.max(run.d_i[-1]) > 2.0          # higher than linear's 1.50


def _links(info):
    return {tuple(ln["edge"]): ln["sent"] for ln in info["links"]}


def test_event_triggered_sends_few_messages_and_converges_within_its_bound():
    """On linear-sampled, control at 100 Hz over 40 s (4001 periods): every link sends under 10 %
    of the periods (measured 221-328 messages, 5.5-8.2 %), each counted in the links of
    summary.json, and the error ends below the paper's tolerance 1e-3 (measured 8.1e-4, below it
    from 36.1 s; every period: 1.6e-4, from 24.6 s): the threshold c1 ||e_j|| shrinks with the
    error and c0's part decays at beta."""
    out, info, setup = _simulate(_doc("event_triggered"), plant="linear-sampled")
    sent = _links(info)
    assert len(sent) == 6 and all(0 < v < 0.1 * 4001 for v in sent.values()), sent
    # the totals, scalars of the summary (a campaign's columns), are the links' sums
    assert info["messages_sent"] == sum(sent.values())
    assert info["messages_delivered"] == sum(ln["delivered"] for ln in info["links"]) > 0
    err = np.sqrt(np.sum(out["xi"] ** 2, axis=(1, 2)))
    assert err[-1] < 1e-3 and err[0] > 10.0


def test_event_triggered_without_a_threshold_is_the_periodic_protocol_bit_for_bit():
    """With c0 = c1 = 0 a follower sends whenever its theta moved: every period, and the run is
    case 1's (the built-in static protocol) bit for bit, the messages taken through the links."""
    doc = _doc("event_triggered", duration=2.0)
    doc["protocol"].update(c0=0.0, c1=0.0)
    out, info, _ = _simulate(doc, plant="linear-sampled")
    case1 = tomllib.loads((ROOT / "experiments" / "paper" / "case1.toml").read_text())
    case1["experiment"].update(duration=2.0, physics_rate=1000.0, control_rate=100.0)
    ref, _, _ = _simulate(case1, plant="linear-sampled")
    assert set(_links(info).values()) == {201}
    for key in ("x", "u", "theta", "z", "dhat"):
        np.testing.assert_array_equal(out[key], ref[key], err_msg=key)


def test_event_triggers_in_the_compiled_loop_are_the_python_loops():
    """On mujoco the periods between log samples run in one compiled call, triggers and all: the
    same run as every period made from Python, bit for bit (states, inputs, the links' counts)."""
    pytest.importorskip("mujoco")
    from dacdr.assembly import build_setup
    from dacdr.config import parse_experiment
    from dacdr.plants.mujoco import MujocoPlant
    from dacdr.sampled import build_layers, check_rates, run_sampled
    doc = _doc("event_triggered", duration=0.5)
    setup = build_setup(parse_experiment(doc, source=str(LIT / "x.toml")).resolve(plant="mujoco"))
    timing = check_rates(physics_rate=1000.0, control_rate=100.0, log_rate=10.0, duration=0.5)
    runs = {}
    for whole in (False, True):
        layers = build_layers(setup, timing)
        with MujocoPlant(setup, timing) as plant:
            out = run_sampled(setup, plant, timing, whole_periods=whole, layers=layers).outputs
            runs[whole] = (out, plant.compiled_periods, layers.network.link_stats())
    assert runs[False][1] == 0 and runs[True][1] > 40
    for key in ("x", "u", "theta", "z"):
        np.testing.assert_array_equal(runs[True][0][key], runs[False][0][key], err_msg=key)
    assert runs[True][2] == runs[False][2]
    assert 0 < sum(ln["sent"] for ln in runs[True][2]) < 6 * 51


def test_a_trigger_is_said_where_it_cannot_act(capsys, tmp_path):
    """A protocol that decides when it sends (event_triggered's send_when): on the linear plant,
    continuous in time, its trigger does not act, said in one warning and in the summary's
    conditions_not_applied; ``dacdr design`` refuses it with on_loss = 'zero', as ``dacdr run`` does
    (its out-neighbours hold what it last sent)."""
    import warnings

    from dacdr.assembly import ConditionsWarning, build_setup
    from dacdr.config import load_experiment
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        setup = build_setup(load_experiment(LIT / "event_triggered.toml",
                                            [("experiment.plant", "linear")]).resolve())
    lines = [str(w.message) for w in said if issubclass(w.category, ConditionsWarning)]
    assert lines == list(setup.not_applied) and len(lines) == 1, lines
    assert lines[0].startswith("protocol 'event_triggered' decides when it sends (send_when), and the linear plant "
                               "is continuous in time") and "linear-sampled or mujoco" in lines[0]
    for command in ("design", "run"):
        out = ["--out", str(tmp_path / "run")] if command == "run" else []
        assert main([command, str(LIT / "event_triggered.toml"), "--set", 'network.on_loss="zero"', *out]) == 2
        err = [ln for ln in capsys.readouterr().err.splitlines() if not ln.startswith("dacdr: running")]
        assert err == ["dacdr: error: network.on_loss = 'zero' with protocol 'event_triggered' (event_triggered.py), "
                       "which decides when it sends: its out-neighbours hold what it last sent (on_loss = 'hold')"], err
    assert list(tmp_path.iterdir()) == []
