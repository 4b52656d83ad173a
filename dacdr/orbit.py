"""The exact relative orbital motion: ``[orbit]``, the chief's orbit and the forces in its Hill frame.

Theory layer (no MuJoCo): the testbed calls these compiled functions at every RK4 stage
(:mod:`dacdr.testbed.forces`); the tests call them directly.

The frame
---------
The Hill frame of the chief: origin at the chief (a virtual reference point moving on its
orbit), axes the project's (e1, e2, e3) = (minus along-track, radial outward, orbit normal)
(``../shared/notes/orbit.md``).  From the chief's inertial state (r, v) and acceleration a:
``e2 = r / |r|``, ``e3 = h / |h|`` (h = r x v), ``e1 = e2 x e3`` (minus the along-track ``e3 x e2``),
and the frame turns at ``w = (0, w_r, w_h)`` (project axes) with ``w_h = |h| / r^2`` and
``w_r = r (a . e3) / |h|`` (an acceleration out of the orbit plane, J2's, turns the plane).
A body at Hill position p and velocity p' (both in the rotating axes) accelerates as

    p'' = C (g(r + C^T p) - g(r)) + C (drag_i - drag_chief) - 2 w x p' - w' x p - w x (w x p)

with C the rotation inertial -> Hill and g the inertial gravity (two-body, plus J2); the
two-body difference is written without cancellation (Battin's f(q)), so it keeps its digits
at any separation.  For a circular chief of mean motion eta0 its Jacobian at the origin is
exactly ``dacdr.models.hill(eta0)``; for an eccentric one it is the eccentric linear model.

The chief's state is integrated alongside the bodies (the testbed gives it three slide
joints of the MuJoCo model, scaled by its initial radius), with the same force model: J2
and drag move it too, and ``w'`` comes from its exact jerk.

Rotation
--------
MuJoCo integrates each body's angular velocity relative to the (rotating) world.  The
inertial angular velocity is ``W = wb + R^T w``; Euler's law ``I W' + W x I W = tau`` in the
body axes gives the fictitious torque the rotating frame adds to what MuJoCo computes
(``wb x I wb`` is MuJoCo's own bias term):

    tau_fict = wb x I wb - W x I W - I (R^T w' - wb x R^T w)

and with ``gravity_gradient_torque`` ``tau_gg = 3 mu / |r_i|^3 (u x I u)``, u the body's
direction from the Earth's centre in its own axes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


__all__ = ["GRAVITY", "OrbitSection", "relative_acceleration", "chief_derivatives", "hill_frame",
           "rotation_torque",
           "elements_to_state", "MU_EARTH", "J2_EARTH", "R_EARTH"]

GRAVITY = ("hill", "two-body", "two-body-j2")
MU_EARTH = 3.986004418e14
J2_EARTH = 1.08262668e-3
R_EARTH = 6378137.0
#: entries of the parameter vector the compiled forces read
P_MODE, P_MU, P_J2, P_RADIUS, P_RHO0 = 0, 1, 2, 3, 4
P_H, P_RREF, P_BCHIEF, P_GG, P_SCALE = 5, 6, 7, 8, 9
N_PARAMS = 10


@dataclass(frozen=True)
class OrbitSection:
    """``[orbit]``: the chief's orbit and the force model (``gravity = "hill"``: the linear terms)."""

    gravity: str = "hill"
    mu: float = MU_EARTH
    eccentricity: float = 0.0
    true_anomaly: float = 0.0
    inclination: float = 0.0
    raan: float = 0.0
    arg_perigee: float = 0.0
    j2: float = J2_EARTH
    radius: float = R_EARTH
    density: float | None = None          # drag: kg/m^3 at the chief's initial altitude
    scale_height: float | None = None     # m
    gravity_gradient_torque: bool = True

    @property
    def exact(self) -> bool:
        """True when the plant integrates the exact relative motion (not the linear Hill terms)."""
        return self.gravity != "hill"

    @property
    def drag(self) -> bool:
        return self.density is not None and self.density > 0.0

    def semi_major_axis(self, eta0: float) -> float:
        """The chief's semi-major axis (m) from its mean motion ``eta0`` (rad/s)."""
        return (self.mu / eta0**2) ** (1.0 / 3.0)

    def chief_state(self, eta0: float):
        """The chief's inertial position and velocity (m, m/s) at t = 0 (equatorial axes)."""
        return elements_to_state(self.semi_major_axis(eta0), self.eccentricity, self.inclination, self.raan,
                                 self.arg_perigee, self.true_anomaly, self.mu)

    def params(self, eta0: float, chief_ballistic: float) -> np.ndarray:
        """The parameter vector of the compiled forces (``P_*`` entries)."""
        r0, _ = self.chief_state(eta0)
        P = np.zeros(N_PARAMS)
        P[P_MODE] = GRAVITY.index(self.gravity)
        P[P_MU] = self.mu
        P[P_J2] = self.j2 if self.gravity == "two-body-j2" else 0.0
        P[P_RADIUS] = self.radius
        P[P_RHO0] = self.density if self.drag else 0.0
        P[P_H] = self.scale_height if self.drag else 1.0
        P[P_RREF] = float(np.linalg.norm(r0))
        P[P_BCHIEF] = chief_ballistic
        P[P_GG] = 1.0 if self.gravity_gradient_torque else 0.0
        P[P_SCALE] = float(np.linalg.norm(r0))
        return P

    def to_doc(self) -> dict:
        """The ``[orbit]`` table with every value explicit (the resolved configuration's)."""
        out = {"gravity": self.gravity, "mu": self.mu, "eccentricity": self.eccentricity,
               "true_anomaly": self.true_anomaly, "inclination": self.inclination, "raan": self.raan,
               "arg_perigee": self.arg_perigee, "j2": self.j2, "radius": self.radius,
               "gravity_gradient_torque": self.gravity_gradient_torque}
        if self.density is not None:
            out["drag"] = {"density": self.density, "scale_height": self.scale_height}
        return out

    def describe(self) -> dict:
        """What ``summary.json`` says of the orbit."""
        out = {"gravity": self.gravity, "mu": self.mu, "eccentricity": self.eccentricity,
               "true_anomaly": self.true_anomaly, "inclination": self.inclination, "raan": self.raan,
               "arg_perigee": self.arg_perigee, "gravity_gradient_torque": self.gravity_gradient_torque}
        if self.gravity == "two-body-j2":
            out.update(j2=self.j2, radius=self.radius)
        if self.drag:
            out["drag"] = {"density": self.density, "scale_height": self.scale_height}
        return out


