"""Event-triggered communication of the paper's static protocol (Theorem 1), written with dacdr's
public description of a protocol (docs/protocols.md).

Follower j sends theta_j only when

    ||theta_j - theta_j_sent|| > c0 exp(-beta t) + c1 ||e_j||

(Dimarogonas, Frazzoli and Johansson, IEEE TAC 57(5), 2012; the time-dependent threshold of
Seyboth, Dimarogonas and Johansson, Automatica 49(1), 2013), with theta_j_sent the value it last
sent and e_j its own combination of its in-neighbours' messages.  Its out-neighbours hold the
last value they received, as on a lost message, so delays and losses of [network] apply to the
messages sent unchanged, and each link's ``sent`` in summary.json counts them.  In a sampled
loop an agent decides once a period, so there is no Zeno behaviour; with c0 = c1 = 0 it sends
whenever theta_j changed: the periodic protocol.
"""

import numpy as np

from controllers import Param, StaticCoupling, sq


class EventTriggered(StaticCoupling):
    """The static protocol (3)-(5) that sends theta_j only when it moved past a threshold."""

    name = "event_triggered"

    c0 = Param(0.0, ge=0.0, unit="m, m/s", doc="the threshold's part that decays as exp(-beta t)")
    c1 = Param(0.0, ge=0.0, doc="the threshold's part relative to ||e_j||")
    beta = Param(1.0, ge=0.0, unit="1/s", doc="the decay rate of c0's part")

    def send_when(theta, sent, e, t, c0, c1, beta):
        """||theta_j - theta_j_sent|| > c0 exp(-beta t) + c1 ||e_j||."""
        threshold = c0 * np.exp(-beta * t) + c1 * np.sqrt(sq(e))
        return sq(theta - sent) > threshold * threshold
