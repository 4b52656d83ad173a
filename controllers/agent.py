"""Sampled-data controller objects: own states, local information, a stiff-stable step.

An :class:`AgentController` holds the packed states ``q_i = [theta_i, z_i, alpha_i, b_i]``
of ``k`` agents (one agent is ``k = 1``; a fleet steps in one call).  At each control
update it is given only what the agents could know:

* ``xi`` (k, n): each agent's measured relative state to its in-neighbours (and leaders),
* ``inbox_theta`` (k, n): the weighted sum of the theta_j its in-neighbours sent,
  ``sum_j a_ij theta_j`` (leaders send theta = 0),
* ``inbox_unom`` (k, m): the same for the neighbours' nominal inputs ([30] baseline
  with the observer only),

and its own in-degree ``sum_j a_ij + a_i0`` (its own edge weights).  It outputs the input
``u_i`` held for the period and advances its own states over the period.

The observers are stiff (NOTES.md §8: Jacobian spectral radius ~1e6 at t = 0), so the
own states are advanced by a method implicit in the agent's own states, with the
measurements and the neighbours' messages held for the period: by default the 2-stage
Radau IIA method (order 3, L-stable, simplified Newton to 1e-11; on the numpy path its
iteration matrix is kept across periods and rebuilt only when the iteration does not
converge with it).
``method="ros2"`` selects ROS2, a 2-stage L-stable Rosenbrock method (order 2, no
iteration, about 1.6x cheaper), which is stable but, being only linearly implicit, lets
alpha_i - b_i dip below Lemma 4's bound in the stiff first 0.1 s (measured: by 0.049 in
case 2 at 1 kHz); Radau keeps it.  The linear algebra is agent by agent in one batched
call.  When Newton does not contract the substep is halved (still implicit), so no step size
is a stability limit: the period is crossed in dyadic substeps, the fleet's together, halved
where a substep fails and doubled again where the position allows, starting each period at the
level the last one ended on (as the compiled step does agent by agent).

For the built-in protocols (static, adaptive, [30]) the Radau step runs compiled
(:mod:`controllers.kernels`, numba): the same method agent by agent, each agent keeping
its own Newton matrix (16 unknowns: z is solved apart) across periods while its iteration
converges within 3 iterations, rebuilding it from its own Jacobian otherwise, and splitting
only its own period when even that does not converge.  ``backend="numpy"`` forces the
vectorised numpy path (any protocol subclass runs there).  Threads share a period's
compiled step in chunks of agents, and one of them may first run a C function beside it (a
plant's physics for the period: ``advance(..., beside=...)``).
"""

from __future__ import annotations

import numpy as np

from controllers import kernels
from controllers.protocols import Protocol

__all__ = ["AgentController", "StepFailed", "RADAU_A"]

#: agents a thread takes at a time from a shared compiled step
_CHUNK = 8

#: Butcher matrix of the 2-stage Radau IIA method (c = 1/3, 1; stiffly accurate)
RADAU_A = np.array([[5.0 / 12.0, -1.0 / 12.0], [3.0 / 4.0, 1.0 / 4.0]])


class StepFailed(FloatingPointError):
    """The implicit step did not converge even with the finest substeps; ``row`` is the
    agent's row (None on the numpy path, which steps the agents together)."""

    def __init__(self, message: str, row: int | None = None):
        super().__init__(message)
        self.row = row


#: the finest substep a period is split into by default (s): 1 ms / 4096
FINEST_SUBSTEP = 1e-3 / 4096


