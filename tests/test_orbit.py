"""The exact relative motion of ``[orbit]`` on the mujoco plant, against independent oracles.

The oracles (tests/orbit_oracles.py: numpy and scipy only) propagate the chief and the deputies
in the inertial frame and transform to the Hill axes; the closed forms are those of
../shared/notes/orbit.md (Yamanaka-Ankersen, the CW drift, the forced drift, the Jacobi
integral, the secular J2 rates, the pitch libration).  The plant is flown free (protocol
"none", no disturbance) with mujoco.mj_step on its own model and data, the C force callback
installed, so that what is tested is the plant's forces and MuJoCo's RK4.
"""

import copy
import json
import tomllib
import warnings

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("dm_control")

import mujoco  # noqa: E402
from conftest import assert_run_refused  # noqa: E402
from orbit_oracles import (J2_EARTH, MU_EARTH, R_EARTH, accel, eccentric_linear, hill_frame,  # noqa: E402
                           hill_to_inertial, inertial_to_hill, jacobi_integral, orbit_elements, propagate_relative,
                           raan_rate_j2, time_to_true, true_to_mean_time, yamanaka_ankersen_stm)

from dacdr.cli import main  # noqa: E402
from dacdr.config import parse_experiment  # noqa: E402
from dacdr.models import hill  # noqa: E402
from dacdr.orbit import chief_derivatives, elements_to_state, hill_frame as plant_frame, relative_acceleration  # noqa: E402
from dacdr.sampled import check_rates  # noqa: E402
from dacdr.assembly import ConditionsWarning, build_setup  # noqa: E402
from dacdr.tomlio import dumps_toml  # noqa: E402

N6000 = 2 * np.pi / 6000.0          # a mean motion whose orbit is 6000 s: whole orbits in whole steps
MU = MU_EARTH
ELEMENTS = dict(true_anomaly=0.5, inclination=0.9, raan=0.2, arg_perigee=0.4)


def free_doc(x, eta0, orbit, *, rate=1.0, duration=6000.0, spacecraft=None):
    """Agent 0 a leader (at the origin: the chief), the others followers in a chain, no control."""
    n = len(x)
    doc = {"experiment": {"name": "orbit-free", "duration": float(duration), "seed": 1, "physics_rate": rate,
                          "control_rate": rate, "log_rate": rate, "plant": "mujoco"},
           "dynamics": {"model": "hill", "eta0": eta0},
           "graph": {"leaders": [0], "edges": [[i, i - 1] for i in range(1, n)]},
           "disturbance": {"omega": [1.0] * (n - 1)},
           "protocol": {"kind": "none"},
           "initial": {"x": np.asarray(x, float).tolist(), "d": {"uniform": [0.0, 0.0]}},
           "orbit": orbit}
    if spacecraft:
        doc["spacecraft"] = spacecraft
    return doc


class Flight:
    """A plant of ``doc`` flown by mj_step; ``at(t)`` steps to time t (a whole number of steps)."""

    def __init__(self, doc, native=True):
        from dacdr.plants.mujoco import MujocoPlant
        e = doc["experiment"]
        self.setup = build_setup(parse_experiment(copy.deepcopy(doc)).resolve())
        self.rate = e["physics_rate"]
        timing = check_rates(physics_rate=self.rate, control_rate=e["control_rate"], log_rate=e["log_rate"],
                             duration=e["duration"])
        self.plant = MujocoPlant(self.setup, timing, native_callback=native)
        self.native = native
        self.steps = 0

    def __enter__(self):
        self.plant.__enter__()
        from dacdr.testbed.callbacks import native_active
        assert native_active() == self.native
        return self

    def __exit__(self, *a):
        return self.plant.__exit__(*a)

    def at(self, t):
        n = int(round(t * self.rate)) - self.steps
        assert n >= 0 and abs((self.steps + n) / self.rate - t) < 1e-9
        if n:
            mujoco.mj_step(self.plant.m, self.plant.d, nstep=n)
        self.steps += n
        return self

    def states(self):
        """(k, 6): every agent's Hill state, agent order (leader 0 first)."""
        xF, xL = self.plant.measure()
        return np.vstack([xL, xF])

    def attitude(self, i):
        """(R body -> Hill, angular velocity relative to the Hill frame in body axes) of agent row i."""
        d = self.plant.d
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, d.qpos[7 * i + 3:7 * i + 7])
        return R.reshape(3, 3), d.qvel[6 * i + 3:6 * i + 6].copy()


