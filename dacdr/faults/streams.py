"""Random streams, one per thing: counter-based Philox keyed by ``SeedSequence``.

Every random draw of the fault layer comes from a stream of its own, keyed by the run's seed,
the fault kind and the edge, agent or thruster it belongs to (``../shared/notes/faults.md``,
Reproducibility), and indexed by the control period:

.. code-block:: python

    key = numpy.random.SeedSequence(seed, spawn_key=(KINDS[kind], a, b)).generate_state(2, numpy.uint64)
    numpy.random.Generator(numpy.random.Philox(key=key, counter=[0, k, 0, 0]))   # thing (a, b), period k

So adding a fault, an edge or a thruster never shifts another's draws, a draw never depends on
the order things are computed in (or on threads), and any draw of a run can be made again with
numpy alone: the compiled generators here are Philox4x64-10 (Salmon et al., SC 2011), whose words
and uniforms (``random()``) are numpy's bit for bit, and a 256-layer ziggurat for normals
(Marsaglia & Tsang, 2000) with numpy's bit layout and consumption, whose tables are computed here
(numpy's are printed constants), so ``standard_normal()`` agrees to ~1e-13 relative (tests).

The compiled interface (numba, for the per-period fault layers):

* ``w = np.empty(8, np.uint64)`` is a stream's word buffer and ``used`` how many words of the
  period's stream were taken; :func:`start` begins thing (k0, k1)'s stream of period k,
* :func:`uniform` and :func:`normal` return ``(value, used)``.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

__all__ = ["KINDS", "key", "keys", "generator", "philox", "start", "uniform", "normal", "ZIGGURAT"]

#: the fault kinds and their spawn-key ids (fixed: changing one changes that kind's draws)
KINDS = {
    "sensing.noise": 1,          # white noise of an edge measurement, per period
    "sensing.walk": 2,           # Gauss-Markov walk of an edge measurement, per period (period 0: its initial value)
    "sensing.bias": 3,           # constant bias of an edge measurement (bias = { std = .. }), once
    "network.loss": 4,           # a link's loss (and Gilbert-Elliott state), per message
    "network.jitter": 5,         # a link's extra delay, per message
    "thrusters.misalignment": 6,  # a thruster's tilt direction, once
    "thrusters.magnitude": 7,    # a thruster's magnitude error, once
    "thrusters.noise": 8,        # a thruster's magnitude noise, per period
    "mismatch.mass": 9,          # an agent's mass, once
    "mismatch.inertia": 10,      # an agent's inertia, once
}


def key(seed: int, kind: str, a: int = 0, b: int = 0) -> np.ndarray:
    """The Philox key (2,) uint64 of thing (a, b) of ``kind`` in a run of ``seed``."""
    return np.random.SeedSequence(int(seed), spawn_key=(KINDS[kind], int(a), int(b))).generate_state(2, np.uint64)


def keys(seed: int, kind: str, things) -> np.ndarray:
    """Keys (len(things), 2) uint64 of the things (a, b) of ``kind``."""
    out = np.zeros((len(things), 2), np.uint64)
    for r, (a, b) in enumerate(things):
        out[r] = key(seed, kind, a, b)
    return out


def generator(seed: int, kind: str, a: int = 0, b: int = 0, period: int = 0) -> np.random.Generator:
    """numpy's generator of thing (a, b)'s stream in control period ``period``: the draws the
    compiled layers make, and the way fixed draws (made once per run) are made."""
    return np.random.Generator(np.random.Philox(key=key(seed, kind, a, b), counter=[0, int(period), 0, 0]))


# ----------------------------------------------------------------------------- Philox4x64-10
@intrinsic
def _mulhilo(typingctx, a, b):
    """(hi, lo) 64-bit halves of the 128-bit product of two uint64 (one mul instruction)."""
    sig = types.UniTuple(types.uint64, 2)(types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        i128, i64 = ir.IntType(128), ir.IntType(64)
        p = builder.mul(builder.zext(args[0], i128), builder.zext(args[1], i128))
        hi = builder.trunc(builder.lshr(p, ir.Constant(i128, 64)), i64)
        return context.make_tuple(builder, signature.return_type, (hi, builder.trunc(p, i64)))
    return sig, codegen


_M0, _M1 = np.uint64(0xD2E7470EE14C6C93), np.uint64(0xCA5A826395121157)
_W0, _W1 = np.uint64(0x9E3779B97F4A7C15), np.uint64(0xBB67AE8584CAA73B)   # golden ratio, sqrt(3) - 1


@njit(cache=True, inline="always")
def philox(c0, c1, c2, c3, k0, k1):
    """Philox4x64-10 of counter (c0, c1, c2, c3) under key (k0, k1): four uint64 words.
    numpy's ``Philox`` increments its counter before each block: its first block after
    ``counter=c`` is ``philox(c0 + 1, c1, c2, c3, ...)``."""
    for r in range(10):
        if r:
            k0 = k0 + _W0
            k1 = k1 + _W1
        hi0, lo0 = _mulhilo(_M0, c0)
        hi1, lo1 = _mulhilo(_M1, c2)
        c0, c1, c2, c3 = hi1 ^ c1 ^ k0, lo1, hi0 ^ c3 ^ k1, lo0
    return c0, c1, c2, c3


_ONE, _ZERO = np.uint64(1), np.uint64(0)
_LOW8, _MANTISSA = np.uint64(0xFF), np.uint64(0x000FFFFFFFFFFFFF)
_U8, _U11 = np.uint64(8), np.uint64(11)
_TO_DOUBLE = 1.0 / 9007199254740992.0          # 2^-53


@njit(cache=True)
def _fill(w, blk, period, k0, k1):
    """Block ``blk`` (1, 2, ...) of the period's stream into its half of the buffer w (8,)."""
    a, b, c, d = philox(np.uint64(blk), np.uint64(period), _ZERO, _ZERO, k0, k1)
    j = 4 * ((blk - 1) & 1)
    w[j] = a
    w[j + 1] = b
    w[j + 2] = c
    w[j + 3] = d


