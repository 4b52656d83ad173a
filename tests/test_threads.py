"""The threads a run takes: the cores free when it starts, what the file or --threads says, one on
a campaign's worker; the same results whatever the count."""

import os
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import PAPER, assert_run_refused
from dacdr import threads
from dacdr.config import load_experiment
from dacdr.overrides import parse_set
from dacdr.runner import simulate
from dacdr.assembly import build_setup
from dacdr.tomlio import load_toml

pytestmark = [pytest.mark.threads,      # these choose the threads of their runs themselves
              pytest.mark.xdist_group("threads")]   # the shared step compiled on one worker


def _spinners(n):
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    time.sleep(0.5)                       # running, not starting
    return procs


def test_busy_cores_are_not_free_and_a_run_then_takes_one_thread():
    cores = len(os.sched_getaffinity(0))
    procs = _spinners(cores)
    try:
        assert threads.free_cores() == 0
        assert threads.choose() == 1
        assert threads.choose(requested=threads.maximum()) == threads.maximum()   # told: as told
    finally:
        for p in procs:
            p.kill()
            p.wait()


def test_this_processs_own_running_threads_are_not_other_work(tmp_path):
    """A second thread of this process that computes (hashing, the GIL released) is running, but it
    is not another task: free_cores counts only what /proc/loadavg runs beyond this process's own
    running threads.  The loadavg given says two tasks run (these two threads), so every core is
    free; the same file with the thread stopped says one other task runs."""
    import hashlib
    import threading
    fake = tmp_path / "loadavg"
    fake.write_text("0.50 0.40 0.30 2/300 12345\n")
    data, stop = bytes(32 << 20), threading.Event()

    def spin():
        while not stop.is_set():
            hashlib.sha256(data).digest()
    worker = threading.Thread(target=spin)
    worker.start()
    time.sleep(0.1)
    try:
        assert threads.free_cores(loadavg=str(fake)) == len(os.sched_getaffinity(0))
    finally:
        stop.set()
        worker.join()
    assert threads.free_cores(loadavg=str(fake)) == len(os.sched_getaffinity(0)) - 1


def test_a_campaigns_pin_wins_over_the_file_and_is_undone():
    import numba
    before = numba.get_num_threads()
    with threads.pinned(1):
        assert threads.choose(requested=threads.maximum()) == 1 and numba.get_num_threads() == 1
    assert numba.get_num_threads() == before
    with pytest.raises(ValueError, match=r"threads should be 1 to \d+"):
        threads.choose(requested=0)


@pytest.mark.parametrize("value, match", [
    (0, r"experiment\.threads should be 1 to \d+ \(numba's NUMBA_NUM_THREADS on this machine\): got 0"),
    (10 ** 6, r"experiment\.threads should be 1 to \d+ .*got 1000000"),
    (1.5, r"experiment\.threads should be an integer: got a number \(1\.5\)"),
    ("2", r"experiment\.threads should be an integer: got a string"),
])
def test_threads_out_of_range_or_of_the_wrong_type_are_refused(tmp_path, capsys, value, match):
    doc = load_toml(PAPER / "case2.toml")
    doc["experiment"]["threads"] = value
    assert_run_refused(tmp_path, capsys, doc, match)


def test_the_cli_takes_threads_and_refuses_too_many(tmp_path):
    from dacdr.cli import main
    assert main(["run", "--no-figures", str(PAPER / "case2.toml"), "--threads", str(threads.maximum() + 1),
                 "--out", str(tmp_path / "r")]) == 2
    assert not (tmp_path / "r").exists()


@pytest.mark.skipif(threads.maximum() < 2, reason="numba runs one thread here")
def test_the_same_run_on_one_thread_and_on_two_bit_for_bit():
    runs = {}
    for n in (1, 2):
        exp = load_experiment(PAPER / "case2.toml", [parse_set(f"experiment.threads={n}"),
                                                      parse_set("experiment.duration=0.3")])
        out, info = simulate(build_setup(exp.resolve(plant="mujoco")))
        assert info["threads"] == n
        runs[n] = out
    assert runs[1].keys() == runs[2].keys()
    for key in runs[1]:
        np.testing.assert_array_equal(runs[1][key], runs[2][key], err_msg=key)
    assert np.abs(runs[1]["xi"]).max() > 1.0        # something moved
