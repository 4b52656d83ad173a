"""Reading results back in Python: ``load_run``'s Run and ``load_campaign``.

* ``repr(run)`` is a short summary (at most 15 lines): name, plant, protocol, agents, samples and
  every series with its shape; ``dataclasses.fields`` still lists the run's fields.
* ``run.agent(ID)`` picks one agent's rows by its id: the leader's x follows the free Hill
  motion (the matrix exponential), and each follower's xi is sum_j (x_i - x_j) of the x rows
  ``run.agent`` gives for it and its in-neighbours, with ids chosen so that the leader sits in the
  middle of the ascending order (agent rows and follower rows differ).
* ``load_campaign`` gives one type per column: ``convergence_time`` float64 with NaN where a run
  did not converge, also when no run did; text as text; no object column.
"""

from __future__ import annotations

import copy
import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from dacdr.campaigns.execute import run_campaign
from dacdr.campaigns.results import load_campaign
from dacdr.cli import main
from dacdr.models import hill
from dacdr.runlog import load_run
from dacdr.tomlio import dumps_toml

pytestmark = pytest.mark.xdist_group("runs_api")   # its module fixtures made once (on one pytest-xdist worker)

ROOT = Path(__file__).resolve().parents[1]
#: case 2's ids renamed so that the leader (0 -> 3) is the third agent in ascending id
RENAME = {0: 3, 1: 5, 2: 1, 3: 4, 4: 2, 5: 6}


@pytest.fixture(scope="module")
def renamed_run(tmp_path_factory):
    """Case 2 with its agents renamed (leader 3, followers 1, 2, 4, 5, 6), 0.5 s on linear,
    through ``dacdr run``."""
    tmp = tmp_path_factory.mktemp("renamed")
    doc = tomllib.loads((ROOT / "experiments" / "paper" / "case2.toml").read_text())
    doc["graph"]["leaders"] = [RENAME[k] for k in doc["graph"]["leaders"]]
    doc["graph"]["edges"] = [[RENAME[i], RENAME[j]] for i, j in doc["graph"]["edges"]]
    f = tmp / "renamed.toml"
    f.write_text(dumps_toml(doc))
    out = tmp / "run"
    assert main(["run", "--no-figures", str(f), "--out", str(out), "--plant", "linear", "--duration", "0.5"]) == 0
    return load_run(out)


def test_the_agent_axes(renamed_run):
    run = renamed_run
    assert run.agents == [1, 2, 3, 4, 5, 6] and run.leaders == [3] and run.followers == [1, 2, 4, 5, 6]
    T = len(run.t)
    assert run.x.shape == (T, 6, 6) and run.u.shape == (T, 6, 3) and run.xi.shape == (T, 5, 6)
    assert run.alpha.shape == (T, 5) and run.d.shape == (T, 5, 2) and run.error_norm.shape == (T, 5)


def test_agent_picks_an_agents_rows_by_its_id(renamed_run):
    """The leader's row of x is the free Hill motion from its initial state (closed form) and its
    u is 0; each follower's xi is sum over its in-neighbours j of x_i - x_j (edges [receiver,
    sender], weights 1), taking every x from ``run.agent``; the rows are those at the id's place in
    run.agents / run.followers."""
    run = renamed_run
    A = hill(run.config["dynamics"]["eta0"]).A
    lead = run.agent(3)
    assert lead.leader and lead.id == 3 and lead.index == 2 and lead.follower_index is None
    free = np.stack([expm(A * t) @ lead.x[0] for t in run.t])
    np.testing.assert_allclose(lead.x, free, rtol=1e-6, atol=1e-6)
    assert np.all(lead.u == 0)
    with pytest.raises(AttributeError, match=r"agent 3 \(a leader\) has no series 'xi'; it has x, u"):
        lead.xi
    edges = run.layout["edges"]
    for i in run.followers:
        a = run.agent(i)
        assert not a.leader and a.index == run.agents.index(i) and a.follower_index == run.followers.index(i)
        xi = sum(a.x - run.agent(j).x for r, j in edges if r == i)
        np.testing.assert_allclose(a.xi, xi, rtol=1e-9, atol=1e-9)
        for name in ("xi", "theta", "d", "dhat", "alpha", "b", "error_norm", "z"):
            np.testing.assert_array_equal(getattr(a, name), getattr(run, name)[:, run.followers.index(i)])
        for name in ("x", "u"):
            np.testing.assert_array_equal(getattr(a, name), getattr(run, name)[:, run.agents.index(i)])
        assert a.alpha.shape == (len(run.t),) and np.all(a.alpha > 0)
    assert copy.deepcopy(run.agent(5)).follower_index == 3
    with pytest.raises(ValueError, match=r"agent 0 is not in this run: its agents are 1, 2, 3, 4, 5, 6"):
        run.agent(0)
    with pytest.raises(TypeError, match=r"agent_id should be an agent id \(an integer\): got '3'"):
        run.agent("3")


