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
from dacdr.errors import ConfigError, DacdrError, RunError, RunTimeout, StorageError
from dacdr.files import PARTIAL, not_written, writing, write_text
from dacdr.threads import pinned

__all__ = ["execute_run", "run_campaign", "CampaignDir", "ClusterLost", "ALLOWED_FAILURES"]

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


def read_done(cdir: CampaignDir, run_ids, records: dict) -> dict:
    """``records`` with the record of every run of ``run_ids`` finished on the disk that it has not
    (:func:`read_record`): what a resume starts from, and what a stopped driver's table holds."""
    for rid in run_ids:
        if rid not in records and (rec := read_record(cdir, rid)) is not None:
            records[rid] = rec
    return records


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
    with writing(cdir.attempts / run_id / attempt, "the attempt's record"):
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
    except StorageError:                                      # not the run's failure: the campaign stops
        shutil.rmtree(tmp, ignore_errors=True)
        raise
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
    if summary.get("interrupted"):     # Ctrl-C in a run of this process (a serial campaign): cut short, no result
        shutil.rmtree(tmp, ignore_errors=True)
        raise KeyboardInterrupt
    rec = {"run_id": run_id, "status": "diverged" if summary.get("diverged") else "ok", "error": summary.get("diverged"),
           "worker": worker, "threads": summary.get("threads"), "task_wall_s": time.perf_counter() - t0}
    try:
        with writing(out / "campaign.json", "the run's record"):
            (out / "campaign.json").write_text(json.dumps(rec, indent=2) + "\n")
        try:
            os.rename(out, cdir.runs / run_id)               # complete, or not there at all
        except OSError as exc:
            if not (cdir.runs / run_id).is_dir():           # not a second attempt that lost the race
                raise not_written(exc, cdir.runs / run_id, "the run into", verb="move") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rec["summary"] = summary
    return rec


# ----------------------------------------------------------------------------- the driver
def _check_dir(campaign, out: Path, resume: bool, keep: str | None = None) -> CampaignDir:
    """The directory a campaign may go into (nothing is written here); a resume given another
    ``keep`` than the campaign's runs keep (:func:`_header`) is refused."""
    cdir = CampaignDir(out)
    if resume:
        if not cdir.campaign.is_file():
            raise RunError(f"--resume {shown(out)}: no campaign.toml there (not a campaign directory, or one whose "
                           "start could not write it: start it again without --resume)")
        header = _header(cdir)
        stored = header.get("hash")
        if stored != campaign.hash:
            raise ConfigError(f"--resume {shown(out)}: the campaign changed since it started (hash {stored}, now "
                              f"{campaign.hash}: its file or its experiment's); start it in another directory")
        was = header.get("keep")
        if keep is not None and was is not None and keep != was:
            raise ConfigError(f"--resume {shown(out)} --keep {keep}: the campaign keeps {was} (it started with --keep "
                              f"{was}), and its runs would be kept two ways; leave --keep out, or give --keep {was}")
    elif out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise RunError(f"--out {shown(out)} already exists and is not empty; choose another directory or --resume it")
    return cdir


def _header(cdir: CampaignDir) -> dict:
    """What the comment lines opening ``campaign.toml`` say (``Campaign.to_toml``): its ``hash``,
    and ``keep``, what its runs keep (absent from a campaign started before it was written)."""
    out = {}
    for line in cdir.campaign.read_text().splitlines():
        if not line.startswith("#"):
            break
        key, eq, value = line.lstrip("# ").partition(" = ")
        if eq:
            out[key] = value.strip()
    return out



