"""Sampled-data closed loops: controllers at ``control_rate`` on a plant that advances
between updates with the input held.

Timing has one owner (STYLE.md habit 4): :func:`check_rates` fixes the physics step,
the control period (an integer multiple of it) and the log period (an integer multiple
of the control period), and says so when they do not divide.

The loop gives each controller only what its agent can know: the **sensing layer**
forms its measured relative states to its in-neighbours and leaders from the plant's
measured states, ``xi_i = sum_j a_ij (x_i - x_j) + a_i0 (x_i - x_0)``; the
**communication layer** delivers the messages its in-neighbours sent along the directed
graph (``theta_j``, and for the [30] baseline with observer the nominal inputs), summed
with the agent's own in-edge weights.  Both are sparse products over the fleet, compiled
(numba) over the graph's CSR rows: scipy's sparse product costs some 10 us a call whatever
the size, more than the rest of a period's sensing at 100 agents.

This module is theory-side: it imports no MuJoCo.  The plants are duck-typed objects with
``measure() -> (x_F, x_L)``, ``apply(u_F)`` (held input), ``advance(dt)``,
``extras() -> dict`` (what the plant logs beside the states), and optionally
``native_step(dt) -> (fn, a, b, n) | None`` and ``stepped()``: a C function that steps its
period (``fn(a, b)``, n times) without Python, which the controllers' step then runs on
one of its threads beside theirs (``AgentController.advance(..., beside=...)``), and the
plant's bookkeeping after it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numba import njit
from scipy.linalg import expm

from controllers import AgentController, StepFailed
from dacdr.errors import ConfigError, DivergedError
from dacdr.graphs import Digraph
from dacdr.setup import Setup, initial_q, log_sample, split_initial_x, stack_samples

__all__ = ["Timing", "check_rates", "Sensing", "Network", "LinearSampledPlant", "run_sampled", "csr_product",
           "WHOLE_PERIODS"]


@dataclass(frozen=True)
class Timing:
    """Physics step, control period and log period (s) and their integer ratios."""

    physics_dt: float
    control_dt: float
    log_dt: float
    physics_per_control: int
    controls_per_log: int
    n_controls: int


def _ratio(num: float, den: float):
    r = num / den
    k = int(round(r))
    return k if k >= 1 and abs(r - k) <= 1e-9 * max(1.0, r) else None


def check_rates(*, physics_rate: float, control_rate: float, log_rate: float, duration: float) -> Timing:
    """Check that the rates divide and return the timing of a sampled run."""
    ppc = _ratio(physics_rate, control_rate)
    if ppc is None:
        raise ConfigError(f"experiment.physics_rate ({physics_rate:g} Hz) must be an integer multiple of "
                          f"experiment.control_rate ({control_rate:g} Hz); got a ratio of {physics_rate / control_rate:.6g}")
    cpl = _ratio(control_rate, log_rate)
    if cpl is None:
        raise ConfigError(f"experiment.control_rate ({control_rate:g} Hz) must be an integer multiple of "
                          f"experiment.log_rate ({log_rate:g} Hz); got a ratio of {control_rate / log_rate:.6g}")
    n = _ratio(duration * control_rate, 1.0)
    if n is None:
        raise ConfigError(f"experiment.duration ({duration:g} s) must be a whole number of control periods "
                          f"(1/{control_rate:g} s)")
    return Timing(physics_dt=1.0 / physics_rate, control_dt=1.0 / control_rate, log_dt=1.0 / log_rate,
                  physics_per_control=ppc, controls_per_log=cpl, n_controls=n)


@njit(cache=True, error_model="numpy")
def csr_product(indptr, indices, data, X, out, accumulate):
    """out (+)= A @ X for A in CSR form and X (cols, d) dense."""
    d = X.shape[1]
    for i in range(indptr.shape[0] - 1):
        for c in range(d):
            acc = out[i, c] if accumulate else 0.0
            for k in range(indptr[i], indptr[i + 1]):
                acc += data[k] * X[indices[k], c]
            out[i, c] = acc


def _csr(A) -> tuple:
    A = sp.csr_matrix(A)
    A.sum_duplicates()
    return (np.ascontiguousarray(A.indptr, np.int64), np.ascontiguousarray(A.indices, np.int64),
            np.ascontiguousarray(A.data, float))


class Sensing:
    """Measured relative states of each follower to its in-neighbours, summed with its weights."""

    def __init__(self, graph: Digraph):
        self.L1, self.L2 = graph.L1.tocsr(), graph.L2.tocsr()
        # (indptr, indices, data) of L1 and L2 for the compiled products (also the compiled loop's)
        self.L1_csr, self.L2_csr = _csr(self.L1), _csr(self.L2)

    def xi(self, xF, xL) -> np.ndarray:
        """(N, n): sum_j a_ij (x_i - x_j) + a_i0 (x_i - x_0)."""
        xF, xL = np.ascontiguousarray(xF, float), np.ascontiguousarray(xL, float)
        out = np.empty((self.L1.shape[0], xF.shape[1]))
        csr_product(*self.L1_csr, xF, out, False)
        csr_product(*self.L2_csr, xL, out, True)
        return out


class Network:
    """Message delivery along the directed graph: agent i hears j when a_ij > 0.

    Leaders send theta = 0 and u_nom = 0 (Theorem 3), so only follower-to-follower
    edges carry messages.
    """

    def __init__(self, graph: Digraph):
        L1 = graph.L1.tocsr()
        self.in_degree = graph.in_degree
        self.A_FF = (sp.diags(L1.diagonal()) - L1).tocsr()   # a_ij between followers
        self.A_csr = _csr(self.A_FF)                          # (indptr, indices, data)

    def inbox(self, sent: np.ndarray) -> np.ndarray:
        """(N, d) weighted sums sum_j a_ij msg_j of what each follower's in-neighbours sent."""
        sent = np.ascontiguousarray(sent, float)
        if sent.ndim != 2:
            return self.A_FF @ sent
        out = np.empty((self.A_FF.shape[0], sent.shape[1]))
        csr_product(*self.A_csr, sent, out, False)
        return out


