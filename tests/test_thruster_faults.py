"""The thrusters' faults on the MuJoCo testbed (dacdr.faults.actuation), held against the
physics MuJoCo integrates and against theory."""

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

pytest.importorskip("mujoco")

from dacdr.config import parse_experiment  # noqa: E402
from dacdr.metrics import convergence_time, stacked_error  # noqa: E402
from dacdr.runner import simulate  # noqa: E402
from dacdr.assembly import build_setup  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _case2(**experiment) -> dict:
    doc = tomllib.loads((ROOT / "experiments" / "paper" / "case2.toml").read_text())
    doc["experiment"].update(experiment)
    return doc


def _pwm(doc, min_impulse=1e-4):
    doc["experiment"].update(control_rate=100.0, physics_rate=1000.0)
    doc["spacecraft"] = {"max_thrust": 100.0}
    doc["thrusters"] = {"modulation": "pwm", "min_impulse": min_impulse}
    return doc


def _simulate(doc, plant="mujoco"):
    out, info = simulate(build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant=plant)))
    assert info["diverged"] is None
    return out, info


def test_pwm_impulse_in_each_period_is_the_command_within_min_impulse():
    """PWM with an impulse bit of 1e-3 N s, case 2 for 2 s with no disturbance and a negligible orbit
    rate (eta0 = 1e-14: its terms move the spacecraft by < 1e-15 m/s a period), so that only thrust does: in every 10 ms period MuJoCo's
    momentum change m (v(k+1) - v(k)) is the logged period-average thrust times h summed along the
    thrusters' axes (to 1e-12 N s: the PWM steps' impulses are exact), and each thruster's impulse
    is within min_impulse of its command (pulses below it are carried, not lost: over the run every
    thruster's impulse equals the commanded one within min_impulse)."""
    h, bit = 0.01, 1e-3
    doc = _pwm(_case2(duration=2.0, log_rate=100.0), min_impulse=bit)
    doc["dynamics"]["eta0"] = 1e-14
    doc["initial"]["d"] = {"uniform": [0.0, 0.0]}
    out, info = _simulate(doc)
    assert info["saturated_control_periods"] == 0 and info["max_attitude_error_rad"] < 1e-12
    from dacdr.testbed.scene import THRUSTERS
    axis = {"px": [1, 0, 0], "nx": [-1, 0, 0], "py": [0, 1, 0], "ny": [0, -1, 0], "pz": [0, 0, 1], "nz": [0, 0, -1]}
    ax = np.array([axis[t[:2]] for t in THRUSTERS], float)
    dp = np.diff(out["x"][:, :, 3:], axis=0)                            # m = 1 kg
    impulse = h * out["thrust"][:-1] @ ax
    assert np.max(np.abs(dp - impulse)) < 1e-12
    err = h * (out["thrust"] - out["thrust_command"])
    assert np.max(np.abs(err)) <= bit and np.max(np.abs(err)) > 0.5 * bit     # the bit acts, within it
    dropped = (out["thrust"] == 0.0) & (out["thrust_command"] > 0.0)
    assert dropped.sum() > 100
    total = h * (out["thrust"] - out["thrust_command"]).sum(axis=0)
    assert np.max(np.abs(total)) < bit