@contextmanager
def _driver_lock(cdir: CampaignDir, check):
    """Hold the campaign directory for this driver while the block runs (``fcntl.flock`` of the
    directory itself: no file is added): a second driver (another ``dacdr sweep`` of the same
    directory) is refused in one line.  The lock goes with the process (a killed driver holds
    nothing).  ``check()`` is made again under the lock (the directory may have changed since it
    was first looked at); a directory this call made is removed again when nothing was written
    into it."""
    import fcntl
    created = not cdir.root.exists()
    with writing(cdir.root, "the campaign directory", verb="create"):
        cdir.root.mkdir(parents=True, exist_ok=True)
        fd = os.open(cdir.root, os.O_RDONLY | os.O_DIRECTORY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunError(f"{shown(cdir.root)} is in use: another dacdr sweep is running its campaign; wait for it "
                           "to end, or give another --out") from None
        try:
            check()
            yield
        except BaseException:
            if created and not any(cdir.root.iterdir()):      # nothing written: nothing left
                shutil.rmtree(cdir.root, ignore_errors=True)
            raise
    finally:
        os.close(fd)


def _prepare(cdir: CampaignDir, campaign, runs, resume: bool, keep: str = "logs") -> None:
    """Make the directory; a new campaign's campaign.toml (with what its runs ``keep``) and
    points.parquet first of all (a resumed one's points where its start could not write them)."""
    from dacdr.campaigns.results import write_points
    if not resume:
        write_text(cdir.campaign, campaign.to_toml(keep))
    if not resume or not cdir.points.is_file():
        write_points(cdir.points, campaign, runs)
    with writing(cdir.root, "the campaign directory", verb="create"):
        for d in (cdir.runs, cdir.failed, cdir.attempts):
            d.mkdir(parents=True, exist_ok=True)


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
    """(a client, what ends it): of the cluster at ``scheduler`` (distributed's loggers quiet while
    it is used: :class:`_quiet_distributed`), or of a LocalCluster of ``workers`` one-thread
    processes of our own (closed, its scratch directory removed)."""
    import dask
    import distributed
    if scheduler:
        _refused(scheduler)
        try:
            client = distributed.Client(scheduler, timeout="5s")
        except (OSError, TimeoutError, TypeError, ValueError) as exc:     # (TypeError: tls:// without TLS set up)
            raise RunError(f"--scheduler {scheduler}: cannot reach the scheduler ({type(exc).__name__}: "
                           f"{str(exc).splitlines()[0] if str(exc) else 'no answer'})") from None
        quiet = _quiet_distributed()

        def end():
            client.close()
            quiet.close()
        return client, end
    dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES})
    scratch = tempfile.mkdtemp(prefix="dacdr-dask-")
    # no statistical profiler taking the GIL 100 times a second, and keeping an hour of profiles
    # (a worker's memory grew by some 30 kB a run with it: benchmarks/bench_campaign.py
    # --memory-only).  The nannies give their workers this process's configuration; an
    # environment variable would be read too late (the worker's dask is configured on import).
    with dask.config.set({"distributed.worker.profile.enabled": False,
                          "distributed.worker.multiprocessing-method": _start_method()}):
        cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                           dashboard_address=":0", silence_logs=50, local_directory=scratch,
                                           preload=[__name__],              # dask_setup: Ctrl-C left to us
                                           env=WORKER_ENV)
    client = distributed.Client(cluster)

    def end_local():
        client.close()
        cluster.close()
        shutil.rmtree(scratch, ignore_errors=True)
    return client, end_local


def _refused(scheduler: str) -> None:
    """RunError at once where the TCP address ``scheduler`` (``tcp://HOST:PORT`` or ``HOST:PORT``)
    refuses a connection or names no host: nothing listens there, so the client's retries until
    its timeout would only make the user wait for the same answer.  Other addresses, and a host
    that does not answer at all, are left to the client and its timeout."""
    import socket
    from urllib.parse import urlsplit
    if "://" in scheduler and not scheduler.startswith("tcp://"):
        return
    try:
        where = urlsplit(scheduler if "://" in scheduler else f"tcp://{scheduler}")
        host, port = where.hostname, where.port
    except ValueError:
        return
    if not host or port is None:
        return
    try:
        socket.create_connection((host, port), timeout=1.0).close()
    except (ConnectionRefusedError, socket.gaierror) as exc:
        why = f"nothing listens on {host}:{port}" if isinstance(exc, ConnectionRefusedError) else f"no host {host}"
        raise RunError(f"--scheduler {scheduler}: cannot reach the scheduler ({type(exc).__name__}: {why})") from None
    except OSError:
        return


#: what a campaign's own worker process has in its environment from its start: one thread for the
#: compiled step (numba reads it as it is imported), for OpenMP (not spinning) and for BLAS
WORKER_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "passive",
              "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

#: imported once by the fork server (:func:`_start_method`), which each worker of a campaign's own
#: cluster is forked from: what a run needs, so that no worker imports it again
FORKSERVER_PRELOAD = ["dacdr.campaigns.serve", "distributed", __name__, "dacdr.runner"]

