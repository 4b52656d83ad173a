"""Sampled-data closed loops: controllers at ``control_rate`` on a plant that advances
between updates with the input held.

Timing has one owner (docs/conventions.md, configuration): :func:`check_rates` fixes the physics step,
the control period (an integer multiple of it) and the log period (an integer multiple
of the control period), and says so when they do not divide.

The loop gives each controller only what its agent can know, through the layers of
:mod:`dacdr.faults` (ideal unless the experiment says otherwise): the **sensing layer**
forms its measured relative states to its in-neighbours and leaders from the plant's states,
``xi_i = sum_j a_ij (x_i - x_j) + a_i0 (x_i - x_0)`` with the errors of ``[sensing]``; the
**communication layer** delivers what its in-neighbours sent along the directed links
(``theta_j``, or for the [30] baseline with observer the nominal inputs) with the delays and
losses of ``[network]``; the **actuation layer** stops the input of a dead agent (and, on
``mujoco``, makes the thrusters' faults).  Each layer is one compiled function that this loop
and the compiled loop of whole periods (:mod:`dacdr.testbed.loop`) both call, once a period.

This module is theory-side: it imports no MuJoCo.  The plants are duck-typed objects with
``measure() -> (x_F, x_L)``, ``apply(u_F, period=k)`` (held input), ``advance(dt)``,
``extras() -> dict`` (what the plant logs beside the states), and optionally
``native_step(dt) -> (fn, a, b, n) | None`` and ``stepped()``: a C function that steps its
period (``fn(a, b)``, n times) without Python, which the controllers' step then runs on
one of its threads beside theirs (``AgentController.advance(..., beside=...)``), and the
plant's bookkeeping after it.
"""

from __future__ import annotations

from array import array
from collections import namedtuple
from dataclasses import dataclass

import numpy as np

from controllers import AgentController, StepFailed, native, numba_cache
from controllers.agent import not_converged
from dacdr.errors import ConfigError, DivergedError, RunError
from dacdr.faults.actuation import NEVER, cut_dead
from dacdr.faults.spec import agent_fault_periods
from dacdr.faults.network import Network
from dacdr.faults.sensing import Sensing
from dacdr.plants import said
from dacdr.assembly import Setup, initial_q, log_sample, stack_samples

__all__ = ["Timing", "check_rates", "Layers", "build_layers", "run_sampled", "SampledRun", "WHOLE_PERIODS",
           "LoopGraph", "FaultArrays", "LayerFns", "LAYER_FNS"]

#: the run's graph as the compiled loop's ideal world takes it: L1, L2 and the followers'
#: adjacency A (:class:`dacdr.csr.CSR` each)
LoopGraph = namedtuple("LoopGraph", "L1 L2 A")
#: the fault layers as the compiled loop takes them: the sensing and communication layers' arrays
#: (:class:`~dacdr.faults.sensing.SensingArrays`, :class:`~dacdr.faults.network.NetworkArrays`),
#: the edges left out this period, each follower's first dead period, whether the protocol decides
#: when it sends, and what each follower last sent and the e of its last period (N, P); ``fns``:
#: the layers' compiled functions of the period (:class:`LayerFns`)
FaultArrays = namedtuple("FaultArrays", "sensing network drop dead_from triggered sent e_last fns")
#: the fault layers' functions of a period (:func:`~dacdr.faults.sensing.sense`,
#: :func:`~dacdr.faults.network.route`, :func:`~dacdr.faults.network.deliver`), each compiled once
#: for these layers' types and called by the compiled loop through its address
#: (:class:`controllers.native.Native`): no variant of the loop compiles them again
#: the names of the layers' functions, in :class:`LayerFns`'s order
LAYER_FNS = ("sense", "route", "deliver")
LayerFns = namedtuple("LayerFns", LAYER_FNS)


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


