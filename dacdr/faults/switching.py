"""Switching topology: a piecewise-constant schedule of graphs, and its check before a run.

``[graph]`` is the graph from t = 0 (mode 0); each ``[[graph.switch]]`` makes a new mode from
its ``at``.  The graph of a mode is both the sensing graph (whose relative states form xi_i)
and the communication graph (whose links carry theta_j).  In a sampled run a mode takes effect
from the first control period that starts at or after its ``at`` (a switch time that is not a
whole number of periods is rounded up to one).

Consensus under switching (Ren & Beard, IEEE TAC 50(5), 2005): it suffices that over every
window of bounded length the union of the graphs active in it has a directed spanning tree,
even when no single graph has one.  With ``[graph] dwell = T`` :func:`check_schedule` checks
every window of length T in the run: as a window slides over a mode its union only grows, so
the windows that start at each mode's start are the ones to check.  Without a dwell every mode
must have a spanning tree of its own.

The union graph (every edge of every mode, each with its largest weight) is the run's graph for
what needs one graph: the gain design's Lemma 2 constants, the logged consensus error xi (the
true relative states over the union, which vanish exactly when the formation has converged),
and the agents of the layers.  This module is theory-side: no MuJoCo.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from dacdr.errors import GraphError
from dacdr.faults.spec import period_at
from dacdr.graphs import Digraph, followers_are, named

__all__ = ["Mode", "Schedule", "build_schedule", "schedule_warnings", "SwitchingWarning"]


class SwitchingWarning(UserWarning):
    """A mode of a switching schedule has no spanning tree by itself (the schedule may still
    converge: the union over each dwell window has one)."""


@dataclass(frozen=True)
class Mode:
    """One graph of the schedule, active from ``start`` (s) until the next mode's."""

    index: int
    start: float
    graph: Digraph
    unreached: tuple          # followers no leader reaches in this graph alone (empty: a spanning tree)

    @property
    def spanning(self) -> bool:
        return not self.unreached

    def start_period(self, control_dt: float) -> int:
        """The first control period of this mode (its start rounded up to a period)."""
        return period_at(self.start, control_dt)


@dataclass(frozen=True)
class Schedule:
    """The modes in time order (mode 0 from t = 0), their union and the dwell window."""

    modes: tuple
    union: Digraph
    dwell: float | None

    @property
    def switching(self) -> bool:
        return len(self.modes) > 1

    def start_periods(self, control_dt: float) -> np.ndarray:
        """(modes,) int64: the first control period of each mode."""
        return np.array([m.start_period(control_dt) for m in self.modes], np.int64)

    @cached_property
    def _weights(self):
        edges = list(self.union.edges)
        col = {e: c for c, e in enumerate(edges)}
        W = np.zeros((len(self.modes), len(edges)))
        for mode in self.modes:
            for e, w in zip(mode.graph.edges, mode.graph.weights):
                W[mode.index, col[e]] = w
        W.setflags(write=False)
        return edges, W

    def link_weights(self) -> tuple[list, np.ndarray]:
        """The union's edges and the weight of each in each mode (0 where inactive), (modes, edges)."""
        return self._weights

    @cached_property
    def in_degrees(self) -> tuple[np.ndarray, np.ndarray]:
        """(modes, N) each: every follower's in-degree sum_j a_ij + a_i0 and its leaders' part
        a_i0 in each mode (the graph's own in-degree where there is one mode)."""
        g = self.union
        if not self.switching:
            return g.in_degree[None].copy(), (0.0 - np.asarray(g.L2.sum(axis=1)).ravel())[None]
        edges, W = self._weights
        row = {a: r for r, a in enumerate(g.followers)}
        recv = np.array([row[i] for i, _ in edges], np.int64)
        lead = np.array([j in set(g.leaders) for _, j in edges])
        deg = np.zeros((len(self.modes), g.n_followers))
        dlead = np.zeros_like(deg)
        for c in range(len(edges)):                   # in edge order, every mode at once
            deg[:, recv[c]] += W[:, c]
            if lead[c]:
                dlead[:, recv[c]] += W[:, c]
        return deg, dlead


def _fmt(ids) -> str:
    return ", ".join(str(int(i)) for i in ids)


def _unreached(leaders, followers, edges) -> list:
    """Followers no leader reaches along the edges (receiver, sender), in follower order."""
    out: dict = {}
    for i, j in edges:
        out.setdefault(j, []).append(i)
    seen = set(leaders)
    stack = list(leaders)
    while stack:
        for r in out.get(stack.pop(), ()):
            if r not in seen:
                seen.add(r)
                stack.append(r)
    return [f for f in followers if f not in seen]


