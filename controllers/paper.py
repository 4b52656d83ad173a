"""The paper's protocols, declared with the public description of :mod:`controllers.protocol`.

Equation numbers are the paper's (docs/conventions.md).  Every agent i has its measured relative
state ``xi_i`` and, from its in-neighbours' messages, ``e_i = sum_j a_ij (m_i - m_j) + a_i0 m_i``.

* :class:`StaticCoupling` (``kind = "static"``), Theorem 1:
  u_i = c K theta_i - F dhat_i (3);
  theta_i' = A theta_i + c B K theta_i + rho (1 + beta_i) B K (e_i - xi_i) (4);
  beta_i = (e_i - xi_i)^T P^-1 (e_i - xi_i) (5).  It sends theta_i.
* :class:`AdaptiveObserver` (``kind = "adaptive"``), Theorems 2 and 3: the same u (17);
  theta_i' = A theta_i + c B K theta_i + (alpha_i + beta_i) B K (e_i - xi_i) (18);
  alpha_i' = k_i (e_i - xi_i)^T Gamma (e_i - xi_i) - k_i sigma_i (alpha_i - b_i) (19);
  beta_i as (5) (20); b_i' = rho_i (alpha_i - b_i) (21).  ``sigma = 0`` is "without the filter".
* :class:`LvBaseline` (``kind = "lv"``), ref. [30] in the standard form of docs/conventions.md, the [30] baseline:
  u_i = (alpha_i + rho_i) K xi_i - F dhat_i, rho_i = xi_i^T P^-1 xi_i,
  alpha_i' = tau_i xi_i^T Gamma xi_i (its d_i, renamed: d is the disturbance here).  With the
  observer it sends its nominal input, and (7)'s ``- c L B K e_i`` becomes ``- L B w_i`` with
  w_i the combination of its in-neighbours' nominal inputs (its e_i).
* :class:`NoControl` (``kind = "none"``): u_i = 0.
* The disturbance observer (7), read algebraically (docs/conventions.md, the protocols' equations), in every protocol but none:
  dhat_i = z_i + L xi_i, z_i' = S_i z_i + (S_i L - L A) xi_i - L B w_i with w_i = c K e_i for
  (3)/(17): :func:`disturbance_estimate` and :func:`disturbance_observer`.  ``observer = false``
  switches it off (z frozen, no compensation).
"""

from __future__ import annotations

import numpy as np

from controllers.ops import mv, quad
from controllers.protocol import Check, Message, Output, Param, Protocol, State, equation, uniform

__all__ = ["StaticCoupling", "AdaptiveObserver", "LvBaseline", "NoControl", "BUILT_IN", "coupling_weight",
           "theta_observer", "adaptive_coupling", "low_pass", "disturbance_estimate", "disturbance_observer",
           "coupling_constants", "observed_theta_control", "theta_disturbance_observer", "static_theta_rate",
           "adaptive_theta_rate", "lv_nominal", "lv_gain_rate", "lv_disturbance_observer", "lv_control"]


# ----------------------------------------------------------------------------- equations
@equation
def coupling_weight(e, xi, Pinv):
    """(5)/(20): beta_i = (e_i - xi_i)^T P^-1 (e_i - xi_i)."""
    r = e - xi
    return quad(r, Pinv)


@equation
def theta_observer(theta, xi, e, Acl, BK, gain):
    """(4)/(18): theta_i' = (A + c B K) theta_i + gain_i B K (e_i - xi_i), with the gain
    rho (1 + beta_i) of (4) or alpha_i + beta_i of (18)."""
    return mv(Acl, theta) + gain * mv(BK, e - xi)


@equation
def adaptive_coupling(alpha, b, xi, e, Gamma, k, sigma):
    """(19): alpha_i' = k_i (e_i - xi_i)^T Gamma (e_i - xi_i) - k_i sigma_i (alpha_i - b_i)."""
    return k * quad(e - xi, Gamma) - k * sigma * (alpha - b)


@equation
def low_pass(alpha, b, filter_rate):
    """(21): b_i' = rho_i (alpha_i - b_i) (the filter rate rho_i)."""
    return filter_rate * (alpha - b)


@equation
def disturbance_estimate(z, xi, L):
    """(7), algebraic: dhat_i = z_i + L xi_i."""
    return z + mv(L, xi)


@equation
def disturbance_observer(z, xi, w, S, L, LA, LB):
    """(7): z_i' = S_i z_i + (S_i L - L A) xi_i - L B w_i = S_i dhat_i - L A xi_i - L B w_i."""
    return mv(S, z + mv(L, xi)) - mv(LA, xi) - mv(LB, w)


