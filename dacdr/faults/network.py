"""The communication layer: every message goes through its directed link, ideal or not.

Agent i hears j along the link (i, j) while a_ij > 0 in the graph of the period.  Leaders
send theta = 0 and u_nom = 0 (Theorem 3), which every follower knows, so only follower-to-
follower links carry messages: theta_j, or for the [30] baseline with the observer the nominal
input u_nom_j (its only message).  A follower uses what its links delivered,

.. math::

    e_i = \\Big(a_{i0} + \\sum_{j \\in U_i} a_{ij}\\Big)\\theta_i - \\sum_{j \\in U_i} a_{ij} \\hat\\theta_j

(and the same for w_i with u_nom), where U_i are the links whose term is used in the period
and hat theta_j the message in use on each: the controllers get the weighted sum and the
weight it carries (their "degree" of the period).  With every link delivering at once this is
the ideal ``sum_j a_ij (theta_i - theta_j) + a_i0 theta_i``, bit for bit.

Each link's channel (``[network]``, overridden per link by ``[[network.link]]``):

* a message sent at the start of period k, with delay ``delay`` plus the jitter drawn for it
  (``{ uniform = [lo, hi] }`` s), is usable from the first period that starts at or after its
  send time plus that delay: a delay that is not a whole number of periods is rounded up to
  one (a delay of 0 reaches the receiver in the period it was sent, as the ideal network);
* it is lost with probability ``loss`` (Bernoulli), or by a Gilbert-Elliott channel (``p`` =
  P(good -> bad), ``r`` = P(bad -> good) per message, loss probability ``loss_bad`` and
  ``loss_good`` in each state; the first message's state is drawn from the stationary
  distribution), or by an outage ``down = [[t0, t1], ...]`` (messages sent in [t0, t1));
* messages are used in order: one that arrives after a newer one (or with it) is discarded;
* ``on_loss = "hold"`` (default): the receiver keeps using the last message it received, of
  whatever age; ``"zero"``: a link's term is used only in a period in which a message arrived
  on it, else it is dropped, as if that neighbour were not there: the edge is left out of the
  follower's xi too (:mod:`dacdr.faults.sensing`), so that each edge term
  ``a_ij ((theta_i - theta_j) - (x_i - x_j))`` is whole or absent.  Before a link's first
  message arrives its term is dropped so in either mode;
* a follower that fails (``[[faults.agent]]``, silent or dead) sends nothing from then;
* a follower whose protocol decides when it sends (``send_when``) sends nothing in a period it
  does not (``fired``): its out-neighbours keep the last message they received, as on a loss,
  and the link counts only what was sent.

Every draw comes from the link's own stream (:mod:`dacdr.faults.streams`: "network.loss" for
the channel, "network.jitter" for the extra delay).  Each link counts what it sent, delivered,
lost and discarded, its longest burst of consecutive lost messages and the age of the message
in use (:meth:`Network.link_stats`).  Both sampled plants run this module's compiled
:func:`exchange`, from Python and inside the compiled loop of whole periods alike.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from controllers.abi import Typed
from dacdr.csr import SET, csr_arrays, csr_product
from dacdr.faults import streams
from dacdr.faults.sensing import _mode
from dacdr.faults.spec import agent_fault_periods, period_at

_period_at = njit(cache=True, nogil=True, inline="always")(period_at)     # the same rule, compiled

__all__ = ["Network", "NetworkArrays", "route", "deliver", "NONE", "BERNOULLI", "GILBERT_ELLIOTT"]

#: the communication layer's arrays, as :func:`route` and :func:`deliver` take them: whether
#: messages go through their links (``general``; else the ideal CSR product ``A``), the modes'
#: first periods, each mode's degrees (sum_j a_ij + a_i0, and a_i0: (modes, N)), the links (CSR
#: rows ``indptr``, senders, their sensing edges, weights per mode (modes, links)), each link's
#: base delay (periods), jitter (delay, lo, hi: s), loss model (``kind``, its (p, r, loss_bad,
#: loss_good)), hold-on-loss, stream keys, outages (CSR rows of [k0, k1)), each follower's first
#: silent period, the period h (s); then the states: Gilbert-Elliott's, the channel slots
#: (arrival and send period), the message held (its send period and value), fresh and used this
#: period, the payload history, the link statistics, the last period routed, who sends
NetworkArrays = namedtuple("NetworkArrays", (
    "general", "mode_start", "A", "deg_mode", "deg_lead", "indptr", "l_send", "l_edge", "W", "base_delay", "jitter",
    "kind", "loss", "hold", "keys_loss", "keys_jitter", "out_ptr", "out_k0", "out_k1", "quiet_from", "h",
    "ge_state", "slot_arrival", "slot_sent", "held_sent", "held_val", "fresh", "use", "hist", "stats", "last",
    "fired"))

NONE, BERNOULLI, GILBERT_ELLIOTT = 0, 1, 2
#: link statistics columns (int64): sent, delivered, lost, discarded, current loss burst,
#: longest loss burst, periods with a message in use, sum and max of its age (periods)
_SENT, _DELIVERED, _LOST, _DISCARDED = 0, 1, 2, 3
_BURST, _BURST_MAX, _IN_USE, _AGE_SUM, _AGE_MAX = 4, 5, 6, 7, 8


@njit(cache=True, error_model="numpy", nogil=True)
def route(k, NET, DROP):
    """Period k's channels: every active link's message of period k enters its channel (lost,
    or due in some period), the messages due in period k are taken in order, and each link's
    term is decided: used (a usable message) or left out, in which case its edge is marked in
    DROP (the sensing layer's edges) so that the follower's xi leaves it out too.  Called once
    per period, in order, before :func:`deliver` (the messages' contents are not needed yet).  Returns 0."""
    if not NET.general:
        return np.int64(0)
    l_send, W, stats, kind, prm = NET.l_send, NET.W, NET.stats, NET.kind, NET.loss
    slot_arr, slot_send, held_send, fresh, use = NET.slot_arrival, NET.slot_sent, NET.held_sent, NET.fresh, NET.use
    NET.last[0] = k
    m = _mode(k, NET.mode_start)
    S = slot_arr.shape[1]
    w = np.empty(8, np.uint64)
    s = k % S
    for l in range(l_send.shape[0]):
        active = W[m, l] != 0.0
        st = stats[l]
        if active and k < NET.quiet_from[l_send[l]] and NET.fired[l_send[l]]:
            st[_SENT] += 1
            down = False
            for q in range(NET.out_ptr[l], NET.out_ptr[l + 1]):
                if NET.out_k0[q] <= k < NET.out_k1[q]:
                    down = True
            lost = down
            kd = kind[l]
            if kd != NONE:                                # the channel's draw (and Gilbert-Elliott state)
                k0, k1 = NET.keys_loss[l, 0], NET.keys_loss[l, 1]
                used = streams.start(w, k, k0, k1)
                u, used = streams.uniform(w, used, k, k0, k1)
                p = prm[l, 0]
                if kd == BERNOULLI:
                    lost = lost or u < p
                else:
                    r = prm[l, 1]
                    state = NET.ge_state[l]
                    if state < 0:                         # the first message: the stationary law
                        bad = u < p / (p + r)
                    elif state == 0:
                        bad = u < p
                    else:
                        bad = not (u < r)
                    NET.ge_state[l] = 1 if bad else 0
                    u2, used = streams.uniform(w, used, k, k0, k1)
                    lost = lost or u2 < (prm[l, 2] if bad else prm[l, 3])
            if lost:
                st[_LOST] += 1
                st[_BURST] += 1
                if st[_BURST] > st[_BURST_MAX]:
                    st[_BURST_MAX] = st[_BURST]
            else:
                st[_BURST] = 0
                d = NET.base_delay[l]
                jit = NET.jitter
                if jit[l, 2] > 0.0:
                    k0, k1 = NET.keys_jitter[l, 0], NET.keys_jitter[l, 1]
                    used = streams.start(w, k, k0, k1)
                    u, used = streams.uniform(w, used, k, k0, k1)
                    d = np.int64(_period_at(jit[l, 0] + jit[l, 1] + (jit[l, 2] - jit[l, 1]) * u, NET.h))
                a = k + d
                if slot_arr[l, a % S] == a:               # an older message arriving with it: never used
                    st[_DISCARDED] += 1
                slot_arr[l, a % S] = a
                slot_send[l, a % S] = k
        # what arrives in period k, in order
        got = False
        if slot_arr[l, s] == k:
            slot_arr[l, s] = -1
            if slot_send[l, s] > held_send[l]:
                held_send[l] = slot_send[l, s]
                st[_DELIVERED] += 1
                got = True
            else:
                st[_DISCARDED] += 1
        fresh[l] = got
        usable = active and held_send[l] >= 0 and (NET.hold[l] or got)
        use[l] = usable
        DROP[NET.l_edge[l]] = active and not usable
    return np.int64(0)


@njit(cache=True, error_model="numpy", nogil=True)
def deliver(k, PAY, NET, INB, DEG):
    """Period k's messages: every follower's payload PAY (N, P) (theta_j, or u_nom_j) goes out,
    and what each follower uses (as :func:`route` decided) is summed with its weights into INB
    (N, P), the weight of its e_i into DEG (N,).  NET: the layer's arrays (:attr:`Network.compiled`).
    Returns 0."""
    N, P = PAY.shape
    if not NET.general:
        csr_product(NET.A.indptr, NET.A.indices, NET.A.data, PAY, INB, SET)
        for i in range(N):
            DEG[i] = NET.deg_mode[0, i]
        return np.int64(0)
    m = _mode(k, NET.mode_start)
    hist, indptr, W, held_val, held_send, stats = NET.hist, NET.indptr, NET.W, NET.held_val, NET.held_sent, NET.stats
    H = hist.shape[0]
    for j in range(N):
        for c in range(P):
            hist[k % H, j, c] = PAY[j, c]
    for i in range(N):
        acc_w = NET.deg_lead[m, i]
        whole = True
        for c in range(P):
            INB[i, c] = 0.0
        for l in range(indptr[i], indptr[i + 1]):
            if NET.fresh[l]:
                src = held_send[l] % H
                for c in range(P):
                    held_val[l, c] = hist[src, NET.l_send[l], c]
            if W[m, l] == 0.0:
                continue
            if not NET.use[l]:
                whole = False
                continue
            a_l = W[m, l]
            for c in range(P):
                INB[i, c] += a_l * held_val[l, c]
            acc_w += a_l
            age = k - held_send[l]
            stats[l, _IN_USE] += 1
            stats[l, _AGE_SUM] += age
            if age > stats[l, _AGE_MAX]:
                stats[l, _AGE_MAX] = age
        DEG[i] = NET.deg_mode[m, i] if whole else acc_w
    return np.int64(0)


class Network:
    """The communication layer of a run: ``exchange(k, payload) -> (inbox, deg)`` the messages of
    period k, ``inbox(sent)`` the ideal weighted sums over the run's graph.

    Parameters
    ----------
    schedule : dacdr.faults.switching.Schedule or dacdr.graphs.Digraph
    control_dt : float
        The control period (s).
    spec : dacdr.faults.spec.NetworkSpec, optional
        ``[network]``; None: every message delivered at once.
    agent_faults : sequence of dacdr.faults.spec.AgentFault
        Followers that fall silent (or die) send nothing from their ``at``.
    seed : int
        The run seed (the links' streams).
    payload : int
        Entries of a message (n for theta, m for u_nom).
    general : bool
        Take every message through its link even where nothing else asks for it (a protocol that
        decides when it sends: its links count what was sent).
    """

    def __init__(self, schedule, control_dt: float = 1.0, spec=None, agent_faults=(), *, seed: int = 0,
                 payload: int = 6, general: bool = False):
        from dacdr.faults.switching import Mode, Schedule
        if not isinstance(schedule, Schedule):
            schedule = Schedule((Mode(0, 0.0, schedule, ()),), schedule, None)
        self.schedule = schedule
        g = schedule.union
        L1 = g.L1.tocsr()
        self.in_degree = g.in_degree
        import scipy.sparse as sp
        self.A_FF = (sp.diags(L1.diagonal()) - L1).tocsr()   # a_ij between followers
        self.A_csr = csr_arrays(self.A_FF)                    # (indptr, indices, data)
        indptr, l_send, _ = self.A_csr
        N, L = g.n_followers, len(l_send)
        fol = g.followers
        self.links = [(fol[i], fol[l_send[l]]) for i in range(N) for l in range(indptr[i], indptr[i + 1])]
        union_edges, Wu = schedule.link_weights()
        col = {e: c for c, e in enumerate(union_edges)}
        W = np.ascontiguousarray(Wu[:, [col[e] for e in self.links]]) if L else np.zeros((len(schedule.modes), 0))
        deg_mode, dlead = schedule.in_degrees             # sum_j a_ij + a_i0 and a_i0, (modes, N)
        quiet = agent_fault_periods(agent_faults, fol, control_dt)
        base_d = np.zeros(L, np.int64)
        jit = np.zeros((L, 3))                                # delay, lo, hi (s)
        kind = np.zeros(L, np.int64)
        prm = np.zeros((L, 4))
        hold = np.ones(L, np.bool_)
        out_ptr, out_k0, out_k1 = [0], [], []
        dmax = 0
        for l, e in enumerate(self.links):
            ls = spec.link(e) if spec is not None else None
            if ls is None:
                out_ptr.append(len(out_k0))
                continue
            base_d[l] = period_at(ls.delay, control_dt)
            if ls.jitter is not None and ls.jitter[1] > 0.0:
                jit[l] = (ls.delay, ls.jitter[0], ls.jitter[1])
            dmax = max(dmax, period_at(ls.delay + (ls.jitter[1] if ls.jitter else 0.0), control_dt))
            if ls.loss is not None and not ls.loss.zero:
                lo = ls.loss
                kind[l] = BERNOULLI if lo.kind == "bernoulli" else GILBERT_ELLIOTT
                prm[l] = (lo.p, lo.r, lo.loss_bad, lo.loss_good)
            hold[l] = ls.on_loss == "hold"
            for t0, t1 in ls.down:
                out_k0.append(period_at(t0, control_dt))
                out_k1.append(period_at(t1, control_dt))
            out_ptr.append(len(out_k0))
        self.general = general or spec is not None or schedule.switching or len(agent_faults) > 0
        #: which followers send this period (all, unless their protocol says otherwise)
        self.fired = np.ones(N, np.bool_)
        self.h = control_dt
        self.delay_periods_max = dmax
        S = dmax + 1
        l_edge = np.array([col[e] for e in self.links], np.int64)
        #: per link (int64): sent, delivered, lost, discarded, current and longest loss burst, periods
        #: with a message in use, sum and max of its age (periods)
        self.stats = np.zeros((L, 9), np.int64)
        self.compiled = NetworkArrays(
            general=self.general, mode_start=schedule.start_periods(control_dt), A=self.A_csr, deg_mode=deg_mode,
            deg_lead=dlead, indptr=np.ascontiguousarray(indptr), l_send=np.ascontiguousarray(l_send), l_edge=l_edge,
            W=W, base_delay=base_d, jitter=jit, kind=kind, loss=prm, hold=hold,
            keys_loss=streams.keys(seed, "network.loss", self.links),
            keys_jitter=streams.keys(seed, "network.jitter", self.links), out_ptr=np.array(out_ptr, np.int64),
            out_k0=np.array(out_k0, np.int64), out_k1=np.array(out_k1, np.int64), quiet_from=quiet,
            h=float(control_dt), ge_state=np.full(L, -1, np.int64), slot_arrival=np.full((L, S), -1, np.int64),
            slot_sent=np.zeros((L, S), np.int64), held_sent=np.full(L, -1, np.int64), held_val=np.zeros((L, payload)),
            fresh=np.zeros(L, np.bool_), use=np.zeros(L, np.bool_), hist=np.zeros((S, N, payload)), stats=self.stats,
            last=np.full(1, -1, np.int64), fired=self.fired)
        self.N, self.P = N, payload
        #: the sensing layer's edges left out this period (written by :meth:`route`)
        self.drop = np.zeros(len(union_edges), np.bool_)
        self._route, self._deliver = Typed(route), Typed(deliver)      # the arrays keep their types
        self._product = Typed(csr_product)          # the ideal inbox's, at every period: typed once

    def route(self, k: int) -> np.ndarray:
        """Period k's channels (:func:`route`); returns the edges left out this period (edges,) bool."""
        if self.general:
            self._route(int(k), self.compiled, self.drop)
        return self.drop

    def deliver(self, k: int, payload) -> tuple[np.ndarray, np.ndarray]:
        """Period k's inbox (N, P) and degree (N,) from every follower's payload (N, P), after
        :meth:`route` of the same period."""
        if not self.general:                  # every message at once: what deliver() does then, not compiled with it
            return self.inbox(payload), self.in_degree.copy()
        inb, deg = np.empty((self.N, self.P)), np.empty(self.N)
        payload = np.ascontiguousarray(payload, float)
        self._deliver(int(k), payload, self.compiled, inb, deg)
        return inb, deg

    def exchange(self, k: int, payload) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`route` and :meth:`deliver` of period k at once (where no measurement is formed
        between them)."""
        self.route(k)
        return self.deliver(k, payload)

    def inbox(self, sent: np.ndarray) -> np.ndarray:
        """(N, d) ideal weighted sums sum_j a_ij msg_j of what each follower's in-neighbours sent."""
        sent = np.ascontiguousarray(sent, float)
        if sent.ndim != 2:
            return self.A_FF @ sent
        out = np.empty((self.A_FF.shape[0], sent.shape[1]))
        self._product(*self.A_csr, sent, out, False)
        return out

    def link_stats(self) -> list[dict]:
        """Per link: edge [receiver, sender], sent, delivered, lost, discarded, longest loss burst,
        mean and max age (s) of the message in use (over the periods one was)."""
        st = self.stats
        out = []
        for l, (i, j) in enumerate(self.links):
            n_use = int(st[l, _IN_USE])
            out.append({"edge": [int(i), int(j)], "sent": int(st[l, _SENT]), "delivered": int(st[l, _DELIVERED]),
                        "lost": int(st[l, _LOST]), "discarded": int(st[l, _DISCARDED]),
                        "longest_loss_burst": int(st[l, _BURST_MAX]),
                        "mean_age_s": float(st[l, _AGE_SUM]) / n_use * self.h if n_use else None,
                        "max_age_s": float(st[l, _AGE_MAX]) * self.h if n_use else None})
        return out
