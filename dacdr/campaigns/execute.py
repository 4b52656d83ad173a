"""Running a campaign on Dask distributed: at least once, losing nothing, resumable.

A campaign directory holds

* ``campaign.toml``: the resolved campaign and its hash (``--resume`` refuses another),
* ``points.parquet``: every run's id, point, replicate, seed and swept values, written before
  anything runs,
* ``runs/<run_id>/``: ordinary run directories (``--keep summaries``: only ``summary.json`` and
  ``config.resolved.toml``, the run writing no log), each with ``campaign.json`` (status, worker, wall time of the task);
  an attempt runs under ``runs/.tmp/<run_id>-<attempt>/`` and is renamed into place when complete,
  so a run killed halfway leaves nothing that looks done, and a second attempt of a run already
  done returns the first's result,
* ``failed/<run_id>.json``: runs that raised, timed out or killed their worker again and again,
* ``attempts/<run_id>/<attempt>``: one file per attempt, the record of what ran (a run can run
  more than once: Dask's execution is at least once),
* ``results.parquet``: one row per run (:func:`dacdr.campaigns.results.table`), rewritten
  atomically (written under a temporary name and renamed) as runs finish.

Each run is a task of its own (``pure=False`` and a key of its run id: Dask merges identical
calls otherwise).  A task that raises is a ``failed`` row with its one-line error, not retried;
a worker that dies (killed, or killed by its run) is restarted by its nanny and the task runs
again elsewhere, up to ``distributed.scheduler.allowed-failures`` deaths (2 here: 3 attempts)
before it is a ``failed`` row.  A run longer than ``[sweep] timeout`` s of wall time stops at
its next log sample (``timeout`` row).  Before fanning out, the driver runs one short run of each
kind the campaign has, so that numba's cache (``controllers.numba_cache``) is filled once and the
workers only read it: numba's cache is not safe when processes compile the same function at once.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

from dacdr.assets import shown
from dacdr.errors import ConfigError, DacdrError, RunError, RunTimeout
from dacdr.files import PARTIAL, write_text
from dacdr.threads import pinned

__all__ = ["execute_run", "run_campaign", "CampaignDir", "ALLOWED_FAILURES"]

#: worker deaths a run may be involved in before it is a failed row (Dask's allowed-failures)
ALLOWED_FAILURES = 2


class CampaignDir:
    """The paths of a campaign directory."""

    def __init__(self, root):
        self.root = Path(root)
        self.campaign = self.root / "campaign.toml"
        self.points = self.root / "points.parquet"
        self.results = self.root / "results.parquet"
        self.runs = self.root / "runs"
        self.tmp = self.runs / ".tmp"
        self.failed = self.root / "failed"
        self.attempts = self.root / "attempts"

    def done(self, run_id: str) -> bool:
        return (self.runs / run_id).is_dir() or (self.failed / f"{run_id}.json").is_file()


def _worker_name() -> str:
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        return "serial"


@contextmanager
def _threads_of(worker: str):
    """On a Dask worker, of our cluster or of one given by ``--scheduler``, a run takes one thread
    whatever its file says (a cluster runs a run per core: a second thread would spin beside
    another run's); in a serial campaign the run chooses its own (:mod:`dacdr.threads`)."""
    if worker == "serial":
        yield
    else:
        with pinned(1):
            yield


def read_record(cdir: CampaignDir, run_id: str) -> dict | None:
    """The record of a finished run (None where it has none yet)."""
    final = cdir.runs / run_id
    if (final / "campaign.json").is_file():
        rec = json.loads((final / "campaign.json").read_text())
        rec["summary"] = json.loads((final / "summary.json").read_text())
        return rec
    failed = cdir.failed / f"{run_id}.json"
    if failed.is_file():
        return json.loads(failed.read_text())
    return None


def _fail(cdir: CampaignDir, run_id: str, status: str, error: str, worker: str, wall: float) -> dict:
    rec = {"run_id": run_id, "status": status, "error": error, "worker": worker, "task_wall_s": wall}
    write_text(cdir.failed / f"{run_id}.json", json.dumps(rec, indent=2) + "\n")
    return rec


def execute_run(task: dict) -> dict:
    """Run one run of a campaign (in a worker, or in-process); returns its record.

    ``task``: ``dir`` (the campaign directory), ``run_id``, ``toml`` (the resolved experiment),
    ``source`` (the experiment file it came from), ``keep`` ("logs" or "summaries"),
    ``timeout`` (s or None).  Idempotent: a run already finished returns its record."""
    from dacdr.config import loads_experiment
    from dacdr.runner import run_experiment
    cdir, run_id = CampaignDir(task["dir"]), task["run_id"]
    worker = _worker_name()
    attempt = uuid.uuid4().hex[:12]
    (cdir.attempts / run_id).mkdir(parents=True, exist_ok=True)
    (cdir.attempts / run_id / attempt).write_text(worker + "\n")
    done = read_record(cdir, run_id)
    if done is not None:
        return done
    tmp = cdir.tmp / f"{run_id}-{attempt}"
    t0 = time.perf_counter()
    try:
        exp = loads_experiment(task["toml"], source=task["source"])
        with _threads_of(worker):
            out = run_experiment(exp, tmp / "run", figures=False, timeout=task["timeout"], log=task["keep"] == "logs")
    except RunTimeout as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        return _fail(cdir, run_id, "timeout", str(exc), worker, time.perf_counter() - t0)
    except DacdrError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        return _fail(cdir, run_id, "failed", str(exc), worker, time.perf_counter() - t0)
    except Exception as exc:                                  # a protocol of your own that raises, a bug
        shutil.rmtree(tmp, ignore_errors=True)
        line = f"{type(exc).__name__}: {exc}".splitlines()[0]
        return _fail(cdir, run_id, "failed", line, worker, time.perf_counter() - t0)
    summary = json.loads((out / "summary.json").read_text())
    rec = {"run_id": run_id, "status": "diverged" if summary.get("diverged") else "ok", "error": summary.get("diverged"),
           "worker": worker, "threads": summary.get("threads"), "task_wall_s": time.perf_counter() - t0}
    (out / "campaign.json").write_text(json.dumps(rec, indent=2) + "\n")
    try:
        os.rename(out, cdir.runs / run_id)                   # complete, or not there at all
    except OSError:
        if not (cdir.runs / run_id).is_dir():               # not a second attempt that lost the race
            raise
    shutil.rmtree(tmp, ignore_errors=True)
    rec["summary"] = summary
    return rec


# ----------------------------------------------------------------------------- the driver
def _check_dir(campaign, out: Path, resume: bool) -> CampaignDir:
    """The directory a campaign may go into (nothing is written here)."""
    cdir = CampaignDir(out)
    if resume:
        if not cdir.campaign.is_file():
            raise RunError(f"--resume {shown(out)}: no campaign.toml there (not a campaign directory)")
        stored = cdir.campaign.read_text().splitlines()[1].removeprefix("# hash = ").strip()
        if stored != campaign.hash:
            raise ConfigError(f"--resume {shown(out)}: the campaign changed since it started (hash {stored}, now "
                              f"{campaign.hash}: its file or its experiment's); start it in another directory")
    elif out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise RunError(f"--out {shown(out)} already exists and is not empty; choose another directory or --resume it")
    return cdir


def _prepare(cdir: CampaignDir, campaign, runs, resume: bool) -> None:
    """Make the directory; a new campaign's campaign.toml and points.parquet first of all."""
    from dacdr.campaigns.results import write_points
    try:
        for d in (cdir.root, cdir.runs, cdir.failed, cdir.attempts):
            d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunError(f"cannot create the campaign directory {shown(cdir.root)}: {exc.strerror}") from None
    if not resume:
        write_text(cdir.campaign, campaign.to_toml())
        write_points(cdir.points, campaign, runs)


def _warm_up(campaign, runs) -> None:
    """One short run of each kind (plant, protocol, with or without real conditions) in this
    process, so that numba's cache holds every compiled function (the protocol's own too) before
    workers start."""
    from dacdr.config import loads_experiment
    from dacdr.runner import warm_up
    kinds = {}
    for r in runs:
        exp = loads_experiment(r.toml, source=str(campaign.experiment_path))
        p = exp.protocol
        key = (exp.experiment.plant, p.cls or p.kind, p.observer, exp.conditions.ideal,
               exp.conditions.thrusters is not None, p.protocol.message_size(exp.dims(), p.params))
        kinds.setdefault(key, exp)
    for exp in kinds.values():
        try:
            warm_up(exp)
        except DacdrError:                                   # the run itself will say so
            pass


def _client(workers: int, scheduler: str | None):
    import dask
    import distributed
    if scheduler:
        try:
            return distributed.Client(scheduler, timeout="5s"), None
        except (OSError, TimeoutError) as exc:
            raise RunError(f"--scheduler {scheduler}: cannot reach the scheduler ({type(exc).__name__}: "
                           f"{str(exc).splitlines()[0] if str(exc) else 'no answer'})") from None
    dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES})
    scratch = tempfile.mkdtemp(prefix="dacdr-dask-")
    cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=":0", silence_logs=50, local_directory=scratch,
                                       env={"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "passive",
                                            "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                                            # no statistical profiler taking the GIL 100 times a second
                                            "DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False"})
    client = distributed.Client(cluster)
    return client, (cluster, scratch)


