"""The real conditions of an experiment file, parsed into frozen, validated objects.

Sections (every key optional; a section absent, or every value in it zero, is the ideal world):

* ``[sensing]``: ``noise = [pos_std, vel_std]`` (m, m/s, white per component and period),
  ``bias = [pos, vel]`` (a constant offset) or ``bias = { std = [pos, vel] }`` (a constant drawn
  per edge), ``walk = { std = [pos, vel], tau = T }`` (first-order Gauss-Markov, stationary std,
  time constant s), ``quantum = [m, m/s]``, ``delay`` (s),
* ``[network]``: ``delay`` (s), ``jitter = { uniform = [lo, hi] }`` (s, extra per message),
  ``loss = p`` (Bernoulli) or ``loss = { gilbert_elliott = { p, r, loss_bad = 1, loss_good = 0 } }``,
  ``on_loss = "hold" | "zero"``; ``[[network.link]] edge = [receiver, sender]`` overrides any of
  them for one link and adds ``down = [[t0, t1], ...]`` outages,
* ``[graph] dwell`` and ``[[graph.switch]] at, edges, weights``: a piecewise-constant schedule;
  ``[graph] repeat = T`` repeats the graph from t = 0 and the switches before T every T s (a
  periodic schedule, such as TDMA slots, in a few lines),
* ``[thrusters]`` (mujoco): ``misalignment_deg``, ``magnitude_error`` (relative std, fixed per
  thruster), ``noise`` (relative std, per period), ``min_impulse`` (N s), ``modulation =
  "continuous" | "pwm"``, ``[[thrusters.fault]] agent, thruster, mode = "off" | "stuck-on", at``,
* ``[mismatch]``: ``mass``, ``inertia`` (relative spread: each agent's factor uniform in
  [1 - x, 1 + x]), ``omega``, ``eta0`` (relative offsets of the plant's disturbance frequencies
  and orbit rate from the design's),
* ``[[faults.agent]] agent, at, mode = "silent" | "dead"``.

What each means in a run is written once, in :mod:`dacdr.faults.sensing`,
:mod:`dacdr.faults.network`, :mod:`dacdr.faults.switching` and :mod:`dacdr.faults.actuation`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from dacdr.errors import ConfigError
from dacdr.readers import check_keys, is_integer, is_number, number, string, type_name

__all__ = ["Loss", "LinkSpec", "NetworkSpec", "SensingSpec", "Switch", "ThrusterFault", "ThrustersSpec",
           "MismatchSpec", "AgentFault", "Conditions", "parse_conditions", "SECTIONS", "SCHEDULE_KEYS", "N_THRUSTERS",
           "NEVER", "period_at", "agent_fault_periods"]

#: the sections of the real conditions and their keys
SECTIONS = {
    "sensing": {"noise", "bias", "walk", "quantum", "delay"},
    "network": {"delay", "jitter", "loss", "on_loss", "link"},
    "thrusters": {"misalignment_deg", "magnitude_error", "noise", "min_impulse", "modulation", "fault"},
    "mismatch": {"mass", "inertia", "omega", "eta0"},
    "faults": {"agent"},
}
_LINK_KEYS = {"edge", "delay", "jitter", "loss", "on_loss", "down"}
_SWITCH_KEYS = {"at", "edges", "weights"}
#: [graph] keys of a schedule (the rest are the graph's own)
SCHEDULE_KEYS = {"switch", "dwell", "repeat"}
#: the most switches a repeated schedule may make over a run (each is a mode of the graph)
MAX_SWITCHES = 1e6
#: thrusters on each spacecraft (mjcf/spacecraft.xml; the plant checks the model has as many)
N_THRUSTERS = 12
#: the period of something that never happens
NEVER = 2 ** 63 - 1


def period_at(t: float, control_dt: float) -> int:
    """The first control period that starts at or after time ``t`` (s): ``ceil(t / dt)``, a time
    within 1e-9 of a period of a period's start counting as that period (so 0.3 s at 0.1 s is
    period 3, not 4).  Every time of the conditions (a switch, a fault, a delay, an outage) becomes
    a period by this rule; the compiled layers call it too (numba compiles it as it is)."""
    return int(math.ceil(t / control_dt - 1e-9))


def agent_fault_periods(agent_faults, followers, control_dt: float, modes=("silent", "dead")):
    """(N,) int64: the first period of each follower's ``[[faults.agent]]`` fault of one of
    ``modes`` (followers in the order given), :data:`NEVER` for the others."""
    import numpy as np
    out = np.full(len(followers), NEVER, np.int64)
    row = {a: r for r, a in enumerate(followers)}
    for f in agent_faults:
        if f.mode in modes:
            out[row[f.agent]] = period_at(f.at, control_dt)
    return out


# ----------------------------------------------------------------------------- objects
@dataclass(frozen=True)
class Loss:
    """A link's loss: ``kind`` "bernoulli" (``p`` the loss probability) or "gilbert_elliott"
    (``p`` = P(good -> bad), ``r`` = P(bad -> good), loss probability ``loss_bad`` and
    ``loss_good`` in each state)."""

    kind: str
    p: float
    r: float = 0.0
    loss_bad: float = 1.0
    loss_good: float = 0.0

    @property
    def zero(self) -> bool:
        return self.p == 0.0 if self.kind == "bernoulli" else (self.loss_bad == 0.0 and self.loss_good == 0.0)


@dataclass(frozen=True)
class LinkSpec:
    """One directed link's channel: constant delay (s), extra delay uniform in ``jitter``
    (lo, hi) s per message, loss, what the receiver does without a fresh message, outages."""

    delay: float = 0.0
    jitter: tuple | None = None
    loss: Loss | None = None
    on_loss: str = "hold"
    down: tuple = ()

    @property
    def ideal(self) -> bool:
        return (self.delay == 0.0 and (self.jitter is None or self.jitter == (0.0, 0.0))
                and (self.loss is None or self.loss.zero) and not self.down)


@dataclass(frozen=True)
class NetworkSpec:
    """``[network]``: the default channel and the per-link overrides (receiver, sender) -> LinkSpec."""

    default: LinkSpec
    links: dict = field(default_factory=dict)

    def link(self, edge) -> LinkSpec:
        return self.links.get(tuple(edge), self.default)


@dataclass(frozen=True)
class SensingSpec:
    """``[sensing]``: per-edge measurement errors; pairs are (position m, velocity m/s)."""

    noise: tuple | None = None
    bias: tuple | None = None
    bias_std: tuple | None = None
    walk_std: tuple | None = None
    walk_tau: float | None = None
    quantum: tuple | None = None
    delay: float = 0.0


@dataclass(frozen=True)
class Switch:
    """From ``at`` (s) the graph is ``edges`` ([receiver, sender]) with ``weights``."""

    at: float
    edges: tuple
    weights: tuple | None = None


@dataclass(frozen=True)
class ThrusterFault:
    agent: int
    thruster: int
    mode: str          # "off" | "stuck-on"
    at: float


@dataclass(frozen=True)
class ThrustersSpec:
    misalignment_deg: float = 0.0
    magnitude_error: float = 0.0
    noise: float = 0.0
    min_impulse: float = 0.0
    modulation: str = "continuous"
    faults: tuple = ()


@dataclass(frozen=True)
class MismatchSpec:
    mass: float = 0.0
    inertia: float = 0.0
    omega: float = 0.0
    eta0: float = 0.0


@dataclass(frozen=True)
class AgentFault:
    agent: int
    at: float
    mode: str          # "silent" | "dead"


@dataclass(frozen=True)
class Conditions:
    """Every real condition of an experiment (None / empty: ideal)."""

    sensing: SensingSpec | None = None
    network: NetworkSpec | None = None
    switches: tuple = ()
    dwell: float | None = None
    thrusters: ThrustersSpec | None = None
    mismatch: MismatchSpec | None = None
    agent_faults: tuple = ()
    #: the keys given, as "section.key" (for messages)
    given: tuple = ()

    @property
    def ideal(self) -> bool:
        return not self.given


# ----------------------------------------------------------------------------- readers
def _pair(v, where, *, nonneg=True):
    """``[position, velocity]``: two finite numbers (>= 0 where ``nonneg``)."""
    if (not isinstance(v, list) or len(v) != 2
            or any(not is_number(x) for x in v)):
        raise ConfigError(f"{where} should be [position, velocity] (two numbers, m and m/s): got {v!r:.60}")
    a = (float(v[0]), float(v[1]))
    if not all(math.isfinite(x) for x in a):
        raise ConfigError(f"{where} should be finite: got {v}")
    if nonneg and min(a) < 0:
        raise ConfigError(f"{where} should be >= 0 (a deviation or a step): got {v}")
    return a


def _table(v, where, known):
    if not isinstance(v, dict):
        raise ConfigError(f"{where} should be a table: got {type_name(v)} ({v!r:.60})")
    check_keys(v, known, where, header=False)
    return v


def _tables(v, where, known):
    """An array of tables ``[[where]]``, each checked for unknown keys."""
    if isinstance(v, dict):
        v = [v]
    if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
        raise ConfigError(f"{where} should be an array of tables ([[{where}]]): got {v!r:.60}")
    for i, x in enumerate(v):
        _table(x, f"{where}[{i}]", known)
    return v


def _probability(tbl, key, where, default=None):
    v = number(tbl, key, where, default)
    if v is not None and not 0.0 <= v <= 1.0:
        raise ConfigError(f"{where}.{key} is a probability and should be in [0, 1]: got {v}")
    return v


def _agent_id(v, where, agents):
    if not is_integer(v):
        raise ConfigError(f"{where} should be an agent id (an integer): got {v!r:.40}")
    if v not in agents:
        raise ConfigError(f"{where} = {v} is no agent of the graph (agents: {', '.join(map(str, sorted(agents)))})")
    return v


def _edge(v, where):
    if not (isinstance(v, list) and len(v) == 2 and all(is_integer(k) for k in v)):
        raise ConfigError(f"{where} should be [receiver, sender] (two agent ids): got {v!r:.60}")
    return (v[0], v[1])


def _within(delay: float, where: str, duration: float, what: str) -> float:
    """A delay (s) shorter than the run: one of the run's length or more delivers nothing (a delay
    written in ms, say)."""
    if delay >= duration:
        raise ConfigError(f"{where} = {delay:g} s is not shorter than the run (experiment.duration = {duration:g} s): "
                          f"no {what} would arrive (delays are in s)")
    return delay


def _arrives(spec, where: str, duration: float, what: str) -> None:
    """A channel's earliest arrival, its delay and jitter's lower bound, within the run (:func:`_within`)."""
    lo = spec.jitter[0] if spec.jitter else 0.0
    _within(spec.delay + lo, f"{where}.delay" + (" + jitter's lower bound" if lo else ""), duration, what)


def _time(tbl, key, where, duration, *, required=True):
    """A time in [0, duration): when something happens in the run."""
    if key not in tbl:
        if required:
            raise ConfigError(f"{where}.{key} is missing (s, the time it happens)")
        return None
    v = number(tbl, key, where)
    if not 0.0 <= v < duration:
        raise ConfigError(f"{where}.{key} = {v} is outside the run: it should be in [0, {duration:g}) "
                          f"(experiment.duration = {duration:g} s)")
    return v


# ----------------------------------------------------------------------------- sections
def _sensing(t, duration) -> SensingSpec:
    w = "sensing"
    bias = bias_std = walk_std = walk_tau = None
    if "bias" in t:
        b = t["bias"]
        if isinstance(b, dict):
            _table(b, "sensing.bias", {"std"})
            if "std" not in b:
                raise ConfigError("sensing.bias = { std = [pos, vel] } needs std")
            bias_std = _pair(b["std"], "sensing.bias.std")
        else:
            bias = _pair(b, "sensing.bias", nonneg=False)
    if "walk" in t:
        wk = _table(t["walk"], "sensing.walk", {"std", "tau"})
        if "std" not in wk or "tau" not in wk:
            raise ConfigError("sensing.walk should be { std = [pos, vel], tau = T } (stationary std, time "
                              f"constant in s): got keys {sorted(wk)}")
        walk_std = _pair(wk["std"], "sensing.walk.std")
        walk_tau = number(wk, "tau", "sensing.walk", positive=True)
    return SensingSpec(
        noise=_pair(t["noise"], f"{w}.noise") if "noise" in t else None,
        bias=bias, bias_std=bias_std, walk_std=walk_std, walk_tau=walk_tau,
        quantum=_pair(t["quantum"], f"{w}.quantum") if "quantum" in t else None,
        delay=_within(number(t, "delay", w, 0.0, nonneg=True), f"{w}.delay", duration, "measurement"))


def _loss(v, where) -> Loss:
    if isinstance(v, dict):
        _table(v, where, {"gilbert_elliott"})
        if "gilbert_elliott" not in v:
            raise ConfigError(f"{where} should be a probability or {{ gilbert_elliott = {{ p, r, loss_bad, "
                              f"loss_good }} }}: got {v!r:.60}")
        ge = _table(v["gilbert_elliott"], f"{where}.gilbert_elliott", {"p", "r", "loss_bad", "loss_good"})
        gw = f"{where}.gilbert_elliott"
        for k in ("p", "r"):
            if k not in ge:
                raise ConfigError(f"{gw}.{k} is missing (p = P(good -> bad), r = P(bad -> good))")
        p, r = _probability(ge, "p", gw), _probability(ge, "r", gw)
        if p + r == 0.0:
            raise ConfigError(f"{gw}: p + r should be > 0 (with both 0 the channel never changes state); got p = 0, r = 0")
        return Loss("gilbert_elliott", p, r, _probability(ge, "loss_bad", gw, 1.0), _probability(ge, "loss_good", gw, 0.0))
    if not is_number(v):
        raise ConfigError(f"{where} should be a probability (Bernoulli) or {{ gilbert_elliott = {{ ... }} }}: "
                          f"got {type_name(v)} ({v!r:.60})")
    p = float(v)
    if not 0.0 <= p <= 1.0:
        raise ConfigError(f"{where} is a probability and should be in [0, 1]: got {v}")
    return Loss("bernoulli", p)


def _channel(t, where, base: LinkSpec | None) -> LinkSpec:
    """The channel keys of ``t`` over ``base`` (the section's defaults for a link override)."""
    base = base or LinkSpec()
    jitter = base.jitter
    if "jitter" in t:
        j = _table(t["jitter"], f"{where}.jitter", {"uniform"})
        r = j.get("uniform")
        if (not isinstance(r, list) or len(r) != 2
                or any(not is_number(x) for x in r)):
            raise ConfigError(f"{where}.jitter should be {{ uniform = [lo, hi] }} (s): got {t['jitter']!r:.60}")
        lo, hi = float(r[0]), float(r[1])
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo < 0 or hi < lo:
            raise ConfigError(f"{where}.jitter.uniform should be [lo, hi] with 0 <= lo <= hi (s): got {r}")
        jitter = (lo, hi)
    return LinkSpec(delay=number(t, "delay", where, base.delay, nonneg=True), jitter=jitter,
                    loss=_loss(t["loss"], f"{where}.loss") if "loss" in t else base.loss,
                    on_loss=string(t, "on_loss", where, base.on_loss, choices=("hold", "zero")), down=base.down)


def _network(t, edges, leaders, duration) -> NetworkSpec:
    default = _channel(t, "network", None)
    _arrives(default, "network", duration, "message")
    links = {}
    for i, lt in enumerate(_tables(t.get("link", []), "network.link", _LINK_KEYS)):
        w = f"network.link[{i}]"
        if "edge" not in lt:
            raise ConfigError(f"{w}.edge is missing ([receiver, sender] of the link it overrides)")
        e = _edge(lt["edge"], f"{w}.edge")
        if e not in edges:
            raise ConfigError(f"{w}.edge = {list(e)} is not an edge of the graph (edges [receiver, sender] of "
                              "[graph] and of every [[graph.switch]])")
        if e in links:
            raise ConfigError(f"{w}.edge = {list(e)} is overridden twice; give each link once")
        if e[1] in leaders:
            raise ConfigError(f"{w}.edge = {list(e)} is a leader's edge: leaders send no messages (theta_0 = 0 is "
                              "known), so only links between followers carry messages")
        spec = _channel(lt, w, default)
        _arrives(spec, w, duration, "message on this link")
        down = []
        intervals = lt.get("down", [])
        if not isinstance(intervals, list):
            intervals = [intervals]
        for j, iv in enumerate(intervals):
            if (not isinstance(iv, list) or len(iv) != 2
                    or any(not is_number(x) for x in iv)):
                raise ConfigError(f"{w}.down should be a list of [t0, t1] intervals (s): got {lt['down']!r:.60}")
            t0, t1 = float(iv[0]), float(iv[1])
            if not (0.0 <= t0 < t1) or not math.isfinite(t1):
                raise ConfigError(f"{w}.down[{j}] should be [t0, t1] with 0 <= t0 < t1: got {iv}")
            if t0 >= duration:
                raise ConfigError(f"{w}.down[{j}] = {iv} is outside the run (experiment.duration = {duration:g} s)")
            down.append((t0, t1))
        links[e] = LinkSpec(spec.delay, spec.jitter, spec.loss, spec.on_loss, tuple(sorted(down)))
    return NetworkSpec(default, links)


def _switches(g, agents, duration):
    out = []
    for i, st in enumerate(_tables(g.get("switch", []), "graph.switch", _SWITCH_KEYS)):
        w = f"graph.switch[{i}]"
        at = number(st, "at", w, required=True)
        if not 0.0 < at < duration:
            raise ConfigError(f"{w}.at = {at} is outside the run: a switch should come after t = 0 ([graph] is "
                              f"the graph from t = 0) and before experiment.duration = {duration:g} s")
        if "edges" not in st:
            raise ConfigError(f"{w}.edges is missing (the graph from t = {at:g} s: [receiver, sender] pairs)")
        if not isinstance(st["edges"], list):
            raise ConfigError(f"{w}.edges should be a list of [receiver, sender] pairs: got {st['edges']!r:.60}")
        edges = tuple(_edge(e, f"{w}.edges[{j}]") for j, e in enumerate(st["edges"]))
        unknown = sorted({k for e in edges for k in e} - agents)
        if unknown:
            raise ConfigError(f"{w}.edges name agents {', '.join(map(str, unknown))}, which are no agents of [graph] "
                              f"(agents: {', '.join(map(str, sorted(agents)))}); where the graph from t = 0 leaves a "
                              "follower out, list every follower in graph.followers")
        weights = None
        if "weights" in st:
            wt = st["weights"]
            if not isinstance(wt, list) or any(not is_number(x) for x in wt):
                raise ConfigError(f"{w}.weights should be a list of numbers: got {wt!r:.60}")
            if len(wt) != len(edges):
                raise ConfigError(f"{w}.weights has the wrong length; expected {len(edges)} (one per edge), got {len(wt)}")
            weights = tuple(float(x) for x in wt)
        if out and at <= out[-1].at:
            raise ConfigError(f"{w}.at = {at} should come after graph.switch[{i - 1}].at = {out[-1].at} "
                              "(switches in time order)")
        out.append(Switch(at, edges, weights))
    repeat = number(g, "repeat", "graph", None, positive=True)
    if repeat is None:
        return tuple(out)
    if not out:
        raise ConfigError("graph.repeat repeats a schedule: it needs [[graph.switch]] entries")
    late = [i for i, sw in enumerate(out) if sw.at >= repeat]
    if late:
        raise ConfigError(f"graph.switch[{late[0]}].at = {out[late[0]].at} should be below graph.repeat = {repeat:g} "
                          "(the graph from t = 0 and the switches before repeat make the schedule that repeats)")
    base = Switch(0.0, tuple(tuple(e) for e in g["edges"]),
                  None if "weights" not in g else tuple(float(x) for x in g["weights"]))
    one = [base] + out
    count = (duration / repeat + 1.0) * len(one)
    if count > MAX_SWITCHES or round(repeat, 12) <= 0.0:
        raise ConfigError(f"graph.repeat = {repeat:g} s over the run's {duration:g} s makes some {count:.3g} switches "
                          f"of the graph: at most {MAX_SWITCHES:g} (a longer repeat, at least 1e-12 s, or a shorter "
                          "run)")
    every = []
    r = 0
    while True:
        for sw in one:
            at = round(r * repeat + sw.at, 12)
            if at >= duration:
                return tuple(every)
            if at > 0.0:
                every.append(Switch(at, sw.edges, sw.weights))
        r += 1


def _thrusters(t, agents, leaders, duration) -> ThrustersSpec:
    w = "thrusters"
    mis = number(t, "misalignment_deg", w, 0.0, nonneg=True)
    if mis >= 90.0:
        raise ConfigError(f"thrusters.misalignment_deg should be below 90 (a thruster tilted by 90 degrees or more "
                          f"no longer pushes along its axis): got {mis}")
    faults = []
    for i, ft in enumerate(_tables(t.get("fault", []), "thrusters.fault", {"agent", "thruster", "mode", "at"})):
        fw = f"thrusters.fault[{i}]"
        for k in ("agent", "thruster", "mode", "at"):
            if k not in ft:
                raise ConfigError(f"{fw}.{k} is missing (agent, thruster, mode = 'off' | 'stuck-on', at)")
        agent = _agent_id(ft["agent"], f"{fw}.agent", agents)
        if agent in leaders:
            raise ConfigError(f"{fw}.agent = {agent} is a leader: a leader flies its own reference and does not "
                              "thrust, so its thrusters cannot fail; thrusters.fault is for followers")
        th = ft["thruster"]
        if not is_integer(th):
            raise ConfigError(f"{fw}.thruster should be a thruster index (an integer): got {th!r:.40}")
        if not 0 <= th < N_THRUSTERS:
            raise ConfigError(f"{fw}.thruster = {th} is out of range: each spacecraft has {N_THRUSTERS} thrusters, "
                              f"0 .. {N_THRUSTERS - 1} (in the order of the logged thrust)")
        faults.append(ThrusterFault(agent, th, string(ft, "mode", fw, choices=("off", "stuck-on")),
                                    _time(ft, "at", fw, duration)))
    return ThrustersSpec(
        misalignment_deg=mis, magnitude_error=number(t, "magnitude_error", w, 0.0, nonneg=True),
        noise=number(t, "noise", w, 0.0, nonneg=True), min_impulse=number(t, "min_impulse", w, 0.0, nonneg=True),
        modulation=string(t, "modulation", w, "continuous", choices=("continuous", "pwm")), faults=tuple(faults))


def _mismatch(t) -> MismatchSpec:
    w = "mismatch"
    vals = {}
    for k in ("mass", "inertia"):
        v = number(t, k, w, 0.0, nonneg=True)
        if v >= 1.0:
            raise ConfigError(f"mismatch.{k} is a relative spread (each agent's factor uniform in [1 - {k}, 1 + {k}]) "
                              f"and should be in [0, 1): got {v}")
        vals[k] = v
    for k in ("omega", "eta0"):
        v = number(t, k, w, 0.0)
        if v <= -1.0:
            raise ConfigError(f"mismatch.{k} is a relative offset (the plant's value is (1 + {k}) times the "
                              f"design's) and should be > -1: got {v}")
        vals[k] = v
    return MismatchSpec(**vals)


def _agent_faults(t, agents, leaders, duration):
    out = []
    seen = set()
    for i, ft in enumerate(_tables(t.get("agent", []), "faults.agent", {"agent", "at", "mode"})):
        w = f"faults.agent[{i}]"
        for k in ("agent", "at", "mode"):
            if k not in ft:
                raise ConfigError(f"{w}.{k} is missing (agent, at, mode = 'silent' | 'dead')")
        agent = _agent_id(ft["agent"], f"{w}.agent", agents)
        if agent in leaders:
            raise ConfigError(f"{w}.agent = {agent} is a leader: leaders send no messages (theta_0 = 0 is known) and "
                              "do not thrust, so they cannot fall silent or die; faults.agent is for followers")
        if agent in seen:
            raise ConfigError(f"{w}.agent = {agent} fails twice; give each agent one fault")
        seen.add(agent)
        out.append(AgentFault(agent, _time(ft, "at", w, duration), string(ft, "mode", w, choices=("silent", "dead"))))
    return tuple(out)


def parse_conditions(doc: dict, *, leaders, followers, edges, duration: float) -> Conditions:
    """The real conditions of a TOML document (a dict), checked against the graph section
    (``leaders``, ``followers``: id lists, followers None where implied by the edges;
    ``edges``: [receiver, sender] pairs) and the run's duration."""
    agents = set(leaders) | (set(followers) if followers is not None else {k for e in edges for k in e})
    given = []
    g = doc.get("graph", {})
    switches = _switches(g, agents, duration)
    dwell = number(g, "dwell", "graph", None, positive=True)
    if switches:
        given += ["graph.switch"] + [f"graph.{k}" for k in ("dwell", "repeat") if k in g]
    if dwell is not None and not switches:
        raise ConfigError("graph.dwell is the window of the switching check: it needs a schedule ([[graph.switch]])")
    all_edges = {tuple(e) for e in edges} | {e for s in switches for e in s.edges}
    sections = {}
    for name, known in SECTIONS.items():
        if name not in doc:
            continue
        t = doc[name]
        if not isinstance(t, dict):
            raise ConfigError(f"[{name}] should be a table in the experiment file: got {type_name(t)}")
        check_keys(t, known, name)
        sections[name] = t
        given += [f"{name}.{k}" for k in sorted(t)]
    net = sections.get("network")
    return Conditions(
        sensing=_sensing(sections["sensing"], duration) if "sensing" in sections else None,
        network=_network(net, all_edges, set(leaders), duration) if net is not None else None,
        switches=switches, dwell=dwell,
        thrusters=_thrusters(sections["thrusters"], agents, set(leaders), duration) if "thrusters" in sections else None,
        mismatch=_mismatch(sections["mismatch"]) if "mismatch" in sections else None,
        agent_faults=_agent_faults(sections["faults"], agents, set(leaders), duration) if "faults" in sections else (),
        given=tuple(given))