def test_repr_is_short_and_names_the_plant_and_series(renamed_run):
    run = renamed_run
    text = repr(run)
    lines = text.splitlines()
    assert len(lines) <= 15, text
    assert str(run) == text
    T = len(run.t)
    assert lines[0].startswith("Run 'paper-case2'")
    assert "plant      linear; protocol adaptive" in text
    assert "6: 1 leader(s) 3; 5 follower(s) 1, 2, 4, 5, 6" in text
    assert f"samples    {T} (t = 0 .. 0.5 s, 100 Hz)" in text
    for name, shape in [("t", (T,)), ("x", (T, 6, 6)), ("u", (T, 6, 3)), ("xi", (T, 5, 6)), ("theta", (T, 5, 6)),
                        ("d", (T, 5, 2)), ("dhat", (T, 5, 2)), ("alpha", (T, 5)), ("b", (T, 5)),
                        ("error_norm", (T, 5)), ("z", (T, 5, 2))]:
        assert f" {name} {shape}" in text, name
    assert "[[" not in text                                     # no array printed
    names = [f.name for f in dataclasses.fields(run)]
    assert names[:9] == ["t", "x", "u", "xi", "theta", "d", "dhat", "alpha", "b"] and "config" in names


def test_dir_lists_every_series_a_run_and_an_agent_read_by_name(renamed_run):
    """dir() (what a shell completes) lists the series read as attributes but not fields: the
    run's error_norm and z, and an agent's every series; each name it lists reads.  The run's
    name and plant read as attributes too, and a misspelt name says what the run has."""
    run = renamed_run
    assert {"error_norm", "z", "x", "alpha", "agent", "states"} <= set(dir(run)), dir(run)
    assert set(run.extra) <= set(dir(run))
    for name in run.extra:
        assert getattr(run, name) is run.extra[name]
    agent = run.agent(1)
    assert set(agent.series) <= set(dir(agent)) and {"x", "xi", "z", "error_norm"} <= set(dir(agent))
    for name in agent.series:
        assert getattr(agent, name) is agent.series[name]
    # what the first printed lines name, read by name; a name that is none says what there is
    assert run.name == "paper-case2" and run.plant == "linear" and {"name", "plant"} <= set(dir(run))
    with pytest.raises(AttributeError, match=r"a run has no 'nmae': its series are t, x, u, xi, .*error_norm.*; "
                                             r"run.name and run.plant say what ran"):
        run.nmae


def test_repr_says_which_series_the_protocol_has_not(tmp_path, capsys):
    """The static protocol has no alpha or b: read back as NaN, and the repr says so."""
    out = tmp_path / "run"
    assert main(["run", "--no-figures", "paper/case1", "--out", str(out), "--plant", "linear",
                 "--duration", "0.1"]) == 0
    capsys.readouterr()
    run = load_run(out)
    text = repr(run)
    assert "protocol static" in text and " alpha (11, 5) NaN" in text and " b (11, 5) NaN" in text
    assert " theta (11, 5, 6)  " in text and np.all(np.isnan(run.agent(1).alpha))


def _campaign(path: Path, tolerances) -> Path:
    path.write_text('[sweep]\nexperiment = "paper/case2"\nseeds = 1\n[sweep.set]\n"experiment.duration" = 0.3\n'
                    f'"experiment.plant" = "linear"\n[sweep.grid]\n"experiment.tolerance" = {tolerances}\n')
    return path


def test_load_campaign_columns_are_numbers_or_text(tmp_path):
    """A run that converges at once (tolerance 1e6) beside one that never does (1e-9):
    convergence_time is float64, NaN for the second; a campaign where no run converges (its
    column without any value) is float64 too; text columns are text; no column is object."""
    import pandas as pd
    mixed, _ = run_campaign(_campaign(tmp_path / "mixed.toml", "[1e-9, 1e6]"), tmp_path / "mixed", workers=0,
                            progress=False)
    none, _ = run_campaign(_campaign(tmp_path / "none.toml", "[1e-9, 1e-8]"), tmp_path / "none", workers=0,
                           progress=False)
    for root, converged in ((mixed, [False, True]), (none, [False, False])):
        frame = load_campaign(root)
        assert list(frame["status"]) == ["ok", "ok"] and list(frame["converged"]) == converged
        assert frame["convergence_time"].dtype == np.float64
        assert list(frame["convergence_time"].isna()) == [not c for c in converged]
        assert [c for c in frame.columns if frame[c].dtype == object] == []
        for col in ("run_id", "status", "error", "protocol", "worker"):
            assert pd.api.types.is_string_dtype(frame[col]), (col, frame[col].dtype)
        assert frame["error"].isna().all()
        for col in ("final_error", "peak_control", "final_alpha_max", "experiment.tolerance"):
            assert frame[col].dtype == np.float64, col
        assert frame["seed"].dtype == np.int64 and frame["converged"].dtype == bool
    assert load_campaign(mixed)["convergence_time"].iloc[1] == 0.0
