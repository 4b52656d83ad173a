"""The protocol equations (3)-(5), (7), (17)-(21) and ref. [30], over an agent axis.

Shapes: ``k`` agents, state dimension ``n``, inputs ``m``, disturbance dimension ``s``.
Each agent's own controller state is packed as ``q = [theta (n), z (s), alpha, b]``
(``p = n + s + 2``) whatever the protocol; entries a protocol does not use stay
constant (their rates are zero).

The relative signals an agent has are

* ``xi_i = sum_j a_ij (x_i - x_j) + a_i0 (x_i - x_0)``  (measured relative state),
* ``e_i = sum_j a_ij (theta_i - theta_j) + a_i0 theta_i``  (from neighbours' theta_j),
* ``w_i = sum_j a_ij (u_nom_i - u_nom_j) + a_i0 u_nom_i``  (from neighbours' nominal
  inputs; only the [30] baseline with the observer needs it).

Every protocol gives its rates and their partial derivatives with respect to
``q``, ``xi``, ``e`` and ``w`` agent by agent; the continuous-time reference chains
them through the graph into a sparse Jacobian, and the sampled-data controller uses
the own-state part for its implicit step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["StateLayout", "Protocol", "StaticCoupling", "AdaptiveObserver", "LvBaseline", "NoControl",
           "make_protocol"]


@dataclass(frozen=True)
class StateLayout:
    """Where theta, z, alpha and b sit in an agent's packed state q."""

    n: int
    s: int

    @property
    def p(self) -> int:
        return self.n + self.s + 2

    @property
    def theta(self) -> slice:
        return slice(0, self.n)

    @property
    def z(self) -> slice:
        return slice(self.n, self.n + self.s)

    @property
    def alpha(self) -> int:
        return self.n + self.s

    @property
    def b(self) -> int:
        return self.n + self.s + 1

    def pack(self, theta, z, alpha, b) -> np.ndarray:
        """Pack (k, n), (k, s), (k,), (k,) into q of shape (k, p)."""
        theta = np.atleast_2d(theta)
        k = theta.shape[0]
        q = np.empty((k, self.p))
        q[:, self.theta] = theta
        q[:, self.z] = np.reshape(z, (k, self.s))
        q[:, self.alpha] = np.reshape(alpha, (k,))
        q[:, self.b] = np.reshape(b, (k,))
        return q


def _mv(M, v):
    """Batched matrix-vector product: (k, a, b) x (k, b) -> (k, a); M may be (a, b)."""
    if M.ndim == 2:
        return v @ M.T
    return np.matmul(M, v[:, :, None])[:, :, 0]


def _quad(v, M):
    """Batched quadratic form v_k^T M v_k, (k, n) -> (k,)."""
    return np.sum((v @ M) * v, axis=1)


