"""Campaigns on Dask distributed: deterministic, at least once, losing nothing (dacdr.campaigns)."""

import json
import re
import os
import signal
import subprocess
import sys
import threading
import time
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dacdr.campaigns.execute import run_campaign
from dacdr.campaigns.results import load_campaign
from tables import same_table
from dacdr.campaigns.spec import SamplerWarning, load_campaign_file
from dacdr.cli import main
from dacdr.errors import ConfigError

pytestmark = pytest.mark.xdist_group("campaigns")   # its module fixtures made once (on one pytest-xdist worker)

ROOT = Path(__file__).resolve().parents[1]


def _campaign(tmp_path, name="c.toml", *, grid=None, ranges=None, sampler="grid", n=None, seeds=3, seed=0,
              sets=None, timeout=None, experiment="paper/case2") -> Path:
    lines = ["[sweep]", f'experiment = "{experiment}"', f"seed = {seed}", f"seeds = {seeds}", f'sampler = "{sampler}"']
    if n is not None:
        lines.append(f"n = {n}")
    if timeout is not None:
        lines.append(f"timeout = {timeout}")
    sets = {"experiment.duration": 1.0, "experiment.plant": '"linear-sampled"', **(sets or {})}
    lines += ["[sweep.set]"] + [f'"{k}" = {v}' for k, v in sets.items()]
    if grid is not None:
        lines += ["[sweep.grid]"] + [f'"{k}" = {v}' for k, v in grid.items()]
    if ranges is not None:
        lines += ["[sweep.ranges]"] + [f'"{k}" = {v}' for k, v in ranges.items()]
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def two_by_three(tmp_path_factory):
    """A 2 x 3 campaign (a message delay of 0 and 40 ms, three seeds, 1 s of case 2 on
    linear-sampled) on 2 workers."""
    tmp = tmp_path_factory.mktemp("c23")
    path = _campaign(tmp, grid={"network.delay": "[0.0, 0.04]"})
    root, counts = run_campaign(path, tmp / "camp", workers=2, progress=False)
    return path, root, counts


def test_a_2x3_campaign_gives_the_runs_of_dacdr_run(two_by_three, tmp_path, capsys):
    """Six ok rows; each row's metrics are those of `dacdr run` with the same --set and --seed, and
    the value swept is in each run's resolved file and in its log's configuration (a dispersion that
    silently did not apply would fail here), and it acted: the delayed runs' links carry 40 ms old
    messages."""
    import dacdr
    path, root, counts = two_by_three
    assert counts == {"ok": 6}
    frame = load_campaign(root)
    assert len(frame) == 6 and list(frame["status"]) == ["ok"] * 6 and frame["run_id"].is_unique
    assert sorted(set(frame["network.delay"])) == [0.0, 0.04]
    for _, row in frame.iterrows():
        run_dir = root / "runs" / row["run_id"]
        resolved = tomllib.loads((run_dir / "config.resolved.toml").read_text())
        logged = dacdr.load_run(run_dir)
        for cfg in (resolved, logged.config):
            assert cfg.get("network", {}).get("delay", 0.0) == row["network.delay"]
            assert cfg["experiment"]["seed"] == row["seed"] and cfg["experiment"]["plant"] == "linear-sampled"
        if row["network.delay"] > 0:
            assert all(ln["max_age_s"] == pytest.approx(0.04) for ln in logged.summary["links"])
        out = tmp_path / f"run-{row['run_id']}"
        assert main(["run", "--no-figures", "paper/case2", "--set", "experiment.duration=1.0",
                     "--set", 'experiment.plant="linear-sampled"', "--set", f"network.delay={row['network.delay']!r}",
                     "--seed", str(row["seed"]), "--out", str(out)]) == 0
        own = json.loads((out / "summary.json").read_text())
        for key in ("converged", "convergence_time", "final_error", "max_error", "peak_control", "peak_control_time"):
            ref = own[key]
            assert (row[key] == ref) or (ref is None and pd.isna(row[key])), key
        assert row["final_alpha_max"] == max(own["final_alpha"])
    capsys.readouterr()


def test_serial_one_and_two_workers_give_the_same_table(two_by_three, tmp_path):
    path, root, _ = two_by_three
    for workers in (0, 1):
        other, _ = run_campaign(path, tmp_path / f"w{workers}", workers=workers, progress=False)
        same_table(load_campaign(root), load_campaign(other))
        assert set(load_campaign(other)["worker"]) == ({"serial"} if workers == 0 else
                                                      set(load_campaign(other)["worker"]))


