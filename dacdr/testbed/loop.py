"""Whole control periods of the sampled loop on the ``mujoco`` plant, compiled.

:func:`dacdr.sampled.run_sampled` makes each period from Python: measure, sense,
communicate, output, allocate thrust, step physics and controllers, bookkeeping.  At a
few followers those dozen calls (some 70 us) cost more than the physics and the
controllers together.  Between log samples nothing needs Python, so the loop starts a log
sample's period itself and hands its step, with the periods up to the next sample, to
:func:`run_periods`, which does the same in one compiled call with the same
compiled functions in the same order (the sensing, communication and actuation layers of
:mod:`dacdr.faults`, the protocol's message, trigger and control through its C functions
(:mod:`controllers.abi`), the controllers' step of :mod:`controllers.kernels`, the
thrust allocation, C ``mj_step`` with the C force callback): the results are bit for bit
those of the Python loop (tested).  It stops early, and says why, where the Python loop
would raise: a controller's step that fails, an equation of the protocol that raises, or a
period after which MuJoCo's time did not advance (MuJoCo reset a bad state; the plant's
:meth:`~dacdr.plants.mujoco.MujocoPlant.stepped` then says what it found).

Two loops share the period's step (:func:`_step`): :func:`run_periods` for the ideal world
(the graph's CSR products, the allocation), :func:`run_periods_with_faults` through the layers
of :mod:`dacdr.faults` (noise, delays, losses, switching, failing agents, thruster faults, and
a protocol that decides when it sends).  Keeping them apart keeps the fault layer out of the
ideal loop's compiled code: numba compiles every function a loop calls on its first call, and
the fault layer's would more than double the first run's compile time of a run that uses none
of it.  Both are compiled once for every protocol: the protocol comes as addresses.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from controllers import abi, kernels
from dacdr.csr import csr_product
from dacdr.faults.actuation import cut_dead, thrust
from dacdr.faults.network import deliver, route
from dacdr.faults.sensing import sense
from dacdr.testbed.forces import command_thrust, gather_states, max_tilt, read_f64

__all__ = ["run_periods", "run_periods_with_faults", "OK", "FAILED", "STALLED", "RAISED", "work_arrays"]

#: status of the loops: all periods done; a controller's step failed (in period ``done``: its
#: physics was stepped); MuJoCo's time did not advance in period ``done`` (stepped whole,
#: controllers included); an equation of the protocol raised (report[5]: the op, report[2] the row)
OK, FAILED, STALLED, RAISED = 0, 1, 2, 3


def work_arrays(k: int, n: int, m: int, P: int) -> tuple:
    """The loops' arrays of a period, (k, ...) each: XI, M (messages), INB, E, U, SENT, ELAST.
    Kept by the caller, so that a failure can be explained from them."""
    return (np.zeros((k, n)), np.zeros((k, P)), np.zeros((k, P)), np.zeros((k, P)), np.zeros((k, m)),
            np.zeros((k, P)), np.zeros((k, P)))


@njit(cache=True, nogil=True)
def _raised(report, op, row):
    report[1] = RAISED
    report[5] = op
    report[2] = row


@njit(cache=True, nogil=True)
def _control(prm, Q, XI, M, INB, DEG, E, U, t, report):
    """e = DEG m - inbox and the inputs U of every follower; False where an equation raised."""
    fn_r, P, PC = prm[0], prm[2], prm[3]
    for i in range(Q.shape[0]):
        for a in range(M.shape[1]):
            E[i, a] = DEG[i] * M[i, a] - INB[i, a]
    row = abi.batch(fn_r, abi.CONTROL, P, PC, t, Q, XI, E, U)
    if row >= 0:
        _raised(report, abi.CONTROL, row)
        return False
    return True


@njit(cache=True, nogil=True)
def _messages(prm, Q, XI, M, t, report):
    """Every follower's message into M; False where an equation raised."""
    if M.shape[1] == 0:
        return True
    row = abi.batch(prm[0], abi.MESSAGE, prm[2], prm[3], t, Q, XI, XI, M)
    if row >= 0:
        _raised(report, abi.MESSAGE, row)
        return False
    return True


