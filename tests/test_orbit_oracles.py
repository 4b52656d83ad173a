"""The orbit oracles (tests/orbit_oracles.py) against each other and against closed forms."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from orbit_oracles import (
    J2_EARTH,
    MU_EARTH,
    R_EARTH,
    accel,
    circular_linear,
    cw_integral,
    cw_stm,
    eccentric_linear,
    elements_to_state,
    first_order,
    hill_frame,
    hill_to_inertial,
    inertial_to_hill,
    jacobi_integral,
    orbit_elements,
    propagate,
    raan_rate_j2,
    time_to_true,
    true_to_mean_time,
    yamanaka_ankersen_stm,
)

MU = MU_EARTH
A = 7.0e6
N = np.sqrt(MU / A**3)
PERIOD = 2 * np.pi / N
# nondimensional STM comparison: state [q, qd / n]
S = np.diag([1, 1, 1, 1 / N, 1 / N, 1 / N])
SI = np.diag([1, 1, 1, N, N, N])


def _nd(M):
    return S @ M @ SI


def _chief(e=0.0, f=0.2, inc=0.9, raan=0.4, argp=1.1):
    return elements_to_state(A, e, inc, raan, argp, f, MU)


# ----------------------------------------------------------------------------- elements, propagation
@pytest.mark.parametrize("el", [(A, 0.0, 0.9, 0.4, 0.0, 1.3), (A, 0.1, 0.9, 0.4, 1.1, 2.0), (8e6, 0.5, 2.0, 5.0, 4.0, 5.5)])
def test_elements_round_trip(el):
    r, v = elements_to_state(*el, MU)
    got = orbit_elements(r, v, MU)
    a, e, inc, raan, argp, f = el
    assert got["a"] == pytest.approx(a, rel=1e-12)
    assert got["e"] == pytest.approx(e, abs=1e-12)
    for key, val in (("inc", inc), ("raan", raan)):
        assert abs(np.angle(np.exp(1j * (got[key] - val)))) < 1e-12
    assert abs(np.angle(np.exp(1j * (got["u"] - argp - f)))) < 1e-12
    if e > 0:
        assert abs(np.angle(np.exp(1j * (got["f"] - f)))) < 1e-10
    r2, v2 = elements_to_state(got["a"], got["e"], got["inc"], got["raan"], got["argp"], got["f"], MU)
    assert np.abs(r2 - r).max() < 1e-8 and np.abs(v2 - v).max() < 1e-11


def test_kepler_time_true_anomaly_inverse():
    for e in (0.0, 0.1, 0.5, 0.9):
        f = np.linspace(-7.0, 20.0, 301)
        t = true_to_mean_time(f, e, N)
        assert np.all(np.diff(t) > 0)
        assert np.abs(time_to_true(t, e, N) - f).max() < 1e-11
        assert true_to_mean_time(2 * np.pi, e, N) == pytest.approx(PERIOD, rel=1e-15)


def test_two_body_orbit_closes_and_conserves_energy():
    bodies = [_chief(0.0), _chief(0.1, f=2.0), _chief(0.5, f=4.0)]
    r0 = np.array([b[0] for b in bodies])
    v0 = np.array([b[1] for b in bodies])
    t = np.linspace(0.0, PERIOD, 9)
    r, v = propagate(r0, v0, t, MU)
    assert r.shape == (9, 3, 3) and v.shape == (9, 3, 3)
    err = np.linalg.norm(r[-1] - r0, axis=-1) / np.linalg.norm(r0, axis=-1)
    assert err.max() < 1e-11, err  # measured 1.4e-13 (e = 0), 2.0e-13 (0.1), 2.4e-12 (0.5)
    en = 0.5 * np.sum(v**2, -1) - MU / np.linalg.norm(r, axis=-1)
    assert np.abs(en / en[0] - 1).max() < 1e-12  # measured 2.9e-13


def test_accel_j2_closed_form():
    r = np.array([[7e6, 0.0, 0.0], [0.0, 0.0, 7e6], [3e6, 4e6, 5e6]])
    a = accel(r, MU, J2_EARTH, R_EARTH) - accel(r, MU)
    k = 1.5 * J2_EARTH * MU * R_EARTH**2 / 7e6**4
    # (a - a_two_body loses ~5 digits to cancellation)
    assert np.allclose(a[0], [-k, 0, 0], rtol=1e-9, atol=1e-15)  # equator: extra pull inwards
    assert np.allclose(a[1], [0, 0, 2 * k], rtol=1e-9, atol=1e-15)  # pole: weaker gravity
    # J2 acceleration is the gradient of U = -mu J2 R^2 / (2 r^3) (3 z^2/r^2 - 1)
    def U(x):
        rr = np.linalg.norm(x)
        return -MU * J2_EARTH * R_EARTH**2 / (2 * rr**3) * (3 * x[2] ** 2 / rr**2 - 1)

    h = 1.0
    g = np.array([(U(r[2] + h * d) - U(r[2] - h * d)) / (2 * h) for d in np.eye(3)])
    assert np.allclose(a[2], g, rtol=1e-7)
    assert accel(r[2]).shape == (3,)


def test_drag_energy_rate():
    r0, v0 = _chief(0.0)
    drag = {"density": 1e-11, "scale_height": 60e3, "r_ref": A, "ballistic": np.array([0.02, 0.0])}
    t = np.array([0.0, 60.0])
    r, v = propagate(np.array([r0, r0]), np.array([v0, v0]), t, MU, drag=drag)
    en = 0.5 * np.sum(v**2, -1) - MU / np.linalg.norm(r, axis=-1)
    # circular orbit at r_ref: rho = rho0, dE/dt = v . a_drag = -0.5 rho B |v|^3
    expect = -0.5 * 1e-11 * 0.02 * np.linalg.norm(v0) ** 3 * 60.0
    assert (en[1, 0] - en[0, 0]) == pytest.approx(expect, rel=1e-3)
    assert abs(en[1, 1] - en[0, 1]) < 1e-12 * abs(en[0, 1])  # zero ballistic: no drag


# ----------------------------------------------------------------------------- Hill frame
def test_hill_axes_and_round_trip():
    rc, vc = _chief(0.1, f=1.0)
    ac = accel(rc, MU, J2_EARTH)
    C, w = hill_frame(rc, vc, ac)
    assert np.allclose(C @ C.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(C) == pytest.approx(1.0, abs=1e-14)  # right-handed
    # e2 radial outward, e3 along h, e1 = minus along-track (behind the chief)
    assert np.allclose(C[1], rc / np.linalg.norm(rc), atol=1e-15)
    assert np.allclose(C[2], np.cross(rc, vc) / np.linalg.norm(np.cross(rc, vc)), atol=1e-15)
    assert C[0] @ vc < 0
    r, _ = hill_to_inertial(rc, vc, ac, np.array([0.0, 10.0, 0.0]), np.zeros(3))
    assert np.linalg.norm(r) - np.linalg.norm(rc) == pytest.approx(10.0, abs=1e-8)
    # w_h is the true-anomaly rate; w_r is nonzero only with an out-of-plane force
    h = np.linalg.norm(np.cross(rc, vc))
    assert w[2] == pytest.approx(h / np.linalg.norm(rc) ** 2, rel=1e-15)
    assert w[0] == 0 and abs(w[1]) > 1e-7 and abs(hill_frame(rc, vc, accel(rc, MU))[1][1]) < 1e-15 * w[2]

    rng = np.random.default_rng(1)
    q = rng.normal(size=(5, 3)) * 100.0
    qd = rng.normal(size=(5, 3)) * 0.1
    r, v = hill_to_inertial(rc, vc, ac, q, qd)
    q2, qd2 = inertial_to_hill(rc, vc, ac, r, v)
    assert np.abs(q2 - q).max() < 1e-8 and np.abs(qd2 - qd).max() < 1e-11
    # batched over chiefs (T, 3) with deputies (T, k, 3)
    rcs, vcs = np.array([rc, rc * 1.01]), np.array([vc, vc])
    rb, vb = hill_to_inertial(rcs, vcs, None, np.array([q, q]), np.array([qd, qd]))
    q3, qd3 = inertial_to_hill(rcs, vcs, None, rb, vb)
    assert np.abs(q3 - q).max() < 1e-8 and np.abs(qd3 - qd).max() < 1e-11


def test_hill_velocity_is_the_frame_derivative_with_j2():
    """qd from inertial_to_hill equals d/dt of q (finite differences): checks w, incl. w_r under J2."""
    rc, vc = _chief(0.05, f=0.5)
    q0, qd0 = np.array([300.0, -500.0, 800.0]), np.array([0.2, -0.1, 0.3])
    rd, vd = hill_to_inertial(rc, vc, accel(rc, MU, J2_EARTH), q0, qd0)
    h = 2.0
    t = 100.0 + h * np.arange(-2, 3)
    r, v = propagate(np.array([rc, rd]), np.array([vc, vd]), np.concatenate([[0.0], t]), MU, j2=J2_EARTH)
    r, v = r[1:], v[1:]
    ac = accel(r[:, 0], MU, J2_EARTH)
    q, qd = inertial_to_hill(r[:, 0], v[:, 0], ac, r[:, 1], v[:, 1])
    dq = (q[0] - 8 * q[1] + 8 * q[3] - q[4]) / (12 * h)
    assert np.abs(dq - qd[2]).max() < 1e-8  # measured 1.4e-10 m/s
    _, qd_no_wr = inertial_to_hill(r[:, 0], v[:, 0], None, r[:, 1], v[:, 1])
    assert np.abs(dq - qd_no_wr[2]).max() > 1e-4  # the w_r term matters (1.3e-3 m/s here)


# ----------------------------------------------------------------------------- linear models
def test_eccentric_linear_reduces_to_circular():
    A1c, A2c = circular_linear(N)
    assert np.allclose(A1c, np.diag([0.0, 3 * N**2, -(N**2)]), rtol=1e-15, atol=0)
    for f in (0.0, 1.0, 4.0):
        A1, A2 = eccentric_linear(f, 0.0, N, MU)
        assert np.abs(A1 - A1c).max() <= 1e-14 * N**2  # measured 2.8e-15 (a few ulps)
        assert np.abs(A2 - A2c).max() <= 1e-14 * N


def test_eccentric_linear_is_the_jacobian_of_the_nonlinear_equations():
    """Project-axes A1, A2 against a finite-difference linearisation of the notes' nonlinear equations."""
    e, f = 0.3, 2.0
    p = A * (1 - e * e)
    rc = p / (1 + e * np.cos(f))
    fd = np.sqrt(MU * p) / rc**2
    fdd = -2 * np.sqrt(MU / p) * e * np.sin(f) * fd / rc

    def qdd(q, qd):
        rd = np.sqrt((rc + q[1]) ** 2 + q[0] ** 2 + q[2] ** 2)
        return np.array(
            [
                2 * fd * qd[1] + fdd * q[1] + fd**2 * q[0] - MU * q[0] / rd**3,
                -2 * fd * qd[0] - fdd * q[0] + fd**2 * q[1] - MU * (rc + q[1]) / rd**3 + MU / rc**2,
                -MU * q[2] / rd**3,
            ]
        )

    A1, A2 = eccentric_linear(f, e, N, MU)
    hq, hv = 1.0, 1e-3
    J1 = np.array([(qdd(hq * d, 0 * d) - qdd(-hq * d, 0 * d)) / (2 * hq) for d in np.eye(3)]).T
    J2 = np.array([(qdd(0 * d, hv * d) - qdd(0 * d, -hv * d)) / (2 * hv) for d in np.eye(3)]).T
    assert np.abs(J1 - A1).max() < 1e-6 * N**2
    assert np.abs(J2 - A2).max() < 1e-9 * N


