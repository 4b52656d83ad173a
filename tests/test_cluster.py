"""Campaigns on a cluster started the way clusters are: ``dask scheduler`` and ``dask worker``
launched by their own command lines, as separate processes (not a LocalCluster of the test's),
and ``dacdr sweep --scheduler tcp://...`` as a process of its own against them.

A worker killed with SIGKILL mid-run loses nothing; a worker that joins mid-campaign takes
work; the scheduler killed mid-campaign ends the driver with one line and exit 2, and
``--resume`` on a new scheduler completes the table as an uninterrupted campaign's; a second
driver on the same campaign directory is refused in one line while the first runs.

The workers run the dacdr this suite imports (``PYTHONPATH``), as a cluster's workers run the
dacdr installed on them; the driver fills numba's cache before it fans out.
"""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dacdr.campaigns.execute import run_campaign
from dacdr.campaigns.results import load_campaign
from tables import same_table, sigma_campaign

pytestmark = pytest.mark.xdist_group("cluster")   # its module fixtures made once (on one pytest-xdist worker)

ROOT = Path(__file__).resolve().parents[1]
DASK_CLI = str(Path(sys.executable).with_name("dask"))      # the command line of dask's own package
DASK = [DASK_CLI, "scheduler"]
WORKER = [DASK_CLI, "worker"]


def _wait(cond, timeout=120.0, what="the condition"):
    t0 = time.monotonic()
    while not (v := cond()):
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)
    return v


class Cluster:
    """A scheduler and workers, each a process started by its own command line."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []
        self.scheduler = None
        self.address = None
        self.workers: list[subprocess.Popen] = []

    def _start(self, argv, log: str) -> subprocess.Popen:
        fh = open(self.tmp / log, "ab")
        p = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, cwd=self.tmp, start_new_session=True)
        fh.close()
        self.procs.append(p)
        return p

    def start_scheduler(self) -> str:
        sf = self.tmp / f"scheduler-{len(self.procs)}.json"
        self.scheduler = self._start([*DASK, "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                      "--scheduler-file", str(sf)], "scheduler.log")
        self.address = _wait(lambda: sf.is_file() and json.loads(sf.read_text() or "{}").get("address"),
                             30, "the scheduler's file")
        return self.address

    def add_worker(self, name: str) -> subprocess.Popen:
        p = self._start([*WORKER, self.address, "--nthreads", "1", "--nworkers", "1", "--no-dashboard", "--name", name,
                         "--local-directory", str(self.tmp / f"w-{name}")], f"worker-{name}.log")
        self.workers.append(p)
        return p

    def info(self) -> dict:
        """{worker address: (name, pid)} as the scheduler knows them."""
        import distributed
        with distributed.Client(self.address, timeout="10s") as c:
            pids = c.run(os.getpid)
            names = {a: w["name"] for a, w in c.scheduler_info()["workers"].items()}
        return {a: (names.get(a), pid) for a, pid in pids.items()}

    def names(self) -> dict:
        """{worker address: name} as the scheduler knows them (asks no worker)."""
        import distributed
        with distributed.Client(self.address, timeout="10s") as c:
            return {a: w["name"] for a, w in c.scheduler_info()["workers"].items()}

    def wait_workers(self, n: int) -> dict:
        def enough():
            info = self.info()
            return info if len(info) >= n else None
        return _wait(enough, 60, f"{n} workers")

    def kill_scheduler(self) -> None:
        os.killpg(self.scheduler.pid, signal.SIGKILL)
        self.scheduler.wait()

    def close(self) -> None:
        for p in self.procs:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()


@pytest.fixture
def cluster(tmp_path):
    c = Cluster(tmp_path)
    try:
        yield c
    finally:
        c.close()


def _campaign(tmp_path, *, sigmas=(0.0, 0.5, 1.0, 1.5), seeds=2, duration=3.0) -> Path:
    return sigma_campaign(tmp_path, sigmas=sigmas, seeds=seeds, duration=duration)


def _driver(path, *args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "dacdr.cli", "sweep", str(path), *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _finished(root: Path) -> list[str]:
    runs = root / "runs"
    return [p.name for p in runs.iterdir() if p.name != ".tmp"] if runs.is_dir() else []


def _running(root: Path, done=()) -> list[tuple[str, str]]:
    """(run id, worker address) of the attempts started and not finished."""
    att = root / "attempts"
    out = []
    if att.is_dir():
        for d in att.iterdir():
            if d.name not in done and not (root / "runs" / d.name).is_dir():
                out += [(d.name, f.read_text().strip()) for f in d.iterdir() if f.read_text().strip()]
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The campaign run serially, uninterrupted, in this process: the table every other must equal."""
    tmp = tmp_path_factory.mktemp("ref")
    root, counts = run_campaign(_campaign(tmp), tmp / "camp", workers=0, progress=False)
    assert counts == {"ok": 8}
    return load_campaign(root)


def _stop_mid_run(root: Path, addr: str, pid: int, drv: subprocess.Popen) -> str:
    """Stop (SIGSTOP) the worker process ``pid`` (at ``addr``) in the middle of a run of it and
    return that run's id: a run seen unfinished is still unfinished once the worker is stopped,
    else the worker goes on (SIGCONT) to its next run, so a run that ends between the look and the
    stop is no miss."""
    while True:
        mine = _wait(lambda: [r for r, w in _running(root, _finished(root)) if w == addr] or drv.poll() is not None,
                     300, "a run on the first worker")
        assert drv.poll() is None, drv.communicate()
        os.kill(pid, signal.SIGSTOP)
        if not (root / "runs" / mine[0]).is_dir():
            return mine[0]
        os.kill(pid, signal.SIGCONT)