def chief0(eta0, e, **el):
    el = {**ELEMENTS, **el}
    a = (MU / eta0**2) ** (1.0 / 3.0)
    return elements_to_state(a, e, el["inclination"], el["raan"], el["arg_perigee"], el["true_anomaly"], MU)


def oracle(x, eta0, e, times, j2=0.0, **el):
    """Hill states (T, k, 3) of the agents' initial Hill states x (k, 6) from the inertial propagation."""
    rc0, vc0 = chief0(eta0, e, **el)
    ac0 = accel(rc0, MU, j2)
    r0, v0 = hill_to_inertial(rc0, vc0, ac0, x[:, :3], x[:, 3:])
    Rc, Vc, D, DV = propagate_relative(rc0, vc0, r0 - rc0, v0 - vc0, times, MU, j2=j2)
    q = np.empty((len(times), len(x), 3))
    qd = np.empty_like(q)
    for k in range(len(times)):
        q[k], qd[k] = inertial_to_hill(Rc[k], Vc[k], accel(Rc[k], MU, j2), Rc[k] + D[k], Vc[k] + DV[k])
    return q, qd


def a_matched(eta0, e, q, direction, **el):
    """Hill velocities for positions q (k, 3) whose inertial energy equals the chief's (same
    semi-major axis): the chief's inertial velocity turned by ``direction`` (k, 3, small), rescaled."""
    rc, vc = chief0(eta0, e, **el)
    ac = accel(rc, MU)
    C, w = hill_frame(rc, vc, ac)
    a = (MU / eta0**2) ** (1.0 / 3.0)
    out = []
    for qi, di in zip(q, direction):
        r = rc + C.T @ qi
        v = vc + np.linalg.norm(vc) * (C.T @ di)
        speed = np.sqrt(MU * (2.0 / np.linalg.norm(r) - 1.0 / a))
        v = v * speed / np.linalg.norm(v)
        _, qd = inertial_to_hill(rc, vc, ac, r[None], v[None])
        out.append(qd[0])
    return np.array(out)


def separations(rng, eta0, e, seps, **el):
    """Leader at the origin; one a-matched deputy (bounded motion, of about its separation) per separation."""
    u = rng.normal(size=(len(seps), 3))
    q = u / np.linalg.norm(u, axis=1, keepdims=True) * np.asarray(seps)[:, None]
    qd = a_matched(eta0, e, q, 1e-7 * rng.normal(size=(len(seps), 3)) * np.asarray(seps)[:, None], **el)
    return np.vstack([np.zeros(6), np.hstack([q, qd])])


# ----------------------------------------------------------------------------- the inertial oracle
@pytest.mark.parametrize("gravity", ["two-body", "two-body-j2"])
@pytest.mark.parametrize("e, eta0", [(0.0, N6000), (0.1, N6000), (0.5, 4.0e-4)])
def test_free_drift_matches_the_inertial_propagation(gravity, e, eta0):
    """Over one orbit, at nine times: |error| <= max(1e-9 |rho|, 1e-7 m) at 100 m, 1 km and 10 km."""
    rng = np.random.default_rng(1)
    x = separations(rng, eta0, e, [100.0, 1e3, 1e4])
    period = 2 * np.pi / eta0
    times = np.round(np.linspace(0.0, period, 9))
    j2 = J2_EARTH if gravity == "two-body-j2" else 0.0
    q, _ = oracle(x, eta0, e, times, j2=j2)
    with Flight(free_doc(x, eta0, {"gravity": gravity, "eccentricity": e, **ELEMENTS},
                         duration=times[-1])) as f:
        got = np.array([f.at(t).states()[:, :3] for t in times])
    err = np.linalg.norm(got - q, axis=-1)
    bound = np.maximum(1e-9 * np.linalg.norm(q, axis=-1), 1e-7)
    assert np.all(err[:, 0] == 0.0)                         # the leader is the chief: it stays at the origin
    assert np.all(err <= bound), (err / bound).max()
    assert np.abs(q[:, 1:]).max() > 0.5 * np.abs(x[1:, :3]).max()     # it moved, on the scale of the separations