def test_samplers_seeds_and_run_ids(tmp_path):
    """grid is the full product; LHS puts one point in each stratum of every key; scrambled Sobol
    with a power of 2 puts one in each 1/n interval of every key, and another count is warned about;
    master seeds 1 and 2 share no run seed; reordering the keys of the experiment file and of the
    grid changes no run id."""
    g = load_campaign_file(_campaign(tmp_path, "g.toml", grid={"protocol.sigma": "[0.0, 0.5, 1.0]",
                                                              "protocol.k": "[1.0, 2.0]"}, seeds=1))
    pts = g.points()
    assert len(pts) == 6 and {(p["protocol.sigma"], p["protocol.k"]) for p in pts} == {
        (s, k) for s in (0.0, 0.5, 1.0) for k in (1.0, 2.0)}
    ranges = {"network.delay": "[0.0, 0.05]", "protocol.sigma": "[0.1, 2.0]"}
    lhs = load_campaign_file(_campaign(tmp_path, "l.toml", sampler="lhs", n=20, ranges=ranges, seeds=1))
    for key, (lo, hi) in lhs.ranges.items():
        u = np.array([(p[key] - lo) / (hi - lo) for p in lhs.points()])
        assert sorted(np.floor(u * 20).astype(int)) == list(range(20)), key
    sob = load_campaign_file(_campaign(tmp_path, "s.toml", sampler="sobol", n=16, ranges=ranges, seeds=1))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sp = sob.points()
    for key, (lo, hi) in sob.ranges.items():
        u = np.array([(p[key] - lo) / (hi - lo) for p in sp])
        assert sorted(np.floor(u * 16).astype(int)) == list(range(16)), key
    bad = load_campaign_file(_campaign(tmp_path, "s10.toml", sampler="sobol", n=10, ranges=ranges, seeds=1))
    with pytest.warns(SamplerWarning, match=r"sobol' with n = 10: Sobol points are balanced only for a power of 2"):
        bad.points()
    one = load_campaign_file(_campaign(tmp_path, "m1.toml", grid={"protocol.sigma": "[0.0, 1.0]"}, seeds=50, seed=1))
    two = load_campaign_file(_campaign(tmp_path, "m2.toml", grid={"protocol.sigma": "[0.0, 1.0]"}, seeds=50, seed=2))
    s1 = {s for p in range(2) for s in one.run_seeds(p)}
    s2 = {s for p in range(2) for s in two.run_seeds(p)}
    assert len(s1) == len(s2) == 100 and not s1 & s2
    # the same experiment and campaign with every table's keys in another order
    exp = tomllib.loads((ROOT / "experiments" / "paper" / "case2.toml").read_text())
    from dacdr.tomlio import dumps_toml
    shuffled = {sec: dict(reversed(list(exp[sec].items()))) for sec in reversed(list(exp))}
    (tmp_path / "case2_shuffled.toml").write_text(dumps_toml(shuffled))
    a = load_campaign_file(_campaign(tmp_path, "o1.toml", grid={"protocol.sigma": "[0.0, 1.0]", "protocol.k": "[1.0, 2.0]"},
                                     experiment=str(ROOT / "experiments" / "paper" / "case2.toml")))
    b = load_campaign_file(_campaign(tmp_path, "o2.toml", grid={"protocol.k": "[1.0, 2.0]", "protocol.sigma": "[0.0, 1.0]"},
                                     experiment="case2_shuffled.toml"))
    assert [r.run_id for r in a.runs()] == [r.run_id for r in b.runs()]
    assert a.hash == b.hash


def _wait(cond, timeout=120.0):
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError("timed out waiting")
        time.sleep(0.05)


