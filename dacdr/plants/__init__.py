"""The plants that run a :class:`~dacdr.assembly.Setup`: one registry, one interface.

* ``linear`` (:mod:`dacdr.plants.linear`): the continuous-time closed loop, solved whole by
  the reference (:mod:`dacdr.reference`); the one everything is compared with.
* ``linear-sampled`` (:mod:`dacdr.plants.linear_sampled`): the linear model discretised
  exactly under held input.
* ``mujoco`` (:mod:`dacdr.plants.mujoco`): rigid spacecraft in MuJoCo moved by thrusters; its
  internals (scene, forces, thrusters, callbacks, the compiled loop) are in :mod:`dacdr.testbed`.

A plant is a :class:`Plant` entry in :data:`REGISTRY`, made by :func:`register` from the module
that holds it (by its dotted name, imported when a run needs it): ``experiment.plant`` takes
its name, ``dacdr run --plant`` lists it, and the runner asks the entry what to do.  A sampled
plant (the sampled-data loop, :func:`dacdr.sampled.run_sampled`, steps it) is a class of the
shape of :class:`SampledPlant`, made as ``cls(setup, timing)`` and used as a context manager
when it is one; a continuous plant is a function ``run(setup, times, progress=None) -> (outputs,
info)``.  Importing this package imports no MuJoCo.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["Plant", "REGISTRY", "register", "plant", "plant_names", "forms", "SampledPlant"]


@dataclass(frozen=True)
class Plant:
    """A plant as the registry knows it.

    Parameters
    ----------
    name : str
        The value of ``experiment.plant``.
    target : str
        ``"module:attribute"``: a :class:`SampledPlant` class (``sampled``) or the continuous
        plant's ``run`` function; imported when first used.
    sampled : bool
        Stepped period by period by the sampled-data loop (else solved whole).
    check : str, optional
        ``"module:function"``: ``check(experiment)`` raises a ConfigError before anything is
        written where the plant cannot run the experiment (the mujoco plant's model checks).
    attachments : str, optional
        ``"module:function"``: ``attachments()`` gives what a run's log carries of the plant,
        ``{name: (media type, bytes)}`` (the mujoco plant's MJCF).
    conditions : bool
        Whether the plant takes real conditions (``[sensing]``, ``[network]``, ...).
    whole_periods : bool
        It runs whole control periods compiled (its class offers ``compile_periods``): on an empty
        numba cache ``dacdr run`` compiles them in a process beside itself for later runs
        (:mod:`dacdr.warm`), decided from this flag before the plant's module is imported.
    applies : frozenset
        Which of ``"thrusters"``, ``"inertia"`` (mismatch of the inertia), ``"orbit"`` (the exact
        orbit), ``"spacecraft"`` (the ``[spacecraft]`` bodies) it applies; a run says in one warning
        line what it ignores.
    doc : str
        One line for listings.
    """

    name: str
    target: str
    sampled: bool = True
    check: str | None = None
    attachments: str | None = None
    conditions: bool = True
    whole_periods: bool = False
    applies: frozenset = frozenset()
    doc: str = ""

    @staticmethod
    def _load(target: str):
        module, _, attr = target.partition(":")
        return getattr(importlib.import_module(module), attr)

    def load(self):
        """The plant's class (sampled) or ``run`` function; a ConfigError in one line where its
        registration's target cannot be imported, or is not what the runner calls (a sampled
        plant's class without a method of :class:`SampledPlant`, a continuous plant's ``run`` that
        is not callable)."""
        from dacdr.errors import ConfigError
        try:
            obj = self._load(self.target)
        except Exception as exc:                 # a registration's typo, a module that is not there or raises
            hint = (" (register(NAME, 'module:Class') names the module as it is imported: a file my_plants.py "
                    "is 'my_plants')" if isinstance(exc, (ImportError, AttributeError)) else "")
            raise ConfigError(f"plant {self.name!r} is registered as {self.target!r}, which cannot be loaded: "
                              f"{type(exc).__name__}: {exc}{hint}") from None
        if self.sampled:
            missing = [m for m in _SAMPLED_METHODS if not callable(getattr(obj, m, None))]
            if missing:
                raise ConfigError(f"plant {self.name!r} ({self.target}) has no {', '.join(missing)}: a sampled "
                                  f"plant's class has {', '.join(_SAMPLED_METHODS)} (dacdr.plants.SampledPlant)")
            for m, (args, kwargs) in _SAMPLED_METHODS.items():
                if not _takes(getattr(obj, m), args, kwargs):
                    called = ", ".join([*("u" if a is None else "dt" for a in args), *(f"{k}=k" for k in kwargs)])
                    raise ConfigError(f"plant {self.name!r} ({self.target}): its {m}{_shown(getattr(obj, m))} cannot be "
                                      f"called as {m}({called}): a sampled plant's methods are "
                                      f"{', '.join(_SHAPES)} (dacdr.plants.SampledPlant)")
        elif not callable(obj):
            raise ConfigError(f"plant {self.name!r} ({self.target}) is not callable: a plant solved whole "
                              "(sampled=False) is a function run(setup, times, progress=None) -> (outputs, info)")
        return obj

    def check_experiment(self, experiment) -> None:
        if self.check is not None:
            self._load(self.check)(experiment)

    def files(self) -> dict:
        return self._load(self.attachments)() if self.attachments is not None else {}

    def open(self, setup, timing):
        """A sampled plant made for ``setup`` as a context manager (the plant itself where it is
        one: its ``__exit__`` frees what it holds)."""
        import contextlib

        from dacdr.warm import run_share
        p = self.load()(setup, timing)
        run_share(setup, timing, p)            # where a process beside compiles ahead: this run's share
        return p if hasattr(p, "__enter__") else contextlib.nullcontext(p)


#: what the sampled-data loop calls on a sampled plant (:class:`SampledPlant`), with what: positional
#: arguments (None: the inputs u, else the period dt) and keywords
_SAMPLED_METHODS = {"measure": ((), ()), "apply": ((None,), ("period",)), "advance": ((0.0,), ()),
                    "extras": ((), ()), "info": ((), ())}
#: how each is called, as the refusals say it: measure(), apply(u, *, period), ...
_SHAPES = tuple(f"{m}({', '.join(['u' if a is None else 'dt' for a in args] + (['*', *kws] if kws else []))})"
                for m, (args, kws) in _SAMPLED_METHODS.items())


def said(name: str, obj) -> str:
    """A plant as a refusal names it: ``the plant 'toy' (toy_plant.ToyPlant)``, its registered
    ``name`` and the class of ``obj`` (the plant made for the run)."""
    cls = type(obj)
    return f"the plant {name!r} ({cls.__module__}.{cls.__qualname__})"


def _takes(method, args, kwargs) -> bool:
    """Whether a plant class's ``method`` (a function of ``self`` first) can be called with ``args``
    and the keywords ``kwargs``; True where its signature cannot be read (a compiled method)."""
    import inspect
    try:
        sig = inspect.signature(method)
    except (TypeError, ValueError):
        return True
    try:
        sig.bind(None, *args, **{k: 0 for k in kwargs})
    except TypeError:
        return False
    return True


def _shown(method) -> str:
    import inspect
    try:
        return str(inspect.signature(method)).replace("(self, ", "(").replace("(self)", "()")
    except (TypeError, ValueError):
        return "()"


#: the plants by name, in the order they were registered
REGISTRY: dict[str, Plant] = {}


def register(name: str, target: str, **kw) -> Plant:
    """Add a plant (or replace the one of that name); returns its entry.  See :class:`Plant`."""
    entry = Plant(name, target, **kw)
    REGISTRY[name] = entry
    return entry


def plant_names() -> tuple[str, ...]:
    return tuple(REGISTRY)


def forms() -> str:
    """What ``experiment.plant`` (and ``dacdr run --plant``) takes, as its refusals say it."""
    return (f"one of {', '.join(map(repr, plant_names()))}, or FILE.py:NAME / package.module:NAME for a plant of your "
            "own that the module registers")


def plant(name: str) -> Plant:
    """The entry of ``name``; KeyError naming the known plants otherwise."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise KeyError(f"no plant {name!r} (known: {', '.join(REGISTRY)})") from None


register("linear", "dacdr.plants.linear:run_linear", sampled=False, conditions=False,
         doc="the continuous-time closed loop, solved whole (the reference)")
register("linear-sampled", "dacdr.plants.linear_sampled:LinearSampledPlant",
         doc="the linear model, discretised exactly under held input")
register("mujoco", "dacdr.plants.mujoco:MujocoPlant", check="dacdr.plants.mujoco:check_model",
         attachments="dacdr.plants.mujoco:attachments", whole_periods=True,
         applies=frozenset({"thrusters", "inertia", "orbit", "spacecraft"}),
         doc="rigid spacecraft in MuJoCo moved by thrusters")

#: the values of ``experiment.plant`` when this package was imported (:func:`plant_names` for now)
PLANTS = plant_names()


class SampledPlant(Protocol):
    """What the sampled-data loop asks of a plant.

    Optional, for speed: ``native_step(dt) -> (fn, a, b, n) | None`` with ``stepped()`` (a C
    function stepping the period without Python, run on one of the controllers' threads), and
    ``periods_runner(ctrl, layers)`` (whole control periods in one compiled call).
    """

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """The followers' and the leaders' states, (N, n) and (M, n), ascending id."""

    def apply(self, uF: np.ndarray, *, period: int = 0) -> None:
        """The followers' inputs u (N, m), held over control period ``period``."""

    def advance(self, dt: float) -> None:
        """Step one control period with the input held."""

    def extras(self) -> dict:
        """What the plant logs beside the states at a log sample (arrays by field name)."""

    def info(self) -> dict:
        """What the run's summary says of the plant."""
