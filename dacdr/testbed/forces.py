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

* ``m (A1 p + A2 v)``: the Hill-frame terms of A (gravity gradient and Coriolis), with each
  spacecraft's own mass m (``[mismatch] mass``) and the plant's A (``[mismatch] eta0``),
* ``m E_a d_i(t)`` for followers, with ``d_i(t) = Re(V_i (exp(lambda_i t) * c_i))`` the exact
  exosystem solution (:class:`dacdr.disturbance.HarmonicDisturbance`) at the stage time,
* the held body-frame thrust rotated to the world frame by the stage attitude,
* the attitude controller's torque (body frame): PD on the attitude error to the Hill frame.

One compiled call per stage instead of some twenty numpy calls keeps the per-stage cost
at a few microseconds plus a few nanoseconds per spacecraft.

:func:`native_stage_callback` goes one step further: a C callback (a numba ``cfunc``) that
MuJoCo calls directly, without the Python interpreter or its lock, and that finds the
arrays of the simulation being stepped in a table (:class:`NativeSlot`).  Stepping then
never enters Python, so the physics can run on another thread while the controllers
compute (:class:`dacdr.plants.mujoco.MujocoPlant`).
"""

from __future__ import annotations

import ctypes
import threading
from collections import namedtuple

import numpy as np
from numba import carray, cfunc, njit, types
from numba.core.extending import intrinsic

from controllers.kernels import call_c
from controllers.numba_cache import one_compiler
from dacdr.disturbance import row_at
from dacdr.faults.actuation import pwm_step_thrust
from dacdr.orbit import (N_PARAMS, P_GG, P_MU, P_SCALE, chief_derivatives, hill_frame, relative_acceleration,
                         rotation_torque)

__all__ = ["stage_forces", "ForceArrays", "OrbitArrays", "force_arrays", "orbit_arrays", "command_thrust", "max_tilt", "gather_states", "NativeSlot", "native_stage_callback",
           "time_offset", "read_f64", "pwm_step_function", "pwm_row"]

#: what :func:`stage_forces` takes of every spacecraft: masses (k,) kg; A1, A2 (3, 3), Ea (3, s):
#: the acceleration blocks of A and E; each agent's disturbance row (-1 for leaders); the
#: disturbance's modes (V, lambda, c: :meth:`dacdr.disturbance.HarmonicDisturbance.modes`); the
#: held body-frame thrust force and torque (k, 3); the attitude gains kp, kd (3,)
ForceArrays = namedtuple("ForceArrays", "mass A1 A2 Ea drow V lam c f_thr tau_thr kp kd")
#: the exact orbit's: its parameters (:mod:`dacdr.orbit`'s ``P_*``), each body's Cd A / m (k,) and
#: principal inertia (k, 3)
OrbitArrays = namedtuple("OrbitArrays", "P ball inert")


def force_arrays(mass, A1, A2, Ea, drow, modes, f_thr, tau_thr, kp, kd) -> ForceArrays:
    """:class:`ForceArrays` as contiguous arrays of the types the compiled forces take (the held
    thrust ``f_thr``, ``tau_thr`` as given: they are written in place)."""
    f64 = [np.ascontiguousarray(a, float) for a in (mass, A1, A2, Ea)]
    V, lam, c = (np.ascontiguousarray(a, complex) for a in modes)
    return ForceArrays(*f64, np.ascontiguousarray(drow, np.int64), V, lam, c, f_thr, tau_thr,
                       np.ascontiguousarray(kp, float), np.ascontiguousarray(kd, float))


def orbit_arrays(P, ball, inert) -> OrbitArrays:
    """:class:`OrbitArrays` as contiguous float64 arrays."""
    return OrbitArrays(*(np.ascontiguousarray(a, float) for a in (P, ball, inert)))


@njit(cache=True, error_model="numpy")
def _unit_quat(qpos, p0):
    """The free joint's attitude (w, x, y, z) at qpos[p0 + 3:p0 + 7], normalised."""
    w, x, y, z = qpos[p0 + 3], qpos[p0 + 4], qpos[p0 + 5], qpos[p0 + 6]
    nq = np.sqrt(w * w + x * x + y * y + z * z)
    return w / nq, x / nq, y / nq, z / nq


