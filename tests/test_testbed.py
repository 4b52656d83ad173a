"""The MuJoCo testbed against closed-form solutions and the linear plants."""

import copy
import json
import os
import subprocess
import sys
import tomllib

import numpy as np
import pytest
from scipy.linalg import expm

pytest.importorskip("mujoco")
pytest.importorskip("dm_control")

import mujoco  # noqa: E402

from dacdr.config import parse_experiment  # noqa: E402
from dacdr.errors import ConfigError  # noqa: E402
from dacdr.models import hill  # noqa: E402
from dacdr.runner import simulate  # noqa: E402
from dacdr.assembly import build_setup, initial_from_log  # noqa: E402


def _doc(paper_dir, name):
    return tomllib.loads((paper_dir / f"{name}.toml").read_text())


def _setup(doc, **resolve):
    return build_setup(parse_experiment(copy.deepcopy(doc)).resolve(**resolve))


def _pos_rel(x, ref):
    """max over time and agents of the position error, divided by the largest position."""
    return np.max(np.abs(x[..., :3] - ref[..., :3])) / np.max(np.abs(ref[..., :3]))


def test_free_drift_follows_hill_solution_over_one_orbit(paper_dir):
    doc = _doc(paper_dir, "case1")
    eta0 = doc["dynamics"]["eta0"]
    orbit = 2 * np.pi / eta0                                    # 6283.2 s
    doc["experiment"].update(physics_rate=10.0, control_rate=10.0, log_rate=0.1,
                             duration=float(np.ceil(orbit / 10.0) * 10.0))
    doc["protocol"] = {"kind": "none", "c": doc["protocol"]["c"], "P": doc["protocol"]["P"]}
    doc["initial"] = {"x": doc["initial"]["x"], "d": {"uniform": [0.0, 0.0]}}      # u = 0 has no states
    setup = _setup(doc, plant="mujoco")
    out, info = simulate(setup)
    assert out["t"][-1] >= orbit
    A = hill(eta0).A
    x0 = out["x"][0]
    exact = np.stack([x0 @ expm(A * t).T for t in out["t"]])
    assert _pos_rel(out["x"], exact) < 1e-6
    # the leaders' and followers' attitude never leaves the Hill frame (no torque acts)
    assert info["max_attitude_error_rad"] < 1e-9


def test_open_loop_disturbance_matches_exact_solution(paper_dir):
    doc = _doc(paper_dir, "case1")
    doc["experiment"].update(duration=60.0, log_rate=10.0)
    doc["protocol"] = {"kind": "none", "c": doc["protocol"]["c"], "P": doc["protocol"]["P"]}
    doc["initial"] = {k: doc["initial"][k] for k in ("x", "d")}                      # u = 0 has no states
    setup = _setup(doc, plant="mujoco")
    out, _ = simulate(setup)
    m = setup.model
    n, s = m.n, m.s
    lead = np.isin(setup.graph.agents, setup.graph.leaders)
    d0 = setup.initial["d"]
    exact = np.empty_like(out["x"])
    for k, t in enumerate(out["t"]):
        exact[k, lead] = out["x"][0, lead] @ expm(m.A * t).T
        for i, row in enumerate(np.flatnonzero(~lead)):
            Mx = np.zeros((n + s, n + s))
            Mx[:n, :n], Mx[:n, n:], Mx[n:, n:] = m.A, m.E, setup.S[i]
            exact[k, row] = (expm(Mx * t) @ np.concatenate([out["x"][0, row], d0[i]]))[:n]
    assert np.max(np.abs(d0)) > 1.0                             # a real disturbance acts
    assert np.max(np.abs(exact[-1, ~lead, :3] - out["x"][0, ~lead, :3])) > 1.0
    assert _pos_rel(out["x"], exact) < 1e-6


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_mujoco_agrees_with_linear_sampled(paper_run, case):
    mj = paper_run(case, "mujoco")
    ls = paper_run(case, "linear-sampled")
    assert _pos_rel(mj.x, ls.x) < 1e-6
    np.testing.assert_allclose(mj.summary["convergence_time"], ls.summary["convergence_time"], rtol=0, atol=0.011)


