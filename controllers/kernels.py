"""Compiled per-agent Radau IIA step for the built-in protocols (numba).

The same method as :class:`controllers.AgentController`'s numpy path (2-stage Radau IIA,
implicit in the agent's own states with measurements and neighbours' messages held,
simplified Newton with an iteration matrix from the own Jacobian, kept across periods),
written as one loop over agents compiled with numba, so that a control period costs a few
microseconds per agent instead of tens of numpy calls per Newton iteration.  Being per
agent, it also decides per agent: an agent keeps its matrix while its iteration converges
within 3 iterations, rebuilds it from its Jacobian at the step's start when it slows or
fails and, if that fails too, halves its own substep there (and doubles it again once past
the stiff part); the others are not touched.

Protocol kinds (the rates and own Jacobians of ``controllers/protocols.py``, per agent):

* ``STATIC``  (4)-(5):   theta' = (A + cBK) theta + rho (1 + beta) BK r
* ``ADAPTIVE`` (18)-(21): theta' = (A + cBK) theta + (alpha + beta) BK r, alpha', b'
* ``LV``      ref. [30]:  alpha' = tau xi^T Gamma xi, observer input w from the nominal inputs

with ``r = e - xi``, ``e = deg theta - inbox``, and for all the observer (7)
``z' = S_i z + M_i xi - LB w`` (``w = c K e`` for the theta protocols).

The structure is used, not approximated: z enters no other rate, and its own rate is linear
in z, so Newton runs on the core ``[theta, alpha, b]`` only (2 (n + 2) unknowns for both
stages) and the z stages then follow from one linear solve with the constant matrix
``I - h (A (x) S_i)`` (factorised once per step length).  For [30] alpha' is constant over a
period (xi held), so its step needs no iteration at all.  The result is the Radau solution
of the whole system, as on the numpy path; tests check the two against each other.
"""

from __future__ import annotations

import numpy as np

try:
    import numba
    from llvmlite import ir
    from numba import njit, types
    from numba.core import cgutils
    from numba.extending import intrinsic
except ImportError:                                        # pragma: no cover - numba is a dependency
    numba = None

__all__ = ["available", "threads", "kernel_params", "advance_shared", "advance_serial", "advance_rows", "run_c",
           "call_c", "output",
           "lv_output", "STATIC", "ADAPTIVE", "LV"]

STATIC, ADAPTIVE, LV = 0, 1, 2

# Radau IIA, 2 stages
_A11, _A12, _A21, _A22 = 5.0 / 12.0, -1.0 / 12.0, 3.0 / 4.0, 1.0 / 4.0


def available() -> bool:
    return numba is not None


def threads() -> int:
    """Threads the compiled step may use (numba's, set by NUMBA_NUM_THREADS)."""
    return numba.get_num_threads() if numba is not None else 1


def kernel_params(protocol):
    """The protocol's parameters for the kernel, or None when it is not a built-in kind."""
    from controllers.protocols import AdaptiveObserver, LvBaseline, StaticCoupling
    t = type(protocol)
    if t is StaticCoupling:
        kind = STATIC
    elif t is AdaptiveObserver:
        kind = ADAPTIVE
    elif t is LvBaseline:
        kind = LV
    else:
        return None
    pr, k = protocol, protocol.k

    def per_agent(name, default=0.0):
        v = getattr(pr, name, default)
        return np.ascontiguousarray(np.broadcast_to(np.asarray(v, float), (k,)))

    return (kind, np.ascontiguousarray(pr.Acl), np.ascontiguousarray(pr.BK), np.ascontiguousarray(pr.Pinv),
            np.ascontiguousarray(pr.Gamma), np.ascontiguousarray(pr.K), np.ascontiguousarray(pr.LB),
            np.ascontiguousarray(pr.LB @ pr.K), np.ascontiguousarray(pr.S), np.ascontiguousarray(pr.M),
            per_agent("k_gain"), per_agent("sigma"), per_agent("filter_rate"), float(getattr(pr, "rho", 0.0)),
            per_agent("tau"), float(pr.c), bool(pr.observer), pr.n, pr.s)


