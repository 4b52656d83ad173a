"""Loading a protocol (built-in, shipped or of your own) and checking it before anything runs.

An experiment names a protocol with ``[protocol] kind = "adaptive"`` (a built-in,
:data:`controllers.paper.BUILT_IN`) or ``[protocol] class = "FILE.py:ClassName"`` (a file,
relative to the file that names it) or ``"package.module:ClassName"``: a subclass of
:class:`controllers.protocol.Protocol`.

Before a run (and in ``dacdr design``), :func:`check_declaration` checks the description
(names, sizes, what is sent, that every equation takes only names it can be given) and
:func:`check_equations` runs the equations of a bound protocol at states drawn around the run's
initial ones: in Python first (an exception, or a result of the wrong shape, names the equation
and the state), then compiled (the two must agree), and checks the derivatives: the derived ones
(complex step) against central differences, a ``rates_jacobian`` the protocol gives against the
derived ones, and every state declared linear.  Each failure is one :class:`ProtocolError` line
naming the protocol and the state, input or parameter.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import logging
import sys
import traceback
from pathlib import Path

import numpy as np

from controllers.protocol import (DESIGN, DESIGN_KEYS, DESIGN_SHAPES, DIMS, EQUATIONS, INPUTS, RESERVED, EquationRaised,
                                  Message, Protocol, ProtocolError, equation_names, hook_name)

__all__ = ["load_class", "load_protocol", "check_declaration", "check_equations", "JacobianMismatch", "ProtocolError",
           "sample_points"]


#: where :func:`load_class` says which file of code it is about to run (INFO): every ``dacdr``
#: command prints it on stderr (a protocol named by a file is code that runs as you)
log = logging.getLogger("dacdr.protocols")


def _running(path) -> None:
    log.info("running protocol code from %s (it runs as Python with your permissions)", path)


class JacobianMismatch(ProtocolError):
    """A protocol's derivatives disagree: the derived ones with central differences, or the
    ``rates_jacobian`` it gives with the derived ones."""


def load_class(spec: str) -> type:
    """The object named by ``"FILE.py:Name"`` (an absolute path) or ``"module:Name"``.

    Raises ProtocolError with what is missing, or what importing the file raised."""
    where, _, name = spec.rpartition(":")
    if where.endswith(".py"):
        path = Path(where)
        if not path.is_file():
            raise ProtocolError(f"no file {path}")
        modname = "dacdr_protocol_" + hashlib.sha1(str(path).encode()).hexdigest()[:12]
        module = sys.modules.get(modname)
        if module is None or getattr(module, "__file__", None) != str(path) or _stale(module, path):
            spec_ = importlib.util.spec_from_file_location(modname, path)
            module = importlib.util.module_from_spec(spec_)
            module.__dacdr_stamp__ = _file_stamp(path)
            sys.modules[modname] = module            # dataclasses, pickling and numba look the module up
            _running(path)
            # its folder first on the import path while it runs, as for a script: a module of
            # helpers beside it imports by its name
            folder = str(path.resolve().parent)
            sys.path.insert(0, folder)
            try:
                spec_.loader.exec_module(module)
            except Exception as exc:
                del sys.modules[modname]
                detail = f"{type(exc).__name__}: {exc}"
                if isinstance(exc, SyntaxError):
                    detail = f"SyntaxError: {exc.msg} (line {exc.lineno})"
                else:                        # the file's own line it was at (the last of its frames)
                    lines = [tb.lineno for tb in traceback.extract_tb(exc.__traceback__)
                             if Path(tb.filename).resolve() == path.resolve()]
                    detail += f" (line {lines[-1]})" if lines else ""
                raise ProtocolError(f"importing {path} failed: {detail}") from None
            finally:
                sys.path.remove(folder)
    else:
        if where not in sys.modules:
            try:
                origin = getattr(importlib.util.find_spec(where), "origin", None)
            except (ImportError, ValueError):
                origin = None
            if origin:
                _running(origin)
        try:
            module = importlib.import_module(where)
        except Exception as exc:
            raise ProtocolError(f"importing module {where!r} failed: {type(exc).__name__}: {exc}") from None
    obj = getattr(module, name, None)
    if obj is None:
        raise ProtocolError(f"{where} has no class {name}")
    return obj


def _file_stamp(path: Path):
    st = path.stat()
    return (st.st_mtime_ns, st.st_size)


def _stale(module, path: Path) -> bool:
    try:
        return getattr(module, "__dacdr_stamp__", None) != _file_stamp(path)
    except OSError:
        return True


def load_protocol(kind: str | None = None, cls: str | None = None) -> type:
    """The protocol of ``[protocol]``: the built-in ``kind`` or the class ``cls`` (a spec for
    :func:`load_class`), checked (:func:`check_declaration`)."""
    from controllers.paper import BUILT_IN
    if cls is None:
        if kind not in BUILT_IN:
            raise ProtocolError(f"protocol.kind should be one of {', '.join(repr(k) for k in BUILT_IN)}: got {kind!r}")
        return BUILT_IN[kind]
    obj = load_class(cls)
    if not (isinstance(obj, type) and issubclass(obj, Protocol)):
        what = obj.__name__ if hasattr(obj, "__name__") else type(obj).__name__
        raise ProtocolError(f"{what} is not a protocol: a protocol subclasses controllers.Protocol "
                            "(see docs/protocols.md)")
    check_declaration(obj)
    return obj


# ------------------------------------------------------------------------- declaration
def _names(protocol) -> dict:
    """name -> what it is, for messages and for the checks."""
    out = {}
    for n in INPUTS:
        out[n] = "an input"
    for n in DESIGN:
        out[n] = "the design's"
    for n in DIMS:
        out[n] = "a size"
    for n in protocol.params:
        out[n] = "a parameter"
    for n in protocol.states:
        out[n] = "a state"
    return out


def check_declaration(protocol: type) -> None:
    """The description of ``protocol`` is whole and consistent; raises ProtocolError naming what
    is wrong (before any equation runs)."""
    label = protocol.label()
    for name in protocol.states:
        if name in RESERVED or name in DESIGN or name in DIMS or name in INPUTS or name in protocol.params:
            raise ProtocolError(f"{label}: a state may not be named {name!r} (it is the log's or the design's own; "
                                "choose another name)")
    for name in protocol.outputs:
        if name in RESERVED or name in protocol.states:
            raise ProtocolError(f"{label}: an output may not be named {name!r} (a state or the log's own name)")
    for name in protocol.params:
        if name in DESIGN_KEYS or name in DESIGN or name in DIMS or name in INPUTS or name in ("sent", "message"):
            raise ProtocolError(f"{label}: a parameter may not be named {name!r} (it is the design's or an input; "
                                "choose another name)")
    eqs = equation_names(protocol)
    if "control" not in eqs:
        raise ProtocolError(f"{label}: it has no control equation (def control(...): return u)")
    per_state = [n for n, s in protocol.states.items() if s.rate is not None]
    if "rates" in eqs and per_state:
        raise ProtocolError(f"{label}: give either rates() or a rate= for each state, not both (state "
                            f"{per_state[0]} has its own)")
    if protocol.states and "rates" not in eqs:
        missing = [n for n, s in protocol.states.items() if s.rate is None]
        if missing:
            raise ProtocolError(f"{label}: state {missing[0]} has no rate: give rates() (every state's rate, in "
                                f"declaration order) or State(..., rate=fn)")
    if not protocol.states and "rates" in eqs:
        raise ProtocolError(f"{label}: rates() is given, but no state is declared")
    sends = protocol.sends
    if isinstance(sends, str):
        if sends not in protocol.states:
            raise ProtocolError(f"{label}: sends = {sends!r} is no state (states: {', '.join(protocol.states) or 'none'})")
        if protocol.states[sends].size is None:
            raise ProtocolError(f"{label}: sends = {sends!r}: a message is a vector; {sends} is a scalar")
        if protocol.states[sends].linear:
            raise ProtocolError(f"{label}: sends = {sends!r}, a state declared linear (no message may depend on one)")
    elif sends is not None and not isinstance(sends, Message):
        raise ProtocolError(f"{label}: sends should be None, the name of a state or a Message: got {sends!r}")
    bools = {n for n, p in protocol.params.items() if p.boolean}
    for what, when in ([("sends", sends.when)] if isinstance(sends, Message) else []) + \
            [(f"output {n}", o.when) for n, o in protocol.outputs.items()]:
        if when is not None and when not in bools:
            raise ProtocolError(f"{label}: {what} when={when!r} should name a boolean parameter (booleans: "
                                f"{', '.join(sorted(bools)) or 'none'})")
    if "send_when" in eqs and sends is None:
        raise ProtocolError(f"{label}: send_when() is given, but the protocol sends nothing (sends = None)")
    names = _names(protocol)
    consts = _constant_names(protocol)
    for key, fn in eqs.items():
        if key == "constants":
            continue
        try:
            params = inspect.signature(fn).parameters.values()
        except (TypeError, ValueError):
            raise ProtocolError(f"{label}: {key} is not a Python function") from None
        allowed = set(names) | consts
        if key == "send_when":
            allowed |= {"sent", "message"}
        if key == "message":
            allowed -= {"e"}
        for prm in params:
            if prm.kind in (prm.VAR_POSITIONAL, prm.VAR_KEYWORD):
                raise ProtocolError(f"{label}: {hook_name(key, fn)} takes *{prm.name}: an equation names each of its "
                                    "arguments (states, inputs, parameters)")
            if prm.name not in allowed:
                raise ProtocolError(
                    f"{label}: {hook_name(key, fn)} takes {prm.name!r}, which is no state, parameter or input of the "
                    f"protocol (states: {', '.join(protocol.states) or 'none'}; parameters: "
                    f"{', '.join(protocol.params) or 'none'}; inputs: t, xi, e; the design's "
                    f"{', '.join(DESIGN)}; sizes n, m, s" + (f"; constants {', '.join(sorted(consts))}" if consts else "")
                    + ")" + _beside_the_class(protocol))
    for name, st in protocol.states.items():
        if st.linear and isinstance(sends, str) and sends == name:
            raise ProtocolError(f"{label}: state {name} is declared linear and sent")


def _beside_the_class(protocol) -> str:
    """``; NAME() is defined beside the class ...`` for each equation of :data:`EQUATIONS` the
    class lacks but its module defines at the top level (a ``constants`` written beside the
    class is not the protocol's: its names are then unknown), else ''."""
    module = sys.modules.get(protocol.__module__)
    loose = [k for k in EQUATIONS if protocol.equation(k) is None and inspect.isfunction(getattr(module, k, None))]
    return "".join(f"; {k}() is defined beside the class {protocol.__name__}, not in it: an equation of the protocol "
                   f"is a function of the class's body, as control() is" for k in loose)


def _constant_names(protocol) -> set:
    """The names ``constants`` returns, found by calling it on placeholder matrices of a 6-3-2
    model (only their names are needed here)."""
    fn = protocol.equation("constants")
    if fn is None:
        return set()
    return set(getattr(protocol, "__constant_names__", None) or _probe_constants(protocol, fn))


def _probe_constants(protocol, fn) -> set:
    dims = {"n": 6, "m": 3, "s": 2}
    values = {k: (np.eye(*[dims[d] for d in shp]) if shp else 1.0) for k, shp in DESIGN_SHAPES.items() if k != "S"}
    for name, p in protocol.params.items():
        if p.per_agent:
            continue
        values[name] = p.default if p.default is not None and not p.required else 1.0
    try:
        args = inspect.signature(fn).parameters
        out = fn(*[values[a] if a in values else dims.get(a) for a in args])
    except Exception:
        return set()                  # constants() is checked with the run's values (controllers.compile)
    return set(out) if isinstance(out, dict) else set()


# ------------------------------------------------------------------------- equations
def sample_points(bound, initial_q, xi_scale: float = 1.0, *, points: int = 3, seed: int = 0, rows=None):
    """States near the run's initial ones: (rows, [(q (r, p), xi (r, n), e (r, P)) per point]) for
    the agents ``rows`` (a few: first, middle, last)."""
    k = bound.k
    if rows is None:
        rows = sorted({0, k // 2, k - 1})
    rows = np.asarray(rows)
    rng = np.random.default_rng(seed)
    q0 = np.asarray(initial_q, float)[rows]
    out = []
    for j in range(points):
        q = q0 if j == 0 else q0 * (1.0 + 0.1 * rng.uniform(-1.0, 1.0, size=q0.shape))
        xi = xi_scale * rng.uniform(-1.0, 1.0, size=(len(rows), bound.n))
        e = xi_scale * rng.uniform(-1.0, 1.0, size=(len(rows), bound.P))
        out.append((np.ascontiguousarray(q), np.ascontiguousarray(xi), np.ascontiguousarray(e)))
    return rows, out


def check_equations(bound, initial_q, *, xi_scale: float = 1.0, rtol_fd: float = 1e-6, followers=None) -> list:
    """Run and check a bound protocol's equations at states near ``initial_q`` (k, p): Python
    first, then compiled; derived Jacobians against central differences (``rtol_fd`` of each
    block's scale); a given ``rates_jacobian`` against the derived; the linear states.  Returns
    the checks made, as (name, detail); raises ProtocolError (or JacobianMismatch) naming the
    protocol and the state, and the follower by its id (``followers``: the ids of the rows of
    ``initial_q``; without them, by its row)."""
    label = bound.label()
    rows, pts = sample_points(bound, initial_q, xi_scale)
    agents = (f"followers {[int(followers[r]) for r in rows]}" if followers is not None
              else f"agent rows {[int(r) for r in rows]}")
    who = [f"follower {int(followers[r])}" if followers is not None else f"agent row {int(r)}" for r in rows]
    sub = bound.subset(rows)
    py = sub.python
    done = []
    # 1. Python, as written
    results = []
    for q, xi, e in pts:
        res = {"rates": [], "control": [], "message": [], "outputs": []}
        for r in range(len(rows)):
            res["message"].append(_py(label, "message()", lambda: py.message(q[r], xi[r], 0.0, r), r, who))
            res["rates"].append(_py(label, "rates", lambda: py.rates(q[r], xi[r], e[r], 0.0, r), r, who)
                                if sub.p else np.zeros(0))
            res["control"].append(_py(label, "control()", lambda: py.control(q[r], xi[r], e[r], 0.0, r), r, who))
            res["outputs"].append(_py(label, "the outputs", lambda: py.outputs(q[r], xi[r], e[r], 0.0, r), r, who))
            if bound.triggered:
                _py(label, "send_when()", lambda: py.send_when(q[r], e[r], e[r], 0.0, r), r, who)
        results.append({k_: np.array(v) for k_, v in res.items()})
    done.append(("equations", f"run in Python at {len(pts)} states of {agents}: no error, "
                              "every shape as declared"))
    # 2. compiled: the same numbers
    for (q, xi, e), res in zip(pts, results):
        for what, got in (("rates", sub.rates(q, xi, e) if sub.p else np.zeros((len(rows), 0))),
                          ("control", sub.control(q, xi, e)), ("message", sub.message(q, xi))):
            want = res[what]
            if want.size and not np.allclose(got, want, rtol=1e-10, atol=1e-10 * (1.0 + np.max(np.abs(want)))):
                a, j = np.unravel_index(np.argmax(np.abs(got - want)), got.shape)
                name = bound.layout.entry_names()[j] if what == "rates" else f"{what}[{j}]"
                raise ProtocolError(f"{label}: compiled, its {what} differ from Python's: {name} of "
                                    f"{who[a]} is {got[a, j]:.10g} compiled, {want[a, j]:.10g} in Python (numba "
                                    "and Python read the code differently: integer division, or an array changed "
                                    "in place?)")
    done.append(("compiled", "the compiled equations give Python's numbers"))
    # 3. derivatives
    for q, xi, e in pts:
        _check_jacobians(sub, q, xi, e, rtol_fd, who)
    done.append(("jacobians", f"derived (complex step) = central differences to {rtol_fd:g}"
                              + ("; rates_jacobian() = derived" if "rates_jacobian" in equation_names(bound.protocol)
                                 else "")))
    # 4. linear states
    if len(bound.linear):
        _check_linear(sub, pts, who)
        done.append(("linear_states", "affine with a constant matrix; no other rate nor the message depends on them"))
    return done


def _py(label, hook, fn, r, rows):
    try:
        return fn()
    except ProtocolError:
        raise
    except EquationRaised as raised:
        exc = raised.error
        tb = exc.__traceback__
        line = ""
        while tb is not None:
            f = tb.tb_frame.f_code.co_filename.replace("\\", "/")
            if not f.endswith(("controllers/compile.py", "controllers/custom.py")):
                line = f" ({Path(f).name}, line {tb.tb_lineno})"
            tb = tb.tb_next
        raise ProtocolError(f"{label}: {raised.hook} raised {type(exc).__name__}: {exc}{line} at a state of "
                            f"{rows[r]}") from None


def _names_of(bound, what):
    lay = bound.layout
    if what == "q":
        return lay.entry_names()
    if what == "xi":
        return [f"xi[{j}]" for j in range(bound.n)]
    if what == "e":
        return [f"e[{j}]" for j in range(bound.P)]
    return [f"u[{j}]" for j in range(bound.m)]


def _check_jacobians(sub, q, xi, e, rtol, rows):
    label = sub.label()
    J = sub.jacobians(q, xi, e)
    args = {"q": q, "xi": xi, "e": e}
    funcs = {"F": ("rates", lambda a: sub.rates(a["q"], a["xi"], a["e"])),
             "U": ("control", lambda a: sub.control(a["q"], a["xi"], a["e"])),
             "M": ("message", lambda a: sub.message(a["q"], a["xi"]))}
    for fkey, (fname, f) in funcs.items():
        for vname in ("q", "xi", "e"):
            key = f"{fkey}{vname}"
            if key not in J or J[key].size == 0:
                continue
            x0 = args[vname]
            fd, noise = _central(f, args, vname, x0)
            bad = np.abs(J[key] - fd) > rtol * (1.0 + np.max(np.abs(fd))) + 10.0 * noise
            if np.any(bad):
                a, i, j = np.argwhere(bad)[0]
                out_names = _names_of(sub, "q") if fkey == "F" else (_names_of(sub, "u") if fkey == "U" else
                                                                     _names_of(sub, "e"))
                eq = _equation_of(sub.protocol, fkey, out_names[i])
                raise JacobianMismatch(
                    f"{label}: the derived d {out_names[i]}/d {_names_of(sub, vname)[j]} of {eq} is "
                    f"{J[key][a, i, j]:.6g} where central differences give {fd[a, i, j]:.6g}, at {rows[a]}: "
                    f"{eq} is not complex-differentiable there (abs, comparisons, min or max of a state, xi or "
                    "e? write x * x, compare x.real)")
    if "rates_jacobian" in equation_names(sub.protocol):
        for r in range(len(rows)):
            given = sub.python.rates_jacobian(q[r], xi[r], e[r], 0.0, r)
            for blk, vname, G in zip(("Fq", "Fxi", "Fe"), ("q", "xi", "e"), given):
                D = J[blk][r]
                bad = np.abs(G - D) > 1e-8 * (1.0 + np.max(np.abs(D)))
                if np.any(bad):
                    i, j = np.argwhere(bad)[0]
                    raise JacobianMismatch(
                        f"{label}: rates_jacobian() gives d {_names_of(sub, 'q')[i]}/d {_names_of(sub, vname)[j]} = "
                        f"{G[i, j]:.6g}, the derived one is {D[i, j]:.6g} ({rows[r]}): look at "
                        f"rates_jacobian()'s {blk}")


def _equation_of(protocol, fkey, entry: str) -> str:
    """The equation that gives ``entry`` (``theta[3]``, ``u[0]``) of the rates (``fkey`` F), the
    control (U) or the message (M), as messages name it: ``the rate of b (b_rate())``."""
    eqs = equation_names(protocol)
    key = {"U": "control", "M": "message"}.get(fkey)
    if key is None:
        own = f"rate:{entry.split('[')[0]}"
        key = own if own in eqs else "rates"
    return hook_name(key, eqs[key]) if key in eqs else {"F": "the rates", "U": "the control"}.get(fkey, "the message")


def _central(f, args, vname, x0):
    """Central differences of f along every column of args[vname], Richardson-extrapolated from
    the steps h and 2h (h = 1e-6 (1 + |x|)), and their own error: |D_h - D_2h| (truncation) and
    the round-off of f's values, eps |f| / h: a mismatch is counted only beyond it."""
    cols, noise = [], []
    eps = np.finfo(float).eps
    for j in range(x0.shape[1]):
        step = 1e-6 * (1.0 + np.abs(x0[:, j]))
        d, size = [], 0.0
        for mult in (1.0, 2.0):
            hi, lo = dict(args, **{vname: x0.copy()}), dict(args, **{vname: x0.copy()})
            hi[vname][:, j] += mult * step
            lo[vname][:, j] -= mult * step
            fh, fl = f(hi), f(lo)
            size = np.maximum(size, np.maximum(np.abs(fh), np.abs(fl)))
            d.append((fh - fl) / (2.0 * mult * step[:, None]))
        cols.append((4.0 * d[0] - d[1]) / 3.0)
        noise.append(np.abs(d[0] - d[1]) + 4.0 * eps * size / step[:, None])
    return np.stack(cols, axis=2), np.stack(noise, axis=2)


def _check_linear(sub, pts, rows):
    label = sub.label()
    lin, core = sub.linear, sub.core
    names = sub.layout.entry_names()
    first = None
    for q, xi, e in pts:
        J = sub.jacobians(q, xi, e)
        Fq, Mq = J["Fq"], J["Mq"]
        for a in range(len(rows)):
            Jz = Fq[a][np.ix_(lin, lin)]
            if first is None:
                first = {}
            ref = first.setdefault(a, Jz)
            if not np.allclose(Jz, ref, rtol=1e-10, atol=1e-12 * (1.0 + np.max(np.abs(ref)))):
                i, j = np.unravel_index(np.argmax(np.abs(Jz - ref)), Jz.shape)
                raise ProtocolError(f"{label}: {names[lin[i]]} is declared linear, but d {names[lin[i]]}/d "
                                    f"{names[lin[j]]} changes with the state ({ref[i, j]:.6g}, then {Jz[i, j]:.6g}): "
                                    "its rate must be affine in the linear states with a constant matrix")
            dep = Fq[a][np.ix_(core, lin)]
            if np.any(np.abs(dep) > 1e-12 * (1.0 + np.max(np.abs(Fq[a])))):
                i, j = np.argwhere(np.abs(dep) > 1e-12 * (1.0 + np.max(np.abs(Fq[a]))))[0]
                raise ProtocolError(f"{label}: {names[core[i]]}'s rate depends on {names[lin[j]]}, which is declared "
                                    "linear (no other state's rate may depend on a linear state)")
            if Mq.shape[1] and np.any(np.abs(Mq[a][:, lin]) > 0.0):
                raise ProtocolError(f"{label}: its message depends on a state declared linear")
