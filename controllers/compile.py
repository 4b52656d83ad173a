"""A protocol's description compiled into the two C functions of :mod:`controllers.abi`.

:func:`layout` fixes where everything an equation may take by name sits: the agent's states in
its packed state ``q`` (declaration order), and the parameters, the design's matrices and the
protocol's constants in the parameter buffer ``P`` (those shared by every agent first, then one
row per agent).  From that one table come

* :func:`compiled`: the source of a small module that binds each equation's arguments by
  name to views of ``q``, ``xi``, ``e`` and ``P`` and writes the results into ``out``, for
  every op of :mod:`controllers.abi`, once on real and once on complex numbers, compiled with
  numba ``cfunc`` and cached on disk like the rest (the file is written under numba's cache
  folder, named by a hash of its text and of the protocol's source files, so that an edit of
  either compiles anew);
* :class:`PythonEquations`: the same ops in Python on numpy arrays, calling the equations as
  they are written: what :mod:`controllers.custom` checks a protocol with (Python's own errors
  and tracebacks), and how a compiled call that failed is explained.

The generic compiled code (the Radau step, the loop of whole periods) is not compiled again
for a protocol: it calls the two functions by address.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import os
import re
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers import abi
from controllers.numba_cache import one_compiler
from controllers.protocol import (DESIGN, DESIGN_SHAPES, DIMS, EquationRaised, Message, ProtocolError, equation_names,
                                  hook_name)

__all__ = ["Layout", "layout", "compiled", "PythonEquations", "source_files"]

@dataclass(frozen=True)
class Slot:
    """Where a named value sits in the parameter buffer: offset, shape, per agent, boolean."""

    off: int
    shape: tuple
    per_agent: bool = False
    boolean: bool = False

    @property
    def size(self) -> int:
        return int(np.prod(self.shape)) if self.shape else 1


@dataclass(frozen=True)
class Layout:
    """Where every state, message, output and parameter of a protocol sits, for sizes ``dims``."""

    protocol: type
    dims: dict
    states: tuple          # (name, offset, entries, scalar, linear)
    p: int
    P: int                 # message entries (0: nothing sent)
    outputs: tuple         # (name, offset, entries, scalar, when)
    n_out: int
    slots: dict            # name -> Slot (design, parameters, constants)
    n_shared: int
    stride: int            # the per-agent row

    def state(self, name):
        for st in self.states:
            if st[0] == name:
                return st
        raise KeyError(name)

    @property
    def core(self) -> np.ndarray:
        """Indices in q of the states not declared linear."""
        return np.array([o + j for name, o, d, sc, lin in self.states if not lin for j in range(d)], np.int64)

    @property
    def linear(self) -> np.ndarray:
        """Indices in q of the linear states."""
        return np.array([o + j for name, o, d, sc, lin in self.states if lin for j in range(d)], np.int64)

    def slices(self) -> dict:
        """State name -> index (scalar) or slice of q."""
        return {name: (o if sc else slice(o, o + d)) for name, o, d, sc, lin in self.states}

    def entry_names(self) -> list[str]:
        """A name for every entry of q: ``theta[3]``, ``alpha``."""
        return [name if sc else f"{name}[{j}]" for name, o, d, sc, lin in self.states for j in range(d)]

    def signature(self) -> str:
        """What the generated code depends on (not the values)."""
        slots = ";".join(f"{k}:{s.off}:{s.shape}:{int(s.per_agent)}:{int(s.boolean)}" for k, s in
                         sorted(self.slots.items()))
        return (f"{self.dims}|{self.states}|{self.P}|{self.outputs}|{slots}|{self.n_shared}|{self.stride}")


def _args(fn) -> list[str]:
    return list(inspect.signature(fn).parameters)


def layout(protocol: type, dims: dict, params: dict, constants: dict) -> Layout:
    """The layout of ``protocol`` for sizes ``dims`` (n, m, s), parameter values ``params`` (which
    fix the message's size) and the shapes of its ``constants`` (name -> array)."""
    states, off = [], 0
    for name, st in protocol.states.items():
        d = st.dim(dims)
        states.append((name, off, d, st.size is None, st.linear))
        off += d
    outputs, o_off = [], 0
    for name, o in protocol.outputs.items():
        d = o.dim(dims)
        outputs.append((name, o_off, d, o.size is None, o.when))
        o_off += d
    slots, shared, per = {}, 0, 0
    entries = [(k, tuple(dims[x] for x in shp), k == "S", False) for k, shp in DESIGN_SHAPES.items()]
    for name, prm in protocol.params.items():
        shp = () if prm.shape is None else tuple(dims[x] if isinstance(x, str) else int(x) for x in prm.shape)
        entries.append((name, shp, prm.per_agent, prm.boolean))
    for name, v in constants.items():
        entries.append((name, tuple(np.shape(v)), False, False))
    for name, shp, pa, boolean in entries:
        size = int(np.prod(shp)) if shp else 1
        if pa:
            slots[name] = Slot(per, shp, True, boolean)
            per += size
        else:
            slots[name] = Slot(shared, shp, False, boolean)
            shared += size
    return Layout(protocol=protocol, dims=dict(dims), states=tuple(states), p=off,
                  P=protocol.message_size(dims, params), outputs=tuple(outputs), n_out=o_off, slots=slots,
                  n_shared=shared, stride=per)


def parameter_buffer(lay: Layout, values: dict, N: int) -> np.ndarray:
    """The buffer P of ``N`` agents: ``values`` name -> array ((N,) + shape for a per-agent one)."""
    buf = np.zeros(lay.n_shared + N * lay.stride)
    rows = buf[lay.n_shared:].reshape(N, lay.stride) if lay.stride else None
    for name, sl in lay.slots.items():
        v = np.asarray(values[name], float)
        if sl.per_agent:
            rows[:, sl.off:sl.off + sl.size] = v.reshape(N, sl.size)
        else:
            buf[sl.off:sl.off + sl.size] = v.reshape(sl.size)
    return buf


# ----------------------------------------------------------------------------- binding
class _Binder:
    """How each argument name of an equation is found, for the generated code (an expression) and
    for Python (a value)."""

    def __init__(self, lay: Layout, key: str, extra=()):
        self.lay, self.key = lay, key
        self.states = {name: (o, d, sc) for name, o, d, sc, lin in lay.states}
        self.extra = set(extra)

    def known(self, name: str) -> bool:
        return (name in self.states or name in self.extra or name in DIMS or name in self.lay.slots)

    def expr(self, name: str, cplx: bool) -> str:
        lay = self.lay
        if name in self.extra:
            return name
        if name in self.states:
            o, d, sc = self.states[name]
            return f"q[{o}]" if sc else f"q[{o}:{o + d}]"
        if name in DIMS:
            return str(lay.dims[name])
        sl = lay.slots[name]
        base = "base + " if sl.per_agent else ""
        if not sl.shape:
            return f"(P[{base}{sl.off}] != 0.0)" if sl.boolean else f"P[{base}{sl.off}]"
        return f"carray(at({'PC' if cplx else 'P'}, {base}{sl.off}), {sl.shape})"

    def value(self, name: str, q, extra: dict, row: np.ndarray, buf: np.ndarray):
        lay = self.lay
        if name in self.extra:
            return extra[name]
        if name in self.states:
            o, d, sc = self.states[name]
            return q[o] if sc else q[o:o + d]
        if name in DIMS:
            return lay.dims[name]
        sl = lay.slots[name]
        src = row if sl.per_agent else buf
        v = src[sl.off:sl.off + sl.size]
        if not sl.shape:
            return bool(v[0] != 0.0) if sl.boolean else float(v[0])
        return v.reshape(sl.shape)


def _ident(key: str) -> str:
    """The generated module's name of an equation: ``rate:theta`` -> ``eq_rate_theta``."""
    return "eq_" + "".join(ch if ch.isalnum() else "_" for ch in key)


def _call(key: str, fn, binder: _Binder, cplx: bool) -> str:
    return f"{_ident(key)}(" + ", ".join(binder.expr(a, cplx) for a in _args(fn)) + ")"


def _message_expr(lay: Layout, eqs: dict, cplx: bool) -> str:
    sends = lay.protocol.sends
    if isinstance(sends, str):
        o, d, sc = next((o, d, sc) for name, o, d, sc, lin in lay.states if name == sends)
        return f"q[{o}:{o + d}]"
    return _call("message", eqs["message"], _Binder(lay, "message", ("t", "xi")), cplx)


def _rates_lines(lay: Layout, eqs: dict, which: str, cplx: bool, ind: str) -> list[str]:
    """Lines writing the rates of the states ``which`` ("core" or "linear"), each by its own rate
    function, into o."""
    binder = _Binder(lay, "rates", ("t", "xi", "e"))
    lines = []
    for j, (name, o, d, sc, lin) in enumerate(lay.states):
        if lin == (which == "linear"):
            lines.append(f"{ind}r{j} = {_call(f'rate:{name}', eqs[f'rate:{name}'], binder, cplx)}")
            lines += _store(f"r{j}", o, d, sc, ind)
    return lines


def _store(src: str, o: int, d: int, scalar: bool, ind: str) -> list[str]:
    """Lines writing ``src`` into o[o:o+d] entry by entry (no slice assignment: its shape check
    would compile numba's string formatting); shapes are checked in Python before."""
    if scalar:
        return [f"{ind}o[{o}] = {src}"]
    return [f"{ind}v = {src}", f"{ind}for j in range({d}):", f"{ind}    o[{o} + j] = v[j]"]


def _source(lay: Layout, eqs: dict, token: str, label: str, stamp: str) -> str:
    """The generated module: the real and the complex C function, each evaluating the ops as its
    own body: it returns 1, 0 for an unknown op, and 0 where an equation raised (numba's wrapper
    returns its zeroed result then)."""
    n, m = lay.dims["n"], lay.dims["m"]
    p, P, no = lay.p, lay.P, lay.n_out
    L = [f"# generated by controllers.compile for {label}; sources {stamp}",
         "import numpy as np",
         "from numba import carray, cfunc",
         "from controllers.abi import SIGNATURE, at",
         "from controllers.compile import registered",
         "",
         f"EQ = registered({token!r})"]
    L += [f"{_ident(k)} = EQ[{k!r}]" for k in eqs if k != "constants"]
    ind = "    "
    ctl = _Binder(lay, "control", ("t", "xi", "e"))
    for cplx in (False, True):
        T = "np.complex128" if cplx else "np.float64"
        given_e = [f"{ind}e = carray(c, ({P},), {T})"]
        core = [] if "rates" in eqs else _rates_lines(lay, eqs, "core", cplx, ind + "    ")
        lin = [] if "rates" in eqs else _rates_lines(lay, eqs, "linear", cplx, ind + "    ")
        rates = given_e + [f"{ind}o = carray(out, ({p},), {T})"]
        if "rates" in eqs:               # one function gives every rate: evaluated once, stored as asked
            rates.append(f"{ind}r = {_call('rates', eqs['rates'], _Binder(lay, 'rates', ('t', 'xi', 'e')), cplx)}")
            for j, (name, o, d, sc, linear) in enumerate(lay.states):
                rates.append(f"{ind}if op != {abi.CORE if linear else abi.LINEAR}:")
                rates += _store(f"r[{j}]" if len(lay.states) > 1 else "r", o, d, sc, ind + "    ")
        else:
            if core:
                rates += [f"{ind}if op != {abi.LINEAR}:"] + core
            if lin:
                rates += [f"{ind}if op != {abi.CORE}:"] + lin
        body = {
            (abi.RATES, abi.CORE, abi.LINEAR): rates,
            (abi.CONTROL,): given_e + [f"{ind}o = carray(out, ({m},), {T})"]
                            + _store(_call("control", eqs["control"], ctl, cplx), 0, m, False, ind),
            (abi.MESSAGE,): [f"{ind}o = carray(out, ({P},), {T})"]
                            + (_store(_message_expr(lay, eqs, cplx), 0, P, False, ind) if P else []),
        }
        if not cplx:
            outs = given_e + [f"{ind}o = carray(out, ({max(no, 1)},), {T})"]
            for name, o, d, sc, when in lay.outputs:
                call = _call(f"output:{name}", eqs[f"output:{name}"], _Binder(lay, "output", ("t", "xi", "e")), cplx)
                if when is None:
                    outs += _store(call, o, d, sc, ind)
                else:
                    outs += ([f"{ind}if {_Binder(lay, 'when').expr(when, cplx)}:"] + _store(call, o, d, sc, ind + "    ")
                             + [f"{ind}else:", f"{ind}    for j in range({d}):", f"{ind}        o[{o} + j] = np.nan"])
            body[(abi.OUTPUTS,)] = outs
            if "send_when" in eqs:
                tb = _Binder(lay, "send_when", ("t", "e", "sent", "message"))
                body[(abi.TRIGGER,)] = ([f"{ind}sent = carray(b, ({P},), {T})", f"{ind}e = carray(c, ({P},), {T})",
                                         f"{ind}o = carray(out, (1,), {T})",
                                         f"{ind}message = {_message_expr(lay, eqs, cplx)}" if P else f"{ind}message = sent",
                                         f"{ind}o[0] = 1.0 if {_call('send_when', eqs['send_when'], tb, cplx)} else 0.0"])
            if "rates_jacobian" in eqs:
                jb = _Binder(lay, "rates_jacobian", ("t", "xi", "e"))
                body[(abi.RATES_JACOBIAN,)] = (
                    given_e + [f"{ind}o = carray(out, ({p * (p + n + P)},), {T})",
                               f"{ind}Fq, Fxi, Fe = {_call('rates_jacobian', eqs['rates_jacobian'], jb, cplx)}"]
                    + [ln for blk, w, off in (("Fq", p, 0), ("Fxi", n, p * p), ("Fe", P, p * (p + n)))
                       for ln in (f"{ind}for a_ in range({p}):", f"{ind}    for b_ in range({w}):",
                                  f"{ind}        o[{off} + a_ * {w} + b_] = {blk}[a_, b_]")])
        kind = "complex" if cplx else "real"
        # the ops are the C function's own body: a function of their own called by it would be
        # optimised and made machine code twice, alone and again inside the C function
        L += ["", "", "@cfunc(SIGNATURE, cache=True, error_model='numpy', nogil=True)",
              f"def protocol_{kind}(op, P, PC, i, t, a, b, c, out):",
              f"    base = {lay.n_shared} + i * {lay.stride}",
              f"    q = carray(a, ({p},), {T})",
              f"    xi = carray(b, ({n},), {T})"]
        for k, (ops, lines) in enumerate(body.items()):
            cond = " or ".join(f"op == {o}" for o in ops)
            L += [f"    {'if' if k == 0 else 'elif'} {cond}:"]
            L += ["    " + ln for ln in lines] or ["        pass"]
        L += ["    else:", "        return 0", "    return 1"]
    return "\n".join(L) + "\n"


# ------------------------------------------------------------------------- compiling
_REGISTRY: dict = {}
_LOADED: dict = {}
_LOCK = threading.Lock()


def registered(token: str) -> dict:
    """The compiled equations (numba dispatchers by key) of the protocol registered as ``token``."""
    return _REGISTRY[token]


def source_files(protocol: type) -> list[Path]:
    """The files a protocol's equations come from: the file of its class and of every equation
    (and every function they call from the project or the user's folder, a level deep)."""
    files, seen = set(), set()

    def add(obj, depth):
        fn = getattr(obj, "py_func", obj)
        if id(fn) in seen or not callable(fn):
            return
        seen.add(id(fn))
        try:
            f = inspect.getsourcefile(fn)
        except TypeError:
            return
        if f is None or "site-packages" in f or f.startswith(sys.prefix) and "site-packages" in f:
            return
        files.add(Path(f).resolve())
        code = getattr(fn, "__code__", None)
        if code is not None and depth < 3:
            g = getattr(fn, "__globals__", {})
            for name in code.co_names:
                if name in g and callable(g[name]) and not isinstance(g[name], type):
                    add(g[name], depth + 1)
    try:
        files.add(Path(inspect.getsourcefile(protocol)).resolve())
    except TypeError:
        pass
    for fn in equation_names(protocol).values():
        add(fn, 0)
    return sorted(files)


def _user_function(obj) -> bool:
    """A plain Python function of the user's or the project's files (not a library's)."""
    import types as _types
    if not isinstance(obj, _types.FunctionType) or getattr(obj, "__dacdr_equation__", False):
        return False
    try:
        f = inspect.getsourcefile(obj)
    except TypeError:
        return False
    return f is not None and "site-packages" not in f and not f.startswith(sys.base_prefix)


def callable_helpers(protocol: type) -> None:
    """Make every plain function the equations call (from their file or a module of the user's,
    a few levels deep) callable from compiled code, as :func:`controllers.protocol.equation` does,
    so that a protocol's helpers need no decorator."""
    from controllers.protocol import equation as _equation
    seen = set()

    def walk(fn, depth):
        code = getattr(fn, "__code__", None)
        if code is None or depth > 6:
            return
        g = getattr(fn, "__globals__", {})
        names = set(code.co_names)
        for const in code.co_consts:                       # nested functions and lambdas
            if hasattr(const, "co_names"):
                names |= set(const.co_names)
        for name in names:
            obj = g.get(name)
            cands = [obj]
            if inspect.ismodule(obj):                          # module.helper
                cands = [getattr(obj, a, None) for a in names]
            for c in cands:
                if _user_function(c) and id(c) not in seen:
                    seen.add(id(c))
                    walk(c, depth + 1)
                    _equation(c)

    for key, fn in equation_names(protocol).items():
        if key != "constants":
            walk(fn, 0)


def _stamp(protocol: type) -> str:
    h = hashlib.sha1()
    for f in source_files(protocol):
        h.update(str(f).encode())
        try:
            h.update(f.read_bytes())
        except OSError:
            pass
    return h.hexdigest()[:16]


def _folder() -> Path:
    import numba
    base = numba.config.CACHE_DIR or os.path.join(os.path.expanduser("~"), ".cache", "dacdr", "numba")
    return Path(base) / "protocols"


def compiled(lay: Layout) -> tuple[int, int, object]:
    """The addresses of the real and complex C functions of a protocol's layout, compiled (or read
    from numba's cache) once per process; and the module that holds them.

    Raises ProtocolError naming the protocol when numba cannot compile an equation."""
    protocol = lay.protocol
    eqs = equation_names(protocol)
    stamp = _stamp(protocol)
    key = (id(protocol), lay.signature(), stamp)
    with _LOCK:
        if key in _LOADED:
            return _LOADED[key]
        label = protocol.label()
        token = hashlib.sha1(f"{protocol.__module__}.{protocol.__qualname__}|{lay.signature()}|{stamp}".encode()
                             ).hexdigest()[:20]
        callable_helpers(protocol)
        text = _source(lay, eqs, token, label, stamp)
        folder = _folder()
        path = folder / f"{_safe(protocol.name)}_{token}.py"
        try:
            folder.mkdir(parents=True, exist_ok=True)
            if not path.is_file() or path.read_text() != text:
                tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
                tmp.write_text(text)
                os.replace(tmp, path)                 # whole or not at all, for processes racing
        except OSError as exc:
            raise ProtocolError(f"{label}: cannot write its compiled code to {folder}: {exc.strerror}") from None
        modname = f"dacdr_glue_{token}"
        try:
            module = _load(modname, path, token, eqs, inline=True)
        except Exception:
            try:             # numba's error names no equation where they were inlined: compiled apart, it does
                module = _load(modname, path, token, eqs, inline=False)
            except Exception as exc:
                raise ProtocolError(f"{label}: numba cannot compile its equations"
                                    f"{_where(exc, eqs, {f.name for f in source_files(protocol)})}: "
                                    f"{_first_line(exc)}{_hint(exc)}") from None
        out = (module.protocol_real.address, module.protocol_complex.address, module)
        _LOADED[key] = out
        return out


def _load(modname: str, path: Path, token: str, eqs: dict, *, inline: bool):
    """Import the generated module at ``path`` as ``modname``: its C functions compiled (or read
    from numba's cache) with the equations ``eqs`` registered as ``token``, inlined into their
    bodies (``inline``: numba types each where it is called and optimises it once, inside the C
    function, instead of compiling it apart first) or called.  Raises numba's error."""
    import numba
    _REGISTRY[token] = {k: numba.njit(error_model="numpy", inline="always" if inline else "never")(fn)
                        for k, fn in eqs.items() if k != "constants"}
    spec = importlib.util.spec_from_file_location(modname, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[modname] = module            # numba finds a function's module there (its cache needs it)
    try:
        with one_compiler(modname):          # one process of those sharing the cache compiles it
            spec.loader.exec_module(module)
    except Exception:
        del sys.modules[modname]
        raise
    return module


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in str(name))[:40] or "protocol"


def _where(exc, eqs, files) -> str:
    """Which equation, and its line, numba was compiling where it failed (a lowering error's
    message names neither): the innermost frame of the traceback that compiles one of the
    protocol's equations ``eqs`` (a dispatcher's, a compiler's or a type inference's function),
    and the last statement of that equation's file a frame below it was at; then, where the
    failure was inside a function of the user's that the equation calls (a helper), that
    function and its own line, as the innermost frame of numba's message names them; "" where
    none.  ``files``: the names of the protocol's source files."""
    by_id = {id(fn): key for key, fn in eqs.items()}
    found, line, tb = None, None, exc.__traceback__
    while tb is not None:
        local = tb.tb_frame.f_locals
        me = local.get("self")
        for fn in (getattr(me, "py_func", None), getattr(getattr(me, "func_id", None), "func", None)):
            if fn is not None and id(fn) in by_id and by_id[id(fn)] != found:   # the same one deeper keeps its line
                found, line = by_id[id(fn)], None
        if found is not None:
            for name in ("inst", "stmt", "expr", "loc"):
                loc = getattr(local.get(name), "loc", local.get(name))
                if getattr(loc, "filename", None) == eqs[found].__code__.co_filename and getattr(loc, "line", None):
                    line = loc.line
        tb = tb.tb_next
    frames = [(m.group(3), Path(m.group(1)).name, int(m.group(2)))       # innermost first, as numba nests them
              for m in re.finditer(r'File "([^"]+)", line (\d+):\s*\n\s*def (\w+)\(', str(exc))]
    names = {getattr(fn, "__name__", None): key for key, fn in eqs.items()}
    if found is None:        # a typing error: its message quotes the function and line it was typing
        for fname, file, ln in frames:
            key = names.get(fname)
            if key is not None and Path(eqs[key].__code__.co_filename).name == file:
                found, line = key, ln
                break
    if found is None:
        return ""
    fn = eqs[found]
    where = f" ({hook_name(found, fn)}, {Path(fn.__code__.co_filename).name}" + (f", line {line}" if line else "")
    helper = next(((f, file, ln) for f, file, ln in frames if f not in names and file in files), None)
    if helper is not None:
        where += f"; in {helper[0]}(), {helper[1]}, line {helper[2]}"
    return where + ")"


def _hint(exc) -> str:
    """What to write instead, where numba failed on complex numbers (the complex copy of the
    equations, for their derivatives by complex step): an order of them, or one stored into a
    real array."""
    text = str(exc)
    compared = re.search(r"function (?:lt|gt|le|ge)>\((?:[^)]*, )?complex", text)      # lowering a < of complex
    clipped = re.search(r">>> (?:min|max)\([^)]*complex", text)                       # typing min(complex, ...)
    if compared or clipped:
        return (" (the derivatives run the equations on complex numbers, which have no order: compare the real "
                "part of a state, xi or e and keep the value itself where it passes, x if x.real < c else "
                "c + 0.0 * x; min(x.real, c) would drop its derivative)")
    if re.search(r"Function\(<function \w+ at [^>]*>\) found for signature:\s*>>> \w+\([^)]*complex", text):
        return (" (the derivatives call it with complex numbers: where it fills an array it made real, "
                "np.zeros(...), make that array from its input instead, v * 0.0)")
    if re.search(r">>> setitem\(array\(float64, [^)]*\), .*complex", text):             # a complex into a real array
        return (" (the derivatives run the equations on complex numbers, which an array made real, "
                "np.zeros(...), cannot hold: make that array from one of the equation's inputs instead, x * 0.0 for "
                "an input x)")
    return ""


def _first_line(exc) -> str:
    """The line of a numba error that says what failed (its messages run to dozens of lines)."""
    text = str(exc)
    inner = "raised a specific error:"         # a function the equation calls failed: that failure
    if inner in text:
        text = text[text.rindex(inner) + len(inner):]
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    for pat in ("No implementation of function", "Unknown attribute", "Untyped global name", "Cannot unify",
                "Invalid use of", "Cannot determine Numba type", "NameError", "non-precise type"):
        for i, ln in enumerate(lines):
            if pat in ln:
                nxt = next((x for x in lines[i + 1:i + 4] if x.startswith(">>>")), "")
                return f"{type(exc).__name__}: {ln}{(' ' + nxt) if nxt else ''}"[:400]
    return f"{type(exc).__name__}: {lines[0] if lines else ''}"[:400]


# --------------------------------------------------------------------------- Python
class PythonEquations:
    """The ops of :mod:`controllers.abi` in Python on numpy arrays, calling the equations as
    written: for checks and for explaining a compiled call that failed.  Raises what the
    equations raise, or ProtocolError naming the equation and the state for a result of the
    wrong shape."""

    def __init__(self, lay: Layout, buf: np.ndarray):
        self.lay, self.buf = lay, buf
        self.eqs = equation_names(lay.protocol)

    def _row(self, i):
        lay = self.lay
        return self.buf[lay.n_shared + i * lay.stride:lay.n_shared + (i + 1) * lay.stride]

    def _apply(self, key, binder, q, extra, i):
        fn = self.eqs[key]
        row = self._row(i)
        args = [binder.value(a, q, extra, row, self.buf) for a in _args(fn)]
        try:
            return fn(*args)
        except ProtocolError:
            raise
        except Exception as exc:
            raise EquationRaised(hook_name(key, fn), exc) from exc

    def message(self, q, xi, t, i):
        lay = self.lay
        if lay.P == 0:
            return np.zeros(0)
        sends = lay.protocol.sends
        if isinstance(sends, str):
            o, d, sc = _Binder(lay, "m").states[sends]
            return np.array(q[o:o + d], dtype=q.dtype)
        v = self._apply("message", _Binder(lay, "message", ("t", "xi")), q, {"t": t, "xi": xi}, i)
        return self._shaped(v, (lay.P,), "message()", "the message")

    def rates(self, q, xi, e, t, i):
        lay = self.lay
        out = np.zeros(lay.p, dtype=np.result_type(q.dtype, xi.dtype, e.dtype, float))
        binder = _Binder(lay, "rates", ("t", "xi", "e"))
        extra = {"t": t, "xi": xi, "e": e}
        if "rates" in self.eqs:
            r = self._apply("rates", binder, q, extra, i)
            many = len(lay.states) > 1
            if many and (not isinstance(r, tuple) or len(r) != len(lay.states)):
                got = f"{len(r)} values" if isinstance(r, tuple) else f"one value of shape {np.shape(r)}"
                raise ProtocolError(f"{lay.protocol.label()}: rates() returned {got}; expected a tuple of "
                                    f"{len(lay.states)} (one rate per state: {', '.join(s[0] for s in lay.states)})")
            parts = r if many else (r,)
        else:
            parts = [self._apply(f"rate:{name}", binder, q, extra, i) for name, *_ in lay.states]
        for (name, o, d, sc, lin), v in zip(lay.states, parts):
            hook = "rates()" if "rates" in self.eqs else hook_name(f"rate:{name}", self.eqs[f"rate:{name}"])
            out[o:o + d] = self._shaped(v, () if sc else (d,), hook, f"the rate of {name}")
        return out

    def control(self, q, xi, e, t, i):
        v = self._apply("control", _Binder(self.lay, "control", ("t", "xi", "e")), q, {"t": t, "xi": xi, "e": e}, i)
        return self._shaped(v, (self.lay.dims["m"],), "control()", "the input u")

    def outputs(self, q, xi, e, t, i):
        lay = self.lay
        out = np.full(lay.n_out, np.nan)
        for name, o, d, sc, when in lay.outputs:
            if when is not None and not _Binder(lay, "when").value(when, q, {}, self._row(i), self.buf):
                continue
            v = self._apply(f"output:{name}", _Binder(lay, "output", ("t", "xi", "e")), q,
                            {"t": t, "xi": xi, "e": e}, i)
            out[o:o + d] = self._shaped(v, () if sc else (d,), f"the output {name}", f"the output {name}")
        return out

    def send_when(self, q, sent, e, t, i):
        xi = np.zeros(self.lay.dims["n"])
        message = self.message(q, xi, t, i) if self.lay.P else sent
        v = self._apply("send_when", _Binder(self.lay, "send_when", ("t", "e", "sent", "message")), q,
                        {"t": t, "e": e, "sent": sent, "message": message}, i)
        if not isinstance(v, (bool, np.bool_)):
            shape = f" of shape {np.shape(v)}" if np.ndim(v) else ""
            hint = (": one test of the whole message, a norm (sq(x - sent) > delta * delta for a sent state x) or "
                    "np.any(...)"
                    if np.ndim(v) else "")
            raise ProtocolError(f"{self.lay.protocol.label()}: send_when() returned {type(v).__name__}{shape}; expected a "
                                f"boolean (True: the agent sends now){hint}")
        return bool(v)

    def rates_jacobian(self, q, xi, e, t, i):
        lay = self.lay
        v = self._apply("rates_jacobian", _Binder(lay, "rates_jacobian", ("t", "xi", "e")), q,
                        {"t": t, "xi": xi, "e": e}, i)
        n, p, P = lay.dims["n"], lay.p, lay.P
        if not isinstance(v, tuple) or len(v) != 3:
            raise ProtocolError(f"{lay.protocol.label()}: rates_jacobian() should return (Fq, Fxi, Fe), the rates' "
                                f"derivatives by the states ({p}), xi ({n}) and e ({P})")
        return tuple(self._shaped(a, shp, "rates_jacobian()", what) for a, shp, what in
                     zip(v, ((p, p), (p, n), (p, P)), ("Fq", "Fxi", "Fe")))

    def _shaped(self, v, shape, hook, what):
        a = np.asarray(v)
        if a.dtype.kind not in "fcib":
            raise ProtocolError(f"{self.lay.protocol.label()}: {hook} gave {what} as {type(v).__name__}; expected numbers")
        if a.shape != shape:
            want = "a scalar" if shape == () else f"shape {shape}"
            raise ProtocolError(f"{self.lay.protocol.label()}: {hook} gave {what} of shape {a.shape}; expected {want}")
        return a


def constants_of(protocol: type, values: dict, dims: dict) -> dict:
    """The protocol's ``constants`` (name -> array), computed from the design and its shared
    parameters (``values``: name -> value)."""
    fn = protocol.equation("constants")
    if fn is None:
        return {}
    args = _args(fn)
    missing = [a for a in args if a not in values and a not in dims]
    if missing:
        raise ProtocolError(f"{protocol.label()}: constants() takes {missing[0]!r}, which is no design quantity nor "
                            "shared parameter (constants are computed once, from the design and the parameters every "
                            f"agent shares: {', '.join(sorted(values))})")
    out = fn(*[values[a] if a in values else dims[a] for a in args])
    if not isinstance(out, dict) or not all(isinstance(k, str) for k in out):
        raise ProtocolError(f"{protocol.label()}: constants() should return a dict of name -> array")
    return {k: np.asarray(v, float) for k, v in out.items()}


__all__ += ["parameter_buffer", "registered", "constants_of", "Slot", "DESIGN", "callable_helpers"]
