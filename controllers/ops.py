"""Small linear algebra for protocol equations: numpy in Python, loops when compiled.

A protocol's equations (:mod:`controllers.protocol`) run twice: in Python on numpy arrays
(when they are checked, with Python's own errors and tracebacks) and compiled by numba inside
the controllers' step.  numba's ``@`` calls BLAS, which at the sizes of an agent's state (6)
costs several times the arithmetic, and refuses a real matrix times a complex vector, which
the derived Jacobians (complex step) need.  These helpers are ``M @ v`` in Python and a plain
loop when compiled, for real and complex vectors alike.

``mv(M, v)``     M v              (a, b) x (b,) -> (a,)
``mtv(M, v)``    M^T v            (b, a) x (b,) -> (a,)
``quad(v, M)``   v^T M v          (n,), (n, n) -> scalar
``dot(a, b)``    a^T b            (n,), (n,) -> scalar
``sq(v)``        v^T v            (n,) -> scalar (a norm squared without abs: complex-step safe)

Write ``x * x`` rather than ``abs(x) ** 2`` or ``x ** 2`` on a value that is differentiated,
and compare real parts (``x.real > 0``) where a rate branches on a state: complex step needs
every operation on a state to be analytic.
"""

from __future__ import annotations

import numpy as np
from numba import types
from numba.extending import overload

__all__ = ["mv", "mtv", "quad", "dot", "sq"]


def mv(M, v):
    """M v, shape (a,)."""
    return np.asarray(M) @ np.asarray(v)


def mtv(M, v):
    """M^T v, shape (a,)."""
    return np.asarray(M).T @ np.asarray(v)


def quad(v, M):
    """v^T M v (a scalar)."""
    v = np.asarray(v)
    return v @ (np.asarray(M) @ v)


def dot(a, b):
    """a^T b (a scalar)."""
    return np.asarray(a) @ np.asarray(b)


def sq(v):
    """v^T v (a scalar): ||v||^2 written without abs, so that complex step differentiates it."""
    v = np.asarray(v)
    return v @ v


for _fn in (mv, mtv, quad, dot, sq):
    _fn.__dacdr_equation__ = True          # compiled by the overloads below, not made callable again


def _kind(*tys):
    """The scalar type of an equation's result on these argument types: complex where any of them
    is (the complex step of the derived Jacobians), float64 otherwise."""
    return np.complex128 if any(isinstance(getattr(t, "dtype", t), types.Complex) for t in tys) else np.float64


@overload(mv)
def _mv_impl(M, v):
    kind = _kind(M, v)

    def impl(M, v):
        out = np.empty(M.shape[0], kind)
        for a in range(M.shape[0]):
            acc = kind(0)
            for b in range(M.shape[1]):
                acc += M[a, b] * v[b]
            out[a] = acc
        return out
    return impl


@overload(mtv)
def _mtv_impl(M, v):
    kind = _kind(M, v)

    def impl(M, v):
        out = np.empty(M.shape[1], kind)
        for a in range(M.shape[1]):
            acc = kind(0)
            for b in range(M.shape[0]):
                acc += M[b, a] * v[b]
            out[a] = acc
        return out
    return impl


@overload(quad)
def _quad_impl(v, M):
    kind = _kind(v, M)

    def impl(v, M):
        acc = kind(0)
        for a in range(v.shape[0]):
            row = kind(0)
            for b in range(v.shape[0]):
                row += M[a, b] * v[b]
            acc += row * v[a]
        return acc
    return impl


@overload(dot)
def _dot_impl(a, b):
    kind = _kind(a, b)

    def impl(a, b):
        acc = kind(0)
        for j in range(a.shape[0]):
            acc += a[j] * b[j]
        return acc
    return impl


@overload(sq)
def _sq_impl(v):
    kind = _kind(v)

    def impl(v):
        acc = kind(0)
        for j in range(v.shape[0]):
            acc += v[j] * v[j]
        return acc
    return impl
