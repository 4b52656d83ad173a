"""Switching topology: a schedule of graphs, checked before it runs (Ren & Beard 2005), and run.

Case 2's graph split in two: mode A = {1 <- 0, 3 <- 1, 5 <- 4} and mode B = {1 <- 5, 2 <- 5,
3 <- 2, 4 <- 3}.  Neither has a spanning tree (in A followers 2, 4, 5 hear no leader; B has no
leader edge); their union is case 2's graph, which does.
"""

import copy
import json
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from dacdr.config import parse_experiment
from dacdr.errors import DesignError, GraphError
from dacdr.faults.switching import SwitchingWarning
from dacdr.runner import run_experiment, simulate
from dacdr.assembly import build_setup

ROOT = Path(__file__).resolve().parents[1]
A = [[1, 0], [3, 1], [5, 4]]
B = [[1, 5], [2, 5], [3, 2], [4, 3]]


def _alternating(case: str, every: float, duration: float, dwell: float | None) -> dict:
    doc = tomllib.loads((ROOT / "experiments" / "paper" / f"{case}.toml").read_text())
    doc["graph"].update(edges=A, followers=[1, 2, 3, 4, 5])
    if dwell is not None:
        doc["graph"]["dwell"] = dwell
    doc["graph"]["switch"] = [{"at": round(every * k, 9), "edges": B if k % 2 else A}
                              for k in range(1, int(round(duration / every)))]
    doc["experiment"]["duration"] = duration
    return doc


def test_graphs_without_spanning_trees_whose_union_has_one_converge_on_mujoco():
    """A and B alternating every control period of 10 ms (a TDMA-like schedule: each link has its
    slot), dwell 20 ms: every window holds both, so the check passes, with one warning line for the
    4000 modes without a spanning tree; on mujoco the formation converges, in 26.1 s (case 2 on its
    fixed graph: 24.7 s), and the logged xi (over the union) ends below 1e-4."""
    doc = _alternating("case2", 0.01, 40.0, 0.02)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        setup = build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant="mujoco"))
    lines = [str(w.message) for w in caught if issubclass(w.category, SwitchingWarning)]
    assert len(lines) == 1 and lines[0].startswith("4000 of the 4000 modes of the switching schedule")
    assert all(not m.spanning for m in setup.schedule.modes) and not setup.graph.unreached()
    out, info = simulate(setup)
    assert info["diverged"] is None and info["compiled_periods"] > 0.9 * 40_000
    err = np.linalg.norm(out["xi"].reshape(len(out["t"]), -1), axis=1)
    from dacdr.metrics import convergence_time
    ct = convergence_time(out["t"], err, 1e-3)
    assert ct is not None and ct < 35.0 and err[-1] < 1e-4


