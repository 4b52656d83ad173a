"""A protocol bound to the values of a run: its parameters, the design and k agents, compiled.

:class:`BoundProtocol` is what the backends use: the continuous reference and the sampled
controllers call its batch functions (every agent in one compiled call), the compiled step and
the loop of whole periods take its C functions and parameter buffer (:meth:`kernel_params`).
"""

from __future__ import annotations

import numpy as np

from controllers import abi, derive
from controllers.compile import EquationRaised, PythonEquations, compiled, constants_of, layout, parameter_buffer
from controllers.protocol import DESIGN, Protocol, ProtocolError

__all__ = ["BoundProtocol", "bind"]


def bind(protocol: type, *, design: dict, S, params: dict, dims: dict, ids=None) -> "BoundProtocol":
    """``protocol`` (a :class:`~controllers.protocol.Protocol` subclass) for the agents of ``S``
    (k, s, s): ``design`` has A, B, E, K, P, Pinv, Gamma, L, F, c; ``params`` every declared
    parameter's value (as parsed: number, bool, list); ``ids``: the followers' ids of the rows, by
    which an error names an agent (else by its row)."""
    S = np.asarray(S, float)
    if S.ndim == 2:
        S = S[None]
    k = S.shape[0]
    values = {name: np.asarray(design[name], float) for name in DESIGN if name != "S"}
    values["S"] = S
    for name, prm in protocol.params.items():
        values[name] = prm.array(params[name], k, dims)
    shared = {}
    for name, v in values.items():
        prm = protocol.params.get(name)
        if name == "S" or (prm is not None and prm.per_agent):
            continue
        shared[name] = params[name] if prm is not None and prm.boolean else (float(v) if v.ndim == 0 else v)
    consts = constants_of(protocol, shared, dims)
    lay = layout(protocol, dims, params, consts)
    bound = BoundProtocol(protocol, lay, parameter_buffer(lay, {**values, **consts}, k), k, dict(params),
                          {**values, **consts})
    if ids is not None:
        bound.ids = [int(i) for i in ids]
    return bound