@njit(cache=True, error_model="numpy")
def _rotation(w, x, y, z, R):
    """The rotation (body -> world) of a unit quaternion, into R (3, 3)."""
    R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    R[1, 0], R[1, 1], R[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    R[2, 0], R[2, 1], R[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)


@njit(cache=True, error_model="numpy", nogil=True)
def stage_forces(qpos, qvel, qfrc, t, F, orbit):
    """Write the stage forces of every spacecraft into ``qfrc`` (6 k,).

    qpos (7 k,), qvel (6 k,), qfrc (6 k,): free joints in agent order (then, with ``orbit``, the
    chief's three slide joints); ``F`` (:class:`ForceArrays`): the spacecraft's masses, the Hill
    terms, the disturbance, the held thrust and the attitude gains.  ``orbit``
    (:class:`OrbitArrays`), or None for the linear Hill terms: the exact relative motion of
    ``[orbit]`` (:mod:`dacdr.orbit`) in their place: the chief's slide joints follow the free
    joints (position and velocity scaled by ``P[P_SCALE]``, mass 1); each body gets its exact
    relative acceleration, its fictitious torques and (``P[P_GG]``) the gravity-gradient torque.
    (numba leaves the branches on ``orbit`` that do not apply out of what it compiles.)
    """
    mass, A1, A2, Ea, drow = F.mass, F.A1, F.A2, F.Ea, F.drow
    f_thr, tau_thr, kp, kd = F.f_thr, F.tau_thr, F.kp, F.kd
    k = f_thr.shape[0]
    s = F.lam.shape[1]
    d = np.empty(s)
    Fv = np.empty(3)
    R = np.empty((3, 3))
    if orbit is not None:
        P = orbit.P
        L = P[P_SCALE]
        rc = np.empty(3)
        vc = np.empty(3)
        for a in range(3):
            rc[a] = qpos[7 * k + a] * L
            vc[a] = qvel[6 * k + a] * L
        ac, jc, pc = chief_derivatives(rc, vc, P)
        C, w, wd = hill_frame(rc, vc, ac, jc)
        for a in range(3):
            qfrc[6 * k + a] = ac[a] / L
        r = np.sqrt(rc[0] * rc[0] + rc[1] * rc[1] + rc[2] * rc[2])
        gg = P[P_GG] != 0.0
        wb = np.empty(3)
    for i in range(k):
        p0, v0 = 7 * i, 6 * i
        m = mass[i]
        rr = drow[i]
        if orbit is None:
            # Hill-frame terms
            for a in range(3):
                acc = 0.0
                for b in range(3):
                    acc += (m * A1[a, b]) * qpos[p0 + b] + (m * A2[a, b]) * qvel[v0 + b]
                Fv[a] = acc
            # exact harmonic disturbance at the stage time
            if rr >= 0:
                row_at(F.V, F.lam, F.c, t, rr, d)
                for a in range(3):
                    acc = 0.0
                    for j in range(s):
                        acc += (m * Ea[a, j]) * d[j]
                    Fv[a] += acc
            F0, F1, F2 = Fv[0], Fv[1], Fv[2]
        else:
            a0, a1, a2, rd = relative_acceleration(qpos[p0], qpos[p0 + 1], qpos[p0 + 2], qvel[v0], qvel[v0 + 1],
                                                   qvel[v0 + 2], rc, vc, C, w, wd, P, orbit.ball[i], pc)
            F0, F1, F2 = m * a0, m * a1, m * a2
            if rr >= 0:
                row_at(F.V, F.lam, F.c, t, rr, d)
                for j in range(s):
                    F0 += (m * Ea[0, j]) * d[j]
                    F1 += (m * Ea[1, j]) * d[j]
                    F2 += (m * Ea[2, j]) * d[j]
        w_, x, y, z = _unit_quat(qpos, p0)                  # stage attitude
        sg = -1.0 if w_ < 0.0 else 1.0
        # attitude PD (target: identity), torque in the body frame
        tb0 = -kp[0] * 2.0 * sg * x - kd[0] * qvel[v0 + 3] + tau_thr[i, 0]
        tb1 = -kp[1] * 2.0 * sg * y - kd[1] * qvel[v0 + 4] + tau_thr[i, 1]
        tb2 = -kp[2] * 2.0 * sg * z - kd[2] * qvel[v0 + 5] + tau_thr[i, 2]
        # thrust: rotation matrix body -> world
        _rotation(w_, x, y, z, R)
        if orbit is not None:
            wb[0], wb[1], wb[2] = qvel[v0 + 3], qvel[v0 + 4], qvel[v0 + 5]
            e0, e1, e2 = rotation_torque(R, wb, w, wd, orbit.inert[i], qpos[p0], qpos[p0 + 1], qpos[p0 + 2], r, rd,
                                         P[P_MU], gg)
            tb0 += e0
            tb1 += e1
            tb2 += e2
        f0, f1, f2 = f_thr[i, 0], f_thr[i, 1], f_thr[i, 2]
        qfrc[v0 + 0] = F0 + R[0, 0] * f0 + R[0, 1] * f1 + R[0, 2] * f2
        qfrc[v0 + 1] = F1 + R[1, 0] * f0 + R[1, 1] * f1 + R[1, 2] * f2
        qfrc[v0 + 2] = F2 + R[2, 0] * f0 + R[2, 1] * f1 + R[2, 2] * f2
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
    R = np.empty((3, 3))
    for i in range(k):
        w, x, y, z = _unit_quat(qpos, 7 * i)
        _rotation(w, x, y, z, R)
        g0, g1, g2 = f_world[i, 0], f_world[i, 1], f_world[i, 2]
        # R^T g (world -> body)
        b0 = R[0, 0] * g0 + R[1, 0] * g1 + R[2, 0] * g2
        b1 = R[0, 1] * g0 + R[1, 1] * g1 + R[2, 1] * g2
        b2 = R[0, 2] * g0 + R[1, 2] * g1 + R[2, 2] * g2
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


@njit(cache=True, error_model="numpy")
def gather_states(qpos, qvel, rows):
    """The Hill-frame states [p, v] (len(rows), 6) of the free bodies ``rows``."""
    x = np.empty((rows.shape[0], 6))
    for r in range(rows.shape[0]):
        p0, v0 = 7 * rows[r], 6 * rows[r]
        for a in range(3):
            x[r, a] = qpos[p0 + a]
            x[r, 3 + a] = qvel[v0 + a]
    return x


# ----------------------------------------------------------------------------- native callback
#: columns of a row of the native table: the mjData address, sizes, then array addresses
#: and the row's own function (:func:`_row_function`) with the byte offset of mjData's time
_COLS = ("data", "k", "s", "nf", "qpos", "qvel", "qfrc", "mass", "A1", "A2", "Ea", "drow", "V", "lam", "c",
         "f_thr", "tau_thr", "kp", "kd", "orb", "ball", "inert", "fn", "toff")
_MAX_SLOTS = 64
_TABLE = np.zeros((_MAX_SLOTS, len(_COLS)), np.int64)       # row 0 of a free slot: data = 0
_lock = threading.Lock()
_native = {}                                                # the C callbacks, read or compiled once per process


@intrinsic
def _as_ptr(typingctx, addr):
    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.voidptr))
    return types.voidptr(types.int64), codegen


