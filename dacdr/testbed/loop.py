"""Whole control periods of the sampled loop on the ``mujoco`` plant, compiled.

:func:`dacdr.sampled.run_sampled` makes each period from Python: measure, sense,
communicate, output, allocate thrust, step physics and controllers, bookkeeping.  At a
few followers those dozen calls (some 70 us) cost more than the physics and the
controllers together.  Between log samples nothing needs Python, so the loop starts a log
sample's period itself and hands its step, with the periods up to the next sample, to
:func:`run_periods`, which does the same in one compiled call with the same
compiled functions in the same order (the sensing, communication and actuation layers of
:mod:`dacdr.faults`, the controllers' output and step of :mod:`controllers.kernels`, the
thrust allocation, C ``mj_step`` with the C force callback): the results are bit for bit
those of the Python loop (tested).  It stops early, and says why, where the Python loop
would raise: a controller's step that fails, or a period after which MuJoCo's time did not
advance (MuJoCo reset a bad state; the plant's :meth:`~dacdr.testbed.plant.MujocoPlant.stepped`
then says what it found).

Available where the plant's C callback is installed and the controllers are a built-in
protocol on the compiled step (static, adaptive, the [30] baseline:
:meth:`controllers.AgentController.compiled_parts`); elsewhere (a protocol of your own) the
Python loop runs every period.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from controllers import kernels
from dacdr.faults.actuation import cut_dead, thrust
from dacdr.faults.network import deliver, route
from dacdr.faults.sensing import sense
from dacdr.testbed.forces import command_thrust, gather_states, max_tilt, read_f64

__all__ = ["run_periods", "OK", "FAILED", "STALLED", "THETA", "UNOM", "NO_MESSAGES"]

#: status of :func:`run_periods`: all periods done; a controller's step failed (in period
#: ``done``: its physics was stepped); MuJoCo's time did not advance in period ``done``
#: (stepped whole, controllers included)
OK, FAILED, STALLED = 0, 1, 2
#: what followers send: theta_j, the [30] baseline's nominal inputs, nothing
THETA, UNOM, NO_MESSAGES = 0, 1, 2


@njit(cache=True, nogil=True)
def _prologue(k, qpos, qvel, foll_rows, lead_rows, SENS, NET, DROP, payload, dead_from, Q, XI, TH, INB, DEG, out_kind,
              CqT, CxT, lv, UN, INBU, U, f_world, mass, axis, r_x_axis, max_thrust, mag_cmd, f_thr, tau_thr, thr_on, h,
              THR, applied, on_time, level, n_theta, report):
    """Period k's start, as the sampled loop makes it: measure, sense (xi), communicate (theta
    or, for [30], the nominal inputs), output, the dead agents' input, allocate and hold the
    thrust (with the thrusters' faults)."""
    k_, m = U.shape
    xF = gather_states(qpos, qvel, foll_rows)
    xL = gather_states(qpos, qvel, lead_rows)
    route(k, NET, DROP)
    sense(k, xF, xL, SENS, XI, DROP)
    if payload == THETA:
        for i in range(k_):
            for a in range(n_theta):
                TH[i, a] = Q[i, a]
        deliver(k, TH, NET, INB, DEG)
    if out_kind == 0:
        kernels.output(Q, XI, CqT, CxT, U)
    else:
        kernels.lv_output(Q, XI, lv[0], lv[1], lv[2], lv[3], lv[4], lv[5], lv[6], UN, U)
        if payload == UNOM:
            deliver(k, UN, NET, INBU, DEG)
    cut_dead(k, U, dead_from)
    for r in range(k_):
        for a in range(m):
            f_world[foll_rows[r], a] = mass * U[r, a]
    if command_thrust(qpos, f_world, axis, r_x_axis, max_thrust, mag_cmd, f_thr, tau_thr):
        report[3] += 1
    if thr_on:
        thrust(k, h, mag_cmd, THR, applied, on_time, level, f_thr, tau_thr)


@njit(cache=True, nogil=True)
def run_periods(n, k0, step_fn, job_a, job_b, n_phys, time_addr, qpos, qvel, foll_rows, lead_rows, mass, f_world, axis,
                r_x_axis, max_thrust, mag_cmd, f_thr, tau_thr, thr_on, h, THR, applied, on_time, level, SENS, NET,
                DROP, payload, dead_from, prm, Q, dt, DEG, NO_UNOM, out_kind, CqT, CxT, lv, needs_w, n_theta, store, tol,
                max_newton, max_split, split_count, iters, n_threads, chunk, XI0, INB0, INBU0, DEG0, report):
    """Run ``n`` whole periods from period ``k0``; ``report`` (int64 array of 5) gets: periods
    done, status, failed agent row (-1), periods that saturated a thruster, periods in which an
    agent split; returns the largest attitude error (rad) after any of them.  Q is advanced in
    place.  ``out_kind`` 0: the theta protocols' output ``Q CqT + XI CxT``; 1: the [30]
    baseline's (:func:`controllers.kernels.lv_output` with ``lv``), whose nominal inputs the
    neighbours receive where ``needs_w``.  ``step_fn(job_a, job_b)``, ``n_phys`` times, steps a
    period's physics (C ``mj_step``, or the PWM step).  The first period's start (measure to
    thrust) was made by the caller, with xi, the inboxes and the degree ``XI0, INB0, INBU0,
    DEG0``: only its step runs here.  SENS, NET, THR: the sensing, communication and thruster
    layers' arrays (:mod:`dacdr.faults`), advanced once a period as the Python loop does."""
    k = Q.shape[0]
    m = CqT.shape[1] if out_kind == 0 else lv[0].shape[0]
    XI = np.empty((k, 6))                   # xi: Hill-frame states [p, v]
    INB = np.zeros((k, n_theta))
    TH = np.empty((k, n_theta))
    U = np.empty((k, m))
    UN = np.empty((k, m))                   # the [30] baseline's nominal inputs
    INBU = np.empty((k, m)) if needs_w else NO_UNOM
    n_agents = qpos.shape[0] // 7
    worst = 0.0
    report[0] = 0
    report[1] = OK
    report[2] = -1
    report[3] = 0
    report[4] = 0
    for period in range(n):
        t_before = read_f64(time_addr)
        if period == 0:
            XI[:, :] = XI0
            INB[:, :] = INB0
            DEG[:] = DEG0
            if needs_w:
                INBU[:, :] = INBU0
        else:
            _prologue(k0 + period, qpos, qvel, foll_rows, lead_rows, SENS, NET, DROP, payload, dead_from, Q, XI, TH, INB,
                      DEG, out_kind, CqT, CxT, lv, UN, INBU, U, f_world, mass, axis, r_x_axis, max_thrust, mag_cmd,
                      f_thr, tau_thr, thr_on, h, THR, applied, on_time, level, n_theta, report)
        splits_before = 0
        for i in range(k):
            splits_before += split_count[i]
        failed = kernels.advance_shared(step_fn, job_a, job_b, n_phys, prm, Q, dt, XI, INB, INBU, DEG, store, tol,
                                        max_newton, max_split, split_count, iters, n_threads, chunk)
        if failed >= 0:
            report[1] = FAILED
            report[2] = failed
            return worst
        splits_after = 0
        for i in range(k):
            splits_after += split_count[i]
        if splits_after > splits_before:
            report[4] += 1
        tilt = max_tilt(qpos, n_agents)
        if tilt > worst:
            worst = tilt
        if not read_f64(time_addr) > t_before:
            report[1] = STALLED
            return worst
        report[0] += 1
    return worst