class Protocol:
    """Base class: the disturbance observer (7) and the packing shared by all protocols.

    Parameters
    ----------
    A : (n, n), B : (n, m)
        Agent model.
    K : (m, n), Pinv : (n, n), Gamma : (n, n)
        From the LMI design, ``K = -B^T P^{-1}``, ``Gamma = P^{-1} B B^T P^{-1}``.
    L : (s, n), F : (m, s)
        Observer gain (Lemma 3) and matching matrix (``E = B F``).
    c : float
        Feedback coupling gain.
    S : (k, s, s)
        Exosystem matrices, one per agent.
    observer : bool
        Use the disturbance observer (7) to cancel ``F dhat``.
    """

    kind = "base"
    #: True when the DOB needs the neighbours' nominal inputs (message w_i)
    needs_w = False
    #: True when agents exchange theta_j
    uses_theta = True
    uses_alpha = False
    #: False when the controller has no states that move (nothing to integrate)
    has_dynamics = True

    def __init__(self, *, A, B, K, Pinv, Gamma, L, F, c, S, observer=True):
        self.A = np.asarray(A, float)
        self.B = np.asarray(B, float)
        self.K = np.asarray(K, float)
        self.Pinv = np.asarray(Pinv, float)
        self.Gamma = np.asarray(Gamma, float)
        self.L = np.asarray(L, float)
        self.F = np.asarray(F, float)
        self.c = float(c)
        self.S = np.asarray(S, float)
        if self.S.ndim == 2:
            self.S = self.S[None]
        self.observer = bool(observer)
        n, m = self.B.shape
        s = self.L.shape[0]
        self.n, self.m, self.s = n, m, s
        self.layout = StateLayout(n, s)
        self.k = self.S.shape[0]
        self.BK = self.B @ self.K
        self.Acl = self.A + self.c * self.BK                          # A + c B K
        self.M = self.S @ self.L - self.L @ self.A                    # (k, s, n): S_i L - L A
        self.LB = self.L @ self.B                                     # (s, m)
        self.FL = self.F @ self.L                                     # (m, n)

    # ---------------------------------------------------------------- interface
    def subset(self, idx) -> "Protocol":
        """The same protocol for the agents ``idx`` only (per-agent parameters sliced)."""
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        new.S = self.S[idx]
        new.M = self.M[idx]
        new.k = new.S.shape[0]
        for name in self._per_agent:
            setattr(new, name, np.broadcast_to(getattr(self, name), (self.k,))[idx])
        return new

    _per_agent: tuple = ()

    def dhat(self, q, xi):
        """(7), algebraic: ``dhat_i = z_i + L xi_i``, shape (k, s)."""
        return q[:, self.layout.z] + xi @ self.L.T

    def nominal(self, q, xi, e):
        """Nominal input (without disturbance compensation), shape (k, m)."""
        raise NotImplementedError

    def control(self, q, xi, e):
        """(3)/(17): ``u_i = u_nom_i - F dhat_i`` (observer on), shape (k, m)."""
        u = self.nominal(q, xi, e)
        if self.observer:
            u = u - self.dhat(q, xi) @ self.F.T
        return u

    def rates(self, q, xi, e, w=None):
        """Time derivative of the packed state q, shape (k, p)."""
        lay = self.layout
        dq = np.zeros_like(q)
        self._observer_rates(q, xi, e, dq)
        # (7) z_i' = S_i z_i + (S_i L - L A) xi_i - L B w_i, with w_i = c K e_i for (3)/(17)
        z = q[:, lay.z]
        dq[:, lay.z] = _mv(self.S, z) + _mv(self.M, xi) - self._dob_input(q, xi, e, w) @ self.LB.T
        return dq

    def jacobians(self, q, xi, e):
        """Partial derivatives, agent by agent.

        Returns
        -------
        dict of ndarray
            ``Fq (k,p,p), Fxi (k,p,n), Fe (k,p,n), Fw (k,p,m)`` for the rates,
            ``Uq (k,m,p), Uxi (k,m,n), Ue (k,m,n)`` for the control and
            ``Nq, Nxi, Ne`` (same shapes) for the nominal input.
        """
        k, n, m, s, p = q.shape[0], self.n, self.m, self.s, self.layout.p
        lay = self.layout
        J = {
            "Fq": np.zeros((k, p, p)), "Fxi": np.zeros((k, p, n)), "Fe": np.zeros((k, p, n)),
            "Fw": np.zeros((k, p, m)), "Nq": np.zeros((k, m, p)), "Nxi": np.zeros((k, m, n)),
            "Ne": np.zeros((k, m, n)),
        }
        self._observer_jacobians(q, xi, e, J)
        J["Fq"][:, lay.z, lay.z] = self.S
        J["Fxi"][:, lay.z, :] = self.M
        self._dob_input_jacobian(J)
        J["Uq"] = J["Nq"].copy()
        J["Uxi"] = J["Nxi"].copy()
        J["Ue"] = J["Ne"].copy()
        if self.observer:
            J["Uq"][:, :, lay.z] -= self.F
            J["Uxi"] -= self.FL
        return J

    # --------------------------------------------------------------- internals
    def _observer_rates(self, q, xi, e, dq):
        pass

    def _observer_jacobians(self, q, xi, e, J):
        pass

    def _dob_input(self, q, xi, e, w):
        # the paper's (7): - c L B K e_i, i.e. w_i = c K e_i (u_nom = c K theta)
        return self.c * e @ self.K.T

    def _dob_input_jacobian(self, J):
        J["Fe"][:, self.layout.z, :] -= self.c * self.LB @ self.K


class _ThetaObserver(Protocol):
    """Shared u_nom = c K theta (3)/(17) and the beta of (5)/(20)."""

    def nominal(self, q, xi, e):
        return self.c * q[:, self.layout.theta] @ self.K.T

    def beta(self, xi, e):
        """(5)/(20): ``beta_i = (e_i - xi_i)^T P^{-1} (e_i - xi_i)``, shape (k,)."""
        r = e - xi
        return _quad(r, self.Pinv)

    def _gain(self, q, beta):
        """Coupling multiplying B K (e_i - xi_i) in (4)/(18) and its d/dbeta."""
        raise NotImplementedError

    def _observer_rates(self, q, xi, e, dq):
        lay = self.layout
        r = e - xi
        beta = _quad(r, self.Pinv)
        gain, _ = self._gain(q, beta)
        # (4)/(18): theta' = (A + c B K) theta + gain * B K (e - xi)
        dq[:, lay.theta] = q[:, lay.theta] @ self.Acl.T + gain[:, None] * (r @ self.BK.T)
        self._coupling_rates(q, r, dq)

    def _coupling_rates(self, q, r, dq):
        """Rates of the adaptive coupling states (none for static coupling)."""

    def _observer_jacobians(self, q, xi, e, J):
        lay = self.layout
        r = e - xi
        beta = _quad(r, self.Pinv)
        gain, dgain = self._gain(q, beta)
        BKr = r @ self.BK.T
        Pr = r @ self.Pinv
        Dr = gain[:, None, None] * self.BK + 2.0 * dgain[:, None, None] * BKr[:, :, None] * Pr[:, None, :]
        J["Fq"][:, lay.theta, lay.theta] = self.Acl
        J["Fe"][:, lay.theta, :] = Dr
        J["Fxi"][:, lay.theta, :] = -Dr
        J["Nq"][:, :, lay.theta] = self.c * self.K