def _direct_stm(e, f0, f1, rtol=1e-12):
    p = A * (1 - e * e)
    T = true_to_mean_time(f1, e, N) - true_to_mean_time(f0, e, N)

    def rhs(_t, y):
        A1, A2 = eccentric_linear(y[0], e, N, MU)
        r = p / (1 + e * np.cos(y[0]))
        return np.concatenate([[np.sqrt(MU * p) / r**2], (first_order(A1, A2) @ y[1:].reshape(6, 6)).ravel()])

    y0 = np.concatenate([[f0], np.eye(6).ravel()])
    sol = solve_ivp(rhs, (0.0, T), y0, method="DOP853", rtol=rtol, atol=1e-14)
    assert abs(sol.y[0, -1] - f1) < 1e-10
    return sol.y[1:, -1].reshape(6, 6), T


@pytest.mark.parametrize("e", [0.0, 0.1, 0.5])
def test_yamanaka_ankersen_against_direct_integration(e):
    f0 = 0.3
    for f1 in (f0 + 1.7, f0 + 2 * np.pi):
        Pn, _ = _direct_stm(e, f0, f1)
        P = yamanaka_ankersen_stm(e, N, MU, f0, f1)
        err = np.abs(_nd(P - Pn)).max() / np.abs(_nd(Pn)).max()
        assert err < 1e-8, err  # measured 1.0e-13 (e = 0), 5.1e-14 (0.1), 1.2e-12 (0.5) over one orbit