def test_python_and_c_force_callbacks_agree_bit_for_bit():
    """The Python force callback (a plant built with native_callback=False) runs the same
    compiled orbit forces: every state equal, J2, drag, an eccentric chief, a tumbling body."""
    n = N6000
    x = separations(np.random.default_rng(2), n, 0.1, [100.0, 1e4])
    orbit = {"gravity": "two-body-j2", "eccentricity": 0.1, **ELEMENTS, "drag": {"density": 1e-11, "scale_height": 6e4}}
    sc = {"inertia": [1.0, 2.0, 2.5], "attitude_hold": False, "drag_area": [1.0, 1.2, 0.8]}
    out = []
    for native in (True, False):
        with Flight(free_doc(x, n, orbit, rate=10.0, duration=60.0, spacecraft=sc), native=native) as f:
            f.plant.d.qvel[6 + 3:6 + 6] = [0.01, -0.004, 0.006]
            f.at(60.0)
            out.append((f.plant.d.qpos.copy(), f.plant.d.qvel.copy()))
    assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])
    assert np.abs(out[0][1][6 + 3:6 + 6] - [0.01, -0.004, 0.006]).max() > 1e-6      # the torques acted


# ----------------------------------------------------------------------------- linearisation
def _jacobian(rc, vc, P, h=1.0, hv=1e-3):
    ac, jc, pc = chief_derivatives(rc, vc, P)
    C, w, wd = plant_frame(rc, vc, ac, jc)

    def acc(p, v):
        return np.array(relative_acceleration(*p, *v, rc, vc, C, w, wd, P, 0.0, pc)[:3])

    A1, A2 = np.empty((3, 3)), np.empty((3, 3))
    z = np.zeros(3)
    for j in range(3):
        dp = np.zeros(3)
        dp[j] = h
        A1[:, j] = (acc(dp, z) - acc(-dp, z)) / (2 * h)
        dp[j] = hv
        A2[:, j] = (acc(z, dp) - acc(z, -dp)) / (2 * hv)
    return A1, A2, acc(z, z)


def _params(gravity, e, eta0, **el):
    from dacdr.config import parse_orbit
    return parse_orbit({"gravity": gravity, "eccentricity": e, **{**ELEMENTS, **el}}, eta0).params(eta0, 0.0)


@pytest.mark.parametrize("eta0", [1e-3, N6000, 1.1e-3])
def test_circular_linearisation_is_hill(eta0):
    P = _params("two-body", 0.0, eta0)
    for f in (0.0, 1.0, 4.0):
        rc, vc = chief0(eta0, 0.0, true_anomaly=f)
        A1, A2, a0 = _jacobian(rc, vc, P)
        m = hill(eta0)
        assert np.all(a0 == 0.0)
        assert np.abs(A1 - m.A[3:, :3]).max() <= 1e-12 * np.abs(m.A[3:, :3]).max()
        assert np.abs(A2 - m.A[3:, 3:]).max() <= 1e-12 * np.abs(m.A[3:, 3:]).max()


@pytest.mark.parametrize("e", [0.1, 0.3, 0.5])
def test_eccentric_linearisation_is_the_eccentric_linear_model(e):
    eta0 = 4.0e-4
    P = _params("two-body", e, eta0)
    for f in (0.0, 0.7, 2.0, 3.1, 5.0):
        rc, vc = chief0(eta0, e, true_anomaly=f)
        A1, A2, _ = _jacobian(rc, vc, P)
        B1, B2 = eccentric_linear(f, e, eta0, MU)
        assert np.abs(A1 - B1).max() <= 1e-12 * np.abs(B1).max()
        assert np.abs(A2 - B2).max() <= 1e-12 * np.abs(B2).max()


@pytest.mark.parametrize("e", [0.1, 0.5])
def test_small_motion_follows_the_yamanaka_ankersen_transition_matrix(e):
    """A micrometre from the chief the plant is linear: its state over one orbit is the YA
    transition matrix applied to the initial state, to 1e-10 relative (measured 1.2e-11 at
    e = 0.5; the nonlinear part grows with rho: 3e-10 at 10 um, 3e-8 at 1 mm, 1e-5 at 1 m)."""
    eta0 = 4.0e-4
    period = 2 * np.pi / eta0
    rng = np.random.default_rng(3)
    x = np.vstack([np.zeros(6), np.hstack([rng.normal(size=(2, 3)) * 1e-6, rng.normal(size=(2, 3)) * 1e-6 * eta0])])
    f0 = ELEMENTS["true_anomaly"]
    t0 = true_to_mean_time(f0, e, eta0)
    times = np.round(np.linspace(0.0, period, 7))
    orbit = {"gravity": "two-body", "eccentricity": e, **ELEMENTS}
    with Flight(free_doc(x, eta0, orbit, duration=times[-1])) as fl:
        for t in times:
            got = fl.at(t).states()[1:]
            f = time_to_true(t0 + t, e, eta0)
            want = (yamanaka_ankersen_stm(e, eta0, MU, f0, f) @ x[1:].T).T
            scale = np.abs(want[:, :3]).max()
            assert np.abs(got[:, :3] - want[:, :3]).max() <= 1e-10 * scale
            assert np.abs(got[:, 3:] - want[:, 3:]).max() <= 1e-10 * np.abs(want[:, 3:]).max()


