"""Derivatives of a protocol's equations by complex step, exact to round-off.

For an equation f that is real-analytic in its inputs, ``f'(x) = Im f(x + i h) / h`` with no
subtraction, so with ``h = 1e-30`` the derivative is exact to round-off (Squire and Trapp, 1998;
Martins, Sturdza and Alonso, 2003): one evaluation of the protocol's complex C function
(:mod:`controllers.abi`) per input direction, no step to tune.  This module is compiled once for
every protocol (the function comes as an address):

* :func:`core_jacobian`: d (the rates of the states not declared linear) / d (those states) of
  one agent with its measurement and the inbox held, the agent's own message through e included
  (the implicit step's Newton matrix);
* :func:`linear_matrix`: the constant matrix of the linear states' rates in themselves;
* :func:`blocks`: every agent's partial derivatives of rates, control and message by q, xi and
  e, which the continuous reference chains through the graph into its sparse Jacobian.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from controllers import abi

__all__ = ["H", "rates_from_inbox", "core_jacobian", "linear_matrix", "blocks", "own_jacobian"]

#: the complex step
H = 1e-30


@njit(cache=True, nogil=True, inline="always")
def rates_from_inbox(fn, op, P, PC, i, t, deg, q, xi, inb, sent, m, e, out):
    """``op`` (RATES, CORE or LINEAR) of agent i with e = deg m(q, xi) - inbox: the agent's own
    message at q (m, e: scratch of the message's size; ``sent``: where in q the message is, when it
    is one of the states, else empty: the protocol's message is then asked for).  Real or complex
    by ``fn`` and the arrays."""
    nm = inb.shape[0]
    if nm > 0:
        if sent.shape[0] == nm:
            for a in range(nm):
                e[a] = deg * q[sent[a]] - inb[a]
        else:
            st = abi.call(fn, abi.MESSAGE, abi.addr(P), abi.addr(PC), i, t, abi.addr(q), abi.addr(xi),
                          abi.addr(e), abi.addr(m))
            if st != 0:
                return st
            for a in range(nm):
                e[a] = deg * m[a] - inb[a]
    return abi.call(fn, op, abi.addr(P), abi.addr(PC), i, t, abi.addr(q), abi.addr(xi), abi.addr(e),
                    abi.addr(out))


@njit(cache=True, nogil=True)
def core_jacobian(fn_c, P, PC, i, t, deg, q, xi, inb, sent, idx, J, qc, xic, inbc, mc, ec, outc):
    """J (nc, nc) = d (rates of the states idx)' / d (states idx) of agent i at q (p,), xi (n,) and
    the inbox (P,) held, its own message through e included; qc (p,), xic (n,), inbc, mc, ec (P,),
    outc (p,): complex scratch; ``idx``: the states not declared linear.  Returns the call's status."""
    for a in range(q.shape[0]):
        qc[a] = q[a]
    for a in range(xi.shape[0]):
        xic[a] = xi[a]
    for a in range(inb.shape[0]):
        inbc[a] = inb[a]
    nc = idx.shape[0]
    for j in range(nc):
        c0 = idx[j]
        qc[c0] = complex(q[c0], H)
        st = rates_from_inbox(fn_c, abi.CORE, P, PC, i, t, deg, qc, xic, inbc, sent, mc, ec, outc)
        qc[c0] = q[c0]
        if st != 0:
            return st
        for a in range(nc):
            J[a, j] = outc[idx[a]].imag / H
    return 0


@njit(cache=True, nogil=True)
def linear_matrix(fn_c, P, PC, i, t, q, xi, e, lin, Jz):
    """Jz (nl, nl) = d (linear states)' / d (linear states) of agent i (constant by declaration),
    at q, xi and e."""
    qc = np.empty(q.shape[0], np.complex128)
    xic = np.empty(xi.shape[0], np.complex128)
    ec = np.empty(e.shape[0], np.complex128)
    outc = np.zeros(q.shape[0], np.complex128)
    for a in range(q.shape[0]):
        qc[a] = q[a]
    for a in range(xi.shape[0]):
        xic[a] = xi[a]
    for a in range(e.shape[0]):
        ec[a] = e[a]
    nl = lin.shape[0]
    for j in range(nl):
        c0 = lin[j]
        qc[c0] = complex(q[c0], H)
        st = abi.call(fn_c, abi.LINEAR, abi.addr(P), abi.addr(PC), i, t, abi.addr(qc), abi.addr(xic),
                      abi.addr(ec), abi.addr(outc))
        qc[c0] = q[c0]
        if st != 0:
            return st
        for a in range(nl):
            Jz[a, j] = outc[lin[a]].imag / H
    return 0


@njit(cache=True, nogil=True)
def own_jacobian(fn_c, P, PC, t, DEG, Q, XI, INB, sent, J):
    """J (k, p, p) = d q' / d q of every agent, its measurement and inbox held (its own message
    through e included): the numpy path's Newton matrix.  Returns a failed row or -1."""
    k, p = Q.shape
    nm = INB.shape[1]
    qc = np.empty(p, np.complex128)
    xic = np.empty(XI.shape[1], np.complex128)
    inbc = np.empty(nm, np.complex128)
    mc = np.empty(nm, np.complex128)
    ec = np.empty(nm, np.complex128)
    outc = np.zeros(p, np.complex128)
    for i in range(k):
        for a in range(p):
            qc[a] = Q[i, a]
        for a in range(XI.shape[1]):
            xic[a] = XI[i, a]
        for a in range(nm):
            inbc[a] = INB[i, a]
        for j in range(p):
            qc[j] = complex(Q[i, j], H)
            st = rates_from_inbox(fn_c, abi.RATES, P, PC, i, t, DEG[i], qc, xic, inbc, sent, mc, ec, outc)
            qc[j] = Q[i, j]
            if st != 0:
                return i
            for a in range(p):
                J[i, a, j] = outc[a].imag / H
    return -1


#: every agent's partial derivatives (complex step, :func:`blocks`): of the rates (p) Fq (k, p, p),
#: Fxi (k, p, n), Fe (k, p, P); of the control (m) Uq, Uxi, Ue; of the message (P) Mq (k, P, p),
#: Mxi (k, P, n)
Partials = namedtuple("Partials", "Fq Fxi Fe Uq Uxi Ue Mq Mxi")


@njit(cache=True, nogil=True)
def blocks(fn_c, P, PC, t, Q, XI, E, D):
    """Every agent's partial derivatives into D (:class:`Partials`).  Returns a failed row or -1."""
    Fq, Fxi, Fe, Uq, Uxi, Ue, Mq, Mxi = D.Fq, D.Fxi, D.Fe, D.Uq, D.Uxi, D.Ue, D.Mq, D.Mxi
    k, p = Q.shape
    n, nm = XI.shape[1], E.shape[1]
    m = Uq.shape[1]
    qc = np.empty(p, np.complex128)
    xic = np.empty(n, np.complex128)
    ec = np.empty(nm, np.complex128)
    fr = np.zeros(p, np.complex128)
    fu = np.zeros(m, np.complex128)
    fm = np.zeros(nm, np.complex128)
    Pp, PCp = abi.addr(P), abi.addr(PC)
    for i in range(k):
        for a in range(p):
            qc[a] = Q[i, a]
        for a in range(n):
            xic[a] = XI[i, a]
        for a in range(nm):
            ec[a] = E[i, a]
        for which in range(3):                      # directions in q, xi, e
            width = p if which == 0 else (n if which == 1 else nm)
            for j in range(width):
                if which == 0:
                    qc[j] = complex(Q[i, j], H)
                elif which == 1:
                    xic[j] = complex(XI[i, j], H)
                else:
                    ec[j] = complex(E[i, j], H)
                st = abi.call(fn_c, abi.RATES, Pp, PCp, i, t, abi.addr(qc), abi.addr(xic), abi.addr(ec),
                              abi.addr(fr))
                st += abi.call(fn_c, abi.CONTROL, Pp, PCp, i, t, abi.addr(qc), abi.addr(xic),
                               abi.addr(ec), abi.addr(fu))
                if which < 2 and nm > 0:
                    st += abi.call(fn_c, abi.MESSAGE, Pp, PCp, i, t, abi.addr(qc), abi.addr(xic),
                                   abi.addr(ec), abi.addr(fm))
                if which == 0:
                    qc[j] = Q[i, j]
                elif which == 1:
                    xic[j] = XI[i, j]
                else:
                    ec[j] = E[i, j]
                if st != 0:
                    return i
                for a in range(p):
                    v = fr[a].imag / H
                    if which == 0:
                        Fq[i, a, j] = v
                    elif which == 1:
                        Fxi[i, a, j] = v
                    else:
                        Fe[i, a, j] = v
                for a in range(m):
                    v = fu[a].imag / H
                    if which == 0:
                        Uq[i, a, j] = v
                    elif which == 1:
                        Uxi[i, a, j] = v
                    else:
                        Ue[i, a, j] = v
                if which < 2:
                    for a in range(nm):
                        v = fm[a].imag / H
                        if which == 0:
                            Mq[i, a, j] = v
                        else:
                            Mxi[i, a, j] = v
    return -1
