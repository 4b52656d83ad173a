"""A campaign file: parameter sweeps and Monte Carlo over an experiment, parsed and expanded.

.. code-block:: toml

    [sweep]
    experiment = "paper/case2"    # a file (relative to this one) or a shipped name
    seed = 0                      # the campaign's master seed
    seeds = 8                     # replicates per point, or an explicit list of run seeds
    sampler = "grid"              # grid | random | lhs | sobol (scipy.stats.qmc)
    n = 64                        # points, for random / lhs / sobol
    timeout = 600.0               # s of wall time a run may take (optional)
    [sweep.set]                   # overrides for every run
    "experiment.duration" = 20.0
    [sweep.grid]                  # sampler = grid: the product of these lists
    "protocol.sigma" = [0.0, 0.5, 1.0]
    [sweep.ranges]                # random / lhs / sobol: [lo, hi] per key
    "network.delay" = [0.0, 0.05]

Keys are the dotted keys of ``--set`` (:mod:`dacdr.overrides`).  A grid is the product of its
lists, its keys taken in sorted order; no grid at all (``seeds = 100`` alone) is one point, the
experiment with ``[sweep.set]``: the plainest Monte Carlo.  Random, lhs and sobol draw ``n``
points in the box of the ranges (keys in sorted order) from the master seed, so that a point's
index, and with it its runs' seeds, do not depend on the order of the keys in the file.
Replicate r of point p has the run seed ``SeedSequence([seed, p, r])`` (63 bits): independent of
the backend, the worker count and the order of completion, and two campaigns of different master
seeds share none.  A run's id is a hash of its canonical resolved configuration (the experiment
with every draw explicit, ``json`` with sorted keys): independent of key order, and an identical
run is run once.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dacdr.assets import shown, suggested
from dacdr.errors import ConfigError
from dacdr.overrides import apply_overrides, check_key
from dacdr.readers import check_keys, is_integer, is_number, integer, number, string, type_name
from dacdr.tomlio import dumps_toml, load_toml

__all__ = ["Campaign", "RunSpec", "load_campaign_file", "SAMPLERS", "MAX_RUNS", "SamplerWarning", "canonical_hash",
           "designed_runs"]

SAMPLERS = ("grid", "random", "lhs", "sobol")
#: the most runs one campaign may have (its runs are expanded and checked before anything runs)
MAX_RUNS = 100_000
_KEYS = {"experiment", "seed", "seeds", "sampler", "n", "timeout", "set", "grid", "ranges"}


class SamplerWarning(UserWarning):
    """A sampler asked for something it does not do well (Sobol with a count not a power of 2)."""


def canonical_hash(obj) -> str:
    """sha256 (24 hex digits) of ``obj`` as JSON with sorted keys (floats in their shortest
    round-trip form): the same for the same content whatever the order of its keys."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: replicate ``replicate`` of point ``point``."""

    run_id: str
    point: int
    replicate: int
    seed: int
    values: dict            # swept key -> value at this point
    toml: str               # the resolved experiment (every draw explicit)