# ----------------------------------------------------------------------------- linear against nonlinear
def test_hill_against_two_body_grows_as_rho_squared_and_is_the_energy_drift():
    """CW drift-free initial states (q1' = 2 n q2) at 100 m .. 10 km: after one orbit the hill
    plant is back where it started; the two-body plant has drifted along-track by +3 pi delta_a
    (project q1 = minus along-track) with delta_a from the deputy's exact energy."""
    n = N6000
    seps = np.array([100.0, 300.0, 1e3, 3e3, 1e4])
    u = np.array([0.3, 1.0, 0.4]) / np.linalg.norm([0.3, 1.0, 0.4])
    q0 = seps[:, None] * u
    qd0 = seps[:, None] * n * np.array([2 * u[1], 0.1, 0.2])          # q1' = 2 n q2: no CW drift
    x = np.vstack([np.zeros(6), np.hstack([q0, qd0])])
    got = {}
    for gravity in ("hill", "two-body"):
        orbit = {"gravity": gravity, "eccentricity": 0.0, **(ELEMENTS if gravity != "hill" else {})}   # hill has none
        with Flight(free_doc(x, n, orbit)) as f:
            got[gravity] = f.at(6000.0).states()[1:]
    diff = np.linalg.norm(got["two-body"][:, :3] - got["hill"][:, :3], axis=1)
    slope = np.polyfit(np.log(seps), np.log(diff), 1)[0]
    assert abs(slope - 2.0) <= 0.05, slope
    assert np.abs(got["hill"][:, :3] - q0).max() <= 1e-9 * seps.max()      # CW: periodic
    rc, vc = chief0(n, 0.0)
    a = (MU / n**2) ** (1.0 / 3.0)
    r, v = hill_to_inertial(rc, vc, accel(rc, MU), q0, qd0)
    energy = 0.5 * np.einsum("ij,ij->i", v, v) - MU / np.linalg.norm(r, axis=1)
    delta_a = -MU / (2 * energy) - a
    drift = got["two-body"][:, 0] - got["hill"][:, 0]
    assert np.all(np.abs(drift / (3 * np.pi * delta_a) - 1.0) <= 0.02), drift / (3 * np.pi * delta_a)


# ----------------------------------------------------------------------------- invariants
def test_jacobi_integral_is_conserved_over_five_orbits():
    n = N6000
    rng = np.random.default_rng(4)
    x = np.vstack([np.zeros(6), np.hstack([rng.normal(size=(3, 3)) * [[1e2], [1e3], [1e4]],
                                           rng.normal(size=(3, 3)) * [[1e2], [1e3], [1e4]] * n * 0.3])])
    J0 = jacobi_integral(x[1:, :3], x[1:, 3:], n, MU)
    with Flight(free_doc(x, n, {"gravity": "two-body", "eccentricity": 0.0, **ELEMENTS}, duration=30000.0)) as f:
        for t in np.arange(1, 11) * 3000.0:
            s = f.at(t).states()[1:]
            J = jacobi_integral(s[:, :3], s[:, 3:], n, MU)
            assert np.all(np.abs(J - J0) <= 1e-8 * np.abs(J0)), np.abs(J / J0 - 1)
    # the CW integral is not conserved on the nonlinear plant: it tells which model ran
    from orbit_oracles import cw_integral
    assert np.abs(cw_integral(s[:, :3], s[:, 3:], n) / cw_integral(x[1:, :3], x[1:, 3:], n) - 1).max() > 1e-6


@pytest.mark.parametrize("e", [0.0, 0.1])
def test_semi_major_axis_matched_states_repeat_after_one_orbit(e):
    n = N6000
    x = separations(np.random.default_rng(5), n, e, [100.0, 1e3, 1e4])
    with Flight(free_doc(x, n, {"gravity": "two-body", "eccentricity": e, **ELEMENTS})) as f:
        half = f.at(3000.0).states()
        end = f.at(6000.0).states()
    assert np.abs(half[1:, :3] - x[1:, :3]).max() > 10.0          # it went somewhere
    assert np.abs(end[:, :3] - x[:, :3]).max() <= 1e-6