def elements_to_state(a, e, inc, raan, argp, f, mu):
    """Inertial position and velocity (m, m/s; equatorial axes, z the pole) from classical elements."""
    p = a * (1.0 - e * e)
    r = p / (1.0 + e * math.cos(f))
    rp = np.array([r * math.cos(f), r * math.sin(f), 0.0])
    vp = math.sqrt(mu / p) * np.array([-math.sin(f), e + math.cos(f), 0.0])
    cO, sO, ci, si, cw, sw = math.cos(raan), math.sin(raan), math.cos(inc), math.sin(inc), math.cos(argp), math.sin(argp)
    Q = np.array([[cO * cw - sO * sw * ci, -cO * sw - sO * cw * ci, sO * si],
                  [sO * cw + cO * sw * ci, -sO * sw + cO * cw * ci, -cO * si],
                  [sw * si, cw * si, ci]])
    return Q @ rp, Q @ vp


# ----------------------------------------------------------------------------- compiled forces
@njit(cache=True, error_model="numpy", inline="always")
def _gravity_j2(x, y, z, P):
    """J2's inertial acceleration at (x, y, z) (zero when P[P_J2] = 0)."""
    return _gravity_j2_at(x, y, z, math.sqrt(x * x + y * y + z * z), P)


@njit(cache=True, error_model="numpy", inline="always")
def _gravity_j2_at(x, y, z, r, P):
    """:func:`_gravity_j2` with the distance r = |(x, y, z)| known."""
    if P[P_J2] == 0.0:
        return 0.0, 0.0, 0.0
    r2 = r * r
    k = -1.5 * P[P_J2] * P[P_MU] * P[P_RADIUS] * P[P_RADIUS] / (r2 * r2 * r)
    s = 5.0 * z * z / r2
    return k * x * (1.0 - s), k * y * (1.0 - s), k * z * (3.0 - s)


