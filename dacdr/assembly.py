"""The assembly of a run: from a validated experiment (plain data, :mod:`dacdr.config`) to the
objects a plant runs: switching schedule, graph, model, exosystems, design, protocol.

Every theory check happens here, before any run directory exists, so that bad input
never leaves anything half-written.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np

from controllers import BUILT_IN, BoundProtocol, CheckContext, ProtocolError, bind
from controllers.custom import check_equations
from dacdr.config import Experiment, changed, class_said, spacecraft_set
from dacdr.design import Design, design, theorem1_bound
from dacdr.disturbance import HarmonicDisturbance
from dacdr.errors import ConfigError, DesignError, ModelError, UnreachableError
from dacdr.faults.mismatch import PlantTruth, plant_truth
from dacdr.faults.switching import Schedule, SwitchingWarning, schedule_warnings
from dacdr.faults.switching import build_schedule as _build_schedule
from dacdr.graphs import Digraph, GraphWarning, lemma2, named
from dacdr.metrics import error_norms
from dacdr.plants import REGISTRY as PLANTS, plant as plant_kind
from dacdr.models import LinearModel, check_exosystems, harmonic_S, hill

__all__ = ["Setup", "build_setup", "build_design", "build_schedule", "build_graph", "build_model", "exosystems",
           "build_protocol", "protocol_checks", "log_sample", "stack_samples", "initial_from_log", "ConditionsWarning"]


class ConditionsWarning(UserWarning):
    """A real condition that does not apply to the plant it runs on (said, not silently dropped)."""


@dataclass(frozen=True)
class Setup:
    """Everything built from an experiment (all initial values explicit)."""

    experiment: Experiment
    graph: Digraph
    model: LinearModel
    design: Design
    S: np.ndarray
    protocol: BoundProtocol
    #: the plant's disturbance (the design's S_i unless [mismatch] omega)
    disturbance: HarmonicDisturbance
    #: the graphs over time (one mode without [[graph.switch]]); ``graph`` is their union
    schedule: Schedule | None = None
    #: the plant's own model, masses and inertias ([mismatch])
    plant: PlantTruth | None = None
    #: the real conditions the plant has nothing to apply to (each said in a warning line)
    not_applied: tuple = ()
    #: the protocol's checks before the run: (name, passed, detail)
    checks: tuple = ()

    @property
    def initial(self) -> dict:
        return {k: np.asarray(v, float) for k, v in self.experiment.initial.items()}

    @property
    def containment(self) -> bool:
        return self.graph.n_leaders > 1


def build_schedule(exp: Experiment) -> Schedule:
    """The switching schedule of ``[graph]`` and ``[[graph.switch]]`` (:mod:`dacdr.faults.switching`),
    checked; one mode without switches."""
    g, c = exp.graph, exp.conditions
    try:
        return _build_schedule(g.leaders, g.followers, g.edges, g.weights, c.switches, c.dwell, exp.experiment.duration)
    except UnreachableError as exc:
        raise UnreachableError(f"{exc}{_inferred(exp)}") from None


def _inferred(exp: Experiment) -> str:
    """Where ``[graph]`` lists no followers (they are every agent an edge names that is no leader),
    the hint that a mistyped id in an edge adds one; else nothing."""
    if exp.graph.followers is not None:
        return ""
    return ("; the followers are the agents the edges name, so a mistyped id in an edge adds one: "
            "graph.followers = [...] lists them, and an edge naming another agent is then refused")


def build_graph(exp: Experiment, schedule: Schedule | None = None) -> Digraph:
    """The graph of the run: ``[graph]``, or with a switching schedule the union of its graphs."""
    return (schedule if schedule is not None else build_schedule(exp)).union


def build_model(exp: Experiment) -> LinearModel:
    """The linear model of ``[dynamics]``: Hill's equations, or the matrices given."""
    d = exp.dynamics
    if d.model == "hill":
        return hill(d.eta0)
    return LinearModel.from_matrices(d.A, d.B, d.E, where="dynamics")