_served = {}          # the environment the fork server was started in ("env"), where it was

#: variables of the environment that say what the process that set them is doing at the moment,
#: which no run reads: one that changed since the fork server started starts no worker afresh
#: (distributed's own mark of a nanny's parent; pytest's name of the test it is running, which
#: otherwise made every campaign of the suite but each worker's first spawn its workers)
_OF_THE_MOMENT = frozenset({"__DASK_PARENT_PID", "PYTEST_CURRENT_TEST"})


def _start_method() -> str:
    """How the workers of a campaign's own cluster start: forked from one server process that has
    imported what a run needs once (``forkserver``, :data:`FORKSERVER_PRELOAD`, started here the
    first time with :data:`WORKER_ENV` in its environment), instead of each a new interpreter that
    imports all of it itself (``spawn``: some 1 s of CPU a worker, and again for every worker
    restarted after a run killed it; docs/performance.md, Campaigns).  ``spawn`` where there is
    no fork server (not POSIX), or where this process's environment changed since the server
    started (a worker has the environment of the moment it starts, as a spawned one would)."""
    import multiprocessing
    from multiprocessing import forkserver

    import dask
    import distributed                                          # noqa: F401 - its configuration, read below
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return "spawn"                                          # pragma: no cover - not POSIX
    # and what a nanny sets in its own process before it starts a worker (distributed's
    # ``distributed.nanny.pre-spawn-environ``, and the one hash seed of every worker: in this
    # process, for a cluster of our own), which a forked worker has from the server's start
    env = {k: str(v) for k, v in (dask.config.get("distributed.nanny.pre-spawn-environ") or {}).items()}
    if env.get("PYTHONHASHSEED") in (None, "0"):
        env["PYTHONHASHSEED"] = "6640"                          # distributed's own choice
    env.update(WORKER_ENV)
    now = {k: v for k, v in os.environ.items() if k not in env and k not in _OF_THE_MOMENT}
    if _served.setdefault("env", now) != now:
        return "spawn"
    multiprocessing.get_context("forkserver").set_forkserver_preload(FORKSERVER_PRELOAD)
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        forkserver.ensure_running()     # started the first time (and again were it gone), else nothing
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return "forkserver"


def dask_setup(worker) -> None:
    """Run by each worker process of the campaign's own cluster as it starts (a preload): Ctrl-C at
    the terminal reaches every process of the command, the workers too, and the driver ends them
    itself (it closes the cluster), so a worker ignores it instead of printing its traceback."""
    import signal
    import threading
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


class _quiet_distributed:
    """distributed's loggers silenced in the driver while its client talks to a cluster given by
    ``--scheduler`` (a lost scheduler is one line of ours, not the client's reconnection
    tracebacks); ``close()`` gives them back their levels."""

    def __init__(self):
        import logging
        self._levels = {}
        for name in ("distributed", "distributed.client", "distributed.utils", "distributed.core"):
            lg = logging.getLogger(name)
            self._levels[name] = lg.level
            lg.setLevel(logging.CRITICAL + 1)

    def close(self):
        import logging
        for name, level in self._levels.items():
            logging.getLogger(name).setLevel(level)


@contextmanager
def _interrupts_kept():
    """Within it, Ctrl-C always reaches the driver: a KeyboardInterrupt that Python drops because
    the signal landed inside a garbage-collection callback (distributed runs one in the driver;
    Python reports its exception as "ignored" and goes on, and the campaign would run to its end)
    is raised again in the main thread, and not printed."""
    import signal
    import threading
    previous = sys.unraisablehook

    def hook(unraisable):
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            # the signal again, from another thread a moment later, the collection over (raised
            # here, in it, its handler would raise inside the callback again)
            threading.Timer(0.02, signal.raise_signal, (signal.SIGINT,)).start()
            return
        previous(unraisable)
    sys.unraisablehook = hook
    try:
        yield
    finally:
        sys.unraisablehook = previous


def _options(keep: str, workers: int | None, scheduler: str | None) -> str:
    """The options of ``dacdr sweep`` a campaign was started with, for the command that goes on with
    it: the same runs kept (a resume with its logs would mix runs with and without), on the same
    workers or cluster."""
    return ((" --keep summaries" if keep == "summaries" else "") + (f" --workers {workers}" if workers is not None
            else "") + (f" --scheduler {scheduler}" if scheduler else ""))