def build_schedule(leaders, followers, edges, weights, switches, dwell, duration: float) -> Schedule:
    """The schedule of an experiment's ``[graph]`` (mode 0) and ``[[graph.switch]]`` entries
    (:class:`dacdr.faults.spec.Switch`), checked: without switches the graph must have a
    spanning tree (Assumption 1/4) and is returned as the only mode; with switches each window
    of ``dwell`` s must (or, without a dwell, each mode must).  :func:`schedule_warnings` says
    which modes have no spanning tree of their own."""
    if not switches:
        g = Digraph.from_edges(leaders, edges, weights=weights, followers=followers)
        return Schedule((Mode(0, 0.0, g, ()),), g, None)
    base = Digraph.from_edges(leaders, edges, weights=weights, followers=followers, spanning_tree=False)
    follow = base.followers
    graphs = {}                                   # a schedule often alternates a few graphs: each is made once

    def graph(edges, weights):
        key = (tuple(edges), None if weights is None else tuple(weights))
        if key not in graphs:
            g = Digraph.from_edges(leaders, edges, weights=weights, followers=follow, spanning_tree=False)
            graphs[key] = (g, tuple(_unreached(g.leaders, g.followers, g.edges)))
        return graphs[key]

    graphs[(tuple(base.edges), None if weights is None else tuple(weights))] = (
        base, tuple(_unreached(base.leaders, base.followers, base.edges)))
    modes = [Mode(0, 0.0, base, graphs[(tuple(base.edges), None if weights is None else tuple(weights))][1])]
    for k, sw in enumerate(switches, start=1):
        try:
            g, lost = graph(sw.edges, sw.weights)
        except GraphError as exc:
            raise GraphError(f"graph.switch[{k - 1}] (mode {k}, from t = {sw.at:g} s): {exc}") from None
        modes.append(Mode(k, float(sw.at), g, lost))
    best = {}
    for mode in modes:
        for e, w in zip(mode.graph.edges, mode.graph.weights):
            best[e] = max(best.get(e, 0.0), w)
    union_edges = sorted(best)
    union = Digraph.from_edges(leaders, union_edges, weights=[best[e] for e in union_edges], followers=follow,
                               spanning_tree=False)
    sched = Schedule(tuple(modes), union, dwell)
    alone = [m for m in modes if not m.spanning]
    if dwell is None:
        if alone:
            m = alone[0]
            raise GraphError(f"mode {m.index} of the switching schedule (from t = {m.start:g} s) has no directed spanning "
                             f"tree: {followers_are(m.unreached)} not reachable from a leader; give [graph] dwell = T "
                             "so that the union of the graphs over every window of T s has one (Ren & Beard 2005)")
    else:
        _check_windows(sched, duration)
    if union.unreached():                                  # a dwell longer than the run
        raise GraphError(f"{followers_are(union.unreached())} not reachable from a leader in any graph of the "
                         "switching schedule (not even in the union of all of them)")
    return sched


def schedule_warnings(sched: Schedule) -> list[str]:
    """One line for the modes that have no spanning tree by themselves (they may still converge:
    the union over each dwell window has one); empty where every mode has one."""
    alone = [m for m in sched.modes if not m.spanning]
    if not alone:
        return []
    m = alone[0]
    which = (f"mode {m.index} of the switching schedule (from t = {m.start:g} s) has" if len(alone) == 1 else
             f"{len(alone)} of the {len(sched.modes)} modes of the switching schedule (modes "
             f"{_fmt(a.index for a in alone[:8])}{', ...' if len(alone) > 8 else ''}) have")
    return [f"{which} no spanning tree by itself (in mode {m.index} {followers_are(m.unreached)} not reachable "
            f"from a leader); the union over every {sched.dwell:g} s window has one"]


def _check_windows(sched: Schedule, duration: float) -> None:
    """Every window [t, t + dwell) in [0, duration] must give each follower a path from a leader
    in the union of the graphs active in it: checked at each mode's start (a window starting later
    in a mode holds that mode and at least as many others)."""
    T = sched.dwell
    modes = sched.modes
    starts = [m.start for m in modes]
    edges, W = sched.link_weights()
    g = sched.union
    last_start = max(duration - T, 0.0)
    seen: dict = {}                               # the windows' unions repeat where the graphs do
    for k, m in enumerate(modes):
        if m.start > last_start + 1e-12:
            break
        t0 = m.start if duration > T else 0.0
        t1 = min(t0 + T, duration)
        j = bisect.bisect_left(starts, t1 - 1e-12)            # modes k .. j - 1 are active in [t0, t1)
        active = range(k, max(j, k + 1))
        on = np.any(W[k:max(j, k + 1)] > 0.0, axis=0)
        key = on.tobytes()
        if key not in seen:
            seen[key] = _unreached(g.leaders, g.followers, [e for e, a in zip(edges, on) if a])
        lost = seen[key]
        if lost:
            which = f"mode {active[0]}" if len(active) == 1 else f"modes {_fmt(active)}"
            if len(active) == 1 and k == len(modes) - 1:     # the last mode alone, to the end: no window helps
                advice = (f"mode {k} lasts from t = {m.start:g} s to the end of the run, so no dwell helps: add edges "
                          "to it or switch again before the end")
            else:
                advice = "lengthen the dwell, add edges, or switch more often"
            raise GraphError(
                f"graph.dwell = {T:g}: in the window [{t0:g}, {t1:g}) s the union of the graphs active in it "
                f"({which}) leaves {named('follower', lost)} without a path from a leader; every "
                f"window of the dwell must have a directed spanning tree in its union (Ren & Beard 2005): {advice}")
