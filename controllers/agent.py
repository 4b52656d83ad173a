"""Sampled-data controller objects: own states, local information, a stiff-stable step.

An :class:`AgentController` holds the packed states ``q_i`` of ``k`` agents running one
protocol (:class:`controllers.bound.BoundProtocol`; one agent is ``k = 1``, a fleet steps in one
call).  At each control update it is given only what the agents could know:

* ``xi`` (k, n): each agent's measured relative state to its in-neighbours (and leaders),
* ``inbox`` (k, P): the weighted sum of the messages its in-neighbours sent,
  ``sum_j a_ij m_j`` (leaders send 0),
* ``deg`` (k,): the weight of each agent's e_i, its in-degree ``sum_j a_ij + a_i0`` where every
  message was heard (the communication layer says otherwise),

so that ``e_i = deg_i m_i - inbox_i`` with its own message m_i.  It outputs the input ``u_i``
held for the period and advances its own states over the period.

The observers are stiff (docs/conventions.md, stiffness: Jacobian spectral radius ~1e6 at t = 0), so the own
states are advanced by a method implicit in the agent's own states, with the measurements and
the neighbours' messages held for the period: the 2-stage Radau IIA method (order 3, L-stable,
simplified Newton to 1e-11), compiled per agent (:mod:`controllers.kernels`): each agent keeps
its own Newton matrix across periods while its iteration converges within 3 iterations,
rebuilds it from its own Jacobian otherwise, and splits only its own period into dyadic
substeps when even that does not converge.  Threads share a period's compiled step in chunks
of agents, and one of them may first run a C function beside it (a plant's physics for the
period: ``advance(..., beside=...)``).

``backend="numpy"`` runs the same method another way, as a check of the compiled one: the
whole system of every agent at once in numpy (no linear states apart, the fleet's substeps
together), with the same Newton rule (:func:`controllers.kernels.newton_verdict`).
"""

from __future__ import annotations

import numpy as np

from controllers import abi, kernels, native
from controllers.bound import ProtocolFailed

__all__ = ["AgentController", "LoopTypes", "StepFailed", "RADAU_A", "FINEST_SUBSTEP"]

#: agents a thread takes at a time from a shared compiled step
_CHUNK = 8

#: Butcher matrix of the 2-stage Radau IIA method (c = 1/3, 1; stiffly accurate)
RADAU_A = np.array([[5.0 / 12.0, -1.0 / 12.0], [3.0 / 4.0, 1.0 / 4.0]])
_RADAU_C = np.array([1.0 / 3.0, 1.0])

#: the finest substep a period is split into by default (s): 1 ms / 2**26 (15 ps), deep enough that
#: the splitting, not this floor, decides: the static protocol of case 1 at t = 0 needs some 1 ms /
#: 4096 at rho = 32 and finer from rho = 50 (docs/testbed.md); a period only splits where Newton
#: fails, so a floor deeper than needed costs nothing
FINEST_SUBSTEP = 1e-3 / 2 ** 26


def not_converged(dt: float, levels: int) -> str:
    """Why a step failed, a period ``dt`` split ``levels`` times: ``the controllers' implicit step did
    not converge even with 2^30 substeps (9.31e-12 s each) of a 0.01 s period``."""
    return (f"the controllers' implicit step did not converge even with 2^{levels} substeps "
            f"({dt / 2 ** levels:.3g} s each) of a {dt:g} s period")


class StepFailed(FloatingPointError):
    """The implicit step did not converge even with the finest substeps; ``row`` is the
    agent's row (None on the numpy path, which steps the agents together)."""

    def __init__(self, message: str, row: int | None = None):
        super().__init__(message)
        self.row = row