class LinearSampledPlant:
    """The linear model discretised exactly under held input, with the harmonic
    disturbance integrated exactly.

    Over a period h, per follower,

    .. math::

        \\exp\\left(\\begin{bmatrix} A & E & B \\\\ 0 & S_i & 0 \\\\ 0 & 0 & 0\\end{bmatrix} h\\right)
        = \\begin{bmatrix} \\Phi & \\Gamma_{d,i} & \\Gamma_u \\\\ \\cdot & \\cdot & \\cdot \\end{bmatrix},
        \\qquad x_{k+1} = \\Phi x_k + \\Gamma_{d,i} d_i(t_k) + \\Gamma_u u_k

    with ``d_i(t_k)`` from the exact exosystem solution.
    """

    def __init__(self, setup: Setup, control_dt: float):
        model, S = setup.model, setup.S
        n, m, s = model.n, model.m, model.s
        N = S.shape[0]
        self.h = control_dt
        self.dist = setup.disturbance
        Gd = np.empty((N, n, s))
        for i in range(N):
            Mx = np.zeros((n + s + m, n + s + m))
            Mx[:n, :n], Mx[:n, n:n + s], Mx[:n, n + s:] = model.A, model.E, model.B
            Mx[n:n + s, n:n + s] = S[i]
            Ex = expm(Mx * control_dt)
            Gd[i] = Ex[:n, n:n + s]
            if i == 0:
                self.Phi, self.Gu = Ex[:n, :n].copy(), Ex[:n, n + s:].copy()
        self.Gd = Gd
        self.xF, self.xL = (a.copy() for a in split_initial_x(setup))
        self.followers = setup.graph.followers
        self.t = 0.0
        self.k = 0

        self.u = np.zeros((N, m))

    def measure(self):
        return self.xF.copy(), self.xL.copy()

    def apply(self, uF: np.ndarray) -> None:
        self.u = np.array(uF, dtype=float)

    def advance(self, dt: float) -> None:
        if abs(dt - self.h) > 1e-12 * self.h:
            raise ValueError(f"this plant was discretised for steps of {self.h} s: got {dt}")
        d = self.dist.at(self.t)
        self.xF = self.xF @ self.Phi.T + np.matmul(self.Gd, d[:, :, None])[:, :, 0] + self.u @ self.Gu.T
        self.xL = self.xL @ self.Phi.T
        self.k += 1
        self.t = self.k * self.h
        if not np.all(np.isfinite(self.xF)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(self.xF), axis=1))[0])
            raise DivergedError(f"follower {self.followers[bad]}'s state is no longer finite")

    def extras(self) -> dict:
        return {}


#: most periods one compiled call of the plant's ``periods_runner`` runs (Ctrl-C is heard between calls)
WHOLE_PERIODS = 50