@njit(cache=True, error_model="numpy", inline="always")
def _drag(x, y, z, vx, vy, vz, P, B):
    """Drag acceleration of ballistic coefficient B = Cd A / m (m^2/kg) in a still exponential atmosphere."""
    return _drag_at(math.sqrt(x * x + y * y + z * z), vx, vy, vz, P, B)


@njit(cache=True, error_model="numpy", inline="always")
def _drag_at(r, vx, vy, vz, P, B):
    """:func:`_drag` at distance r from the Earth's centre."""
    if P[P_RHO0] == 0.0 or B == 0.0:
        return 0.0, 0.0, 0.0
    c = -0.5 * P[P_RHO0] * math.exp(-(r - P[P_RREF]) / P[P_H]) * B * math.sqrt(vx * vx + vy * vy + vz * vz)
    return c * vx, c * vy, c * vz


@njit(cache=True, error_model="numpy")
def chief_derivatives(rc, vc, P):
    """The chief's inertial acceleration and jerk (two-body, J2, drag), and the part of the
    acceleration beyond two-body (J2 and drag: what each body's differential J2 and drag
    subtract), each (3,)."""
    x, y, z = rc[0], rc[1], rc[2]
    vx, vy, vz = vc[0], vc[1], vc[2]
    r2 = x * x + y * y + z * z
    r = math.sqrt(r2)
    u = x * vx + y * vy + z * vz
    g = -P[P_MU] / (r2 * r)
    jx, jy, jz = _gravity_j2(x, y, z, P)
    dx, dy, dz = _drag(x, y, z, vx, vy, vz, P, P[P_BCHIEF])
    pc = np.array([jx + dx, jy + dy, jz + dz])
    a = np.array([g * x + pc[0], g * y + pc[1], g * z + pc[2]])
    j = np.empty(3)
    j[0] = g * (vx - 3.0 * u * x / r2)
    j[1] = g * (vy - 3.0 * u * y / r2)
    j[2] = g * (vz - 3.0 * u * z / r2)
    if P[P_J2] != 0.0:
        k = -1.5 * P[P_J2] * P[P_MU] * P[P_RADIUS] * P[P_RADIUS]
        r5 = r2 * r2 * r
        s = z * z / r2
        sd = 2.0 * z * vz / r2 - 2.0 * z * z * u / (r2 * r2)
        c = -5.0 * u / (r2 * r5)
        j[0] += k * (c * x * (1.0 - 5.0 * s) + (vx * (1.0 - 5.0 * s) - 5.0 * x * sd) / r5)
        j[1] += k * (c * y * (1.0 - 5.0 * s) + (vy * (1.0 - 5.0 * s) - 5.0 * y * sd) / r5)
        j[2] += k * (c * z * (3.0 - 5.0 * s) + (vz * (3.0 - 5.0 * s) - 5.0 * z * sd) / r5)
    if P[P_RHO0] != 0.0 and P[P_BCHIEF] != 0.0:
        sp = math.sqrt(vx * vx + vy * vy + vz * vz)
        rho = P[P_RHO0] * math.exp(-(r - P[P_RREF]) / P[P_H])
        rhod = -rho * (u / r) / P[P_H]
        va = (vx * a[0] + vy * a[1] + vz * a[2]) / sp
        c = -0.5 * P[P_BCHIEF]
        j[0] += c * (rhod * sp * vx + rho * va * vx + rho * sp * a[0])
        j[1] += c * (rhod * sp * vy + rho * va * vy + rho * sp * a[1])
        j[2] += c * (rhod * sp * vz + rho * va * vz + rho * sp * a[2])
    return a, j, pc