_WORKERS_SEEN = r"""
import json, os, sys
from dacdr.campaigns import execute


def look():
    import numba
    parent = open(f"/proc/{os.getppid()}/cmdline", "rb").read().replace(b"\0", b" ").decode()
    return {"forked": "multiprocessing.forkserver" in parent, "numba": numba.config.NUMBA_NUM_THREADS,
            "env": {k: os.environ.get(k) for k in [*execute.WORKER_ENV, "DACDR_SEEN"]}, "hash": hash("dacdr")}


if __name__ == "__main__":
    seen = []
    for step in ("first", "of the moment", "changed"):
        if step == "of the moment":                  # what pytest sets for every test: no run reads it
            os.environ["PYTEST_CURRENT_TEST"] = "test_another_one (call)"
        if step == "changed":
            os.environ["DACDR_SEEN"] = "changed"
        client, end = execute._client(2, None)
        try:
            seen.append(list(client.run(look).values()))
        finally:
            end()
    print(json.dumps(seen))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_campaigns_own_workers_are_forked_from_one_server_with_one_thread(tmp_path):
    """The workers of a campaign's own cluster are forked from one server process (which imported
    what a run needs once), a second cluster's too (after only pytest's name of the test it runs
    changed: a variable of the moment), and start with one thread for numba (read
    as numba is imported: in that server), OpenMP and BLAS, and distributed's one hash seed;
    once this process's environment has changed, its workers are started afresh (spawned) and see
    the change (their numba was imported with this script, before the nanny's environment: a
    campaign's runs take one thread all the same, ``tests/test_threads.py``)."""
    script = tmp_path / "seen.py"
    script.write_text(_WORKERS_SEEN)
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    first, second, changed = json.loads(done.stdout.strip().splitlines()[-1])
    # every worker hashes strings alike, as distributed's spawned workers do (PYTHONHASHSEED=6640)
    seeded = subprocess.run([sys.executable, "-c", "print(hash('dacdr'))"], env=dict(os.environ, PYTHONHASHSEED="6640"),
                            capture_output=True, text=True).stdout.strip()
    one = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "passive",
           "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    for cluster, forked, seen in ((first, True, None), (second, True, None), (changed, False, "changed")):
        assert len(cluster) == 2
        for w in cluster:
            assert w == {"forked": forked, "numba": 1 if forked else w["numba"], "env": {**one, "DACDR_SEEN": seen},
                         "hash": int(seeded)}, (cluster, forked)


def test_a_worker_killed_mid_campaign_loses_nothing(tmp_path):
    """SIGKILL to a worker process (its pid from the cluster) while it runs: its nanny restarts it,
    the run runs again elsewhere, every row is there once, no temporary directory is left, and the
    record (attempts/) shows more attempts than runs."""
    import distributed
    path = _campaign(tmp_path, grid={"protocol.sigma": "[0.0, 0.5, 1.0, 1.5]"}, seeds=2,
                     sets={"experiment.duration": 4.0})
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                       silence_logs=50)
    client = distributed.Client(cluster)
    try:
        pids = client.run(os.getpid)
        root = tmp_path / "camp"
        result = {}
        th = threading.Thread(target=lambda: result.update(out=run_campaign(path, root, scheduler=cluster.scheduler_address,
                                                                              progress=False)))
        th.start()

        def busy():                                          # a worker in the middle of a run
            att = root / "attempts"
            if not att.is_dir():
                return None
            for d in att.iterdir():
                if not (root / "runs" / d.name).is_dir():
                    for f in d.iterdir():
                        if f.read_text().strip() in pids:
                            return f.read_text().strip()
            return None
        _wait(lambda: busy() is not None)
        os.kill(pids[busy()], signal.SIGKILL)               # a run takes ~1 s: it is still running
        th.join(timeout=300)
        assert not th.is_alive()
    finally:
        client.close()
        cluster.close()
    root, counts = result["out"]
    frame = load_campaign(root)
    assert counts == {"ok": 8} and len(frame) == 8 and frame["run_id"].is_unique and set(frame["status"]) == {"ok"}
    assert not (root / "runs" / ".tmp").exists() and not list(root.rglob("*.partial")) and not list(root.glob(".*"))
    attempts = sum(len(list(d.iterdir())) for d in (root / "attempts").iterdir())
    assert attempts > 8
    assert json.loads((root / "campaign.json").read_text())["attempts"] == attempts
    # a cluster given by --scheduler, its workers started with numba's default threads: each run on one
    assert {json.loads((d / "campaign.json").read_text())["threads"] for d in (root / "runs").iterdir()} == {1}


