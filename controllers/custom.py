"""Protocols of your own: load a subclass named in an experiment file, check its derivatives.

An experiment names one with ``[protocol] class = "FILE.py:ClassName"`` (a file, relative to
the experiment file) or ``"package.module:ClassName"``.  The class subclasses the built-in
protocol of ``[protocol] kind`` (StaticCoupling for "static", AdaptiveObserver for
"adaptive", LvBaseline for "lv", NoControl for "none") and is built with the same keyword
arguments (:func:`controllers.make_protocol`).  It runs on every plant: the continuous-time
reference integrates its ``rates`` with its ``jacobians`` (analytic, so they must agree:
:func:`check_jacobians`), and the sampled-data controllers step it on the vectorised numpy
path (the compiled step is the built-in protocols' only).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
from pathlib import Path

import numpy as np

__all__ = ["load_class", "check_jacobians", "JacobianMismatch"]


class JacobianMismatch(ValueError):
    """A protocol's ``jacobians`` disagree with finite differences of its rates or inputs."""


def load_class(spec: str) -> type:
    """The class named by ``"FILE.py:ClassName"`` (an absolute path) or ``"module:ClassName"``.

    Raises ValueError with what is missing, or what importing the file raised."""
    where, _, name = spec.rpartition(":")
    if where.endswith(".py"):
        path = Path(where)
        if not path.is_file():
            raise ValueError(f"no file {path}")
        modname = "dacdr_protocol_" + hashlib.sha1(str(path).encode()).hexdigest()[:12]
        spec_ = importlib.util.spec_from_file_location(modname, path)
        module = importlib.util.module_from_spec(spec_)
        sys.modules[modname] = module            # dataclasses and pickling look the module up
        try:
            spec_.loader.exec_module(module)
        except Exception as exc:
            del sys.modules[modname]
            raise ValueError(f"importing {path} failed: {type(exc).__name__}: {exc}") from None
    else:
        try:
            module = importlib.import_module(where)
        except Exception as exc:
            raise ValueError(f"importing module {where!r} failed: {type(exc).__name__}: {exc}") from None
    cls = getattr(module, name, None)
    if not isinstance(cls, type):
        raise ValueError(f"{where} has no class {name}")
    return cls


def _sample_point(protocol, rng):
    """A state, measurement, messages and nominal-input messages of every agent, moderate in size
    and with alpha_i > b_i > 0."""
    k, n, m, lay = protocol.k, protocol.n, protocol.m, protocol.layout
    q = rng.uniform(-1.0, 1.0, size=(k, lay.p))
    q[:, lay.alpha] = rng.uniform(1.0, 2.0, size=k)
    q[:, lay.b] = rng.uniform(0.1, 0.9, size=k)
    return q, rng.uniform(-1.0, 1.0, size=(k, n)), rng.uniform(-1.0, 1.0, size=(k, n)), rng.uniform(-1.0, 1.0,
                                                                                                   size=(k, m))


def check_jacobians(protocol, *, points: int = 3, seed: int = 0, rtol: float = 1e-5) -> None:
    """Check ``protocol.jacobians`` against central differences of its ``rates``, ``nominal`` and
    ``control`` at a few random states (every agent at once), and raise :class:`JacobianMismatch`
    naming the first block and entry off by more than ``rtol`` of the block's scale.

    The continuous-time reference integrates with these Jacobians, and a stiff solver with a wrong
    one converges slowly or not at all, or steps wrongly, without saying why."""
    rng = np.random.default_rng(seed)
    needs_w = bool(protocol.needs_w)
    funcs = {"F": ("rates", lambda a: protocol.rates(a["q"], a["xi"], a["e"], a["w"] if needs_w else None)),
             "N": ("nominal", lambda a: protocol.nominal(a["q"], a["xi"], a["e"])),
             "U": ("control", lambda a: protocol.control(a["q"], a["xi"], a["e"]))}
    for _ in range(points):
        q, xi, e, w = _sample_point(protocol, rng)
        J = protocol.jacobians(q, xi, e)
        args = {"q": q, "xi": xi, "e": e, "w": w}
        for fname, (label, f) in funcs.items():
            for vname in ("q", "xi", "e") + (("w",) if fname == "F" and needs_w else ()):
                key = f"{fname}{vname}"
                x0 = args[vname]
                cols = []
                for j in range(x0.shape[1]):
                    step = 1e-6 * (1.0 + np.abs(x0[:, j]))
                    hi, lo = dict(args, **{vname: x0.copy()}), dict(args, **{vname: x0.copy()})
                    hi[vname][:, j] += step
                    lo[vname][:, j] -= step
                    cols.append((f(hi) - f(lo)) / (2.0 * step[:, None]))
                fd = np.stack(cols, axis=2)
                given = np.asarray(J[key], float) if key in J else None
                if given is None or given.shape != fd.shape:
                    raise JacobianMismatch(f"jacobians()[{key!r}] has shape "
                                           f"{None if given is None else given.shape}; expected {fd.shape}")
                bad = np.abs(given - fd) > rtol * (1.0 + np.max(np.abs(fd)))
                if np.any(bad):
                    a, i, j = np.argwhere(bad)[0]
                    raise JacobianMismatch(
                        f"jacobians()[{key!r}] disagrees with central differences of {label}(): agent row {a}, "
                        f"entry [{i}, {j}] is {given[a, i, j]:.6g}, differences give {fd[a, i, j]:.6g}")
