"""Li, Wen, Duan and Ren, "Designing fully distributed consensus protocols for linear multi-agent
systems with directed graphs", IEEE TAC 60(4), 2015: the node-based adaptive protocol, written
with dacdr's public description of a protocol (docs/protocols.md).

    u_i = (d_i + rho_i) K xi_i,   rho_i = xi_i^T P^-1 xi_i,   d_i' = tau_i xi_i^T Gamma xi_i,

with K = -B^T P^-1, Gamma = P^-1 B B^T P^-1 and P > 0 from A P + P A^T - 2 B B^T < 0 (dacdr's
design with c = 1).  No graph constant enters anywhere, and nothing is sent: each follower uses
its own relative measurement xi_i alone.  (The paper's adaptive gain is d_i; the state is named
``d_i`` because dacdr's log calls the disturbance d.)
"""

from controllers import Param, Protocol, State, mv, quad


def adaptation(xi, Gamma, tau):
    """d_i' = tau_i xi_i^T Gamma xi_i."""
    return tau * quad(xi, Gamma)


class Li2015(Protocol):
    """Node-based fully distributed adaptive consensus on directed graphs (Li, Wen, Duan, Ren 2015)."""

    name = "li2015"

    d_i = State(initial=1.0, rate=adaptation, doc="the adaptive gain d_i, d_i(0) > 0")
    tau = Param(1.0, per_agent=True, gt=0.0, doc="the adaptation rate tau_i")

    def control(d_i, xi, K, Pinv):
        """u_i = (d_i + rho_i) K xi_i with rho_i = xi_i^T P^-1 xi_i."""
        return (d_i + quad(xi, Pinv)) * mv(K, xi)