def test_yamanaka_ankersen_is_a_flow():
    e, f0, f1, f2 = 0.4, -0.5, 2.0, 9.0  # f2 - f0 > 1 revolution
    P01 = yamanaka_ankersen_stm(e, N, MU, f0, f1)
    P12 = yamanaka_ankersen_stm(e, N, MU, f1, f2)
    P02 = yamanaka_ankersen_stm(e, N, MU, f0, f2)
    assert np.abs(_nd(P12 @ P01 - P02)).max() < 1e-11 * np.abs(_nd(P02)).max()
    assert np.abs(_nd(yamanaka_ankersen_stm(e, N, MU, f1, f1)) - np.eye(6)).max() < 1e-14
    back = yamanaka_ankersen_stm(e, N, MU, f1, f0)
    assert np.abs(_nd(back @ P01) - np.eye(6)).max() < 1e-11


def test_yamanaka_ankersen_circular_is_clohessy_wiltshire():
    Ac = first_order(*circular_linear(N))
    for dt in (600.0, PERIOD, 2.5 * PERIOD):
        P = yamanaka_ankersen_stm(0.0, N, MU, 0.4, 0.4 + N * dt)
        assert np.abs(_nd(P - expm(Ac * dt))).max() < 1e-10  # measured 1.1e-13 (1 orbit), 7e-13 (2.5)
        assert np.abs(_nd(P - cw_stm(N, dt))).max() < 1e-12  # measured 1e-15


