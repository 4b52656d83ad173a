"""Independent oracles for relative orbital motion (pure numpy + scipy).

Nothing here imports dacdr, controllers or mujoco: these functions are the reference the
MuJoCo plant is tested against.

Units: SI throughout (m, s, rad, m^3/s^2); angles in radians.

Frames
------
Inertial: Earth-centred equatorial, z = Earth's pole (the J2 axis).

Hill frame, *project axes* (dacdr, the paper's model): (e1, e2, e3) =
(minus along-track, radial outward, orbit normal), right-handed. With textbook Hill axes
(x radial, y along-track, z normal) the map is

    q1 = -y,   q2 = x,   q3 = z          (q = P x_textbook, P = TEXTBOOK_TO_PROJECT)

and for a circular chief of mean motion n the linear model is q'' = A1 q + A2 q' with
A1 = diag(0, 3 n^2, -n^2), A2 = [[0, 2n, 0], [-2n, 0, 0], [0, 0, 0]] (`circular_linear`).

Relative velocities `qd` are always time derivatives of q taken *in the rotating Hill frame*.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

MU_EARTH = 3.986004418e14  # m^3/s^2
R_EARTH = 6378137.0  # m
J2_EARTH = 1.08262668e-3

# q_project = P @ x_textbook  (x radial, y along-track, z normal)
TEXTBOOK_TO_PROJECT = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


# ----------------------------------------------------------------------------- elements
def _rot1(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot3(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def elements_to_state(a, e, inc, raan, argp, f, mu=MU_EARTH):
    """Classical (osculating) elements to inertial position and velocity.

    a [m] semi-major axis (elliptic orbits, e < 1), e eccentricity, inc / raan / argp / f [rad]
    inclination, right ascension of the ascending node, argument of periapsis, true anomaly;
    mu [m^3/s^2]. Returns (r [m], v [m/s]), each float64 (3,), in the Earth-centred equatorial frame.
    """
    p = a * (1.0 - e * e)
    rmag = p / (1.0 + e * np.cos(f))
    r_pf = rmag * np.array([np.cos(f), np.sin(f), 0.0])
    v_pf = np.sqrt(mu / p) * np.array([-np.sin(f), e + np.cos(f), 0.0])
    R = _rot3(raan) @ _rot1(inc) @ _rot3(argp)
    return R @ r_pf, R @ v_pf


def orbit_elements(r, v, mu=MU_EARTH):
    """Inertial state (r [m], v [m/s], each (3,)) to osculating classical elements.

    Returns a dict with a [m], e, inc, raan, argp, f [rad] (angles in [0, 2 pi), inc in [0, pi]),
    plus u = argp + f (argument of latitude) and h [m^2/s]. Degenerate cases: for e < 1e-12 argp is
    set to 0 and f = u; for an equatorial orbit (inc < 1e-12) raan is set to 0 and angles are
    measured from the inertial x axis.
    """
    r = np.asarray(r, float)
    v = np.asarray(v, float)
    rmag = np.linalg.norm(r)
    hvec = np.cross(r, v)
    h = np.linalg.norm(hvec)
    energy = 0.5 * (v @ v) - mu / rmag
    a = -mu / (2.0 * energy)
    evec = np.cross(v, hvec) / mu - r / rmag
    e = np.linalg.norm(evec)
    inc = np.arccos(np.clip(hvec[2] / h, -1.0, 1.0))
    nvec = np.array([-hvec[1], hvec[0], 0.0])  # z x h, towards the ascending node
    nmag = np.linalg.norm(nvec)
    two_pi = 2.0 * np.pi
    if nmag > 1e-12 * h:
        raan = np.arctan2(nvec[1], nvec[0]) % two_pi
        nhat = nvec / nmag
    else:
        raan = 0.0
        nhat = np.array([1.0, 0.0, 0.0])
    what = hvec / h
    # argument of latitude: angle from the node line to r, in the orbit plane
    u = np.arctan2(np.cross(nhat, r) @ what, nhat @ r) % two_pi
    if e > 1e-12:
        argp = np.arctan2(np.cross(nhat, evec) @ what, nhat @ evec) % two_pi
        f = np.arctan2(np.cross(evec, r) @ what, evec @ r) % two_pi
    else:
        argp, f = 0.0, u
    return {"a": a, "e": e, "inc": inc, "raan": raan, "argp": argp, "f": f, "u": u, "h": h}


# ----------------------------------------------------------------------------- Kepler
def true_to_mean_time(f, e, n):
    """Time since periapsis [s] at true anomaly f [rad] (unwrapped: f may exceed 2 pi or be negative,
    the result is continuous and increasing in f), eccentricity e < 1, mean motion n [rad/s]."""
    f = np.asarray(f, float)
    k = np.round(f / (2.0 * np.pi))
    fr = f - 2.0 * np.pi * k
    E = 2.0 * np.arctan2(np.sqrt(1.0 - e) * np.sin(fr / 2), np.sqrt(1.0 + e) * np.cos(fr / 2))
    M = E - e * np.sin(E) + 2.0 * np.pi * k
    return M / n


def time_to_true(t, e, n):
    """True anomaly [rad] (unwrapped, continuous) at time t [s] since periapsis; inverse of
    `true_to_mean_time`. Newton on Kepler's equation to machine precision."""
    M = n * np.asarray(t, float)
    k = np.round(M / (2.0 * np.pi))
    Mr = M - 2.0 * np.pi * k
    E = Mr + e * np.sin(Mr) if e < 0.8 else np.pi * np.sign(Mr) + 0.0 * Mr
    E = np.where(Mr == 0, 0.0, E)
    for _ in range(50):
        dE = (E - e * np.sin(E) - Mr) / (1.0 - e * np.cos(E))
        E = E - dE
        if np.all(np.abs(dE) < 1e-15):
            break
    f = 2.0 * np.arctan2(np.sqrt(1.0 + e) * np.sin(E / 2), np.sqrt(1.0 - e) * np.cos(E / 2))
    return f + 2.0 * np.pi * k