def test_the_driver_killed_then_resumed(tmp_path, capsys):
    """The driver (with its cluster) killed by SIGKILL after a few runs: `dacdr sweep --resume DIR`
    runs only what is missing (the finished runs' directories untouched), and the table is that of
    an uninterrupted campaign (all but wall times and workers)."""
    path = _campaign(tmp_path, grid={"protocol.sigma": "[0.0, 0.5, 1.0, 1.5]"}, seeds=2,
                     sets={"experiment.duration": 3.0})
    root = tmp_path / "camp"
    proc = subprocess.Popen([sys.executable, "-m", "dacdr.cli", "sweep", str(path), "--out", str(root), "--workers", "2"],
                            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait(lambda: (root / "runs").is_dir() and len([p for p in (root / "runs").iterdir() if p.name != ".tmp"]) >= 2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    time.sleep(0.5)
    done = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (root / "runs").iterdir() if p.name != ".tmp"}
    assert 2 <= len(done) < 8
    (root / ".results.parquet.0badc0de.partial").write_bytes(b"PAR1 half a table")   # as a killed write leaves it
    assert main(["sweep", str(path), "--resume", str(root), "--workers", "2"]) == 0
    after = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (root / "runs").iterdir()}
    assert len(after) == 8 and all(after[k] == v for k, v in done.items())
    for rid in done:                                         # not run again: one attempt each
        assert len(list((root / "attempts" / rid).iterdir())) == 1
    ref, _ = run_campaign(path, tmp_path / "uninterrupted", workers=0, progress=False)
    same_table(load_campaign(root), load_campaign(ref))
    assert not (root / "runs" / ".tmp").exists() and not list(root.glob(".*"))
    # a complete campaign resumed again runs nothing, and says so
    tries = {d.name: sorted(a.name for a in d.iterdir()) for d in (root / "attempts").iterdir()}
    capsys.readouterr()
    assert main(["sweep", str(path), "--resume", str(root), "--workers", "2"]) == 0
    out, err = capsys.readouterr()
    assert err.strip().splitlines() == [f"dacdr: --resume {root}: all 8 runs are done already; nothing to run"], err
    assert out.split() == [str(root), "runs=8", "ok=8"], out
    assert {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (root / "runs").iterdir()} == after
    assert {d.name: sorted(a.name for a in d.iterdir()) for d in (root / "attempts").iterdir()} == tries
    # a changed campaign is refused
    path.write_text(path.read_text().replace("seeds = 2", "seeds = 3"))
    assert main(["sweep", str(path), "--resume", str(root)]) == 2


