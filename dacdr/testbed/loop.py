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

One loop, :func:`run_periods`, runs the ideal world (the graph's CSR products) and the world
through the layers of :mod:`dacdr.faults` (noise, delays, losses, switching, failing agents,
and a protocol that decides when it sends) and the thrusters' faults: the fault layers and
the thrusters come as arguments that are None where there are none, and numba leaves a branch
on an argument that is None out of the code it compiles for that call.  So the ideal world's
compiled code holds none of the fault layers (numba compiles every function a loop calls on
its first call, and the fault layers' would more than double the first run's compile time of a
run that uses none of them).  It is compiled once for every protocol: the protocol comes as
addresses.  So do the controllers' row step (``Stepper.rows``) and the fault layers' functions of a
period (:class:`dacdr.sampled.LayerFns`): each is compiled once, on its own, and called through its
address (:mod:`controllers.native`), so that no variant of the loop compiles it again.

The arguments are named structures (namedtuples, which numba compiles): :class:`Physics` and
:class:`Actuation` from the plant, :class:`dacdr.sampled.LoopGraph` and
:class:`dacdr.sampled.FaultArrays` from the layers, the thrusters'
:class:`~dacdr.faults.actuation.ThrusterArrays`, the controllers'
:class:`controllers.kernels.Stepper`, and the period's :class:`Work` arrays.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from controllers import abi, kernels, native
from dacdr.csr import ADD, SET, csr_product
from dacdr.faults.actuation import cut_dead, thrust
from dacdr.testbed.forces import command_thrust, gather_states, max_tilt, read_f64

__all__ = ["run_periods", "periods_runner", "Physics", "Actuation", "Work", "work_arrays", "OK", "FAILED", "STALLED",
           "RAISED", "DONE", "STATUS", "ROW", "SATURATED", "SPLIT", "OP"]

#: status of the loop: all periods done; a controller's step failed (in period ``done``: its
#: physics was stepped); MuJoCo's time did not advance in period ``done`` (stepped whole,
#: controllers included); an equation of the protocol raised (the report's OP: which, ROW: the row)
OK, FAILED, STALLED, RAISED = 0, 1, 2, 3
#: the entries of the loop's report (int64 array): periods done, status, the failed agent's row
#: (-1), periods that saturated a thruster, periods in which an agent split, the op that raised
DONE, STATUS, ROW, SATURATED, SPLIT, OP = 0, 1, 2, 3, 4, 5

#: the plant's physics: the C function that steps one physics step of a period, and its
#: arguments, n steps a period (:class:`controllers.kernels.Job`); the address of MuJoCo's time;
#: the state arrays the controllers measure (qpos, qvel)
Physics = namedtuple("Physics", "job time_addr qpos qvel")
#: the plant's thrust allocation: the followers' and leaders' free-body rows, the nominal mass,
#: the world-frame force (agents, 3), the thrusters' axes and r x axes (12, 3), full thrust, the
#: commanded magnitudes (agents, 12) and the held body-frame force and torque (agents, 3)
Actuation = namedtuple("Actuation", "foll_rows lead_rows mass f_world axis r_x_axis max_thrust command f_thr tau_thr")
#: the arrays of a period, (k, ...) each: xi, the messages, the inboxes, e, the inputs, and the
#: weight of each e_i (k,)
Work = namedtuple("Work", "xi messages inbox e u deg")


def work_arrays(k: int, n: int, m: int, P: int, deg) -> Work:
    """The loop's :class:`Work` arrays, ``deg`` the in-degrees to start from.  Kept by the caller,
    so that a failure can be explained from them."""
    return Work(np.zeros((k, n)), np.zeros((k, P)), np.zeros((k, P)), np.zeros((k, P)), np.zeros((k, m)),
                np.array(deg, float))


@njit(cache=True, nogil=True, inline="always")
def _raised(report, op, row):
    report[STATUS] = RAISED
    report[OP] = op
    report[ROW] = row


@njit(cache=True, nogil=True, inline="always")
def _control(kn, Q, w, t, report):
    """e = deg m - inbox and the inputs of every follower; False where an equation raised."""
    E, M, INB, DEG = w.e, w.messages, w.inbox, w.deg
    for i in range(Q.shape[0]):
        for a in range(M.shape[1]):
            E[i, a] = DEG[i] * M[i, a] - INB[i, a]
    row = abi.batch(kn.fn_r, abi.CONTROL, kn.P, kn.PC, t, Q, w.xi, E, w.u)
    if row >= 0:
        _raised(report, abi.CONTROL, row)
        return False
    return True


@njit(cache=True, nogil=True, inline="always")
def _messages(kn, Q, w, t, report):
    """Every follower's message; False where an equation raised."""
    if w.messages.shape[1] == 0:
        return True
    row = abi.batch(kn.fn_r, abi.MESSAGE, kn.P, kn.PC, t, Q, w.xi, w.xi, w.messages)
    if row >= 0:
        _raised(report, abi.MESSAGE, row)
        return False
    return True


@njit(cache=True, nogil=True, inline="always")
def _start(phys, act, graph, kn, Q, w, t, report):
    """A period's start up to the output, in the ideal world: measure, sense (xi), the messages
    and their sums, output."""
    xF = gather_states(phys.qpos, phys.qvel, act.foll_rows)
    xL = gather_states(phys.qpos, phys.qvel, act.lead_rows)
    csr_product(graph.L1.indptr, graph.L1.indices, graph.L1.data, xF, w.xi, SET)
    csr_product(graph.L2.indptr, graph.L2.indices, graph.L2.data, xL, w.xi, ADD)
    if not _messages(kn, Q, w, t, report):
        return False
    if w.messages.shape[1] > 0:
        csr_product(graph.A.indptr, graph.A.indices, graph.A.data, w.messages, w.inbox, SET)
    return _control(kn, Q, w, t, report)


@njit(cache=True, nogil=True, inline="always")
def _start_with_faults(k, phys, act, faults, kn, Q, w, t, report):
    """A period's start up to the output through the layers of :mod:`dacdr.faults`, as the
    sampled loop makes it: the senders' triggers, the channels, sense (xi without the edges left
    out), the messages, their delivery, output, the dead agents' input."""
    xF = gather_states(phys.qpos, phys.qvel, act.foll_rows)
    xL = gather_states(phys.qpos, phys.qvel, act.lead_rows)
    NET, U, M = faults.network, w.u, w.messages
    fired = NET.fired
    if faults.triggered:
        row = abi.batch(kn.fn_r, abi.TRIGGER, kn.P, kn.PC, t, Q, faults.sent, faults.e_last, U)
        if row >= 0:
            _raised(report, abi.TRIGGER, row)
            return False
        for i in range(U.shape[0]):
            fired[i] = U[i, 0] != 0.0
    fns = faults.fns                                   # through their addresses (dacdr.sampled.LayerFns)
    native.call(fns.route, (k, NET, faults.drop))
    native.call(fns.sense, (k, xF, xL, faults.sensing, w.xi, faults.drop))
    if not _messages(kn, Q, w, t, report):
        return False
    if M.shape[1] > 0:
        if faults.triggered:
            for i in range(M.shape[0]):
                if fired[i]:
                    for a in range(M.shape[1]):
                        faults.sent[i, a] = M[i, a]
        native.call(fns.deliver, (k, M, NET, w.inbox, w.deg))
    if not _control(kn, Q, w, t, report):
        return False
    if faults.triggered:
        for i in range(w.e.shape[0]):
            for a in range(w.e.shape[1]):
                faults.e_last[i, a] = w.e[i, a]
    cut_dead(k, U, faults.dead_from)
    return True


@njit(cache=True, nogil=True, inline="always")
def _hold_thrust(act, qpos, U, report):
    """Allocate the followers' inputs to thrusters and hold the thrust for the period."""
    k, m = U.shape
    for r in range(k):
        for a in range(m):
            act.f_world[act.foll_rows[r], a] = act.mass * U[r, a]
    if command_thrust(qpos, act.f_world, act.axis, act.r_x_axis, act.max_thrust, act.command, act.f_thr,
                      act.tau_thr):
        report[SATURATED] += 1


@njit(cache=True, nogil=True, inline="always")
def _step(phys, st, Q, t, dt, w, t_before, report):
    """The period's physics beside the controllers' step, and its bookkeeping; returns (status,
    the attitude error after it)."""
    k = Q.shape[0]
    splits_before = 0
    for i in range(k):
        splits_before += st.splits[i]
    failed = kernels.advance(phys.job, st, Q, t, dt, w.xi, w.inbox, w.deg)
    if failed <= -2:
        _raised(report, abi.CORE, -2 - failed)
        return RAISED, 0.0
    if failed >= 0:
        report[STATUS] = FAILED
        report[ROW] = failed
        return FAILED, 0.0
    splits_after = 0
    for i in range(k):
        splits_after += st.splits[i]
    if splits_after > splits_before:
        report[SPLIT] += 1
    tilt = max_tilt(phys.qpos, phys.qpos.shape[0] // 7)
    if not read_f64(phys.time_addr) > t_before:
        report[STATUS] = STALLED
        return STALLED, tilt
    report[DONE] += 1
    return OK, tilt


@njit(cache=True, nogil=True, inline="always")
def _reset(report):
    report[DONE] = 0
    report[STATUS] = OK
    report[ROW] = -1
    report[SATURATED] = 0
    report[SPLIT] = 0
    report[OP] = -1


@njit(cache=True, nogil=True)
def run_periods(n, k0, phys, act, graph, faults, thrusters, st, Q, dt, w, report):
    """Run ``n`` whole periods from period ``k0``; ``report`` (int64 array of 6: DONE, STATUS,
    ROW, SATURATED, SPLIT, OP) says how it went; returns the largest attitude error (rad) after
    any of them.  Q is advanced in place.  ``faults`` (:class:`dacdr.sampled.FaultArrays`) and
    ``thrusters`` (:class:`~dacdr.faults.actuation.ThrusterArrays`): None in the ideal world
    (``graph``'s CSR products) and with ideal thrusters.  ``w`` (:func:`work_arrays`) holds the
    period's xi, messages, inboxes, e, inputs and degrees: the first period's start (measure to
    thrust) was made by the caller, with its xi, inbox and degree in there; only its step runs
    here.  ``phys.job`` steps a period's physics."""
    worst = 0.0
    _reset(report)
    kn = st.kernel
    for period in range(n):
        t_before = read_f64(phys.time_addr)
        kp = k0 + period
        t = kp * dt
        if period > 0:
            if faults is None:
                if not _start(phys, act, graph, kn, Q, w, t, report):
                    return worst
            else:
                if not _start_with_faults(kp, phys, act, faults, kn, Q, w, t, report):
                    return worst
            _hold_thrust(act, phys.qpos, w.u, report)
            if thrusters is not None:
                thrust(kp, act.command, thrusters, act.f_thr, act.tau_thr)
        status, tilt = _step(phys, st, Q, t, dt, w, t_before, report)
        worst = max(worst, tilt)
        if status != OK:
            return worst
    return worst


def periods_runner(phys: Physics, act: Actuation, thrusters, ctrl, layers, dt: float, *, still, took):
    """A function ``run(n, k, given) -> (done, failed, stalled)`` that runs ``n`` whole control
    periods of ``dt`` from period ``k`` of the sampled loop in one compiled call (:func:`run_periods`),
    with the plant's ``phys``, ``act`` and ``thrusters`` (None where ideal), the controllers
    ``ctrl`` (their :meth:`~controllers.AgentController.stepper`) and the run's ``layers``
    (:meth:`dacdr.sampled.Layers.loop_parts`); None where the controllers have nothing to
    integrate.  ``still()``: whether the plant can still be stepped from compiled code (else
    ``run`` returns None, running nothing); ``took(periods, stalled, saturated, worst)``: the
    plant's bookkeeping after a call (the periods its physics ran, whether MuJoCo's time stalled,
    the periods that saturated a thruster, the largest attitude error).
    ``given = (xi, inbox, deg)``: the first period's start (measure to thrust) was made by the
    caller, with these (``deg`` None where no messages are); only its step runs.  ``done``: the
    periods completed; ``failed``: the row of an agent whose step failed in the next period (its
    physics stepped), else -1; ``stalled``: MuJoCo's time did not advance in the next period
    (stepped whole).  An equation of the protocol that raises raises here, as it does in Python."""
    st = ctrl.stepper(dt)
    if st is None:
        return None
    pr = ctrl.protocol
    graph, faults = layers.loop_parts()
    w = work_arrays(pr.k, pr.n, pr.m, pr.P, ctrl.deg)
    report = np.zeros(6, np.int64)
    dt = float(dt)
    # typed once: the structures are the same at every call (abi.entry)
    loop = abi.entry(run_periods, 1, 0, phys, act, graph, faults, thrusters, st, ctrl.q.copy(), dt, w, report)

    def run(n: int, k: int, given):
        if not still():
            return None
        xi, inbox, deg0 = given
        w.xi[:] = xi
        w.inbox[:] = inbox
        w.deg[:] = ctrl.deg if deg0 is None else deg0
        Q = ctrl.q.copy()
        with abi.quiet():
            worst = loop(int(n), int(k), phys, act, graph, faults, thrusters, st, Q, dt, w, report)
        done, status, row = int(report[DONE]), int(report[STATUS]), int(report[ROW])
        took(done + (status == STALLED), status == STALLED, int(report[SATURATED]), float(worst))
        ctrl.took_periods(Q, int(report[SPLIT]))
        if status == RAISED:
            _explain(ctrl, int(report[OP]), row, Q, w, faults, (k + done) * dt, dt)
        return done, row, status == STALLED

    return run


def _explain(ctrl, op: int, row: int, Q, w: Work, faults, t: float, dt: float):
    """Raise what the protocol's equation ``op`` that raised in the loop's period [t, t + dt]
    raises in Python."""
    if op == abi.CORE:
        ctrl.equations_raised(row, w.xi, w.inbox, w.deg, t, dt)
    what = {abi.CONTROL: "control", abi.MESSAGE: "message", abi.TRIGGER: "send_when"}[op]
    b, c = (faults.sent, faults.e_last) if op == abi.TRIGGER else (w.xi, w.e)
    ctrl.protocol.subset([row]).explain(what, 0, Q[row], b[row], c[row], t, row=row)