def run_campaign(path, out=None, *, workers: int | None = None, scheduler: str | None = None, keep: str = "logs",
                 resume: bool = False, progress: bool = True) -> tuple[Path, dict]:
    """Run the campaign file ``path`` into ``out``; returns (the directory, counts by status).

    ``workers``: processes of a LocalCluster (default: as many as cores), 0: serially in this
    process; ``scheduler``: the address of an existing cluster instead."""
    from dacdr.campaigns.results import write_results
    from dacdr.campaigns.spec import load_campaign_file
    campaign = load_campaign_file(path)
    if keep not in ("logs", "summaries"):
        raise ConfigError(f"--keep should be 'logs' or 'summaries': got {keep!r}")
    out = Path(out) if out is not None else Path("campaigns") / Path(path).stem
    runs = campaign.runs()                                   # every run checked before anything is written
    cdir = _check_dir(campaign, out, resume)
    unique = {}
    for r in runs:
        unique.setdefault(r.run_id, r)
    records = {rid: rec for rid in unique if (rec := read_record(cdir, rid)) is not None} if resume else {}
    pending = [r for rid, r in unique.items() if rid not in records]
    n_workers = (os.cpu_count() or 1) if workers is None else workers
    distributed = bool(pending) and (n_workers > 0 or scheduler)
    client, local = _client(n_workers, scheduler) if distributed else (None, None)   # an unreachable one: before writing
    tasks = [{"dir": str(cdir.root), "run_id": r.run_id, "toml": r.toml, "source": str(campaign.experiment_path),
              "keep": keep, "timeout": campaign.timeout} for r in pending]
    bar = None
    try:
        _prepare(cdir, campaign, runs, resume)
        write_results(cdir.results, campaign, runs, records)
        bar = _Bar(len(unique), len(records), enabled=progress)
        if pending:
            _warm_up(campaign, pending)
        if pending and not distributed:
            for task in tasks:
                bar.running(1)
                rec = execute_run(task)
                records[rec["run_id"]] = rec
                bar.finished(rec)
                write_results(cdir.results, campaign, runs, records)
        elif pending:
            _distributed(client, tasks, cdir, campaign, runs, records, bar)
    finally:
        if bar is not None:
            bar.close()
        if client is not None:
            client.close()
        if local is not None:
            local[0].close()
            shutil.rmtree(local[1], ignore_errors=True)
        if cdir.root.is_dir():
            write_results(cdir.results, campaign, runs, records)
    shutil.rmtree(cdir.tmp, ignore_errors=True)
    for stale in cdir.root.glob(PARTIAL):                  # a table a killed driver was writing
        if stale.is_file():
            stale.unlink(missing_ok=True)
    counts = {}
    for rec in records.values():
        counts[rec["status"]] = counts.get(rec["status"], 0) + 1
    attempts = sum(len(list(d.iterdir())) for d in cdir.attempts.iterdir())
    write_text(cdir.root / "campaign.json", json.dumps({"runs": len(runs), "unique_runs": len(unique),
                                                            "attempts": attempts, "status": counts}, indent=2) + "\n")
    return cdir.root, counts