def test_forced_linear_motion_closed_form():
    """Notes: constant acceleration a along e1 from rest, circular linear model (project axes)."""
    a = 1e-6
    Ac = first_order(*circular_linear(N))
    for t in (300.0, 2000.0):
        M = np.block([[Ac, np.eye(6)[:, 3:4] * a], [np.zeros((1, 7))]])
        x = expm(M * t)[:6, 6]
        nt = N * t
        q1 = a / N**2 * (4 * (1 - np.cos(nt)) - 1.5 * nt**2)
        q2 = -2 * a / N**2 * (nt - np.sin(nt))
        assert np.allclose(x[:3], [q1, q2, 0.0], rtol=1e-9, atol=1e-12)


# ----------------------------------------------------------------------------- inertial truth vs linear
def _relative_truth(rc, vc, q0, qd0, t, j2=0.0):
    q0 = np.atleast_2d(q0)
    qd0 = np.atleast_2d(qd0)
    rd, vd = hill_to_inertial(rc, vc, accel(rc, MU, j2), q0, qd0)
    r, v = propagate(np.vstack([rc, rd]), np.vstack([vc, vd]), t, MU, j2=j2)
    ac = accel(r[:, 0], MU, j2)
    return inertial_to_hill(r[:, 0], v[:, 0], ac, r[:, 1:], v[:, 1:])