@dataclass
class Layers:
    """The sensing, communication and actuation layers of one run (:mod:`dacdr.faults`).

    ``P``: the entries of what followers send (0: nothing); ``dead_from`` (N,): the first period
    each follower is dead (``NEVER``); ``triggered``: the protocol decides when each follower
    sends (its ``send_when``, from its own states, what it last sent, the e_i of its last period
    and the time): a follower that does not send leaves its out-neighbours holding what it sent
    last, as on a lost message (``sent``, ``e_last``: (N, P), the layers' memory of both)."""

    sensing: Sensing
    network: Network
    P: int
    dead_from: np.ndarray
    triggered: bool = False
    sent: np.ndarray | None = None
    e_last: np.ndarray | None = None

    def __post_init__(self):
        #: whether any follower dies in the run (``dead_from`` is fixed when the layers are made)
        self.someone_dies = bool(np.any(self.dead_from != NEVER))

    @property
    def ideal(self) -> bool:
        """Exact measurements, every message at once on one graph, nobody failing."""
        return self.sensing.ideal and not self.network.general and not self.someone_dies

    def cut_dead(self, k: int, u) -> None:
        """Period k's input of the dead followers set to 0 (u (N, m) in place)."""
        if self.someone_dies:
            cut_dead(k, u, self.dead_from)

    def measure(self, k: int, xF, xL, ctrl: AgentController | None = None, t: float = 0.0) -> np.ndarray:
        """Period k's sends (where the protocol decides them), channels, then the controllers' xi
        without the edges whose link has no usable message (:meth:`dacdr.faults.network.Network.route`)."""
        if self.triggered:
            fired = self.network.fired
            if k == 0:
                fired[:] = True                   # the first message of every follower
            else:
                fired[:] = ctrl.protocol.sends(ctrl.q, self.sent, self.e_last, t)
        return self.sensing.measure(k, xF, xL, self.network.route(k))

    def exchange(self, k: int, ctrl: AgentController, xi, t: float = 0.0) -> tuple:
        """Period k's messages, after :meth:`measure`: (the followers' messages m (N, P), the
        inboxes (N, P), deg (N,) or None where nothing is sent)."""
        if self.P == 0:
            none = np.zeros((self.network.N, 0))
            return none, none, None
        m = ctrl.message(xi, t)
        if self.triggered:
            fired = self.network.fired
            self.sent[fired] = m[fired]
        inbox, deg = self.network.deliver(k, m)
        return m, inbox, deg

    def used(self, e) -> None:
        """The e_i each follower used this period (its trigger's at the next)."""
        if self.triggered:
            self.e_last[:] = e

    def loop_parts(self) -> tuple:
        """What the compiled loop of whole periods (:mod:`dacdr.testbed.loop`) takes of these
        layers: (the run's graph, :class:`LoopGraph`; the fault layers, :class:`FaultArrays`, or
        None where the layers are ideal: the loop then leaves them out of its compiled code).
        The layers' functions are compiled (or read from numba's cache) for it."""
        s, net = self.sensing, self.network
        graph = LoopGraph(s.L1_csr, s.L2_csr, net.A_csr)
        if self.ideal:
            return graph, None
        none = np.zeros((net.N, self.P))
        faults = FaultArrays(s.compiled, net.compiled, net.drop, self.dead_from, bool(self.triggered),
                             none if self.sent is None else self.sent, none if self.e_last is None else self.e_last,
                             self._layer_fns())
        return graph, faults

    def compile_functions(self, names=LAYER_FNS) -> None:
        """Compile (or read from numba's cache) the layers' functions ``names`` (:class:`LayerFns`
        field names) for the types a run gives them, running nothing (a compile ahead:
        :mod:`dacdr.warm`); nothing where the layers are ideal."""
        if not self.ideal:
            self._layer_fns(names)

    def _layer_fns(self, names=LAYER_FNS) -> LayerFns:
        """The layers' functions ``names`` compiled for their arrays' types and the loop's (C-contiguous
        float64: the measured states, xi, the messages and inboxes (N, .), the degrees (N,)); the
        others :data:`controllers.native.NONE`."""
        from numba import typeof, types

        from dacdr.faults.network import deliver, route
        s, net = self.sensing, self.network
        a2, a1, k = types.float64[:, ::1], types.float64[::1], types.int64
        drop, arrays = typeof(net.drop), typeof(net.compiled)
        typed = {"sense": (s.function, (k, a2, a2, typeof(s.compiled), a2, drop)), "route": (route, (k, arrays, drop)),
                 "deliver": (deliver, (k, a2, arrays, a2, a1))}
        return LayerFns(*(native.native(*typed[f]) if f in names else native.NONE for f in LAYER_FNS))


