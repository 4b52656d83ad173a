"""The actuation layer: what the plant does with the input, ideal or not.

* **Agents that fail** (both sampled plants, ``[[faults.agent]]``): a ``dead`` follower stops
  thrusting from its ``at`` (its input is 0; it also stops sending, as a ``silent`` one does:
  :mod:`dacdr.faults.network`).  Its attitude hold (reaction wheels) goes on.
* **Thrusters** (``mujoco``, ``[thrusters]``): the allocation (:mod:`dacdr.testbed.thrusters`)
  commands each of the twelve thrusters a magnitude c_j (N, held for the period h) along its
  nominal axis a_j; what the thruster does in the period is

  - not fire at all where its impulse ``c_j h`` is below ``min_impulse`` (N s, the impulse bit):
    that impulse is carried to the next period and added to its command (as a pulse-width
    pulse-frequency modulator does), so no command is lost, only delayed, and each period's
    impulse is within ``min_impulse`` of its command,
  - ``modulation = "continuous"`` (throttled): thrust c_j for the whole period;
    ``"pwm"`` (on-off, as real cold-gas thrusters): full thrust (``[spacecraft] max_thrust``)
    for the on-time ``c_j h / max_thrust``, centred in the period (centre-aligned PWM: the pulse's
    impulse and its first moment are those of the held command, so the position moves as under
    the held thrust to second order in h; a pulse at the period's start would move it by an extra
    ``c h^2 / 2 m``, a steady error under a persistent disturbance); in the plant a pulse covers
    whole physics steps at full thrust and its edges in part, at those steps' average thrust, so
    the impulse per step is exact,
  - its thrust level times ``(1 + e_j)`` (``magnitude_error``: e_j ~ N(0, std^2), drawn once)
    and ``(1 + nu_jk)`` (``noise``: per period), never below 0,
  - along its actual axis a'_j: a_j tilted by ``misalignment_deg`` in a direction drawn once
    (uniform azimuth about a_j), while the allocation assumes a_j,
  - ``[[thrusters.fault]]``: from ``at``, ``off`` (no thrust) or ``stuck-on`` (full thrust the
    whole period, whatever is commanded).

  The force and torque on the body are ``sum_j T_j a'_j`` and ``sum_j T_j (r_j x a'_j)`` with
  T_j the thrust (period-average T_j is what the log's ``thrust`` holds; the command is
  ``thrust_command``).

Draws come from each thruster's own streams (:mod:`dacdr.faults.streams`).  This module is the
one place these semantics are written; the plant runs its compiled functions from Python and
inside the compiled loop of whole periods.  Theory-side: no MuJoCo.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from controllers.abi import Typed
from dacdr.faults import streams
from dacdr.faults.spec import NEVER, period_at

__all__ = ["cut_dead", "Thrusters", "ThrusterArrays", "thrust", "pwm_step_thrust", "OFF", "STUCK_ON", "NEVER"]

#: the thrusters' arrays, as :func:`thrust` takes them: PWM or continuous, the period h (s), full
#: thrust (N), the impulse bit (N s), the actual axes and r x axes (agents, 12, 3), the magnitude
#: factors (agents, 12), the noise std and its stream keys, each thruster's fault mode and first
#: faulty period; then the states: the PWM step counter (1,), the impulses carried over, the
#: period's on-times, levels and period-average thrusts (agents, 12)
ThrusterArrays = namedtuple("ThrusterArrays", (
    "pwm", "h", "max_thrust", "min_impulse", "axes", "rxa", "scale", "noise_std", "keys", "fault_mode", "fault_from",
    "pwm_step", "carry", "on_time", "level", "applied"))

OFF, STUCK_ON = 1, 2


@njit(cache=True, error_model="numpy", nogil=True)
def cut_dead(k, U, dead_from):
    """Zero the input rows of the followers dead in period k (U (N, m) in place)."""
    for i in range(U.shape[0]):
        if k >= dead_from[i]:
            for c in range(U.shape[1]):
                U[i, c] = 0.0


@njit(cache=True, error_model="numpy", nogil=True, inline="always")
def _push(T, ax, rx, acc):
    """acc (6,) += the force T ax and the torque T (r x ax) of one thruster's thrust T."""
    for c in range(3):
        acc[c] += T * ax[c]
        acc[3 + c] += T * rx[c]