def test_inertial_truth_matches_cw_for_10_m():
    rc, vc = _chief(0.0)
    q0 = np.array(
        [
            [0.0, 10.0, 0.0],  # radial outward, CW drift-free: q1' = 2 n q2
            [10.0, 0.0, 0.0],  # along-track (behind the chief)
            [0.0, 0.0, 10.0],  # cross-track
            [4.0, -6.0, 7.0],  # general (drifts to ~300 m in one orbit)
        ]
    )
    qd0 = np.array([[2 * N * 10.0, 0, 0], [0, 0, 0], [0, 0, 0], [1e-3, -2e-3, 5e-3]])
    t = np.array([0.0, 600.0, PERIOD])
    q, qd = _relative_truth(rc, vc, q0, qd0, t)
    X = np.array([(expm(first_order(*circular_linear(N)) * ti) @ np.hstack([q0, qd0]).T).T for ti in t])
    dq = np.abs(q[1] - X[1, :, :3]).max()
    dv = np.abs(qd[1] - X[1, :, 3:]).max()
    assert dq < 2e-5 and dv < 1e-7, (dq, dv)  # measured 8e-6 m, 2.4e-8 m/s at 600 s
    # after one orbit the 10 m states are off by the energy-predicted along-track drift
    # (notes: -3 pi delta_a in textbook y, i.e. +3 pi delta_a in q1): 1.35e-4, 2.69e-4, 1.35e-4 m
    rd, vd = hill_to_inertial(rc, vc, None, q0[:3], qd0[:3])
    a_c = orbit_elements(rc, vc, MU)["a"]
    da = np.array([orbit_elements(rd[j], vd[j], MU)["a"] - a_c for j in range(3)])
    assert da[0] == pytest.approx(-100.0 / A, rel=1e-3) and da[1] == pytest.approx(200.0 / A, rel=1e-3)
    drift = q[2, :3, 0] - X[2, :3, 0]
    assert np.allclose(drift, 3 * np.pi * da, rtol=2e-2), (drift, 3 * np.pi * da)
    other = np.abs(q[2, :3, 1:] - X[2, :3, 1:3]).max()
    assert other < 1e-5, other
    # drift-free radial start stays on the CW ellipse
    assert q[-1, 0, 1] == pytest.approx(10.0, abs=1e-5)


def test_inertial_truth_matches_yamanaka_ankersen_eccentric():
    e, f0 = 0.1, 0.7
    rc, vc = _chief(e, f=f0)
    q0 = np.array([[0.0, 10.0, 0.0], [10.0, 0.0, 0.0], [0.0, 0.0, 10.0], [4.0, -6.0, 7.0]])
    qd0 = np.array([[2 * N * 10.0, 0, 0], [0, 0, 0], [0, 0, 0], [1e-3, -2e-3, 5e-3]])
    T = true_to_mean_time(f0 + 2 * np.pi, e, N) - true_to_mean_time(f0, e, N)
    t = np.array([0.0, 600.0, T])
    q, qd = _relative_truth(rc, vc, q0, qd0, t)
    err = []
    for i, ti in enumerate(t):
        fi = time_to_true(true_to_mean_time(f0, e, N) + ti, e, N)
        X = (yamanaka_ankersen_stm(e, N, MU, f0, fi) @ np.hstack([q0, qd0]).T).T
        err.append((np.abs(q[i] - X[:, :3]).max(1), np.abs(qd[i] - X[:, 3:]).max(1)))
    assert err[1][0].max() < 2e-5 and err[1][1].max() < 1e-7, err[1]  # measured 1.1e-5 m, 3.3e-8 m/s
    assert err[2][0][:3].max() < 1e-3, err[2]  # measured 1.9e-4 .. 3.9e-4 m after one orbit


