"""Per-agent protocol objects of the paper, written once over a leading agent axis.

Every protocol holds its per-agent parameters as arrays with a leading agent axis
``k``; a single agent's controller is the ``k = 1`` case and a fleet of identical
agents steps in one call (STYLE.md habit 2).  This package imports numpy, and numba for
the compiled step of the built-in protocols (:mod:`controllers.kernels`).

Protocols
---------
StaticCoupling       Theorem 1, (3)-(5)
AdaptiveObserver     Theorem 2 / Theorem 3, (17)-(21); ``sigma = 0`` is "no filter"
LvBaseline           ref. [30] (NOTES.md §9)
NoControl            u = 0
Each with the disturbance observer (7) read algebraically (NOTES.md §4), which can be
switched off (``observer=False``).  A subclass of one of them is a protocol of your own
(:mod:`controllers.custom` loads one named in an experiment file and checks its Jacobians).
"""

from controllers import numba_cache

numba_cache.configure()                 # before any compiled function is defined (see numba_cache)

from controllers.protocols import (  # noqa: E402
    AdaptiveObserver,
    LvBaseline,
    NoControl,
    Protocol,
    StaticCoupling,
    StateLayout,
    make_protocol,
)
from controllers.agent import AgentController, StepFailed  # noqa: E402

__all__ = [
    "Protocol",
    "StateLayout",
    "StaticCoupling",
    "AdaptiveObserver",
    "LvBaseline",
    "NoControl",
    "make_protocol",
    "AgentController",
    "StepFailed",
]