@njit(cache=True, inline="always")
def start(w, period, k0, k1):
    """Begin thing (k0, k1)'s stream of control period ``period``; returns ``used`` (0, an int64:
    a literal 0 would have numba compile what is called with it once more for its literal type)."""
    _fill(w, np.int64(1), period, k0, k1)
    return np.int64(0)


@njit(cache=True, inline="always")
def _word(w, used, period, k0, k1):
    if used > 0 and (used & 3) == 0:
        _fill(w, (used >> 2) + 1, period, k0, k1)
    return w[used & 7], used + 1


@njit(cache=True, inline="always")
def uniform(w, used, period, k0, k1):
    """A uniform in [0, 1) (53 bits, numpy's ``random()``) and the words used after it."""
    x, used = _word(w, used, period, k0, k1)
    return np.float64(np.int64(x >> _U11)) * _TO_DOUBLE, used


def _ziggurat_tables():
    """ki (256,) uint64, wi, fi (256,) and r of the 256-layer ziggurat for the standard normal
    (Marsaglia & Tsang 2000, 52-bit integers): r = 3.65415288536101, each layer of area
    v = r f(r) + int_r^inf f, f(x) = exp(-x^2 / 2)."""
    r = 3.6541528853610087963519472518
    v = r * math.exp(-0.5 * r * r) + math.sqrt(math.pi / 2.0) * math.erfc(r / math.sqrt(2.0))
    m1 = 2.0 ** 52
    ki, wi, fi = np.zeros(256, np.uint64), np.zeros(256), np.zeros(256)
    dn = tn = r
    q = v / math.exp(-0.5 * dn * dn)
    ki[0] = int((dn / q) * m1)
    wi[0], wi[255] = q / m1, dn / m1
    fi[0], fi[255] = 1.0, math.exp(-0.5 * dn * dn)
    for i in range(254, 0, -1):
        dn = math.sqrt(-2.0 * math.log(v / dn + math.exp(-0.5 * dn * dn)))
        ki[i + 1] = int((dn / tn) * m1)
        tn = dn
        fi[i] = math.exp(-0.5 * dn * dn)
        wi[i] = dn / m1
    return ki, wi, fi, r


ZIGGURAT = _ziggurat_tables()
_KI, _WI, _FI, _R = ZIGGURAT
_INV_R = 1.0 / _R


@njit(cache=True)
def normal(w, used, period, k0, k1):
    """A standard normal (the ziggurat, numpy's bit layout) and the words used after it."""
    while True:
        r, used = _word(w, used, period, k0, k1)
        idx = np.int64(r & _LOW8)
        r = r >> _U8
        rabs = (r >> _ONE) & _MANTISSA
        x = np.float64(np.int64(rabs)) * _WI[idx]
        if r & _ONE:
            x = -x
        if rabs < _KI[idx]:
            return x, used                                   # 99.3 % of draws end here
        if idx == 0:                                         # the tail beyond r
            while True:
                u1, used = uniform(w, used, period, k0, k1)
                u2, used = uniform(w, used, period, k0, k1)
                xx = -_INV_R * np.log1p(-u1)
                yy = -np.log1p(-u2)
                if yy + yy > xx * xx:
                    if (rabs >> _U8) & _ONE:
                        return -(_R + xx), used
                    return _R + xx, used
        else:                                                # the wedge of layer idx
            u, used = uniform(w, used, period, k0, k1)
            if (_FI[idx - 1] - _FI[idx]) * u + _FI[idx] < np.exp(-0.5 * x * x):
                return x, used