def _kernel(protocol, compiled: bool = True) -> dict:
    """What the compiled step keeps of the controllers of ``protocol`` (:meth:`AgentController.stepper`)."""
    k = protocol.k
    return {
        "protocol": protocol.kernel_params(compiled=compiled), "splits": np.zeros(k, np.int64),
        "iters": np.zeros(k, np.int64), "store": kernels.store(k, len(protocol.core), len(protocol.linear)),
        # threads sharing a step without a job beside it: none but the caller's under
        # 16 agents a thread (waking one costs more)
        "threads": max(1, min(kernels.threads(), k // 16)),
    }


class AgentController:
    """Controllers of ``k`` agents running one protocol.

    Parameters
    ----------
    protocol : controllers.bound.BoundProtocol
        Bound to these k agents.
    q0 : (k, p) ndarray
        Initial packed states.
    in_degree : (k,) ndarray
        Each agent's weighted in-degree, ``sum_j a_ij + a_i0``.
    newton_tol : float
        Newton tolerance, relative to ``1 + |q|``.
    max_split : int, optional
        A period is split into at most ``2**max_split`` substeps where Newton does not
        contract.  By default it follows the period (:meth:`levels`): at least 12 levels, and
        enough for substeps of :data:`FINEST_SUBSTEP` (1 ms / 2**26): 26 at 1 ms, 30 at 10 ms.
    backend : "compiled" or "numpy"
    """

    def __init__(self, protocol, q0, in_degree, *, newton_tol: float = 1e-11, max_newton: int = 8,
                 max_split: int | None = None, backend: str = "compiled"):
        if backend not in ("numpy", "compiled"):
            raise ValueError(f"backend should be 'compiled' or 'numpy': got {backend!r}")
        self.protocol = protocol
        self.q = np.array(q0, dtype=float)
        self.deg = np.asarray(in_degree, float).reshape(-1)
        k = protocol.k
        if self.q.shape != (k, protocol.p):
            raise ValueError(f"q0 should have shape {(k, protocol.p)}: got {self.q.shape}")
        if self.deg.shape != (k,):
            raise ValueError(f"in_degree should have shape ({k},): got {self.deg.shape}")
        self.newton_tol, self.max_newton, self.max_split = newton_tol, max_newton, max_split
        self.backend = backend
        self.splits = 0            # periods that needed substeps (diagnostics)
        self.kernel = _kernel(protocol) if backend == "compiled" and protocol.has_dynamics else None
        self._entries = {}           # the compiled step's functions, typed at their first call (abi.Typed)
        self._rows = None            # the row step's compiled function (stepper)
        self._steppers = {}          # the steps made (stepper), by period, threads and Newton's settings
        self._Z_prev = None          # last converged stage increments and their step: Newton's first guess
        self._newton = None          # (h, inverse Newton matrix) reused across periods
        self._level = 0              # the substep level the last period ended on

    # ----------------------------------------------------------------- messages
    def message(self, xi, t: float = 0.0) -> np.ndarray:
        """What each agent sends its out-neighbours now, (k, P)."""
        return self.protocol.message(self.q, xi, t)

    def _degree(self, deg):
        """The weight of each agent's e_i this period: ``deg`` as the communication layer gave it
        (the links it heard, :mod:`dacdr.faults.network`), or its in-degree."""
        return self.deg if deg is None else np.asarray(deg, float).reshape(-1)

    def combination(self, xi, inbox, deg=None, t: float = 0.0) -> np.ndarray:
        """e_i = deg_i m_i - inbox_i, (k, P)."""
        return self.protocol.combination(self.q, xi, self._inbox(inbox), self._degree(deg), t)

    def _inbox(self, inbox):
        if inbox is None:
            return np.zeros((self.protocol.k, self.protocol.P))
        return inbox

    # ------------------------------------------------------------------ output
    def control(self, xi, inbox, deg=None, t: float = 0.0) -> np.ndarray:
        """The input to hold over the coming period, (k, m).  ``deg``: the weight of each agent's
        e_i this period (default: its in-degree)."""
        return self.protocol.control(self.q, xi, self.combination(xi, inbox, deg, t), t)

    def outputs(self, xi, inbox, deg=None, t: float = 0.0) -> dict:
        """The protocol's logged outputs by name (dhat of (7)), each (k, size)."""
        return self.protocol.outputs(self.q, xi, self.combination(xi, inbox, deg, t), t)

    # -------------------------------------------------------------------- step
    def advance(self, dt: float, xi, inbox, *, deg=None, beside=None, t: float = 0.0) -> None:
        """Advance the own states over one control period [t, t + dt] (s), inputs held.

        ``deg``: the weight of each agent's e_i this period, as the communication layer gives it
        with the inbox (the links whose message it uses); default its in-degree, every link heard.

        ``beside = (fn, a, b, n)``: a C function ``void fn(void *a, void *b)`` (addresses as
        ints) to call n times in this period beside the step, without the interpreter lock,
        e.g. a plant's physics for the period.  On the compiled backend one of the step's
        threads runs it first and then takes its share of the agents; otherwise it runs
        before the step.  The function must not touch these controllers' arrays.
        """
        if beside is not None:
            beside = kernels.Job(*beside)
        if beside is not None and self.kernel is None:
            self._call(kernels.run_c, beside)
            beside = None
        if not self.protocol.has_dynamics:
            return
        inbox = self._inbox(inbox)
        if self.kernel is not None:
            return self._advance_compiled(dt, xi, inbox, beside, deg, t)
        # dyadic substeps dt / 2**lev, the fleet's together, as the compiled step does agent by agent:
        # a substep that fails is retried at lev + 1 from the same state, after one that succeeds lev
        # falls by one where the position is aligned with the coarser grid, and a period starts at
        # the level the last one ended on
        levels = self.levels(dt)
        full = 1 << levels                      # the period in units of its finest substep
        lev, pos, split, q = min(self._level, levels), 0, False, self.q
        xi = np.ascontiguousarray(xi, float)
        inbox = np.ascontiguousarray(inbox, float)
        while pos < full:
            width = 1 << (levels - lev)
            q_new = self._radau_step(q, t + dt * pos / full, dt / (1 << lev), xi, inbox, self._degree(deg))
            if q_new is not None:
                q, pos = q_new, pos + width
                if lev > 0:
                    split = True
                    if pos % (2 * width) == 0:
                        lev -= 1
            elif lev < levels:
                lev += 1
            else:
                raise StepFailed(not_converged(dt, levels))
        self._level = lev
        if split:
            self.splits += 1
        self.q = q

    def levels(self, dt: float) -> int:
        """How many times a period ``dt`` may be halved: ``max_split`` where given, else at
        least 12 and enough for substeps of :data:`FINEST_SUBSTEP`."""
        if self.max_split is not None:
            return int(self.max_split)
        return max(12, int(np.ceil(np.log2(dt / FINEST_SUBSTEP) - 1e-9)))

    def stepper(self, dt: float, threads: int | None = None):
        """The compiled step of periods ``dt`` (:class:`controllers.kernels.Stepper`) on ``threads``
        threads (default: numba's; its ``threads`` field None for one): the protocol, what each agent keeps across periods, Newton's
        settings and the counters; None where it has nothing to integrate or runs on the numpy
        backend.  A compiled loop (:mod:`dacdr.testbed.loop`) runs the step with it period after
        period; the loop writes a copy of :attr:`q`, and :meth:`took_periods` takes it back."""
        kn = self.kernel
        if kn is None:
            return None
        n = kernels.threads() if threads is None else int(threads)
        key = (float(dt), n, self.newton_tol, self.max_newton, self.max_split)
        if key in self._steppers:    # made once: a run asks for it every period
            return self._steppers[key]
        fields = (kn["protocol"], kn["store"], float(self.newton_tol), int(self.max_newton), self.levels(dt),
                  kn["splits"], kn["iters"])
        if self._rows is None:       # the row step, once per controller: one for every thread count
            self._rows = kernels.rows_of(kernels.Stepper(*fields, None, _CHUNK, native.NONE))
        self._steppers[key] = kernels.Stepper(*fields, None if n == 1 else n, _CHUNK, self._rows)
        return self._steppers[key]

    def _advance_compiled(self, dt, xi, inbox, beside=None, deg=None, t=0.0):
        kn = self.kernel
        before = int(kn["splits"].sum())
        n = kernels.threads()
        st = self.stepper(dt, n if beside is not None else kn["threads"])
        q = self.q.copy()             # a new array each period: whoever holds the old one keeps it
        t, dt = float(t), float(dt)
        xi, inbox = np.ascontiguousarray(xi, float), np.ascontiguousarray(inbox, float)
        deg = np.ascontiguousarray(self._degree(deg), float)
        if beside is not None and n == 1:
            fn, args = kernels.advance_serial, (beside, st, q, t, dt, xi, inbox, deg)
        elif beside is not None:
            fn, args = kernels.advance_shared, (beside, st, q, t, dt, xi, inbox, deg)
        elif kn["threads"] > 1:
            fn, args = kernels.advance_shared, (kernels.NO_JOB, st, q, t, dt, xi, inbox, deg)
        else:                             # no parallel region: nothing to wake
            fn, args = kernels.advance_rows, (st, q, t, dt, xi, inbox, deg, 0, self.protocol.k)
        with abi.quiet():
            failed = self._call(fn, *args)
        if failed <= -2:
            self.equations_raised(-2 - failed, xi, inbox, deg, t, dt)
        if failed >= 0:
            raise StepFailed(f"agent row {failed}: {not_converged(dt, self.levels(dt))}", int(failed))
        self.q = q
        if int(kn["splits"].sum()) > before:
            self.splits += 1

    def _call(self, fn, *args):
        """``fn(*args)`` for a compiled ``fn``, typed at its first call (:func:`controllers.abi.entry`):
        the arguments' types stay those of the first period."""
        if fn not in self._entries:
            self._entries[fn] = abi.Typed(fn)
        return self._entries[fn](*args)

    def equations_raised(self, row: int, XI, INB, DEG, t: float, dt: float | None = None):
        """The compiled step of agent ``row`` over the period [t, t + dt] met an equation that
        raised: raise what the same equations raise in Python, the exception itself.  First at
        the agent's state of the period's start; where they do not raise there (an equation that
        raised at a stage of the step, at another time or state), the period again for this agent
        alone on the numpy backend, whose every call of an equation is run again in Python where
        it raises (:meth:`BoundProtocol.explain`).  :class:`controllers.ProtocolFailed` where
        Python does not reproduce it."""
        sub = self.protocol.subset([row])
        q, xi = self.q[[row]], np.asarray(XI)[[row]]
        inbox, deg = np.asarray(INB)[[row]], np.asarray(DEG, float)[[row]]
        e = sub.combination(q, xi, inbox, deg, t)
        try:
            sub.explain("rates", 0, q[0], xi[0], e[0], t, row=row)
        except ProtocolFailed:
            if dt is None:
                raise
            again = AgentController(sub, q, self.deg[[row]], newton_tol=self.newton_tol, max_newton=self.max_newton,
                                    max_split=self.max_split, backend="numpy")
            again._level = int(self.kernel["store"].level[row]) if self.kernel is not None else self._level
            try:
                with np.errstate(all="ignore"):
                    again.advance(dt, xi, inbox, deg=deg, t=t)
            except StepFailed:
                pass
            raise

    def took_periods(self, q: np.ndarray, split_periods: int) -> None:
        """The states a compiled loop advanced (see :meth:`stepper`), and how many of its
        periods needed substeps."""
        self.q = q
        self.splits += int(split_periods)

    # -------------------------------------------------------------- numpy path
    def _stage_rates(self, Y, t2, xi, inbox, deg):
        """Rates at both stages, Y (2, k, p), at the stage times t2 (2,)."""
        pr = self.protocol
        return np.stack([pr.rates(Y[s], xi, pr.combination(Y[s], xi, inbox, deg, t2[s]), t2[s]) for s in range(2)])

    def _radau_step(self, q0, t, h, xi, inbox, deg):
        # simplified Newton: the iteration matrix is kept from the last period of the same length
        # and rebuilt (from J at q0) only when the iteration does not converge with it
        if self._newton is not None and self._newton[0] == h:
            q1 = self._radau_newton(q0, t, h, xi, inbox, self._newton[1], deg)
            if q1 is not None:
                return q1
        Minv = self._newton_matrix(q0, t, h, xi, inbox, deg)
        q1 = self._radau_newton(q0, t, h, xi, inbox, Minv, deg)
        self._newton = (h, Minv) if q1 is not None else None
        return q1

    def _newton_matrix(self, q0, t, h, xi, inbox, deg):
        """Inverse of I - h (A (x) J) with J the own Jacobian at q0, (k, 2p, 2p)."""
        k, p = q0.shape
        J0 = self.protocol.own_jacobian(q0, xi, inbox, deg, t)
        eye = np.eye(p)
        M = np.empty((k, 2 * p, 2 * p))
        for a in range(2):
            for b in range(2):
                M[:, a * p:(a + 1) * p, b * p:(b + 1) * p] = (a == b) * eye - h * RADAU_A[a, b] * J0
        return np.linalg.inv(M)

    def _radau_newton(self, q0, t, h, xi, inbox, Minv, deg):
        k, p = q0.shape
        A = RADAU_A
        t2 = t + _RADAU_C * h
        # first guess: the previous step's stage increments (they change slowly once the
        # transient is over); zero for a new step size
        if self._Z_prev is not None and self._Z_prev[0] == h:
            Z = self._Z_prev[1].copy()
        else:
            Z = np.zeros((2, k, p))                                  # stage increments
        scale = 1.0 + np.abs(q0)
        prev = np.inf
        for it in range(self.max_newton):
            Fs = self._stage_rates(q0 + Z, t2, xi, inbox, deg)
            G = Z - h * np.einsum("ab,bkp->akp", A, Fs)
            rhs = -G.transpose(1, 0, 2).reshape(k, 2 * p, 1)
            dZ = np.matmul(Minv, rhs).reshape(k, 2, p).transpose(1, 0, 2)
            Z = Z + dZ
            if not np.all(np.isfinite(Z)):
                self._Z_prev = None
                return None
            err = float(np.max(np.abs(dZ) / scale[None]))
            verdict = kernels.newton_verdict(err, prev, it, self.max_newton, self.newton_tol)
            if verdict == kernels.CONVERGED:
                self._Z_prev = (h, Z)
                return q0 + Z[1]
            if verdict == kernels.DIVERGED:
                self._Z_prev = None
                return None
            prev = err
        self._Z_prev = None
        return None


class LoopTypes:
    """The controllers of ``protocol`` as a compiled loop of whole periods sees them
    (:func:`dacdr.testbed.loop.periods_runner`: :meth:`stepper`, :attr:`q`, :attr:`deg`), of
    the same types as :class:`AgentController`'s, with nothing of the protocol compiled (its
    functions' addresses are 0): a compile ahead (:mod:`dacdr.warm`) types the loop with them
    while the protocol compiles elsewhere.  A loop given them must never run."""

    def __init__(self, protocol, *, newton_tol: float = 1e-11, max_newton: int = 8, max_split: int | None = None):
        self.protocol = protocol
        self.q = np.zeros((protocol.k, protocol.p))
        self.deg = np.zeros(protocol.k)
        self.newton_tol, self.max_newton, self.max_split = newton_tol, max_newton, max_split
        self.kernel = _kernel(protocol, compiled=False) if protocol.has_dynamics else None
        self._rows = None
        self._steppers = {}

    levels = AgentController.levels
    stepper = AgentController.stepper

    def compile_serial(self, dt: float, physics_steps: int) -> None:
        """Compile (or read from numba's cache) the serial step a period from Python takes on one
        thread with a plant's physics beside (:meth:`AgentController.advance` with ``beside``:
        :func:`controllers.kernels.advance_serial`), for the types it is called with; nothing runs."""
        st = self.stepper(dt, 1)
        if st is None:
            return
        pr = self.protocol
        abi.entry(kernels.advance_serial, kernels.Job(0, 0, 0, int(physics_steps)), st, np.zeros((pr.k, pr.p)), 0.0,
                  float(dt), np.zeros((pr.k, pr.n)), np.zeros((pr.k, pr.P)), np.zeros(pr.k))