class BoundProtocol:
    """A protocol of k agents with its values.

    Attributes
    ----------
    protocol : type
        The description (:class:`~controllers.protocol.Protocol` subclass).
    name : str
    k, n, m, s : int
        Agents; state, input and disturbance dimensions.
    p : int
        Entries of an agent's packed state q (its states in declaration order).
    P : int
        Entries of its message (0: it sends nothing).
    layout : controllers.compile.Layout
    params : dict
        The parameters' values.
    """

    def __init__(self, protocol, lay, buf, k, params, values):
        self.protocol, self.layout, self.buf, self.k, self.params = protocol, lay, buf, k, params
        self.values = values
        self.cbuf = buf.astype(np.complex128)
        self.name = protocol.name
        self.n, self.m, self.s = lay.dims["n"], lay.dims["m"], lay.dims["s"]
        self.p, self.P = lay.p, lay.P
        self.core, self.linear = lay.core, lay.linear
        self.python = PythonEquations(lay, buf)
        self.origin = None           # the rows these agents are of (a subset's), None: these
        self.ids = None              # the followers' ids of the rows (of the whole protocol's), None: unknown
        self._fns = None
        self._Jz = None

    # ------------------------------------------------------------------ facts
    @property
    def has_dynamics(self) -> bool:
        return self.p > 0

    @property
    def triggered(self) -> bool:
        """It decides when it sends (``send_when``)."""
        return self.P > 0 and self.protocol.equation("send_when") is not None

    @property
    def state_names(self) -> list[str]:
        return [s[0] for s in self.layout.states]

    @property
    def output_names(self) -> list[str]:
        return [o[0] for o in self.layout.outputs]

    def label(self) -> str:
        return self.protocol.label()

    def who(self, row: int) -> str:
        """Agent ``row`` (of the whole protocol) as an error names it: its follower's id where known."""
        return f"follower {self.ids[row]}" if self.ids is not None else f"agent row {row}"

    # --------------------------------------------------------------- compiled
    @property
    def functions(self) -> tuple[int, int]:
        """(real, complex) C function addresses, compiled on first use."""
        if self._fns is None:
            fr, fc, _ = compiled(self.layout)
            self._fns = (fr, fc)
        return self._fns

    def linear_matrices(self) -> np.ndarray:
        """Each agent's constant matrix of its linear states, (k, nl, nl), by complex step."""
        if self._Jz is None:
            nl = len(self.linear)
            Jz = np.zeros((self.k, nl, nl))
            if nl:
                fr, fc = self.functions
                q, xi, e = np.zeros(self.p), np.zeros(self.n), np.zeros(self.P)
                for i in range(self.k):
                    if derive.linear_matrix(fc, self.buf, self.cbuf, i, 0.0, q, xi, e, self.linear, Jz[i]) != 0:
                        self.explain("rates", i, q, xi, e, 0.0)
            self._Jz = Jz
        return self._Jz

    def kernel_params(self, *, compiled: bool = True) -> abi.Kernel:
        """What the compiled step needs (:class:`controllers.abi.Kernel`).  ``compiled=False``:
        the same types with nothing compiled (the functions' addresses 0, the linear states'
        matrices zero), for a compile ahead that types the loop and never runs it
        (:class:`controllers.agent.LoopTypes`)."""
        fr, fc = self.functions if compiled else (0, 0)
        Jz = self.linear_matrices() if compiled else np.zeros((self.k, len(self.linear), len(self.linear)))
        return abi.Kernel(fr, fc, self.buf, self.cbuf, np.ascontiguousarray(self.core),
                          np.ascontiguousarray(self.linear), np.ascontiguousarray(Jz), self.sent)

    @property
    def sent(self) -> np.ndarray:
        """Where in q the message is, when the protocol sends one of its states; else empty."""
        s = self.protocol.sends
        if isinstance(s, str) and self.P:
            name, o, d, sc, lin = self.layout.state(s)
            return np.arange(o, o + d, dtype=np.int64)
        return np.zeros(0, np.int64)

    # ------------------------------------------------------------ batch calls
    def _rows(self, A, width):
        A = np.ascontiguousarray(A, float)
        if A.shape != (self.k, width):
            raise ValueError(f"expected an array of shape {(self.k, width)}: got {A.shape}")
        return A

    def _run(self, op, t, A, B, C, width):
        out = np.zeros((self.k, width))
        fr, _ = self.functions
        with abi.quiet():
            row = abi.batch(fr, op, self.buf, self.cbuf, float(t), A, B, C, out)
        if row >= 0:
            self.explain(_WHAT[op], row, A[row], B[row], C[row], t)
        return out

    def message(self, Q, XI, t: float = 0.0) -> np.ndarray:
        """Every agent's message, (k, P)."""
        if self.P == 0:
            return np.zeros((self.k, 0))
        Q, XI = self._rows(Q, self.p), self._rows(XI, self.n)
        return self._run(abi.MESSAGE, t, Q, XI, XI, self.P)

    def combination(self, Q, XI, inbox, deg, t: float = 0.0) -> np.ndarray:
        """e_i = deg_i m_i - inbox_i, (k, P)."""
        if self.P == 0:
            return np.zeros((self.k, 0))
        return np.asarray(deg, float)[:, None] * self.message(Q, XI, t) - np.asarray(inbox, float)

    def rates(self, Q, XI, E, t: float = 0.0) -> np.ndarray:
        """Every agent's rates, (k, p)."""
        return self._run(abi.RATES, t, self._rows(Q, self.p), self._rows(XI, self.n), self._rows(E, self.P), self.p)

    def control(self, Q, XI, E, t: float = 0.0) -> np.ndarray:
        """Every agent's input u, (k, m)."""
        return self._run(abi.CONTROL, t, self._rows(Q, self.p), self._rows(XI, self.n), self._rows(E, self.P),
                         self.m)

    def outputs(self, Q, XI, E, t: float = 0.0) -> dict:
        """The declared outputs by name, each (k, size), (k,) for a scalar one (NaN where switched off)."""
        if not self.layout.outputs:
            return {}
        out = self._run(abi.OUTPUTS, t, self._rows(Q, self.p), self._rows(XI, self.n), self._rows(E, self.P),
                        self.layout.n_out)
        return {name: (out[:, o] if sc else out[:, o:o + d]) for name, o, d, sc, when in self.layout.outputs}

    def sends(self, Q, SENT, E, t: float) -> np.ndarray:
        """Whether each agent sends now (its ``send_when``), (k,) bool; every agent without one."""
        if not self.triggered:
            return np.ones(self.k, bool)
        out = self._run(abi.TRIGGER, t, self._rows(Q, self.p), self._rows(SENT, self.P), self._rows(E, self.P), 1)
        return out[:, 0] != 0.0

    def jacobians(self, Q, XI, E, t: float = 0.0) -> dict:
        """Partial derivatives agent by agent (complex step): ``Fq (k,p,p), Fxi (k,p,n), Fe (k,p,P)``
        of the rates, ``Uq, Uxi, Ue`` of the control, ``Mq (k,P,p), Mxi (k,P,n)`` of the message."""
        k, p, n, m, P = self.k, self.p, self.n, self.m, self.P
        J = {"Fq": np.zeros((k, p, p)), "Fxi": np.zeros((k, p, n)), "Fe": np.zeros((k, p, P)),
             "Uq": np.zeros((k, m, p)), "Uxi": np.zeros((k, m, n)), "Ue": np.zeros((k, m, P)),
             "Mq": np.zeros((k, P, p)), "Mxi": np.zeros((k, P, n))}
        Q, XI, E = self._rows(Q, p), self._rows(XI, n), self._rows(E, P)
        fr, fc = self.functions
        with abi.quiet():
            row = derive.blocks(fc, self.buf, self.cbuf, float(t), Q, XI, E, derive.Partials(**J))
        if row >= 0:
            self.explain("rates", row, Q[row], XI[row], E[row], t)
        for key, block in J.items():
            bad = ~np.isfinite(block).all(axis=(1, 2))
            if bad.any():
                row = self._row(int(np.argmax(bad)))
                raise ProtocolFailed(self.label(), _OF[key[0]], row, None, t=t, who=self.who(row),
                                     said=_not_finite(self.label(), key, self.who(row), t))
        return J

    def own_jacobian(self, Q, XI, INB, DEG, t: float = 0.0) -> np.ndarray:
        """d q' / d q of every agent with its measurement and inbox held (its own message in e), (k, p, p)."""
        J = np.zeros((self.k, self.p, self.p))
        fr, fc = self.functions
        with abi.quiet():
            row = derive.own_jacobian(fc, self.buf, self.cbuf, float(t), np.ascontiguousarray(DEG, float),
                                      self._rows(Q, self.p), self._rows(XI, self.n), self._rows(INB, self.P), self.sent,
                                      J)
        if row >= 0:
            sub = self.subset([row])
            e = sub.combination(Q[[row]], XI[[row]], INB[[row]], np.asarray(DEG)[[row]], t)
            sub.explain("rates", 0, Q[row], XI[row], e[0], t, row=row)
        return J

    # --------------------------------------------------------------- failures
    def _row(self, i: int) -> int:
        """Agent ``i`` of this protocol as a row of the whole one."""
        return i if self.origin is None else int(self.origin[i])

    def explain(self, what, i, a, b, c, t, *, row=None):
        """A compiled call of ``what`` raised for agent ``i`` (its arrays a, b, c as the op took
        them): run the same equations in Python and raise what they raise (the exception itself,
        noted with the protocol, equation and agent), or :class:`ProtocolFailed` where Python does
        not reproduce it."""
        py = self.python
        if row is None:
            row = self._row(i)
        a, b, c = np.asarray(a), np.asarray(b), np.asarray(c)
        e = c
        try:
            with np.errstate(all="ignore"):             # a value that is not finite is said below
                if what == "rates":
                    got = py.rates(a, b, e, t, i)
                elif what == "control":
                    got = py.control(a, b, e, t, i)
                elif what == "message":
                    got = py.message(a, b, t, i)
                elif what == "outputs":
                    got = py.outputs(a, b, e, t, i)
                elif what == "send_when":
                    got = py.send_when(a, b, c, t, i)
                else:
                    got = py.rates_jacobian(a, b, e, t, i)
        except EquationRaised as raised:
            exc = raised.error
            exc.add_note(f"raised by {self.label()}: {raised.hook}, {self.who(row)}, t = {t:.6g} s")
            raise exc from None
        try:
            finite = all(np.all(np.isfinite(np.asarray(v, complex))) for v in
                         (got.values() if isinstance(got, dict) else got if isinstance(got, tuple) else [got]))
        except (TypeError, ValueError):
            finite = True
        raise ProtocolFailed(self.label(), what, row, None, t=t, finite=finite, who=self.who(row))

    # ---------------------------------------------------------------- packing
    def pack(self, values: dict) -> np.ndarray:
        """The packed states (k, p) from arrays by state name ((k,) for a scalar, (k, d) else)."""
        Q = np.zeros((self.k, self.p))
        for name, o, d, sc, lin in self.layout.states:
            v = np.asarray(values[name], float)
            Q[:, o:o + d] = v.reshape(self.k, d)
        return Q

    def unpack(self, Q) -> dict:
        """State name -> a copy of its values of every agent, (k,) or (k, d)."""
        Q = np.asarray(Q)
        return {name: (Q[:, o].copy() if sc else Q[:, o:o + d].copy()) for name, o, d, sc, lin in self.layout.states}

    def subset(self, idx) -> "BoundProtocol":
        """The same protocol for the agents ``idx`` only."""
        idx = np.asarray(idx)
        lay = self.layout
        shared = self.buf[:lay.n_shared]
        rows = self.buf[lay.n_shared:].reshape(self.k, lay.stride)[idx] if lay.stride else np.zeros((len(idx), 0))
        new = object.__new__(BoundProtocol)
        new.__dict__.update(self.__dict__)
        new.buf = np.concatenate([shared, rows.ravel()])
        new.cbuf = new.buf.astype(np.complex128)
        new.k = len(idx)
        new.origin = idx if self.origin is None else self.origin[idx]
        new.python = PythonEquations(lay, new.buf)
        new._Jz = None if self._Jz is None else self._Jz[idx]
        return new


