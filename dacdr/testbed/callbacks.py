"""Process-wide MuJoCo callbacks, installed and removed by a context manager.

MuJoCo's ``mjcb_control`` is one global slot.  :func:`control_callback` registers a
handler for one ``MjData`` only; a single dispatcher is installed while any handler is
registered and calls the handler of the data being stepped (or the callback that was
installed before, for any other data).  Leaving the context unregisters the handler,
and the previous callback is restored when none is left, so two simulations in one
process cannot interfere.  Compiling a model while a callback is installed fails in
MuJoCo's bindings, so scenes are compiled inside :func:`suspended`.

A handler may come with a native twin (:class:`dacdr.testbed.forces.NativeSlot`): while
every registered handler has one and no callback of someone else's was installed before,
the slot is the C callback of :func:`dacdr.testbed.forces.native_stage_callback`, which
MuJoCo calls without entering Python (same forces, bit for bit).  Otherwise the Python
dispatcher runs every handler.  ``native_active()`` says which is installed, and while the
C callback is, :func:`c_mj_step` gives the address of MuJoCo's C ``mj_step`` itself, so that
a period's physics can be stepped from compiled code on any thread, beside other work.
"""

from __future__ import annotations

import ctypes
import glob
import os
import threading
from contextlib import contextmanager

import mujoco

__all__ = ["control_callback", "suspended", "native_active", "c_mj_step", "raw_addresses"]

_lock = threading.RLock()          # re-entrant: raw_addresses runs inside _install too
_handlers: dict[int, object] = {}          # id(MjData) -> handler (callbacks get the very MjData object)
_natives: dict[int, object] = {}          # id(MjData) -> its NativeSlot (registered in the table)
_previous = None
_installed = None                          # what this module put in the slot: _dispatch or the C callback


def _dispatch(model, data):
    h = _handlers.get(id(data))
    if h is not None:
        h(model, data)
    elif _previous is not None:
        _previous(model, data)


@contextmanager
def suspended():
    """Remove ``mjcb_control`` for the duration (model compilation calls it with data the
    Python bindings cannot wrap, which fails the compile), then put it back."""
    with _lock:
        current = mujoco.get_mjcb_control()
        mujoco.set_mjcb_control(None)
    try:
        yield
    finally:
        with _lock:
            mujoco.set_mjcb_control(current)


def native_active() -> bool:
    """True while the C callback (no Python per stage) is the installed ``mjcb_control``."""
    return _installed is not None and _installed is not _dispatch


def c_mj_step() -> int | None:
    """The address of C ``mj_step(const mjModel *, mjData *)`` in the MuJoCo library the
    bindings run, while the C callback is installed (stepping then never enters Python);
    else None.  The library is checked to be the bindings' own: its ``mjcb_control`` must
    be the C callback installed through the bindings (a second copy of the library would
    step without it)."""
    if not native_active():
        return None
    if "mj_step" not in _lib:
        _lib["mj_step"] = _find_mj_step()
    found = _lib["mj_step"]
    if found is None:
        return None
    step, cb_slot = found
    return step if cb_slot.value == ctypes.cast(_installed, ctypes.c_void_p).value else None


_lib: dict = {}

_RECORDER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)


def raw_addresses(model: mujoco.MjModel, data: mujoco.MjData) -> tuple[int, int]:
    """The C addresses of ``model`` and ``data`` (``mjModel *``, ``mjData *``), as MuJoCo itself
    hands them to a C callback: one ``mj_forward`` with a recording ``mjcb_control`` in the slot,
    the slot put back at once (under this module's lock; the bindings' public API has no
    address).  ``mj_forward`` writes only what it derives from the state, as any forward does."""
    me, seen = threading.get_ident(), []
    recorder = _RECORDER(lambda m_, d_: seen.append((m_, d_)) if threading.get_ident() == me else None)
    with _lock:
        current = mujoco.get_mjcb_control()
        mujoco.set_mjcb_control(recorder)
        try:
            mujoco.mj_forward(model, data)
        finally:
            mujoco.set_mjcb_control(current)
    if not seen:                                   # pragma: no cover - MuJoCo calls it in every forward
        raise RuntimeError("mjcb_control was not called by mj_forward")
    return int(seen[0][0]), int(seen[0][1])


def _find_mj_step():
    here = os.path.dirname(mujoco.__file__)
    for path in sorted(glob.glob(os.path.join(here, "libmujoco.so*")) + glob.glob(os.path.join(here, "libmujoco*.dylib"))
                       + glob.glob(os.path.join(here, "mujoco.dll"))):
        try:
            lib = ctypes.CDLL(path)
            return (ctypes.cast(lib.mj_step, ctypes.c_void_p).value, ctypes.c_void_p.in_dll(lib, "mjcb_control"))
        except (OSError, AttributeError, ValueError):
            continue
    return None


def _install() -> None:
    """Put the right callback in the slot for the handlers now registered (lock held)."""
    global _installed
    if _handlers:
        want = _dispatch
        if _previous is None and len(_natives) == len(_handlers):
            from dacdr.testbed.forces import native_stage_callback
            want = native_stage_callback() or _dispatch
    else:
        want = _previous
    if want is not _installed:
        mujoco.set_mjcb_control(want)
        _installed = want if _handlers else None


@contextmanager
def control_callback(data: mujoco.MjData, handler, native=None):
    """Call ``handler(model, data)`` from ``mjcb_control`` while stepping ``data``.

    MuJoCo invokes ``mjcb_control`` in every evaluation of the forward dynamics, so under
    RK4 the handler runs at each of the four stages with that stage's time and state.
    ``native``, a :class:`~dacdr.testbed.forces.NativeSlot` computing the same forces,
    lets the C callback stand in for the handler (see the module's docstring).
    """
    global _previous
    key = id(data)
    with _lock:
        if key in _handlers:
            raise RuntimeError("a control callback is already registered for this MjData")
        if not _handlers:
            _previous = mujoco.get_mjcb_control()
        _handlers[key] = handler
        if native is not None and native.register():
            _natives[key] = native
        _install()
    try:
        yield
    finally:
        with _lock:
            _handlers.pop(key, None)
            slot = _natives.pop(key, None)
            if slot is not None:
                slot.unregister()
            _install()
            if not _handlers:
                _previous = None
