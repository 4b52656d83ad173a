"""Process-wide MuJoCo callbacks, installed and removed by a context manager.

MuJoCo's ``mjcb_control`` is one global slot.  :func:`control_callback` registers a
handler for one ``MjData`` only; a single dispatcher is installed while any handler is
registered and calls the handler of the data being stepped (or the callback that was
installed before, for any other data).  Leaving the context unregisters the handler,
and the previous callback is restored when none is left, so two simulations in one
process cannot interfere.  Compiling a model while a callback is installed fails in
MuJoCo's bindings, so scenes are compiled inside :func:`suspended`.
"""

from __future__ import annotations

import threading
from contextlib import contextmanager

import mujoco

__all__ = ["control_callback", "suspended"]

_lock = threading.Lock()
_handlers: dict[int, object] = {}
_previous = None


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


@contextmanager
def control_callback(data: mujoco.MjData, handler):
    """Call ``handler(model, data)`` from ``mjcb_control`` while stepping ``data``.

    MuJoCo invokes ``mjcb_control`` in every evaluation of the forward dynamics, so under
    RK4 the handler runs at each of the four stages with that stage's time and state.
    """
    global _previous
    key = data._address
    with _lock:
        if key in _handlers:
            raise RuntimeError("a control callback is already registered for this MjData")
        if not _handlers:
            _previous = mujoco.get_mjcb_control()
            mujoco.set_mjcb_control(_dispatch)
        _handlers[key] = handler
    try:
        yield
    finally:
        with _lock:
            _handlers.pop(key, None)
            if not _handlers:
                mujoco.set_mjcb_control(_previous)
                _previous = None
