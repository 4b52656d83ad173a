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

import warnings
from dataclasses import dataclass

import numpy as np

from dacdr.errors import GraphError
from dacdr.graphs import Digraph

__all__ = ["Mode", "Schedule", "build_schedule", "SwitchingWarning"]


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
        return int(np.ceil(self.start / control_dt - 1e-9))


@dataclass(frozen=True)
class Schedule:
    """The modes in time order (mode 0 from t = 0), their union and the dwell window."""

    modes: tuple
    union: Digraph
    dwell: float | None

    @property
    def switching(self) -> bool:
        return len(self.modes) > 1

    def mode_at(self, t: float) -> Mode:
        m = self.modes[0]
        for mode in self.modes[1:]:
            if mode.start <= t + 1e-12:
                m = mode
        return m

    def start_periods(self, control_dt: float) -> np.ndarray:
        """(modes,) int64: the first control period of each mode."""
        return np.array([m.start_period(control_dt) for m in self.modes], np.int64)

    def link_weights(self) -> tuple[list, np.ndarray]:
        """The union's edges and the weight of each in each mode (0 where inactive), (modes, edges)."""
        edges = list(self.union.edges)
        col = {e: c for c, e in enumerate(edges)}
        W = np.zeros((len(self.modes), len(edges)))
        for mode in self.modes:
            for e, w in zip(mode.graph.edges, mode.graph.weights):
                W[mode.index, col[e]] = w
        return edges, W


def _fmt(ids) -> str:
    return ", ".join(str(int(i)) for i in ids)


def build_schedule(leaders, followers, edges, weights, switches, dwell, duration: float, *,
                   warn: bool = True) -> Schedule:
    """The schedule of an experiment's ``[graph]`` (mode 0) and ``[[graph.switch]]`` entries
    (:class:`dacdr.faults.spec.Switch`), checked: without switches the graph must have a
    spanning tree (Assumption 1/4) and is returned as the only mode; with switches each window
    of ``dwell`` s must (or, without a dwell, each mode must).  A mode without a spanning tree
    of its own is a :class:`SwitchingWarning` (where ``warn``)."""
    if not switches:
        g = Digraph.from_edges(leaders, edges, weights=weights, followers=followers)
        return Schedule((Mode(0, 0.0, g, ()),), g, None)
    base = Digraph.from_edges(leaders, edges, weights=weights, followers=followers, spanning_tree=False)
    follow = base.followers
    modes = [Mode(0, 0.0, base, tuple(base.unreached()))]
    for k, sw in enumerate(switches, start=1):
        try:
            g = Digraph.from_edges(leaders, sw.edges, weights=sw.weights, followers=follow, spanning_tree=False)
        except GraphError as exc:
            raise GraphError(f"graph.switch[{k - 1}] (mode {k}, from t = {sw.at:g} s): {exc}") from None
        modes.append(Mode(k, float(sw.at), g, tuple(g.unreached())))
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
                             f"tree: followers {_fmt(m.unreached)} are not reachable from a leader; give [graph] dwell = T "
                             "so that the union of the graphs over every window of T s has one (Ren & Beard 2005)")
    else:
        _check_windows(sched, duration)
    for m in alone if warn else ():
        warnings.warn(f"mode {m.index} of the switching schedule (from t = {m.start:g} s) has no spanning tree by itself "
                      f"(followers {_fmt(m.unreached)} are not reachable from a leader in it); the union over every "
                      f"{dwell:g} s window has one", SwitchingWarning, stacklevel=2)
    if union.unreached():                                  # a dwell longer than the run
        raise GraphError(f"followers {_fmt(union.unreached())} are not reachable from a leader in any graph of the "
                         "switching schedule (not even in the union of all of them)")
    return sched


def _check_windows(sched: Schedule, duration: float) -> None:
    """Every window [t, t + dwell) in [0, duration] must give each follower a path from a leader
    in the union of the graphs active in it: checked at each mode's start (a window starting later
    in a mode holds that mode and at least as many others)."""
    T = sched.dwell
    modes = sched.modes
    starts = [m.start for m in modes]
    last_start = max(duration - T, 0.0)
    for k, m in enumerate(modes):
        if m.start > last_start + 1e-12:
            break
        t0 = m.start if duration > T else 0.0
        t1 = min(t0 + T, duration)
        active = [j for j in range(len(modes)) if starts[j] < t1 - 1e-12 and (j + 1 == len(modes) or starts[j + 1] > t0 + 1e-12)]
        edges = sorted({e for j in active for e in modes[j].graph.edges})
        g = Digraph.from_edges(sched.union.leaders, edges, followers=sched.union.followers, spanning_tree=False)
        lost = g.unreached()
        if lost:
            raise GraphError(
                f"graph.dwell = {T:g}: in the window [{t0:g}, {t1:g}) s the union of the graphs active in it "
                f"(modes {_fmt(active)}) leaves followers {_fmt(lost)} without a path from a leader; every window of "
                f"the dwell must have a directed spanning tree in its union (Ren & Beard 2005): shorten the dwell, "
                "add edges, or switch more often")
