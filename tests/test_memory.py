"""Memory that must not grow with the number of runs a process makes (a campaign's worker makes
thousands): what the run log's writer keeps, and the profiler of dacdr's own cluster.

Measured by ``benchmarks/bench_campaign.py --memory-only`` (each worker's resident memory over 500
runs) and by the soak (``benchmarks/soak.py``: one run's memory over its length)."""

import gc
import shutil
import tracemalloc

from dacdr.config import load_experiment
from dacdr.runner import run_experiment


def test_runs_one_after_the_other_keep_nothing_of_each_other(tmp_path, paper_dir):
    """Thirty logged runs of case 2 (0.2 s on linear-sampled) in one process, after ten to warm
    up: the Python objects they leave behind grow by less than 1 kB a run.  Each run's log made
    a context and JSON channels of its own, which the SDK keeps for the life of the process:
    1.8 kB a run of Python objects (and some 20 kB of resident memory) before the logs of a
    thread shared one context and its channels."""
    exp = load_experiment(paper_dir / "case2.toml")

    def one(i):
        out = run_experiment(exp, tmp_path / f"r{i}", duration=0.2, plant="linear-sampled", figures=False)
        shutil.rmtree(out)
    for i in range(10):
        one(i)
    gc.collect()
    tracemalloc.start(1)
    try:
        before = tracemalloc.get_traced_memory()[0]
        n = 30
        for i in range(10, 10 + n):
            one(i)
        gc.collect()
        grew = (tracemalloc.get_traced_memory()[0] - before) / n
    finally:
        tracemalloc.stop()
    assert grew < 1024, f"{grew:.0f} bytes a run"


def _profiler(dask_worker):
    import dask
    return dask.config.get("distributed.worker.profile.enabled"), "profile" in dask_worker.periodic_callbacks


def test_our_own_clusters_workers_run_no_profiler():
    """dacdr's LocalCluster turns Dask's statistical profiler off in its workers (it takes the GIL
    100 times a second and keeps an hour of profiles: some 20 kB of a worker's memory a run).
    An environment variable for it reached the workers too late to act (their dask is
    configured on import); the nannies pass the driver's configuration on."""
    from dacdr.campaigns.execute import _client
    client, end = _client(1, None)
    try:
        assert set(client.run(_profiler).values()) == {(False, False)}
    finally:
        end()