def run_sampled(setup: Setup, plant, timing: Timing, *, progress=None, sink=None, whole_periods: bool = True) -> dict:
    """Run controllers at the control rate on ``plant``; returns logged outputs with ``t``.

    The sequence at each update t_k: the plant is measured, the sensing layer forms
    xi_i, the communication layer delivers the neighbours' messages, each controller
    outputs u_i, the plant takes it (held until t_{k+1}), the sample is logged, the plant
    advances one control period, and each controller advances its own states over it.
    Where the plant offers ``periods_runner(ctrl, sensing, network)`` (the ``mujoco`` plant
    with its C callback, for the built-in protocols), a log sample's period is started from
    Python and its step, with the whole periods up to the next sample, runs that same
    sequence in one compiled call, bit for bit (``whole_periods=False``: every period from
    Python).

    ``sink(t, sample)`` receives every log sample as it is made (the streaming log).  On
    Ctrl-C the loop stops and returns what it logged, with ``interrupted`` set; when the
    plant or the controllers become unstable (:class:`~dacdr.errors.DivergedError` from the
    plant, :class:`controllers.StepFailed` from the controllers) it stops too and says so in
    ``_diverged``.
    """
    graph, pr = setup.graph, setup.protocol
    ctrl = AgentController(pr, initial_q(setup), graph.in_degree)
    sensing, net = Sensing(graph), Network(graph)
    native = getattr(plant, "native_step", None)
    runner = getattr(plant, "periods_runner", None)
    whole = runner(ctrl, sensing, net) if runner is not None and whole_periods else None
    samples: list[dict] = []
    interrupted = False
    diverged = None

    def unstable(t, exc):
        who = ""
        if isinstance(exc, StepFailed):
            who = "" if exc.row is None else f"follower {graph.followers[exc.row]}: "
            exc = f"the controllers' implicit step did not converge even with {2 ** ctrl.levels(timing.control_dt)} substeps"
        return f"unstable in the control period from t = {t:.6g} s: {who}{exc}; the run stops at its last sample before it"

    try:
        k = 0
        while True:
            t = k * timing.control_dt
            xF, xL = plant.measure()
            xi = sensing.xi(xF, xL)
            inbox_theta = net.inbox(ctrl.theta)
            inbox_unom = net.inbox(ctrl.nominal(xi, inbox_theta)) if pr.needs_w else None
            u = ctrl.control(xi, inbox_theta)
            plant.apply(u)
            if k % timing.controls_per_log == 0:
                sample = log_sample(setup, t, xF, xL, u, xi, ctrl.q, ctrl.dhat(xi))
                sample.update(plant.extras())
                samples.append(sample)
                if sink is not None:
                    sink(t, sample)
                if progress is not None:
                    progress(t)
            if k == timing.n_controls:
                break
            if whole is not None:
                # this period's step and the whole periods up to the next log sample (at most
                # WHOLE_PERIODS at a time, so that Ctrl-C is heard) need no Python: one compiled
                # call, given this period's start as made above
                n = min((k // timing.controls_per_log + 1) * timing.controls_per_log, timing.n_controls) - k
                res = whole(min(n, WHOLE_PERIODS), (xi, inbox_theta, inbox_unom))
                if res is not None:
                    done, failed, stalled = res
                    k += done
                    if failed >= 0:
                        diverged = unstable(k * timing.control_dt, StepFailed("", failed))
                        break
                    if stalled:
                        try:
                            plant.stepped()
                        except DivergedError as exc:
                            diverged = unstable(k * timing.control_dt, exc)
                            break
                        k += 1
                    continue
                whole = None                      # the plant can no longer run them compiled
            job = native(timing.control_dt) if native is not None else None
            try:
                if job is not None:
                    # the plant's physics for the period is a C call (its force callback is C
                    # too): one of the controllers' threads runs it, then takes its share of
                    # their step.  The two are independent over a period (held input;
                    # measurements and messages of t_k).
                    ctrl.advance(timing.control_dt, xi, inbox_theta, inbox_unom, beside=job)
                    plant.stepped()
                else:
                    plant.advance(timing.control_dt)
                    ctrl.advance(timing.control_dt, xi, inbox_theta, inbox_unom)
            except (DivergedError, StepFailed) as exc:
                diverged = unstable(t, exc)
                break
            k += 1
    except KeyboardInterrupt:
        interrupted = True
    out = stack_samples(samples)
    out["_controller_splits"] = ctrl.splits
    out["_interrupted"] = interrupted
    out["_diverged"] = diverged
    return out
