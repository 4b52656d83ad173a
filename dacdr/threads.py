"""How many threads a run's compiled step takes: the measured crossover, and the cores free now.

The controllers' compiled step shares a period between threads (one of them steps the physics
first, then takes its share of the agents: :func:`controllers.kernels.advance_shared`).  On an
idle machine a second thread pays at every formation size measured (docs/performance.md: 16 %
at 5 followers, some 38 % at 50 and 100), but a thread that has no core of its own costs far
more than it gives: the team waits at every period's barrier for the thread the scheduler
left out (case 2 with two other busy processes on 2 cores: 2.55 s on 2 threads, 1.30 s on one).
So a run takes, unless told otherwise (``[experiment] threads``, ``dacdr run --threads``):

* as many threads as there are cores free when it starts (the cores this process may use less
  the other runnable tasks, counted from ``/proc/loadavg``'s running tasks over a few samples),
  at most numba's (``NUMBA_NUM_THREADS``) and at least one;
* one thread on a campaign's worker, whatever the file says (:func:`pinned`): a cluster runs a
  run per core.

Results do not depend on the count: the agents of a period are independent (tested).
"""

from __future__ import annotations

import os
import threading
import time
from contextlib import contextmanager

__all__ = ["free_cores", "choose", "check", "pinned", "for_run", "maximum"]

_local = threading.local()          # .pinned: the count a campaign's task fixed, on this thread


def maximum() -> int:
    """The most threads numba may run (``NUMBA_NUM_THREADS``, fixed when numba starts)."""
    import numba
    return int(numba.config.NUMBA_NUM_THREADS)


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):                   # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _running(loadavg: str = "/proc/loadavg") -> int | None:
    """The runnable tasks now (the 4th field's numerator), or None where it cannot be read."""
    try:
        with open(loadavg) as f:
            return int(f.read().split()[3].split("/")[0])
    except (OSError, ValueError, IndexError):
        return None


def _running_here(tasks: str = "/proc/self/task") -> int:
    """The threads of this process running now (state R: the one asking among them), at least 1."""
    n = 0
    try:
        names = os.listdir(tasks)
    except OSError:                                     # pragma: no cover - not Linux
        return 1
    for name in names:
        try:
            with open(os.path.join(tasks, name, "stat")) as f:
                n += f.read().rsplit(")", 1)[1].split()[0] == "R"
        except (OSError, IndexError):                   # a thread that ended meanwhile
            pass
    return max(1, n)


def free_cores(samples: int = 5, every: float = 0.01, loadavg: str = "/proc/loadavg") -> int:
    """The cores of this process's affinity that no other runnable task holds now: the cores
    less the median of ``samples`` counts of running tasks of other processes (this process's own
    threads are not counted: a thread of this process that started at import, running at that
    moment, made a run on an idle machine take one thread), at least 0.  Where the count cannot be read (not
    Linux), every core."""
    counts = []
    for i in range(samples):
        n = _running(loadavg)
        if n is None:
            return _cores()
        counts.append(n - _running_here())
        if i + 1 < samples:
            time.sleep(every)
    others = sorted(counts)[len(counts) // 2]
    return max(0, _cores() - max(0, others))


def check(n: int, key: str = "threads") -> int:
    """``n``, or ConfigError naming ``key`` unless it is 1 to :func:`maximum`."""
    from dacdr.errors import ConfigError
    top = maximum()
    if not 1 <= int(n) <= top:
        raise ConfigError(f"{key} should be 1 to {top} (numba's NUMBA_NUM_THREADS on this machine): got {n}")
    return int(n)


def choose(requested: int | None = None, free: int | None = None) -> int:
    """The threads a run takes: the count a campaign's task pinned (:func:`pinned`), else
    ``requested`` where given (:func:`check`), else the free cores (``free``: as counted already
    by :func:`free_cores`), 1 to :func:`maximum`."""
    if requested is not None:
        check(requested)
    pin = getattr(_local, "pinned", None)
    if pin is not None:
        return pin
    if requested is not None:
        return int(requested)
    return max(1, min(maximum(), free_cores() if free is None else free))


@contextmanager
def _numba_threads(n: int):
    import numba
    before = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield n
    finally:
        numba.set_num_threads(before)


@contextmanager
def pinned(n: int):
    """Runs on this thread take ``n`` threads, whatever their files or the free cores say
    (yields n): a campaign's task on a Dask worker."""
    before = getattr(_local, "pinned", None)
    _local.pinned = int(n)
    try:
        with _numba_threads(int(n)):
            yield int(n)
    finally:
        _local.pinned = before


@contextmanager
def for_run(requested: int | None = None):
    """numba's threads set for one run (:func:`choose`), restored after it; yields the count."""
    with _numba_threads(choose(requested)) as n:
        yield n
