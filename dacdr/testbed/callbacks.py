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
dispatcher runs every handler.  ``native_active()`` says which is installed.
"""

from __future__ import annotations

import threading
from contextlib import contextmanager

import mujoco

__all__ = ["control_callback", "suspended", "native_active"]

_lock = threading.Lock()
_handlers: dict[int, object] = {}
_natives: dict[int, object] = {}          # data address -> its NativeSlot (registered in the table)
_previous = None
_installed = None                          # what this module put in the slot: _dispatch or the C callback


def _dispatch(model, data):
    h = _handlers.get(data._address)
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
    key = data._address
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