def coupling_constants(A, B, K, L, c):
    """The products the equations use, computed once: A + c B K, B K, L A, L B, L B K."""
    BK = B @ K
    return {"Acl": A + c * BK, "BK": BK, "LA": L @ A, "LB": L @ B, "LBK": L @ BK}


# --------------------------------------------------------------------- the protocols
@equation
def observed_theta_control(theta, z, xi, K, F, L, c, observer):
    """(3)/(17): u_i = c K theta_i - F dhat_i (c K theta_i where the observer is off)."""
    u = c * mv(K, theta)
    return u - mv(F, disturbance_estimate(z, xi, L)) if observer else u


@equation
def theta_disturbance_observer(z, xi, e, S, L, LA, LBK, c, observer):
    """(7) for a nominal input c K theta_i, w_i = c K e_i: z_i' = S_i dhat_i - L A xi_i - c L B K e_i
    (z frozen where the observer is off)."""
    return mv(S, z + mv(L, xi)) - mv(LA, xi) - c * mv(LBK, e) if observer else 0.0 * z


@equation
def static_theta_rate(theta, xi, e, Acl, BK, Pinv, rho):
    """(4) with (5): theta_i' = (A + c B K) theta_i + rho (1 + beta_i) B K (e_i - xi_i)."""
    r = e - xi
    return mv(Acl, theta) + rho * (1.0 + quad(r, Pinv)) * mv(BK, r)


@equation
def adaptive_theta_rate(theta, alpha, xi, e, Acl, BK, Pinv):
    """(18) with (20): theta_i' = (A + c B K) theta_i + (alpha_i + beta_i) B K (e_i - xi_i)."""
    r = e - xi
    return mv(Acl, theta) + (alpha + quad(r, Pinv)) * mv(BK, r)


class StaticCoupling(Protocol):
    """Theorem 1: static coupling, (3)-(5), with the disturbance observer (7)."""

    name = "static"
    sends = "theta"

    theta = State("n", initial=uniform(-10.0, 10.0), rate=static_theta_rate, unit="x",
                  doc="the observer state theta_i of (4)")
    z = State("s", initial=uniform(-10.0, 10.0), linear=True, rate=theta_disturbance_observer, unit="d",
              doc="the disturbance observer's z_i of (7)")
    dhat = Output("s", disturbance_estimate, when="observer", unit="d", doc="(7)'s estimate dhat_i")

    rho = Param(gt=0.0, doc="the static coupling of (4); Theorem 1 needs rho >= 4 c g_max / lambda_0")
    observer = Param(True, doc="the disturbance observer (7)")
    allow_below_bound = Param(False, doc="run with rho below Theorem 1's bound")

    constants = coupling_constants
    control = observed_theta_control

    def check(ctx):
        """Theorem 1's bound rho >= 4 c g_max / lambda_0 (of each mode of a switching graph)."""
        rho, des = ctx.params["rho"], ctx.design
        if ctx.params["allow_below_bound"]:
            return [Check("theorem1_bound", True, f"rho = {rho} vs 4 c g_max / lambda_0 = {des.rho_min:.6g} "
                                                  "(not required: protocol.allow_below_bound = true)")]
        if not ctx.modes:
            ok = rho >= des.rho_min
            detail = (f"rho = {rho} vs 4 c g_max / lambda_0 = {des.rho_min:.6g}" if ok else
                      f"protocol.rho = {rho} is below Theorem 1's bound 4 c g_max / lambda_0 = {des.rho_min:.4f}; "
                      "raise rho or set protocol.allow_below_bound = true")
            return [Check("theorem1_bound", bool(ok), detail)]
        for mode in ctx.modes:
            if not mode["spanning"]:                 # Theorem 1 needs a spanning tree: no bound to check
                continue
            bound = mode["rho_min"]
            if rho < bound:
                return [Check("theorem1_bound", False,
                              f"protocol.rho = {rho} is below Theorem 1's bound 4 c g_max / lambda_0 = {bound:.4f} of "
                              f"mode {mode['index']} of the switching schedule (the graph from t = {mode['start']:g} "
                              "s); raise rho or set protocol.allow_below_bound = true")]
        return [Check("theorem1_bound", True, f"rho = {rho} vs the bound of every spanning mode")]