def test_attitude_stays_aligned_during_paper_cases(paper_run):
    for case in ("case1", "case2", "containment"):
        run = paper_run(case, "mujoco")
        ang = 2 * np.arcsin(np.clip(np.linalg.norm(run.quat[..., 1:], axis=-1), 0, 1))
        assert np.max(ang) < 1e-6, case                         # stated bound: 1 microradian
        assert run.summary["max_attitude_error_rad"] < 1e-6
        assert run.thrust.shape == run.quat.shape[:2] + (12,)
        assert np.all(run.thrust >= 0)                          # unidirectional thrusters


def test_thrust_applied_is_the_commanded_force(paper_run):
    """With the body aligned, the twelve thrusters' net force equals m u (no saturation)."""
    run = paper_run("case2", "mujoco")
    from dacdr.testbed.scene import THRUSTERS
    axis = {"px": [1, 0, 0], "nx": [-1, 0, 0], "py": [0, 1, 0], "ny": [0, -1, 0], "pz": [0, 0, 1], "nz": [0, 0, -1]}
    ax = np.array([axis[t[:2]] for t in THRUSTERS], float)
    mass = run.config["spacecraft"]["mass"]
    np.testing.assert_allclose(run.thrust @ ax, mass * run.u, rtol=1e-12, atol=1e-9)