# ----------------------------------------------------------------------------- J2 and drag
def test_j2_secular_raan_rate():
    n = N6000
    x = np.zeros((2, 6))
    periods = 5
    with Flight(free_doc(x, n, {"gravity": "two-body-j2", "eccentricity": 0.01, **ELEMENTS},
                         duration=6000.0 * periods)) as f:
        el0 = orbit_elements(*f.plant.chief_state(), MU)
        el1 = orbit_elements(*f.at(6000.0 * periods).plant.chief_state(), MU)
    rate = (el1["raan"] - el0["raan"]) / (6000.0 * periods)
    want = raan_rate_j2(el0["a"], el0["e"], el0["inc"], MU, J2_EARTH, R_EARTH)
    assert abs(rate / want - 1.0) <= 0.01, rate / want
    assert abs(want) * 6000.0 * periods > 1e-3                       # a measurable turn of the plane


def test_differential_drag_gives_the_forced_hill_drift():
    """Deputy and chief start together; the deputy's ballistic coefficient is 0.5 % larger, so it
    feels f = 1/2 rho v^2 (B_d - B_c) along +e1 (against the along-track velocity)."""
    n = N6000
    rho0, H, cd, mass = 1e-11, 6.0e4, 2.2, 100.0
    area = [1.0, 1.005]
    x = np.zeros((2, 6))
    orbit = {"gravity": "two-body", "eccentricity": 0.0, **ELEMENTS, "drag": {"density": rho0, "scale_height": H}}
    sc = {"mass": mass, "drag_area": area, "drag_coefficient": cd}
    rc, vc = chief0(n, 0.0)
    f_e1 = 0.5 * rho0 * (vc @ vc) * cd * (area[1] - area[0]) / mass
    with Flight(free_doc(x, n, orbit, spacecraft=sc)) as fl:
        for t in (1500.0, 3000.0, 6000.0):
            s = fl.at(t).states()
            nt = n * t
            q1 = f_e1 / n**2 * (4 * (1 - np.cos(nt)) - 1.5 * nt**2)
            q2 = -2 * f_e1 / n**2 * (nt - np.sin(nt))
            assert np.all(s[0] == 0.0)                               # the leader flies the chief's orbit
            assert abs(s[1, 0] / q1 - 1) <= 0.02 and abs(s[1, 1] / q2 - 1) <= 0.02, (s[1, :2], q1, q2)
    assert abs(q1) > 0.1                                             # decimetres, far above the integration error


# ----------------------------------------------------------------------------- attitude
def _inertial_momentum(f, i, inertia):
    R, wb = f.attitude(i)
    rc, vc = f.plant.chief_state()
    C, w = hill_frame(rc, vc, accel(rc, MU))
    W = wb + R.T @ w
    return C.T @ (R @ (np.asarray(inertia) * W))


TUMBLER = [1.0, 2.0, 2.5]          # an asymmetric body's principal inertia (kg m^2)


def tumbler(e):
    """One orbit of a chief and an asymmetric body at it, hold and gravity-gradient torque off, 10 Hz."""
    orbit = {"gravity": "two-body", "eccentricity": e, **ELEMENTS, "gravity_gradient_torque": False}
    return Flight(free_doc(np.zeros((2, 6)), N6000, orbit, rate=10.0,
                           spacecraft={"inertia": TUMBLER, "attitude_hold": False}))


@pytest.mark.parametrize("e", [0.0, 0.1])
def test_spinning_body_keeps_its_inertial_angular_momentum(e):
    inertia = TUMBLER
    with tumbler(e) as f:
        f.plant.d.qvel[6 + 3:6 + 6] = [0.01, -0.004, 0.006]
        mujoco.mj_forward(f.plant.m, f.plant.d)
        H0 = _inertial_momentum(f, 1, inertia)
        for t in (1000.0, 3000.0, 6000.0):
            H = _inertial_momentum(f.at(t), 1, inertia)
            assert np.linalg.norm(H - H0) <= 1e-9 * np.linalg.norm(H0), np.linalg.norm(H - H0) / np.linalg.norm(H0)
        R, wb = f.attitude(1)
        assert np.abs(wb).max() > 1e-3 and np.abs(R - np.eye(3)).max() > 0.1     # it tumbled