class StaticCoupling(_ThetaObserver):
    """Theorem 1: static coupling, (3)-(5).

    .. math::

        u_i = c K \\theta_i - F \\hat d_i, \\quad
        \\dot\\theta_i = (A + cBK)\\theta_i + \\rho (1 + \\beta_i) B K (e_i - \\xi_i)

    Parameters
    ----------
    rho : float
        Static coupling of (4); Theorem 1 needs ``rho >= 4 c g_max / lambda_0``.
    """

    kind = "static"

    def __init__(self, *, rho, **kw):
        super().__init__(**kw)
        self.rho = float(rho)

    def _gain(self, q, beta):
        return self.rho * (1.0 + beta), np.full_like(beta, self.rho)


class AdaptiveObserver(_ThetaObserver):
    """Theorems 2 and 3: adaptive state observer with low-pass filter, (17)-(21).

    .. math::

        \\dot\\theta_i = (A + cBK)\\theta_i + (\\alpha_i + \\beta_i) B K (e_i - \\xi_i) \\quad (18)

        \\dot\\alpha_i = k_i (e_i - \\xi_i)^T \\Gamma (e_i - \\xi_i) - k_i \\sigma_i (\\alpha_i - b_i) \\quad (19)

        \\dot b_i = \\rho_i (\\alpha_i - b_i) \\quad (21)

    Parameters
    ----------
    k_gain : float or (k,) array
        Learning rate k_i of (19).
    sigma : float or (k,) array
        Damping of (19); 0 is "without the filter" (Fig. 2c dashed).
    filter_rate : float or (k,) array
        rho_i of the low-pass filter (21).
    """

    kind = "adaptive"
    uses_alpha = True
    _per_agent = ("k_gain", "sigma", "filter_rate")

    def __init__(self, *, k_gain, sigma, filter_rate, **kw):
        super().__init__(**kw)
        self.k_gain = np.asarray(k_gain, float)
        self.sigma = np.asarray(sigma, float)
        self.filter_rate = np.asarray(filter_rate, float)

    def _gain(self, q, beta):
        return q[:, self.layout.alpha] + beta, np.ones_like(beta)

    def _coupling_rates(self, q, r, dq):
        lay = self.layout
        alpha, b = q[:, lay.alpha], q[:, lay.b]
        # (19) adaptive coupling
        dq[:, lay.alpha] = self.k_gain * _quad(r, self.Gamma) - self.k_gain * self.sigma * (alpha - b)
        # (21) low-pass filter
        dq[:, lay.b] = self.filter_rate * (alpha - b)

    def _observer_jacobians(self, q, xi, e, J):
        super()._observer_jacobians(q, xi, e, J)
        lay = self.layout
        r = e - xi
        k = q.shape[0]
        kk = np.broadcast_to(self.k_gain, (k,))
        ks = kk * np.broadcast_to(self.sigma, (k,))
        rf = np.broadcast_to(self.filter_rate, (k,))
        J["Fq"][:, lay.theta, lay.alpha] = r @ self.BK.T
        dr = 2.0 * kk[:, None] * (r @ self.Gamma)
        J["Fe"][:, lay.alpha, :] = dr
        J["Fxi"][:, lay.alpha, :] = -dr
        J["Fq"][:, lay.alpha, lay.alpha] = -ks
        J["Fq"][:, lay.alpha, lay.b] = ks
        J["Fq"][:, lay.b, lay.alpha] = rf
        J["Fq"][:, lay.b, lay.b] = -rf