def test_compiled_thrust_command_matches_the_allocation():
    """The plant's compiled allocation against thrusters.allocate/wrench with scipy's rotation,
    at random attitudes, with saturation."""
    from scipy.spatial.transform import Rotation

    from dacdr.testbed.forces import command_thrust
    from dacdr.testbed.scene import THRUSTERS
    from dacdr.testbed.thrusters import allocate, wrench
    axis = {"px": [1, 0, 0], "nx": [-1, 0, 0], "py": [0, 1, 0], "ny": [0, -1, 0], "pz": [0, 0, 1], "nz": [0, 0, -1]}
    ax = np.array([axis[t[:2]] for t in THRUSTERS], float)
    rng = np.random.default_rng(3)
    pos = rng.normal(size=(12, 3))
    k = 50
    quat = rng.normal(size=(k, 4))                          # (w, x, y, z), not normalised on purpose
    qpos = np.zeros((k, 7))
    qpos[:, 3:] = quat
    f_world = rng.normal(scale=3.0, size=(k, 3))
    R = Rotation.from_quat(quat[:, [1, 2, 3, 0]])           # scipy: (x, y, z, w)
    f_body_ref = R.inv().apply(f_world)
    mag_ref = allocate(f_body_ref, ax, 1.0)
    f_ref, tau_ref = wrench(mag_ref, pos, ax)
    mag, f, tau = np.empty((k, 12)), np.empty((k, 3)), np.empty((k, 3))
    sat = command_thrust(qpos.ravel(), f_world, ax, np.cross(pos, ax), 1.0, mag, f, tau)
    assert sat == bool(np.any(mag_ref >= 1.0)) and sat
    np.testing.assert_allclose(mag, mag_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(f, f_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tau, tau_ref, rtol=0, atol=1e-12)


def _model_fields(m) -> dict:
    """Every array of an MjModel, and its option and statistics structs' fields."""
    out = {name: np.array(getattr(m, name)) for name in dir(m)
           if not name.startswith("_") and isinstance(getattr(m, name, None), np.ndarray)}
    for struct in ("opt", "stat", "vis"):
        obj = getattr(m, struct)
        for name in dir(obj):
            v = getattr(obj, name, None)
            if not name.startswith("_") and isinstance(v, (int, float, np.ndarray)):
                out[f"{struct}.{name}"] = np.array(v)
    return out


SCENES = {"case2": ("case2", {}), "containment": ("containment", {}), "orbit's chief": ("case2", {"chief": True}),
          "no materials, no positions": ("case1", {"materials": False, "positions": None})}


@pytest.mark.parametrize("scene", list(SCENES) + ["100 followers, mismatched masses"])
def test_the_scene_is_dm_controls_composition_bit_for_bit(paper_dir, scene):
    """The scene built from the template is what composing every spacecraft with dm_control's mjcf
    gives, its text and its compiled model (every field, as dm_control's Physics compiles it),
    on the paper's scenes and a 100-follower one with a mass and inertia per spacecraft."""
    from dm_control import mjcf

    from dacdr.testbed.callbacks import suspended
    from dacdr.testbed.scene import build_scene, compose_xml
    rng = np.random.default_rng(7)
    if scene in SCENES:
        name, kw = SCENES[scene]
        setup = _setup(_doc(paper_dir, name), plant="mujoco")
        agents, leaders = setup.graph.agents, setup.graph.leaders
        kw = {"mass": 1.0, "inertia": (0.1, 0.1, 0.1), "positions": setup.initial["x"][:, :3], **kw}
    else:
        agents, leaders = list(range(101)), [0]
        kw = {"mass": rng.uniform(0.8, 1.2, 101), "inertia": rng.uniform(0.08, 0.12, (101, 3)),
              "positions": rng.normal(0.0, 50.0, (101, 3))}
    built = build_scene(agents, leaders, physics_dt=1e-3, **kw)
    xml = compose_xml(agents, leaders, physics_dt=1e-3, **kw)
    assert built.mjcf_xml == xml
    with suspended():
        ref = mjcf.Physics.from_xml_string(xml_string=xml).model.ptr
    a, b = _model_fields(built.model), _model_fields(ref)
    assert a.keys() == b.keys() and len(a) > 200
    assert [k for k in a if not np.array_equal(a[k], b[k], equal_nan=True)] == []


def test_mujoco_refuses_other_models(paper_dir):
    doc = _doc(paper_dir, "case1")
    m = hill(0.001)
    doc["dynamics"] = {"model": "matrices", "A": m.A.tolist(), "B": m.B.tolist(), "E": m.E.tolist()}
    with pytest.raises(ConfigError, match="plant = 'mujoco' needs dynamics.model = 'hill'"):
        simulate(_setup(doc, plant="mujoco", duration=0.01))


def test_rates_must_divide(paper_dir):
    doc = _doc(paper_dir, "case1")
    doc["experiment"].update(physics_rate=1000.0, control_rate=300.0)
    with pytest.raises(ConfigError, match=r"physics_rate \(1000 Hz\) must be an integer multiple of "
                                          r"experiment.control_rate \(300 Hz\)"):
        simulate(_setup(doc, plant="linear-sampled", duration=0.1))


def test_callbacks_are_scoped(paper_dir):
    from dacdr.sampled import check_rates
    from dacdr.testbed.callbacks import native_active
    from dacdr.plants.mujoco import MujocoPlant
    doc = _doc(paper_dir, "case1")
    setup = _setup(doc, plant="mujoco", duration=0.01)
    timing = check_rates(physics_rate=1000.0, control_rate=1000.0, log_rate=100.0, duration=0.01)
    assert mujoco.get_mjcb_control() is None
    with MujocoPlant(setup, timing) as a, MujocoPlant(setup, timing) as b:
        assert native_active()                                  # one C callback, a row for each
        a.apply(np.ones((5, 3)))
        b.apply(np.zeros((5, 3)))
        a.advance(0.001)
        b.advance(0.001)
        va, vb = a.measure()[0][:, 3:], b.measure()[0][:, 3:]
        assert not np.allclose(va, vb)                          # each stepped with its own forces
    assert mujoco.get_mjcb_control() is None                    # restored
    with pytest.raises(RuntimeError, match="context manager"):
        a.advance(0.001)


_CALLBACKS = r"""
import json, sys
import numpy as np
from dacdr.assembly import build_setup
from dacdr.assets import find_experiment
from dacdr.config import load_experiment
from dacdr.plants.mujoco import MujocoPlant
from dacdr.sampled import check_rates
from dacdr.testbed import forces
setup = build_setup(load_experiment(find_experiment("paper/case2")).resolve(plant="mujoco", duration=0.05),
                    check_equations_too=False, compile_protocol=False)        # the plant alone: no protocol compiled
timing = check_rates(physics_rate=1000.0, control_rate=1000.0, log_rate=100.0, duration=0.05)
runs = []
for native in (True, False):
    with MujocoPlant(setup, timing, native_callback=native) as plant:
        xs = []
        for k in range(50):                       # the plant alone, the followers' input held (no controllers)
            plant.apply(np.full((5, 3), 0.1 * k), period=k)
            plant.advance(timing.control_dt)
            xs.append(np.concatenate(plant.measure()))
        runs.append((np.array(xs), plant.info()["force_callback"]))
(a, how_a), (b, how_b) = runs
same = np.array_equal(a, b)
made = [forces.native_stage_callback() is not None, forces.pwm_step_function()]
print(json.dumps({"same": same, "moved": bool(np.abs(a[-1] - a[0]).max() > 0), "how": [how_a, how_b],
                  "hits": {"callback": forces._native["callback"].cache_hits,
                           "linear": forces._native["linear"].cache_hits, "pwm": forces._pwm["fn"].cache_hits}}))
"""


def test_the_c_force_callbacks_are_read_from_numbas_cache_and_act_on_this_process_table(tmp_path):
    """The C callbacks MuJoCo calls (the one that finds the mjData's row of the native table, a
    row's own for the Hill terms, the PWM step; the exact orbit's is made the same way) are
    compiled once per numba cache, not in every process: a second process reads each from the
    cache (a hit each), and the dispatcher read from it finds this process's own table (its
    address is a symbol resolved when the code is loaded): 50 periods of case 2's plant under a
    held input with the C callback are the Python callback's bit for bit, in the process that
    compiled them and in the one that read them."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    said = []
    for _ in range(2):
        done = subprocess.run([sys.executable, "-c", _CALLBACKS], env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-3000:]
        said.append(json.loads(done.stdout.strip().splitlines()[-1]))
    for s in said:
        assert s["same"] and s["moved"] and s["how"][1] == "Python" and s["how"][0].startswith("C (numba cfunc)"), s
    assert said[0]["hits"] == {"callback": 0, "linear": 0, "pwm": 0}, said[0]
    assert said[1]["hits"] == {"callback": 1, "linear": 1, "pwm": 1}, said[1]


@pytest.mark.threads
@pytest.mark.xdist_group("threads")
@pytest.mark.parametrize("case", ["case2", "baseline_lv"])
def test_c_callback_and_stepping_beside_the_controllers_match_the_python_callback(paper_dir, case):
    """The C force callback, with the plant stepped by the caller before the controllers, with
    C mj_step run on one of the controllers' threads beside their step, and with the periods
    between log samples run whole in one compiled call (dacdr/testbed/loop.py), gives the
    Python callback's run bit for bit: case 2, 0.3 s from t = 0 (the stiff start, where agents
    split periods) and the [30] baseline (nominal inputs sent to neighbours), with thrusters of 5 N that
    saturate (case 2 asks up to 59 N), states, inputs, thrust, attitude, observer states."""
    from dacdr.sampled import check_rates, run_sampled
    from dacdr.testbed.callbacks import c_mj_step, native_active
    from dacdr.plants.mujoco import MujocoPlant
    doc = _doc(paper_dir, case)
    doc["spacecraft"] = {"max_thrust": 5.0}
    setup = _setup(doc, plant="mujoco", duration=0.3)
    timing = check_rates(physics_rate=1000.0, control_rate=1000.0, log_rate=100.0, duration=0.3)
    outs, info = {}, {}
    modes = ((False, False, False), (True, False, False), (True, True, False), (True, True, True))
    for native, beside, whole in modes:
        with MujocoPlant(setup, timing, native_callback=native) as plant:
            assert native_active() == native and (c_mj_step() is not None) == native
            if native and not beside:
                plant.native_step = lambda dt: None             # the caller steps the plant itself
            outs[native, beside, whole] = run_sampled(setup, plant, timing, whole_periods=whole)
            assert (plant.native_step(timing.control_dt) is not None) == beside
            info[native, beside, whole] = plant.info()
    assert mujoco.get_mjcb_control() is None and c_mj_step() is None
    assert [info[m]["force_callback"] for m in modes] == [
        "Python", "C (numba cfunc)", "C (numba cfunc), stepped beside the controllers",
        "C (numba cfunc), stepped beside the controllers"]
    # each log sample's period is started from Python, stepped compiled with the 9 after it
    assert [info[m]["compiled_periods"] for m in modes] == [0, 0, 0, 300]   # all 300 periods stepped compiled
    ref = outs[False, False, False]
    assert ref.controller_splits > 0 or case == "baseline_lv"   # the stiff start was in it ([30]: no Newton)
    assert info[modes[0]]["saturated_control_periods"] > 0
    for m in modes[1:]:
        assert outs[m].controller_splits == ref.controller_splits
        for key in ("max_attitude_error_rad", "saturated_control_periods"):
            assert info[m][key] == info[modes[0]][key]
        for key in ("x", "u", "thrust", "quat", "omega", *setup.protocol.state_names, *setup.protocol.output_names):
            np.testing.assert_array_equal(outs[m].outputs[key], ref.outputs[key])     # every state, and dhat


@pytest.mark.parametrize("fault", ["disturbance", "controller"])
def test_a_fault_in_a_compiled_period_stops_the_run_there_as_the_python_loop_does(paper_dir, fault):
    """A fault injected once period 20 (t = 0.02 s, a log sample's) has been started and before
    it is stepped (by one compiled call with the 9 periods after it, or from Python): a
    disturbance wrench too large for MuJoCo (it resets the state in that period's first step;
    the controllers, who do not measure it, step on) or a controller state that is no longer
    finite (its implicit step cannot converge). Both loops stop in that period with the same
    line, naming it and the spacecraft or follower, and keep the samples up to its start."""
    from controllers import AgentController
    from dacdr.sampled import check_rates, run_sampled
    from dacdr.plants.mujoco import MujocoPlant
    timing = check_rates(physics_rate=1000.0, control_rate=1000.0, log_rate=100.0, duration=0.05)
    held = {}

    def inject(plant):
        if fault == "disturbance":
            plant._native.arrays[10][1] *= 1e12                 # d_i(0) modes (V, lam, c), follower row 1: agent 2
        else:
            held["ctrl"].q[2, 0] = np.nan                       # follower row 2: agent 3

    outs = {}
    for whole in (False, True):
        setup = _setup(_doc(paper_dir, "case2"), plant="mujoco", duration=0.05)   # the fault edits its arrays
        real_init = AgentController.__init__

        def init(self, *a, **kw):
            real_init(self, *a, **kw)
            held["ctrl"] = self
        with MujocoPlant(setup, timing) as plant:
            if whole:
                real_runner = plant.periods_runner

                def periods_runner(ctrl, layers):
                    run = real_runner(ctrl, layers)

                    def faulty(n, k, given):
                        if round(plant.d.time * 1000) == 20:
                            inject(plant)
                        return run(n, k, given)
                    return faulty
                plant.periods_runner = periods_runner
            else:
                real_native = plant.native_step

                def native_step(dt):
                    if round(plant.d.time * 1000) == 20:
                        inject(plant)
                    return real_native(dt)
                plant.native_step = native_step
            AgentController.__init__ = init
            try:
                outs[whole] = run_sampled(setup, plant, timing, whole_periods=whole)
            finally:
                AgentController.__init__ = real_init
            assert (plant.compiled_periods > 0) == whole
    who = ("MuJoCo found an acceleration that is not finite or is huge (spacecraft 2) and reset its state"
           if fault == "disturbance" else "follower 3: the controllers' implicit step did not converge even with 2^26 "
                                       "substeps (1.49e-11 s each) of a 0.001 s period")
    assert outs[True].diverged == outs[False].diverged == (
        f"unstable in the control period from t = 0.02 s: {who}; the run stops at its last sample before it")
    for whole in (False, True):
        np.testing.assert_array_equal(outs[whole].outputs["t"], [0.0, 0.01, 0.02])
        np.testing.assert_array_equal(outs[whole].outputs["x"], outs[False].outputs["x"])


def test_someone_elses_callback_keeps_the_python_path(paper_dir):
    """With another mjcb_control installed first, the plant uses the Python dispatcher (which
    also serves the other callback's data), steps on the caller's thread, and restores it."""
    from dacdr.sampled import check_rates
    from dacdr.testbed.callbacks import native_active
    from dacdr.plants.mujoco import MujocoPlant
    setup = _setup(_doc(paper_dir, "case1"), plant="mujoco", duration=0.01)
    timing = check_rates(physics_rate=1000.0, control_rate=1000.0, log_rate=100.0, duration=0.01)
    other_m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><freejoint/><geom size='1'/></body>"
                                             "</worldbody></mujoco>")
    other_d = mujoco.MjData(other_m)
    calls = []
    def theirs(m, d):
        calls.append(d.time)
    mujoco.set_mjcb_control(theirs)
    try:
        with MujocoPlant(setup, timing) as plant:
            assert not native_active() and plant.native_step(0.001) is None
            plant.apply(np.ones((5, 3)))
            plant.advance(0.001)
            assert np.any(plant.d.qfrc_applied != 0.0)
            mujoco.mj_step(other_m, other_d)                      # their data still reaches them
            assert calls
        assert mujoco.get_mjcb_control() is theirs
    finally:
        mujoco.set_mjcb_control(None)


def test_attitude_controller_recovers_from_an_error(paper_dir):
    """Start a spacecraft 0.2 rad off the Hill frame: the attitude loop brings it back."""
    from dacdr.sampled import check_rates
    from dacdr.plants.mujoco import MujocoPlant
    setup = _setup(_doc(paper_dir, "case1"), plant="mujoco", duration=0.01)
    timing = check_rates(physics_rate=1000.0, control_rate=100.0, log_rate=100.0, duration=0.01)
    with MujocoPlant(setup, timing) as plant:
        half = 0.1
        plant._qpos_agents[2, 3:] = [np.cos(half), np.sin(half), 0.0, 0.0]
        plant.apply(np.zeros((5, 3)))
        errs = []
        for _ in range(500):                                   # 5 s
            plant.advance(0.01)
            q = plant._qpos_agents[2, 3:]
            errs.append(2 * np.arcsin(min(1.0, np.linalg.norm(q[1:]))))
    assert errs[0] > 0.15 and errs[-1] < 1e-3


_SAMPLED: dict = {}


def _sampled_vs_continuous(paper_dir, ref, paper_run):
    """Case 2 on mujoco at 1 kHz (the experiment's own rates: the session's run of it) and at 5 kHz
    (run once, until 2 s past the reference's convergence time: five times the steps of the 1 kHz
    run a second, and the error only decays from there) against the continuous reference."""
    from dacdr.metrics import convergence_time, stacked_error
    if _SAMPLED:
        return _SAMPLED["errs"], _SAMPLED["conv"]
    errs, conv = {}, {}
    for rate in (1000.0, 5000.0):
        doc = _doc(paper_dir, "case2")
        if rate == doc["experiment"].get("physics_rate", 1000.0) == doc["experiment"].get("control_rate", rate):
            run = paper_run("case2", "mujoco")
            out = {"t": run.t, "x": run.x, "xi": run.xi}
        else:
            doc["experiment"].update(physics_rate=rate, control_rate=rate,
                                     duration=float(np.ceil(ref.summary["convergence_time"])) + 2.0)
            out, _ = simulate(_setup(doc, plant="mujoco"))
        T = len(out["t"])
        np.testing.assert_allclose(out["t"], ref.t[:T], rtol=0, atol=1e-9)   # the same sample times
        np.testing.assert_array_equal(out["x"][0], ref.x[0])      # started from the same state
        errs[rate] = _pos_rel(out["x"], ref.x[:T])
        conv[rate] = convergence_time(out["t"], stacked_error(out["xi"]), 1e-3)
    _SAMPLED.update(errs=errs, conv=conv)
    return errs, conv


def test_sampled_data_approaches_continuous_time(paper_dir, paper_run):
    """mujoco at 1 kHz within 3e-2 of the continuous reference, at 5 kHz within 5e-3, the error
    decreasing with the period; convergence times within 2 % (measured 24.63 s and 24.66 s
    against 24.66 s)."""
    ref = paper_run("case2", "linear")
    errs, conv = _sampled_vs_continuous(paper_dir, ref, paper_run)
    assert errs[1000.0] < 3e-2                                   # measured 9.4e-5
    assert errs[5000.0] < 5e-3                                   # measured 5.9e-5 (over its 27 s; 3.2e-5 at 10 kHz)
    assert errs[5000.0] < errs[1000.0]
    for rate in conv:
        assert abs(conv[rate] - ref.summary["convergence_time"]) < 0.02 * ref.summary["convergence_time"]


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_sampled_data_at_the_longest_control_period(paper_dir, paper_run, case):
    """Controllers at 100 Hz (10 ms periods, the longest of the range; physics at 1 kHz) integrate their
    stiff observers stably from t = 0 on mujoco: the static protocol of case 1 (rho = 32: its stiff start
    needs substeps of 0.15 us, 2**16 to a period; with 2**12 it stopped at t = 0) and the adaptive one of
    case 2 converge within 2 % of the continuous reference's time (measured 24.61 s vs 24.40 s and
    24.68 s vs 24.66 s) and stay within 3e-2 of it (2.1e-3, 1.8e-3); in case 2 alpha_i - b_i never drops
    below 0 (Lemma 4)."""
    from dacdr.metrics import convergence_time, stacked_error
    ref = paper_run(case, "linear")
    doc = _doc(paper_dir, case)
    doc["experiment"].update(physics_rate=1000.0, control_rate=100.0)
    out, info = simulate(_setup(doc, plant="mujoco"))
    assert np.all(np.isfinite(out["x"])) and info["diverged"] is None
    assert _pos_rel(out["x"], ref.x) < 3e-2
    conv = convergence_time(out["t"], stacked_error(out["xi"]), 1e-3)
    assert abs(conv - ref.summary["convergence_time"]) < 0.02 * ref.summary["convergence_time"]
    if case == "case2":
        assert np.min(out["alpha"] - out["b"]) >= -1e-9


def test_sampled_data_error_is_first_order_in_the_period_from_t0(paper_dir):
    """The sampled-data requirement as accepted (docs/validation.md explains the stiff
    start), with the test below.  From t = 0 on mujoco (the first 1 s of case 2), the sampled-data error
    to the continuous reference halves with the period once the period is short against the
    observers' fast modes: 10 kHz -> 20 kHz shrinks 1.9-2.1x (measured 1.96x; zero-order hold
    is first order, so not 4x either), error x rate 6.1e-3 and 6.2e-3.  At 1 kHz the error
    (2.65e-3) is below that line (6.2e-3 at 1 ms), which is why 1 -> 10 kHz gives only 4.4x."""
    doc = _doc(paper_dir, "case2")
    doc["experiment"].update(duration=1.0, log_rate=100.0)
    ref, _ = simulate(_setup(doc, plant="linear"))
    errs = {}
    for rate in (1000.0, 10000.0, 20000.0):
        doc["experiment"].update(physics_rate=rate, control_rate=rate)
        out, _ = simulate(_setup(doc, plant="mujoco"))
        np.testing.assert_array_equal(out["x"][0], ref["x"][0])
        errs[rate] = _pos_rel(out["x"], ref["x"])
    assert 1.9 <= errs[10000.0] / errs[20000.0] <= 2.1
    assert errs[1000.0] < 20.0 * errs[20000.0]                   # 1 kHz below the first-order line


def test_sampled_data_error_proportional_to_period_past_the_first_periods(paper_dir):
    """Case 2 restarted from the continuous reference's state at t = 10 ms (x, theta, z, d, alpha, b of every
    agent): from there the mujoco run's error to the continuous reference shrinks at least 10x from 1 kHz to
    10 kHz (measured 1.98e-3 -> 1.76e-4, 11.2x; the same from 2 ms, 50 ms and 100 ms, and 1.95-2.1x per doubling
    from 1 to 20 kHz).  What is not proportional in the run from t = 0 is made in its first 2 ms, the stiff
    collapse of the random theta_i(0) onto the observers' coupled fast manifold, which the continuous
    reference makes within microseconds and a sampled controller with neighbours' theta_j held per period
    makes over its first periods."""
    doc = _doc(paper_dir, "case2")
    doc["experiment"].update(duration=0.01, log_rate=100.0)
    setup0 = _setup(doc, plant="linear")
    r0, _ = simulate(setup0)
    assert r0["t"][-1] == pytest.approx(0.01)
    later = _doc(paper_dir, "case2")
    later["initial"] = initial_from_log(setup0, r0)
    later["experiment"].update(duration=3.0, log_rate=100.0)
    ref, _ = simulate(_setup(later, plant="linear"))
    errs = {}
    for rate in (1000.0, 10000.0):
        later["experiment"].update(physics_rate=rate, control_rate=rate)
        out, _ = simulate(_setup(later, plant="mujoco"))
        np.testing.assert_array_equal(out["x"][0], ref["x"][0])              # from the same state
        errs[rate] = _pos_rel(out["x"], ref["x"])
    assert errs[1000.0] < 3e-2
    assert errs[10000.0] <= errs[1000.0] / 10.0


def test_sampled_dhat_estimates_the_disturbance_half_a_period_ahead(paper_run):
    """On a sampled plant the held input of a period meets the disturbance over the whole period:
    to first order its value at the period's middle, which the disturbance observer (7) estimates.
    Case 2 on mujoco at 1 kHz, past t = 35 s: |dhat - d| is the first-order floor
    max_i |d_i| w_i T / 2 to 1 % (measured 4.1433e-3 against 4.1436e-3), and d taken half a period
    ahead through its own exosystem (exp(S T/2) d) removes it (1.8e-6); on the continuous
    reference the same case has no such floor (|dhat - d| 2.0e-6)."""
    from scipy.linalg import expm
    run, ref = paper_run("case2", "mujoco"), paper_run("case2", "linear")
    omega = np.asarray(run.config["disturbance"]["omega"], float)
    T = 1.0 / run.config["experiment"]["control_rate"]
    late = run.t >= 35.0
    d, dhat = run.d[late], run.dhat[late]
    ahead = np.stack([d[:, k] @ expm(np.array([[0.0, w], [-w, 0.0]]) * T / 2).T for k, w in enumerate(omega)], axis=1)
    floor = float(np.max(np.linalg.norm(d, axis=2).max(axis=0) * omega * T / 2))
    assert abs(np.abs(dhat - d).max() - floor) < 0.01 * floor, (np.abs(dhat - d).max(), floor)
    assert np.abs(dhat - ahead).max() < 1e-3 * floor
    assert np.abs(ref.dhat[ref.t >= 35.0] - ref.d[ref.t >= 35.0]).max() < 1e-3 * floor