if numba is not None:
    @njit(cache=True, error_model="numpy")
    def _quad(Mx, v):
        """v^T Mx v."""
        acc = 0.0
        for a in range(v.shape[0]):
            row = 0.0
            for b in range(v.shape[0]):
                row += Mx[a, b] * v[b]
            acc += row * v[a]
        return acc

    @njit(cache=True, error_model="numpy")
    def _core_rates(prm, i, y, xi, inb, deg, out, r):
        """Rates of the core y = [theta (n), alpha, b] of a theta protocol; r: scratch (n,)."""
        (kind, Acl, BK, Pinv, Gamma, K, LB, LBK, S, M, kg, sg, fr, rho, tau, c, observer, n, s) = prm
        for a in range(n):
            r[a] = deg * y[a] - inb[a] - xi[a]
        beta = _quad(Pinv, r)
        g = rho * (1.0 + beta) if kind == STATIC else y[n] + beta
        for a in range(n):
            acc = 0.0
            bk = 0.0
            for b in range(n):
                acc += Acl[a, b] * y[b]
                bk += BK[a, b] * r[b]
            out[a] = acc + g * bk
        if kind == ADAPTIVE:
            quad = _quad(Gamma, r)
            dab = y[n] - y[n + 1]
            out[n] = kg[i] * quad - kg[i] * sg[i] * dab
            out[n + 1] = fr[i] * dab
        else:
            out[n] = 0.0
            out[n + 1] = 0.0

    @njit(cache=True, error_model="numpy")
    def _core_jacobian(prm, i, y, xi, inb, deg, J, r, Pr, BKr):
        """d core' / d core (n + 2, n + 2), measurements and messages held."""
        (kind, Acl, BK, Pinv, Gamma, K, LB, LBK, S, M, kg, sg, fr, rho, tau, c, observer, n, s) = prm
        nc = n + 2
        for a in range(nc):
            for b in range(nc):
                J[a, b] = 0.0
        for a in range(n):
            r[a] = deg * y[a] - inb[a] - xi[a]
        beta = 0.0
        for a in range(n):
            pa = 0.0
            bk = 0.0
            for b in range(n):
                pa += Pinv[a, b] * r[b]
                bk += BK[a, b] * r[b]
            Pr[a] = pa
            BKr[a] = bk
            beta += pa * r[a]
        if kind == STATIC:
            g, dg = rho * (1.0 + beta), rho
        else:
            g, dg = y[n] + beta, 1.0
        for a in range(n):
            for b in range(n):
                J[a, b] = Acl[a, b] + deg * (g * BK[a, b] + 2.0 * dg * BKr[a] * Pr[b])
        if kind == ADAPTIVE:
            for a in range(n):
                J[a, n] = BKr[a]
                ga = 0.0
                for b in range(n):
                    ga += Gamma[a, b] * r[b]
                J[n, a] = 2.0 * kg[i] * deg * ga
            ks = kg[i] * sg[i]
            J[n, n] = -ks
            J[n, n + 1] = ks
            J[n + 1, n] = fr[i]
            J[n + 1, n + 1] = -fr[i]

    @njit(cache=True, error_model="numpy")
    def _z_forcing(prm, i, theta, alpha, xi, inb, unom, deg, out):
        """The part of z' = S_i z + g that does not depend on z: g (s,)."""
        (kind, Acl, BK, Pinv, Gamma, K, LB, LBK, S, M, kg, sg, fr, rho, tau, c, observer, n, s) = prm
        for a in range(s):
            acc = 0.0
            for b in range(n):
                acc += M[i, a, b] * xi[b]
            out[a] = acc
        if kind == LV:
            if observer:
                # w = deg u_nom - sum_j a_ij u_nom_j,  u_nom = (alpha + xi^T P^-1 xi) K xi
                bxi = _quad(Pinv, xi)
                m = K.shape[0]
                for mm in range(m):
                    kx = 0.0
                    for b in range(n):
                        kx += K[mm, b] * xi[b]
                    w = deg * (alpha + bxi) * kx - unom[mm]
                    for a in range(s):
                        out[a] -= LB[a, mm] * w
        else:
            # w = c K e,  e = deg theta - inbox
            for b in range(n):
                eb = deg * theta[b] - inb[b]
                for a in range(s):
                    out[a] -= c * LBK[a, b] * eb

    @njit(cache=True, error_model="numpy")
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
    def _z_step(prm, i, q, h, g1, g2, LUz, pivz, luz_h, rhs):
        """The z stages from the forcings at both stages (linear: one solve); q[z] advanced."""
        (kind, Acl, BK, Pinv, Gamma, K, LB, LBK, S, M, kg, sg, fr, rho, tau, c, observer, n, s) = prm
        if luz_h[i] != h:
            Jz = np.empty((s, s))
            for a in range(s):
                for b in range(s):
                    Jz[a, b] = S[i, a, b]
            _radau_matrix(Jz, h, LUz[i])
            if not _lu(LUz[i], pivz[i]):
                return False
            luz_h[i] = h
        # Zz = h (A (x) I) [S z0 + g1; S z0 + g2] + h (A (x) S) Zz
        for a in range(s):
            sz = 0.0
            for b in range(s):
                sz += S[i, a, b] * q[n + b]
            f1, f2 = sz + g1[a], sz + g2[a]
            rhs[a] = h * (_A11 * f1 + _A12 * f2)
            rhs[s + a] = h * (_A21 * f1 + _A22 * f2)
        _lu_solve(LUz[i], pivz[i], rhs)
        for a in range(s):
            q[n + a] += rhs[s + a]
        return True

    @njit(cache=True, error_model="numpy")
    def _core_newton(prm, i, y0, h, xi, inb, deg, LU, piv, Z, tol, max_newton, work, iters):
        """Simplified Newton on the core stage increments Z (2 nc,), in place; True when converged.

        Stops when the increment, or the remaining error estimated from the observed
        contraction kappa, ``kappa / (1 - kappa) |dZ|`` (Hairer & Wanner, IV.8), is below tol
        (relative to 1 + |y0|); gives up as soon as kappa >= 1, or when at that contraction
        the iterations left would not bring the error near tol (``kappa**left / (1 - kappa)
        |dZ| > 1e3 tol``), so that a substep too long costs a few iterations, not all.
        """
        nc = y0.shape[0]
        n = xi.shape[0]
        Y = work[0:nc]
        F1 = work[nc:2 * nc]
        F2 = work[2 * nc:3 * nc]
        rhs = work[3 * nc:5 * nc]
        r = work[5 * nc:5 * nc + n]
        prev = np.inf
        for it in range(max_newton):
            iters[i] += 1
            for j in range(nc):
                Y[j] = y0[j] + Z[j]
            _core_rates(prm, i, Y, xi, inb, deg, F1, r)
            for j in range(nc):
                Y[j] = y0[j] + Z[nc + j]
            _core_rates(prm, i, Y, xi, inb, deg, F2, r)
            for j in range(nc):
                rhs[j] = -(Z[j] - h * (_A11 * F1[j] + _A12 * F2[j]))
                rhs[nc + j] = -(Z[nc + j] - h * (_A21 * F1[j] + _A22 * F2[j]))
            _lu_solve(LU, piv, rhs)
            err = 0.0
            for j in range(2 * nc):
                Z[j] += rhs[j]
                if not np.isfinite(Z[j]):
                    return False
                v = abs(rhs[j]) / (1.0 + abs(y0[j % nc]))
                if v > err:
                    err = v
            if err <= tol:
                return True
            if prev < np.inf:
                kappa = err / prev
                if kappa < 0.5 and kappa / (1.0 - kappa) * err <= tol:
                    return True
                # diverging, or contracting too slowly to reach tol in the iterations left
                if kappa >= 1.0 or kappa ** (max_newton - it - 1) / (1.0 - kappa) * err > 1e3 * tol:
                    return False
            prev = err
        return False

    @njit(cache=True, error_model="numpy")
    def _step(prm, i, q, h, xi, inb, unom, deg, ws, luc_h, tol, max_newton, iters):
        """One Radau step of agent i over h, q (p,) updated in place; False when it fails.

        The agent's Newton matrix (LU of I - h (A (x) J), J its own Jacobian) is kept from its
        last step of the same length while the iteration keeps converging with it within 3
        iterations; otherwise (or when it fails with the old one) it is rebuilt from J here,
        as on the numpy path.  ``luc_h[i]`` is the step length of the kept matrix (-1: none),
        ``zp_h[i]`` that of the increments ``Zp[i]`` kept as the next first guess.
        """
        (kind, Acl, BK, Pinv, Gamma, K, LB, LBK, S, M, kg, sg, fr, rho, tau, c, observer, n, s) = prm
        LUc, pivc, LUz, pivz, luz_h, Zp, zp_h, Z, work, J, y0, g1, g2 = ws
        LU, piv = LUc[i], pivc[i]
        ia, ib = n + s, n + s + 1
        if kind == LV:
            # alpha' = tau xi^T Gamma xi is constant over the period: alpha at the stages is exact
            da = tau[i] * _quad(Gamma, xi)
            _z_forcing(prm, i, q, q[ia] + h * (_A11 + _A12) * da, xi, inb, unom, deg, g1)
            _z_forcing(prm, i, q, q[ia] + h * da, xi, inb, unom, deg, g2)
            if not _z_step(prm, i, q, h, g1, g2, LUz, pivz, luz_h, work):
                return False
            q[ia] += h * da
            return _finite(q)
        nc = n + 2
        for a in range(n):
            y0[a] = q[a]
        y0[n] = q[ia]
        y0[n + 1] = q[ib]
        # Newton's first guess: this agent's last stage increments where they were of this step
        # length (they change slowly once the transient is over), else zero; zero after a failure
        guess = zp_h[i] == h
        converged = False
        if luc_h[i] == h:                                   # the kept matrix first
            for j in range(2 * nc):
                Z[j] = Zp[i, j] if guess else 0.0
            guess = False
            before = iters[i]
            converged = _core_newton(prm, i, y0, h, xi, inb, deg, LU, piv, Z, tol, max_newton, work, iters)
            if not converged or iters[i] - before > 3:
                luc_h[i] = -1.0                             # rebuild at the next step (or now)
        if not converged:
            r, Pr, BKr = work[0:n], work[n:2 * n], work[2 * n:3 * n]
            _core_jacobian(prm, i, y0, xi, inb, deg, J, r, Pr, BKr)
            _radau_matrix(J, h, LU)
            if not _lu(LU, piv):
                luc_h[i] = -1.0
                return False
            luc_h[i] = h
            for j in range(2 * nc):
                Z[j] = Zp[i, j] if guess else 0.0
            if not _core_newton(prm, i, y0, h, xi, inb, deg, LU, piv, Z, tol, max_newton, work, iters):
                luc_h[i] = -1.0
                zp_h[i] = -1.0
                return False
        for j in range(2 * nc):
            Zp[i, j] = Z[j]
        zp_h[i] = h
        # z from the converged theta stages
        Y = work[0:n]
        for a in range(n):
            Y[a] = y0[a] + Z[a]
        _z_forcing(prm, i, Y, 0.0, xi, inb, unom, deg, g1)
        for a in range(n):
            Y[a] = y0[a] + Z[nc + a]
        _z_forcing(prm, i, Y, 0.0, xi, inb, unom, deg, g2)
        if not _z_step(prm, i, q, h, g1, g2, LUz, pivz, luz_h, work[n:]):
            return False
        for a in range(n):
            q[a] += Z[nc + a]
        q[ia] += Z[nc + n]
        q[ib] += Z[nc + n + 1]
        return _finite(q)

    @njit(cache=True, error_model="numpy", nogil=True)
    def advance_rows(prm, Q, dt, XI, INB, UNOM, DEG, store, tol, max_newton, max_split, split_count,
                     iters, lo, hi):
        """Advance the agents of rows lo..hi-1 (on the calling thread); returns a failed row or -1.

        Each agent crosses the period in dyadic substeps dt / 2**s of its own: a substep that
        fails is retried at s + 1 from the same state, and after one that succeeds s falls by
        one wherever the position is aligned with the coarser grid, so an agent stiff only at
        the period's start takes fine substeps there and coarse ones after.  The period starts
        at the level this agent ended its last one on (``level``, 0 once nothing is stiff:
        one step of the whole period).  It fails when a substep fails at s = max_split.
        """
        (kind, Acl, BK, Pinv, Gamma, K, LB, LBK, S, M, kg, sg, fr, rho, tau, c, observer, n, s) = prm
        p = Q.shape[1]
        nc = n + 2
        LUz, pivz, luz_h, LUc, pivc, luc_h, level, Zp, zp_h = store
        ws = (LUc, pivc, LUz, pivz, luz_h, Zp, zp_h, np.empty(2 * nc),
              np.empty(5 * nc + 3 * n + 2 * s), np.empty((nc, nc)), np.empty(nc), np.empty(s), np.empty(s))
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
                if _step(prm, i, trial, dt / (1 << lev), XI[i], INB[i], UNOM[i], DEG[i], ws, luc_h, tol,
                         max_newton, iters):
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
                split_count[i] += 1
            for j in range(p):
                Q[i, j] = q[j]
        return -1

    @njit(cache=True, error_model="numpy", nogil=True)
    def output(Q, XI, CqT, CxT, out):
        """out = Q CqT + XI CxT (k, m): a theta protocol's output (3)/(17), linear in the packed
        state and xi; one compiled function for the sampled loop's Python and compiled paths,
        so the two give the same bits."""
        for i in range(Q.shape[0]):
            for c in range(CqT.shape[1]):
                acc = 0.0
                for j in range(Q.shape[1]):
                    acc += Q[i, j] * CqT[j, c]
                for j in range(XI.shape[1]):
                    acc += XI[i, j] * CxT[j, c]
                out[i, c] = acc

    @njit(cache=True, error_model="numpy", nogil=True)
    def lv_output(Q, XI, K, Pinv, F, L, ia, z0, observer, UNOM, U):
        """The [30] baseline's nominal inputs UNOM = (alpha + xi^T P^-1 xi) K xi and output
        U = UNOM - F (z + L xi) (observer on; else U = UNOM), (k, m) each; one compiled function
        for the sampled loop's Python and compiled paths."""
        n = XI.shape[1]
        m = K.shape[0]
        s = L.shape[0]
        for i in range(Q.shape[0]):
            bxi = 0.0
            for a in range(n):
                row = 0.0
                for b in range(n):
                    row += Pinv[a, b] * XI[i, b]
                bxi += row * XI[i, a]
            gain = Q[i, ia] + bxi
            for mm in range(m):
                kx = 0.0
                for b in range(n):
                    kx += K[mm, b] * XI[i, b]
                UNOM[i, mm] = gain * kx
                U[i, mm] = UNOM[i, mm]
            if observer:
                for a in range(s):
                    dh = Q[i, z0 + a]
                    for b in range(n):
                        dh += L[a, b] * XI[i, b]
                    for mm in range(m):
                        U[i, mm] -= F[mm, a] * dh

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
    def run_c(job, job_a, job_b, job_n):
        """Call the C function ``job(job_a, job_b)`` job_n times, without the interpreter lock."""
        for _ in range(job_n):
            call_c(job, job_a, job_b)

    @njit(cache=True, error_model="numpy", nogil=True)
    def advance_serial(job, job_a, job_b, job_n, prm, Q, dt, XI, INB, UNOM, DEG, store, tol, max_newton, max_split,
                       split_count, iters):
        """:func:`advance_shared` on the calling thread alone: the job, then every agent.  No
        parallel region: with one thread a region's start and barrier cost more than they give,
        and an OpenMP team's spinning thread takes a core from whatever else runs (a campaign's
        other workers)."""
        if job != 0:
            for _ in range(job_n):
                call_c(job, job_a, job_b)
        return advance_rows(prm, Q, dt, XI, INB, UNOM, DEG, store, tol, max_newton, max_split, split_count, iters, 0,
                            Q.shape[0])

    @njit(cache=True, error_model="numpy", parallel=True, nogil=True)
    def advance_shared(job, job_a, job_b, job_n, prm, Q, dt, XI, INB, UNOM, DEG, store, tol, max_newton,
                       max_split, split_count, iters, n_threads, chunk):
        """Advance every agent's own states Q (k, p) over dt on ``n_threads`` threads that take
        chunks of ``chunk`` agents in turn (agents are independent within a period: each has
        only its own states and what it received, so who takes which chunk changes nothing).
        First, where ``job`` is not 0, one thread calls the C function ``job(job_a, job_b)``
        ``job_n`` times (a plant's physics for the period, which needs no Python), then takes
        chunks too.  Returns the index of an agent that failed even with 2**max_split
        substeps, or -1.  ``iters`` counts Newton iterations, ``split_count`` the periods each
        agent had to split."""
        k = Q.shape[0]
        counter = np.zeros(1, np.int64)
        failed = np.full(n_threads, -1, np.int64)
        for t in numba.prange(n_threads):
            if t == 0 and job != 0:
                for _ in range(job_n):
                    call_c(job, job_a, job_b)
            while True:
                lo = _fetch_add(counter, chunk)
                if lo >= k:
                    break
                f = advance_rows(prm, Q, dt, XI, INB, UNOM, DEG, store, tol, max_newton, max_split,
                                 split_count, iters, lo, min(k, lo + chunk))
                if f >= 0:
                    failed[t] = f
        for t in range(n_threads):
            if failed[t] >= 0:
                return failed[t]
        return -1
