"""Compiled functions called through their addresses, so that a caller's compile does not link them.

numba links every compiled function a compiled function calls into the caller's own module, and
then optimises and generates machine code for the whole module again: each level of a call chain
compiles everything below it once more (``numba.core.codegen``: ``finalize`` links each library
it calls and runs LLVM's full pipeline over the result).  The controllers' step for a row of
agents (:func:`controllers.kernels.advance_rows`, the Radau step with its Newton iteration, its
Jacobian and its linear solves) is most of the compiled loop of whole periods, and three callers
above it (the serial step, the shared step's parallel region and the loop) each compiled it again.

Here a function is compiled once, on its own, for one tuple of argument types
(:func:`native`, which gives its address and a key of those types: a :class:`Native`), and
compiled code calls it with :func:`call` through that address, in numba's own calling
convention (its arrays and structures passed as they are, its exceptions propagated as from a
direct call).  The caller's module holds a call through a pointer and nothing of the function.
The address is an argument, not a constant, so the caller stays cacheable and is the same
compiled code for every address.  :func:`call` compares the key of the types it is called with
against the key of the types the function was compiled for, and raises where they differ
(instead of calling a function with arguments of other types).

The arrays are lent for the call: they go in without their reference counts (numba's meminfo),
so that the call costs no atomic increment and decrement of each array's count (at every chunk
of agents, on every thread, on the same counts: at 5 followers on two threads that contention
made the shared step 15 % slower).  The caller holds them across the call; a function called
this way must not keep an argument array, or a view of one, beyond its return.
"""

from __future__ import annotations

import hashlib
from collections import namedtuple

from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

__all__ = ["Native", "NONE", "native", "call", "key_of"]

#: a compiled function's address (``fn``, 0: none) and the key of the argument types it was
#: compiled for (:func:`key_of`)
Native = namedtuple("Native", "fn key")
#: no function (a placeholder of the same type, for a structure typed before its function exists)
NONE = Native(0, 0)


def key_of(argtypes) -> int:
    """A key (int64, nonzero) of a tuple of numba types: the same in every process."""
    text = ",".join(str(t) for t in argtypes)
    return int.from_bytes(hashlib.sha1(text.encode()).digest()[:8], "little") >> 2 | 1


def native(dispatcher, argtypes) -> Native:
    """The numba ``dispatcher`` compiled (or loaded from numba's cache) for the numba types
    ``argtypes``, as a :class:`Native` to :func:`call` from compiled code.  Its result must be
    an int64.  Compiled by one process at a time of those sharing numba's cache
    (:func:`controllers.numba_cache.compile_once`)."""
    from controllers.numba_cache import compile_once
    sig = tuple(argtypes)
    compile_once(dispatcher, sig)
    cres = dispatcher.overloads[sig]
    if cres.signature.return_type != types.int64:
        raise TypeError(f"{dispatcher.__name__} returns {cres.signature.return_type}, not int64: "
                        "controllers.native calls functions of an int64 result")
    return Native(int(cres.library.get_pointer_to_function(cres.fndesc.llvm_func_name)), key_of(sig))


def _lent(context, builder, ty, value):
    """``value`` of the numba type ``ty`` with every array in it (in tuples too) without its
    meminfo: numba's reference counting skips a null meminfo."""
    if isinstance(ty, types.Array):
        pos = context.data_model_manager[ty].get_field_position("meminfo")
        return builder.insert_value(value, cgutils.get_null_value(value.type.elements[pos]), pos)
    if isinstance(ty, types.BaseTuple) and any(_holds_array(t) for t in ty):
        items = [_lent(context, builder, t, v) for t, v in zip(ty, cgutils.unpack_tuple(builder, value, len(ty)))]
        return context.make_tuple(builder, ty, items)
    return value


def _holds_array(ty) -> bool:
    return isinstance(ty, types.Array) or (isinstance(ty, types.BaseTuple) and any(_holds_array(t) for t in ty))


@intrinsic
def call(typingctx, fn, args):
    """The function of ``fn`` (a :class:`Native`) on the tuple ``args``: its int64 result.  Raises
    RuntimeError where ``fn`` was compiled for other types than those of ``args``."""
    argtys = tuple(args.types)
    key = key_of(argtys)
    sig = types.int64(fn, args)

    def codegen(context, builder, signature, llargs):
        nat, tup = llargs
        addr, got = cgutils.unpack_tuple(builder, nat, 2)
        i64 = context.get_value_type(types.int64)
        wrong = builder.icmp_signed("!=", got, i64(key))
        with cgutils.if_unlikely(builder, wrong):
            context.call_conv.return_user_exc(
                builder, RuntimeError, ("a compiled function called through its address with arguments of other "
                                        "types than it was compiled for (controllers.native)",))
        fnty = context.call_conv.get_function_type(types.int64, argtys)
        fp = builder.inttoptr(addr, fnty.as_pointer())
        values = [_lent(context, builder, ty, v) for ty, v in zip(argtys, cgutils.unpack_tuple(builder, tup, len(argtys)))]
        status, res = context.call_conv.call_function(builder, fp, types.int64, argtys, values)
        with cgutils.if_unlikely(builder, status.is_error):
            context.call_conv.return_status_propagate(builder, status)
        return res
    return sig, codegen
