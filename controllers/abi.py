"""The one C signature through which compiled code calls a protocol's equations.

:mod:`controllers.compile` turns a protocol's description into two C functions (numba
``cfunc``), one on real numbers and one on complex numbers (for derivatives by complex step),
of the signature

.. code-block:: c

    int64 protocol(int64 op, double *P, complex *PC, int64 i, double t,
                   void *a, void *b, void *c, void *out);

``P`` holds every parameter (shared ones first, then agent ``i``'s row of the per-agent ones),
``PC`` the same as complex numbers (the complex function reads its array parameters there);
``op`` says which equations to evaluate, for agent ``i`` at time ``t``, on the arrays ``a, b,
c`` (real or complex as the function), writing ``out``:

==============  ============================  ========================================
op              a, b, c                       out
==============  ============================  ========================================
RATES           q (p), xi (n), e (P)          every state's rate (p)
CORE            q, xi, e                      the rates of the states not declared linear
LINEAR          q, xi, e                      the rates of the linear states
CONTROL         q, xi, e                      u (m)
MESSAGE         q, xi, -                      the message (P)
OUTPUTS         q, xi, e                      the logged outputs (NaN where off)
TRIGGER         q, sent (P), e                out[0] = 1 where the agent sends now, else 0
RATES_JACOBIAN  q, xi, e                      [Fq (p, p), Fxi (p, n), Fe (p, P)] given by the protocol
==============  ============================  ========================================

(CORE and LINEAR leave the other entries of out as they were; e is the combination of the
in-neighbours' messages, ``deg_i m_i - sum_j a_ij m_j``, which the caller forms from the
agent's own MESSAGE.)  It returns 1; where an equation raised, numba's wrapper of the C
function writes the exception to ``sys.unraisablehook`` and returns 0 (its zeroed result), as
it does for an unknown op.  :func:`call` answers 0 (done) or 1 (failed); the caller says what
failed, and :mod:`controllers.bound` finds the Python error by running the equation in Python.  The
generic code (the Radau step, the compiled loop, the batch functions below) is compiled once
for every protocol: it takes the two functions as addresses.
"""

from __future__ import annotations

import sys
from collections import namedtuple

from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

__all__ = ["RATES", "CORE", "LINEAR", "CONTROL", "MESSAGE", "OUTPUTS", "TRIGGER", "RATES_JACOBIAN",
           "SIGNATURE", "Kernel", "call", "at", "addr", "batch", "quiet", "entry", "Typed"]

#: a protocol as the compiled step takes it: its two C functions (real, complex: addresses), its
#: parameter buffers (real, complex), where its core and linear states are in q, the linear
#: states' constant matrices J_z, and where in q its message is (when it sends a state)
Kernel = namedtuple("Kernel", "fn_r fn_c P PC core lin Jz sent")

RATES, CORE, LINEAR, CONTROL = 0, 1, 2, 3
MESSAGE, OUTPUTS, TRIGGER, RATES_JACOBIAN = 4, 5, 6, 7

_ARGS = (types.int64, types.CPointer(types.float64), types.CPointer(types.complex128), types.int64, types.float64,
         types.voidptr, types.voidptr, types.voidptr, types.voidptr)
#: the numba signature of both C functions (the complex one reads a, b, c, out as complex)
SIGNATURE = types.int64(*_ARGS)


def entry(dispatcher, *args):
    """The compiled function of the numba ``dispatcher`` for the types of ``args`` (compiled, or
    loaded from numba's cache, where needed), to call with arguments of these types only.

    A call through the dispatcher types every argument first, and numba types a namedtuple in
    Python, field by field (some microseconds an array): for the named structures that cross into
    the compiled code (:class:`Kernel`, :class:`controllers.kernels.Stepper`, a layer's arrays)
    that would be paid at every period.  Typed once here, a call costs what the old positional
    arguments cost.  Compiled by one process at a time of those sharing numba's cache
    (:func:`controllers.numba_cache.compile_once`)."""
    from numba import typeof

    from controllers.numba_cache import compile_once
    return compile_once(dispatcher, tuple(typeof(a) for a in args))


class Typed:
    """A compiled function called through :func:`entry`, typed at its first call: for a caller
    whose arguments keep the types of that call (the same arrays and structures, period after
    period)."""

    __slots__ = ("dispatcher", "_fn")

    def __init__(self, dispatcher):
        self.dispatcher = dispatcher
        self._fn = None

    def __call__(self, *args):
        if self._fn is None:
            self._fn = entry(self.dispatcher, *args)
        return self._fn(*args)


class quiet:
    """Within it, numba's report of an equation that raised inside a C function (written to
    ``sys.unraisablehook``, with a traceback) is not printed: the caller raises the equation's
    own error instead, found by running it in Python.  Everything else goes to the hook that was
    there; it is put back on the way out.  (A class, not a generator: a run enters it a few times
    a control period.)"""

    __slots__ = ("previous",)

    def __enter__(self):
        self.previous = sys.unraisablehook
        sys.unraisablehook = self.hook
        return self

    def __exit__(self, *exc):
        sys.unraisablehook = self.previous
        return False

    def hook(self, args):
        if not str(args.object).startswith("<numba.core.cpu.CPUContext"):
            self.previous(args)


@intrinsic
def call(typingctx, fn, op, P, PC, i, t, a, b, c, out):
    """``fn(op, P, PC, i, t, a, b, c, out)`` for the C function at address ``fn``; every pointer
    an int64 address; returns 0 where it returned 1 (done), else 1 (an equation raised)."""
    sig = types.int64(types.int64, types.int64, types.int64, types.int64, types.int64, types.float64,
                      types.int64, types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        vp = ir.IntType(8).as_pointer()
        i64, f64 = ir.IntType(64), ir.DoubleType()
        fty = ir.FunctionType(i64, [i64, vp, vp, i64, f64, vp, vp, vp, vp])
        fp = builder.inttoptr(args[0], fty.as_pointer())
        # (op, P, PC, i, t, a, b, c, out): the addresses become pointers, op, i and t stay as they are
        c_args = [builder.inttoptr(v, vp) if j in (2, 3, 6, 7, 8, 9) else v for j, v in enumerate(args) if j > 0]
        raw = builder.call(fp, c_args)
        return builder.zext(builder.icmp_signed("!=", raw, ir.Constant(i64, 1)), i64)
    return sig, codegen


@intrinsic
def at(typingctx, ptr, k):
    """``ptr + k`` (elements) for a typed pointer: the start of a parameter in the buffer, for
    ``carray(at(P, offset), shape)`` (a C-contiguous view, no reshape)."""
    sig = ptr(ptr, types.intp)

    def codegen(context, builder, signature, args):
        return builder.gep(args[0], [args[1]])
    return sig, codegen


@intrinsic
def addr(typingctx, a):
    """The address of an array's data (int64), without the ``.ctypes`` object numba would build
    for ``a.ctypes.data`` (which costs some 200 ns in a function that is not inlined)."""
    sig = types.int64(a)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.ptrtoint(ary.data, context.get_value_type(types.int64))
    return sig, codegen


@njit(cache=True, nogil=True)
def batch(fn, op, P, PC, t, A, B, C, OUT):
    """``op`` for every agent (rows of A, B, C and OUT, the agents of the parameters P, PC):
    returns the first row whose equations raised, or -1."""
    k = OUT.shape[0]
    for i in range(k):
        st = call(fn, op, addr(P), addr(PC), i, t, addr(A[i]), addr(B[i]), addr(C[i]), addr(OUT[i]))
        if st != 0:
            return i
    return -1