def test_pwm_fires_centred_pulses_at_full_thrust():
    """One PWM period stepped physics step by physics step through the plant's compiled PWM step
    (the C function the compiled loop runs): the velocity grows at max_thrust / m while the pulse
    is on, centred in the period, partly in its edge steps, and not at all outside it."""
    import mujoco  # noqa: F401
    from controllers import kernels
    from dacdr.sampled import check_rates
    from dacdr.plants.mujoco import MujocoPlant
    doc = _pwm(_case2(duration=0.01))
    doc["dynamics"]["eta0"] = 1e-14
    doc["initial"]["d"] = {"uniform": [0.0, 0.0]}
    setup = build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant="mujoco"))
    timing = check_rates(physics_rate=1000.0, control_rate=100.0, log_rate=100.0, duration=0.01)
    with MujocoPlant(setup, timing) as plant:
        u = np.zeros((5, 3))
        u[0, 0] = 90.0                                     # 90 N along +x: 45 N on each px thruster
        plant.apply(u, period=0)
        job = plant.native_step(timing.control_dt)
        assert job is not None and plant.pwm
        v = [plant.d.qvel[6:9].copy()]                    # follower 1 is the second body
        for _ in range(10):
            kernels.run_c(kernels.Job(job[0], job[1], job[2], 1))
            v.append(plant.d.qvel[6:9].copy())
    dv = np.diff(np.array(v)[:, 0])                       # per 1 ms step, m = 1 kg
    on = 45.0 * 0.01 / 100.0                              # each thruster: 4.5 ms at 100 N (the pair: 200 N) ...
    lo, hi = (0.01 - on) / 2, (0.01 + on) / 2             # ... centred: [2.75, 7.25) ms
    want = np.array([200.0 * max(0.0, min(hi, (i + 1) * 1e-3) - max(lo, i * 1e-3)) for i in range(10)])
    np.testing.assert_allclose(dv, want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(want, [0, 0, 0.05, 0.2, 0.2, 0.2, 0.2, 0.05, 0, 0], atol=1e-12)   # off, edge, full
    assert np.sum(dv) == pytest.approx(0.9)               # the command's impulse: 90 N x 10 ms


def test_case2_converges_with_pwm():
    """Case 2 on mujoco with on-off thrusters (PWM at 100 Hz, 100 N, impulse bit 1e-4 N s) converges:
    in 24.9 s against 24.7 s with throttled thrusters at the same rate."""
    pwm, _ = _simulate(_pwm(_case2()))
    ref = _case2()
    ref["experiment"].update(control_rate=100.0, physics_rate=1000.0)
    cont, _ = _simulate(ref)
    ct = {k: convergence_time(o["t"], stacked_error(o["xi"]), 1e-3) for k, o in (("pwm", pwm), ("cont", cont))}
    assert ct["pwm"] is not None and abs(ct["pwm"] - ct["cont"]) < 0.05 * ct["cont"], ct


def test_a_thruster_that_fails_off_is_visible_in_the_log_and_the_summary(tmp_path):
    """Thruster 0 (px_a) of agent 2 fails off at 5 s: its logged thrust is 0 from then while it is
    commanded, its pair still fires, /log says when, and summary.json lists the fault."""
    import json


    import dacdr
    from dacdr.runner import run_experiment
    doc = _case2(duration=10.0)
    doc["thrusters"] = {"fault": [{"agent": 2, "thruster": 0, "mode": "off", "at": 5.0}]}
    out = run_experiment(parse_experiment(copy.deepcopy(doc), source=str(tmp_path / "f.toml")), tmp_path / "run",
                         plant="mujoco", figures=False)
    run = dacdr.load_run(out)
    a2 = run.agents.index(2)
    late = run.t >= 5.0
    assert np.all(run.thrust[late, a2, 0] == 0.0) and np.any(run.thrust_command[late, a2, 0] > 0.1)
    assert np.any(run.thrust[late, a2, 1] > 0.1)
    assert np.array_equal(run.thrust[~late, a2], run.thrust_command[~late, a2])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["faults"]["thrusters"]["faults"] == [{"agent": 2, "thruster": 0, "mode": "off", "at": 5.0}]
    from foxglove_official import log_entries
    logs = [(round(t * 1e9), m) for t, _, m in log_entries(out / "run.mcap")]
    assert (5_000_000_000, "thruster 0 of agent 2 fails off") in logs
    # on linear-sampled, which applies the input exactly, the fault is said not to apply, and neither
    # the log nor the summary's faults say it happened
    doc["experiment"]["duration"] = 0.5
    doc["thrusters"]["fault"][0]["at"] = 0.2
    with pytest.warns(UserWarning, match=r"\[thrusters\] applies to the mujoco plant's thrusters; linear-sampled"):
        out = run_experiment(parse_experiment(copy.deepcopy(doc), source=str(tmp_path / "f.toml")), tmp_path / "ls",
                             plant="linear-sampled", figures=False)
    summary = json.loads((out / "summary.json").read_text())
    assert "thrusters" not in summary.get("faults", {}) and any("[thrusters]" in ln for ln in
                                                                 summary["conditions_not_applied"])
    assert not [m for _, _, m in log_entries(out / "run.mcap") if "thruster" in m]


def test_misaligned_thrusters_keep_the_attitude_within_the_loops_bound():
    """Every thruster tilted by 1 degree (case 2, 40 s): the allocation's pairs no longer cancel
    their torques, and the attitude hold (PD, critically damped at 2 rad/s) rejects them.  Stated
    bound: for the linearised loop per axis, I th'' + kd th' + kp th = tau, whose impulse response is
    positive with integral 1 / kp, |th_axis| <= max |tau_axis| / kp, so the tilt is at most the norm
    of those over the axes (from the logged thrust and the drawn axes: 0.22 rad).  Asserted: the tilt
    stays below it (measured 0.066 rad), and follows the linearised loop driven by the logged torque
    to within 5 % of its peak."""
    doc = _case2(duration=40.0, log_rate=100.0)
    doc["experiment"].update(control_rate=100.0, physics_rate=1000.0)
    doc["thrusters"] = {"misalignment_deg": 1.0}
    setup = build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant="mujoco"))
    out, info = simulate(setup)
    from dacdr.testbed.scene import build_scene
    sc = build_scene(setup.graph.agents, setup.graph.leaders, mass=1.0, inertia=(0.1, 0.1, 0.1), physics_dt=1e-3)
    axes = np.array(info["thruster_draws"]["axes"])                      # (agents, 12, 3)
    tilt = np.degrees(np.arccos(np.clip(np.einsum("ajc,jc->aj", axes, sc.thruster_axis), -1, 1)))
    np.testing.assert_allclose(tilt, 1.0, atol=1e-9)
    tau = np.einsum("taj,ajc->tac", out["thrust"], np.cross(sc.thruster_pos[None], axes))   # body frame, per period
    inertia = np.asarray(setup.experiment.spacecraft.inertia)
    kp, kd = inertia * 4.0, inertia * 4.0                                  # wn = 2 rad/s, critical damping
    bound = np.max(np.sqrt(np.sum((np.max(np.abs(tau), axis=0) / kp) ** 2, axis=-1)))
    angle = 2 * np.arcsin(np.clip(np.linalg.norm(out["quat"][..., 1:], axis=-1), 0, 1))
    assert np.max(angle) < bound
    assert info["max_attitude_error_rad"] < bound
    # the linearised loop per axis, the torque held over each 10 ms period, propagated exactly
    th = np.zeros(angle.shape + (3,))
    for c in range(3):
        M = np.array([[0.0, 1.0, 0.0], [-kp[c] / inertia[c], -kd[c] / inertia[c], 1.0 / inertia[c]], [0, 0, 0]])
        Phi = expm(M * 0.01)
        s = np.zeros((angle.shape[1], 3))
        for k in range(len(out["t"]) - 1):
            s[:, 2] = tau[k, :, c]
            s = s @ Phi.T
            th[k + 1, :, c] = s[:, 0]
    predicted = np.linalg.norm(th, axis=-1)
    assert np.max(np.abs(predicted - angle)) < 0.05 * np.max(angle)