# ----------------------------------------------------------------------------- dynamics
def accel(r, mu=MU_EARTH, j2=0.0, radius=R_EARTH):
    """Inertial gravitational acceleration [m/s^2] at r [m], shape (3,) or (k, 3).

    Two-body term -mu r/|r|^3 plus the J2 zonal term (z = pole):
        a_x = -1.5 J2 mu R^2 / r^5 * x (1 - 5 z^2/r^2),  a_y likewise with y,
        a_z = -1.5 J2 mu R^2 / r^5 * z (3 - 5 z^2/r^2).
    """
    r = np.asarray(r, float)
    rn = np.linalg.norm(r, axis=-1, keepdims=True)
    a = -mu * r / rn**3
    if j2:
        a = a + zonal_j2(r, mu, j2, radius)
    return a


def zonal_j2(r, mu=MU_EARTH, j2=J2_EARTH, radius=R_EARTH):
    """The J2 term of `accel` alone [m/s^2] (so that differences of it keep their digits)."""
    r = np.asarray(r, float)
    rn = np.linalg.norm(r, axis=-1, keepdims=True)
    z2 = (r[..., 2:3] / rn) ** 2
    k = -1.5 * j2 * mu * radius**2 / rn**5
    fac = np.concatenate([1.0 - 5.0 * z2, 1.0 - 5.0 * z2, 3.0 - 5.0 * z2], axis=-1)
    return k * r * fac


def drag_accel(r, v, drag):
    """Drag acceleration [m/s^2] for bodies at r, v of shape (k, 3) (non-rotating atmosphere).

    drag = {"density": rho0 [kg/m^3], "scale_height": H [m], "r_ref": r_ref [m] (radius where rho = rho0),
    "ballistic": (k,) Cd*A/m [m^2/kg]}; rho = rho0 exp(-(|r| - r_ref)/H); a = -0.5 rho B |v| v.
    """
    rn = np.linalg.norm(r, axis=-1)
    rho = drag["density"] * np.exp(-(rn - drag["r_ref"]) / drag["scale_height"])
    B = np.broadcast_to(np.asarray(drag["ballistic"], float), rn.shape)
    vn = np.linalg.norm(v, axis=-1)
    return -0.5 * (rho * B * vn)[:, None] * v


