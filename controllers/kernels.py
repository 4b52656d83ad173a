"""The per-agent implicit step of the sampled controllers, compiled (numba), for any protocol.

An agent's own states q are advanced over a control period with its measurement xi, its inbox
(the weighted sum of what its in-neighbours sent) and its weight deg held: 2-stage Radau IIA
(order 3, L-stable, stiffly accurate), simplified Newton with an iteration matrix from the
agent's own Jacobian, kept across periods.  The protocol's equations come as the two C
functions of :mod:`controllers.abi` (addresses) with its parameter buffer, so this module is
compiled once for every protocol; it holds no protocol's equation.

Being per agent, it also decides per agent: an agent keeps its matrix while its iteration
converges within 3 iterations, rebuilds it from its Jacobian (complex step,
:mod:`controllers.derive`) at the step's start when it slows or fails and, if that fails too,
halves its own substep there (and doubles it again once past the stiff part); the others are
not touched.

Where a protocol declares states linear (:class:`controllers.protocol.State`), their rate is
``z' = J_z z + g(other states, xi, e, t)`` with J_z constant and no other rate depending on z,
so Newton runs on the other states only (the core: 2 nc unknowns for both stages) and the z
stages then follow from one linear solve with the constant matrix ``I - h (A (x) J_z)``
(factorised once per step length).  The result is the Radau solution of the whole system, as
on the numpy path of :class:`controllers.AgentController`; tests check the two against each
other.  The agent's own message m enters its ``e = deg m - inbox`` at every stage.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

try:
    import numba
    from llvmlite import ir
    from numba import njit, types
    from numba.core import cgutils
    from numba.extending import intrinsic, overload
except ImportError:                                        # pragma: no cover - numba is a dependency
    numba = None

from controllers import abi, native
from controllers.derive import core_jacobian, rates_from_inbox

__all__ = ["available", "threads", "advance", "advance_shared", "advance_serial", "advance_rows", "run_c", "call_c",
           "newton_verdict", "CONVERGED", "ITERATE", "DIVERGED", "workspace", "store", "Store", "Stepper", "Job",
           "NO_JOB", "rows_of"]

#: what each agent keeps across periods (:func:`store`): the linear stages' LU, pivots and step
#: length, the core Newton matrix's, the substep level it ended its last period on, its last core
#: increments and their step length
Store = namedtuple("Store", "LUz pivz luz_h LUc pivc luc_h level Zp zp_h")
#: the controllers' step as the compiled code takes it: the protocol (:class:`controllers.abi.Kernel`),
#: the :class:`Store`, Newton's tolerance and iterations, how often a period may be halved, the
#: counters of periods split and Newton iterations (k,) each, and the threads that share a step
#: (taking chunks of ``chunk`` agents in turn: :func:`advance_shared`), None where the calling
#: thread steps alone (:func:`advance_serial`).  :func:`advance` chooses between the two by that
#: field's type, so a loop compiles only the one its run takes.  ``rows``: :func:`advance_rows`
#: compiled for this structure's types with ``threads`` None (:func:`rows_of`), called through its address
#: (:mod:`controllers.native`), so that neither step nor the loop above them compiles it again.
Stepper = namedtuple("Stepper", "kernel store tol max_newton max_split splits iters threads chunk rows")
#: a C function ``void fn(void *a, void *b)`` (addresses) called n times beside the step (a plant's
#: physics for the period); fn = 0: none
Job = namedtuple("Job", "fn a b n")
NO_JOB = Job(0, 0, 0, 0)
#: a thread's scratch for :func:`_step` (:func:`workspace`)
Workspace = namedtuple("Workspace", "Y out m e rhs Z F1 F2 y0 J rz g1 g2 qc xic inbc mc ec outc")

# Radau IIA, 2 stages: A and c
_A11, _A12, _A21, _A22 = 5.0 / 12.0, -1.0 / 12.0, 3.0 / 4.0, 1.0 / 4.0
_C1, _C2 = 1.0 / 3.0, 1.0

#: :func:`newton_verdict`'s answers
ITERATE, CONVERGED, DIVERGED = 0, 1, 2


def available() -> bool:
    return numba is not None


def threads() -> int:
    """Threads the compiled step may use (numba's, set by NUMBA_NUM_THREADS)."""
    return numba.get_num_threads() if numba is not None else 1


def store(k: int, nc: int, nl: int) -> Store:
    """What each of k agents keeps across periods (:class:`Store`)."""
    return Store(np.zeros((k, 2 * nl, 2 * nl)), np.zeros((k, 2 * nl), np.int64), np.full(k, -1.0),
                 np.zeros((k, 2 * nc, 2 * nc)), np.zeros((k, 2 * nc), np.int64), np.full(k, -1.0),
                 np.zeros(k, np.int64), np.zeros((k, 2 * nc)), np.full(k, -1.0))


if numba is not None:
    @njit(cache=True, nogil=True, inline="always")
    def newton_verdict(err, prev, it, max_newton, tol):
        """After iteration ``it`` (from 0) with increment ``err`` (relative to 1 + |y0|) and the one
        before ``prev`` (inf at the first): CONVERGED when the increment, or the remaining error
        estimated from the observed contraction kappa, ``kappa / (1 - kappa) |dZ|`` (Hairer &
        Wanner, IV.8), is below tol; DIVERGED as soon as kappa >= 1, or when at that contraction the
        iterations left would not bring the error near tol (``kappa**left / (1 - kappa) |dZ| > 1e3
        tol``), so that a substep too long costs a few iterations, not all; else ITERATE.  The one
        rule of both the compiled step and the numpy path."""
        if err <= tol:
            return CONVERGED
        if prev < np.inf:
            kappa = err / prev
            if kappa < 0.5 and kappa / (1.0 - kappa) * err <= tol:
                return CONVERGED
            if kappa >= 1.0 or kappa ** (max_newton - it - 1) / (1.0 - kappa) * err > 1e3 * tol:
                return DIVERGED
        if it + 1 >= max_newton:
            return DIVERGED
        return ITERATE

    @njit(cache=True, error_model="numpy", inline="always")
    def _finite(q):
        for j in range(q.shape[0]):
            if not np.isfinite(q[j]):
                return False
        return True

    @njit(cache=True, error_model="numpy")
    def _lu(Mx, piv):
        """In-place LU with partial pivoting; False when singular."""
        nn = Mx.shape[0]
        for col in range(nn):
            best = col
            bv = abs(Mx[col, col])
            for row in range(col + 1, nn):
                v = abs(Mx[row, col])
                if v > bv:
                    bv, best = v, row
            if bv == 0.0 or not np.isfinite(bv):
                return False
            piv[col] = best
            if best != col:
                for b in range(nn):
                    tmp = Mx[col, b]
                    Mx[col, b] = Mx[best, b]
                    Mx[best, b] = tmp
            inv = 1.0 / Mx[col, col]
            for row in range(col + 1, nn):
                f = Mx[row, col] * inv
                if f != 0.0:
                    Mx[row, col] = f
                    for b in range(col + 1, nn):
                        Mx[row, b] -= f * Mx[col, b]
        return True

    @njit(cache=True, error_model="numpy")
    def _lu_solve(Mx, piv, x):
        nn = Mx.shape[0]
        for col in range(nn):
            pc = piv[col]
            if pc != col:
                tmp = x[col]
                x[col] = x[pc]
                x[pc] = tmp
        for row in range(nn):
            acc = x[row]
            for b in range(row):
                acc -= Mx[row, b] * x[b]
            x[row] = acc
        for row in range(nn - 1, -1, -1):
            acc = x[row]
            for b in range(row + 1, nn):
                acc -= Mx[row, b] * x[b]
            x[row] = acc / Mx[row, row]

    @njit(cache=True, error_model="numpy")
    def _radau_matrix(J, h, LU):
        """I - h (A (x) J) for the 2-stage Radau IIA matrix A."""
        nn = J.shape[0]
        for a in range(nn):
            for b in range(nn):
                d = 1.0 if a == b else 0.0
                LU[a, b] = d - h * _A11 * J[a, b]
                LU[a, nn + b] = -h * _A12 * J[a, b]
                LU[nn + a, b] = -h * _A21 * J[a, b]
                LU[nn + a, nn + b] = d - h * _A22 * J[a, b]

    @njit(cache=True, error_model="numpy")
    def _linear_step(Jz, q, lin, h, g1, g2, LUz, pivz, luz_h, i, rhs):
        """The linear states' stages from their forcings g1, g2 at both stages (one solve); q[lin]
        advanced.  Zz = h (A (x) I) [Jz z0 + g1; Jz z0 + g2] + h (A (x) Jz) Zz."""
        nl = lin.shape[0]
        if luz_h[i] != h:
            _radau_matrix(Jz, h, LUz)
            if not _lu(LUz, pivz):
                return False
            luz_h[i] = h
        for a in range(nl):
            sz = 0.0
            for b in range(nl):
                sz += Jz[a, b] * q[lin[b]]
            f1, f2 = sz + g1[a], sz + g2[a]
            rhs[a] = h * (_A11 * f1 + _A12 * f2)
            rhs[nl + a] = h * (_A21 * f1 + _A22 * f2)
        _lu_solve(LUz, pivz, rhs)
        for a in range(nl):
            q[lin[a]] += rhs[nl + a]
        return True

    @njit(cache=True, error_model="numpy")
    def workspace(p, nc, nl, n, nm) -> Workspace:
        """A thread's scratch for :func:`_step`."""
        return Workspace(Y=np.empty(p), out=np.empty(p), m=np.empty(max(nm, 1)), e=np.empty(max(nm, 1)),
                         rhs=np.empty(2 * nc), Z=np.empty(2 * nc), F1=np.empty(nc), F2=np.empty(nc),
                         y0=np.empty(max(nc, 1)), J=np.empty((nc, nc)), rz=np.empty(max(2 * nl, 1)),
                         g1=np.empty(max(nl, 1)), g2=np.empty(max(nl, 1)), qc=np.empty(p, np.complex128),
                         xic=np.empty(n, np.complex128), inbc=np.empty(max(nm, 1), np.complex128),
                         mc=np.empty(max(nm, 1), np.complex128), ec=np.empty(max(nm, 1), np.complex128),
                         outc=np.zeros(p, np.complex128))

    @njit(cache=True, error_model="numpy", inline="always")
    def _core_rates(fn, P, PC, i, t, deg, Y, xi, inb, sent, m, e, out, core, F):
        """F (nc,) = the core rates at the stage state Y (p,); False where an equation raised."""
        if rates_from_inbox(fn, abi.CORE, P, PC, i, t, deg, Y, xi, inb, sent, m, e, out) != 0:
            return False
        for j in range(core.shape[0]):
            F[j] = out[core[j]]
        return True

    @njit(cache=True, error_model="numpy")
    def _core_newton(fn_r, P, PC, core, sent, i, q, y0, t, h, xi, inb, deg, LU, piv, Z, tol, max_newton, Y, out, m, e,
                     rhs, F1, F2, iters):
        """Simplified Newton on the core stage increments Z (2 nc,), in place: 1 when converged
        (:func:`newton_verdict`), 0 when not, -1 where an equation raised."""
        nc = core.shape[0]
        nm = inb.shape[0]
        prev = np.inf
        for it in range(max_newton):
            iters[i] += 1
            for j in range(q.shape[0]):
                Y[j] = q[j]
            for j in range(nc):
                Y[core[j]] = y0[j] + Z[j]
            if not _core_rates(fn_r, P, PC, i, t + _C1 * h, deg, Y, xi, inb, sent, m[:nm], e[:nm], out, core, F1):
                return -1
            for j in range(nc):
                Y[core[j]] = y0[j] + Z[nc + j]
            if not _core_rates(fn_r, P, PC, i, t + _C2 * h, deg, Y, xi, inb, sent, m[:nm], e[:nm], out, core, F2):
                return -1
            for j in range(nc):
                rhs[j] = -(Z[j] - h * (_A11 * F1[j] + _A12 * F2[j]))
                rhs[nc + j] = -(Z[nc + j] - h * (_A21 * F1[j] + _A22 * F2[j]))
            _lu_solve(LU, piv, rhs)
            err = 0.0
            for j in range(2 * nc):
                Z[j] += rhs[j]
                if not np.isfinite(Z[j]):
                    return 0
                v = abs(rhs[j]) / (1.0 + abs(y0[j % nc]))
                if v > err:
                    err = v
            verdict = newton_verdict(err, prev, it, max_newton, tol)
            if verdict == CONVERGED:
                return 1
            if verdict == DIVERGED:
                return 0
            prev = err
        return 0

    @njit(cache=True, error_model="numpy")
    def _linear_states(fn_r, P, PC, lin, Jz, core, sent, i, q, y0, Z, t, h, xi, inb, deg, Y, out, m, e, g1, g2, LUz,
                       pivz, luz_h, rz):
        """The linear states' stages: their forcings g at the converged core stages (with their
        own entries at zero), then one solve (:func:`_linear_step`); q[lin] advanced.  1, 0 where
        the solve fails, -1 where an equation raised."""
        nc, nl = core.shape[0], lin.shape[0]
        for s_ in range(2):
            for j in range(q.shape[0]):
                Y[j] = q[j]
            for j in range(nc):
                Y[core[j]] = y0[j] + Z[s_ * nc + j]
            for j in range(nl):
                Y[lin[j]] = 0.0
            if rates_from_inbox(fn_r, abi.LINEAR, P, PC, i, t + (_C1 if s_ == 0 else _C2) * h, deg, Y, xi, inb,
                                sent, m, e, out) != 0:
                return -1
            g = g1 if s_ == 0 else g2
            for j in range(nl):
                g[j] = out[lin[j]]
        return 1 if _linear_step(Jz[i], q, lin, h, g1, g2, LUz, pivz, luz_h, i, rz) else 0

    @njit(cache=True, error_model="numpy", inline="always")
    def _step(st, i, q, t, h, xi, inb, deg, ws):
        """One Radau step of agent i over [t, t + h], q (p,) updated in place: 1, or 0 when it fails
        (Newton), -1 where an equation raised.

        The agent's Newton matrix (LU of I - h (A (x) J), J its own core Jacobian) is kept from its
        last step of the same length while the iteration keeps converging with it within 3
        iterations; otherwise (or when it fails with the old one) it is rebuilt from J here, as on
        the numpy path.  ``luc_h[i]`` is the step length of the kept matrix (-1: none), ``zp_h[i]``
        that of the increments ``Zp[i]`` kept as the next first guess."""
        kn, sto, tol, max_newton, iters = st.kernel, st.store, st.tol, st.max_newton, st.iters
        fn_r, P, PC, core, lin, sent = kn.fn_r, kn.P, kn.PC, kn.core, kn.lin, kn.sent
        LUc, pivc, luc_h, Zp, zp_h = sto.LUc, sto.pivc, sto.luc_h, sto.Zp, sto.zp_h
        Y, out, m, e, Z, y0 = ws.Y, ws.out, ws.m, ws.e, ws.Z, ws.y0
        nc, nl, nm = core.shape[0], lin.shape[0], inb.shape[0]
        if nc > 0:
            for j in range(nc):
                y0[j] = q[core[j]]
            LU, piv = LUc[i], pivc[i]
            # Newton's first guess: this agent's last stage increments where they were of this step
            # length (they change slowly once the transient is over), else zero; zero after a failure
            guess = zp_h[i] == h
            converged = 0
            for attempt in range(2):                            # the kept matrix first, else one rebuilt here
                kept = attempt == 0
                if kept and luc_h[i] != h:
                    continue
                if not kept:
                    if core_jacobian(kn.fn_c, P, PC, i, t, deg, q, xi, inb, sent, core, ws.J, ws.qc, ws.xic,
                                     ws.inbc[:nm], ws.mc[:nm], ws.ec[:nm], ws.outc) != 0:
                        return -1
                    _radau_matrix(ws.J, h, LU)
                    if not _lu(LU, piv):
                        luc_h[i] = -1.0
                        return 0
                    luc_h[i] = h
                for j in range(2 * nc):
                    Z[j] = Zp[i, j] if guess else 0.0
                guess = guess and not kept                     # a failure with the kept one: start from zero
                before = iters[i]
                converged = _core_newton(fn_r, P, PC, core, sent, i, q, y0, t, h, xi, inb, deg, LU, piv, Z, tol,
                                         max_newton, Y, out, m, e, ws.rhs, ws.F1, ws.F2, iters)
                if converged < 0:
                    return -1
                if kept and (converged == 0 or iters[i] - before > 3):
                    luc_h[i] = -1.0                             # rebuild at the next step (or now)
                if converged == 1:
                    break
            if converged == 0:
                luc_h[i] = -1.0
                zp_h[i] = -1.0
                return 0
            for j in range(2 * nc):
                Zp[i, j] = Z[j]
            zp_h[i] = h
        if nl > 0:
            status = _linear_states(fn_r, P, PC, lin, kn.Jz, core, sent, i, q, y0, Z, t, h, xi, inb, deg, Y, out,
                                    m[:nm], e[:nm], ws.g1, ws.g2, sto.LUz[i], sto.pivz[i], sto.luz_h, ws.rz)
            if status != 1:
                return status
        for j in range(nc):
            q[core[j]] = y0[j] + Z[nc + j]
        return 1 if _finite(q) else 0

    @njit(cache=True, error_model="numpy", nogil=True)
    def advance_rows(st, Q, t, dt, XI, INB, DEG, lo, hi):
        """Advance the agents of rows lo..hi-1 over [t, t + dt] (on the calling thread); returns -1,
        a row whose step failed, or ``-2 - row`` for a row whose equations raised.

        Each agent crosses the period in dyadic substeps dt / 2**s of its own: a substep that
        fails is retried at s + 1 from the same state, and after one that succeeds s falls by
        one wherever the position is aligned with the coarser grid, so an agent stiff only at
        the period's start takes fine substeps there and coarse ones after.  The period starts
        at the level this agent ended its last one on (``level``, 0 once nothing is stiff:
        one step of the whole period).  It fails when a substep fails at s = max_split.
        """
        p = Q.shape[1]
        level, max_split = st.store.level, st.max_split
        ws = workspace(p, st.kernel.core.shape[0], st.kernel.lin.shape[0], XI.shape[1], INB.shape[1])
        q = np.empty(p)
        trial = np.empty(p)
        full = 1 << max_split                   # the period in units of its finest substep
        for i in range(lo, hi):
            for j in range(p):
                q[j] = Q[i, j]
            lev = min(max(level[i], 0), max_split)
            pos = 0
            split = False
            while pos < full:
                width = 1 << (max_split - lev)
                for j in range(p):
                    trial[j] = q[j]
                status = _step(st, i, trial, t + dt * pos / full, dt / (1 << lev), XI[i], INB[i], DEG[i], ws)
                if status < 0:
                    return -2 - i
                if status > 0:
                    for j in range(p):
                        q[j] = trial[j]
                    pos += width
                    if lev > 0:
                        split = True
                        if pos % (2 * width) == 0:
                            lev -= 1
                elif lev < max_split:
                    lev += 1
                else:
                    return i
            level[i] = lev
            if split:
                st.splits[i] += 1
            for j in range(p):
                Q[i, j] = q[j]
        return -1

    @intrinsic
    def call_c(typingctx, fn, a, b):
        """Call the C function ``void fn(void *a, void *b)`` at address fn (int64 addresses)."""
        sig = types.void(types.int64, types.int64, types.int64)

        def codegen(context, builder, signature, args):
            f, x, y = args
            vp = ir.IntType(8).as_pointer()
            fp = builder.inttoptr(f, ir.FunctionType(ir.VoidType(), [vp, vp]).as_pointer())
            builder.call(fp, [builder.inttoptr(x, vp), builder.inttoptr(y, vp)])
            return context.get_dummy_value()
        return sig, codegen

    @intrinsic
    def _fetch_add(typingctx, counter, v):
        """Atomically add v to counter[0] (int64 array); returns the value before."""
        sig = types.int64(counter, types.int64)

        def codegen(context, builder, signature, args):
            arr, val = args
            ary = context.make_array(signature.args[0])(context, builder, arr)
            ptr = cgutils.get_item_pointer(context, builder, signature.args[0], ary,
                                           [context.get_constant(types.intp, 0)])
            return builder.atomic_rmw("add", ptr, val, "seq_cst")
        return sig, codegen

    @njit(cache=True, nogil=True)
    def run_c(job):
        """Call the C function of ``job`` (:class:`Job`) its n times, without the interpreter lock."""
        for _ in range(job.n):
            call_c(job.fn, job.a, job.b)

    @njit(cache=True, error_model="numpy", nogil=True)
    def advance_serial(job, st, Q, t, dt, XI, INB, DEG):
        """:func:`advance_shared` on the calling thread alone: the job, then every agent.  No
        parallel region: with one thread a region's start and barrier cost more than they give,
        and an OpenMP team's spinning thread takes a core from whatever else runs (a campaign's
        other workers)."""
        if job.fn != 0:
            for _ in range(job.n):
                call_c(job.fn, job.a, job.b)
        return native.call(st.rows, (st, Q, t, dt, XI, INB, DEG, 0, Q.shape[0]))

    @njit(cache=True, error_model="numpy", parallel=True, nogil=True)
    def advance_shared(job, st, Q, t, dt, XI, INB, DEG):
        """Advance every agent's own states Q (k, p) over [t, t + dt] on ``st.threads`` threads that
        take chunks of ``st.chunk`` agents in turn (agents are independent within a period: each has
        only its own states and what it received, so who takes which chunk changes nothing).
        First, where ``job`` (:class:`Job`) has a function, one thread calls it ``job.n`` times (a plant's physics for the period, which needs no Python), then takes
        chunks too.  Returns the index of an agent that failed even with 2**max_split
        substeps (``-2 - row`` where its equations raised), or -1.  ``st`` (:class:`Stepper`)
        counts Newton iterations and the periods each agent had to split."""
        k, n_threads, chunk = Q.shape[0], st.threads, st.chunk
        # numba's parallel loop takes no tuples of arrays: the structures go in as their arrays and
        # are put together again inside it
        kn, sto = st.kernel, st.store
        fn_r, fn_c, P, PC, core, lin = kn.fn_r, kn.fn_c, kn.P, kn.PC, kn.core, kn.lin
        Jz, sent, tol, max_newton, max_split = kn.Jz, kn.sent, st.tol, st.max_newton, st.max_split
        LUz, pivz, luz_h, LUc, pivc, luc_h = sto.LUz, sto.pivz, sto.luz_h, sto.LUc, sto.pivc, sto.luc_h
        level, Zp, zp_h, splits, iters = sto.level, sto.Zp, sto.zp_h, st.splits, st.iters
        fn, job_a, job_b, job_n = job.fn, job.a, job.b, job.n
        rows_fn, rows_key = st.rows.fn, st.rows.key
        counter = np.zeros(1, np.int64)
        failed = np.full(n_threads, -1, np.int64)     # -1: none
        for th in numba.prange(n_threads):
            if th == 0 and fn != 0:
                for _ in range(job_n):
                    call_c(fn, job_a, job_b)
            # the serial step's type (threads None): one row step compiled for both
            mine = Stepper(abi.Kernel(fn_r, fn_c, P, PC, core, lin, Jz, sent),
                           Store(LUz, pivz, luz_h, LUc, pivc, luc_h, level, Zp, zp_h), tol, max_newton, max_split,
                           splits, iters, None, chunk, native.Native(rows_fn, rows_key))
            while True:
                lo = _fetch_add(counter, chunk)
                if lo >= k:
                    break
                f = native.call(mine.rows, (mine, Q, t, dt, XI, INB, DEG, lo, min(k, lo + chunk)))
                if f != -1:
                    failed[th] = f
        for th in range(n_threads):
            if failed[th] != -1:
                return failed[th]
        return -1


def rows_of(st) -> "native.Native":
    """:func:`advance_rows` compiled (or read from numba's cache) for the types of ``st``
    (:class:`Stepper` of one thread, ``threads`` None, its ``rows`` any
    :class:`controllers.native.Native`) and of the arrays the steps take (C-contiguous float64:
    Q, XI, INB (k, .), DEG (k,)): the ``rows`` of ``st`` and of its steppers of more threads (the
    shared step calls it with a stepper of one thread: one row step for every thread count)."""
    from numba import typeof
    a2, a1 = types.float64[:, ::1], types.float64[::1]
    return native.native(advance_rows, (typeof(st), a2, types.float64, types.float64, a2, a2, a1, types.int64,
                                        types.int64))


def advance(job, st, Q, t, dt, XI, INB, DEG):
    """:func:`advance_serial` where ``st.threads`` is None, else :func:`advance_shared`.  Called
    from compiled code, the choice is made by the field's type when the caller compiles, so that
    a loop of one thread never compiles the parallel region (and the other way round)."""
    return (advance_serial if st.threads is None else advance_shared)(job, st, Q, t, dt, XI, INB, DEG)


if numba is not None:
    # the bodies themselves, not wrappers calling them (a wrapper's compile links and optimises
    # the whole step once more): one overload each, for the type it takes (None: not this one)
    def _serial_threads(st):
        return isinstance(st[st.fields.index("threads")], types.NoneType)

    @overload(advance, jit_options={"error_model": "numpy", "nogil": True})
    def _advance_serial(job, st, Q, t, dt, XI, INB, DEG):
        return advance_serial.py_func if _serial_threads(st) else None

    @overload(advance, jit_options={"error_model": "numpy", "nogil": True, "parallel": True})
    def _advance_shared(job, st, Q, t, dt, XI, INB, DEG):
        return None if _serial_threads(st) else advance_shared.py_func
