"""Protocols of your own for the robustness experiments (``[protocol] class = "protocols.py:Name"``).

* :class:`ConstantGain`: the static protocol (4) with the coupling ``rho (1 + beta_i)`` replaced
  by the constant ``rho``: a linear protocol (the example of docs/protocols.md without the beta term), so
  the sampled loop with delays is a linear time-invariant map whose spectral radius says whether
  it converges (``tests/test_lifted_model.py``).
* :class:`LeakyAdaptive`: the adaptive protocol (18)-(21) with leakage of alpha toward a fixed
  value: ``alpha' = k q - k sigma (alpha - b) - LEAK (alpha - ALPHA_STAR)``.  Under measurement
  noise q has a positive mean, and the paper's law lets alpha and b climb without end at the
  slope ``f k E[q] / (k sigma + f)``; the leakage (Ioannou & Kokotovic's sigma-modification
  toward a fixed value) bounds it: at rest alpha = b = ALPHA_STAR + k E[q] / LEAK.
"""

import numpy as np

from controllers import AdaptiveObserver, StaticCoupling


class ConstantGain(StaticCoupling):
    """(4) with the constant coupling rho: returns the gain on B K (e_i - xi_i) and its d/dbeta_i."""

    def _gain(self, q, beta):
        return np.full_like(beta, self.rho), np.zeros_like(beta)


class LeakyAdaptive(AdaptiveObserver):
    """(19) with leakage toward ALPHA_STAR at the rate LEAK (1/s)."""

    LEAK = 0.05
    ALPHA_STAR = 3.0

    def _coupling_rates(self, q, r, dq):
        super()._coupling_rates(q, r, dq)
        dq[:, self.layout.alpha] -= self.LEAK * (q[:, self.layout.alpha] - self.ALPHA_STAR)

    def _observer_jacobians(self, q, xi, e, J):
        super()._observer_jacobians(q, xi, e, J)
        J["Fq"][:, self.layout.alpha, self.layout.alpha] -= self.LEAK