@dataclass(frozen=True)
class Campaign:
    """A validated campaign file."""

    path: Path
    experiment_path: Path
    base: dict              # the experiment file's TOML document
    seed: int
    seeds: int | tuple
    sampler: str
    n: int | None
    set: dict
    grid: dict
    ranges: dict
    timeout: float | None

    # ------------------------------------------------------------------ points
    @property
    def keys(self) -> list[str]:
        """The swept keys, sorted."""
        return sorted(self.grid if self.sampler == "grid" else self.ranges)

    def points(self) -> list[dict]:
        """The campaign's points: swept key -> value, in point order."""
        keys = self.keys
        if self.sampler == "grid":
            return [dict(zip(keys, combo)) for combo in itertools.product(*(self.grid[k] for k in keys))]
        from scipy.stats import qmc
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 1 + SAMPLERS.index(self.sampler)]))
        d = len(keys)
        if self.sampler == "random":
            unit = rng.random((self.n, d))
        elif self.sampler == "lhs":
            unit = qmc.LatinHypercube(d=d, seed=rng).random(self.n)
        else:
            if self.n & (self.n - 1):
                warnings.warn(f"sweep.sampler = 'sobol' with n = {self.n}: Sobol points are balanced only for a "
                              f"power of 2 (such as {1 << (self.n.bit_length() - 1)} or {1 << self.n.bit_length()})",
                              SamplerWarning, stacklevel=2)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)       # said above, in one line of ours
                unit = qmc.Sobol(d=d, scramble=True, seed=rng).random(self.n)
        lo = np.array([self.ranges[k][0] for k in keys])
        hi = np.array([self.ranges[k][1] for k in keys])
        vals = lo + unit * (hi - lo)
        return [{k: float(v) for k, v in zip(keys, row)} for row in vals]

    def run_seeds(self, point: int) -> list[int]:
        """The run seeds of a point's replicates."""
        if isinstance(self.seeds, tuple):
            return list(self.seeds)
        return [int(np.random.SeedSequence([self.seed, point, r]).generate_state(1, np.uint64)[0] >> np.uint64(1))
                for r in range(self.seeds)]

    def runs(self, each=None) -> list[RunSpec]:
        """Every run, each checked as an experiment file would be (naming the key of a bad
        override) and resolved; in (point, replicate) order.  ``each(resolved, run)``: called with
        every run's resolved :class:`~dacdr.config.Experiment` as it is made."""
        from dacdr.config import parse_experiment
        base_set = list(self.set.items())
        out = []
        source = str(self.experiment_path)
        for p, values in enumerate(self.points()):
            where = "sweep." + ("grid" if self.sampler == "grid" else "ranges")
            doc = apply_overrides(self.base, base_set, "sweep.set", base=self.path.parent)
            doc = apply_overrides(doc, list(values.items()), where, base=self.path.parent)
            try:
                exp = parse_experiment(doc, source=source)
            except ConfigError as exc:
                raise ConfigError(self._why_not(p, values, exc)) from None
            for r, seed in enumerate(self.run_seeds(p)):
                resolved = exp.resolve(seed=seed)
                out.append(RunSpec(canonical_hash(resolved.doc), p, r, seed, dict(values),
                                   resolved.to_toml(header=f"campaign {self.path.name}: point {p}, replicate {r}")))
                if each is not None:
                    each(resolved, out[-1])
        return out

    def _why_not(self, p: int, values: dict, exc: ConfigError) -> str:
        """Why point ``p`` is no valid experiment, blamed where the fault is: the experiment file
        itself, or ``sweep.set`` (every point fails alike), or else the point's values."""
        from dacdr.config import parse_experiment
        from dacdr.readers import names_unknown_key

        def fails(doc) -> bool:
            try:
                parse_experiment(doc, source=str(self.experiment_path))
            except ConfigError as other:
                return str(other) == str(exc)
            return False
        if fails(self.base):
            return f"sweep.experiment: {shown(self.experiment_path)} is no valid experiment: {exc}"
        with_set = apply_overrides(self.base, list(self.set.items()), "sweep.set", base=self.path.parent)
        if self.set and fails(with_set):
            return f"sweep.set makes no valid experiment (at every point): {exc}"
        where = "sweep." + ("grid" if self.sampler == "grid" else "ranges")
        for k, v in values.items():            # one key of the point alone: the key itself, or its value
            if fails(apply_overrides(with_set, [(k, v)], where, base=self.path.parent)):
                if names_unknown_key(exc, k):
                    return f"{where} names a key the experiment has not: {exc}"
                return f"{where}: {k} = {v!r} makes no valid experiment: {exc}"
        at = ", ".join(f"{k} = {v!r}" for k, v in values.items())
        return f"sweep: point {p} ({at}) is no valid experiment: {exc}"

    # ------------------------------------------------------------------ identity
    def resolved(self) -> dict:
        """The campaign with every default explicit and the experiment it sweeps in full."""
        return {"sweep": {"experiment": shown(self.experiment_path), "seed": self.seed,
                          "seeds": list(self.seeds) if isinstance(self.seeds, tuple) else self.seeds,
                          "sampler": self.sampler, **({"n": self.n} if self.n is not None else {}),
                          **({"timeout": self.timeout} if self.timeout is not None else {}),
                          "set": dict(self.set), "grid": {k: list(v) for k, v in self.grid.items()},
                          "ranges": {k: list(v) for k, v in self.ranges.items()}},
                "experiment": copy.deepcopy(self.base)}

    @property
    def hash(self) -> str:
        """Of :meth:`resolved` without the experiment's path: its content counts, not where it is
        or the order of its keys."""
        r = self.resolved()
        r["sweep"].pop("experiment")
        return canonical_hash(r)

    def to_toml(self, keep: str = "logs") -> str:
        """``campaign.toml``: :meth:`resolved` and its hash, and what its runs keep (``--keep``,
        which a resume keeps too)."""
        import tomli_w
        return (f"# the resolved campaign of {shown(self.path)}\n# hash = {self.hash}\n# keep = {keep}\n\n"
                + tomli_w.dumps(self.resolved()))


