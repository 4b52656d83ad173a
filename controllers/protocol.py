"""A protocol, described once: its states, parameters, message, trigger and equations.

A protocol is a subclass of :class:`Protocol` whose body declares, per agent,

* its **states** (:class:`State`): a name, a size (a number or one of the model's dimensions
  ``"n"``, ``"m"``, ``"s"``; none for a scalar), the default of its ``[initial]`` key, and
  optionally ``linear=True`` (below) or its own rate function (``rate=``);
* its **parameters** (:class:`Param`): each a key of the experiment's ``[protocol]`` table, with
  a default (or none: the key is then required), a type (number, boolean, or a matrix of a
  declared shape), whether each follower may have its own value (``per_agent=True``: a number or
  a list of one per follower), and its allowed range;
* what it **sends** its out-neighbours (``sends``): the name of one of its states (``"theta"``),
  a :class:`Message` computed by an equation, or nothing (``None``, a protocol on relative
  sensing alone); optionally **when** (an equation ``send_when`` returning a boolean; every
  period otherwise);
* what it **logs** beside its states (:class:`Output`);
* its **equations**, plain Python functions on numpy arrays, written in the subset numba
  compiles: ``rates`` (the time derivatives of its states, in declaration order) and
  ``control`` (the input u_i), and optionally ``send_when``, ``constants`` (derived matrices,
  computed once) and ``rates_jacobian``.

An equation takes its arguments **by name**: the agent's own states, ``xi`` (its measured
relative state, (n,)), ``e`` (the combination of its in-neighbours' messages,
``sum_j a_ij (m_i - m_j) + a_i0 m_i``), ``t`` (s), its parameters, the design's matrices ``A, B,
E, K, P, Pinv, Gamma, L, F``, the coupling ``c``, the agent's exosystem ``S`` (S_i), the sizes
``n, m, s`` and the names that ``constants`` returns.  A scalar state or per-agent parameter
arrives as a number (this agent's), a vector as a 1-d array.  Equations may call functions
decorated with :func:`equation` (or ``numba.njit``), such as the helpers of
:mod:`controllers.ops` and the paper's equations of :mod:`controllers.paper`.

``linear=True`` says that the state's rate is affine in it with a constant matrix,
``z' = S_z z + g(other states, xi, e, t)``, and that no other rate nor the message depends on
it (the disturbance observer's z): the implicit step then iterates on the other states only
and solves for this one.  It is checked before anything runs.

Everything a backend needs comes from this description: :mod:`controllers.compile` compiles
the equations (and their complex-step derivatives) once per protocol, the continuous reference,
the sampled controllers' implicit step and the compiled whole periods call them, the log has a
series per state and output, and :mod:`controllers.custom` checks a description and its
equations before a run.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field

import numpy as np
from numba.extending import register_jitable

__all__ = ["Protocol", "State", "Param", "Message", "Output", "Check", "CheckContext", "ProtocolError", "equation",
           "REQUIRED", "DESIGN", "INPUTS", "uniform", "equation_names", "hook_name", "EquationRaised"]


class ProtocolError(ValueError):
    """A protocol's description, parameters or equations are wrong: the message names the protocol
    and the state, parameter or equation."""


#: the default of a :class:`Param` that must be given in ``[protocol]``
REQUIRED = type("Required", (), {"__repr__": lambda self: "REQUIRED"})()

#: the design's quantities every equation may take by name (``S`` is the agent's own S_i)
DESIGN = ("A", "B", "E", "K", "P", "Pinv", "Gamma", "L", "F", "c", "S")
#: their shapes, in the sizes (S: each agent's)
DESIGN_SHAPES = {"A": ("n", "n"), "B": ("n", "m"), "E": ("n", "s"), "K": ("m", "n"), "P": ("n", "n"),
                 "Pinv": ("n", "n"), "Gamma": ("n", "n"), "L": ("s", "n"), "F": ("m", "s"), "c": (), "S": ("s", "s")}
#: the sizes: state n, input m, disturbance s
DIMS = ("n", "m", "s")
#: the signals of an equation (``sent`` and ``message`` for ``send_when`` only)
INPUTS = ("t", "xi", "e")
#: the keys of ``[protocol]`` that are the design's, not a protocol's
DESIGN_KEYS = ("kind", "class", "c", "mu", "P", "lmi_margin")
#: names a state or output may not have: the log's own quantities and the run's attributes
RESERVED = frozenset({"t", "x", "u", "xi", "xi_measured", "error_norm", "d", "quat", "omega", "thrust",
                      "thrust_command", "thrust_accel", "config", "design", "agents", "leaders", "followers",
                      "summary", "path", "torn", "metadata", "extra", "states", "offset"})
#: the equations a protocol may define
EQUATIONS = ("rates", "control", "send_when", "constants", "rates_jacobian", "check")


def equation(fn):
    """Make ``fn`` callable from compiled equations (it stays plain Python when called from Python).

    Needed only for a function the equations call that is defined where dacdr does not look: the
    functions of the protocol's own file (and of the files it imports them from) are made
    callable when it is compiled (:func:`controllers.compile.callable_helpers`)."""
    if not getattr(fn, "__dacdr_equation__", False):
        register_jitable(inline="always")(fn)     # typed where it is called: optimised once, in the C function
        fn.__dacdr_equation__ = True
    return fn


def uniform(lo: float, hi: float) -> dict:
    """The ``[initial]`` default ``{ uniform = [lo, hi] }``: values drawn from the run's seed."""
    return {"uniform": [float(lo), float(hi)]}