def test_a_worker_joins_and_a_worker_is_killed_mid_campaign(cluster, tmp_path, reference):
    """One worker at the start; a second started by its own command line once the first run is
    done takes runs while the first worker's process (not its nanny) is stopped in the middle of a
    run, and is then killed there with SIGKILL: its nanny restarts it, the run runs again, every
    row is there once, ok, and equal to the uninterrupted campaign's."""
    cluster.start_scheduler()
    cluster.add_worker("first")
    first = cluster.wait_workers(1)
    path = _campaign(tmp_path)
    root = tmp_path / "camp"
    drv = _driver(path, "--out", root, "--scheduler", cluster.address)
    _wait(lambda: len(_finished(root)) >= 1 or drv.poll() is not None, 300, "the first run")
    assert drv.poll() is None, drv.communicate()
    first_addr, (_, first_pid) = next(iter(first.items()))
    # the first worker frozen mid-run while the second starts: the campaign cannot end before
    # it joins, and the kill below is in the middle of that run whatever the machine's speed
    stopped = _stop_mid_run(root, first_addr, first_pid, drv)
    cluster.add_worker("joined")
    joined = _wait(lambda: next((a for a, n in cluster.names().items() if n == "joined"), None), 60, "the second worker")
    _wait(lambda: any(json.loads((root / "runs" / r / "campaign.json").read_text())["worker"] == joined
                      for r in _finished(root)) or drv.poll() is not None, 300, "a run of the second worker")
    assert not (root / "runs" / stopped).is_dir()
    os.kill(first_pid, signal.SIGKILL)                     # in the middle of the run it was stopped in
    out, err = drv.communicate(timeout=600)
    assert drv.returncode == 0, err
    frame = load_campaign(root)
    assert len(frame) == 8 and frame["run_id"].is_unique and set(frame["status"]) == {"ok"}
    same_table(frame, reference)
    assert joined in set(frame["worker"]), set(frame["worker"])       # the joined worker took runs
    attempts = sum(len(list(d.iterdir())) for d in (root / "attempts").iterdir())
    assert attempts > 8                                                # the killed run ran again
    assert not (root / "runs" / ".tmp").exists() and not [p for p in root.rglob("*") if ".partial" in p.name]


def test_the_scheduler_killed_then_resumed_on_a_new_one(cluster, tmp_path, reference):
    """The scheduler killed with SIGKILL once two runs are done: the driver ends with one line and
    exit 2 (within the client's reconnection time, not a hang); a new scheduler and worker, and
    ``--resume --scheduler NEW`` runs the rest; the table equals the uninterrupted one, the runs
    finished before the kill untouched."""
    cluster.start_scheduler()
    cluster.add_worker("a")
    cluster.wait_workers(1)
    path = _campaign(tmp_path)
    root = tmp_path / "camp"
    drv = _driver(path, "--out", root, "--scheduler", cluster.address)
    _wait(lambda: len(_finished(root)) >= 2 or drv.poll() is not None, 300, "two runs")
    assert drv.poll() is None, drv.communicate()
    before = len(_finished(root))
    cluster.kill_scheduler()
    t0 = time.monotonic()
    out, err = drv.communicate(timeout=120)
    waited = time.monotonic() - t0
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert drv.returncode == 2 and len(lines) == 1 and lines[0].startswith("dacdr: error: "), err
    assert "scheduler" in lines[0] and "--resume" in lines[0], lines[0]
    assert waited < 60, waited
    done = {n: (root / "runs" / n).stat().st_mtime_ns for n in _finished(root)}
    assert 2 <= len(done) < 8
    said = int(re.search(r"the campaign stopped with (\d+) of 8 runs done", lines[0]).group(1))
    assert before <= said <= len(done), (before, said, len(done))      # counted on disk, as a resume finds them
    for w in cluster.workers:                                # the old cluster's workers go too
        os.killpg(w.pid, signal.SIGKILL)
    cluster.start_scheduler()
    cluster.add_worker("b")
    cluster.wait_workers(1)
    drv = _driver(path, "--resume", root, "--scheduler", cluster.address)
    out, err = drv.communicate(timeout=600)
    assert drv.returncode == 0, err
    same_table(load_campaign(root), reference)
    assert all((root / "runs" / n).stat().st_mtime_ns == m for n, m in done.items())


def test_a_second_driver_on_the_same_directory_is_refused(cluster, tmp_path):
    """While a driver runs a campaign, a second `dacdr sweep --resume DIR` (or one without
    --resume) on the same directory is refused at once: exit 2, one line; the first completes."""
    cluster.start_scheduler()
    cluster.add_worker("a")
    cluster.wait_workers(1)
    path = _campaign(tmp_path, sigmas=(0.0, 0.5), seeds=2)
    root = tmp_path / "camp"
    drv = _driver(path, "--out", root, "--scheduler", cluster.address)
    _wait(lambda: (root / "points.parquet").is_file() or drv.poll() is not None, 300, "the first driver's start")
    for args in (["--resume", root], ["--out", root]):
        second = _driver(path, *args, "--scheduler", cluster.address)
        out, err = second.communicate(timeout=60)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert second.returncode == 2 and len(lines) == 1, err
        assert ("is in use: another dacdr sweep is running its campaign" in lines[0]
                if args[0] == "--resume" else "already exists and is not empty" in lines[0]), lines[0]
    assert drv.poll() is None                                     # the first is still going
    out, err = drv.communicate(timeout=600)
    assert drv.returncode == 0, err
    frame = load_campaign(root)
    assert len(frame) == 4 and set(frame["status"]) == {"ok"}