def designed_runs(campaign: Campaign) -> tuple[list[RunSpec], int]:
    """:meth:`Campaign.runs`, every run's design and its protocol's own checks made too (Theorem 1's
    bound, Lemma 4, ...), as the run makes them before it starts (:func:`dacdr.assembly.build_design`,
    :func:`~dacdr.assembly.protocol_checks`; the protocol's equations are not compiled): one design
    for each distinct model, graph, disturbance, duration and design keys of ``[protocol]``.
    Raises ConfigError naming the first run that fails, its point's values and why; returns the
    runs and the count of designs made."""
    from controllers.protocol import DESIGN_KEYS
    from dacdr.assembly import build_design, build_schedule, protocol_checks
    from dacdr.errors import DacdrError
    made: dict = {}

    def check(exp, run):
        doc = exp.doc
        key = canonical_hash({**{k: doc.get(k) for k in ("dynamics", "graph", "disturbance")},
                              "duration": doc["experiment"].get("duration"),      # (a switching schedule's)
                              "protocol": {k: doc["protocol"].get(k) for k in sorted(DESIGN_KEYS)}})
        try:
            if key not in made:
                schedule = build_schedule(exp)
                made[key] = (schedule, build_design(exp, schedule))
            schedule, (graph, _, _, des) = made[key]
            protocol_checks(exp, graph, des, schedule)
        except DacdrError as exc:
            at = ", ".join(f"{k} = {v!r}" for k, v in run.values.items())
            raise ConfigError(f"sweep: point {run.point}{f' ({at})' if at else ''}, replicate {run.replicate}: "
                              f"{exc}") from None
    return campaign.runs(each=check), len(made)


# ----------------------------------------------------------------------------- parsing
def _values_table(t, where) -> dict:
    if not isinstance(t, dict):
        raise ConfigError(f"[{where}] should be a table of \"dotted.key\" = value: got {type_name(t)}")
    for k, v in t.items():
        if isinstance(v, dict) and v and "." not in k:   # protocol.rho = [...] unquoted: TOML's nested tables
            dotted = k
            while isinstance(v, dict) and v:
                first = next(iter(v))
                dotted, v = f"{dotted}.{first}", v[first]
            raise ConfigError(f"{where}: {dotted} = ... is read by TOML as a table of tables; a swept key is one "
                              f"quoted key: \"{dotted}\" = ...")
        check_key(k, where)
    return dict(t)