@njit(cache=True, error_model="numpy", nogil=True)
def thrust(k, mag, TH, f_body, tau_body):
    """The thrusters' period k: from the commanded magnitudes ``mag`` (agents, 12) to the
    period-average thrust ``TH.applied`` (agents, 12), the PWM on-times and levels (agents, 12) and
    the body-frame force and torque (agents, 3) of the period (for continuous modulation; for
    PWM the physics steps take them from :func:`pwm_step_thrust`).  TH: the layer's arrays
    (:class:`ThrusterArrays`)."""
    h, max_thrust, min_impulse, noise_std = TH.h, TH.max_thrust, TH.min_impulse, TH.noise_std
    axis, rxa, scale, keys, carry = TH.axes, TH.rxa, TH.scale, TH.keys, TH.carry
    on_time, level, applied = TH.on_time, TH.level, TH.applied
    n_agents, nt = mag.shape
    TH.pwm_step[0] = 0                                       # the physics steps of the period start
    w = np.empty(8, np.uint64)
    acc = np.empty(6)
    for a in range(n_agents):
        acc[:] = 0.0
        for j in range(nt):
            c = mag[a, j]
            if min_impulse > 0.0:
                imp = c * h + carry[a, j]
                if imp < min_impulse:                  # below the impulse bit: not fired, carried over
                    carry[a, j] = imp
                    c = 0.0
                else:
                    carry[a, j] = 0.0
                    c = imp / h
            if TH.pwm:
                on, lev = min(c * h / max_thrust, h), max_thrust
            else:
                on, lev = h, c
            if k >= TH.fault_from[a, j]:
                carry[a, j] = 0.0
                if TH.fault_mode[a, j] == OFF:
                    on, lev = 0.0, 0.0
                else:
                    on, lev = h, max_thrust
            lev *= scale[a, j]
            if noise_std > 0.0 and lev > 0.0:
                k0, k1 = keys[a * nt + j, 0], keys[a * nt + j, 1]
                used = streams.start(w, k, k0, k1)
                nu, used = streams.normal(w, used, k, k0, k1)
                lev *= max(0.0, 1.0 + noise_std * nu)
            on_time[a, j] = on
            level[a, j] = lev
            T = lev if on >= h else lev * on / h          # the period-average thrust
            applied[a, j] = T
            _push(T, axis[a, j], rxa[a, j], acc)
        for c in range(3):                            # entry by entry: a slice assignment's shape check
            f_body[a, c] = acc[c]                     # compiles numba's error formatting (seconds)
            tau_body[a, c] = acc[3 + c]


@njit(cache=True, error_model="numpy", nogil=True)
def pwm_step_thrust(i, dt, h, on_time, level, axis, rxa, f_body, tau_body):
    """Physics step i (of length dt) of a PWM period of length h: each thruster's average thrust
    over the step, ``level * overlap([i dt, (i + 1) dt), [(h - on) / 2, (h + on) / 2)) / dt``, into
    the body-frame force and torque (agents, 3)."""
    n_agents, nt = on_time.shape
    lo, hi = i * dt, (i + 1) * dt
    acc = np.empty(6)
    for a in range(n_agents):
        acc[:] = 0.0
        for j in range(nt):
            on = on_time[a, j]
            if on <= 0.0:
                continue
            ov = min(hi, 0.5 * (h + on)) - max(lo, 0.5 * (h - on))
            if ov > 0.0:
                _push(level[a, j] * ov / dt, axis[a, j], rxa[a, j], acc)
        for c in range(3):                            # entry by entry: a slice assignment's shape check
            f_body[a, c] = acc[c]                     # compiles numba's error formatting (seconds)
            tau_body[a, c] = acc[3 + c]


def _tilt(a: np.ndarray, angle: float, phi: float) -> np.ndarray:
    """Unit vector a tilted by ``angle`` (rad) toward the direction at azimuth ``phi`` about it."""
    a = a / np.linalg.norm(a)
    ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u1 = np.cross(a, ref)
    u1 /= np.linalg.norm(u1)
    u2 = np.cross(a, u1)
    return math.cos(angle) * a + math.sin(angle) * (math.cos(phi) * u1 + math.sin(phi) * u2)


