"""Benchmark: what the campaign machinery (dacdr sweep on Dask) costs and gives, from one run.

Prints

* the overhead per run: campaigns of ``--runs`` and of three times as many runs of the paper's
  case 2 (``--duration`` s on linear-sampled, one seed each), made one after the other by
  ``run_experiment`` in this process (what ``dacdr run`` does, without starting a process each
  time), and as campaigns, serially (``--workers 0``) and on clusters of 1 and 2 workers.  The
  cost of a run is the slope between the two sizes (what one more run adds), so that what a
  campaign pays once (starting the cluster, the warm-up run of each kind, the first table) is
  printed apart, as the intercept (aim: at most 3 % a run),
* the runs per hour of a serial campaign with its logs and with ``--keep summaries`` (which
  writes none),
* the parallel efficiency at 2 workers: the 1-worker campaign's cost a run over twice the
  2-worker campaign's (aim: at least 90 % on 2 cores), and the runs per hour at 2 workers,
* the workers' memory over a campaign of ``--memory-runs`` short runs on 2 workers: their
  resident sizes sampled as it goes, printed at each tenth of the campaign (it should stay flat).

    python benchmarks/bench_campaign.py [--runs 8] [--duration 10] [--memory-runs 500] [--memory-only]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import threading
import time
from pathlib import Path

from dacdr.campaigns.execute import run_campaign
from dacdr.campaigns.spec import load_campaign_file
from dacdr.config import loads_experiment
from dacdr.runner import run_experiment, warm_up


def campaign_file(folder: Path, runs: int, duration: float) -> Path:
    path = folder / f"bench-{runs}.toml"
    path.write_text(f"""[sweep]
experiment = "paper/case2"
seed = 0
seeds = {runs}
sampler = "grid"
[sweep.set]
"experiment.plant" = "linear-sampled"
"experiment.duration" = {duration!r}
[sweep.grid]
"protocol.sigma" = [0.5]
""")
    return path


def plain(path: Path, folder: Path) -> float:
    """The campaign's runs by run_experiment, one after the other, in this process (s)."""
    c = load_campaign_file(path)
    specs = c.runs()
    t0 = time.perf_counter()
    for r in specs:
        run_experiment(loads_experiment(r.toml, source=str(c.experiment_path)), folder / r.run_id, figures=False)
    return time.perf_counter() - t0


def timed_campaign(path: Path, out: Path, workers: int, keep: str = "logs") -> float:
    t0 = time.perf_counter()
    _, counts = run_campaign(path, out, workers=workers, keep=keep, progress=False)
    assert set(counts) == {"ok"}, counts
    return time.perf_counter() - t0


def memory_run(path: Path, out: Path, profiler: bool = True) -> list[tuple[float, list[float], int]]:
    """A campaign on a 2-worker cluster (Dask's statistical profiler on, as in a default
    ``dask worker``, or off, as in dacdr's own cluster), the workers' resident sizes (MB) and the
    results they hold sampled."""
    import distributed
    import psutil
    import dask
    with dask.config.set({"distributed.worker.profile.enabled": profiler}):    # the nannies pass it on
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                           silence_logs=50, env={"NUMBA_NUM_THREADS": "1"})
    client = distributed.Client(cluster)
    samples, stop = [], threading.Event()
    t0 = time.perf_counter()

    def sample():
        while not stop.is_set():
            try:
                rss = client.run(lambda: psutil.Process().memory_info().rss / 2**20)
                held = client.run(lambda dask_worker: len(dask_worker.data))
                samples.append((time.perf_counter() - t0, sorted(rss.values()), sum(held.values())))
            except Exception:                                  # a worker restarting
                pass
            stop.wait(2.0)
    th = threading.Thread(target=sample, daemon=True)
    th.start()
    try:
        run_campaign(path, out, scheduler=cluster.scheduler_address, progress=False)
    finally:
        stop.set()
        th.join()
        client.close()
        cluster.close()
    return samples