@_interrupts_kept()
def run_campaign(path, out=None, *, workers: int | None = None, scheduler: str | None = None, keep: str | None = None,
                 resume: bool = False, progress: bool = True) -> tuple[Path, dict]:
    """Run the campaign file ``path`` into ``out``; returns (the directory, counts by status).

    ``workers``: processes of a LocalCluster (default: as many as cores), 0: serially in this
    process; ``scheduler``: the address of an existing cluster instead; ``keep``: ``"logs"`` (the
    default) or ``"summaries"``, and for a resume what the campaign started with."""
    from dacdr.campaigns.spec import load_campaign_file
    campaign = load_campaign_file(path)
    if keep not in (None, "logs", "summaries"):
        raise ConfigError(f"--keep should be 'logs' or 'summaries': got {keep!r}")
    out = Path(out) if out is not None else Path("campaigns") / Path(path).stem
    runs = campaign.runs()                                   # every run checked before anything is written
    cdir = _check_dir(campaign, out, resume, keep)
    if keep is None:
        keep = (_header(cdir).get("keep") if resume else None) or "logs"
    unique = {}
    for r in runs:
        unique.setdefault(r.run_id, r)
    records: dict = {}
    client = end = None
    try:
        with _driver_lock(cdir, lambda: _check_dir(campaign, out, resume, keep)):
            if resume:
                records = read_done(cdir, unique, {})
            pending = [r for rid, r in unique.items() if rid not in records]
            if resume and not pending and progress:
                print(f"dacdr: --resume {shown(cdir.root)}: all {len(unique)} runs are done already; nothing to run",
                      file=sys.stderr)
            n_workers = (os.cpu_count() or 1) if workers is None else workers
            tasks = [{"dir": str(cdir.root), "run_id": r.run_id, "toml": r.toml,
                      "source": str(campaign.experiment_path), "keep": keep, "timeout": campaign.timeout}
                     for r in pending]
            if pending and (n_workers > 0 or scheduler):      # an unreachable scheduler: before writing
                client, end = _client(n_workers, scheduler)
            _drive(cdir, campaign, runs, unique, records, tasks, resume, client, progress, end, keep)   # ends the client
    except StorageError as exc:
        if not cdir.campaign.is_file():
            raise
        raise StorageError(f"{exc}; the campaign stopped with {_done(cdir, unique)} of {len(unique)} runs done: make "
                           f"room, then dacdr sweep {shown(path)} --resume {shown(cdir.root)}"
                           f"{_options(keep, workers, scheduler)}") from None
    except KeyboardInterrupt:
        if not cdir.campaign.is_file():
            raise
        raise KeyboardInterrupt(f"the campaign stopped with {_done(cdir, unique)} of {len(unique)} runs done: dacdr "
                                f"sweep {shown(path)} --resume {shown(cdir.root)}{_options(keep, workers, scheduler)} "
                                "goes on") from None
    except ClusterLost as exc:
        again = _options(keep, workers, None) + (" --scheduler ADDRESS (a new one)" if scheduler else "")
        raise ClusterLost(f"{exc}; the campaign stopped with {_done(cdir, unique)} of {len(unique)} runs done: start "
                          f"a cluster, then dacdr sweep {shown(path)} --resume {shown(cdir.root)}{again}") from None
    counts = {}
    for rec in records.values():
        counts[rec["status"]] = counts.get(rec["status"], 0) + 1
    return cdir.root, counts


def _done(cdir: CampaignDir, unique) -> int:
    """How many of the runs are done on disk (a run can finish after the driver stopped waiting
    for it: a resume takes it as it is)."""
    return sum(cdir.done(rid) for rid in unique)


def _last_table(cdir: CampaignDir, campaign, runs, unique, records, done: bool) -> None:
    """The table once the driver stops, finished (``done``) or not: the attempts left halfway
    removed (room for it), and the runs done on disk whose results the driver had not read yet (a
    stop, a full disk or a lost cluster, while other workers finished) in it too, as a resume
    reads them; a full disk is told here only where nothing else is on its way."""
    from dacdr.campaigns.results import write_results
    shutil.rmtree(cdir.tmp, ignore_errors=True)
    if cdir.runs.is_dir():
        read_done(cdir, unique, records)
        try:
            write_results(cdir.results, campaign, runs, records)
        except StorageError:
            if done:
                raise


