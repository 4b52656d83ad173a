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
advance (MuJoCo reset a bad state; the plant's :meth:`~dacdr.plants.mujoco.MujocoPlant.stepped`
then says what it found).

Two loops share the period's step (:func:`_step`): :func:`run_periods` for the ideal world
(the graph's CSR products, the allocation), :func:`run_periods_with_faults` through the layers
of :mod:`dacdr.faults` (noise, delays, losses, switching, failing agents, thruster faults).
Keeping them apart keeps the fault layer out of the ideal loop's compiled code: numba compiles
every function a loop calls on its first call, and the fault layer's would more than double the
first run's compile time of a run that uses none of it.

Available where the plant's C callback is installed and the controllers are a built-in
protocol on the compiled step (static, adaptive, the [30] baseline:
:meth:`controllers.AgentController.compiled_parts`); elsewhere (a protocol of your own) the
Python loop runs every period.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from controllers import kernels
from dacdr.csr import csr_product
from dacdr.faults.actuation import cut_dead, thrust
from dacdr.faults.network import deliver, route
from dacdr.faults.sensing import sense
from dacdr.testbed.forces import command_thrust, gather_states, max_tilt, read_f64

__all__ = ["run_periods", "run_periods_with_faults", "OK", "FAILED", "STALLED", "THETA", "UNOM", "NO_MESSAGES"]

#: status of the loops: all periods done; a controller's step failed (in period ``done``: its
#: physics was stepped); MuJoCo's time did not advance in period ``done`` (stepped whole,
#: controllers included)
OK, FAILED, STALLED = 0, 1, 2
#: what followers send: theta_j, the [30] baseline's nominal inputs, nothing
THETA, UNOM, NO_MESSAGES = 0, 1, 2


@njit(cache=True, nogil=True)
def _start(qpos, qvel, foll_rows, lead_rows, L1, L2, A_FF, Q, XI, TH, INB, out_kind, CqT, CxT, lv, UN, needs_w, INBU,
           U, n_theta):
    """A period's start up to the output, in the ideal world: measure, sense (xi), communicate
    (theta and, for [30], nominal-input inboxes), output."""
    k = U.shape[0]
    xF = gather_states(qpos, qvel, foll_rows)
    xL = gather_states(qpos, qvel, lead_rows)
    csr_product(L1[0], L1[1], L1[2], xF, XI, False)
    csr_product(L2[0], L2[1], L2[2], xL, XI, True)
    for i in range(k):
        for a in range(n_theta):
            TH[i, a] = Q[i, a]
    csr_product(A_FF[0], A_FF[1], A_FF[2], TH, INB, False)
    if out_kind == 0:
        kernels.output(Q, XI, CqT, CxT, U)
    else:
        kernels.lv_output(Q, XI, lv[0], lv[1], lv[2], lv[3], lv[4], lv[5], lv[6], UN, U)
        if needs_w:
            csr_product(A_FF[0], A_FF[1], A_FF[2], UN, INBU, False)


@njit(cache=True, nogil=True)
def _start_with_faults(k, qpos, qvel, foll_rows, lead_rows, SENS, NET, DROP, payload, dead_from, Q, XI, TH, INB, DEG,
                       out_kind, CqT, CxT, lv, UN, INBU, U, n_theta):
    """A period's start up to the output through the layers of :mod:`dacdr.faults`, as the
    sampled loop makes it: the channels, sense (xi without the edges left out), communicate
    (theta or, for [30], the nominal inputs), output, the dead agents' input."""
    k_ = U.shape[0]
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


@njit(cache=True, nogil=True)
def _hold_thrust(U, foll_rows, f_world, mass, qpos, axis, r_x_axis, max_thrust, mag, f_thr, tau_thr, report):
    """Allocate the followers' inputs to thrusters and hold the thrust for the period."""
    k, m = U.shape
    for r in range(k):
        for a in range(m):
            f_world[foll_rows[r], a] = mass * U[r, a]
    if command_thrust(qpos, f_world, axis, r_x_axis, max_thrust, mag, f_thr, tau_thr):
        report[3] += 1


@njit(cache=True, nogil=True)
def _step(step_fn, job_a, job_b, n_phys, prm, Q, dt, XI, INB, INBU, DEG, store, tol, max_newton, max_split,
          split_count, iters, n_threads, chunk, qpos, time_addr, t_before, report):
    """The period's physics beside the controllers' step, and its bookkeeping; returns (status,
    the attitude error after it)."""
    k = Q.shape[0]
    splits_before = 0
    for i in range(k):
        splits_before += split_count[i]
    if n_threads == 1:
        failed = kernels.advance_serial(step_fn, job_a, job_b, n_phys, prm, Q, dt, XI, INB, INBU, DEG, store, tol,
                                        max_newton, max_split, split_count, iters)
    else:
        failed = kernels.advance_shared(step_fn, job_a, job_b, n_phys, prm, Q, dt, XI, INB, INBU, DEG, store, tol,
                                        max_newton, max_split, split_count, iters, n_threads, chunk)
    if failed >= 0:
        report[1] = FAILED
        report[2] = failed
        return FAILED, 0.0
    splits_after = 0
    for i in range(k):
        splits_after += split_count[i]
    if splits_after > splits_before:
        report[4] += 1
    tilt = max_tilt(qpos, qpos.shape[0] // 7)
    if not read_f64(time_addr) > t_before:
        report[1] = STALLED
        return STALLED, tilt
    report[0] += 1
    return OK, tilt


@njit(cache=True, nogil=True)
def _reset(report):
    report[0] = 0
    report[1] = OK
    report[2] = -1
    report[3] = 0
    report[4] = 0


@njit(cache=True, nogil=True)
def run_periods(n, step_fn, job_a, job_b, n_phys, time_addr, qpos, qvel, foll_rows, lead_rows, mass, f_world, axis,
                r_x_axis, max_thrust, thrust_mag, f_thr, tau_thr, L1, L2, A_FF, prm, Q, dt, DEG, NO_UNOM, out_kind, CqT,
                CxT, lv, needs_w, n_theta, store, tol, max_newton, max_split, split_count, iters, n_threads, chunk,
                XI0, INB0, INBU0, report):
    """Run ``n`` whole periods in the ideal world; ``report`` (int64 array of 5) gets: periods
    done, status, failed agent row (-1), periods that saturated a thruster, periods in which an
    agent split; returns the largest attitude error (rad) after any of them.  Q is advanced in
    place.  ``out_kind`` 0: the theta protocols' output ``Q CqT + XI CxT``; 1: the [30]
    baseline's (:func:`controllers.kernels.lv_output` with ``lv``), whose nominal inputs the
    neighbours receive where ``needs_w``.  ``step_fn(job_a, job_b)``, ``n_phys`` times, steps a
    period's physics.  The first period's start (measure to thrust) was made by the caller, with
    xi and the inboxes ``XI0, INB0, INBU0``: only its step runs here."""
    k = Q.shape[0]
    m = CqT.shape[1] if out_kind == 0 else lv[0].shape[0]
    XI = np.empty((k, 6))                   # xi: Hill-frame states [p, v]
    INB = np.empty((k, n_theta))
    TH = np.empty((k, n_theta))
    U = np.empty((k, m))
    UN = np.empty((k, m))                   # the [30] baseline's nominal inputs
    INBU = np.empty((k, m)) if needs_w else NO_UNOM
    worst = 0.0
    _reset(report)
    for period in range(n):
        t_before = read_f64(time_addr)
        if period == 0:
            XI[:, :] = XI0
            INB[:, :] = INB0
            if needs_w:
                INBU[:, :] = INBU0
        else:
            _start(qpos, qvel, foll_rows, lead_rows, L1, L2, A_FF, Q, XI, TH, INB, out_kind, CqT, CxT, lv, UN, needs_w,
                   INBU, U, n_theta)
            _hold_thrust(U, foll_rows, f_world, mass, qpos, axis, r_x_axis, max_thrust, thrust_mag, f_thr, tau_thr,
                         report)
        status, tilt = _step(step_fn, job_a, job_b, n_phys, prm, Q, dt, XI, INB, INBU, DEG, store, tol, max_newton,
                             max_split, split_count, iters, n_threads, chunk, qpos, time_addr, t_before, report)
        worst = max(worst, tilt)
        if status != OK:
            return worst
    return worst


@njit(cache=True, nogil=True)
def run_periods_with_faults(n, k0, step_fn, job_a, job_b, n_phys, time_addr, qpos, qvel, foll_rows, lead_rows, mass,
                            f_world, axis, r_x_axis, max_thrust, mag_cmd, f_thr, tau_thr, thr_on, h, THR, applied,
                            on_time, level, SENS, NET, DROP, payload, dead_from, prm, Q, dt, DEG, NO_UNOM, out_kind, CqT,
                            CxT, lv, needs_w, n_theta, store, tol, max_newton, max_split, split_count, iters, n_threads,
                            chunk, XI0, INB0, INBU0, DEG0, report):
    """:func:`run_periods` from period ``k0`` through the layers of :mod:`dacdr.faults`: SENS,
    NET, THR are the sensing, communication and thruster layers' arrays (advanced once a period,
    as the Python loop does; the thrusters' faults where ``thr_on``), DEG each period's degree
    of e_i (``DEG0`` the first period's, made by the caller)."""
    k = Q.shape[0]
    m = CqT.shape[1] if out_kind == 0 else lv[0].shape[0]
    XI = np.empty((k, 6))
    INB = np.zeros((k, n_theta))
    TH = np.empty((k, n_theta))
    U = np.empty((k, m))
    UN = np.empty((k, m))
    INBU = np.empty((k, m)) if needs_w else NO_UNOM
    worst = 0.0
    _reset(report)
    for period in range(n):
        t_before = read_f64(time_addr)
        if period == 0:
            XI[:, :] = XI0
            INB[:, :] = INB0
            DEG[:] = DEG0
            if needs_w:
                INBU[:, :] = INBU0
        else:
            kp = k0 + period
            _start_with_faults(kp, qpos, qvel, foll_rows, lead_rows, SENS, NET, DROP, payload, dead_from, Q, XI, TH,
                               INB, DEG, out_kind, CqT, CxT, lv, UN, INBU, U, n_theta)
            _hold_thrust(U, foll_rows, f_world, mass, qpos, axis, r_x_axis, max_thrust, mag_cmd, f_thr, tau_thr, report)
            if thr_on:
                thrust(kp, h, mag_cmd, THR, applied, on_time, level, f_thr, tau_thr)
        status, tilt = _step(step_fn, job_a, job_b, n_phys, prm, Q, dt, XI, INB, INBU, DEG, store, tol, max_newton,
                             max_split, split_count, iters, n_threads, chunk, qpos, time_addr, t_before, report)
        worst = max(worst, tilt)
        if status != OK:
            return worst
    return worst