@njit(cache=True, inline="always")
def read_f64(addr):
    """The float64 at address ``addr`` (an int)."""
    return carray(_as_ptr(addr), (1,), np.float64)[0]


@intrinsic
def _as_int(typingctx, ptr):
    def codegen(context, builder, signature, args):
        return builder.ptrtoint(args[0], context.get_value_type(types.int64))
    return types.int64(types.voidptr), codegen


def _time_offset():
    """Byte offset of ``time`` in MuJoCo's mjData, found in a probe and checked, or None.

    The bindings give no offsets; the probe's ``time`` is set to two distinct values and
    looked for, and the field three words after ``energy[2]``, ``buffer``, ``arena`` must be
    the ``qpos`` pointer (mjdata.h order).  Any mismatch: None (the Python callback is used).
    """
    import mujoco
    m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><freejoint/><geom size='1'/></body>"
                                       "</worldbody></mujoco>")
    d = mujoco.MjData(m)
    from dacdr.testbed.callbacks import raw_addresses
    base, hits = raw_addresses(m, d)[1], None
    for val in (1.2345678901234567e-3 * np.pi, -98.76543210987654 * np.e):
        d.time = val
        pat, found, off = np.float64(val).tobytes(), set(), 0
        while off < (1 << 21) and not found:                # time lies some 160 kB into the struct
            buf = ctypes.string_at(base + off, 264)         # never more than 264 bytes past it
            i = buf.find(pat)
            while 0 <= i < 256:
                if (off + i) % 8 == 0:
                    found.add(off + i)
                i = buf.find(pat, i + 1)
            off += 256
        hits = found if hits is None else hits & found
    if not hits or len(hits) != 1:
        return None
    toff = hits.pop()
    qpos_ptr = int.from_bytes(ctypes.string_at(base + toff + 40, 8), "little", signed=False)
    return toff if qpos_ptr == d.qpos.ctypes.data else None