def _drive(cdir: CampaignDir, campaign, runs, unique, records, tasks, resume, client, progress, end=None,
           keep: str = "logs") -> None:
    """The campaign's pending ``tasks`` run (serially without a client), ``records`` filled and
    the table rewritten as they finish, under the driver's lock; ``end`` (ends the client and its
    cluster) is called however it ends, before the last table is written."""
    from dacdr.campaigns.results import write_results
    bar = None
    done = False
    try:
        _prepare(cdir, campaign, runs, resume, keep)
        write_results(cdir.results, campaign, runs, records)
        bar = _Bar(len(unique), len(records), enabled=progress)
        if tasks:
            _warm_up(campaign, [unique[t["run_id"]] for t in tasks])
        if tasks and client is None:
            for task in tasks:
                bar.running(1)
                rec = execute_run(task)
                records[rec["run_id"]] = rec
                bar.finished(rec)
                write_results(cdir.results, campaign, runs, records)
        elif tasks:
            _distributed(client, tasks, cdir, campaign, runs, records, bar)
        done = True
    finally:
        if bar is not None:
            bar.close()
        try:
            if end is not None:
                end()                      # the cluster's own workers gone: a run still writing would hold the disk
        finally:
            _last_table(cdir, campaign, runs, unique, records, done)
    for stale in cdir.root.glob(PARTIAL):                  # a table a killed driver was writing
        if stale.is_file():
            stale.unlink(missing_ok=True)
    counts = {}
    for rec in records.values():
        counts[rec["status"]] = counts.get(rec["status"], 0) + 1
    attempts = sum(len(list(d.iterdir())) for d in cdir.attempts.iterdir())
    write_text(cdir.root / "campaign.json", json.dumps({"runs": len(runs), "unique_runs": len(unique),
                                                            "attempts": attempts, "status": counts}, indent=2) + "\n")


class ClusterLost(RunError):
    """The driver lost its scheduler mid-campaign (killed, its machine gone): the runs not done are
    not failed rows; the campaign stops and ``--resume`` on a new cluster completes it."""


def _distributed(client, tasks, cdir, campaign, runs, records, bar) -> None:
    """The tasks on the cluster, each record kept and the table rewritten as it returns.  A run
    that raised or was killed too often is a failed row; a full disk (StorageError) or a lost
    scheduler (:class:`ClusterLost`) stops the campaign."""
    from concurrent.futures import CancelledError

    from distributed import as_completed
    from distributed.comm.core import CommClosedError
    from distributed.scheduler import KilledWorker

    from dacdr.campaigns.results import write_results
    n_w = max(1, len(client.scheduler_info()["workers"]))
    bar.say(f"dacdr: {len(tasks)} runs on {n_w} workers" + (f"; dashboard {client.dashboard_link}"
                                                           if client.dashboard_link else ""))
    # A task's result stays in its worker's memory while a future of it is held: each future is
    # dropped once its record is read (held, 500 runs' records took 12 MB a worker).
    pending = {}
    for t in tasks:
        fut = client.submit(execute_run, t, key=f"dacdr-run-{t['run_id']}", pure=False, retries=0)
        pending[fut.key] = (fut, t)
    done = as_completed([f for f, _ in pending.values()])
    left = len(tasks)
    bar.running(min(left, n_w))
    for fut in done:
        t = pending.pop(fut.key)[1]
        try:
            rec = fut.result()
        except StorageError:                                  # a full disk: every other run would meet it too
            client.cancel([f for f, _ in pending.values()])
            raise
        except KilledWorker:
            rec = read_record(cdir, t["run_id"]) or _fail(
                cdir, t["run_id"], "failed", f"the run killed its worker {ALLOWED_FAILURES + 1} times "
                                             f"(attempts: {len(list((cdir.attempts / t['run_id']).iterdir()))})", "-", 0.0)
        except (CancelledError, CommClosedError, OSError) as exc:      # the cluster lost: not the run's failure
            why = f"{type(exc).__name__}: {exc}".splitlines()[0]
            raise ClusterLost(f"the scheduler {client.scheduler.address} went away ({why})") from None
        except Exception as exc:
            rec = _fail(cdir, t["run_id"], "failed", f"{type(exc).__name__}: {exc}".splitlines()[0], "-", 0.0)
        fut.release()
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