def load_campaign_file(path) -> Campaign:
    """Read and validate a campaign file (its experiment loaded, every run checked later by
    :meth:`Campaign.runs`)."""
    from dacdr.assets import find_experiment
    path = Path(path)
    doc = load_toml(path)
    if "sweep" not in doc or not isinstance(doc["sweep"], dict):
        raise ConfigError(f"{shown(path)} has no [sweep] table, so it is no campaign file: an experiment file runs "
                          f"with dacdr run {shown(path)}")
    unknown = sorted(set(doc) - {"sweep"})
    if unknown:
        raise ConfigError(f"unknown section [{unknown[0]}] in a campaign file (it holds [sweep] and its tables)")
    t = doc["sweep"]
    dotted = sorted(k for k in t if k not in _KEYS and "." in k)
    if dotted:                                   # "experiment.duration" = 5.0 written under [sweep] itself
        raise ConfigError(f"[sweep] has the key \"{dotted[0]}\", which is none of its own: a key set for every run "
                          "goes under [sweep.set], a swept one under [sweep.grid] or [sweep.ranges]")
    check_keys(t, _KEYS, "sweep")
    name = string(t, "experiment", "sweep")
    if name is None:
        raise ConfigError("sweep.experiment is missing (an experiment file, relative to this one, or a shipped name)")
    cand = (path.parent / name)
    exp_path = cand if cand.is_file() else find_experiment(name)
    if not Path(exp_path).is_file():
        raise ConfigError(f"sweep.experiment = {name!r}: no such file beside {shown(path)} and no shipped experiment "
                          f"of that name{suggested(name)}")
    base = load_toml(exp_path)
    seed = integer(t, "seed", "sweep", 0, nonneg=True)
    seeds = t.get("seeds", 1)
    if isinstance(seeds, list):
        if not seeds or any(not is_integer(s) or s < 0 for s in seeds):
            raise ConfigError(f"sweep.seeds should be a count or a non-empty list of run seeds (integers >= 0): got "
                              f"{seeds!r:.60}")
        if len(set(seeds)) != len(seeds):
            raise ConfigError(f"sweep.seeds lists a seed twice: {seeds!r:.60}")
        seeds = tuple(seeds)
    else:
        seeds = integer(t, "seeds", "sweep", 1)
        if seeds < 1:
            raise ConfigError(f"sweep.seeds should be >= 1 (replicates per point): got {seeds}")
    sampler = string(t, "sampler", "sweep", "grid", choices=SAMPLERS)
    grid = _values_table(t.get("grid", {}), "sweep.grid")
    ranges = _values_table(t.get("ranges", {}), "sweep.ranges")
    sets = _values_table(t.get("set", {}), "sweep.set")
    n = integer(t, "n", "sweep", None)
    if sampler == "grid":
        if ranges:
            raise ConfigError(f"sweep.ranges ({next(iter(ranges))}) is for sampler random, lhs or sobol; sampler = "
                              "'grid' takes the lists of sweep.grid")
        if n is not None:
            raise ConfigError("sweep.n is the number of points of sampler random, lhs or sobol; a grid has the product "
                              "of its lists")
        for k, v in grid.items():
            if not isinstance(v, list) or not v:
                raise ConfigError(f"sweep.grid.\"{k}\" should be a non-empty list of values: got {v!r:.60}")
            said = [json.dumps(x, sort_keys=True, default=str) for x in v]
            twice = next((x for x, w in zip(v, said) if said.count(w) > 1), None)
            if twice is not None:
                raise ConfigError(f"sweep.grid.\"{k}\" lists {twice!r:.40} twice: each value is a point of its own, "
                                  "with its own seeds; more runs of a point are sweep.seeds")
    else:
        if grid:
            raise ConfigError(f"sweep.grid ({next(iter(grid))}) is for sampler = 'grid'; sampler = '{sampler}' draws "
                              "from sweep.ranges")
        if n is None:
            raise ConfigError(f"sweep.n is missing: sampler = '{sampler}' needs the number of points")
        if n < 1:
            raise ConfigError(f"sweep.n should be >= 1: got {n}")
        if not ranges:
            raise ConfigError(f"sweep.ranges is empty: sampler = '{sampler}' needs at least one \"key\" = [lo, hi]")
        for k, v in ranges.items():
            if (not isinstance(v, list) or len(v) != 2
                    or any(not is_number(x) for x in v)):
                raise ConfigError(f"sweep.ranges.\"{k}\" should be [lo, hi] (two numbers): got {v!r:.60}")
            lo, hi = float(v[0]), float(v[1])
            if not (math.isfinite(lo) and math.isfinite(hi)) or not lo < hi:
                raise ConfigError(f"sweep.ranges.\"{k}\" should have lo < hi: got [{lo}, {hi}]")
            ranges[k] = (lo, hi)
    for k in list(grid) + list(ranges) + list(sets):
        if k == "experiment.seed":
            raise ConfigError("experiment.seed is the campaign's: each run's seed comes from sweep.seed and sweep.seeds "
                              "(give sweep.seeds = [..] for seeds of your own)")
    both = sorted(set(sets) & (set(grid) | set(ranges)))
    if both:
        raise ConfigError(f"sweep.set.\"{both[0]}\" is also swept; give a key in one of the tables")
    timeout = number(t, "timeout", "sweep", None, positive=True)
    n_points = math.prod(len(v) for v in grid.values()) if sampler == "grid" else n
    reps = len(seeds) if isinstance(seeds, tuple) else seeds
    if n_points * reps > MAX_RUNS:
        raise ConfigError(f"the campaign has {n_points * reps} runs ({n_points} points x {reps} replicates): at most "
                          f"{MAX_RUNS} in one campaign (each is checked before anything runs); split it into campaigns "
                          "of fewer (sweep.seed apart)")
    return Campaign(path=path, experiment_path=Path(exp_path).resolve(), base=base, seed=seed, seeds=seeds,
                    sampler=sampler, n=n, set=sets, grid=grid, ranges=ranges, timeout=timeout)