def _size(size, where: str):
    if size is None or size in DIMS:
        return size
    if isinstance(size, bool) or not isinstance(size, int) or size < 1:
        raise ProtocolError(f"{where}: the size should be None (a scalar), a positive integer or one of 'n', 'm', "
                            f"'s': got {size!r}")
    return size


def _dim(size, dims: dict) -> int:
    return dims[size] if isinstance(size, str) else int(size)


class State:
    """A per-agent state of a protocol.

    Parameters
    ----------
    size : None, int or "n", "m", "s"
        None for a scalar; else the entries of a vector (a dimension of the model by name).
    initial : float or dict
        The default of ``[initial] NAME``: a number (every follower, every entry) or
        ``{"uniform": [lo, hi]}`` (:func:`uniform`).
    linear : bool
        The rate is affine in this state with a constant matrix, and no other rate nor the
        message depends on it (checked before a run).
    rate : callable, optional
        This state's rate alone (an equation), instead of a ``rates`` of the whole protocol.
    unit, doc : str
        For the log and ``dacdr protocols``; a ``unit`` of ``"x"``, ``"u"`` or ``"d"`` is that
        quantity's in the run's model (:func:`dacdr.models.units`: m, m/s and m/s^2 in Hill's).
    """

    def __init__(self, size=None, *, initial=0.0, linear=False, rate=None, unit: str = "", doc: str = ""):
        self.size = _size(size, "State")
        self.initial = initial
        self.linear = bool(linear)
        self.rate = rate
        self.unit, self.doc = unit, doc
        self.name = None

    def __set_name__(self, owner, name):
        self.name = name

    def dim(self, dims: dict) -> int:
        """Entries of the state (1 for a scalar)."""
        return 1 if self.size is None else _dim(self.size, dims)

    def shape(self, dims: dict) -> tuple:
        return () if self.size is None else (_dim(self.size, dims),)

    def describe(self, initial=None) -> str:
        """The state as ``dacdr protocols`` and ``dacdr design`` say it; ``initial``: the value an
        experiment gives it (its ``[initial] NAME``, drawn or not), said instead of the default."""
        size = "scalar" if self.size is None else f"size {self.size}"
        extra = ", linear" if self.linear else ""
        text = f"{self.name} ({size}{extra}; initial {_initial_text(self.initial if initial is None else initial)})"
        return text + (f": {self.doc}" if self.doc else "")


def _initial_text(initial) -> str:
    """An initial value as a user reads it: ``1.0``, ``uniform in [-10.0, 10.0]``, ``[1.0, 2.0, 3.0]``
    (given per follower: 12 numbers at most shown, else how many)."""
    if isinstance(initial, dict) and set(initial) == {"uniform"}:
        lo, hi = initial["uniform"]
        return f"uniform in [{lo!r}, {hi!r}]"
    if hasattr(initial, "lo") and hasattr(initial, "hi"):          # the experiment's parsed { uniform = [lo, hi] }
        return f"uniform in [{initial.lo!r}, {initial.hi!r}]"
    if isinstance(initial, (list, tuple)) or hasattr(initial, "shape"):
        values = np.asarray(initial, float)
        if values.size and np.all(values == values.flat[0]):
            return repr(float(values.flat[0]))
        if values.size <= 12:
            return repr(values.tolist())
        return f"given per follower ({values.size} numbers)"
    return repr(initial)