def native_stage_callback():
    """The C function pointer (ctypes) that applies :func:`stage_forces` for every simulation
    in the table, or None where this MuJoCo's mjData layout could not be checked.
    Made on first use, once per process (compiled once per numba cache): a small function that
    finds the row of the mjData being stepped and calls the row's own function
    (:func:`_row_function`), the linear Hill terms' or the exact orbit's, each made only when a
    simulation of its kind registers."""
    with _lock:
        if "fn" not in _native:
            _native["fn"] = _compile_native()
        return _native["fn"]


def time_offset():
    """Byte offset of ``time`` in this MuJoCo's mjData (as the C callback reads it), or None
    where the C callback could not be made."""
    return _native.get("toff") if native_stage_callback() is not None else None


#: the symbol under which the native table's address is known to compiled code (registered with
#: LLVM's symbol table in each process, :func:`_table_symbol`): the callbacks' machine code holds a
#: reference to it, not the address, so numba's cache keeps them across processes
_TABLE_SYMBOL = "dacdr_native_force_table"
_SIG = types.void(types.voidptr, types.voidptr)


@intrinsic
def _table_address(typingctx):
    """The native table's address, as the symbol :data:`_TABLE_SYMBOL` resolves when the code is
    loaded (in this process: ``_TABLE``'s)."""
    def codegen(context, builder, signature, args):
        from llvmlite import ir
        gv = builder.module.globals.get(_TABLE_SYMBOL)
        if gv is None:
            gv = ir.GlobalVariable(builder.module, ir.IntType(8), name=_TABLE_SYMBOL)
            gv.linkage = "external"
        return builder.ptrtoint(gv, context.get_value_type(types.int64))
    return types.int64(), codegen


def _table_symbol() -> None:
    """Tell LLVM where this process's native table is, before a callback is compiled or loaded."""
    import llvmlite.binding as ll
    ll.add_symbol(_TABLE_SYMBOL, _TABLE.ctypes.data)


def _cached_cfunc(fn):
    """``fn`` as a C function ``void (void *, void *)``, compiled once per cache: numba keeps the
    machine code with everything it calls (a callback made in every process compiled all of
    :func:`stage_forces` again, some 0.5-1 s of each run), by one process at a time of those
    sharing the cache (:func:`controllers.numba_cache.one_compiler`)."""
    _table_symbol()
    with one_compiler(f"{fn.__module__}.{fn.__qualname__}", str(_SIG)):
        return cfunc(_SIG, cache=True, error_model="numpy")(fn)


_NSLOTS, _NCOLS, _FN, _TOFF = _MAX_SLOTS, len(_COLS), _COLS.index("fn"), _COLS.index("toff")


def _dispatch(m_, d_):
    """MuJoCo's force callback: the row of the mjData ``d_`` in the table calls its own function."""
    taddr = _table_address()
    tab = carray(_as_ptr(taddr), (_NSLOTS, _NCOLS), np.int64)
    da = _as_int(d_)
    for slot in range(_NSLOTS):
        if tab[slot, 0] == da:
            call_c(tab[slot, _FN], taddr + 8 * _NCOLS * slot, da)
            return