def test_semi_major_axis_matching_is_drift_free():
    e = 0.1
    rc, vc = _chief(e, f=0.7)
    q0 = np.array([300.0, -200.0, 400.0])
    # pick the along-track speed so the deputy has the chief's energy

    def energy_gap(s):
        rd, vd = hill_to_inertial(rc, vc, None, q0, np.array([s, 0.05, 0.1]))
        return (0.5 * vd @ vd - MU / np.linalg.norm(rd)) - (0.5 * vc @ vc - MU / np.linalg.norm(rc))

    from scipy.optimize import brentq

    s = brentq(energy_gap, -5.0, 5.0, xtol=1e-14)
    qd0 = np.array([s, 0.05, 0.1])
    q, qd = _relative_truth(rc, vc, q0, qd0, np.array([0.0, PERIOD]))
    assert np.abs(q[-1, 0] - q0).max() < 1e-6  # measured 2.7e-8 m


def test_jacobi_integral_conserved_circular():
    rc, vc = _chief(0.0)
    q0 = np.array([[800.0, 500.0, -300.0]])
    qd0 = np.array([[0.3, -0.2, 0.4]])
    t = np.linspace(0.0, 3 * PERIOD, 31)
    q, qd = _relative_truth(rc, vc, q0, qd0, t)
    J = jacobi_integral(q[:, 0], qd[:, 0], N, MU)
    scale = N**2 * (A * 500.0)  # size of the terms that cancel
    assert np.abs(J - J[0]).max() < 1e-10 * scale  # measured 1.1e-14 of scale (2e-10 of |J|)
    # the CW integral is not conserved on the nonlinear motion (O(rho/r0)), but is on the linear one
    cw = cw_integral(q[:, 0], qd[:, 0], N)
    assert np.abs(cw - cw[0]).max() > 1e3 * np.abs(J - J[0]).max()
    X = np.array([expm(first_order(*circular_linear(N)) * ti) @ np.concatenate([q0[0], qd0[0]]) for ti in t])
    cwl = cw_integral(X[:, :3], X[:, 3:], N)
    assert np.abs(cwl - cwl[0]).max() < 1e-12 * abs(N**2 * 800.0**2)


# ----------------------------------------------------------------------------- J2
def test_j2_raan_drift():
    inc = 0.9
    rc, vc = elements_to_state(A, 0.0, inc, 0.3, 0.0, 0.0, MU)
    norbits = 5
    t = np.array([0.0, norbits * PERIOD])
    r, v = propagate(rc, vc, t, MU, j2=J2_EARTH)
    el = [orbit_elements(r[i, 0], v[i, 0], MU) for i in range(2)]
    measured = np.angle(np.exp(1j * (el[1]["raan"] - el[0]["raan"]))) / t[-1]
    expect = raan_rate_j2(A, 0.0, inc, MU, J2_EARTH, R_EARTH)
    assert measured == pytest.approx(expect, rel=1e-2)  # measured +0.21 % (osculating vs mean a)


def test_curtis_example_12_2_rates():
    """Curtis, Orbital Mechanics, ex. 12.2: RAAN -0.172 deg/h (argp +0.282 deg/h)."""
    from orbit_oracles import argp_rate_j2

    rp, ra = 6378e3 + 300e3, 6378e3 + 3062e3
    a, e = (rp + ra) / 2, (ra - rp) / (ra + rp)
    inc = np.radians(28.0)
    deg_h = np.degrees(1) * 3600
    assert raan_rate_j2(a, e, inc, MU, J2_EARTH, 6378e3) * deg_h == pytest.approx(-0.172, rel=1e-2)
    assert argp_rate_j2(a, e, inc, MU, J2_EARTH, 6378e3) * deg_h == pytest.approx(0.282, rel=1e-2)