def _memory(folder: Path, n: int) -> None:
    """The memory line: the workers' resident MB at each tenth of a campaign of ``n`` short runs,
    with the results the workers hold (a task's result stays on its worker while a future of it
    is held)."""
    for profiler in (False, True):
        samples = memory_run(campaign_file(folder, n, 0.2), folder / f"memory-{profiler}", profiler=profiler)
        if not samples:
            continue
        picks = [samples[round(k * (len(samples) - 1) / 10)] for k in range(11)]
        trail = ", ".join(f"{t:.0f} s: {[round(v, 1) for v in rss]} ({held} held)" for t, rss, held in picks)
        busy = [s for s in samples if max(s[1]) > samples[0][1][0] + 30]          # the runs under way
        a, b = busy[len(busy) // 5], busy[-1]                                     # from a fifth of them on
        grew = (sum(b[1]) - sum(a[1])) * 1024 / (n * (b[0] - a[0]) / (b[0] - busy[0][0] + 1e-9))
        print(f"{n} runs of 0.2 s on 2 workers, Dask's profiler {'on (a default dask worker)' if profiler else 'off (dacdr' + chr(39) + 's own cluster)'}: "
              f"the workers' resident MB (results they hold): {trail}; {grew:+.1f} kB a run (both workers, from a fifth of "
              "the campaign on, its runs counted in proportion to the time)")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--memory-runs", type=int, default=500)
    ap.add_argument("--memory-only", action="store_true", help="only the workers' memory")
    args = ap.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="dacdr-bench-campaign-"))
    try:
        if args.memory_only:
            _memory(folder, args.memory_runs)
            return
        sizes = (args.runs, 3 * args.runs)
        paths = [campaign_file(folder, n, args.duration) for n in sizes]
        c = load_campaign_file(paths[0])
        warm_up(loads_experiment(c.runs()[0].toml, source=str(c.experiment_path)))   # compile before timing
        rows = {}
        for label, timer in (("run_experiment one after the other", lambda p, o: plain(p, o)),
                             ("campaign, serial (--workers 0)", lambda p, o: timed_campaign(p, o, 0)),
                             ("campaign, serial, --keep summaries", lambda p, o: timed_campaign(p, o, 0, "summaries")),
                             ("campaign, 1 worker", lambda p, o: timed_campaign(p, o, 1)),
                             ("campaign, 2 workers", lambda p, o: timed_campaign(p, o, 2))):
            t = [timer(p, folder / f"{''.join(c if c.isalnum() else '_' for c in label)}-{n}") for p, n in zip(paths, sizes)]
            per_run = (t[1] - t[0]) / (sizes[1] - sizes[0])
            rows[label] = (t, per_run, t[0] - sizes[0] * per_run)
        print(f"case 2, {args.duration:g} s on linear-sampled; campaigns of {sizes[0]} and {sizes[1]} runs:")
        base = rows["run_experiment one after the other"][1]
        for label, (t, per_run, fixed) in rows.items():
            extra = "" if per_run == base else f", overhead a run {100 * (per_run / base - 1):+.1f} %"
            print(f"  {label:38s} {t[0]:7.2f} s, {t[1]:7.2f} s: {per_run:.3f} s a run, {fixed:+6.2f} s once{extra}")
        logs, lean = rows["campaign, serial (--workers 0)"][1], rows["campaign, serial, --keep summaries"][1]
        print(f"  serially: {3600 / logs:.0f} runs an hour with their logs, {3600 / lean:.0f} with --keep summaries "
              f"(no log written): {logs / lean:.2f}x")
        one, two = rows["campaign, 1 worker"][1], rows["campaign, 2 workers"][1]
        print(f"  parallel efficiency at 2 workers: {100 * one / (2 * two):.1f} % ({3600 / two:.0f} runs an hour; "
              f"with what is paid once, {sizes[1]} runs: {100 * rows['campaign, 1 worker'][0][1] / (2 * rows['campaign, 2 workers'][0][1]):.1f} %)")
        _memory(folder, args.memory_runs)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