def exosystems(exp: Experiment, graph: Digraph, model: LinearModel) -> np.ndarray:
    """S_i of every follower in ascending id, shape (N, s, s), with Assumption 2 checked."""
    N, s = graph.n_followers, model.s
    d = exp.disturbance
    if d.omega is not None:
        if len(d.omega) != N:
            raise ConfigError(f"disturbance.omega has the wrong length; expected {N} (one per follower "
                              f"{list(graph.followers)}), got {len(d.omega)}{_inferred(exp)}")
        if s != 2:
            raise ConfigError(f"disturbance.omega builds 2x2 S_i, but E has {s} column{'s' if s > 1 else ''}; "
                              "give disturbance.S")
        S = np.array([harmonic_S(w) for w in d.omega])
    else:
        S = d.S
        if S.shape[0] != N:
            raise ConfigError(f"disturbance.S has the wrong number of matrices; expected {N} (one per follower "
                              f"{list(graph.followers)}), got {S.shape[0]}{_inferred(exp)}")
        if S.shape[1:] != (s, s):
            raise ConfigError(f"disturbance.S has the wrong shape; expected ({N}, {s}, {s}) (s = columns of E), "
                              f"got {S.shape}")
    check_exosystems(S, graph.followers)
    return S


def build_design(exp: Experiment, schedule: Schedule | None = None) -> tuple[Digraph, LinearModel, np.ndarray, Design]:
    """Graph, model, exosystems and the checked design of an experiment."""
    graph = build_graph(exp, schedule)
    unheard = graph.unheard_leaders()
    if unheard:
        one = len(unheard) == 1
        warnings.warn(f"{named('leader', unheard)} {'is' if one else 'are'} heard "
                      f"by no follower (no edge [follower, leader]): {'it takes' if one else 'they take'} no part in "
                      f"the run ({'its column' if one else 'their columns'} of W {'is' if one else 'are'} zero)",
                      GraphWarning, stacklevel=2)
    model = build_model(exp)
    S = exosystems(exp, graph, model)
    p = exp.protocol
    try:
        des = design(model, graph, c=p.c, mu=p.mu, P=p.P, lmi_margin=p.lmi_margin)
    except ModelError as exc:                  # a model of your own: said as the file's section
        if exp.dynamics.model == "hill":
            raise
        raise ModelError(f"[dynamics] {exc}") from None
    return graph, model, S, replace(des, checks=_with_exosystems(des.checks, S, graph.followers))


def _with_exosystems(checks: dict, S, followers) -> dict:
    """The design's checks with Assumption 2's (checked as the exosystems were built) after the
    model's own: each follower's S_i, its frequencies (rad/s, the eigenvalues' imaginary parts)."""
    freqs = [sorted({round(abs(float(v.imag)), 6) for v in np.linalg.eigvals(Si)}) for Si in S[:8]]   # those said
    said = [f"{f}: {', '.join(f'{w:g}' for w in ws)}" for f, ws in zip(followers, freqs)]
    shown = "; ".join(said) + (f"; ... ({len(S)} followers)" if len(S) > 8 else "")
    entry = {"passed": True, "detail": "Assumption 2: every follower's S_i has distinct eigenvalues on the imaginary "
                                       f"axis (frequencies, rad/s, by follower: {shown})"}
    out = {}
    for name, chk in checks.items():
        out[name] = chk
        if name == "stabilizable":
            out["exosystems"] = entry
    out.setdefault("exosystems", entry)
    return out


def build_protocol(exp: Experiment, graph: Digraph, model: LinearModel, S: np.ndarray, des: Design) -> BoundProtocol:
    """The experiment's protocol bound to its followers, its parameters and the design."""
    design = {"A": model.A, "B": model.B, "E": model.E, "K": des.K, "P": des.P, "Pinv": des.Pinv,
              "Gamma": des.Gamma, "L": des.L, "F": des.F, "c": des.c}
    p = exp.protocol
    try:
        bound = bind(p.protocol, design=design, S=S, params=p.params, dims=exp.dims(), ids=graph.followers)
    except ProtocolError as exc:
        raise ConfigError(_located(p, str(exc))) from None
    net = exp.conditions.network
    if bound.triggered and net is not None and any(ls.on_loss != "hold" for ls in [net.default, *net.links.values()]):
        raise ConfigError(f"network.on_loss = 'zero' with {bound.label()}, which decides when it sends: its "
                          "out-neighbours hold what it last sent (on_loss = 'hold')")
    return bound


def _located(p, msg: str) -> str:
    """``msg`` of the experiment's protocol ``p``: a built-in's as it is, one of your own's said
    once (:func:`dacdr.config.class_said`)."""
    return msg if p.cls is None else class_said(p.cls, msg)


