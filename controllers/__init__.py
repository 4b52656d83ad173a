"""Protocols of consensus control, described once and run on every backend.

A protocol is a subclass of :class:`Protocol` that declares its per-agent states
(:class:`State`), parameters (:class:`Param`), what it sends (``sends``, a state's name or a
:class:`Message`) and when (``send_when``), what it logs (:class:`Output`), and its equations as
plain Python on numpy arrays: ``rates`` (or a ``rate=`` per state) and ``control``
(:mod:`controllers.protocol`; the tutorial is docs/protocols.md).  From that one description
:mod:`controllers.compile` makes the compiled functions, :mod:`controllers.derive` their exact
derivatives (complex step), and every backend runs them: the continuous reference, the sampled
controllers' implicit step (:class:`AgentController`, :mod:`controllers.kernels`) and the
compiled loop of whole periods.

The paper's protocols are written the same way (:mod:`controllers.paper`):

=======================  =========================================================
``kind``                 class
=======================  =========================================================
``"static"``             :class:`StaticCoupling`, Theorem 1, (3)-(5)
``"adaptive"``           :class:`AdaptiveObserver`, Theorems 2 and 3, (17)-(21)
``"lv"``                 :class:`LvBaseline`, ref. [30] (docs/conventions.md, the [30] baseline)
``"none"``               :class:`NoControl`, u = 0
=======================  =========================================================

each with the disturbance observer (7) (``observer = false`` switches it off).
"""

from controllers import numba_cache

numba_cache.configure()                 # before any compiled function is defined (see numba_cache)

from controllers.protocol import (Check, CheckContext, Message, Output, Param, Protocol, ProtocolError,  # noqa: E402
                                  State, equation, uniform)
from controllers.ops import dot, mtv, mv, quad, sq  # noqa: E402
from controllers.paper import BUILT_IN, AdaptiveObserver, LvBaseline, NoControl, StaticCoupling  # noqa: E402
from controllers.bound import BoundProtocol, ProtocolFailed, bind  # noqa: E402
from controllers.agent import AgentController, StepFailed  # noqa: E402
from controllers.custom import load_protocol  # noqa: E402

__all__ = [
    "Protocol", "State", "Param", "Message", "Output", "Check", "CheckContext", "ProtocolError", "equation",
    "uniform", "mv", "mtv", "quad", "dot", "sq",
    "StaticCoupling", "AdaptiveObserver", "LvBaseline", "NoControl", "BUILT_IN",
    "BoundProtocol", "bind", "ProtocolFailed", "load_protocol",
    "AgentController", "StepFailed",
]