def test_ctrl_c_at_the_terminal_stops_the_campaign_in_one_line_that_says_how_to_go_on(tmp_path, capsys):
    """Ctrl-C at a terminal reaches every process of the command (SIGINT to its process group):
    the driver, and its cluster's workers.  The workers leave it to the driver, which closes the
    cluster: exit 130, no traceback, the last line says how many runs are done and the command
    that goes on; that command finishes the campaign."""
    # runs of most of a second each (10 s of case 2): four of the six are still to come at the first one's end
    path = _campaign(tmp_path, grid={"protocol.sigma": "[0.0, 0.5, 1.0]"}, seeds=2, sets={"experiment.duration": 10.0})
    root = tmp_path / "camp"
    # a child of a background job (a non-interactive shell's &) inherits SIGINT ignored: give it the
    # terminal's default, so that Python maps it to KeyboardInterrupt
    proc = subprocess.Popen([sys.executable, "-m", "dacdr.cli", "sweep", str(path), "--out", str(root), "--workers", "2"],
                            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        _wait(lambda: (root / "runs").is_dir() and len([p for p in (root / "runs").iterdir() if p.name != ".tmp"]) >= 1)
        assert proc.poll() is None                 # the campaign still going
        os.killpg(proc.pid, signal.SIGINT)
        err = proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and "Traceback" not in err and "KeyboardInterrupt" not in err, err
    last = err.strip().splitlines()[-1]
    assert re.fullmatch(rf"dacdr: interrupted; the campaign stopped with [1-5] of 6 runs done: dacdr sweep {path} "
                        rf"--resume {root} --workers 2 goes on", last), err
    assert main(["sweep", str(path), "--resume", str(root), "--workers", "2"]) == 0
    assert capsys.readouterr().out.split() == [str(root), "runs=6", "ok=6"]


def test_a_ctrl_c_that_lands_in_a_garbage_collection_still_stops_the_campaign(tmp_path, capsys, monkeypatch):
    """Python drops an exception raised in a garbage collector's callback (it prints it as
    "ignored" and goes on): a Ctrl-C whose signal lands in one (distributed runs such a callback
    in the driver) would be lost and the campaign run to its end.  The driver raises it again: the
    campaign stops with its one line, nothing "ignored" printed."""
    import gc

    import dacdr.campaigns.execute as execute
    path = _campaign(tmp_path, grid={"protocol.sigma": "[0.0, 0.5, 1.0]"}, seeds=2)
    armed = [False]
    real = execute.execute_run

    def first_run(task):                          # armed once the campaign runs (no collection before it)
        if armed != [None]:
            armed[0] = True
        return real(task)
    monkeypatch.setattr(execute, "execute_run", first_run)
    # Ctrl-C's handler, as in a command at a terminal (a pytest-xdist worker ignores SIGINT)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)

    def landed(phase, info):                      # the signal's KeyboardInterrupt, raised inside the callback
        if armed[0] and phase == "start":
            armed[0] = None
            raise KeyboardInterrupt
    gc.callbacks.append(landed)
    try:
        with pytest.raises(KeyboardInterrupt, match=r"the campaign stopped with [0-5] of 6 runs done: dacdr sweep"):
            run_campaign(path, tmp_path / "camp", workers=0, progress=False)
                                                  # (the campaign's first runs make garbage enough)
    finally:
        gc.callbacks.remove(landed)
        signal.signal(signal.SIGINT, before)
    assert armed == [None]                        # it raised, once
    err = capsys.readouterr().err
    assert "ignored" not in err and "Traceback" not in err, err


def test_ctrl_c_in_a_serial_campaign_keeps_no_run_it_cut_short(tmp_path, capsys, monkeypatch):
    """A serial campaign (``--workers 0``) runs its runs in the driver's process, where Ctrl-C
    during a run stops that run early (a run's own Ctrl-C: its log finished, its summary marked
    interrupted).  In a campaign that run is no result: the campaign stops with its one line, the
    cut run is not kept (no row, no run directory), and --resume runs it whole.  The line's command
    goes on as the campaign was started (its summaries only, serially); a resume keeps what the
    campaign's runs keep without being told, and refuses to keep them another way."""
    import dacdr.runner
    path = _campaign(tmp_path, grid={"protocol.sigma": "[0.0, 0.5]"}, seeds=2, sets={"experiment.duration": 10.0})
    root = tmp_path / "camp"
    real, pressed = dacdr.runner.run_experiment, []

    def ctrl_c_in_the_second_run(*a, **kw):        # Ctrl-C once, 1 s into the second run's simulation
        def progress(t):
            if t >= 1.0 and len(calls) == 2 and not pressed:
                pressed.append(t)
                signal.raise_signal(signal.SIGINT)
        calls.append(1)
        return real(*a, progress=progress, **kw)
    calls = []
    monkeypatch.setattr(dacdr.runner, "run_experiment", ctrl_c_in_the_second_run)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)    # as at a terminal
    try:
        with pytest.raises(KeyboardInterrupt, match=rf"the campaign stopped with 1 of 4 runs done: dacdr sweep {path} "
                                                    rf"--resume {root} --keep summaries --workers 0 goes on$"):
            run_campaign(path, root, workers=0, keep="summaries", progress=False)
    finally:
        signal.signal(signal.SIGINT, before)
    assert pressed and len(calls) == 2
    kept = [d for d in (root / "runs").iterdir() if d.name != ".tmp"]
    assert len(kept) == 1
    for d in kept:                                 # every kept run ran whole
        summary = json.loads((d / "summary.json").read_text())
        assert summary["interrupted"] is False and summary["samples"] == 1001, summary
    assert not list((root / "runs" / ".tmp").glob("*"))           # nothing of the cut run left either
    frame = load_campaign(root)
    assert set(frame["status"].dropna()) <= {"ok"} and frame["status"].notna().sum() == len(kept)
    monkeypatch.setattr(dacdr.runner, "run_experiment", real)
    with pytest.raises(ConfigError, match=rf"--resume {root} --keep logs: the campaign keeps summaries \(it started "
                                          r"with --keep summaries\), and its runs would be kept two ways"):
        run_campaign(path, root, workers=0, keep="logs", resume=True, progress=False)
    _, counts = run_campaign(path, root, workers=0, resume=True, progress=False)   # it keeps what it started with
    assert counts == {"ok": 4}
    assert len(list(root.glob("runs/*/summary.json"))) == 4 and not list(root.glob("runs/*/run.mcap"))