class LvBaseline(Protocol):
    """The baseline of ref. [30] (Lv, Li, Duan et al.), in the standard form of NOTES.md §9.

    .. math::

        u_i = (\\alpha_i + \\beta_i) K \\xi_i - F \\hat d_i,\\quad
        \\beta_i = \\xi_i^T P^{-1} \\xi_i,\\quad
        \\dot\\alpha_i = \\tau_i \\xi_i^T \\Gamma \\xi_i, \\; \\alpha_i(0) > 0

    (``alpha_i`` is the paper's d_i of [30], renamed to keep d for disturbances.)  The
    adaptive gain multiplies the control input directly, which is what makes it burst.
    With the disturbance observer, the term ``-c L B K e_i`` of (7) becomes
    ``-L B [sum_j a_ij (u_nom_i - u_nom_j) + a_i0 u_nom_i]``: each agent also
    receives its in-neighbours' nominal inputs (message ``w``).  theta and b are unused.

    Parameters
    ----------
    tau : float or (k,) array
        Adaptation rate of the gain.
    """

    kind = "lv"
    uses_theta = False
    uses_alpha = True
    _per_agent = ("tau",)

    def __init__(self, *, tau, **kw):
        super().__init__(**kw)
        self.tau = np.asarray(tau, float)
        self.needs_w = bool(self.observer)

    def beta(self, xi, e=None):
        return _quad(xi, self.Pinv)

    def nominal(self, q, xi, e):
        gain = q[:, self.layout.alpha] + _quad(xi, self.Pinv)
        return gain[:, None] * (xi @ self.K.T)

    def _observer_rates(self, q, xi, e, dq):
        dq[:, self.layout.alpha] = self.tau * _quad(xi, self.Gamma)

    def _observer_jacobians(self, q, xi, e, J):
        lay = self.layout
        k = q.shape[0]
        gain = q[:, lay.alpha] + _quad(xi, self.Pinv)
        Kxi = xi @ self.K.T
        Pxi = xi @ self.Pinv
        J["Nxi"][:] = gain[:, None, None] * self.K + 2.0 * Kxi[:, :, None] * Pxi[:, None, :]
        J["Nq"][:, :, lay.alpha] = Kxi
        J["Fxi"][:, lay.alpha, :] = 2.0 * np.broadcast_to(self.tau, (k,))[:, None] * (xi @ self.Gamma)

    def _dob_input(self, q, xi, e, w):
        if not self.observer:
            return np.zeros((q.shape[0], self.m))
        if w is None:
            raise ValueError("the [30] baseline with observer needs w (neighbours' nominal inputs)")
        return w

    def _dob_input_jacobian(self, J):
        if self.observer:
            J["Fw"][:, self.layout.z, :] = -self.LB


class NoControl(Protocol):
    """``u = 0``: free drift under the disturbance (observer states frozen)."""

    kind = "none"
    uses_theta = False
    has_dynamics = False

    def __init__(self, **kw):
        kw["observer"] = False
        super().__init__(**kw)

    def nominal(self, q, xi, e):
        return np.zeros((q.shape[0], self.m))

    def rates(self, q, xi, e, w=None):
        return np.zeros_like(q)

    def jacobians(self, q, xi, e):
        k, n, m, p = q.shape[0], self.n, self.m, self.layout.p
        z = {"Fq": (p, p), "Fxi": (p, n), "Fe": (p, n), "Fw": (p, m), "Nq": (m, p), "Nxi": (m, n),
             "Ne": (m, n), "Uq": (m, p), "Uxi": (m, n), "Ue": (m, n)}
        return {key: np.zeros((k,) + shp) for key, shp in z.items()}


#: the built-in protocol class of each kind
KINDS = {"static": "StaticCoupling", "adaptive": "AdaptiveObserver", "lv": "LvBaseline", "none": "NoControl"}


def make_protocol(kind: str, *, A, B, K, Pinv, Gamma, L, F, c, S, observer=True, rho=None,
                  k_gain=1.0, sigma=0.5, filter_rate=1.0, tau=1.0, cls: type | None = None) -> Protocol:
    """Build the protocol named ``kind`` ("static", "adaptive", "lv", "none"); ``cls``: a subclass
    of that kind's class (a protocol of your own) to build instead, with the same arguments."""
    if kind not in KINDS:
        raise ValueError(f"protocol kind should be one of 'static', 'adaptive', 'lv', 'none': got {kind!r}")
    base = globals()[KINDS[kind]]
    if cls is None:
        cls = base
    elif not (isinstance(cls, type) and issubclass(cls, base)):
        raise TypeError(f"{getattr(cls, '__name__', cls)!s} is not a subclass of {base.__name__} "
                        f"(the class of protocol kind {kind!r})")
    common = dict(A=A, B=B, K=K, Pinv=Pinv, Gamma=Gamma, L=L, F=F, c=c, S=S, observer=observer)
    if kind == "static":
        return cls(rho=rho, **common)
    if kind == "adaptive":
        return cls(k_gain=k_gain, sigma=sigma, filter_rate=filter_rate, **common)
    if kind == "lv":
        return cls(tau=tau, **common)
    return cls(**common)
