"""The ``mujoco`` plant: free rigid spacecraft in the Hill frame, moved by thrusters.

At every RK4 stage (through MuJoCo's control callback, one compiled call of
:func:`dacdr.testbed.forces.stage_forces`) each spacecraft receives a wrench at its centre
of mass, written as the generalised force of its free joint (``qfrc_applied``), made of

* the Hill-frame terms of A: ``m (A1 p + A2 v)`` (gravity gradient and Coriolis; the plant's
  own mass and orbit rate where ``[mismatch]`` makes them differ from the design's),
* for followers, the harmonic disturbance wrench ``m E_a d_i(t)``, with
  ``d_i(t) = expm(S_i t) d_i(0)`` exact at the stage time (``E_a``: the acceleration rows
  of E; the disturbance torque is zero),
* the thrust of its twelve thrusters, held over the control period in the body frame and
  rotated by the stage attitude (with ``[thrusters]``, what the faulty thrusters make of the
  command: :mod:`dacdr.faults.actuation`; with PWM the thrust changes between physics steps),
* the torque of an attitude controller (PD on the attitude error to the Hill frame,
  critically damped at ``ATTITUDE_BANDWIDTH``) standing for reaction wheels.

Evaluating the state- and time-dependent forces at each stage keeps RK4 fourth order;
held over a whole step they would be first order.  The callback MuJoCo calls is a C
function (a numba ``cfunc`` running the same compiled forces), so stepping never enters
Python: the plant then hands the sampled loop C ``mj_step`` with its model and data
(:meth:`MujocoPlant.native_step`), which one of the controllers' threads runs for the
period before taking its share of their step (no Python thread, no interpreter lock).
Where the C callback cannot be installed (another ``mjcb_control`` was there first, or this
MuJoCo's mjData layout could not be checked) the Python callback runs the same forces, bit
for bit, and the plant steps on the caller's thread before the controllers.

The sensing layer reads the state after each ``mj_step`` from ``qpos``/``qvel`` (MuJoCo's
world frame is the Hill frame): sensor data after ``mj_step`` describes the state before
the step.  Controllers never see the MuJoCo data.
"""

from __future__ import annotations

import numpy as np

from dacdr.gl import select_gl

select_gl(required=False)              # MUJOCO_GL before mujoco is imported (no window on a headless machine)

import mujoco  # noqa: E402

from dacdr.errors import ConfigError, DivergedError
from controllers import numba_cache
from controllers.abi import Typed, entry
from controllers.kernels import Job
from dacdr.faults.actuation import Thrusters
from dacdr.faults.spec import N_THRUSTERS
from dacdr.orbit import P_SCALE
from dacdr.sampled import Timing
from dacdr.assembly import Setup
from dacdr.testbed.callbacks import c_mj_step, control_callback, native_active, raw_addresses
from dacdr.testbed.forces import (NativeSlot, command_thrust, force_arrays, gather_states, max_tilt, orbit_arrays,
                                  pwm_row, pwm_step_function, stage_forces)
from dacdr.testbed.scene import THRUSTERS, build_scene

__all__ = ["MujocoPlant", "check_model", "ATTITUDE_BANDWIDTH"]

ATTITUDE_BANDWIDTH = 2.0   # rad/s, natural frequency of the attitude loop
# MuJoCo's warnings for a state it resets (mj_checkPos, mj_checkVel, mj_checkAcc)
_BAD_STATE = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC)
_BAD_STATE_NAME = ("a position", "a velocity", "an acceleration")


def attachments() -> dict:
    """What a run's log carries of this plant: the scene and spacecraft MJCF it was built from."""
    from dacdr.assets import mjcf_dir
    return {f"mjcf/{name}": ("application/xml", (mjcf_dir() / name).read_bytes())
            for name in ("scene.xml", "spacecraft.xml")}