@njit(cache=True, nogil=True)
def _start(qpos, qvel, foll_rows, lead_rows, L1, L2, A_FF, prm, Q, XI, M, INB, DEG, E, U, t, report):
    """A period's start up to the output, in the ideal world: measure, sense (xi), the messages
    and their sums, output."""
    xF = gather_states(qpos, qvel, foll_rows)
    xL = gather_states(qpos, qvel, lead_rows)
    csr_product(L1[0], L1[1], L1[2], xF, XI, False)
    csr_product(L2[0], L2[1], L2[2], xL, XI, True)
    if not _messages(prm, Q, XI, M, t, report):
        return False
    if M.shape[1] > 0:
        csr_product(A_FF[0], A_FF[1], A_FF[2], M, INB, False)
    return _control(prm, Q, XI, M, INB, DEG, E, U, t, report)


@njit(cache=True, nogil=True)
def _start_with_faults(k, qpos, qvel, foll_rows, lead_rows, SENS, NET, DROP, dead_from, triggered, prm, Q, XI, M, INB,
                       DEG, E, U, SENT, ELAST, t, report):
    """A period's start up to the output through the layers of :mod:`dacdr.faults`, as the
    sampled loop makes it: the senders' triggers, the channels, sense (xi without the edges left
    out), the messages, their delivery, output, the dead agents' input."""
    xF = gather_states(qpos, qvel, foll_rows)
    xL = gather_states(qpos, qvel, lead_rows)
    fired = NET[-1]
    if triggered:
        row = abi.batch(prm[0], abi.TRIGGER, prm[2], prm[3], t, Q, SENT, ELAST, U)
        if row >= 0:
            _raised(report, abi.TRIGGER, row)
            return False
        for i in range(U.shape[0]):
            fired[i] = U[i, 0] != 0.0
    route(k, NET, DROP)
    sense(k, xF, xL, SENS, XI, DROP)
    if not _messages(prm, Q, XI, M, t, report):
        return False
    if M.shape[1] > 0:
        if triggered:
            for i in range(M.shape[0]):
                if fired[i]:
                    for a in range(M.shape[1]):
                        SENT[i, a] = M[i, a]
        deliver(k, M, NET, INB, DEG)
    if not _control(prm, Q, XI, M, INB, DEG, E, U, t, report):
        return False
    if triggered:
        for i in range(E.shape[0]):
            for a in range(E.shape[1]):
                ELAST[i, a] = E[i, a]
    cut_dead(k, U, dead_from)
    return True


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
def _step(step_fn, job_a, job_b, n_phys, prm, Q, t, dt, XI, INB, DEG, store, tol, max_newton, max_split,
          split_count, iters, n_threads, chunk, qpos, time_addr, t_before, report):
    """The period's physics beside the controllers' step, and its bookkeeping; returns (status,
    the attitude error after it)."""
    k = Q.shape[0]
    splits_before = 0
    for i in range(k):
        splits_before += split_count[i]
    if n_threads == 1:
        failed = kernels.advance_serial(step_fn, job_a, job_b, n_phys, prm, Q, t, dt, XI, INB, DEG, store, tol,
                                        max_newton, max_split, split_count, iters)
    else:
        failed = kernels.advance_shared(step_fn, job_a, job_b, n_phys, prm, Q, t, dt, XI, INB, DEG, store, tol,
                                        max_newton, max_split, split_count, iters, n_threads, chunk)
    if failed <= -2:
        _raised(report, abi.CORE, -2 - failed)
        return RAISED, 0.0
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
    report[5] = -1