def protocol_checks(exp: Experiment, graph: Digraph, des: Design, schedule: Schedule | None = None,
                    protocol: BoundProtocol | None = None) -> list:
    """The protocol's own checks (its ``check``: Theorem 1's bound, Lemma 4, ...) as
    (name, passed, detail); with ``protocol``, also its equations run and checked
    (:func:`controllers.custom.check_equations`).  Raises ConfigError where a check fails."""
    p = exp.protocol
    decl = p.protocol
    out = []
    check = decl.equation("check")
    if check is not None:
        modes = []
        for mode in (schedule.modes if schedule is not None and schedule.switching else ()):
            m = {"index": mode.index, "start": mode.start, "spanning": mode.spanning}
            if mode.spanning:
                g, lam0 = lemma2(mode.graph.L1)
                m.update(g_max=float(np.max(g)), lambda0=float(lam0), rho_min=theorem1_bound(des.c, g, lam0))
            modes.append(m)
        N = graph.n_followers
        params = {k: (np.broadcast_to(np.asarray(v, float), (N,)) if decl.params[k].per_agent and
                      decl.params[k].shape is None else v) for k, v in p.params.items()}
        initial = {k: np.asarray(exp.initial[k], float) for k in decl.states}
        ctx = CheckContext(protocol=decl.name, params=params, initial=initial, followers=tuple(graph.followers),
                           design=des, modes=tuple(modes))
        try:
            results = list(check(ctx) or ())
        except Exception as exc:
            raise ConfigError(f"{decl.label()}: check() raised {type(exc).__name__}: {exc}") from None
        for c in results:
            if not c.passed:
                raise DesignError(_located(p, c.detail))
            out.append((c.name, True, c.detail))
    if protocol is not None:
        try:                                          # at measurements within [-1, 1] about its initial states
            for name, detail in check_equations(protocol, initial_q_of(protocol, exp), followers=graph.followers):
                out.append((name, True, detail))
        except ProtocolError as exc:
            raise ConfigError(_located(p, str(exc))) from None
    return out


def initial_q_of(protocol: BoundProtocol, exp: Experiment) -> np.ndarray:
    """The followers' packed initial states (N, p) of a resolved experiment."""
    return protocol.pack({k: np.asarray(exp.initial[k], float) for k in protocol.state_names})


def build_setup(exp: Experiment, *, check_equations_too: bool | None = None, compile_protocol: bool = True) -> Setup:
    """Build and check everything; the experiment must be resolved (no uniform draws left).

    A protocol of your own has its equations run and checked here (``check_equations_too``;
    the built-in ones are checked by the tests), every protocol its own checks.  Its equations
    are compiled here too, before anything is written, unless ``compile_protocol=False`` (a
    compile ahead of what does not depend on them: :mod:`dacdr.warm`)."""
    if not exp.resolved:
        raise ConfigError("the experiment has unresolved uniform initial values; call Experiment.resolve() first")
    schedule = build_schedule(exp)
    graph, model, S, des = build_design(exp, schedule)
    not_applied = _say_what_does_not_apply(exp, schedule)
    protocol = build_protocol(exp, graph, model, S, des)
    if check_equations_too is None:
        check_equations_too = exp.protocol.protocol not in BUILT_IN.values()
    checks = protocol_checks(exp, graph, des, schedule, protocol if check_equations_too else None)
    try:
        if compile_protocol:
            protocol.functions                   # compiled (or read from the cache) before anything is written
    except ProtocolError as exc:
        raise ConfigError(_located(exp.protocol, str(exc))) from None
    truth = plant_truth(exp, graph, model, S, np.asarray(exp.initial["d"], float))
    return Setup(experiment=exp, graph=graph, model=model, design=des, S=S, protocol=protocol,
                 disturbance=truth.disturbance, schedule=schedule, plant=truth, not_applied=not_applied,
                 checks=tuple(checks))