def build_layers(setup: Setup, timing: Timing) -> Layers:
    """The layers of a sampled run of ``setup``, their random streams keyed by its seed."""
    exp, pr = setup.experiment, setup.protocol
    c, seed = exp.conditions, exp.experiment.seed
    triggered = pr.triggered                   # (a trigger with on_loss = 'zero' was refused: build_protocol)
    network = Network(setup.schedule, timing.control_dt, c.network, c.agent_faults, seed=seed,
                      payload=max(pr.P, 1), general=triggered)
    sensing = Sensing(setup.schedule, timing.control_dt, c.sensing, seed=seed, n=pr.n, dropping=network.general,
                      positions=exp.dynamics.positions)
    dead = agent_fault_periods(c.agent_faults, setup.graph.followers, timing.control_dt, modes=("dead",))
    N = setup.graph.n_followers
    return Layers(sensing, network, pr.P, dead, triggered, np.zeros((N, pr.P)) if triggered else None,
                  np.zeros((N, pr.P)) if triggered else None)


#: most periods one compiled call of the plant's ``periods_runner`` runs (Ctrl-C is heard between calls)
WHOLE_PERIODS = 50


@dataclass(frozen=True)
class SampledRun:
    """What :func:`run_sampled` gives back.

    Attributes
    ----------
    outputs : dict
        The logged samples stacked by field name, with ``t`` (s): (T, ...) arrays.
    controller_splits : int
        Control periods in which a controller split its step into substeps.
    interrupted : bool
        Ctrl-C stopped the run (``outputs`` holds what was logged before).
    diverged : str or None
        Why the run stopped where the plant or the controllers became unstable; None otherwise.
    layers : Layers
        The run's sensing, network and actuation layers (their link statistics).
    threads : int or None
        The threads the run took from the period it went over to whole periods compiled by a
        process beside it (:meth:`_Loop.whole`); None where it kept those it started with.
    """

    outputs: dict
    controller_splits: int
    interrupted: bool
    diverged: str | None
    layers: "Layers"
    threads: int | None = None


def run_sampled(setup: Setup, plant, timing: Timing, *, progress=None, sink=None, whole_periods: bool = True,
                layers: Layers | None = None, keep: bool = True) -> SampledRun:
    """Run controllers at the control rate on ``plant``; returns a :class:`SampledRun`.

    The sequence at each update t_k: the plant is measured, the sensing layer forms
    xi_i, the communication layer delivers the neighbours' messages, each controller
    outputs u_i, the actuation layer (dead agents) and the plant take it (held until
    t_{k+1}), the sample is logged, the plant advances one control period, and each
    controller advances its own states over it.  Where the plant offers
    ``periods_runner(ctrl, layers)`` (the ``mujoco`` plant with its C callback, for the
    built-in protocols), a log sample's period is started from Python and its step, with the
    whole periods up to the next sample, runs that same sequence in one compiled call, bit for
    bit (``whole_periods=False``: every period from Python).

    ``sink(t, sample)`` receives every log sample as it is made (the streaming log);
    ``keep=False``: the outputs are the samples' times alone (memory flat over a long run).  On
    Ctrl-C the loop stops and returns what it logged, with ``interrupted`` set; when the
    plant or the controllers become unstable (:class:`~dacdr.errors.DivergedError` from the
    plant, :class:`controllers.StepFailed` from the controllers) it stops too and says so in
    ``diverged``.
    """
    loop = _Loop(setup, plant, timing, layers or build_layers(setup, timing), progress=progress, sink=sink,
                 whole_periods=whole_periods, keep=keep)
    interrupted, diverged = False, None
    try:
        k = 0
        while True:
            given = loop.start(k)                  # measure to thrust, and the log sample
            if k == timing.n_controls:
                break
            after = loop.whole(k, given)            # whole periods compiled, where the plant runs them
            k = after if after is not None else loop.one(k, given)
    except KeyboardInterrupt:
        interrupted = True
    except _Unstable as exc:
        diverged = str(exc)
    outputs = stack_samples(loop.samples) if keep else {"t": np.frombuffer(loop.times, float).copy()}
    return SampledRun(outputs=outputs, controller_splits=int(loop.ctrl.splits),
                      interrupted=interrupted, diverged=diverged, layers=loop.layers, threads=loop.threads)


