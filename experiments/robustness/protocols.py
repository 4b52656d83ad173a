"""Protocols of your own for the robustness experiments (``[protocol] class = "protocols.py:Name"``).

* :class:`ConstantGain`: the static protocol (4) with the coupling ``rho (1 + beta_i)`` replaced
  by the constant ``rho``: a linear protocol, so the sampled loop with delays is a linear
  time-invariant map whose spectral radius says whether it converges
  (``tests/test_lifted_model.py``).
* :class:`LeakyAdaptive`: the adaptive protocol (18)-(21) with leakage of alpha toward a fixed
  value: ``alpha' = k q - k sigma (alpha - b) - leak (alpha - alpha_star)``.  Under measurement
  noise q has a positive mean, and the paper's law lets alpha and b climb without end at the
  slope ``f k E[q] / (k sigma + f)``; the leakage (Ioannou & Kokotovic's sigma-modification
  toward a fixed value) bounds it: at rest alpha = b = alpha_star + k E[q] / leak.

Both are the paper's protocols with one equation changed, written with the public description
(docs/protocols.md): a subclass redeclares the state whose rate changes.
"""

from controllers import AdaptiveObserver, Param, State, StaticCoupling, equation, mv, uniform
from controllers.paper import adaptive_coupling


@equation
def constant_gain_theta_rate(theta, xi, e, Acl, BK, rho):
    """(4) with the constant coupling rho: theta_i' = (A + c B K) theta_i + rho B K (e_i - xi_i)."""
    return mv(Acl, theta) + rho * mv(BK, e - xi)


class ConstantGain(StaticCoupling):
    """The static protocol (4) with the constant coupling rho (no beta_i): linear."""

    name = "constant_gain"
    theta = State("n", initial=uniform(-10.0, 10.0), rate=constant_gain_theta_rate, unit="m, m/s",
                  doc="the observer state theta_i")


@equation
def leaky_coupling(alpha, b, xi, e, Gamma, k, sigma, leak, alpha_star):
    """(19) with leakage: alpha_i' = k_i r^T Gamma r - k_i sigma_i (alpha_i - b_i) - leak (alpha_i - alpha*)."""
    return adaptive_coupling(alpha, b, xi, e, Gamma, k, sigma) - leak * (alpha - alpha_star)


class LeakyAdaptive(AdaptiveObserver):
    """The adaptive protocol (18)-(21) with leakage of alpha toward alpha_star."""

    name = "leaky_adaptive"
    alpha = State(initial=uniform(3.0, 10.0), rate=leaky_coupling, doc="the adaptive coupling alpha_i, with leakage")
    leak = Param(0.05, ge=0.0, unit="1/s", doc="the leakage rate of alpha toward alpha_star")
    alpha_star = Param(3.0, doc="where the leakage pulls alpha")