def test_runs_that_raise_or_kill_their_worker_are_failed_rows(tmp_path, capsys):
    """A protocol of one's own run three ways: it runs, it raises a while into its run, it kills its
    process (the C library's _exit) there.  The campaign finishes with a failed row for each of the
    last two (its one-line error; the second after 3 attempts, its worker killed each time) and a
    non-zero exit code."""
    protos = ROOT / "tests" / "failing_protocols.py"
    path = _campaign(tmp_path, grid={"protocol.fail": "[0.0, 1.0, 2.0]"}, seeds=1,
                     sets={"experiment.duration": 0.05, "protocol.class": f'"{protos}:MayFail"'})
    root = tmp_path / "camp"
    assert main(["sweep", str(path), "--out", str(root), "--workers", "2"]) == 1
    err = capsys.readouterr().err
    assert "2 run(s) failed or timed out" in err
    frame = load_campaign(root).set_index("protocol.fail")
    assert frame.loc[0.0, "status"] == "ok"
    assert frame.loc[1.0, "status"] == "failed"
    assert frame.loc[1.0, "error"] == "RuntimeError: this protocol gives up at large errors"
    assert frame.loc[2.0, "status"] == "failed"
    assert frame.loc[2.0, "error"].startswith("the run killed its worker 3 times")
    exits = frame.loc[2.0, "run_id"]
    assert len(list((root / "attempts" / exits).iterdir())) == 3
    # the report lists them with the command that reruns each
    from dacdr.campaigns.report import write_campaign_report
    page = write_campaign_report(root, tmp_path / "report.html").read_text()
    assert "Failed runs (2)" in page and "dacdr run " in page and "--seed" in page
    # and counts them by value: a row for each (runs, failed or timed out, diverged, finished, converged)
    for value, failed in ((0.0, 0), (1.0, 1), (2.0, 1)):
        assert f"<tr><td>{value}</td><td>1</td><td>{failed}</td><td>0</td><td>{1 - failed}</td>" in page, value


def test_a_run_past_its_timeout_is_a_timeout_row(tmp_path):
    path = _campaign(tmp_path, grid={"protocol.sigma": "[0.5]"}, seeds=1, timeout=0.2,
                     sets={"experiment.duration": 30.0, "experiment.plant": '"mujoco"'})
    root, counts = run_campaign(path, tmp_path / "camp", workers=0, progress=False)
    row = load_campaign(root).iloc[0]
    assert counts == {"timeout": 1} and row["status"] == "timeout"
    assert row["error"].startswith("timeout: the run took more than 0.2 s of wall time")
    assert not list((root / "runs").iterdir())