def _numbers(v) -> bool:
    """A number, or a list (array) of numbers at any depth: what a parameter's default may be."""
    if isinstance(v, (bool, np.bool_)):
        return False
    if isinstance(v, (int, float, np.integer, np.floating)):
        return True
    if isinstance(v, (list, tuple, np.ndarray)):
        return len(v) > 0 and all(_numbers(x) for x in v)
    return False


class Param:
    """A parameter of a protocol: a key of ``[protocol]``.

    Parameters
    ----------
    default : number, bool, list or REQUIRED
        The value when the key is not given; REQUIRED: the key must be given.  A bool default
        makes a boolean parameter.
    per_agent : bool
        Each follower may have its own value: the key takes a number (every follower) or a list
        of one value per follower (ascending id).  An equation gets the agent's own value.
    shape : tuple, optional
        A matrix (or vector) parameter: its shape, each entry a number or ``"n"``, ``"m"``,
        ``"s"``; the key (and the default) may be one number, for every entry.  With
        ``per_agent``, a value of that shape for every follower or one per follower, (N,) + shape.
    gt, ge, lt, le : float, optional
        The allowed range (every entry): > gt, >= ge, < lt, <= le.
    unit, doc : str
    """

    def __init__(self, default=REQUIRED, *, per_agent: bool = False, shape=None, gt=None, ge=None, lt=None, le=None,
                 unit: str = "", doc: str = ""):
        self.default = default
        self.boolean = isinstance(default, (bool, np.bool_))
        if not (default is REQUIRED or self.boolean or _numbers(default)):
            raise ProtocolError(f"Param: the default {default!r:.60} is {_type_name(default)}; expected a number (or a "
                                "list of them, for a matrix or per-agent parameter), true or false, or no default")
        self.per_agent = bool(per_agent)
        self.shape = None if shape is None else tuple(_size(s, "Param shape") for s in shape)
        if self.boolean and (self.shape is not None or self.per_agent):
            raise ProtocolError("Param: a boolean parameter is one value for every agent (no shape, not per agent)")
        self.gt, self.ge, self.lt, self.le = gt, ge, lt, le
        self.unit, self.doc = unit, doc
        self.name = None

    def __set_name__(self, owner, name):
        self.name = name

    @property
    def required(self) -> bool:
        return self.default is REQUIRED

    def describe(self) -> str:
        kind = "bool" if self.boolean else ("matrix " + "x".join(map(str, self.shape)) if self.shape else "number")
        rng = [f"> {self.gt}" if self.gt is not None else "", f">= {self.ge}" if self.ge is not None else "",
               f"< {self.lt}" if self.lt is not None else "", f"<= {self.le}" if self.le is not None else ""]
        rng = ", ".join(r for r in rng if r)
        return (f"{self.name} ({kind}{', per agent' if self.per_agent else ''}"
                f"{', ' + rng if rng else ''}{', in ' + self.unit if self.unit else ''}; "
                f"{'required' if self.required else f'default {self.default!r}'})"
                + (f": {self.doc}" if self.doc else ""))

    # ------------------------------------------------------------------ values
    def parse(self, value, key: str, *, followers, dims: dict):
        """The value of ``[protocol] KEY`` checked (type, shape, per-agent length, range), as plain
        data (float, bool, list): raises ProtocolError naming ``key``, expected vs got."""
        if self.boolean:
            if not isinstance(value, bool):
                raise ProtocolError(f"{key} should be true or false: got {_type_name(value)} ({value!r:.60})")
            return value
        N = len(followers)
        if self.shape is None:
            if self.per_agent and isinstance(value, list):
                if any(isinstance(v, (list, dict)) for v in value):
                    raise ProtocolError(f"{key} should be a number or a list of {N} numbers (one per follower "
                                        f"{list(followers)}): got a list of lists ({value!r:.60})")
                if len(value) != N:
                    raise ProtocolError(f"{key} has the wrong length; expected {N} (one per follower "
                                        f"{list(followers)}, ascending id), got {len(value)}")
                vals = [self._number(v, f"{key}[{i}]") for i, v in enumerate(value)]
                for i, v in enumerate(vals):
                    self._range(v, key, f" (entry {i}, follower {followers[i]})")
                return vals
            if isinstance(value, list):
                raise ProtocolError(f"{key} should be a number (one for every follower): got a list ({value!r:.60})")
            v = self._number(value, key)
            self._range(v, key, "")
            return v
        shape = tuple(_dim(s, dims) for s in self.shape)
        want = ((N,) + shape, shape) if self.per_agent else (shape,)
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise ProtocolError(f"{key} should be an array of numbers of shape {shape}: got {value!r:.60}") from None
        if arr.shape == () and shape != ():             # one number: every entry
            arr = np.full(shape, float(arr))
        if arr.shape not in want:
            exp = f"{shape}" + (f" or {(N,) + shape} (one per follower {list(followers)})" if self.per_agent else "")
            raise ProtocolError(f"{key} has the wrong shape; expected {exp} or one number (every entry), got "
                                f"{arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ProtocolError(f"{key} should be finite: got {value!r:.60}")
        for v in arr.ravel():
            self._range(float(v), key, " (an entry)")
        return arr.tolist()

    def array(self, value, N: int, dims: dict) -> np.ndarray:
        """The parsed value as an array: (N,) + shape for a per-agent parameter, shape otherwise
        (a boolean as 1.0 or 0.0)."""
        if self.boolean:
            return np.array(1.0 if value else 0.0)
        shape = () if self.shape is None else tuple(_dim(s, dims) for s in self.shape)
        a = np.asarray(value, float)
        if self.per_agent:
            return np.ascontiguousarray(np.broadcast_to(a, (N,) + shape))
        return np.ascontiguousarray(a.reshape(shape))

    @staticmethod
    def _number(v, key):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ProtocolError(f"{key} should be a number: got {_type_name(v)} ({v!r:.60})")
        v = float(v)
        if not math.isfinite(v):
            raise ProtocolError(f"{key} should be finite: got {v}")
        return v

    def _range(self, v, key, where):
        for bound, ok, op in ((self.gt, lambda b: v > b, ">"), (self.ge, lambda b: v >= b, ">="),
                              (self.lt, lambda b: v < b, "<"), (self.le, lambda b: v <= b, "<=")):
            if bound is not None and not ok(bound):
                raise ProtocolError(f"{key} should be {op} {bound:g}{where}: got {v:g}")


class Message:
    """What an agent sends its out-neighbours, computed by an equation.

    Parameters
    ----------
    size : int or "n", "m", "s"
    fn : callable
        The equation giving the message (its arguments by name: states, ``xi``, ``t``,
        parameters, design), shape (size,).
    when : str, optional
        The name of a boolean parameter: the message is sent only where it is true (nothing is
        sent otherwise).
    """

    def __init__(self, size, fn, *, when: str | None = None):
        self.size = _size(size, "Message")
        if self.size is None:
            raise ProtocolError("Message: a message is a vector; give its size")
        self.fn, self.when = fn, when


class Output:
    """A quantity logged beside the states (per follower a number for ``size`` None, as a scalar
    state, else a vector of ``size``), computed by an equation at each log sample; ``when``: the
    boolean parameter without which it is NaN."""

    def __init__(self, size, fn, *, when: str | None = None, unit: str = "", doc: str = ""):
        self.size = _size(size, "Output")
        self.fn, self.when, self.unit, self.doc = fn, when, unit, doc
        self.name = None

    def __set_name__(self, owner, name):
        self.name = name

    def dim(self, dims):
        return 1 if self.size is None else _dim(self.size, dims)


@dataclass(frozen=True)
class Check:
    """One of a protocol's checks before a run (``dacdr design`` prints them): a failed one
    stops the run with ``detail`` as its message."""

    name: str
    passed: bool
    detail: str


@dataclass(frozen=True)
class CheckContext:
    """What a protocol's ``check`` sees: its parameters (as given, per-agent ones as arrays), the
    followers' initial states by name, the design (:class:`dacdr.design.Design`: c, g, lambda0,
    rho_min, P, K, ...) and, for a switching graph, its modes (each with ``index``, ``start``,
    ``spanning`` and, where spanning, ``g_max`` and ``lambda0``)."""

    protocol: str
    params: dict
    initial: dict
    followers: tuple
    design: object
    modes: tuple = field(default_factory=tuple)


def equation_names(protocol: type) -> dict:
    """Key -> plain function of every equation of a protocol: ``rates`` or ``rate:NAME`` per
    state, ``control``, ``message``, ``send_when``, ``output:NAME``, ``rates_jacobian``,
    ``constants``."""
    out = {}
    if protocol.equation("rates") is not None:
        out["rates"] = protocol.equation("rates")
    for name, st in protocol.states.items():
        if st.rate is not None:
            out[f"rate:{name}"] = getattr(st.rate, "py_func", st.rate)
    for key in ("control", "send_when", "rates_jacobian", "constants"):
        fn = protocol.equation(key)
        if fn is not None:
            out[key] = fn
    if isinstance(protocol.sends, Message):
        out["message"] = getattr(protocol.sends.fn, "py_func", protocol.sends.fn)
    for name, o in protocol.outputs.items():
        out[f"output:{name}"] = getattr(o.fn, "py_func", o.fn)
    return out


def hook_name(key: str, fn) -> str:
    """How messages name an equation: ``rates()``, ``the rate of b (b_rate())``, ..."""
    name = getattr(fn, "__name__", "")
    if key.startswith("rate:"):
        return f"the rate of {key[5:]} ({name}())"
    if key.startswith("output:"):
        return f"the output {key[7:]} ({name}())"
    if key == "message":
        return f"the message ({name}())"
    return f"{key}()"


class EquationRaised(Exception):
    """An equation raised ``error`` when run in Python; ``hook``: which (:func:`hook_name`)."""

    def __init__(self, hook: str, error: BaseException):
        super().__init__(f"{hook} raised {type(error).__name__}: {error}")
        self.hook, self.error = hook, error


def _type_name(v) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
            dict: "a table"}.get(type(v), type(v).__name__)


