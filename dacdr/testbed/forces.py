"""The forces applied at every RK4 stage, compiled (numba).

MuJoCo calls the control callback at each of the four RK4 stages of a step with that
stage's time and state; the callback calls :func:`stage_forces` once, which writes every
spacecraft's wrench at its centre of mass as the generalised force of its free joint
(``qfrc_applied``): the world-frame force on the three translational dofs and the
body-frame torque on the three rotational ones (MuJoCo's free-joint rotational dofs are
body-frame axes, and the centre of mass is at the joint: checked when the plant is built).
That is exactly what ``xfrc_applied`` at the centre of mass maps to, without MuJoCo's
per-body Jacobian products (measured at 1000 spacecraft: 4.6 ms a step through
``xfrc_applied``, 3.4 ms through ``qfrc_applied``, 2.9 ms with no force). The wrench:

* ``m (A1 p + A2 v)``: the Hill-frame terms of A (gravity gradient and Coriolis),
* ``m E_a d_i(t)`` for followers, with ``d_i(t) = Re(V_i (exp(lambda_i t) * c_i))`` the exact
  exosystem solution (:class:`dacdr.disturbance.HarmonicDisturbance`) at the stage time,
* the held body-frame thrust rotated to the world frame by the stage attitude,
* the attitude controller's torque (body frame): PD on the attitude error to the Hill frame.

One compiled call per stage instead of some twenty numpy calls keeps the per-stage cost
at a few microseconds plus a few nanoseconds per spacecraft.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["stage_forces", "command_thrust", "max_tilt"]


@njit(cache=True, error_model="numpy")
def _unit_quat(qpos, p0):
    """The free joint's attitude (w, x, y, z) at qpos[p0 + 3:p0 + 7], normalised."""
    w, x, y, z = qpos[p0 + 3], qpos[p0 + 4], qpos[p0 + 5], qpos[p0 + 6]
    nq = np.sqrt(w * w + x * x + y * y + z * z)
    return w / nq, x / nq, y / nq, z / nq


@njit(cache=True, error_model="numpy")
def _rotation(w, x, y, z):
    """Entries R00, R01, ..., R22 of the rotation (body -> world) of a unit quaternion."""
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


@njit(cache=True, error_model="numpy")
def stage_forces(qpos, qvel, qfrc, t, mA1, mA2, mEa, drow, V, lam, c, f_thr, tau_thr, kp, kd):
    """Write the stage forces of every spacecraft into ``qfrc`` (6 k,).

    qpos (7 k,), qvel (6 k,), qfrc (6 k,): free joints in agent order; ``drow[i]``: agent i's row in the disturbance (-1 for leaders); f_thr, tau_thr (k, 3):
    held body-frame thrust force and torque; kp, kd (3,): attitude gains.
    """
    k = f_thr.shape[0]
    s = lam.shape[1]
    d = np.empty(s)
    F = np.empty(3)
    for i in range(k):
        p0, v0 = 7 * i, 6 * i
        # Hill-frame terms
        for a in range(3):
            acc = 0.0
            for b in range(3):
                acc += mA1[a, b] * qpos[p0 + b] + mA2[a, b] * qvel[v0 + b]
            F[a] = acc
        # exact harmonic disturbance at the stage time
        r = drow[i]
        if r >= 0:
            for a in range(s):
                d[a] = 0.0
            for j in range(s):
                ph = np.exp(lam[r, j] * t) * c[r, j]
                for a in range(s):
                    d[a] += (V[r, a, j] * ph).real
            for a in range(3):
                acc = 0.0
                for j in range(s):
                    acc += mEa[a, j] * d[j]
                F[a] += acc
        w, x, y, z = _unit_quat(qpos, p0)                   # stage attitude
        sg = -1.0 if w < 0.0 else 1.0
        # attitude PD (target: identity), torque in the body frame
        tb0 = -kp[0] * 2.0 * sg * x - kd[0] * qvel[v0 + 3] + tau_thr[i, 0]
        tb1 = -kp[1] * 2.0 * sg * y - kd[1] * qvel[v0 + 4] + tau_thr[i, 1]
        tb2 = -kp[2] * 2.0 * sg * z - kd[2] * qvel[v0 + 5] + tau_thr[i, 2]
        # thrust: rotation matrix body -> world
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = _rotation(w, x, y, z)
        f0, f1, f2 = f_thr[i, 0], f_thr[i, 1], f_thr[i, 2]
        qfrc[v0 + 0] = F[0] + R00 * f0 + R01 * f1 + R02 * f2
        qfrc[v0 + 1] = F[1] + R10 * f0 + R11 * f1 + R12 * f2
        qfrc[v0 + 2] = F[2] + R20 * f0 + R21 * f1 + R22 * f2
        qfrc[v0 + 3] = tb0
        qfrc[v0 + 4] = tb1
        qfrc[v0 + 5] = tb2


@njit(cache=True, error_model="numpy")
def command_thrust(qpos, f_world, axis, r_x_axis, max_thrust, mag, f_body, tau_body):
    """Allocate world-frame desired forces (k, 3) to each spacecraft's thrusters.

    The force is rotated into the body frame by the current attitude, projected on each
    thruster's axis (12, 3); the pair facing it takes half each (no net torque), each
    saturated at ``max_thrust``.  Writes the magnitudes ``mag`` (k, 12) and the body-frame
    force and torque they make (``r_x_axis``: r_j x a_j); returns True if any saturated.
    Same allocation as :func:`dacdr.testbed.thrusters.allocate` and ``wrench``.
    """
    k = f_world.shape[0]
    nt = axis.shape[0]
    sat = False
    for i in range(k):
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = _rotation(*_unit_quat(qpos, 7 * i))
        g0, g1, g2 = f_world[i, 0], f_world[i, 1], f_world[i, 2]
        # R^T g (world -> body)
        b0 = R00 * g0 + R10 * g1 + R20 * g2
        b1 = R01 * g0 + R11 * g1 + R21 * g2
        b2 = R02 * g0 + R12 * g1 + R22 * g2
        f0 = f1 = f2 = t0 = t1 = t2 = 0.0
        for j in range(nt):
            proj = b0 * axis[j, 0] + b1 * axis[j, 1] + b2 * axis[j, 2]
            mg = 0.5 * proj if proj > 0.0 else 0.0
            if mg >= max_thrust:
                mg = max_thrust
                sat = True
            mag[i, j] = mg
            f0 += mg * axis[j, 0]
            f1 += mg * axis[j, 1]
            f2 += mg * axis[j, 2]
            t0 += mg * r_x_axis[j, 0]
            t1 += mg * r_x_axis[j, 1]
            t2 += mg * r_x_axis[j, 2]
        f_body[i, 0], f_body[i, 1], f_body[i, 2] = f0, f1, f2
        tau_body[i, 0], tau_body[i, 1], tau_body[i, 2] = t0, t1, t2
    return sat


@njit(cache=True, error_model="numpy")
def max_tilt(qpos, k):
    """Largest rotation angle (rad) of the k free bodies' attitudes from the Hill frame."""
    worst = 0.0
    for i in range(k):
        w, x, y, z = _unit_quat(qpos, 7 * i)
        v = min(np.sqrt(x * x + y * y + z * z), 1.0)
        a = 2.0 * np.arcsin(v)
        if a > worst:
            worst = a
    return worst