class Thrusters:
    """The thrusters of every spacecraft with the faults of ``[thrusters]``.

    Parameters
    ----------
    spec : dacdr.faults.spec.ThrustersSpec or None
    agents : sequence of int
        Agent ids in ascending order (the plant's rows).
    positions, axes : (12, 3) ndarray
        Body-frame thruster positions (m) and nominal unit axes.
    max_thrust : float
        Full thrust (N): saturation, PWM and stuck-on level.
    control_dt : float
        The period (s).
    seed : int
    """

    def __init__(self, spec, agents, positions, axes, max_thrust: float, control_dt: float, *, seed: int = 0):
        agents = list(agents)
        n, nt = len(agents), len(axes)
        axes = np.asarray(axes, float)
        positions = np.asarray(positions, float)
        self.spec = spec
        mis = math.radians(spec.misalignment_deg) if spec is not None else 0.0
        ax = np.broadcast_to(axes, (n, nt, 3)).copy()
        phis = np.zeros((n, nt))
        scale = np.ones((n, nt))
        for r, a in enumerate(agents):
            for j in range(nt):
                if mis > 0.0:
                    phis[r, j] = 2.0 * math.pi * streams.generator(seed, "thrusters.misalignment", a, j).random()
                    ax[r, j] = _tilt(axes[j], mis, phis[r, j])
                if spec is not None and spec.magnitude_error > 0.0:
                    e = spec.magnitude_error * streams.generator(seed, "thrusters.magnitude", a, j).standard_normal()
                    scale[r, j] = max(0.0, 1.0 + e)
        self.axes, self.scale, self.azimuth = ax, scale, phis
        rxa = np.cross(positions[None], ax)
        mode = np.zeros((n, nt), np.int64)
        start = np.full((n, nt), NEVER, np.int64)
        row = {a: r for r, a in enumerate(agents)}
        for f in (spec.faults if spec is not None else ()):
            mode[row[f.agent], f.thruster] = OFF if f.mode == "off" else STUCK_ON
            start[row[f.agent], f.thruster] = period_at(f.at, control_dt)
        things = [(a, j) for a in agents for j in range(nt)]
        self.pwm = spec is not None and spec.modulation == "pwm"
        #: r_j x a'_j (agents, 12, 3); the PWM period's physics-step counter; the impulses carried over
        self.rxa, self.step_counter, self.carry = rxa, np.zeros(1, np.int64), np.zeros((n, nt))
        self._thrust = Typed(thrust)                # the arrays keep their types
        self._arrays = ThrusterArrays(
            pwm=self.pwm, h=float(control_dt), max_thrust=float(max_thrust),
            min_impulse=float(spec.min_impulse) if spec is not None else 0.0, axes=ax, rxa=rxa, scale=scale,
            noise_std=float(spec.noise) if spec is not None else 0.0,
            keys=streams.keys(seed, "thrusters.noise", things) if spec is not None and spec.noise > 0 else
            np.zeros((0, 2), np.uint64), fault_mode=mode, fault_from=start, pwm_step=self.step_counter,
            carry=self.carry, on_time=np.zeros((n, nt)), level=np.zeros((n, nt)), applied=np.zeros((n, nt)))
    def arrays(self) -> ThrusterArrays:
        """The layer's arrays, as the compiled code takes them (:func:`thrust`); the states in them
        are the layer's own, written in place."""
        return self._arrays

    def applied(self) -> np.ndarray:
        """Each thruster's period-average thrust of the last period (agents, 12), written in place."""
        return self._arrays.applied

    def apply(self, k: int, command, f_body, tau_body) -> None:
        """Period k of the thrusters (:func:`thrust`): the commanded magnitudes ``command``
        (agents, 12) to :attr:`applied`, and the body-frame force and torque into ``f_body``,
        ``tau_body`` (agents, 3)."""
        self._thrust(int(k), command, self._arrays, f_body, tau_body)

    def pwm_step(self, i: int, dt: float, f_body, tau_body) -> None:
        """Physics step i (of length dt) of a PWM period: its thrust into ``f_body``, ``tau_body``."""
        th = self._arrays
        pwm_step_thrust(int(i), dt, th.h, th.on_time, th.level, th.axes, th.rxa, f_body, tau_body)

    def fixed_draws(self) -> dict:
        """The draws made once for the run (for ``summary.json``)."""
        return {"axes": self.axes.tolist(), "magnitude_factor": self.scale.tolist()}