@pytest.mark.parametrize("e", [0.0, 0.1])
def test_body_without_inertial_rotation_turns_by_minus_the_true_anomaly(e):
    n = N6000
    f0 = ELEMENTS["true_anomaly"]
    t0 = true_to_mean_time(f0, e, n)
    with tumbler(e) as f:
        rc, vc = f.plant.chief_state()
        _, w = hill_frame(rc, vc, accel(rc, MU))
        f.plant.d.qvel[6 + 3:6 + 6] = -w                             # W = wb + R^T w = 0 (R = I)
        mujoco.mj_forward(f.plant.m, f.plant.d)
        for t in (1000.0, 2500.0, 4000.0, 6000.0):
            R, wb = f.at(t).attitude(1)
            df = time_to_true(t0 + t, e, n) - f0
            c, s = np.cos(-df), np.sin(-df)
            want = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            assert np.abs(R - want).max() <= 1e-9, np.abs(R - want).max()


def test_gravity_gradient_pitch_libration():
    """Principal axes on the Hill axes (I1 along-track, I2 radial, I3 normal), I1 > I2, tilted
    0.01 rad about the orbit normal and at rest in the Hill frame: the pitch angle oscillates at
    n sqrt(3 (I1 - I2) / I3)."""
    n = N6000
    inertia = [1.0, 0.2, 1.0]
    x = np.zeros((2, 6))
    sc = {"inertia": inertia, "attitude_hold": False}
    orbit = {"gravity": "two-body", "eccentricity": 0.0, **ELEMENTS}
    want = n * np.sqrt(3 * (inertia[0] - inertia[1]) / inertia[2])
    t_end = 18000.0
    with Flight(free_doc(x, n, orbit, rate=1.0, duration=t_end, spacecraft=sc)) as f:
        f.plant.d.qpos[7 + 3:7 + 7] = [np.cos(0.005), 0.0, 0.0, np.sin(0.005)]
        mujoco.mj_forward(f.plant.m, f.plant.d)
        ts = np.arange(0.0, t_end + 1, 10.0)
        pitch = []
        for t in ts:
            R, _ = f.at(t).attitude(1)
            pitch.append(np.arctan2(R[1, 0], R[0, 0]))
    pitch = np.array(pitch)
    assert np.abs(pitch).max() <= 0.0101 and np.abs(pitch).max() >= 0.0099     # a small libration, not a tumble
    # frequency from the zero crossings (interpolated), over about 4.6 libration periods
    s = np.sign(pitch)
    k = np.flatnonzero(s[:-1] * s[1:] < 0)
    tz = ts[k] - pitch[k] * (ts[k + 1] - ts[k]) / (pitch[k + 1] - pitch[k])
    got = np.pi / np.mean(np.diff(tz))
    assert abs(got / want - 1.0) <= 0.01, got / want
    assert len(tz) >= 8


# ----------------------------------------------------------------------------- closed loop
def _paper_on_two_body(tmp_path, paper_dir, case, e, hold):
    from dacdr.runner import run_experiment
    doc = tomllib.loads((paper_dir / f"{case}.toml").read_text())
    doc["experiment"]["plant"] = "mujoco"
    doc["orbit"] = {"gravity": "two-body", "eccentricity": e}
    doc["spacecraft"] = {"inertia": [0.1, 0.12, 0.15], "attitude_hold": hold}      # gravity-gradient torque acts
    out = tmp_path / f"{case}-{e}-{hold}"
    run_experiment(parse_experiment(doc), out, figures=False)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["gravity"] == "two-body" and summary["orbit"]["applied"] is True
    return summary


@pytest.mark.parametrize("case, e", [("case1", 0.1), ("case2", 0.0), ("case2", 0.1)])
def test_paper_cases_on_two_body(tmp_path, paper_dir, case, e):
    """The paper's case on the exact orbit (at its eta0, its own 10 m scale) converges as on the
    hill plant, and the attitude hold keeps each body within 1e-8 rad of the local Hill frame
    against the gravity-gradient torque on an asymmetric inertia and, for the eccentric chief,
    the frame's angular acceleration (measured 3.3e-9 rad)."""
    summary = _paper_on_two_body(tmp_path, paper_dir, case, e, True)
    assert summary["converged"] is True, summary
    assert summary["max_attitude_error_rad"] <= 1e-8