class AdaptiveObserver(Protocol):
    """Theorems 2 and 3: the adaptive state observer with low-pass filter, (17)-(21), with the
    disturbance observer (7)."""

    name = "adaptive"
    sends = "theta"

    theta = State("n", initial=uniform(-10.0, 10.0), rate=adaptive_theta_rate, unit="x",
                  doc="the observer state theta_i of (18)")
    alpha = State(initial=uniform(3.0, 10.0), rate=adaptive_coupling, doc="the adaptive coupling alpha_i of (19)")
    b = State(initial=uniform(0.0, 2.0), rate=low_pass, doc="the low-pass filtered b_i of (21)")
    z = State("s", initial=uniform(-10.0, 10.0), linear=True, rate=theta_disturbance_observer,
              unit="d", doc="the disturbance observer's z_i of (7)")
    dhat = Output("s", disturbance_estimate, when="observer", unit="d", doc="(7)'s estimate dhat_i")

    k = Param(1.0, per_agent=True, gt=0.0, doc="the learning rate k_i of (19)")
    sigma = Param(0.5, per_agent=True, ge=0.0, doc="the damping sigma_i of (19); 0 is without the filter")
    filter_rate = Param(1.0, per_agent=True, gt=0.0, doc="the filter rate rho_i of (21)")
    observer = Param(True, doc="the disturbance observer (7)")

    constants = coupling_constants
    control = observed_theta_control

    def check(ctx):
        """Lemma 4: alpha_i(0) > b_i(0)."""
        a, b = ctx.initial["alpha"], ctx.initial["b"]
        bad = [ctx.followers[i] for i in np.flatnonzero(a <= b)]
        if bad:
            return [Check("lemma4", False, f"initial alpha_i <= b_i for followers {', '.join(map(str, bad))}; "
                                           "Lemma 4 needs alpha_i(0) > b_i(0)")]
        return [Check("lemma4", True, "alpha_i(0) > b_i(0) for every follower")]


@equation
def lv_nominal(alpha, xi, K, Pinv):
    """[30]: u_nom_i = (alpha_i + rho_i) K xi_i, rho_i = xi_i^T P^-1 xi_i."""
    return (alpha + quad(xi, Pinv)) * mv(K, xi)


@equation
def lv_gain_rate(xi, Gamma, tau):
    """[30]: alpha_i' = tau_i xi_i^T Gamma xi_i."""
    return tau * quad(xi, Gamma)


@equation
def lv_disturbance_observer(z, xi, e, S, L, LA, LB, observer):
    """(7) with - L B w_i, w_i = e_i: the combination of the in-neighbours' nominal inputs."""
    return disturbance_observer(z, xi, e, S, L, LA, LB) if observer else 0.0 * z


@equation
def lv_control(alpha, z, xi, K, Pinv, F, L, observer):
    """[30]: u_i = u_nom_i - F dhat_i."""
    u = lv_nominal(alpha, xi, K, Pinv)
    return u - mv(F, disturbance_estimate(z, xi, L)) if observer else u


class LvBaseline(Protocol):
    """The baseline of ref. [30] (docs/conventions.md, the [30] baseline): the adaptive gain multiplies the input, which
    makes it burst; with the disturbance observer (7) it sends its nominal input."""

    name = "lv"
    sends = Message("m", lv_nominal, when="observer")

    alpha = State(initial=uniform(3.0, 10.0), rate=lv_gain_rate, doc="the adaptive gain (d_i of [30]), > 0")
    z = State("s", initial=uniform(-10.0, 10.0), linear=True, rate=lv_disturbance_observer, unit="d",
              doc="the disturbance observer's z_i of (7)")
    dhat = Output("s", disturbance_estimate, when="observer", unit="d", doc="(7)'s estimate dhat_i")

    tau = Param(1.0, per_agent=True, gt=0.0, doc="the adaptation rate tau_i")
    observer = Param(True, doc="the disturbance observer (7)")

    constants = coupling_constants
    control = lv_control

    def check(ctx):
        """The gain starts positive: alpha_i(0) > 0."""
        bad = [ctx.followers[i] for i in np.flatnonzero(ctx.initial["alpha"] <= 0)]
        if bad:
            return [Check("gain_positive", False, "initial.alpha must be > 0 for the [30] baseline's gain; not so for "
                                                  f"followers {', '.join(map(str, bad))}")]
        return [Check("gain_positive", True, "alpha_i(0) > 0 for every follower")]


class NoControl(Protocol):
    """u_i = 0: free drift under the disturbance."""

    name = "none"

    def control(m):
        return np.zeros(m)


#: the built-in protocols by ``[protocol] kind``
BUILT_IN = {p.name: p for p in (StaticCoupling, AdaptiveObserver, LvBaseline, NoControl)}
