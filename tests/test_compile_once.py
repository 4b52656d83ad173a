"""Processes sharing numba's cache compile a function once (controllers/numba_cache.py,
``compile_once`` and ``one_compiler``): the others wait for the first and read it from the cache;
a process that dies holding the lock lets it go."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="flock is POSIX")

#: a cached function of some compiling (numba's loops, a closure of helpers), in a module of its own
_MODULE = textwrap.dedent('''
    import numpy as np
    from numba import njit

    @njit(cache=True)
    def work(a, b):
        out = np.zeros((a.shape[0], b.shape[1]))
        for i in range(a.shape[0]):
            for j in range(b.shape[1]):
                s = 0.0
                for k in range(a.shape[1]):
                    s += np.sin(a[i, k]) * np.cos(b[k, j]) + np.tanh(a[i, k] * b[k, j])
                out[i, j] = s
        return np.linalg.norm(out) + np.sum(np.exp(-out ** 2))
''')

#: a process that waits for its peers (files ``go.*``) and then compiles ``work`` through
#: abi.entry, saying which functions numba compiled (its compile events) and the result
_PROCESS = textwrap.dedent(r'''
    import json, os, sys, time
    import controllers                       # numba's cache folder: NUMBA_CACHE_DIR's
    from numba.core import event
    import numpy as np
    from controllers.abi import entry
    compiled, depth = [], [0]
    class Counted(event.Listener):              # the functions compiled, not what they call
        def on_start(self, ev):
            if not depth[0]:
                compiled.append(ev.data["dispatcher"].py_func.__qualname__)
            depth[0] += 1
        def on_end(self, ev):
            depth[0] -= 1
    event.register("numba:compile", Counted())
    sys.path.insert(0, sys.argv[1])
    import shared_work
    me, peers = sys.argv[2], int(sys.argv[3])
    open(os.path.join(sys.argv[1], f"go.{me}"), "w").close()
    while len([f for f in os.listdir(sys.argv[1]) if f.startswith("go.")]) < peers:
        time.sleep(0.005)
    a = np.linspace(0.0, 1.0, 12).reshape(3, 4)
    fn = entry(shared_work.work, a, a.T.copy())
    print(json.dumps({"compiled": compiled, "value": fn(a, a.T.copy())}))
''')


def _env(tmp_path):
    from conftest import ROOT
    return dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"), PYTHONPATH=str(ROOT))


def test_processes_started_together_on_an_empty_cache_compile_a_function_once(tmp_path):
    """Two processes started together on one empty numba cache, each typing the same cached
    function at the same moment (abi.entry): numba compiles it in one of them (its compile
    events), the other reads it from the cache, and both compute the same number, which is the
    function's own in plain Python."""
    lab = tmp_path / "lab"
    lab.mkdir()
    (lab / "shared_work.py").write_text(_MODULE)
    procs = [subprocess.Popen([sys.executable, "-c", _PROCESS, str(lab), str(i), "2"], env=_env(tmp_path),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]
    said = []
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-3000:]
        said.append(json.loads(out.strip().splitlines()[-1]))
    assert sorted(len(s["compiled"]) for s in said) == [0, 1], said
    assert [s["compiled"] for s in said if s["compiled"]] == [["work"]]
    import numpy as np
    sys.path.insert(0, str(lab))
    try:
        import shared_work
        a = np.linspace(0.0, 1.0, 12).reshape(3, 4)
        want = shared_work.work.py_func(a, a.T.copy())
    finally:
        sys.path.remove(str(lab))
        sys.modules.pop("shared_work", None)
    assert all(s["value"] == pytest.approx(want, rel=1e-12) for s in said), (said, want)


_HOLDER = textwrap.dedent(r'''
    import sys, time
    import controllers
    from controllers.numba_cache import one_compiler
    with one_compiler("the function", "its signature"):
        print("held", flush=True)
        time.sleep(600)
''')

_WAITER = textwrap.dedent(r'''
    import sys, time
    import controllers
    from controllers.numba_cache import one_compiler
    t = time.monotonic()
    with one_compiler("the function", "its signature", timeout=float(sys.argv[1])):
        print(time.monotonic() - t, flush=True)
''')


def test_a_process_killed_holding_the_lock_lets_it_go(tmp_path):
    """While a process holds the lock on a function, another waits for it (up to its timeout,
    then it compiles alone); once the holder is killed (SIGKILL: no clean-up of its own), the
    lock is free at once."""
    env = _env(tmp_path)
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER], env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        waited = subprocess.run([sys.executable, "-c", _WAITER, "1.0"], env=env, capture_output=True, text=True,
                                timeout=120)
        assert waited.returncode == 0, waited.stderr[-2000:]
        assert float(waited.stdout) >= 1.0                 # it waited its timeout out, then went on
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=60)
        t = time.monotonic()
        waited = subprocess.run([sys.executable, "-c", _WAITER, "300"], env=env, capture_output=True, text=True,
                                timeout=120)
        assert waited.returncode == 0, waited.stderr[-2000:]
        assert float(waited.stdout) < 1.0 and time.monotonic() - t < 60
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait()