def _distributed(client, tasks, cdir, campaign, runs, records, bar) -> None:
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    from dacdr.campaigns.results import write_results
    n_w = max(1, len(client.scheduler_info()["workers"]))
    bar.say(f"dacdr: {len(tasks)} runs on {n_w} workers" + (f"; dashboard {client.dashboard_link}"
                                                           if client.dashboard_link else ""))
    futures = [client.submit(execute_run, t, key=f"dacdr-run-{t['run_id']}", pure=False, retries=0) for t in tasks]
    by_key = {f.key: t for f, t in zip(futures, tasks)}
    left = len(tasks)
    bar.running(min(left, n_w))
    for fut in as_completed(futures):
        t = by_key[fut.key]
        try:
            rec = fut.result()
        except KilledWorker:
            rec = read_record(cdir, t["run_id"]) or _fail(
                cdir, t["run_id"], "failed", f"the run killed its worker {ALLOWED_FAILURES + 1} times "
                                             f"(attempts: {len(list((cdir.attempts / t['run_id']).iterdir()))})", "-", 0.0)
        except Exception as exc:
            rec = _fail(cdir, t["run_id"], "failed", f"{type(exc).__name__}: {exc}".splitlines()[0], "-", 0.0)
        records[rec["run_id"]] = rec
        left -= 1
        bar.running(min(left, n_w))
        bar.finished(rec)
        write_results(cdir.results, campaign, runs, records)


class _Bar:
    """The campaign's progress: done, failed, running, ETA (tqdm, on a terminal)."""

    def __init__(self, total: int, done: int, *, enabled: bool):
        self.enabled = enabled and sys.stderr.isatty()
        self.failed = 0
        self._running = 0
        self._bar = None
        if self.enabled:
            from tqdm import tqdm
            self._bar = tqdm(total=total, initial=done, unit="run", file=sys.stderr, dynamic_ncols=True)

    def say(self, line: str) -> None:
        if self._bar is not None:
            self._bar.write(line, file=sys.stderr)
        elif self.enabled:
            print(line, file=sys.stderr)

    def running(self, n: int) -> None:
        self._running = n
        self._show()

    def finished(self, rec: dict) -> None:
        if rec["status"] in ("failed", "timeout"):
            self.failed += 1
        if self._bar is not None:
            self._bar.update(1)
        self._show()

    def _show(self) -> None:
        if self._bar is not None:
            self._bar.set_postfix_str(f"failed {self.failed}, running {self._running}")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