@njit(cache=True, error_model="numpy")
def hill_frame(rc, vc, ac, jc):
    """The Hill frame of the chief: C (3, 3) (rows e1, e2, e3 in inertial axes), its angular
    velocity w and angular acceleration wd, each (3,) in the project's axes."""
    r = math.sqrt(rc[0] ** 2 + rc[1] ** 2 + rc[2] ** 2)
    er = rc / r
    h = np.array([rc[1] * vc[2] - rc[2] * vc[1], rc[2] * vc[0] - rc[0] * vc[2], rc[0] * vc[1] - rc[1] * vc[0]])
    hn = math.sqrt(h[0] ** 2 + h[1] ** 2 + h[2] ** 2)
    en = h / hn
    ea = np.array([en[1] * er[2] - en[2] * er[1], en[2] * er[0] - en[0] * er[2], en[0] * er[1] - en[1] * er[0]])
    C = np.empty((3, 3))
    for b in range(3):                     # entry by entry: a row's slice assignment compiles numba's shape error
        C[0, b] = -ea[b]
        C[1, b] = er[b]
        C[2, b] = en[b]
    a_n = ac[0] * en[0] + ac[1] * en[1] + ac[2] * en[2]
    a_a = ac[0] * ea[0] + ac[1] * ea[1] + ac[2] * ea[2]
    rdot = vc[0] * er[0] + vc[1] * er[1] + vc[2] * er[2]
    hdot = r * a_a
    wh = hn / (r * r)
    wr = r * a_n / hn
    an_dot = jc[0] * en[0] + jc[1] * en[1] + jc[2] * en[2] - wr * a_a
    whd = hdot / (r * r) - 2.0 * hn * rdot / (r * r * r)
    wrd = (rdot * a_n + r * an_dot) / hn - r * a_n * hdot / (hn * hn)
    return C, np.array([0.0, wr, wh]), np.array([0.0, wrd, whd])


@njit(cache=True, error_model="numpy", inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True, error_model="numpy", inline="always")
def relative_acceleration(p0, p1, p2, v0, v1, v2, rc, vc, C, w, wd, P, B, pc):
    """The Hill-frame acceleration (3 floats, project axes) of a body at Hill position p and
    velocity v (rotating axes) with ballistic coefficient B; also its distance from the Earth's
    centre.  ``rc, vc``: the chief's inertial state; ``C, w, wd``: :func:`hill_frame`; ``pc``:
    the third result of :func:`chief_derivatives`."""
    r2 = rc[0] * rc[0] + rc[1] * rc[1] + rc[2] * rc[2]
    r = math.sqrt(r2)
    # the inertial offset d = C^T p and q = d . (d + 2 rc) / r^2 = (|p|^2 + 2 r p2) / r^2 (C rc = (0, r, 0))
    q = (p0 * p0 + p1 * p1 + p2 * p2 + 2.0 * r * p1) / r2
    s = math.sqrt(1.0 + q)
    F = -q * (3.0 + 3.0 * q + q * q) / (1.0 + (1.0 + q) * s)     # 1 - (1 + q)^(3/2), without cancellation
    rd = r * s
    g = -P[P_MU] / (rd * rd * rd)
    a0, a1, a2 = g * p0, g * (p1 + F * r), g * p2                 # C (g(rc + d) - g(rc))
    if P[P_J2] != 0.0 or (P[P_RHO0] != 0.0 and (B != 0.0 or P[P_BCHIEF] != 0.0)):
        dx = C[0, 0] * p0 + C[1, 0] * p1 + C[2, 0] * p2
        dy = C[0, 1] * p0 + C[1, 1] * p1 + C[2, 1] * p2
        dz = C[0, 2] * p0 + C[1, 2] * p1 + C[2, 2] * p2
        x, y, z = rc[0] + dx, rc[1] + dy, rc[2] + dz
        ex, ey, ez = -pc[0], -pc[1], -pc[2]
        if P[P_J2] != 0.0:
            jx, jy, jz = _gravity_j2_at(x, y, z, rd, P)
            ex, ey, ez = ex + jx, ey + jy, ez + jz
        if P[P_RHO0] != 0.0:
            c0, c1, c2 = _cross(w[0], w[1], w[2], p0, p1, p2)
            u0, u1, u2 = v0 + c0, v1 + c1, v2 + c2                 # inertial relative velocity, Hill axes
            vx = vc[0] + C[0, 0] * u0 + C[1, 0] * u1 + C[2, 0] * u2
            vy = vc[1] + C[0, 1] * u0 + C[1, 1] * u1 + C[2, 1] * u2
            vz = vc[2] + C[0, 2] * u0 + C[1, 2] * u1 + C[2, 2] * u2
            fx, fy, fz = _drag_at(rd, vx, vy, vz, P, B)
            ex, ey, ez = ex + fx, ey + fy, ez + fz
        a0 += C[0, 0] * ex + C[0, 1] * ey + C[0, 2] * ez
        a1 += C[1, 0] * ex + C[1, 1] * ey + C[1, 2] * ez
        a2 += C[2, 0] * ex + C[2, 1] * ey + C[2, 2] * ez
    # the frame's Coriolis, Euler and centrifugal terms
    c0, c1, c2 = _cross(w[0], w[1], w[2], v0, v1, v2)
    e0, e1, e2 = _cross(wd[0], wd[1], wd[2], p0, p1, p2)
    m0, m1, m2 = _cross(w[0], w[1], w[2], p0, p1, p2)
    n0, n1, n2 = _cross(w[0], w[1], w[2], m0, m1, m2)
    return a0 - 2.0 * c0 - e0 - n0, a1 - 2.0 * c1 - e1 - n1, a2 - 2.0 * c2 - e2 - n2, rd