def _function(obj):
    """The plain function of an equation attribute (a function, staticmethod or numba dispatcher)."""
    if isinstance(obj, staticmethod):
        obj = obj.__func__
    return getattr(obj, "py_func", obj)


class Protocol:
    """Base of every protocol's description (see the module's documentation).

    Class attributes
    ----------------
    name : str
        How runs, logs and ``dacdr protocols`` name it (default: the class name).
    sends : None, str or Message
        The name of the state sent to out-neighbours, a :class:`Message`, or None (nothing).
    """

    name: str | None = None
    sends = None

    #: filled for each subclass: name -> State / Param / Output, in declaration order
    states: dict = {}
    params: dict = {}
    outputs: dict = {}

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        states, params, outputs = {}, {}, {}
        for klass in reversed(cls.__mro__):
            for key, v in vars(klass).items():
                for table, kind in ((states, State), (params, Param), (outputs, Output)):
                    if isinstance(v, kind):
                        if key not in table:             # a subclass redeclaring one keeps its place
                            for other in (states, params, outputs):
                                other.pop(key, None)
                        table[key] = v
        cls.states, cls.params, cls.outputs = states, params, outputs
        if "name" not in vars(cls) or cls.name is None:
            cls.name = cls.__name__

    # ------------------------------------------------------------ introspection
    @classmethod
    def equation(cls, name: str):
        """The plain function of equation ``name``, or None."""
        obj = inspect.getattr_static(cls, name, None)
        return None if obj is None else _function(obj)

    @classmethod
    def label(cls) -> str:
        """``'name'`` and where it is written, for messages."""
        try:
            where = inspect.getsourcefile(cls)
        except TypeError:
            where = None
        from pathlib import Path
        return f"protocol {cls.name!r}" + (f" ({Path(where).name})" if where else "")

    @classmethod
    def describe(cls) -> dict:
        """Plain data: name, states, parameters, what it sends and whether it triggers."""
        sends = cls.sends
        return {"name": cls.name, "doc": " ".join((inspect.getdoc(cls) or "").split("\n\n")[0].split()),
                "states": [s.describe() for s in cls.states.values()],
                "params": [p.describe() for p in cls.params.values()],
                "sends": (None if sends is None else sends if isinstance(sends, str)
                          else f"a message of size {sends.size}" + (f" where {sends.when}" if sends.when else "")),
                "trigger": cls.equation("send_when") is not None,
                "outputs": list(cls.outputs)}

    @classmethod
    def message_size(cls, dims: dict, params: dict) -> int:
        """Entries of the message sent (0: nothing) for these sizes and parameter values."""
        s = cls.sends
        if s is None:
            return 0
        if isinstance(s, str):
            return cls.states[s].dim(dims)
        if s.when is not None and not params[s.when]:
            return 0
        return _dim(s.size, dims)