def test_without_the_hold_the_attitude_drifts_from_the_hill_frame(tmp_path, paper_dir):
    """The bound above is the hold's work: without it the same run leaves the Hill frame by
    over 1e-6 rad in 40 s (measured 3.6e-6: the eccentric frame's angular acceleration)."""
    summary = _paper_on_two_body(tmp_path, paper_dir, "case2", 0.1, False)
    assert summary["converged"] is True
    assert summary["max_attitude_error_rad"] >= 1e-6


def test_orbit_on_a_linear_plant_is_one_warning_and_in_the_summary(tmp_path, paper_dir, capsys):
    doc = tomllib.loads((paper_dir / "case2.toml").read_text())
    doc["orbit"] = {"gravity": "two-body-j2", "eccentricity": 0.1}
    doc["experiment"].update(plant="linear-sampled", duration=1.0)
    f = tmp_path / "orb.toml"
    f.write_text(dumps_toml(doc))
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        assert main(["run", "--no-figures", str(f), "--out", str(tmp_path / "run")]) == 0
    lines = [str(w.message) for w in said if "[orbit]" in str(w.message)]
    assert lines == ["[orbit] gravity = 'two-body-j2' applies to the mujoco plant; linear-sampled runs the linear "
                     "Hill model of dynamics.eta0 = 0.001 rad/s"], [str(w.message) for w in said]
    assert all(issubclass(w.category, ConditionsWarning) for w in said if "[orbit]" in str(w.message))
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["orbit"]["gravity"] == "two-body-j2" and summary["orbit"]["applied"] is False
    assert summary["orbit"]["eccentricity"] == 0.1
    # gravity = "hill" (the linear terms) with the keys of the exact orbit: one warning naming them
    doc["orbit"] = {"gravity": "hill", "eccentricity": 0.3, "inclination": 1.7}
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        build_setup(parse_experiment(doc).resolve())
    assert [str(w.message) for w in said if "[orbit]" in str(w.message)] == [
        "[orbit] gravity = 'hill' runs the linear Hill terms of dynamics.eta0, which have no orbit.eccentricity, "
        "orbit.inclination: those apply with gravity = 'two-body' or 'two-body-j2'"]


# ----------------------------------------------------------------------------- bad input
def _put(doc, section, **keys):
    doc = copy.deepcopy(doc)
    doc.setdefault(section, {}).update(keys)
    return doc


BAD = [
    ("eccentricity 1", lambda d: _put(d, "orbit", gravity="two-body", eccentricity=1.0),
     r"orbit.eccentricity should be in \[0, 1\) \(a closed orbit\): got 1.0"),
    ("eccentricity below 0", lambda d: _put(d, "orbit", gravity="two-body", eccentricity=-0.1),
     r"orbit.eccentricity should be in \[0, 1\) \(a closed orbit\): got -0.1"),
    ("mu 0", lambda d: _put(d, "orbit", gravity="two-body", mu=0.0), r"orbit.mu should be > 0"),
    ("mu negative", lambda d: _put(d, "orbit", gravity="two-body", mu=-3.9e14), r"orbit.mu should be > 0"),
    ("perigee below radius", lambda d: _put(d, "orbit", gravity="two-body", eccentricity=0.2),
     r"orbit: the chief's perigee a \(1 - e\) = 5\.88757e\+06 m is below orbit.radius = 6\.37814e\+06 m "
     r"\(a = 7\.35946e\+06 m from dynamics.eta0 = 0.001 rad/s, e = 0.2\): lower eta0 or the eccentricity"),
    ("unknown gravity", lambda d: _put(d, "orbit", gravity="kepler"),
     r"orbit.gravity should be one of 'hill', 'two-body', 'two-body-j2': got 'kepler'"),
    ("negative drag area", lambda d: _put(_put(d, "orbit", gravity="two-body"), "spacecraft", drag_area=-1.0),
     r"spacecraft.drag_area should be >= 0"),
    ("negative drag area of an agent", lambda d: _put(_put(d, "orbit", gravity="two-body"), "spacecraft",
                                                      drag_area=[1.0, 1.0, -0.5, 1.0, 1.0, 1.0]),
     r"spacecraft.drag_area should be >= 0: got -0.5 \(entry 2\)"),
    ("drag areas of the wrong length", lambda d: _put(_put(d, "orbit", gravity="two-body"), "spacecraft",
                                                      drag_area=[1.0, 1.0]),
     r"spacecraft.drag_area has the wrong length; expected 6"),
    ("negative density", lambda d: _put(d, "orbit", gravity="two-body", drag={"density": -1e-12, "scale_height": 6e4}),
     r"orbit.drag.density should be >= 0"),
    ("scale height 0", lambda d: _put(d, "orbit", gravity="two-body", drag={"density": 1e-12, "scale_height": 0.0}),
     r"orbit.drag.scale_height should be > 0"),
    ("unknown orbit key", lambda d: _put(d, "orbit", gravity="two-body", eccentricty=0.1),
     r"unknown key orbit.eccentricty"),
]