def _say_what_does_not_apply(exp: Experiment, schedule: Schedule) -> tuple:
    """One warning line for each real condition the plant has nothing to apply to (and for the
    modes of a switching schedule without a spanning tree of their own); returns them."""
    c, plant = exp.conditions, exp.experiment.plant
    for line in schedule_warnings(schedule):
        warnings.warn(line, SwitchingWarning, stacklevel=3)
    said = []
    applies = plant_kind(plant).applies

    def those(what):                       # the plants that apply it
        return " or ".join(k for k, p in PLANTS.items() if what in p.applies)
    if plant_kind(plant).conditions:       # (a plant that takes no conditions refused them when parsed)
        if c.thrusters is not None and "thrusters" not in applies:
            said.append(f"[thrusters] applies to the {those('thrusters')} plant's thrusters; {plant} applies the input "
                        "exactly and ignores it")
        if c.mismatch is not None and c.mismatch.inertia > 0 and "inertia" not in applies:
            said.append(f"mismatch.inertia has no effect on {plant} (no attitude); it applies on {those('inertia')}")
    given = spacecraft_set(exp.spacecraft)
    if given and "spacecraft" not in applies:
        said.append(f"[spacecraft] ({', '.join(f'spacecraft.{k}' for k in given)}) describes the {those('spacecraft')} "
                    f"plant's bodies; {plant} moves the model's states by the input itself and applies none of it")
    if not plant_kind(plant).sampled and exp.protocol.protocol.equation("send_when") is not None:
        said.append(f"protocol {exp.protocol.protocol.name!r} decides when it sends (send_when), and the {plant} plant "
                    "is continuous in time: every agent's message is there at every instant, the trigger and its "
                    "parameters are not applied; run it on a sampled plant (linear-sampled or mujoco)")
    o = exp.orbit
    if o is not None and o.exact and "orbit" not in applies:
        said.append(f"[orbit] gravity = {o.gravity!r} applies to the {those('orbit')} plant; {plant} runs the linear "
                    f"Hill model of dynamics.eta0 = {exp.dynamics.eta0:g} rad/s")
    elif o is not None and not o.exact:        # the linear Hill terms: the chief's orbit and force model unused
        from dacdr.orbit import OrbitSection
        unused = changed(o, OrbitSection(), ("mu", "eccentricity", "true_anomaly", "inclination", "raan", "arg_perigee",
                                             "j2", "radius", "density", "gravity_gradient_torque"))
        if unused:
            said.append(f"[orbit] gravity = 'hill' runs the linear Hill terms of dynamics.eta0, which have no "
                        f"{', '.join('orbit.drag' if k == 'density' else f'orbit.{k}' for k in unused)}: those apply "
                        "with gravity = 'two-body' or 'two-body-j2'")
    for line in said:
        warnings.warn(line, ConditionsWarning, stacklevel=3)
    return tuple(said)


def design_record(des: Design, graph: Digraph) -> dict:
    """The design as ``dacdr design --json`` and a run's log give it (``run.design``): the gains and
    checks, and for a containment (more than one leader) where each follower goes, W (Theorem 3)."""
    d = des.to_dict()
    if graph.n_leaders > 1:
        d["containment"] = {"followers": list(graph.followers), "leaders": list(graph.leaders),
                            "W": graph.containment_weights.tolist()}
    return d


def split_initial_x(setup: Setup):
    """Initial x (ascending id) split into followers (N, n) and leaders (M, n), ascending id each."""
    x = setup.initial["x"]
    ids = np.array(setup.graph.agents)
    lead = np.isin(ids, setup.graph.leaders)
    return x[~lead], x[lead]


def initial_q(setup: Setup) -> np.ndarray:
    """Packed initial controller states of the followers, (N, p)."""
    return initial_q_of(setup.protocol, setup.experiment)


def log_sample(setup: Setup, t: float, xF, xL, uF, xi, q, outputs: dict, xi_measured=None) -> dict:
    """One log sample: x, u (n_agents, ...) in ascending id; the followers' xi, d, every state of
    the protocol by its name and its outputs (dhat).

    ``xi`` is the exact consensus error over the run's graph (what the metrics use), ``uF`` the
    input the plant took; ``xi_measured`` (logged where given) what the controllers measured,
    with the errors and delay of ``[sensing]`` and the graph of the period."""
    graph, pr = setup.graph, setup.protocol
    order = graph.agent_order
    extra = {} if xi_measured is None else {"xi_measured": xi_measured}
    return {**extra,
            "t": float(t),
            "x": np.concatenate([xL, xF])[order],
            "u": np.concatenate([np.zeros((graph.n_leaders, pr.m)), uF])[order],
            "xi": xi,
            "error_norm": error_norms(xi),
            "d": setup.disturbance.at(t),             # the plant's
            **pr.unpack(q),
            **{k: v.copy() for k, v in outputs.items()}}


def stack_samples(samples: list[dict]) -> dict:
    """Log samples (dicts of one time) stacked into arrays with a leading time axis; ``t`` (T,)."""
    out = {key: np.stack([smp[key] for smp in samples]) for key in samples[0]} if samples else {}
    out["t"] = np.array([smp["t"] for smp in samples])
    return out


def initial_from_log(setup: Setup, out: dict, k: int = -1) -> dict:
    """The ``[initial]`` values (lists) of every agent's state at log sample ``k`` of a run of
    ``setup``: x, d and every state of the protocol, to restart an experiment there."""
    return {"x": out["x"][k].tolist(), "d": out["d"][k].tolist(),
            **{name: out[name][k].tolist() for name in setup.protocol.state_names}}