def check_model(exp) -> None:
    """The testbed flies spacecraft in the Hill frame: only the hill model applies."""
    if exp.dynamics.model != "hill":
        raise ConfigError("experiment.plant = 'mujoco' needs dynamics.model = 'hill' (the spacecraft move in "
                          f"the Hill frame); got dynamics.model = {exp.dynamics.model!r}: use plant 'linear' or "
                          "'linear-sampled' for other models")
    if len(THRUSTERS) != N_THRUSTERS:                   # the spacecraft model and the fault layer agree
        raise RuntimeError(f"the spacecraft has {len(THRUSTERS)} thrusters; the fault layer expects {N_THRUSTERS}")


class MujocoPlant:
    """A formation of spacecraft in MuJoCo, stepped at ``physics_rate`` with RK4.

    Use as a context manager: the force callback is installed on entry and removed on exit.
    The callback is the C one of :func:`dacdr.testbed.forces.native_stage_callback` where it
    can be (``native_callback=False`` asks for the Python one: the same forces, bit for bit);
    with it, :meth:`native_step` lets the caller step the period from compiled code.
    """

    def __init__(self, setup: Setup, timing: Timing, *, native_callback: bool = True):
        check_model(setup.experiment)
        self.timing = timing
        self._nominal(setup)
        self._build(setup)
        self._initial_state(setup)
        self._actuation(setup)
        self._force_arrays = force_arrays(self._mass, self.A1, self.A2, self.Ea, self._drow, self.dist.modes(),
                                          self._f_thr, self._tau_thr, self.kp, self.kd)
        d = self.d
        self._native = NativeSlot(self._addresses[1], d.qpos, d.qvel, d.qfrc_applied, self._force_arrays,
                                  orbit=self._orbit)
        self.saturated_periods = 0
        self.max_attitude_error = 0.0
        self._ctx = None
        self._stage_forces = Typed(stage_forces)    # the Python callback's: the arrays keep their types
        # a period stepped from Python calls these once or twice each: typed once, each call site its own
        self._gather = (Typed(gather_states), Typed(gather_states))
        self._command, self._tilt = Typed(command_thrust), Typed(max_tilt)
        self._pwm_row = None
        self._use_native = bool(native_callback)
        self._native_in = False
        self._stepped_beside = False
        self._bad_seen = (0, 0, 0)
        self._t_stepped = None        # data.time after the last period stepped
        self.compiled_periods = 0     # periods run whole by periods_runner's compiled loop

    def _nominal(self, setup: Setup) -> None:
        """What the controllers and the allocation assume, the plant's A and E, the agents' rows."""
        exp, truth, graph = setup.experiment, setup.plant, setup.graph
        model = truth.model                                             # the plant's A (the design's unless [mismatch])
        sc = exp.spacecraft
        self.mass = sc.mass                                             # nominal: what the thrust allocation assumes
        self.max_thrust = sc.max_thrust
        self.inertia = np.asarray(sc.inertia, float)                    # nominal: the attitude gains'
        self.A1, self.A2 = model.A[3:, :3].copy(), model.A[3:, 3:].copy()
        self.Ea = model.E[3:].copy()                                    # (3, s) acceleration rows
        self.dist = setup.disturbance
        self.agents = graph.agents
        lead = np.isin(self.agents, graph.leaders)
        self.lead_rows, self.foll_rows = np.flatnonzero(lead), np.flatnonzero(~lead)
        self._drow = np.full(len(self.agents), -1, np.int64)
        self._drow[self.foll_rows] = np.arange(len(self.foll_rows))     # follower rows of the disturbance
        self._mass = np.ascontiguousarray(truth.mass, float)            # each spacecraft's own
        hold = 1.0 if sc.attitude_hold else 0.0                         # [spacecraft] attitude_hold
        self.kp = hold * self.inertia * ATTITUDE_BANDWIDTH**2
        self.kd = hold * 2.0 * self.inertia * ATTITUDE_BANDWIDTH
        self.orbit = exp.orbit if exp.orbit is not None and exp.orbit.exact else None

    def _build(self, setup: Setup) -> None:
        """The scene, and the layout the compiled forces assume checked: free joints in agent order
        (then the chief's three slide joints with ``[orbit]``), centres of mass at the joints."""
        truth, graph = setup.plant, setup.graph
        self.scene = build_scene(self.agents, graph.leaders, mass=truth.mass, inertia=truth.inertia,
                                 physics_dt=self.timing.physics_dt, positions=setup.initial["x"][:, :3],
                                 chief=self.orbit is not None)
        sc_ = self.scene
        self.m, self.d = sc_.model, sc_.data
        qa, da = sc_.qpos_adr, sc_.dof_adr
        self._body = sc_.body_id
        n_agents = len(self.agents)
        extra = 3 if self.orbit is not None else 0     # the chief's slide joints, after the spacecraft
        if not (np.array_equal(qa, 7 * np.arange(n_agents)) and np.array_equal(da, 6 * np.arange(n_agents))
                and self.m.nq == 7 * n_agents + extra and self.m.nv == 6 * n_agents + extra):
            raise RuntimeError("unexpected joint layout in the composed scene (free joints in agent order expected)")
        # the wrench goes on the free joint's dofs: the centre of mass must be at the joint
        if np.any(self.m.body_ipos[self._body] != 0.0) or np.any(self.m.jnt_pos[self.m.body_jntadr[self._body]] != 0.0):
            raise RuntimeError("the spacecraft's centre of mass must be at its free joint (inertial pos = 0)")

    def _initial_state(self, setup: Setup) -> None:
        """The initial state (attitudes at the Hill frame, at rest; the chief on its orbit), forwarded,
        and the C addresses of the model and data for the compiled stepping."""
        exp, truth = setup.experiment, setup.plant
        x0, d, n_agents = setup.initial["x"], self.d, len(self.agents)
        # every agent's free joint as a row of live views (the layout was checked)
        self._qpos_agents = d.qpos[:7 * n_agents].reshape(n_agents, 7)     # position, attitude w x y z
        self._qvel_agents = d.qvel[:6 * n_agents].reshape(n_agents, 6)     # velocity, body rates
        self._qpos_agents[:, :3] = x0[:, :3]
        self._qpos_agents[:, 3:] = [1.0, 0.0, 0.0, 0.0]
        self._qvel_agents[:, :3] = x0[:, 3:]
        self._qvel_agents[:, 3:] = 0.0
        self._orbit = None                                                  # OrbitArrays with [orbit]
        orbit, sc, graph = self.orbit, exp.spacecraft, setup.graph
        if orbit is not None:
            eta0 = truth.eta0 if truth.eta0 is not None else exp.dynamics.eta0    # the plant's orbit rate
            ball = sc.ballistic(n_agents, truth.mass)
            first = self.agents.index(min(graph.leaders)) if graph.leaders else 0
            chief_ball = float(sc.ballistic(n_agents, sc.mass)[first])        # the first leader's, nominal mass
            P = orbit.params(eta0, chief_ball)
            self._orbit = orbit_arrays(P, ball, np.broadcast_to(truth.inertia, (n_agents, 3)))
            rc, vc = orbit.chief_state(eta0)
            L = P[P_SCALE]
            d.qpos[7 * n_agents:7 * n_agents + 3] = rc / L
            d.qvel[6 * n_agents:6 * n_agents + 3] = vc / L
            self._chief = (7 * n_agents, 6 * n_agents, L)
        d.time = 0.0
        mujoco.mj_forward(self.m, d)
        self._addresses = raw_addresses(self.m, d)     # mjModel *, mjData *: for the compiled stepping

    def _actuation(self, setup: Setup) -> None:
        """The thrust arrays (written in place each period: the native callback holds their
        addresses) and the thrusters' faults of ``[thrusters]`` (the allocation's command, then what
        they do with it)."""
        exp, sc_, n_agents = setup.experiment, self.scene, len(self.agents)
        self._f_thr = np.zeros((n_agents, 3))
        self._tau_thr = np.zeros((n_agents, 3))
        self._f_world = np.zeros((n_agents, 3))                      # leaders' rows stay zero
        self._axis = np.ascontiguousarray(sc_.thruster_axis, float)
        self._r_x_axis = np.cross(sc_.thruster_pos, sc_.thruster_axis)
        spec = exp.conditions.thrusters
        self.thrusters = Thrusters(spec, self.agents, sc_.thruster_pos, sc_.thruster_axis, exp.spacecraft.max_thrust,
                                   self.timing.control_dt, seed=exp.experiment.seed) if spec is not None else None
        shape = (n_agents, len(sc_.thruster_axis))
        #: each thruster's period-average thrust (agents, 12), and what the allocation commands
        self.thrust = self.thrusters.applied() if self.thrusters is not None else np.zeros(shape)
        self.thrust_command = np.zeros(shape) if self.thrusters is not None else self.thrust
        self.pwm = spec is not None and spec.modulation == "pwm"
        self._dt_phys = np.array([self.timing.physics_dt, self.timing.control_dt])      # what the PWM step reads

    # ------------------------------------------------------------ context
    def __enter__(self):
        self._ctx = control_callback(self.d, self._forces, native=self._native if self._use_native else None)
        self._ctx.__enter__()
        self._native_in = native_active()
        # where another process compiles ahead (dacdr warm beside a run: the row step and the
        # layers' functions, then the loop), the periods start once the first are in the cache
        numba_cache.wait_ahead()
        return self

    def __exit__(self, *exc):
        self._ctx.__exit__(*exc)
        self._ctx = None
        return False

    # ------------------------------------------------------------ forces
    def _forces(self, m, d):
        """Every RK4 stage: Hill terms, disturbance, held thrust, attitude torque."""
        self._stage_forces(d.qpos, d.qvel, d.qfrc_applied, d.time, self._force_arrays, self._orbit)

    def chief_state(self):
        """The chief's inertial position and velocity (m, m/s) now; None on the linear Hill terms."""
        if self._orbit is None:
            return None
        p, v, L = self._chief
        return self.d.qpos[p:p + 3] * L, self.d.qvel[v:v + 3] * L

    # ------------------------------------------------------------ plant interface
    def measure(self):
        """Measured states (Hill frame) of followers and leaders, ascending id each."""
        d = self.d
        foll, lead = self._gather
        return foll(d.qpos, d.qvel, self.foll_rows), lead(d.qpos, d.qvel, self.lead_rows)

    def apply(self, uF: np.ndarray, *, period: int = 0) -> None:
        """Allocate the followers' desired accelerations u (N, 3) to thrusters, held for the period
        (control period ``period``: the thrusters' faults of then)."""
        f_world = self._f_world
        f_world[self.foll_rows] = self.mass * uF
        if self._command(self.d.qpos, f_world, self._axis, self._r_x_axis, float(self.max_thrust),
                          self.thrust_command, self._f_thr, self._tau_thr):
            self.saturated_periods += 1
        if self.thrusters is not None:
            self.thrusters.apply(period, self.thrust_command, self._f_thr, self._tau_thr)

    def advance(self, dt: float) -> None:
        """Step one control period (``dt``, the timing's control period), input held."""
        self._check_period(dt)
        n = self.timing.physics_per_control
        if self.pwm:                              # the thrust changes between the period's physics steps
            for i in range(n):
                self.thrusters.pwm_step(i, self.timing.physics_dt, self._f_thr, self._tau_thr)
                mujoco.mj_step(self.m, self.d)
        else:
            mujoco.mj_step(self.m, self.d, nstep=n)
        self.stepped()

    def _physics_job(self):
        """(fn, a, b): the C function stepping one physics step of a period, and its arguments:
        C ``mj_step(model, data)``, or with PWM the step that sets the step's thrust first."""
        fn = c_mj_step()
        if fn is None or not self._native_in:
            return None
        if not self.pwm:
            return fn, *self._addresses
        if self._pwm_row is None:
            self._pwm_row = pwm_row(fn, *self._addresses, self.thrusters.arrays(), self._f_thr, self._tau_thr,
                                    self._dt_phys)
        return pwm_step_function(), self._pwm_row.ctypes.data, 0

    def native_step(self, dt: float):
        """``(fn, model, data, n)``: C ``mj_step`` (address), this plant's mjModel and mjData
        (addresses) and the physics steps of one control period ``dt``, for a caller that
        steps the period from compiled code, beside work of its own and without the
        interpreter lock (``AgentController.advance(..., beside=...)``), touching neither this
        plant nor its data meanwhile, and then calls :meth:`stepped`.  None unless the C force
        callback is installed (stepping then never enters Python): call :meth:`advance`.
        Called this way, a MuJoCo *error* inside ``mj_step`` (``mju_error``) would end the
        process with MuJoCo's message, as in a C program, instead of raising; these scenes
        (free bodies, no contacts, an arena sized by the compiler) give none.  Warnings are
        still recorded in ``data.warning``."""
        self._check_period(dt)
        job = self._physics_job()
        if job is None:
            return None
        self._stepped_beside = True
        return (*job, self.timing.physics_per_control)

    def periods_runner(self, ctrl, layers):
        """A function ``run(n, k, given) -> (done, failed, stalled)`` that runs ``n`` whole
        control periods from period ``k`` of the sampled loop (measure, sense, communicate,
        output, thrust, physics beside the controllers' step) in one compiled call, bit for bit
        what :func:`dacdr.sampled.run_sampled` does period by period
        (:func:`dacdr.testbed.loop.periods_runner`, which says what ``run`` takes and gives), with
        the run's ``layers`` (:class:`dacdr.sampled.Layers`), keeping this plant's bookkeeping;
        None where the C callback is not installed or the controllers have nothing to integrate
        (while another process compiles the loop beside a first run, the sampled loop asks for
        none: :mod:`dacdr.warm`).  After a ``run`` that says MuJoCo's time stalled, call
        :meth:`stepped`, which says why."""
        from dacdr.testbed.forces import time_offset
        from dacdr.testbed.loop import Physics, periods_runner

        toff = time_offset()
        job = self._physics_job()
        if toff is None or job is None or self.native_step(self.timing.control_dt) is None:
            return None
        d = self.d
        phys = Physics(Job(*job, self.timing.physics_per_control), self._addresses[1] + toff, d.qpos, d.qvel)

        def still() -> bool:                                   # the C callback was not replaced meanwhile
            return c_mj_step() is not None and self._physics_job() == job

        return periods_runner(phys, *self._loop_actuation(), ctrl, layers, self.timing.control_dt, still=still,
                              took=self._took_periods)

    def compile_periods(self, ctrl, layers) -> None:
        """Compile (or read from numba's cache) the loop :meth:`periods_runner` runs with the
        controllers ``ctrl`` and the ``layers``, without the C callback installed and without
        running anything (a compile ahead: :mod:`dacdr.warm`; the loop's types do not depend on
        the addresses it is given, here 0)."""
        from dacdr.testbed.loop import Physics, periods_runner

        d = self.d
        phys = Physics(Job(0, 0, 0, self.timing.physics_per_control), 0, d.qpos, d.qvel)
        periods_runner(phys, *self._loop_actuation(), ctrl, layers, self.timing.control_dt, still=lambda: False,
                       took=None)

    def compile_steps(self) -> None:
        """Compile (or read from numba's cache) what stepping a period from Python calls of this
        plant (:func:`dacdr.sampled.run_sampled` with the C callback): its measurement, thrust
        allocation and bookkeeping, for the types a run gives them; nothing runs and nothing of
        the plant changes (a compile ahead: :mod:`dacdr.warm`)."""
        d = self.d
        entry(gather_states, d.qpos, d.qvel, self.foll_rows)
        entry(command_thrust, d.qpos, self._f_world, self._axis, self._r_x_axis, float(self.max_thrust),
              self.thrust_command, self._f_thr, self._tau_thr)
        entry(max_tilt, d.qpos, len(self.agents))

    def _loop_actuation(self) -> tuple:
        """The loop's :class:`~dacdr.testbed.loop.Actuation` of this plant, and its thrusters'
        arrays (None where ideal)."""
        from dacdr.testbed.loop import Actuation

        act = Actuation(np.ascontiguousarray(self.foll_rows, np.int64), np.ascontiguousarray(self.lead_rows, np.int64),
                        float(self.mass), self._f_world, self._axis, np.ascontiguousarray(self._r_x_axis, float),
                        float(self.max_thrust), self.thrust_command, self._f_thr, self._tau_thr)
        return act, (self.thrusters.arrays() if self.thrusters is not None else None)

    def _took_periods(self, periods: int, stalled: bool, saturated: int, worst: float) -> None:
        """Bookkeeping after periods run whole by :meth:`periods_runner`'s loop."""
        self.compiled_periods += periods
        self.saturated_periods += saturated
        self.max_attitude_error = max(self.max_attitude_error, worst)
        self._t_stepped = None if stalled else self.d.time      # None: stepped() reads the warnings

    def stepped(self) -> None:
        """Bookkeeping once a control period has been stepped (here or by :meth:`native_step`'s
        caller).  Raises :class:`~dacdr.errors.DivergedError` when MuJoCo found a position,
        velocity or acceleration that is not finite (or is huge) in the period: it then resets
        the state, and the run would go on from the initial one."""
        t = self.d.time
        if self._t_stepped is None or not t > self._t_stepped:
            # a reset puts the time back to zero: only then (and after the first period) are
            # the warnings read, which costs ten times as much
            self._check_reset()
        self._t_stepped = t
        self.max_attitude_error = max(self.max_attitude_error, self._tilt(self.d.qpos, len(self.agents)))

    def _check_reset(self) -> None:
        w = self.d.warning
        seen = tuple(int(w[k].number) for k in _BAD_STATE)
        if seen != self._bad_seen:
            k = next(j for j in range(len(seen)) if seen[j] != self._bad_seen[j])
            self._bad_seen = seen
            dof = int(w[_BAD_STATE[k]].lastinfo)
            who = f"spacecraft {self.agents[dof // 6]}" if 0 <= dof < 6 * len(self.agents) else f"dof {dof}"
            raise DivergedError(f"MuJoCo found {_BAD_STATE_NAME[k]} that is not finite or is huge ({who}) and "
                                f"reset its state")

    def _check_period(self, dt: float) -> None:
        if self._ctx is None:
            raise RuntimeError("MujocoPlant must be used as a context manager (it installs the force callback)")
        if abs(dt - self.timing.control_dt) > 1e-12 * self.timing.control_dt:
            raise ValueError(f"this plant steps control periods of {self.timing.control_dt} s: got {dt}")

    def extras(self) -> dict:
        quat = self._qpos_agents[:, 3:].copy()
        out = {"quat": quat, "omega": self._qvel_agents[:, 3:].copy(), "thrust": self.thrust.copy(),
               "thrust_accel": _rotate(quat, self._f_thr) / self._mass[:, None]}
        if self.thrusters is not None:
            out["thrust_command"] = self.thrust_command.copy()
        return out

    def info(self) -> dict:
        return {"physics_rate": 1.0 / self.timing.physics_dt, "control_rate": 1.0 / self.timing.control_dt,
                "integrator": "RK4 (forces at every stage via mjcb_control)",
                "actuation": "thruster forces along site axes, as the free joints' generalised forces (qfrc_applied)",
                "force_callback": ("Python" if not self._native_in else "C (numba cfunc)"
                                   + (", stepped beside the controllers" if self._stepped_beside else "")),
                "compiled_periods": self.compiled_periods,
                "max_thrust": self.max_thrust, "saturated_control_periods": self.saturated_periods,
                "max_attitude_error_rad": self.max_attitude_error, "mujoco_version": mujoco.__version__,
                "gravity": "linear Hill terms" if self.orbit is None else self.orbit.gravity,
                **({"thruster_draws": self.thrusters.fixed_draws()} if self.thrusters is not None else {})}


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q) v for quaternions (k, 4) w, x, y, z and vectors (k, 3): body to world."""
    w, r = q[:, :1], q[:, 1:]
    t = 2.0 * _cross(r, v)
    return v + w * t + _cross(r, t)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rows' cross products of two (k, 3) arrays: ``np.cross``'s products and differences, without
    its axis handling (some 30 us a call, twice at every log sample)."""
    a0, a1, a2 = a.T
    b0, b1, b2 = b.T
    out = np.empty(a.shape)
    out[:, 0] = a1 * b2 - a2 * b1
    out[:, 1] = a2 * b0 - a0 * b2
    out[:, 2] = a0 * b1 - a1 * b0
    return out