def propagate(r0, v0, t_eval, mu=MU_EARTH, j2=0.0, radius=R_EARTH, drag=None, rtol=1e-13, atol=1e-15):
    """Integrate k bodies together (one solve_ivp call, DOP853) in the inertial frame.

    r0 [m], v0 [m/s]: shape (k, 3) (or (3,) for one body); t_eval [s]: increasing times, t_eval[0]
    is the initial time. Forces: `accel` (two-body + optional J2) and optional `drag` (see
    `drag_accel`). The default atol (1e-15, m and m/s alike) is far below rtol * |y|, so only rtol
    limits the step. Integrating all bodies in one call gives them the same steps, so that
    differences between nearby bodies keep their digits.
    Returns (r, v), each of shape (len(t_eval), k, 3).
    """
    r0 = np.atleast_2d(np.asarray(r0, float))
    v0 = np.atleast_2d(np.asarray(v0, float))
    k = r0.shape[0]
    t_eval = np.asarray(t_eval, float)

    def rhs(_t, y):
        s = y.reshape(2, k, 3)
        acc = accel(s[0], mu, j2, radius)
        if drag is not None:
            acc = acc + drag_accel(s[0], s[1], drag)
        return np.concatenate([s[1].ravel(), acc.ravel()])

    y0 = np.concatenate([r0.ravel(), v0.ravel()])
    if len(t_eval) == 1 or t_eval[-1] == t_eval[0]:
        y = np.repeat(y0[:, None], len(t_eval), axis=1)
    else:
        sol = solve_ivp(rhs, (t_eval[0], t_eval[-1]), y0, method="DOP853", t_eval=t_eval, rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(sol.message)
        y = sol.y
    y = y.T.reshape(len(t_eval), 2, k, 3)
    return y[:, 0], y[:, 1]


def differential_accel(rc, d, mu=MU_EARTH, j2=0.0, radius=R_EARTH):
    """Gravity at rc + d minus gravity at rc [m/s^2] for offsets d (k, 3) from one point rc (3,),
    in the inertial frame, evaluated without cancellation: with q = d . (2 rc + d) / |rc|^2,
    |rc + d|^3 = |rc|^3 (1 + q)^(3/2), and

        -mu (rc + d) / |rc + d|^3 + mu rc / |rc|^3 = -mu / |rc + d|^3 (d - rc ((1 + q)^(3/2) - 1))

    with (1 + q)^(3/2) - 1 = expm1(1.5 log1p(q)), which keeps its digits for tiny q (Encke's
    method; the J2 term, a thousand times smaller, is differenced directly)."""
    rc = np.asarray(rc, float)
    d = np.atleast_2d(np.asarray(d, float))
    r2 = rc @ rc
    q = np.einsum("ij,ij->i", d, 2.0 * rc + d) / r2
    g = np.expm1(1.5 * np.log1p(q))
    rd3 = r2 ** 1.5 * (1.0 + q) ** 1.5
    a = -mu / rd3[:, None] * (d - rc[None, :] * g[:, None])
    if j2:
        a = a + zonal_j2(rc + d, mu, j2, radius) - zonal_j2(rc, mu, j2, radius)
    return a


def propagate_relative(rc0, vc0, d0, dv0, t_eval, mu=MU_EARTH, j2=0.0, radius=R_EARTH, drag=None,
                       rtol=1e-13, atol=1e-15):
    """The chief and k deputies in the inertial frame, the deputies as inertial offsets from the
    chief (Encke's method: a deputy's inertial position is rc + d), integrated together by
    DOP853. Direct absolute positions of bodies 7000 km from the Earth's centre carry round-off
    of about 1e-9 m per operation, which adds up to 1e-7 .. 1e-6 m over an orbit; offsets keep
    the digits of the separation. Forces as `propagate` (`differential_accel`, and `drag_accel`
    differenced). ``drag["ballistic"]``: (k + 1,) with the chief's first.
    Returns (rc, vc) of shape (T, 3) and (d, dv) of shape (T, k, 3)."""
    d0 = np.atleast_2d(np.asarray(d0, float))
    dv0 = np.atleast_2d(np.asarray(dv0, float))
    k = d0.shape[0]
    t_eval = np.asarray(t_eval, float)
    scale = np.concatenate([np.full(3, np.linalg.norm(rc0)), np.full(3, np.linalg.norm(vc0)),
                            np.full(3 * k, max(np.abs(d0).max(), 1.0)), np.full(3 * k, max(np.abs(dv0).max(), 1e-3))])

    def rhs(_t, y):
        rc, vc = y[0:3], y[3:6]
        d = y[6:6 + 3 * k].reshape(k, 3)
        dv = y[6 + 3 * k:].reshape(k, 3)
        ac = accel(rc, mu, j2, radius)
        ad = differential_accel(rc, d, mu, j2, radius)
        if drag is not None:
            B = np.asarray(drag["ballistic"], float)
            dc = drag_accel(rc[None], vc[None], {**drag, "ballistic": B[:1]})[0]
            ac = ac + dc
            ad = ad + drag_accel(rc + d, vc + dv, {**drag, "ballistic": B[1:]}) - dc
        return np.concatenate([vc, ac, dv.ravel(), ad.ravel()])

    y0 = np.concatenate([rc0, vc0, d0.ravel(), dv0.ravel()])
    sol = solve_ivp(rhs, (t_eval[0], t_eval[-1]), y0, method="DOP853", t_eval=t_eval, rtol=rtol, atol=atol * scale)
    if not sol.success:
        raise RuntimeError(sol.message)
    y = sol.y.T
    return y[:, 0:3], y[:, 3:6], y[:, 6:6 + 3 * k].reshape(-1, k, 3), y[:, 6 + 3 * k:].reshape(-1, k, 3)


# ----------------------------------------------------------------------------- Hill frame
def hill_frame(rc, vc, ac=None):
    """Hill frame of a chief at inertial rc [m], vc [m/s] with inertial acceleration ac [m/s^2]
    (None = two-body, no normal component). Batched over leading axes (..., 3).

    Returns (C, w): C (..., 3, 3) with rows the project's e1, e2, e3 in inertial coordinates
    (e1 = -e_along, e2 = e_radial, e3 = e_normal; q = C (r - rc)), and w (..., 3) the frame's
    angular velocity [rad/s] in project axes, w = (0, w_r, w_h) with w_h = |h|/|rc|^2 and
    w_r = |rc| (ac . e_n)/|h| (an out-of-plane acceleration turns the orbit plane about e_r).
    """
    rc = np.asarray(rc, float)
    vc = np.asarray(vc, float)
    rn = np.linalg.norm(rc, axis=-1, keepdims=True)
    h = np.cross(rc, vc)
    hn = np.linalg.norm(h, axis=-1, keepdims=True)
    er = rc / rn
    en = h / hn
    ea = np.cross(en, er)
    C = np.stack([-ea, er, en], axis=-2)
    w_h = hn[..., 0] / rn[..., 0] ** 2
    if ac is None:
        w_r = np.zeros_like(w_h)
    else:
        w_r = rn[..., 0] * np.sum(np.asarray(ac, float) * en, axis=-1) / hn[..., 0]
    w = np.stack([np.zeros_like(w_h), w_r, w_h], axis=-1)
    return C, w


def _frame_for(rc, vc, ac, ndim):
    """The chief's (C, w, rc, vc), each given trailing axes to broadcast against deputy arrays of
    ``ndim`` dimensions ((..., 3) or (..., k, 3))."""
    rc = np.asarray(rc, float)
    vc = np.asarray(vc, float)
    C, w = hill_frame(rc, vc, ac)
    extra = ndim - rc.ndim
    for _ in range(extra):
        C = C[..., None, :, :]
        w = w[..., None, :]
    shape = rc.shape[:-1] + (1,) * extra + (3,)
    return C, w, rc.reshape(shape), vc.reshape(shape)


def inertial_to_hill(rc, vc, ac, r, v):
    """Deputy inertial state(s) r [m], v [m/s] to Hill state (q [m], qd [m/s]) in project axes.

    q = C (r - rc), qd = C (v - vc) - w x q (derivative in the rotating frame). rc, vc, ac: (..., 3)
    (ac None = two-body); r, v: (..., 3) or (..., k, 3) for k deputies per chief.
    """
    r = np.asarray(r, float)
    v = np.asarray(v, float)
    C, w, rc_, vc_ = _frame_for(rc, vc, ac, r.ndim)
    q = np.einsum("...ij,...j->...i", C, r - rc_)
    qd = np.einsum("...ij,...j->...i", C, v - vc_) - np.cross(w, q)
    return q, qd


def hill_to_inertial(rc, vc, ac, q, qd):
    """Inverse of `inertial_to_hill`: r = rc + C^T q, v = vc + C^T (qd + w x q). Same shapes."""
    q = np.asarray(q, float)
    qd = np.asarray(qd, float)
    C, w, rc_, vc_ = _frame_for(rc, vc, ac, q.ndim)
    r = rc_ + np.einsum("...ji,...j->...i", C, q)
    v = vc_ + np.einsum("...ji,...j->...i", C, qd + np.cross(w, q))
    return r, v


# ----------------------------------------------------------------------------- linear models
def circular_linear(n):
    """Circular-chief (CW) model in project axes: (A1, A2) with q'' = A1 q + A2 q'."""
    A1 = np.diag([0.0, 3.0 * n * n, -n * n])
    A2 = np.array([[0.0, 2.0 * n, 0.0], [-2.0 * n, 0.0, 0.0], [0.0, 0.0, 0.0]])
    return A1, A2


def first_order(A1, A2):
    """6x6 matrix [[0, I], [A1, A2]] acting on [q, qd]."""
    return np.block([[np.zeros((3, 3)), np.eye(3)], [A1, A2]])


def eccentric_linear(f, e, n, mu=MU_EARTH):
    """Linearised relative dynamics about an eccentric chief at true anomaly f [rad].

    a = (mu/n^2)^(1/3), p = a (1 - e^2), r = p/(1 + e cos f), f' = sqrt(mu p)/r^2,
    r' = sqrt(mu/p) e sin f, f'' = -2 r' f'/r. Textbook axes (x radial, y along, z normal):
        A1 = [[2 mu/r^3 + f'^2, f'', 0], [-f'', f'^2 - mu/r^3, 0], [0, 0, -mu/r^3]],
        A2 = [[0, 2 f', 0], [-2 f', 0, 0], [0, 0, 0]],
    mapped to project axes by P A P^T (P = TEXTBOOK_TO_PROJECT). In project axes this is
        A1 = [[f'^2 - mu/r^3, f'', 0], [-f'', 2 mu/r^3 + f'^2, 0], [0, 0, -mu/r^3]], A2 unchanged.
    Returns (A1 [1/s^2], A2 [1/s]), 3x3 each, for q'' = A1 q + A2 q' (project axes).
    """
    a = (mu / n**2) ** (1.0 / 3.0)
    p = a * (1.0 - e * e)
    r = p / (1.0 + e * np.cos(f))
    fd = np.sqrt(mu * p) / r**2
    rd = np.sqrt(mu / p) * e * np.sin(f)
    fdd = -2.0 * rd * fd / r
    m3 = mu / r**3
    A1t = np.array([[2.0 * m3 + fd**2, fdd, 0.0], [-fdd, fd**2 - m3, 0.0], [0.0, 0.0, -m3]])
    A2t = np.array([[0.0, 2.0 * fd, 0.0], [-2.0 * fd, 0.0, 0.0], [0.0, 0.0, 0.0]])
    P = TEXTBOOK_TO_PROJECT
    return P @ A1t @ P.T, P @ A2t @ P.T


def _ya_phi(f, e, J):
    """YA fundamental matrix of the in-plane transformed system at true anomaly f, J = k^2 (t - t0).

    Rows/columns: (xt, zt, xt', zt') with xt = rho * (along-track-like coordinate), zt = rho *
    (radial-like), ' = d/df. System: xt'' = 2 zt', zt'' = 3 zt/rho - 2 xt'."""
    rho = 1.0 + e * np.cos(f)
    s, c = rho * np.sin(f), rho * np.cos(f)
    sp = np.cos(f) + e * np.cos(2.0 * f)
    cp = -(np.sin(f) + e * np.sin(2.0 * f))
    return np.array(
        [
            [1.0, -c * (1.0 + 1.0 / rho), s * (1.0 + 1.0 / rho), 3.0 * rho**2 * J],
            [0.0, s, c, 2.0 - 3.0 * e * s * J],
            [0.0, 2.0 * s, 2.0 * c - e, 3.0 * (1.0 - 2.0 * e * s * J)],
            [0.0, sp, cp, -3.0 * e * (sp * J + s / rho**2)],
        ]
    )


def _ya_phi_inv0(f0, e):
    """Closed-form inverse of `_ya_phi(f0, e, 0)` (Yamanaka & Ankersen 2002)."""
    rho = 1.0 + e * np.cos(f0)
    s, c = rho * np.sin(f0), rho * np.cos(f0)
    return (
        np.array(
            [
                [1.0 - e * e, 3.0 * e * s * (1.0 / rho + 1.0 / rho**2), -e * s * (1.0 + 1.0 / rho), 2.0 - e * c],
                [0.0, -3.0 * s * (1.0 / rho + e * e / rho**2), s * (1.0 + 1.0 / rho), c - 2.0 * e],
                [0.0, -3.0 * (c / rho + e), c * (1.0 + 1.0 / rho) + e, -s],
                [0.0, 3.0 * rho + e * e - 1.0, -rho * rho, e * s],
            ]
        )
        / (1.0 - e * e)
    )


def yamanaka_ankersen_stm(e, n, mu=MU_EARTH, f0=0.0, f=0.0):
    """Yamanaka-Ankersen state transition matrix (J. Guid. Control Dyn. 25(1), 2002).

    Linearised eccentric-chief relative motion (`eccentric_linear`) from the chief's true anomaly
    f0 to f [rad]. f is unwrapped: f - f0 may be any real number (several revolutions, or negative);
    the elapsed time follows from Kepler's equation (`true_to_mean_time`). e < 1, n [rad/s] the
    chief's mean motion; mu only fixes a = (mu/n^2)^(1/3), which the result does not depend on.

    Returns the 6x6 matrix Phi with [q(f), qd(f)] = Phi [q(f0), qd(f0)], q [m] and qd [m/s] (time
    derivatives in the rotating frame) in the project axes.

    Implementation: the project axes are, up to an overall sign that cancels in a linear map, a
    permutation of YA's axes (x along-track, y minus normal, z minus radial): x_YA = -q1,
    y_YA = -q3, z_YA = -q2. Transformation: qt = rho q, qt' = -e sin(f) q + qd/(k^2 rho), with
    rho = 1 + e cos f, k^2 = n/(1-e^2)^(3/2) (so that f-dot = k^2 rho^2), J = k^2 (t - t0).
    """
    del mu
    k2 = n / (1.0 - e * e) ** 1.5
    dt = true_to_mean_time(f, e, n) - true_to_mean_time(f0, e, n)
    J = k2 * dt

    def to_tilde(fa):
        rho = 1.0 + e * np.cos(fa)
        return np.array([[rho, 0.0], [-e * np.sin(fa), 1.0 / (k2 * rho)]])  # (q, qd) -> (qt, qt')

    T0, T1 = to_tilde(f0), to_tilde(f)
    T1inv = np.linalg.inv(T1)
    # in-plane, ordered (q1, q2, q1', q2') <-> YA (x, z, x', z')
    Tin0 = np.kron(T0, np.eye(2))
    Tin1inv = np.kron(T1inv, np.eye(2))
    inplane = Tin1inv @ _ya_phi(f, e, J) @ _ya_phi_inv0(f0, e) @ Tin0
    df = f - f0
    outplane = T1inv @ np.array([[np.cos(df), np.sin(df)], [-np.sin(df), np.cos(df)]]) @ T0
    Phi = np.zeros((6, 6))
    ip = [0, 1, 3, 4]
    Phi[np.ix_(ip, ip)] = inplane
    op = [2, 5]
    Phi[np.ix_(op, op)] = outplane
    return Phi


def cw_stm(n, t):
    """Clohessy-Wiltshire transition matrix (closed form) in project axes, acting on [q, qd]."""
    s, c = np.sin(n * t), np.cos(n * t)
    # textbook (x radial, y along, z normal) closed form
    Prr = np.array([[4 - 3 * c, 0, 0], [6 * (s - n * t), 1, 0], [0, 0, c]])
    Prv = np.array([[s / n, 2 * (1 - c) / n, 0], [2 * (c - 1) / n, (4 * s - 3 * n * t) / n, 0], [0, 0, s / n]])
    Pvr = np.array([[3 * n * s, 0, 0], [6 * n * (c - 1), 0, 0], [0, 0, -n * s]])
    Pvv = np.array([[c, 2 * s, 0], [-2 * s, 4 * c - 3, 0], [0, 0, c]])
    P = TEXTBOOK_TO_PROJECT
    blk = lambda M: P @ M @ P.T  # noqa: E731
    return np.block([[blk(Prr), blk(Prv)], [blk(Pvr), blk(Pvv)]])


# ----------------------------------------------------------------------------- invariants, J2
def jacobi_integral(q, qd, n, mu=MU_EARTH):
    """Jacobi integral [m^2/s^2] of the nonlinear relative motion about a circular chief.

    q [m], qd [m/s] in project axes (shape (..., 3)); textbook x = q2 (radial), y = -q1 (along).
    J = 1/2 |qd|^2 - n^2 (r0 x + (x^2 + y^2)/2) - mu (1/r_d - 1/r0), r0 = (mu/n^2)^(1/3),
    r_d = sqrt((r0 + x)^2 + y^2 + z^2). Conserved by two-body motion of the deputy.
    The term mu (1/r_d - 1/r0) is evaluated as mu (r0 - r_d)/(r0 r_d) with r0 - r_d computed
    without cancellation.
    """
    q = np.asarray(q, float)
    qd = np.asarray(qd, float)
    r0 = (mu / n**2) ** (1.0 / 3.0)
    x, y, z = q[..., 1], -q[..., 0], q[..., 2]
    s2 = 2.0 * r0 * x + x * x + y * y + z * z  # r_d^2 - r0^2
    rd = np.sqrt(r0 * r0 + s2)
    dr = s2 / (rd + r0)  # r_d - r0
    pot = -mu * (-dr) / (r0 * rd)  # -mu (1/r_d - 1/r0)
    return 0.5 * np.sum(qd * qd, axis=-1) - n * n * (r0 * x + 0.5 * (x * x + y * y)) + pot


def cw_integral(q, qd, n):
    """Integral of the linear CW model: 1/2 |qd|^2 - 3/2 n^2 x^2 + 1/2 n^2 z^2 (x = q2 radial)."""
    q = np.asarray(q, float)
    qd = np.asarray(qd, float)
    return 0.5 * np.sum(qd * qd, axis=-1) - 1.5 * n * n * q[..., 1] ** 2 + 0.5 * n * n * q[..., 2] ** 2


def raan_rate_j2(a, e, inc, mu=MU_EARTH, j2=J2_EARTH, radius=R_EARTH):
    """Secular J2 nodal rate [rad/s]: -(3/2) n J2 (R/p)^2 cos i, n = sqrt(mu/a^3), p = a (1 - e^2)."""
    n = np.sqrt(mu / a**3)
    p = a * (1.0 - e * e)
    return -1.5 * n * j2 * (radius / p) ** 2 * np.cos(inc)


def argp_rate_j2(a, e, inc, mu=MU_EARTH, j2=J2_EARTH, radius=R_EARTH):
    """Secular J2 rate of the argument of periapsis [rad/s]: (3/4) n J2 (R/p)^2 (5 cos^2 i - 1)."""
    n = np.sqrt(mu / a**3)
    p = a * (1.0 - e * e)
    return 0.75 * n * j2 * (radius / p) ** 2 * (5.0 * np.cos(inc) ** 2 - 1.0)