@njit(cache=True, error_model="numpy", inline="always")
def rotation_torque(R, wb, w, wd, I, p0, p1, p2, r, rd, mu, gg):
    """The fictitious torque of the rotating frame plus, when ``gg``, the gravity-gradient torque
    (body axes, 3 floats) on a body of principal inertia I (3,) with attitude R (body -> Hill,
    3 x 3), angular velocity wb (3,) relative to the Hill frame (body axes), at Hill position p,
    ``r`` the chief's radius and ``rd`` the body's."""
    # the frame's rate and acceleration in body axes: R^T w, R^T wd
    f0 = R[0, 0] * w[0] + R[1, 0] * w[1] + R[2, 0] * w[2]
    f1 = R[0, 1] * w[0] + R[1, 1] * w[1] + R[2, 1] * w[2]
    f2 = R[0, 2] * w[0] + R[1, 2] * w[1] + R[2, 2] * w[2]
    g0 = R[0, 0] * wd[0] + R[1, 0] * wd[1] + R[2, 0] * wd[2]
    g1 = R[0, 1] * wd[0] + R[1, 1] * wd[1] + R[2, 1] * wd[2]
    g2 = R[0, 2] * wd[0] + R[1, 2] * wd[1] + R[2, 2] * wd[2]
    W0, W1, W2 = wb[0] + f0, wb[1] + f1, wb[2] + f2
    b0, b1, b2 = _cross(wb[0], wb[1], wb[2], I[0] * wb[0], I[1] * wb[1], I[2] * wb[2])
    c0, c1, c2 = _cross(W0, W1, W2, I[0] * W0, I[1] * W1, I[2] * W2)
    k0, k1, k2 = _cross(wb[0], wb[1], wb[2], f0, f1, f2)
    t0 = b0 - c0 - I[0] * (g0 - k0)
    t1 = b1 - c1 - I[1] * (g1 - k1)
    t2 = b2 - c2 - I[2] * (g2 - k2)
    if gg:
        h0, h1, h2 = p0 / rd, (r + p1) / rd, p2 / rd            # direction from the Earth's centre, Hill axes
        u0 = R[0, 0] * h0 + R[1, 0] * h1 + R[2, 0] * h2
        u1 = R[0, 1] * h0 + R[1, 1] * h1 + R[2, 1] * h2
        u2 = R[0, 2] * h0 + R[1, 2] * h1 + R[2, 2] * h2
        s = 3.0 * mu / (rd * rd * rd)
        q0, q1, q2 = _cross(u0, u1, u2, I[0] * u0, I[1] * u1, I[2] * u2)
        t0, t1, t2 = t0 + s * q0, t1 + s * q1, t2 + s * q2
    return t0, t1, t2