#: the equations of :meth:`BoundProtocol.jacobians`'s blocks, by the blocks' first letter
_OF = {"F": "rates", "U": "control", "M": "message"}


def _not_finite(label: str, key: str, who: str, t: float) -> str:
    """What a derivative that is not finite says: ``key`` the block of
    :meth:`BoundProtocol.jacobians` (``Fq``: the rates by the states, ...)."""
    by = {"q": "its states", "xi": "xi", "e": "e"}[key[1:]]
    return (f"{label}: the derivatives of its {_OF[key[0]]} by {by} ({key}) are not finite (inf or nan) for {who} at "
            f"t = {t:.6g} s: numba's complex arithmetic of the derivatives (the complex step) can overflow where "
            "the values do not, as np.tanh of a number whose real part is over some 355 does (docs/protocols.md, "
            "Derivatives)")


_WHAT = {abi.RATES: "rates", abi.CORE: "rates", abi.LINEAR: "rates", abi.CONTROL: "control", abi.MESSAGE: "message",
         abi.OUTPUTS: "outputs", abi.TRIGGER: "send_when", abi.RATES_JACOBIAN: "rates_jacobian"}


class ProtocolFailed(ProtocolError):
    """An equation raised while a run was under way (agent ``row``); ``error`` the Python exception."""

    def __init__(self, label, what, row, error, *, t=None, finite=True, who=None, said=None):
        self.row, self.error, self.what = row, error, what
        if said is not None:                 # what failed, said by the caller
            msg = said
        elif error is None:
            at = "" if t is None else f" at t = {t:.6g} s"
            msg = (f"{label}: its compiled {what} failed for {who or f'agent row {row}'}{at}, but the same equations in "
                   "Python do not "
                   + ("(a difference between numba and Python at these values)" if finite else
                      "raise there: they give a value that is not finite (inf or nan: a division by zero? numba's "
                      "complex arithmetic of the derivatives raises where numpy gives inf)"))
        else:
            msg = f"{type(error).__name__}: {error}"
        super().__init__(msg)