def test_keep_summaries_and_the_report(tmp_path, capsys):
    """``--keep summaries`` keeps each run's summary, record and resolved file, and the report
    reads them; ``dacdr plot`` of such a run says in one line that it has no log and the command
    that runs it again with one, which gives its numbers."""
    path = _campaign(tmp_path, grid={"protocol.sigma": "[0.0, 1.0]", "protocol.k": "[1.0, 2.0]"}, seeds=2)
    root, _ = run_campaign(path, tmp_path / "camp", workers=0, keep="summaries", progress=False)
    for d in (root / "runs").iterdir():
        assert sorted(p.name for p in d.iterdir()) == ["campaign.json", "config.resolved.toml", "summary.json"]
    assert main(["report", str(root)]) == 0
    page = (root / "report.html").read_text()
    assert "<h2>protocol.k</h2>" in page and "<h2>protocol.k x protocol.sigma</h2>" in page and "Wilson 95 %" in page
    one = sorted((root / "runs").iterdir())[0]
    capsys.readouterr()
    assert main(["plot", str(one)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    again = f"dacdr run {one / 'config.resolved.toml'} runs it again with its log"
    assert len(err) == 1 and "kept as its summary only" in err[0] and err[0].endswith(again), err
    assert main(["run", "--no-figures", str(one / "config.resolved.toml"), "--out", str(tmp_path / "again")]) == 0
    a, b = (json.loads((d / "summary.json").read_text()) for d in (one, tmp_path / "again"))
    for key in ("final_error", "max_error", "convergence_time", "peak_control"):
        assert a[key] == b[key], key


def test_keep_summaries_writes_no_log_and_the_same_summary(tmp_path, monkeypatch):
    """``--keep summaries`` runs write no log at all (no RunWriter is made), and each summary is the
    one the same run writes with its log, but for the wall time."""
    import dacdr.runner
    made = []
    real = dacdr.runner.RunWriter
    monkeypatch.setattr(dacdr.runner, "RunWriter", lambda *a, **kw: made.append(a) or real(*a, **kw))
    path = _campaign(tmp_path, grid={"protocol.sigma": "[0.0, 1.0]"}, seeds=1,
                     sets={"experiment.plant": '"mujoco"', "experiment.duration": 2.0})
    lean, _ = run_campaign(path, tmp_path / "lean", workers=0, keep="summaries", progress=False)
    assert made == []
    logged, _ = run_campaign(path, tmp_path / "logged", workers=0, keep="logs", progress=False)
    assert len(made) == 2
    for d in sorted((lean / "runs").iterdir()):
        a = json.loads((d / "summary.json").read_text())
        b = json.loads((logged / "runs" / d.name / "summary.json").read_text())
        assert (logged / "runs" / d.name / "run.mcap").is_file()
        assert a.pop("wall_time_s") > 0 and b.pop("wall_time_s") > 0
        assert a == b


def test_wilson_interval():
    from dacdr.campaigns.report import wilson
    np.testing.assert_allclose(wilson(0, 10), (0.0, 0.27753279), atol=1e-8)
    np.testing.assert_allclose(wilson(5, 10), (0.23659309, 0.76340691), atol=1e-8)
    np.testing.assert_allclose(wilson(10, 10), (0.72246721, 1.0), atol=1e-8)


BAD = [
    ("unknown dotted key", {"grid": {"protocol.sigmaa": "[0.0, 1.0]"}},
     r"^dacdr: error: sweep.grid names a key the experiment has not: unknown key protocol.sigmaa \(did you mean "
     r"protocol.sigma\? protocol"),
    ("empty ranges", {"sampler": "lhs", "n": 4, "ranges": {}}, r"sweep.ranges is empty: sampler = 'lhs' needs"),
    ("empty grid list", {"grid": {"protocol.sigma": "[]"}}, r'sweep.grid."protocol.sigma" should be a non-empty list'),
    ("an unquoted dotted key", {"grid": {"protocol.sigma": "[0.5, 1.0]"}, "unquoted": True},
     r'sweep.grid: protocol.sigma = ... is read by TOML as a table of tables; a swept key is one quoted key: '
     r'"protocol.sigma" = ...$'),
    ("a run's key under [sweep]", {"grid": {"protocol.sigma": "[0.5]"}, "under_sweep": True},
     r'\[sweep\] has the key "experiment.duration", which is none of its own: a key set for every run goes under '
     r'\[sweep.set\], a swept one under \[sweep.grid\] or \[sweep.ranges\]$'),
    ("a grid value twice", {"grid": {"protocol.sigma": "[0.5, 1.0, 0.5]"}},
     r'sweep.grid."protocol.sigma" lists 0.5 twice: each value is a point of its own, with its own seeds; more runs '
     r'of a point are sweep.seeds$'),
    ("range lo >= hi", {"sampler": "random", "n": 4, "ranges": {"network.delay": "[0.05, 0.05]"}},
     r'sweep.ranges."network.delay" should have lo < hi: got \[0.05, 0.05\]'),
    ("unknown sampler", {"sampler": "halton", "grid": {"protocol.sigma": "[0.0]"}},
     r"sweep.sampler should be one of 'grid', 'random', 'lhs', 'sobol': got 'halton'"),
    ("n missing", {"sampler": "lhs", "ranges": {"network.delay": "[0.0, 0.05]"}},
     r"sweep.n is missing: sampler = 'lhs' needs the number of points"),
    ("grid keys under random", {"sampler": "random", "n": 4, "grid": {"protocol.sigma": "[0.0, 1.0]"}},
     r"sweep.grid \(protocol.sigma\) is for sampler = 'grid'"),
    # a bad value is blamed on the key and value; two values fine alone but not together on the point
    ("bad value", {"grid": {"protocol.sigma": "[0.0, -1.0]"}},
     r"^dacdr: error: sweep.grid: protocol.sigma = -1.0 makes no valid experiment: protocol.sigma should be >= 0"),
    ("a bad pair of values", {"grid": {"experiment.plant": '["mujoco", "linear"]', "network.delay": "[0.0, 0.02]"},
                              "plant_swept": True},
     r"^dacdr: error: sweep: point 2 \(experiment.plant = 'linear', network.delay = 0.0\) is no valid experiment: "
     r"experiment.plant = 'linear' is the ideal continuous-time reference"),
    # a mistake of sweep.set breaks every point: it is blamed on sweep.set, not on point 0's values
    ("bad set key", {"grid": {"protocol.sigma": "[0.0, 1.0]"}, "sets": {"experiment.duraton": 1.0}},
     r"^dacdr: error: sweep.set makes no valid experiment \(at every point\): unknown key experiment.duraton"),
]


@pytest.mark.parametrize("label, spec, match", BAD, ids=[b[0] for b in BAD])
def test_bad_campaign_files_exit_2_one_line_nothing_written(tmp_path, capsys, label, spec, match):
    import re
    path = _campaign(tmp_path, **{k: v for k, v in spec.items() if k not in ("grid", "unquoted", "under_sweep",
                                                                            "plant_swept")},
                     grid=spec.get("grid"))
    if spec.get("plant_swept"):                   # the plant a key of the grid, not of sweep.set
        path.write_text(path.read_text().replace('"experiment.plant" = "linear-sampled"\n', ""))
    if spec.get("unquoted"):                      # as TOML reads protocol.sigma = [...]: [sweep.grid.protocol]
        path.write_text(path.read_text().replace('"protocol.sigma" =', "protocol.sigma ="))
    if spec.get("under_sweep"):
        path.write_text(path.read_text().replace("[sweep]\n", '[sweep]\n"experiment.duration" = 5.0\n'))
    out = tmp_path / "camp"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "0"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and re.search(match, lines[0]), lines
    assert not out.exists()


def test_check_designs_every_run_as_the_run_would_before_it_starts(tmp_path, capsys):
    """``dacdr sweep --check`` makes each run's design and its protocol's checks, as ``dacdr
    design`` and the run itself do: a point of case 1 below Theorem 1's bound (rho = 10 < 31.25)
    is refused in one line naming the point and the bound, exit 2, nothing written; a campaign of
    valid points says how many designs it made (one for six runs that differ in rho and the seed:
    rho is no design key)."""
    bad = _campaign(tmp_path, "bad.toml", experiment="paper/case1", grid={"protocol.rho": "[40.0, 10.0]"}, seeds=2)
    assert main(["sweep", str(bad), "--check"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["dacdr: error: sweep: point 1 (protocol.rho = 10.0), replicate 0: protocol.rho = 10.0 is below "
                   "Theorem 1's bound 4 c g_max / lambda_0 = 31.2517; raise rho or set protocol.allow_below_bound = "
                   "true"], err
    good = _campaign(tmp_path, "good.toml", experiment="paper/case1", grid={"protocol.rho": "[32.0, 40.0, 60.0]"},
                     seeds=2)
    assert main(["sweep", str(good), "--check"]) == 0
    assert "runs=6  unique=6  points=3  designs=1  sampler=grid" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml", "good.toml"]


def test_an_unreachable_scheduler_is_one_line_within_seconds(tmp_path, capsys):
    path = _campaign(tmp_path, grid={"protocol.sigma": "[0.5]"}, seeds=1)
    t0 = time.monotonic()
    assert main(["sweep", str(path), "--out", str(tmp_path / "camp"), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert time.monotonic() - t0 < 15.0
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--scheduler tcp://127.0.0.1:9: cannot reach the scheduler" in lines[0]
    assert "nothing listens on 127.0.0.1:9" in lines[0]                 # refused: said at once, no retries
    assert not (tmp_path / "camp").exists()
    for address, said in [("nosuchhost.invalid:8786", "no host nosuchhost.invalid"),
                          ("tls://127.0.0.1:9", "TLS expects"), ("foo://127.0.0.1:9", "unknown address scheme 'foo'")]:
        assert main(["sweep", str(path), "--out", str(tmp_path / "camp"), "--scheduler", address]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and f"--scheduler {address}: cannot reach the scheduler" in lines[0] and said in lines[0]
        assert not (tmp_path / "camp").exists()


SHIPPED = sorted(p for d in ("studies", "orbit") for p in (ROOT / "experiments" / d).glob("*.toml"))


@pytest.mark.parametrize("path", SHIPPED, ids=[f"{p.parent.name}/{p.stem}" for p in SHIPPED])
def test_every_shipped_campaign_resolves(path):
    """Each shipped study's every run is checked and resolved as its experiment file would be,
    with the swept values in the resolved configuration."""
    c = load_campaign_file(path)
    runs = c.runs()
    doc = tomllib.loads(path.read_text())
    grid = doc["sweep"]["grid"]
    assert len(runs) == int(np.prod([len(v) for v in grid.values()])) * doc["sweep"]["seeds"]
    assert len({r.run_id for r in runs}) == len(runs)
    for r in runs[:: max(1, len(runs) // 7)]:
        resolved = tomllib.loads(r.toml)
        for key, value in r.values.items():
            if key == "initial.offset":              # resolved into initial.x (tests/test_orbit.py)
                continue
            section, name = key.split(".", 1)
            assert resolved[section][name] == value, key