@njit(cache=True, nogil=True)
def run_periods(n, k0, step_fn, job_a, job_b, n_phys, time_addr, qpos, qvel, foll_rows, lead_rows, mass, f_world, axis,
                r_x_axis, max_thrust, thrust_mag, f_thr, tau_thr, L1, L2, A_FF, prm, Q, dt, DEG, work, store, tol,
                max_newton, max_split, split_count, iters, n_threads, chunk, report):
    """Run ``n`` whole periods from period ``k0`` in the ideal world; ``report`` (int64 array of
    6) gets: periods done, status, failed agent row (-1), periods that saturated a thruster,
    periods in which an agent split, the op of an equation that raised; returns the largest
    attitude error (rad) after any of them.  Q is advanced in place.  ``work``
    (:func:`work_arrays`) holds the period's xi, messages, inboxes, e and inputs: the first
    period's start (measure to thrust) was made by the caller, with its xi and inbox in there;
    only its step runs here.  ``step_fn(job_a, job_b)``, ``n_phys`` times, steps a period's
    physics."""
    XI, M, INB, E, U, SENT, ELAST = work
    worst = 0.0
    _reset(report)
    for period in range(n):
        t_before = read_f64(time_addr)
        t = (k0 + period) * dt
        if period > 0:
            if not _start(qpos, qvel, foll_rows, lead_rows, L1, L2, A_FF, prm, Q, XI, M, INB, DEG, E, U, t, report):
                return worst
            _hold_thrust(U, foll_rows, f_world, mass, qpos, axis, r_x_axis, max_thrust, thrust_mag, f_thr, tau_thr,
                         report)
        status, tilt = _step(step_fn, job_a, job_b, n_phys, prm, Q, t, dt, XI, INB, DEG, store, tol, max_newton,
                             max_split, split_count, iters, n_threads, chunk, qpos, time_addr, t_before, report)
        worst = max(worst, tilt)
        if status != OK:
            return worst
    return worst


@njit(cache=True, nogil=True)
def run_periods_with_faults(n, k0, step_fn, job_a, job_b, n_phys, time_addr, qpos, qvel, foll_rows, lead_rows, mass,
                            f_world, axis, r_x_axis, max_thrust, mag_cmd, f_thr, tau_thr, thr_on, h, THR, applied,
                            on_time, level, SENS, NET, DROP, dead_from, triggered, prm, Q, dt, DEG, work, store, tol,
                            max_newton, max_split, split_count, iters, n_threads, chunk, report):
    """:func:`run_periods` through the layers of :mod:`dacdr.faults`: SENS, NET, THR are the
    sensing, communication and thruster layers' arrays (advanced once a period, as the Python
    loop does; the thrusters' faults where ``thr_on``), DEG each period's degree of e_i (the
    first period's made by the caller); ``triggered``: the protocol decides when each follower
    sends (``work``'s SENT and ELAST: what it last sent, the e of its last period)."""
    XI, M, INB, E, U, SENT, ELAST = work
    worst = 0.0
    _reset(report)
    for period in range(n):
        t_before = read_f64(time_addr)
        kp = k0 + period
        t = kp * dt
        if period > 0:
            if not _start_with_faults(kp, qpos, qvel, foll_rows, lead_rows, SENS, NET, DROP, dead_from, triggered, prm,
                                      Q, XI, M, INB, DEG, E, U, SENT, ELAST, t, report):
                return worst
            _hold_thrust(U, foll_rows, f_world, mass, qpos, axis, r_x_axis, max_thrust, mag_cmd, f_thr, tau_thr, report)
            if thr_on:
                thrust(kp, h, mag_cmd, THR, applied, on_time, level, f_thr, tau_thr)
        status, tilt = _step(step_fn, job_a, job_b, n_phys, prm, Q, t, dt, XI, INB, DEG, store, tol, max_newton,
                             max_split, split_count, iters, n_threads, chunk, qpos, time_addr, t_before, report)
        worst = max(worst, tilt)
        if status != OK:
            return worst
    return worst