class _Unstable(Exception):
    """The plant or the controllers became unstable in a period: why, as the run reports it."""


class _Loop:
    """The sampled loop's parts and its three ways of stepping: a period's start from Python
    (:meth:`start`), then whole periods in one compiled call where the plant offers them
    (:meth:`whole`), else one period, the plant's physics beside the controllers' step where the
    plant steps from C, or one after the other (:meth:`one`)."""

    def __init__(self, setup: Setup, plant, timing: Timing, layers: Layers, *, progress, sink, whole_periods: bool,
                 keep: bool = True):
        self.setup, self.plant, self.timing, self.layers = setup, plant, timing, layers
        self.progress, self.sink = progress, sink
        self.ctrl = AgentController(setup.protocol, initial_q(setup), setup.graph.in_degree)
        self.measured = not layers.sensing.ideal       # log what the controllers measured beside the exact xi
        self.measured_once = False                     # the plant's measurement checked (its first)
        self.native = getattr(plant, "native_step", None)
        runner = getattr(plant, "periods_runner", None)
        self.make_runner = (lambda: runner(self.ctrl, layers)) if runner is not None and whole_periods else None
        # a first run steps from Python while a process beside it compiles the loop of whole
        # periods (dacdr.warm), asking the plant for none, and takes the loop once that one has
        # ended (:meth:`_take_loop`)
        self.awaiting = self.make_runner is not None and numba_cache.ahead_of_this()
        self.runner = self.make_runner() if self.make_runner is not None and not self.awaiting else None
        self.threads: int | None = None
        self.samples: list[dict] = []
        self.keep = keep
        self.times = array("d")                     # the samples' times (keep=False: all that is kept)

    def _check_measured(self, measured) -> None:
        """The plant's first measurement is two arrays of the formation's shapes, (N, n) and (M,
        n): a RunError that names the plant's class and what it gave, else (a plant of one's own)
        the controllers would raise somewhere below it."""
        g, n = self.setup.graph, self.setup.model.n
        want = ((len(g.followers), n), (len(g.leaders), n))
        plant = said(self.setup.experiment.experiment.plant, self.plant)
        if not isinstance(measured, (tuple, list)) or len(measured) != 2:
            what = (f"a {type(measured).__name__} of {len(measured)}" if isinstance(measured, (tuple, list)) else
                    f"a {type(measured).__name__}" + (f" of shape {np.shape(measured)}" if np.ndim(measured) else ""))
            raise RunError(f"{plant}: measure() gave {what}; expected two arrays, the followers' states {want[0]} "
                           f"and the leaders' {want[1]}: return xF, xL")
        got = tuple(np.shape(a) for a in measured)
        for who, w, gv in zip(("followers'", "leaders'"), want, got):
            if gv != w:
                raise RunError(f"{plant}: measure() gave the {who} states of shape {gv}; expected {w} (one row for "
                               f"every {who[:-2]}, n = {n} states)")
        self.measured_once = True

    def start(self, k: int) -> tuple:
        """Period k up to the held input, and its log sample where one falls: returns what the
        controllers' step takes, (xi, inbox, deg)."""
        setup, plant, layers, ctrl, pr = self.setup, self.plant, self.layers, self.ctrl, self.setup.protocol
        t = k * self.timing.control_dt
        measured = plant.measure()
        if not self.measured_once:
            self._check_measured(measured)
        xF, xL = measured
        xi = layers.measure(k, xF, xL, ctrl, t)
        m, inbox, deg = layers.exchange(k, ctrl, xi, t)
        e = (ctrl.deg if deg is None else deg)[:, None] * m - inbox          # e_i = deg_i m_i - inbox_i
        u = pr.control(ctrl.q, xi, e, t)
        layers.used(e)
        layers.cut_dead(k, u)
        plant.apply(u, period=k)
        if k % self.timing.controls_per_log == 0:
            sample = log_sample(setup, t, xF, xL, u, layers.sensing.xi(xF, xL), ctrl.q, pr.outputs(ctrl.q, xi, e, t),
                                xi if self.measured else None)
            sample.update(plant.extras())
            if self.keep:
                self.samples.append(sample)
            self.times.append(t)
            if self.sink is not None:
                self.sink(t, sample)
            if self.progress is not None:
                self.progress(t)
        return xi, inbox, deg

    def whole(self, k: int, given) -> int | None:
        """Period k's step and the whole periods up to the next log sample (at most WHOLE_PERIODS
        at a time, so that Ctrl-C is heard) in one compiled call, given period k's start: the next
        period to start, or None where the plant cannot run them compiled (any more)."""
        tm = self.timing
        if self.runner is None:
            if not self.awaiting or k % tm.controls_per_log or not self._take_loop():
                return None
        n = min((k // tm.controls_per_log + 1) * tm.controls_per_log, tm.n_controls) - k
        res = self.runner(min(n, WHOLE_PERIODS), k, given)
        if res is None:
            self.runner = None
            return None
        done, failed, stalled = res
        k += done
        if failed >= 0:
            raise _Unstable(self._why(k * tm.control_dt, StepFailed("", failed)))
        if stalled:
            try:
                self.plant.stepped()
            except DivergedError as exc:
                raise _Unstable(self._why(k * tm.control_dt, exc)) from None
            k += 1
        return k

    def _take_loop(self) -> bool:
        """Whether the loop of whole periods, compiled by the process that compiled ahead of this
        run beside it (:mod:`dacdr.warm`) and now ended, runs this run's periods from here on:
        on the threads that process compiled it for (the core it compiled on is free now), so
        that the loop is read from the cache; where fewer cores than those are free then (other
        work started meanwhile), the run stays on its one thread, stepping from Python.  Asked
        at log samples until that process ends (a poll)."""
        threads = numba_cache.ended_ahead()
        if threads is None:
            return False
        import numba
        from dacdr.threads import free_cores
        self.awaiting = False
        if threads > 1 and free_cores() < threads:
            return False
        before = numba.get_num_threads()
        numba.set_num_threads(threads)       # restored with the run's own count (dacdr.threads.for_run)
        self.runner = self.make_runner()
        if self.runner is None:
            numba.set_num_threads(before)
            return False
        self.threads = threads
        return True

    def one(self, k: int, given) -> int:
        """Period k's step from Python: the next period."""
        xi, inbox, deg = given
        dt, ctrl, plant = self.timing.control_dt, self.ctrl, self.plant
        t = k * dt
        job = self.native(dt) if self.native is not None else None
        try:
            if job is not None:
                # the plant's physics for the period is a C call (its force callback is C too): one
                # of the controllers' threads runs it, then takes its share of their step.  The two
                # are independent over a period (held input; measurements and messages of t_k).
                ctrl.advance(dt, xi, inbox, deg=deg, beside=job, t=t)
                plant.stepped()
            else:
                plant.advance(dt)
                ctrl.advance(dt, xi, inbox, deg=deg, t=t)
        except (DivergedError, StepFailed) as exc:
            raise _Unstable(self._why(t, exc)) from None
        return k + 1

    def _why(self, t: float, exc) -> str:
        who = ""
        if isinstance(exc, StepFailed):
            who = "" if exc.row is None else f"follower {self.setup.graph.followers[exc.row]}: "
            exc = not_converged(self.timing.control_dt, self.ctrl.levels(self.timing.control_dt))
        return f"unstable in the control period from t = {t:.6g} s: {who}{exc}; the run stops at its last sample before it"
