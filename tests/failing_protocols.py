"""Protocols of your own that fail once a run is under way (not in the checks before it: those
evaluate them at measurements within [-1, 1], a run's relative states are tens of metres): for
the campaign tests.  Each is the built-in adaptive protocol with its theta rate replaced."""

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from controllers import AdaptiveObserver, Param, State, uniform
from controllers.paper import adaptive_theta_rate


@intrinsic
def _exit(typingctx, code):
    """The C library's ``_exit(code)``, called by name from compiled code (a symbol, not an
    address: the compiled protocol stays cacheable, so no worker compiles it again)."""
    def codegen(context, builder, signature, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [ir.IntType(32)]),
                                            "_exit")
        builder.call(fn, [context.cast(builder, args[0], signature.args[0], types.int32)])
        return context.get_dummy_value()
    return types.void(code), codegen


def largest(v):
    top = 0.0
    for a in range(v.shape[0]):
        top = max(top, abs(v[a].real))
    return top


def may_fail(theta, alpha, xi, e, Acl, BK, Pinv, fail):
    """The adaptive theta rate; at large errors, with ``fail`` 1 it raises, with 2 it kills the
    process that runs it."""
    if largest(xi) > 5.0:
        if fail == 1.0:
            raise RuntimeError("this protocol gives up at large errors")
        if fail == 2.0:
            _exit(3)
    return adaptive_theta_rate(theta, alpha, xi, e, Acl, BK, Pinv)


class MayFail(AdaptiveObserver):
    """The built-in law from a file of one's own (``fail = 0``), or one that raises (1) or kills
    its process (2) a while into its run: one protocol, compiled once, three ways to end."""
    fail = Param(0.0, doc="0: never; 1: raise at large errors; 2: kill the process there")
    theta = State("n", initial=uniform(-10.0, 10.0), rate=may_fail)


def late(theta, alpha, xi, e, Acl, BK, Pinv, t, at, how):
    """The adaptive theta rate up to t = ``at``; past it, with ``how`` 1 it raises, with 2 (from
    it on) it divides by zero (numpy: inf; numba's complex arithmetic, the derivatives': raises)."""
    rate = adaptive_theta_rate(theta, alpha, xi, e, Acl, BK, Pinv)
    if how == 1.0 and t > at:
        raise RuntimeError("this protocol gives up past its time")
    if how == 2.0 and t >= at:
        return rate / (at - at)
    return rate


class LateFail(AdaptiveObserver):
    """The built-in law until t = ``at`` (inside a control period: at a stage of its implicit step,
    not at the period's start), then it raises (``how`` 1) or divides by zero (2)."""
    at = Param(0.0505, doc="the time past which it fails (s)")
    how = Param(1.0, doc="1: raise; 2: divide by zero")
    theta = State("n", initial=uniform(-10.0, 10.0), rate=late)