@pytest.mark.parametrize("label, change, match", BAD, ids=[c[0] for c in BAD])
def test_bad_orbit_exit_2_one_line_nothing_written(tmp_path, capsys, paper_dir, label, change, match):
    doc = tomllib.loads((paper_dir / "case2.toml").read_text())
    doc["experiment"]["plant"] = "mujoco"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert_run_refused(tmp_path, capsys, change(doc), match)


# ----------------------------------------------------------------------------- initial.offset
def test_initial_offset_places_the_formation_and_changes_no_linear_error(tmp_path, paper_dir):
    """``initial.offset`` adds one 6-vector to every agent's drawn x (the resolved file has it in x,
    so resolving again adds nothing); on the linear model a common offset moves every agent
    alike, so the consensus errors are those without it, to round-off of the offset."""
    from dacdr.runner import run_experiment
    doc = tomllib.loads((paper_dir / "case2.toml").read_text())
    doc["experiment"].update(plant="linear-sampled", duration=5.0)
    base = parse_experiment(copy.deepcopy(doc)).resolve()
    offset = [1e4, -2e3, 5e2, 0.5, -1.0, 0.2]
    doc["initial"]["offset"] = offset
    moved = parse_experiment(copy.deepcopy(doc)).resolve()
    x0, x1 = np.asarray(base.initial["x"]), np.asarray(moved.initial["x"])
    assert np.array_equal(x1, x0 + np.asarray(offset))
    again = parse_experiment(tomllib.loads(moved.to_toml())).resolve()
    assert np.array_equal(np.asarray(again.initial["x"]), x1) and "offset" not in tomllib.loads(moved.to_toml())["initial"]
    s = {}
    for name, exp in (("base", base), ("moved", moved)):
        run_experiment(exp, tmp_path / name, figures=False)
        s[name] = json.loads((tmp_path / name / "summary.json").read_text())
    for key in ("final_error", "max_error", "peak_control"):
        assert abs(s["moved"][key] - s["base"][key]) <= 1e-9 * 1e4, key
    assert s["moved"]["convergence_time"] == s["base"]["convergence_time"]


def test_bad_offset_exit_2(tmp_path, capsys, paper_dir):
    doc = tomllib.loads((paper_dir / "case2.toml").read_text())
    doc["initial"]["offset"] = [1.0, 2.0, 3.0]
    assert_run_refused(tmp_path, capsys, doc, r"initial.offset has the wrong shape; expected \(6\), got \(3,\)")


@pytest.mark.parametrize("name", ["scale_eccentricity", "observer_absorbs", "long_horizon"])
def test_orbit_study_runs(tmp_path, name):
    """The study's hardest point (10 km from the chief, e = 0.3, on two-body) runs, 1 s of it,
    through the campaign machinery's resolved configuration."""
    from pathlib import Path

    from dacdr.campaigns.spec import load_campaign_file
    from dacdr.runner import run_experiment
    path = Path(__file__).resolve().parents[1] / "experiments" / "orbit" / f"{name}.toml"
    runs = load_campaign_file(path).runs()
    spec = max(runs, key=lambda r: (distance_of(r.values["initial.offset"]), r.values["orbit.eccentricity"],
                                    r.values.get("orbit.gravity", "two-body") == "two-body"))
    doc = tomllib.loads(spec.toml)
    assert doc["orbit"]["gravity"] == "two-body" and doc["orbit"]["eccentricity"] == 0.3
    doc["experiment"]["duration"] = 1.0
    run_experiment(parse_experiment(doc), tmp_path / "run", figures=False)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["gravity"] == "two-body" and summary.get("diverged") is None
    assert summary["simulated_until"] == pytest.approx(1.0)


def distance_of(offset):
    return float(np.linalg.norm(np.asarray(offset, float)[:3]))
