"""Experiment files: TOML parsed into frozen, validated objects (docs/conventions.md, configuration).

``load_experiment(path)`` reads a file; ``Experiment.resolve()`` draws every
``{ uniform = [lo, hi] }`` from the seed and returns an experiment whose initial
values are all explicit, and ``Experiment.to_toml()`` writes it back so that running
the written file again gives the identical run.  Unknown keys, wrong types and
shapes, and out-of-range values raise :class:`~dacdr.errors.ConfigError` naming the key.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controllers.custom import load_protocol
from controllers.protocol import DESIGN_KEYS, ProtocolError
from dacdr.assets import is_campaign, shown, shown_class
from dacdr.errors import ConfigError
from dacdr.orbit import GRAVITY, J2_EARTH, MU_EARTH, R_EARTH, OrbitSection
from dacdr.faults.spec import SCHEDULE_KEYS, SECTIONS, Conditions, parse_conditions
from dacdr.plants import REGISTRY as _PLANTS, forms as plant_forms, plant_names
from dacdr.readers import check_keys, check_sizes, is_integer, is_number, array as _array, boolean as _boolean, integer as _integer
from dacdr.readers import did_you_mean, number as _number, string as _string, type_name as _type_name
from dacdr.tomlio import dumps_toml, load_toml, loads_toml

#: the keys of ``[orbit]``
ORBIT_KEYS = {"gravity", "mu", "eccentricity", "true_anomaly", "inclination", "raan", "arg_perigee", "j2", "radius",
              "drag", "gravity_gradient_torque"}

__all__ = ["Experiment", "load_experiment", "parse_experiment", "PLANTS", "PROTOCOLS", "LegacyConfigWarning",
           "class_said"]


class LegacyConfigWarning(UserWarning):
    """A resolved file of a dacdr before protocols declared their parameters: the keys its
    protocol does not have are dropped, and said."""


#: what the resolver wrote into every [protocol] before protocols declared their parameters
#: (a file with all of them, and a kind, is such a resolved file)
_LEGACY_PROTOCOL = {"kind", "c", "k", "sigma", "filter_rate", "tau", "observer", "mu", "allow_below_bound",
                    "lmi_margin"}
_LEGACY_STATES = ("theta", "z", "alpha", "b")

PLANTS = plant_names()          # the built-in plants; experiment.plant takes any registered one
PROTOCOLS = ("static", "adaptive", "lv", "none")
#: the plant's initial values; ``[initial]`` also has one key per state of the protocol
INITIAL_KEYS = ("x", "d")
#: the random stream of each initial value (``[seed, index]``), as it has been since the first
#: experiment files: drawing a new key never changes another's draws
_STREAM = {"x": 0, "theta": 1, "z": 2, "d": 3, "alpha": 4, "b": 5}

_SCHEMA = {
    "experiment": {"name", "duration", "seed", "plant", "log_rate", "tolerance", "rtol", "atol", "method",
                   "physics_rate", "control_rate", "threads"},
    "dynamics": {"model", "eta0", "A", "B", "E", "positions"},
    "graph": {"leaders", "followers", "edges", "weights"} | SCHEDULE_KEYS,
    "disturbance": {"omega", "S"},
    "protocol": set(DESIGN_KEYS),            # and the parameters the protocol declares
    "initial": set(INITIAL_KEYS) | {"offset"},  # and the protocol's states
    "spacecraft": {"mass", "inertia", "max_thrust", "drag_area", "drag_coefficient", "attitude_hold"},
    "orbit": ORBIT_KEYS,
    **SECTIONS,                     # the real conditions (dacdr.faults.spec)
}
_REQUIRED_SECTIONS = ("experiment", "dynamics", "graph", "protocol")
#: the largest mean motion of the hill model (rad/s): an orbit of 6.3 ms, beyond any body's and
#: any normalised unit's (eta0 = 1), where 3 eta0^2 is still far from overflow
MAX_ETA0 = 1e3

_DEFAULT_INITIAL = {
    "x": {"uniform": [-10.0, 10.0]},
    "d": {"uniform": [-5.0, 5.0]},
}


def _table(doc, name, where="the experiment file", extra=(), owner=""):
    t = doc.get(name, {})
    if not isinstance(t, dict):
        raise ConfigError(f"[{name}] should be a table in {where}: got {_type_name(t)}")
    check_keys(t, _SCHEMA[name] | set(extra), name, owner=owner)
    return t


# ----------------------------------------------------------------------------- objects
@dataclass(frozen=True)
class Uniform:
    """``{ uniform = [lo, hi] }``: values drawn from the seed."""

    lo: float
    hi: float


@dataclass(frozen=True)
class ExperimentSection:
    name: str
    duration: float
    seed: int
    plant: str
    log_rate: float
    tolerance: float
    rtol: float
    atol: float
    method: str
    physics_rate: float
    control_rate: float
    threads: int | None = None       # the compiled step's threads; None: the free cores (dacdr.threads)
    #: a plant of your own as the file named it: "/abs/path/FILE.py:NAME" or "module:NAME" (the module
    #: that registers the plant NAME, imported when the file is read); None for a plant registered already
    plant_source: str | None = None


@dataclass(frozen=True)
class DynamicsSection:
    model: str
    eta0: float | None
    A: np.ndarray | None
    B: np.ndarray | None
    E: np.ndarray | None
    #: the entries of an agent's state x that a scene (Foxglove's, the video's) draws as its
    #: position, 1 to 3 of them (fewer: the rest at 0); Hill's model: its position, x[0:3]
    positions: tuple = (0, 1, 2)


@dataclass(frozen=True)
class GraphSection:
    leaders: tuple
    followers: tuple | None
    edges: tuple
    weights: tuple | None


@dataclass(frozen=True)
class DisturbanceSection:
    omega: tuple | None
    S: np.ndarray | None


@dataclass(frozen=True)
class ProtocolSection:
    """``[protocol]``: which protocol, the design's keys, and the protocol's parameters."""

    #: a built-in protocol (controllers.paper.BUILT_IN), or None for a class
    kind: str | None
    c: float
    mu: float
    P: np.ndarray | None
    lmi_margin: float
    #: a protocol of your own: "/abs/path/FILE.py:ClassName" or "module:ClassName" (controllers.custom)
    cls: str | None = None
    #: its declared parameters' values (every one, defaults filled), as plain data
    params: dict = field(default_factory=dict)
    #: the protocol's description (a controllers.Protocol subclass)
    protocol: type | None = field(default=None, repr=False, compare=False)

    @property
    def name(self) -> str:
        return self.protocol.name

    @property
    def observer(self):
        """``observer`` where the protocol has one (the paper's), else None."""
        return self.params.get("observer")


@dataclass(frozen=True)
class SpacecraftSection:
    mass: float
    inertia: tuple
    max_thrust: float
    drag_area: float | tuple = 1.0          # m^2, one for all or one per agent (ascending id): [orbit] drag
    drag_coefficient: float | tuple = 2.2
    attitude_hold: bool = True              # the attitude controller (reaction wheels) on the mujoco plant

    def ballistic(self, n_agents: int, mass) -> np.ndarray:
        """Each agent's ballistic coefficient Cd A / m (m^2/kg) with masses ``mass`` (n_agents,)."""
        area = np.broadcast_to(np.asarray(self.drag_area, float), (n_agents,))
        cd = np.broadcast_to(np.asarray(self.drag_coefficient, float), (n_agents,))
        return area * cd / np.broadcast_to(np.asarray(mass, float), (n_agents,))


@dataclass(frozen=True)
class Experiment:
    """A validated experiment; ``initial`` values are arrays or :class:`Uniform`."""

    experiment: ExperimentSection
    dynamics: DynamicsSection
    graph: GraphSection
    disturbance: DisturbanceSection
    protocol: ProtocolSection
    initial: dict
    spacecraft: SpacecraftSection
    doc: dict = field(repr=False)
    source: str = "<string>"
    #: the real conditions: noise, delay, loss, switching, thruster faults, mismatch, failing agents
    conditions: Conditions = field(default_factory=Conditions)
    #: ``[orbit]``: the exact relative motion on the mujoco plant (None: the linear Hill terms)
    orbit: OrbitSection | None = None
    #: ``initial.offset`` (6,): added to every agent's initial x when resolved (the formation's
    #: place in the Hill frame of the chief); None: none
    offset: np.ndarray | None = None
    #: the (dotted key, value) pairs put over the file (``--set``, a campaign's point), in order
    overrides: tuple = ()

    # ------------------------------------------------------------------ sizes
    def agent_ids(self) -> tuple[tuple, tuple]:
        """(leaders, followers), ascending id, as ``[graph]`` gives them (followers: those the
        edges name besides the leaders, where the list is not given), before any graph is built."""
        g = self.graph
        followers = g.followers if g.followers is not None else {k for e in g.edges for k in e} - set(g.leaders)
        return tuple(sorted(g.leaders)), tuple(sorted(followers))

    def sizes(self) -> tuple[int, int]:
        """(n, s): the state's and the disturbance's dimensions of ``[dynamics]``."""
        d = self.dims()
        return d["n"], d["s"]

    def dims(self) -> dict:
        """n, m, s: the state's, the input's and the disturbance's dimensions of ``[dynamics]``."""
        d = self.dynamics
        if d.model == "hill":
            return {"n": 6, "m": 3, "s": 2}
        return {"n": int(np.shape(d.A)[0]), "m": int(np.shape(d.B)[1]), "s": int(np.shape(d.E)[1])}

    def initial_shapes(self) -> dict:
        """The shape of each ``[initial]`` value: x, d and every state of the protocol."""
        return _initial_shapes(self.agent_ids(), self.dims(), self.protocol.protocol)

    # --------------------------------------------------------------- resolution
    def resolve(self, *, seed=None, duration=None, plant=None) -> "Experiment":
        """Draw every uniform initial value; return an experiment with explicit values only."""
        doc = copy.deepcopy(self.doc)
        exp = doc.setdefault("experiment", {})
        if seed is not None:
            exp["seed"] = int(seed)
        if duration is not None:
            exp["duration"] = float(duration)
        if plant is not None:
            exp["plant"] = plant
        base = parse_experiment(doc, source=self.source)
        given = dict(self.overrides)
        given.update({f"experiment.{k}": v for k, v in (("seed", seed), ("duration", duration), ("plant", plant))
                      if v is not None})
        e = base.experiment
        # write every default explicitly so the resolved file stands on its own
        doc["experiment"] = {"name": e.name, "duration": e.duration, "seed": e.seed, "plant": e.plant_source or e.plant,
                             "log_rate": e.log_rate, "tolerance": e.tolerance, "rtol": e.rtol, "atol": e.atol,
                             "method": e.method, "physics_rate": e.physics_rate, "control_rate": e.control_rate}
        if e.threads is not None:
            doc["experiment"]["threads"] = e.threads
        p = base.protocol
        prot = {"kind": p.kind} if p.cls is None else {"class": p.cls}
        prot.update({"c": p.c, "mu": p.mu, "lmi_margin": p.lmi_margin})
        if p.P is not None:
            prot["P"] = p.P.tolist()
        prot.update(p.params)
        doc["protocol"] = prot
        sc = base.spacecraft
        doc["spacecraft"] = {"mass": sc.mass, "inertia": list(sc.inertia), "max_thrust": sc.max_thrust,
                             "drag_area": _plain(sc.drag_area), "drag_coefficient": _plain(sc.drag_coefficient),
                             "attitude_hold": sc.attitude_hold}
        shapes = base.initial_shapes()
        init = {}
        for key, v in base.initial.items():
            if isinstance(v, Uniform):
                rng = np.random.default_rng(_stream(e.seed, key))  # one stream per key: independent draws
                v = rng.uniform(v.lo + 0.0, v.hi + 0.0, size=shapes[key])   # + 0.0: -0.0 is 0 here, as numpy wants
            elif np.ndim(v) == 0:
                v = np.full(shapes[key], float(v))         # one number for every follower and entry
            if key == "x" and base.offset is not None:
                v = np.asarray(v, float) + base.offset        # resolved: the offset is in x, not written again
            init[key] = np.asarray(v, float).tolist()
        doc["initial"] = init
        if base.orbit is not None:
            doc["orbit"] = base.orbit.to_doc()
        doc = {k: doc[k] for k in _SCHEMA if k in doc}
        return dataclasses.replace(parse_experiment(doc, source=self.source), overrides=tuple(given.items()))

    @property
    def resolved(self) -> bool:
        return not any(isinstance(v, Uniform) or np.ndim(v) == 0 for v in self.initial.values())

    def to_toml(self, *, header: str = "") -> str:
        return dumps_toml(self.doc, header=header)


# ----------------------------------------------------------------------------- parsing
def _protocol_class(t: dict, source: str) -> str | None:
    """``protocol.class``: "FILE.py:ClassName" (relative to the experiment file, made absolute)
    or "package.module:ClassName"; loaded and its description checked here."""
    if "class" not in t:
        return None
    v = t["class"]
    where, _, name = v.rpartition(":") if isinstance(v, str) else ("", "", "")
    if not where or not name.isidentifier():
        raise ConfigError(f"protocol.class should be 'FILE.py:ClassName' or 'package.module:ClassName': got {v!r:.80}")
    if where.endswith(".py"):
        where = _file_beside(where, source, "protocol.class")
    return f"{where}:{name}"


def _file_beside(where: str, source: str, key: str) -> str:
    """The file ``where`` that ``key`` names (relative to the experiment file ``source``'s folder),
    made absolute; a ConfigError where it is not there."""
    path = Path(where).expanduser()
    if not path.is_absolute() and source not in ("<string>", ""):
        path = Path(source).parent / path
    if not path.is_file():
        raise ConfigError(f"{key}: no file {shown(path)} (a relative path is taken from the experiment file's folder)")
    return str(path.resolve())




def parse_orbit(t: dict, eta0: float | None) -> OrbitSection | None:
    """Validate ``[orbit]`` (:class:`dacdr.orbit.OrbitSection`) (None when absent); ``eta0``: the hill model's mean motion (rad/s)."""
    if t is None:
        return None
    if not isinstance(t, dict):
        raise ConfigError(f"[orbit] should be a table: got {_type_name(t)}")
    check_keys(t, ORBIT_KEYS, "orbit")
    gravity = _string(t, "gravity", "orbit", "hill", choices=GRAVITY)
    mu = _number(t, "mu", "orbit", MU_EARTH, positive=True)
    e = _number(t, "eccentricity", "orbit", 0.0)
    if not 0.0 <= e < 1.0:
        raise ConfigError(f"orbit.eccentricity should be in [0, 1) (a closed orbit): got {e}")
    radius = _number(t, "radius", "orbit", R_EARTH, positive=True)
    j2 = _number(t, "j2", "orbit", J2_EARTH)
    density = scale_height = None
    if "drag" in t:
        dr = t["drag"]
        if not isinstance(dr, dict):
            raise ConfigError(f"orbit.drag should be a table {{ density = .., scale_height = .. }}: got {_type_name(dr)}")
        check_keys(dr, {"density", "scale_height"}, "orbit.drag", header=False)
        density = _number(dr, "density", "orbit.drag", required=True, nonneg=True)
        scale_height = _number(dr, "scale_height", "orbit.drag", required=True, positive=True)
    inclination = _number(t, "inclination", "orbit", 0.0)
    if not 0.0 <= inclination <= math.pi:
        raise ConfigError(f"orbit.inclination should be in [0, pi] rad: got {inclination:g} (the angles of [orbit] "
                          f"are in radians: {inclination:g} degrees is {math.radians(inclination):.6g} rad)")
    o = OrbitSection(gravity=gravity, mu=mu, eccentricity=e,
                     true_anomaly=_number(t, "true_anomaly", "orbit", 0.0),
                     inclination=inclination,
                     raan=_number(t, "raan", "orbit", 0.0), arg_perigee=_number(t, "arg_perigee", "orbit", 0.0),
                     j2=j2, radius=radius, density=density, scale_height=scale_height,
                     gravity_gradient_torque=_boolean(t, "gravity_gradient_torque", "orbit", True))
    if o.exact:
        if eta0 is None:
            raise ConfigError("[orbit] gravity = '{}' needs dynamics.model = 'hill' (the chief's semi-major axis "
                              "comes from dynamics.eta0)".format(gravity))
        a = o.semi_major_axis(eta0)
        perigee = a * (1.0 - e)
        if perigee <= radius:
            raise ConfigError(f"orbit: the chief's perigee a (1 - e) = {perigee:.6g} m is below orbit.radius = "
                              f"{radius:.6g} m (a = {a:.6g} m from dynamics.eta0 = {eta0:g} rad/s, e = {e:g}): "
                              "lower eta0 or the eccentricity")
    return o


def parse_experiment(doc: dict, *, source: str = "<string>") -> Experiment:
    """Validate a TOML document (a dict) into an :class:`Experiment`: its sections checked, then
    each parsed by its own function, in order (a protocol's ``[initial]`` states come from its
    declaration, so ``[initial]`` follows ``[protocol]``), then what spans sections."""
    _check_sections(doc, source)
    check_sizes(doc)
    experiment = _experiment_section(_table(doc, "experiment"), source)
    dynamics = _dynamics_section(_table(doc, "dynamics"))
    graph = _graph_section(_table(doc, "graph"))
    disturbance = _disturbance_section(_table(doc, "disturbance"))
    protocol, doc = _protocol_section(doc, source, graph)
    initial, offset = _initial_section(doc, protocol.protocol)
    spacecraft = _spacecraft_section(_table(doc, "spacecraft"))
    orbit = parse_orbit(doc.get("orbit"), dynamics.eta0 if dynamics.model == "hill" else None)
    conditions = parse_conditions(doc, leaders=graph.leaders, followers=graph.followers, edges=graph.edges,
                                  duration=experiment.duration)
    _check_conditions(experiment, dynamics, conditions)
    exp = Experiment(experiment=experiment, dynamics=dynamics, graph=graph, disturbance=disturbance,
                     protocol=protocol, initial=initial, spacecraft=spacecraft, doc=copy.deepcopy(doc), source=source,
                     offset=offset, conditions=conditions, orbit=orbit)
    _check_initial_shapes(exp)
    _check_per_agent(exp)
    return exp


def _check_sections(doc: dict, source: str) -> None:
    """An experiment (not a campaign), its sections known, the required ones there."""
    unknown = sorted(set(doc) - set(_SCHEMA))
    if is_campaign(doc):
        name = shown(source) if source not in ("<string>", "") else "this file"
        raise ConfigError(f"{name} is a campaign file (it has a [sweep] table), not an experiment: run it with "
                          f"dacdr sweep {name}")
    if unknown:
        raise ConfigError(f"unknown section [{unknown[0]}] ({did_you_mean(unknown[0], _SCHEMA)}known sections: "
                          f"{', '.join(_SCHEMA)})")
    for name in _REQUIRED_SECTIONS:
        if name not in doc:
            raise ConfigError(f"section [{name}] is missing")



def _plant(t: dict, source: str) -> tuple[str, str | None]:
    """``experiment.plant``: a registered plant's name, or a plant of your own as "FILE.py:NAME"
    (relative to the experiment file) or "package.module:NAME": the module that registers it
    (:func:`dacdr.plants.register`), imported here.  Returns (its name, the source made absolute or
    None)."""
    v = _string(t, "plant", "experiment", "mujoco")
    if ":" not in v:
        if v not in plant_names():
            raise ConfigError(f"experiment.plant should be {plant_forms()}: got {v!r}")
        return v, None
    where, _, name = v.rpartition(":")
    if where.endswith(".py"):
        where = _file_beside(where, source, "experiment.plant")
    before = set(plant_names())
    try:
        _import_plant_module(where)
    except ConfigError:
        raise
    except Exception as exc:                             # the user's module: what it raised, in one line
        hint = (f" (a file is named with its .py: '{where}.py:{name}', relative to the experiment file)"
                if isinstance(exc, ModuleNotFoundError) and exc.name == where else "")
        raise ConfigError(f"experiment.plant = {v!r}: importing {shown(where)} raised "
                          f"{type(exc).__name__}: {exc}{hint}") from None
    if name not in plant_names():
        new = sorted(set(plant_names()) - before)
        raise ConfigError(f"experiment.plant = {v!r}: {shown(where)} registers no plant {name!r} "
                          f"({'it registers ' + ', '.join(map(repr, new)) if new else 'it registers none'}; "
                          "dacdr.plants.register(NAME, 'module:Class'))")
    return name, f"{where}:{name}"


_PLANT_MODULES: set = set()          # the plant modules this process was told about (said once each)


def _import_plant_module(where: str) -> None:
    """Import the module that registers a plant of your own: a file (under its own name, its folder
    first on the path, so that its registration's ``"module:Class"`` finds it) or a module name."""
    import importlib
    import sys

    from controllers.custom import log
    if where not in sys.modules and where not in _PLANT_MODULES:
        log.info("running plant code from %s (it runs as Python with your permissions)", where)
        _PLANT_MODULES.add(where)
    if not where.endswith(".py"):
        importlib.import_module(where)
        return
    path = Path(where)
    folder = str(path.parent)
    if folder not in sys.path:
        sys.path.insert(0, folder)
    loaded = sys.modules.get(path.stem)
    if loaded is not None and Path(getattr(loaded, "__file__", "") or "").resolve() != path:
        raise ConfigError(f"experiment.plant: a module {path.stem!r} from another file is imported already "
                          f"({shown(getattr(loaded, '__file__', '?'))}): name the file differently")
    importlib.import_module(path.stem)


def _experiment_section(t: dict, source: str) -> ExperimentSection:
    """``[experiment]``: name (the file's stem by default), duration, seed, plant, rates, tolerances."""
    default_name = Path(source).stem if source not in ("<string>", "") else "experiment"
    physics_rate = _number(t, "physics_rate", "experiment", 1000.0, positive=True)
    plant, plant_source = _plant(t, source)
    experiment = ExperimentSection(
        name=_string(t, "name", "experiment", default_name),
        duration=_number(t, "duration", "experiment", 40.0, positive=True),
        seed=_integer(t, "seed", "experiment", 0, nonneg=True),
        plant=plant, plant_source=plant_source,
        log_rate=_number(t, "log_rate", "experiment", 100.0, positive=True),
        tolerance=_number(t, "tolerance", "experiment", 1e-3, positive=True),
        rtol=_number(t, "rtol", "experiment", 1e-8, positive=True),
        atol=_number(t, "atol", "experiment", 1e-10, positive=True),
        method=_string(t, "method", "experiment", "Radau", choices=("Radau", "BDF")),
        physics_rate=physics_rate,
        control_rate=_number(t, "control_rate", "experiment", physics_rate, positive=True),
        threads=_threads(t),
    )
    if not experiment.name or any(ch in experiment.name for ch in "/\\\0"):
        raise ConfigError(f"experiment.name should be a non-empty name without slashes: got {experiment.name!r}")
    return experiment


def _threads(t: dict) -> int | None:
    """``[experiment] threads``: 1 to numba's NUMBA_NUM_THREADS, or absent (the free cores)."""
    n = _integer(t, "threads", "experiment", None)
    if n is not None:
        from dacdr.threads import check
        check(n, "experiment.threads")
    return n


def _dynamics_section(t: dict) -> DynamicsSection:
    """``[dynamics]``: the hill model (eta0) or matrices A, B, E."""
    model = _string(t, "model", "dynamics", "hill", choices=("hill", "matrices"))
    if model == "hill":
        extra = sorted({"A", "B", "E"} & set(t))
        if extra:
            raise ConfigError(f"dynamics.{extra[0]} is only used with model = \"matrices\"; the hill model builds A, B, E")
        if "positions" in t:
            raise ConfigError("dynamics.positions is only used with model = \"matrices\"; in the hill model an "
                              "agent's position is x[0:3]")
        eta0 = _number(t, "eta0", "dynamics", 0.001, positive=True)
        if eta0 > MAX_ETA0:
            raise ConfigError(f"dynamics.eta0 should be a mean motion of at most {MAX_ETA0:g} rad/s (an orbit of "
                              f"{2 * math.pi / MAX_ETA0:.3g} s; the Hill model's A holds 3 eta0^2): got {eta0:g}")
        dynamics = DynamicsSection(model, eta0, None, None, None)
    else:
        if "eta0" in t:
            raise ConfigError("dynamics.eta0 is only used with model = \"hill\"")
        mats = {}
        for key in ("A", "B", "E"):
            if key not in t:
                raise ConfigError(f"dynamics.{key} is missing (model = \"matrices\" needs A, B and E)")
            mats[key] = _array(t[key], f"dynamics.{key}", ndim=2)
        n = mats["A"].shape[0]
        dynamics = DynamicsSection(model, None, mats["A"], mats["B"], mats["E"],
                                   _positions(t["positions"], n) if "positions" in t else tuple(range(min(3, n))))
    return dynamics


def _positions(v, n: int) -> tuple:
    """``dynamics.positions``: 1 to 3 distinct entries of a state of n."""
    if not isinstance(v, list) or not 1 <= len(v) <= 3 or any(not is_integer(j) for j in v):
        raise ConfigError(f"dynamics.positions should be a list of 1 to 3 entries of the state x (integers from 0, "
                          f"the entries drawn as an agent's x, y, z): got {v!r:.80}")
    bad = [j for j in v if not 0 <= j < n]
    if bad:
        raise ConfigError(f"dynamics.positions names entry {bad[0]} of a state of {n} (A is {n} x {n}: entries 0 "
                          f"to {n - 1})")
    if len(set(v)) < len(v):
        raise ConfigError(f"dynamics.positions names an entry twice: got {v}")
    return tuple(int(j) for j in v)


def _graph_section(t: dict) -> GraphSection:
    """``[graph]``: leaders, followers, edges [receiver, sender], weights."""
    if "leaders" not in t:
        raise ConfigError("graph.leaders is missing")
    if "edges" not in t:
        raise ConfigError("graph.edges is missing")
    leaders = _int_list(t["leaders"], "graph.leaders")
    followers = _int_list(t["followers"], "graph.followers") if "followers" in t else None
    edges = t["edges"]
    if not isinstance(edges, list) or not all(
            isinstance(e, list) and len(e) == 2 and all(is_integer(k) for k in e)
            for e in edges):
        raise ConfigError(f"graph.edges should be a list of [receiver, sender] integer pairs: got {edges!r:.80}")
    if any(k < 0 for e in edges for k in e):
        raise ConfigError("graph.edges has negative agent ids")
    weights = None
    if "weights" in t:
        w = t["weights"]
        if not isinstance(w, list) or any(not is_number(x) for x in w):
            raise ConfigError(f"graph.weights should be a list of numbers: got {w!r:.80}")
        weights = tuple(float(x) for x in w)
    graph = GraphSection(tuple(leaders), None if followers is None else tuple(followers),
                         tuple(tuple(e) for e in edges), weights)
    return graph


def _disturbance_section(t: dict) -> DisturbanceSection:
    """``[disturbance]``: one frequency (omega) or one matrix (S) per follower."""
    if "omega" in t and "S" in t:
        raise ConfigError("give either disturbance.omega or disturbance.S, not both")
    if "omega" in t:
        om = t["omega"]
        if not isinstance(om, list) or any(not is_number(x) for x in om):
            raise ConfigError(f"disturbance.omega should be a list of numbers (rad/s): got {om!r:.80}")
        bad = [i for i, x in enumerate(om) if not math.isfinite(x)]
        if bad:
            raise ConfigError(f"disturbance.omega should be finite (rad/s, one per follower): entry {bad[0]} is "
                              f"{om[bad[0]]}")
        disturbance = DisturbanceSection(tuple(float(x) for x in om), None)
    elif "S" in t:
        disturbance = DisturbanceSection(None, _array(t["S"], "disturbance.S", ndim=3,
                                                      what="one s x s exosystem matrix per follower: (N, s, s)"))
    else:
        raise ConfigError("[disturbance] needs omega (one frequency per follower) or S (one matrix per follower)")
    return disturbance


def _initial_section(doc: dict, decl) -> tuple:
    """(every agent's initial value by key: the plant's and the protocol's states, ``initial.offset``)."""
    states = (f", and the states of protocol {decl.name!r}: {', '.join(decl.states)}" if decl.states else
              f"; protocol {decl.name!r} has no states")
    t = _table(doc, "initial", extra=decl.states, owner=f" (known keys of [initial]: the plant's "
                                                      f"{', '.join(INITIAL_KEYS)} and offset{states})")
    initial = {}
    for key in INITIAL_KEYS + tuple(decl.states):
        default = _DEFAULT_INITIAL[key] if key in _DEFAULT_INITIAL else decl.states[key].initial
        v = t.get(key, default)
        if isinstance(v, dict):
            if set(v) != {"uniform"}:
                raise ConfigError(f"initial.{key} should be {{ uniform = [lo, hi] }} or explicit values: got keys {sorted(v)}")
            r = v["uniform"]
            if (not isinstance(r, list) or len(r) != 2
                    or any(not is_number(x) for x in r)):
                raise ConfigError(f"initial.{key}.uniform should be [lo, hi] (two numbers): got {r!r:.60}")
            lo, hi = float(r[0]), float(r[1])
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ConfigError(f"initial.{key}.uniform should be finite: got {r}")
            if lo > hi:
                raise ConfigError(f"initial.{key}.uniform has lo > hi: got [{lo}, {hi}]")
            initial[key] = Uniform(lo, hi)
        elif not isinstance(v, list):
            if not is_number(v):
                raise ConfigError(f"initial.{key} should be a number (for every agent and entry), a list of every "
                                  f"agent's values or {{ uniform = [lo, hi] }}: got {_type_name(v)} ({v!r:.60})")
            initial[key] = _number({key: v}, key, "initial")          # one number for every agent and entry
        else:
            scalar = key in decl.states and decl.states[key].size is None
            initial[key] = _array(v, f"initial.{key}", ndim=1 if scalar else 2,
                                  what="one value for every follower" if scalar else
                                  f"a row of {key}'s entries for every {'agent' if key == 'x' else 'follower'}")
    offset = _array(t["offset"], "initial.offset", shape=(6,)) if "offset" in t else None
    return initial, offset


def changed(section, default, keys=None) -> list:
    """The fields of the dataclass ``section`` (those named in ``keys``, else all, in order) whose
    values are not ``default``'s (numbers, tuples of them, None)."""
    names = keys if keys is not None else [f.name for f in dataclasses.fields(section)]
    return [k for k in names if not np.array_equal(np.asarray(getattr(section, k), dtype=object),
                                                   np.asarray(getattr(default, k), dtype=object))]


def spacecraft_set(sc: SpacecraftSection) -> list:
    """The keys of ``[spacecraft]`` whose values are not the defaults, in the section's order."""
    return changed(sc, _spacecraft_section({}))


def _spacecraft_section(t: dict) -> SpacecraftSection:
    """``[spacecraft]``: mass, inertia (a rigid body's), thrust, drag, attitude hold."""
    inertia = t.get("inertia", [0.1, 0.1, 0.1])
    inertia = _array(inertia, "spacecraft.inertia", shape=(3,))
    if np.any(inertia <= 0):
        raise ConfigError(f"spacecraft.inertia should be > 0 (kg m^2): got {inertia.tolist()}")
    for c, (a, b) in enumerate(((1, 2), (0, 2), (0, 1))):
        if inertia[a] + inertia[b] < inertia[c]:      # MuJoCo's test of a rigid body's principal moments
            names = ("Ixx", "Iyy", "Izz")
            raise ConfigError(f"spacecraft.inertia {inertia.tolist()} is no rigid body's: principal moments must "
                              f"satisfy the triangle inequality, but {names[a]} + {names[b]} = "
                              f"{inertia[a] + inertia[b]:g} < {names[c]} = {inertia[c]:g}")
    spacecraft = SpacecraftSection(
        mass=_number(t, "mass", "spacecraft", 1.0, positive=True),
        inertia=tuple(inertia.tolist()),
        max_thrust=_number(t, "max_thrust", "spacecraft", 1000.0, positive=True),
        drag_area=_per_agent(t, "drag_area", 1.0),
        drag_coefficient=_per_agent(t, "drag_coefficient", 2.2),
        attitude_hold=_boolean(t, "attitude_hold", "spacecraft", True),
    )
    return spacecraft


def _check_conditions(experiment: ExperimentSection, dynamics: DynamicsSection, conditions: Conditions) -> None:
    """Real conditions only on a plant that takes them; ``mismatch.eta0`` only on the hill model."""
    if not _PLANTS[experiment.plant].conditions and not conditions.ideal:
        takers = " or ".join(repr(k) for k, p in _PLANTS.items() if p.conditions)
        raise ConfigError(f"experiment.plant = {experiment.plant!r} is the ideal continuous-time reference and takes no "
                          f"real conditions; got {', '.join(conditions.given)}: run them on {takers}")
    if conditions.mismatch is not None and conditions.mismatch.eta0 != 0.0 and dynamics.model != "hill":
        raise ConfigError("mismatch.eta0 offsets the orbit rate of the hill model: it needs dynamics.model = 'hill'")


def _plain(v):
    return list(v) if isinstance(v, tuple) else v


def _per_agent(t, key, default):
    """A number >= 0, or a list of them (one per agent, ascending id; its length is checked later)."""
    if key not in t:
        return default
    v = t[key]
    if isinstance(v, list):
        if not v or any(not is_number(x) for x in v):
            raise ConfigError(f"spacecraft.{key} should be a number or a list of numbers (one per agent): got {v!r:.80}")
        bad = [i for i, x in enumerate(v) if not (math.isfinite(x) and x >= 0)]
        if bad:
            raise ConfigError(f"spacecraft.{key} should be >= 0: got {v[bad[0]]} (entry {bad[0]})")
        return tuple(float(x) for x in v)
    return _number(t, key, "spacecraft", default, nonneg=True)


def _check_per_agent(exp: Experiment) -> None:
    sc = exp.spacecraft
    lists = [k for k in ("drag_area", "drag_coefficient") if isinstance(getattr(sc, k), tuple)]
    if not lists:
        return
    agents = tuple(sorted(sum(exp.agent_ids(), ())))
    for key in lists:
        n = len(getattr(sc, key))
        if n != len(agents):
            raise ConfigError(f"spacecraft.{key} has the wrong length; expected {len(agents)} (one per agent "
                              f"{list(agents)}, ascending id), got {n}")


def _int_list(v, key):
    if not isinstance(v, list) or any(not is_integer(x) for x in v):
        raise ConfigError(f"{key} should be a list of integer agent ids: got {v!r:.80}")
    if any(x < 0 for x in v):
        raise ConfigError(f"{key} has negative agent ids: {v}")
    return v


def _check_initial_shapes(exp: Experiment) -> None:
    """Explicit initial values must fit the graph, the model and the protocol's states."""
    explicit = {k: v for k, v in exp.initial.items() if not isinstance(v, Uniform) and np.ndim(v) > 0}
    if not explicit:
        return
    shapes = exp.initial_shapes()
    what = {"x": "one row of n per agent, ascending id, leaders included", "d": "one row of s per follower"}
    for key, v in explicit.items():
        if v.shape != shapes[key]:
            desc = what.get(key) or ("one number per follower" if len(shapes[key]) == 1 else
                                     f"one row of {shapes[key][1]} per follower")
            raise ConfigError(f"initial.{key} has the wrong shape; expected {shapes[key]} ({desc}), got {v.shape}")


def _stream(seed: int, key: str):
    """The random stream of ``[initial] key``: its historical index, or one keyed by its name."""
    if key in _STREAM:
        return [seed, _STREAM[key]]
    return np.random.SeedSequence([seed, 100, zlib.crc32(key.encode())])


def _initial_shapes(ids, dims: dict, decl) -> dict:
    leaders, followers = ids
    N, n, s = len(followers), dims["n"], dims["s"]
    out = {"x": (len(leaders) + N, n), "d": (N, s)}
    for name, st in decl.states.items():
        out[name] = (N,) + st.shape(dims)
    return out


def class_said(cls: str, msg: str) -> str:
    """``msg`` about the protocol of your own ``cls`` (``"FILE.py:Class"``), where it is said
    once: as it is where it begins with the protocol's label (``protocol 'name' (file.py)``), any
    other after the key that names the class (its file shown as paths are,
    :func:`dacdr.assets.shown_class`)."""
    return msg if msg.startswith("protocol '") else f"protocol.class = {shown_class(cls)!r}: {msg}"


def _protocol_section(doc: dict, source: str, graph) -> tuple[ProtocolSection, dict]:
    """``[protocol]``: the protocol (a built-in kind or a class), the design's keys, and every
    parameter the protocol declares, validated (type, shape, per-agent length, range); and the
    document (a legacy resolved file's without what its protocol does not have)."""
    raw = doc.get("protocol", {})
    if not isinstance(raw, dict):
        raise ConfigError(f"[protocol] should be a table in the experiment file: got {_type_name(raw)}")
    if "kind" in raw and "class" in raw:
        raise ConfigError("give protocol.kind (a built-in protocol) or protocol.class (a protocol of your own), "
                          "not both")
    if "kind" not in raw and "class" not in raw:
        raise ConfigError(f"protocol.kind is missing (one of {', '.join(PROTOCOLS)}, or protocol.class for a "
                          "protocol of your own)")
    cls = _protocol_class(raw, source)
    kind = None
    if cls is None:
        kind = _string(raw, "kind", "protocol", choices=PROTOCOLS)
    try:
        decl = load_protocol(kind, cls)
    except ProtocolError as exc:
        if cls is None:
            raise ConfigError(str(exc)) from None
        file = cls.rpartition(":")[0]                   # said as the file is shown, not the installed path
        raise ConfigError(class_said(cls, str(exc).replace(file, shown(file)))) from None
    if "class" not in raw and _LEGACY_PROTOCOL <= set(raw):
        doc = _legacy(copy.deepcopy(doc), decl)
    has = f"has the parameters {', '.join(decl.params)}, beside" if decl.params else "has no parameters but"
    t = _table(doc, "protocol", extra=decl.params,
               owner=f" (protocol {decl.name!r} {has} the design's c, mu, P and lmi_margin)")
    ids = (tuple(sorted(graph.leaders)), tuple(sorted(graph.followers if graph.followers is not None else
                                                     {k for e in graph.edges for k in e} - set(graph.leaders))))
    dims = _dims(doc)
    params = {}
    for name, prm in decl.params.items():
        key = f"protocol.{name}"
        if name not in t:
            if prm.required:
                raise ConfigError(f"{key} is missing: protocol {decl.name!r} needs it ({prm.describe()})")
            value = prm.default
            params[name] = list(value) if isinstance(value, tuple) else value
            continue
        try:
            params[name] = prm.parse(t[name], key, followers=ids[1], dims=dims)
        except ProtocolError as exc:
            raise ConfigError(str(exc)) from None
    return ProtocolSection(
        kind=kind,
        c=_number(t, "c", "protocol", 1.0, positive=True),
        mu=_number(t, "mu", "protocol", 1.0, positive=True),
        P=_array(t["P"], "protocol.P", ndim=2) if "P" in t else None,
        lmi_margin=_number(t, "lmi_margin", "protocol", 1e-2, positive=True),
        cls=cls, params=params, protocol=decl), doc


def _legacy(doc: dict, decl) -> dict:
    """A resolved file of an earlier dacdr (every protocol key of the time written into
    [protocol], all four controller states into [initial]): without the keys and states its
    protocol does not have, said in one warning line."""
    import warnings
    raw = doc["protocol"]
    drop = sorted(k for k in raw if k not in DESIGN_KEYS and k not in decl.params)
    init = doc.get("initial", {})
    drop_init = [k for k in _LEGACY_STATES if k in init and k not in decl.states]
    if drop or drop_init:
        warnings.warn(f"read as a resolved file of an earlier dacdr: dropped "
                      f"{', '.join([f'protocol.{k}' for k in drop] + [f'initial.{k}' for k in drop_init])}, "
                      f"which protocol {decl.name!r} does not have", LegacyConfigWarning, stacklevel=4)
    doc["protocol"] = {k: v for k, v in raw.items() if k not in drop}
    if drop_init:
        doc["initial"] = {k: v for k, v in init.items() if k not in drop_init}
    return doc


def _dims(doc: dict) -> dict:
    """n, m, s from the raw ``[dynamics]`` (already validated by the caller)."""
    d = doc.get("dynamics", {})
    if d.get("model", "hill") == "hill":
        return {"n": 6, "m": 3, "s": 2}
    return {"n": int(np.shape(d["A"])[0]), "m": int(np.shape(d["B"])[1]), "s": int(np.shape(d["E"])[1])}


def load_experiment(path, overrides=()) -> Experiment:
    """Read and validate an experiment file, with ``overrides`` ((dotted key, value) pairs, as
    ``--set`` gives them: :mod:`dacdr.overrides`) put in first."""
    doc = load_toml(path)
    if overrides:
        from dacdr.overrides import apply_overrides
        doc = apply_overrides(doc, overrides)
    return dataclasses.replace(parse_experiment(doc, source=str(path)), overrides=tuple(overrides))


def loads_experiment(text: str, *, source: str = "<string>") -> Experiment:
    return parse_experiment(loads_toml(text, source=source), source=source)