def _compile_native():
    toff = _time_offset()
    if toff is None:
        return None
    _native["toff"] = toff
    callback = _cached_cfunc(_dispatch)
    _native["callback"] = callback
    return ctypes.cast(callback.address, ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p))


@njit(cache=True, error_model="numpy")
def _row_forces(r):
    """The arrays of a table row ``r``: qpos, qvel, qfrc and the :class:`ForceArrays`."""
    k, s, nf = r[1], r[2], r[3]
    nq, nv = (7 * k + 3, 6 * k + 3) if r[19] != 0 else (7 * k, 6 * k)
    F = ForceArrays(carray(_as_ptr(r[7]), (k,), np.float64), carray(_as_ptr(r[8]), (3, 3), np.float64),
                    carray(_as_ptr(r[9]), (3, 3), np.float64), carray(_as_ptr(r[10]), (3, s), np.float64),
                    carray(_as_ptr(r[11]), (k,), np.int64), carray(_as_ptr(r[12]), (nf, s, s), np.complex128),
                    carray(_as_ptr(r[13]), (nf, s), np.complex128), carray(_as_ptr(r[14]), (nf, s), np.complex128),
                    carray(_as_ptr(r[15]), (k, 3), np.float64), carray(_as_ptr(r[16]), (k, 3), np.float64),
                    carray(_as_ptr(r[17]), (3,), np.float64), carray(_as_ptr(r[18]), (3,), np.float64))
    return (carray(_as_ptr(r[4]), (nq,), np.float64), carray(_as_ptr(r[5]), (nv,), np.float64),
            carray(_as_ptr(r[6]), (nv,), np.float64), F)


@njit(cache=True, error_model="numpy")
def _apply_linear(r, t):
    qpos, qvel, qfrc, F = _row_forces(r)
    stage_forces(qpos, qvel, qfrc, t, F, None)


@njit(cache=True, error_model="numpy")
def _apply_orbit(r, t):
    qpos, qvel, qfrc, F = _row_forces(r)
    k = r[1]
    stage_forces(qpos, qvel, qfrc, t, F, OrbitArrays(carray(_as_ptr(r[19]), (N_PARAMS,), np.float64),
                                                     carray(_as_ptr(r[20]), (k,), np.float64),
                                                     carray(_as_ptr(r[21]), (k, 3), np.float64)))


def _row_linear(row_, d_):
    """A table row's forces, the linear Hill terms (the row's ``fn``)."""
    r = carray(_as_ptr(_as_int(row_)), (_NCOLS,), np.int64)
    _apply_linear(r, read_f64(_as_int(d_) + r[_TOFF]))


def _row_orbit(row_, d_):
    """A table row's forces, the exact orbit (the row's ``fn``)."""
    r = carray(_as_ptr(_as_int(row_)), (_NCOLS,), np.int64)
    _apply_orbit(r, read_f64(_as_int(d_) + r[_TOFF]))


def _row_function(orbit: bool) -> int:
    """The address of the C function ``void fn(int64 *row, mjData *d)`` that applies
    :func:`stage_forces` for one row of the table, the exact orbit's or the linear Hill terms'
    (made on first use, once per process, from numba's cache where it is there)."""
    key = "orbit" if orbit else "linear"
    with _lock:
        if key not in _native:
            _native[key] = _cached_cfunc(_row_orbit if orbit else _row_linear)
        return _native[key].address