def test_a_schedule_that_fails_the_window_check_is_refused_before_running(tmp_path):
    """The same alternation with a dwell of one period: the window [0, 0.01) s holds mode A alone.
    At the command line: exit 2, one line naming the window, the modes and the followers, nothing
    written.  Where the mode that fails is the last, to the end of the run, the line says that no
    dwell helps."""
    doc = _alternating("case2", 0.01, 2.0, 0.01)
    with pytest.raises(GraphError, match=r"graph.dwell = 0.01: in the window \[0, 0.01\) s the union of the graphs "
                                         r"active in it \(mode 0\) leaves followers 2, 4, 5 without a path.*: "
                                         r"lengthen the dwell, add edges, or switch more often$"):
        build_setup(parse_experiment(copy.deepcopy(doc)).resolve())
    # a last mode without a spanning tree, to the end of the run: no dwell helps, and the line says so
    last = copy.deepcopy(doc)
    last["experiment"]["duration"] = 5.0
    last["graph"].pop("repeat", None)
    last["graph"]["dwell"] = 3.0
    last["graph"]["switch"] = [{"at": 2.0, "edges": [[2, 1], [3, 2], [4, 3], [5, 4]]}]
    with pytest.raises(GraphError, match=r"in the window \[2, 5\) s .* \(mode 1\) leaves followers 1, 2, 3, 4, 5 "
                                         r"without a path.*: mode 1 lasts from t = 2 s to the end of the run, so no "
                                         r"dwell helps: add edges to it or switch again before the end$"):
        build_setup(parse_experiment(last).resolve())
    path = tmp_path / "bad.toml"
    from dacdr.tomlio import dumps_toml
    path.write_text(dumps_toml(doc))
    r = subprocess.run([sys.executable, "-m", "dacdr.cli", "run", str(path), "--out", str(tmp_path / "run")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and "in the window [0, 0.01) s" in r.stderr and "followers 2, 4, 5" in r.stderr
    assert not (tmp_path / "run").exists() and not list(tmp_path.glob(".run*"))


def test_without_a_dwell_every_mode_needs_a_spanning_tree():
    doc = _alternating("case2", 0.5, 2.0, None)
    with pytest.raises(GraphError, match=r"mode 0 of the switching schedule \(from t = 0 s\) has no directed spanning "
                                         r"tree: followers 2, 4, 5 .*give \[graph\] dwell"):
        build_setup(parse_experiment(copy.deepcopy(doc)).resolve())      # the assembly builds the schedule


def test_theorem_1_bound_is_checked_for_every_mode():
    """The static protocol (rho = 32) on case 1's graph (4 c g_max / lambda_0 = 31.25), switching
    at 1 s to a directed path 0 -> 1 -> ... -> 5 (a spanning tree, bound 13.0) and at 1.5 s to case
    1's edges at half weight (bound 62.5): refused, naming mode 2; with allow_below_bound it runs."""
    doc = tomllib.loads((ROOT / "experiments" / "paper" / "case1.toml").read_text())
    doc["experiment"]["duration"] = 2.0
    edges = doc["graph"]["edges"]
    doc["graph"]["switch"] = [{"at": 1.0, "edges": [[1, 0], [2, 1], [3, 2], [4, 3], [5, 4]]},
                              {"at": 1.5, "edges": edges, "weights": [0.5] * len(edges)}]
    with pytest.raises(DesignError, match=r"protocol.rho = 32.0 is below Theorem 1's bound 4 c g_max / lambda_0 = "
                                          r"62.5033 of mode 2 of the switching schedule \(the graph from t = 1.5 s\)"):
        build_setup(parse_experiment(copy.deepcopy(doc)).resolve())
    doc["protocol"]["allow_below_bound"] = True
    build_setup(parse_experiment(copy.deepcopy(doc)).resolve())


def test_scene_draws_the_edges_active_at_each_time(tmp_path):
    """/scene (foxglove.SceneUpdate) draws the graph of the time of each message: at a switch a
    scene is written at once, and its line list holds the active mode's edges (sender, receiver
    end points at the agents' logged positions); /log says each switch."""
    doc = _alternating("case2", 0.25, 1.0, 0.5)
    doc["experiment"]["log_rate"] = 100.0
    with pytest.warns(SwitchingWarning, match=r"no spanning tree by itself .* the union over every 0\.5 s window has one"):
        out = run_experiment(parse_experiment(copy.deepcopy(doc), source=str(tmp_path / "s.toml")), tmp_path / "run",
                             plant="linear-sampled", figures=False)
    import dacdr
    run = dacdr.load_run(out)
    rows = {a: k for k, a in enumerate(run.agents)}
    from foxglove_official import read
    msgs = read(out / "run.mcap", ["/scene", "/log"])            # decoded by Foxglove's own schemas
    scenes = [(t, m) for t, tp, m in msgs if tp == "/scene"]
    logs = [(t, m) for t, tp, m in msgs if tp == "/log"]
    times = [t for t, _ in scenes]
    for t_sw in (0.25, 0.5, 0.75):
        assert any(abs(t - t_sw) < 1e-9 for t in times)                    # written at the switch
    for t, sc in scenes:
        edges = A if int(t / 0.25 + 1e-9) % 2 == 0 else B
        graph = next(e for e in sc.entities if e.id == "graph")
        line = graph.lines[0]
        pts = np.array([[p.x, p.y, p.z] for p in line.points])[list(line.indices)]   # the segments' ends
        k = int(round(t * 100))
        want = np.array([run.x[k, rows[a], :3] for i, j in edges for a in (j, i)])
        np.testing.assert_array_equal(pts, want)
    switched = [t for t, m in logs if m.message.startswith("graph switched to mode")]
    assert switched == [0.25, 0.5, 0.75]