class AgentController:
    """Controllers of ``k`` agents running one protocol.

    Parameters
    ----------
    protocol : controllers.Protocol
        Built for these k agents (per-agent S_i and gains).
    q0 : (k, p) ndarray
        Initial packed states.
    in_degree : (k,) ndarray
        Each agent's weighted in-degree, ``sum_j a_ij + a_i0``.
    newton_tol : float
        Newton tolerance, relative to ``1 + |q|``.
    max_split : int, optional
        A period is split into at most ``2**max_split`` substeps where Newton does not
        contract.  By default it follows the period (:meth:`levels`): at least 12 levels, and
        enough for substeps of :data:`FINEST_SUBSTEP` (1 ms / 4096, what 1 kHz control needs
        at the stiff start of the paper's cases): 16 at 10 ms, where 12 would stop the static
        protocol (rho = 32) of case 1 at t = 0.
    """

    def __init__(self, protocol: Protocol, q0, in_degree, *, method: str = "radau", newton_tol: float = 1e-11,
                 max_newton: int = 8, max_split: int | None = None, backend: str = "auto"):
        if method not in ("ros2", "radau"):
            raise ValueError(f"method should be 'ros2' or 'radau': got {method!r}")
        if backend not in ("auto", "numpy", "compiled"):
            raise ValueError(f"backend should be 'auto', 'numpy' or 'compiled': got {backend!r}")
        self.method = method
        self.protocol = protocol
        self.q = np.array(q0, dtype=float)
        self.deg = np.asarray(in_degree, float).reshape(-1)
        if self.q.shape != (protocol.k, protocol.layout.p):
            raise ValueError(f"q0 should have shape {(protocol.k, protocol.layout.p)}: got {self.q.shape}")
        if self.deg.shape != (protocol.k,):
            raise ValueError(f"in_degree should have shape ({protocol.k},): got {self.deg.shape}")
        self.newton_tol, self.max_newton, self.max_split = newton_tol, max_newton, max_split
        self.splits = 0            # periods that needed substeps (diagnostics)
        # both Radau stages of every agent evaluated in one call: the protocol for [agents, agents]
        k = protocol.k
        self._pr2 = protocol.subset(np.concatenate([np.arange(k), np.arange(k)]))
        self._Z_prev = None          # last converged stage increments and their step: Newton's first guess
        self._newton = None          # (h, inverse Newton matrix) reused across periods
        self._level = 0              # numpy path: the substep level the last period ended on
        self._kernel = None
        prm = kernels.kernel_params(protocol) if method == "radau" and kernels.available() else None
        if backend == "compiled" and prm is None:
            raise ValueError(f"no compiled step for protocol {type(protocol).__name__} with method {method!r}"
                             + ("" if kernels.available() else " (numba is not installed)"))
        if backend != "numpy" and prm is not None:
            s_ = protocol.s
            self._kernel = {
                "prm": prm, "splits": np.zeros(k, np.int64), "iters": np.zeros(k, np.int64),
                # per agent: the z stages' LU (by step length) and the core Newton matrix's LU, kept
                "store": (np.zeros((k, 2 * s_, 2 * s_)), np.zeros((k, 2 * s_), np.int64), np.full(k, -1.0),
                          np.zeros((k, 2 * (protocol.n + 2), 2 * (protocol.n + 2))),
                          np.zeros((k, 2 * (protocol.n + 2)), np.int64), np.full(k, -1.0),
                          np.zeros(k, np.int64),      # the substep level it ended its last period on
                          np.zeros((k, 4 * (protocol.n + 2))), np.full(k, -1.0)),  # its last core increments
                "no_unom": np.zeros((k, protocol.m)),
                # threads sharing a step without a job beside it: none but the caller's under
                # 16 agents a thread (waking one costs more)
                "threads": max(1, min(kernels.threads(), k // 16)),
            }
        self.backend = "compiled" if self._kernel is not None else "numpy"
        # the built-in theta protocols' output (3)/(17) is linear, u = c K theta - F (z + L xi):
        # one product with the packed state and one with xi instead of some ten numpy calls
        self._out = None
        if self._kernel is not None and prm[0] in (kernels.STATIC, kernels.ADAPTIVE):
            lay = protocol.layout
            Cq = np.zeros((protocol.m, lay.p))
            Cq[:, lay.theta] = protocol.c * protocol.K
            Cx = np.zeros((protocol.m, protocol.n))
            if protocol.observer:
                Cq[:, lay.z] = -protocol.F
                Cx = -protocol.F @ protocol.L
            self._out = (Cq.T.copy(), Cx.T.copy())
        # the [30] baseline's nominal input and output, compiled (lv_output)
        self._lv = None
        if self._kernel is not None and prm[0] == kernels.LV:
            lay = protocol.layout
            self._lv = tuple(np.ascontiguousarray(a, float) for a in (protocol.K, protocol.Pinv, protocol.F,
                                                                     protocol.L)) + (
                int(lay.alpha), int(lay.z.start), bool(protocol.observer))

    # ----------------------------------------------------------------- messages
    @property
    def theta(self) -> np.ndarray:
        """The observer states sent to out-neighbours, (k, n)."""
        return self.q[:, self.protocol.layout.theta]

    def nominal(self, xi, inbox_theta, deg=None) -> np.ndarray:
        """Nominal inputs at the current states (sent to out-neighbours by [30]), (k, m)."""
        if self._lv is not None:
            return self._lv_output(xi)[0]
        return self.protocol.nominal(self.q, xi, self._e(self.q, inbox_theta, deg))

    def _lv_output(self, xi):
        k, m = self.protocol.k, self.protocol.m
        unom, u = np.empty((k, m)), np.empty((k, m))
        kernels.lv_output(self.q, np.ascontiguousarray(xi, float), *self._lv, unom, u)
        return unom, u

    def _degree(self, deg):
        """The weight of each agent's e_i this period: ``deg`` as the communication layer gave it
        (the links it heard, :mod:`dacdr.faults.network`), or its in-degree."""
        return self.deg if deg is None else np.asarray(deg, float).reshape(-1)

    def _e(self, q, inbox_theta, deg=None):
        # e_i = sum_j a_ij (theta_i - theta_j) + a_i0 theta_i
        return self._degree(deg)[:, None] * q[:, self.protocol.layout.theta] - inbox_theta

    def _w(self, q, xi, e, inbox_unom, deg=None):
        if not self.protocol.needs_w:
            return None
        return self._degree(deg)[:, None] * self.protocol.nominal(q, xi, e) - inbox_unom

    # ------------------------------------------------------------------ output
    def control(self, xi, inbox_theta, deg=None) -> np.ndarray:
        """(3)/(17): the input to hold over the coming period, (k, m).  ``deg``: the weight of
        each agent's e_i this period (default: its in-degree; see :meth:`advance`)."""
        if self._out is not None:
            u = np.empty((self.protocol.k, self.protocol.m))
            kernels.output(self.q, np.ascontiguousarray(xi, float), *self._out, u)
            return u
        if self._lv is not None:
            return self._lv_output(xi)[1]
        return self.protocol.control(self.q, xi, self._e(self.q, inbox_theta, deg))

    def dhat(self, xi) -> np.ndarray:
        """(7): disturbance estimate, (k, s)."""
        return self.protocol.dhat(self.q, xi)

    # -------------------------------------------------------------------- step
    def rates(self, q, xi, inbox_theta, inbox_unom=None, deg=None):
        e = self._e(q, inbox_theta, deg)
        return self.protocol.rates(q, xi, e, self._w(q, xi, e, inbox_unom, deg))

    def own_jacobian(self, q, xi, inbox_theta, deg=None) -> np.ndarray:
        """d q' / d q_own with measurements and messages held, (k, p, p)."""
        pr, lay = self.protocol, self.protocol.layout
        dg = self._degree(deg)
        e = self._e(q, inbox_theta, dg)
        J = pr.jacobians(q, xi, e)
        Jq = J["Fq"].copy()
        Jq[:, :, lay.theta] += dg[:, None, None] * J["Fe"]
        if pr.needs_w:
            dN = J["Nq"].copy()
            dN[:, :, lay.theta] += dg[:, None, None] * J["Ne"]
            Jq += dg[:, None, None] * np.matmul(J["Fw"], dN)
        return Jq

    def advance(self, dt: float, xi, inbox_theta, inbox_unom=None, *, deg=None, beside=None) -> None:
        """Advance the own states over one control period ``dt`` (s), inputs held.

        ``deg``: the weight of each agent's e_i (and w_i) this period, as the communication
        layer gives it with the inboxes (the links whose message it uses); default its
        in-degree, every link heard.

        ``beside = (fn, a, b, n)``: a C function ``void fn(void *a, void *b)`` (addresses as
        ints) to call n times in this period beside the step, without the interpreter lock,
        e.g. a plant's physics for the period.  On the compiled backend one of the step's
        threads runs it first and then takes its share of the agents; otherwise it runs
        before the step.  The function must not touch these controllers' arrays.
        """
        if beside is not None and (self._kernel is None or not self.protocol.has_dynamics):
            kernels.run_c(*beside)
            beside = None
        if not self.protocol.has_dynamics:
            return
        if self._kernel is not None:
            return self._advance_compiled(dt, xi, inbox_theta, inbox_unom, beside, deg)
        # dyadic substeps dt / 2**lev, the fleet's together, as the compiled step does agent by agent:
        # a substep that fails is retried at lev + 1 from the same state, after one that succeeds lev
        # falls by one where the position is aligned with the coarser grid, and a period starts at
        # the level the last one ended on
        levels = self.levels(dt)
        step = self._ros2_step if self.method == "ros2" else self._radau_step
        full = 1 << levels                      # the period in units of its finest substep
        lev, pos, split, q = min(self._level, levels), 0, False, self.q
        while pos < full:
            width = 1 << (levels - lev)
            q_new = step(q, dt / (1 << lev), xi, inbox_theta, inbox_unom, self._degree(deg))
            if q_new is not None:
                q, pos = q_new, pos + width
                if lev > 0:
                    split = True
                    if pos % (2 * width) == 0:
                        lev -= 1
            elif lev < levels:
                lev += 1
            else:
                raise StepFailed(f"the controllers' implicit step did not converge even with {2 ** levels} "
                                 f"substeps of a {dt:g} s period")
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

    def _kernel_args(self, dt, xi, inbox_theta, inbox_unom, deg=None) -> tuple:
        """The compiled step's arguments up to its rows; args[1] is the new state array."""
        kn = self._kernel
        unom = kn["no_unom"] if inbox_unom is None else np.ascontiguousarray(inbox_unom, float)
        q = self.q.copy()             # a new array each period: whoever holds the old one keeps it
        return (kn["prm"], q, float(dt), np.ascontiguousarray(xi, float), np.ascontiguousarray(inbox_theta, float),
                unom, np.ascontiguousarray(self._degree(deg), float), kn["store"], self.newton_tol, self.max_newton,
                self.levels(dt),
                kn["splits"], kn["iters"])

    def _commit_compiled(self, args, failed: int, splits_before: int) -> None:
        """Take the compiled step's new states, or raise as :meth:`advance` does."""
        if failed >= 0:
            raise StepFailed(f"agent row {failed}: the controller's implicit step did not converge even "
                             f"with {2 ** self.levels(args[2])} substeps of a {args[2]:g} s period", int(failed))
        self.q = args[1]
        if int(self._kernel["splits"].sum()) > splits_before:
            self.splits += 1

    def _advance_compiled(self, dt, xi, inbox_theta, inbox_unom, beside=None, deg=None):
        kn = self._kernel
        before = int(kn["splits"].sum())
        args = self._kernel_args(dt, xi, inbox_theta, inbox_unom, deg)
        if beside is not None and kernels.threads() == 1:
            failed = kernels.advance_serial(*beside, *args)
        elif beside is not None:
            failed = kernels.advance_shared(*beside, *args, kernels.threads(), _CHUNK)
        elif kn["threads"] > 1:
            failed = kernels.advance_shared(0, 0, 0, 0, *args, kn["threads"], _CHUNK)
        else:                         # no parallel region: nothing to wake
            failed = kernels.advance_rows(*args, 0, self.protocol.k)
        self._commit_compiled(args, failed, before)

    def compiled_parts(self, dt: float) -> dict | None:
        """What a compiled loop needs to run this controller's output and step itself, period
        after period (:mod:`dacdr.testbed.loop`), or None where it cannot: no compiled step
        (a protocol of your own, or the ROS2 method) or nothing to integrate.  ``out_kind``:
        0 for the theta protocols' linear output (``CqT``, ``CxT``), 1 for the [30] baseline
        (``lv``: its :func:`controllers.kernels.lv_output` parameters; ``needs_w``: its nominal
        inputs are sent).  The loop writes a copy of :attr:`q`; :meth:`took_periods` takes it
        back.  ``dt``: the period."""
        kn = self._kernel
        if kn is None or (self._out is None and self._lv is None) or not self.protocol.has_dynamics:
            return None
        m, n = self.protocol.m, self.protocol.n
        if self._out is not None:
            out_kind, CqT, CxT = 0, self._out[0], self._out[1]
            lv = (np.zeros((m, n)), np.zeros((n, n)), np.zeros((m, self.protocol.s)), np.zeros((self.protocol.s, n)),
                  0, 0, False)
        else:
            out_kind, CqT, CxT, lv = 1, np.zeros((self.protocol.layout.p, m)), np.zeros((n, m)), self._lv
        return {"prm": kn["prm"], "store": kn["store"], "splits": kn["splits"], "iters": kn["iters"],
                "deg": self.deg, "tol": float(self.newton_tol), "max_newton": int(self.max_newton),
                "max_split": self.levels(dt), "out_kind": out_kind, "CqT": CqT, "CxT": CxT, "lv": lv,
                "needs_w": bool(self.protocol.needs_w), "no_unom": kn["no_unom"], "n_theta": int(n),
                "chunk": _CHUNK}

    def took_periods(self, q: np.ndarray, split_periods: int) -> None:
        """The states a compiled loop advanced (see :meth:`compiled_parts`), and how many of its
        periods needed substeps."""
        self.q = q
        self.splits += int(split_periods)

    def _ros2_step(self, q0, h, xi, inbox_theta, inbox_unom, deg):
        """ROS2 (Verwer et al. 1999): 2-stage Rosenbrock, order 2, L-stable, exact own Jacobian.

        (I - g h J) k1 = f(q0);  (I - g h J) k2 = f(q0 + h k1) - 2 k1;
        q1 = q0 + h (3 k1 + k2) / 2,  g = 1 + 1/sqrt(2).
        Linearly implicit: one Jacobian and one factorisation per step, no iteration.
        """
        k, p = q0.shape
        g = 1.0 + 1.0 / np.sqrt(2.0)
        J = self.own_jacobian(q0, xi, inbox_theta, deg)
        Minv = np.linalg.inv(np.eye(p) - (g * h) * J)
        k1 = np.matmul(Minv, self.rates(q0, xi, inbox_theta, inbox_unom, deg)[:, :, None])[:, :, 0]
        f1 = self.rates(q0 + h * k1, xi, inbox_theta, inbox_unom, deg)
        k2 = np.matmul(Minv, (f1 - 2.0 * k1)[:, :, None])[:, :, 0]
        q1 = q0 + h * (1.5 * k1 + 0.5 * k2)
        if not np.all(np.isfinite(q1)):
            return None
        return q1

    def _stage_rates(self, Y, xi2, inbox2, unom2, deg2):
        """Rates at both stages, Y (2k, p) = [stage 1 of every agent, stage 2 of every agent]."""
        pr = self._pr2
        e = deg2[:, None] * Y[:, pr.layout.theta] - inbox2
        w = deg2[:, None] * pr.nominal(Y, xi2, e) - unom2 if pr.needs_w else None
        return pr.rates(Y, xi2, e, w)

    def _radau_step(self, q0, h, xi, inbox_theta, inbox_unom, deg):
        # simplified Newton: the iteration matrix is kept from the last period of the same length
        # and rebuilt (from J at q0) only when the iteration does not converge with it
        if self._newton is not None and self._newton[0] == h:
            q1 = self._radau_newton(q0, h, xi, inbox_theta, inbox_unom, self._newton[1], deg)
            if q1 is not None:
                return q1
        Minv = self._newton_matrix(q0, h, xi, inbox_theta, deg)
        q1 = self._radau_newton(q0, h, xi, inbox_theta, inbox_unom, Minv, deg)
        self._newton = (h, Minv) if q1 is not None else None
        return q1

    def _newton_matrix(self, q0, h, xi, inbox_theta, deg):
        """Inverse of I - h (A (x) J) with J the own Jacobian at q0, (k, 2p, 2p)."""
        k, p = q0.shape
        A = RADAU_A
        J0 = self.own_jacobian(q0, xi, inbox_theta, deg)
        eye = np.eye(p)
        M = np.empty((k, 2 * p, 2 * p))
        for a in range(2):
            for b in range(2):
                M[:, a * p:(a + 1) * p, b * p:(b + 1) * p] = (a == b) * eye - h * A[a, b] * J0
        return np.linalg.inv(M)

    def _radau_newton(self, q0, h, xi, inbox_theta, inbox_unom, Minv, deg):
        k, p = q0.shape
        A = RADAU_A
        deg2 = np.concatenate([deg, deg])
        xi2 = np.concatenate([xi, xi])
        inbox2 = np.concatenate([inbox_theta, inbox_theta])
        unom2 = np.concatenate([inbox_unom, inbox_unom]) if inbox_unom is not None else None
        # first guess: the previous step's stage increments (they change slowly once the
        # transient is over); zero for a new step size
        if self._Z_prev is not None and self._Z_prev[0] == h:
            Z = self._Z_prev[1].copy()
        else:
            Z = np.zeros((2, k, p))                                  # stage increments
        scale = 1.0 + np.abs(q0)
        prev = np.inf
        for _ in range(self.max_newton):
            Fs = self._stage_rates((q0 + Z).reshape(2 * k, p), xi2, inbox2, unom2, deg2).reshape(2, k, p)
            G = Z - h * np.einsum("ab,bkp->akp", A, Fs)
            rhs = -G.transpose(1, 0, 2).reshape(k, 2 * p, 1)
            dZ = np.matmul(Minv, rhs).reshape(k, 2, p).transpose(1, 0, 2)
            Z = Z + dZ
            if not np.all(np.isfinite(Z)):
                self._Z_prev = None
                return None
            err = np.max(np.abs(dZ) / scale[None])
            if err <= self.newton_tol:
                self._Z_prev = (h, Z)
                return q0 + Z[1]
            if err >= prev and err > 1e3 * self.newton_tol:   # not contracting: split the period
                self._Z_prev = None
                return None
            prev = err
        self._Z_prev = None
        return None
