"""Benchmark: what the campaign machinery (dacdr sweep on Dask) costs and gives, from one run.

Prints

* the overhead per run: ``--runs`` runs of the paper's case 2 (``--duration`` s on
  linear-sampled, one seed each) made one after the other by ``run_experiment`` in this process
  (what ``dacdr run`` does, without starting a process each time), against the same runs as a
  campaign, serially (``--workers 0``) and on a cluster of 1 worker (aim: at most 3 %),
* the parallel efficiency at 2 workers: the 1-worker campaign's time over twice the 2-worker
  campaign's (aim: at least 90 % on 2 cores), and the runs per hour at 2 workers,
* the workers' memory over a campaign of ``--memory-runs`` short runs on 2 workers: their
  resident sizes sampled as it goes (it should stay flat).

    python benchmarks/bench_campaign.py [--runs 12] [--duration 10] [--memory-runs 500]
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


def timed_campaign(path: Path, out: Path, workers: int) -> float:
    t0 = time.perf_counter()
    _, counts = run_campaign(path, out, workers=workers, progress=False)
    assert set(counts) == {"ok"}, counts
    return time.perf_counter() - t0


def memory_run(path: Path, out: Path) -> list[tuple[float, list[float]]]:
    """A campaign on a 2-worker cluster of our own, the workers' resident sizes (MB) sampled."""
    import distributed
    import psutil
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                       silence_logs=50, env={"NUMBA_NUM_THREADS": "1"})
    client = distributed.Client(cluster)
    samples, stop = [], threading.Event()
    t0 = time.perf_counter()

    def sample():
        while not stop.is_set():
            try:
                rss = client.run(lambda: psutil.Process().memory_info().rss / 2**20)
                samples.append((time.perf_counter() - t0, sorted(rss.values())))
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


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=12)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--memory-runs", type=int, default=500)
    args = ap.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="dacdr-bench-campaign-"))
    try:
        path = campaign_file(folder, args.runs, args.duration)
        c = load_campaign_file(path)
        warm_up(loads_experiment(c.runs()[0].toml, source=str(c.experiment_path)))   # compile before timing
        t_plain = plain(path, folder / "plain")
        t_serial = timed_campaign(path, folder / "serial", 0)
        t_one = timed_campaign(path, folder / "one", 1)
        t_two = timed_campaign(path, folder / "two", 2)
        n = args.runs
        print(f"{n} runs of case 2, {args.duration:g} s on linear-sampled:")
        print(f"  run_experiment one after the other: {t_plain:7.2f} s ({t_plain / n:.3f} s a run)")
        print(f"  campaign, serial:                   {t_serial:7.2f} s: overhead {100 * (t_serial / t_plain - 1):+.1f} %")
        print(f"  campaign, 1 worker:                 {t_one:7.2f} s: overhead {100 * (t_one / t_plain - 1):+.1f} % "
              "(cluster start included)")
        print(f"  campaign, 2 workers:                {t_two:7.2f} s: parallel efficiency {100 * t_one / (2 * t_two):.1f} %"
              f", {3600 * n / t_two:.0f} runs an hour")
        mem = campaign_file(folder, args.memory_runs, 0.2)
        samples = memory_run(mem, folder / "memory")
        if samples:
            first, last = [round(v) for v in samples[0][1]], [round(v) for v in samples[-1][1]]
            peak = max(max(s[1]) for s in samples)
            print(f"{args.memory_runs} runs of 0.2 s on 2 workers: worker memory {first} MB at {samples[0][0]:.0f} s, "
                  f"{last} MB at {samples[-1][0]:.0f} s (peak {peak:.0f} MB, {len(samples)} samples)")
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
