"""Protocols of your own that fail once a run is under way (not in the checks before it: those
evaluate them at measurements within [-1, 1], a run's relative states are tens of metres): for
the campaign tests.  Each is the built-in adaptive protocol with its theta rate replaced."""

import ctypes

from controllers import AdaptiveObserver, State, uniform
from controllers.paper import adaptive_theta_rate

_exit = ctypes.CDLL(None)["_exit"]            # the C library's, callable from compiled code
_exit.argtypes = [ctypes.c_int]
_exit.restype = None


def largest(v):
    top = 0.0
    for a in range(v.shape[0]):
        top = max(top, abs(v[a].real))
    return top


class Fine(AdaptiveObserver):
    """The built-in law, from a file of one's own."""


def gives_up(theta, alpha, xi, e, Acl, BK, Pinv):
    if largest(xi) > 5.0:
        raise RuntimeError("this protocol gives up at large errors")
    return adaptive_theta_rate(theta, alpha, xi, e, Acl, BK, Pinv)


class Raises(AdaptiveObserver):
    theta = State("n", initial=uniform(-10.0, 10.0), rate=gives_up)


def exits(theta, alpha, xi, e, Acl, BK, Pinv):
    if largest(xi) > 5.0:
        _exit(3)                                          # kills the process that runs it
    return adaptive_theta_rate(theta, alpha, xi, e, Acl, BK, Pinv)


class Exits(AdaptiveObserver):
    theta = State("n", initial=uniform(-10.0, 10.0), rate=exits)