class NativeSlot:
    """One simulation's row in the native table: the arrays :func:`stage_forces` takes (``forces``:
    :func:`force_arrays`; ``orbit``: :func:`orbit_arrays`, or None).

    The arrays are kept here (the table holds only their addresses); they must not be
    replaced while registered, only written in place.  ``register()`` returns False when
    the table is full, or where the C callback could not be made (:func:`time_offset`).
    """

    def __init__(self, data_address: int, qpos, qvel, qfrc, forces: ForceArrays, orbit=None):
        self.forces = forces
        self.arrays = (qpos, qvel, qfrc, *forces)
        for a in (qpos, qvel, qfrc, forces.f_thr, forces.tau_thr):
            if not (a.flags.c_contiguous and a.dtype == np.float64):
                raise ValueError("the native callback writes and reads float64 arrays in place")
        k, s, nf = forces.f_thr.shape[0], forces.Ea.shape[1], forces.lam.shape[0]
        # ``orbit``: the OrbitArrays of stage_forces, or None (the linear Hill terms)
        self.orbit = orbit
        tail = [0, 0, 0] if orbit is None else [a.ctypes.data for a in orbit]
        # ``data_address``: the mjData * the C callback is given (callbacks.raw_addresses)
        self.row = np.array([int(data_address), k, s, nf] + [a.ctypes.data for a in self.arrays] + tail + [0, 0],
                            np.int64)
        self.slot = None

    def register(self) -> bool:
        toff = time_offset()
        if toff is None:
            return False
        self.row[-2:] = _row_function(self.orbit is not None), toff
        with _lock:
            free = np.flatnonzero(_TABLE[:, 0] == 0)
            if not len(free):
                return False
            self.slot = int(free[0])
            _TABLE[self.slot, 1:] = self.row[1:]
            _TABLE[self.slot, 0] = self.row[0]           # last: the row is whole before it can match
        return True

    def unregister(self) -> None:
        with _lock:
            if self.slot is not None:
                _TABLE[self.slot] = 0
                self.slot = None


# ----------------------------------------------------------------------------- PWM physics steps
_pwm = {}


def pwm_step_function():
    """The address of a C function ``void step(int64 *row, void *unused)`` that runs one physics
    step of a PWM period (:mod:`dacdr.faults.actuation`): it writes the step's average thrust
    force and torque into the arrays the force callback reads, then calls C ``mj_step``.  ``row``
    (:func:`pwm_row`) holds the addresses; the step counter in it is reset by the period's
    :func:`dacdr.faults.actuation.thrust`.  Made once per process, compiled once per numba cache."""
    with _lock:
        if "fn" not in _pwm:
            _pwm["fn"] = _cached_cfunc(_pwm_step)
        return _pwm["fn"].address


def _pwm_step(row_, unused):
    """:func:`pwm_step_function`'s body."""
    r = carray(_as_ptr(_as_int(row_)), (13,), np.int64)
    n, nt = r[3], r[4]
    st = carray(_as_ptr(r[11]), (1,), np.int64)
    dt = carray(_as_ptr(r[12]), (2,), np.float64)          # physics step, control period
    i = st[0]
    pwm_step_thrust(i, dt[0], dt[1],
                    carray(_as_ptr(r[5]), (n, nt), np.float64), carray(_as_ptr(r[6]), (n, nt), np.float64),
                    carray(_as_ptr(r[7]), (n, nt, 3), np.float64),
                    carray(_as_ptr(r[8]), (n, nt, 3), np.float64),
                    carray(_as_ptr(r[9]), (n, 3), np.float64), carray(_as_ptr(r[10]), (n, 3), np.float64))
    st[0] = i + 1
    call_c(r[0], r[1], r[2])


def pwm_row(mj_step, model_addr, data_addr, th, f_thr, tau_thr, dt) -> np.ndarray:
    """The row (13,) int64 of addresses :func:`pwm_step_function` reads (the arrays must stay alive
    and in place while it is used); ``th``: the thrusters' arrays
    (:class:`~dacdr.faults.actuation.ThrusterArrays`); ``dt`` (2,): the physics step and the
    control period (s)."""
    on_time, level, axis, rxa, step_counter = th.on_time, th.level, th.axes, th.rxa, th.pwm_step
    for a in (on_time, level, axis, rxa, f_thr, tau_thr, dt):
        if not (a.flags.c_contiguous and a.dtype == np.float64):
            raise ValueError("the PWM step reads and writes float64 arrays in place")
    n, nt = on_time.shape
    return np.array([mj_step, model_addr, data_addr, n, nt, on_time.ctypes.data, level.ctypes.data, axis.ctypes.data,
                     rxa.ctypes.data, f_thr.ctypes.data, tau_thr.ctypes.data, step_counter.ctypes.data, dt.ctypes.data],
                    np.int64)
