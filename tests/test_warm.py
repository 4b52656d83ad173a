"""Compiling ahead (dacdr/warm.py): the loop typed without the protocol is the loop a run takes,
``dacdr warm`` makes it ready, and a run on a cold cache reads what the process beside it compiled
instead of compiling it again, with the same results."""

import json
import os
import shlex
import subprocess
import sys

import numpy as np
import pytest
from numba import typeof

from conftest import ROOT
from controllers.numba_cache import READY
from controllers import AgentController
from controllers.agent import LoopTypes
from dacdr.assembly import build_setup
from dacdr.cli import main
from dacdr.config import load_experiment

pytestmark = pytest.mark.xdist_group("warm")


def _setup(name):
    return build_setup(load_experiment(ROOT / "experiments" / name).resolve())


@pytest.mark.threads
@pytest.mark.parametrize("name", ["paper/case1.toml", "paper/case2.toml", "literature/li2015.toml"])
def test_the_loop_types_are_the_controllers_types(name):
    """What a compile ahead types the loop with (LoopTypes) has the types of the controllers a run
    builds (AgentController), on one thread and on two, for a protocol without linear states
    (static), one with them (adaptive, its filter z) and a protocol of your own; and nothing of
    the protocol is behind it."""
    from dacdr import threads
    setup = _setup(name)
    pr = setup.protocol
    real = AgentController(pr, np.zeros((pr.k, pr.p)), setup.graph.in_degree)
    ahead = LoopTypes(pr)
    for n, field in ((1, None), (2, 2)):                     # one thread: the serial step (threads None)
        with threads.pinned(n):
            assert typeof(ahead.stepper(0.01)) == typeof(real.stepper(0.01))
            assert ahead.stepper(0.01).threads == field and real.stepper(0.01).threads == field
    assert typeof(ahead.q) == typeof(real.q) and typeof(ahead.deg) == typeof(real.deg)
    assert ahead.stepper(0.01).kernel.fn_r == 0 and ahead.stepper(0.01).kernel.fn_c == 0
    assert real.stepper(0.01).kernel.fn_r != 0


_COUNTED = r"""
import json, sys
from numba.core import event
compiled = []
class Counted(event.Listener):
    def on_start(self, ev):
        d = ev.data.get("dispatcher")
        compiled.append(d.py_func.__qualname__ if d else "?")
    def on_end(self, ev):
        pass
event.register("numba:compile", Counted())
from dacdr.cli import main
code = main(sys.argv[1:])
# a protocol's C functions (numba cfuncs, its equations inlined) send no such event: one that was not
# read from the cache was compiled
compiled += [fn for name, mod in sorted(sys.modules.items()) if name.startswith("dacdr_glue_")
             for fn in ("protocol_real", "protocol_complex") if getattr(mod, fn).cache_hits == 0]
print(json.dumps({"code": code, "compiled": compiled}))
"""


def test_a_cold_run_steps_from_python_while_the_loop_compiles_beside_it(tmp_path):
    """``dacdr run`` on an empty numba cache starts ``dacdr warm --beside`` beside itself, which
    compiles the controllers' row step and what stepping a period from Python calls but the plant's
    own, says so, and then compiles the loop of whole periods; the run meanwhile compiles its
    protocol's equations, their linear matrices, the plant's steps and the force callback, and
    nothing of the other's (numba's compile events in the run's process), steps every period from
    Python on one thread, and waits for that process at its end.  The marker then says the
    experiment is ready: the next run starts nothing, compiles nothing at all, and runs its periods
    in the compiled loop.  Both runs' numbers, and their logged states, are bit for bit those of a
    run that compiled everything itself."""
    from dacdr.runlog import load_run
    cache = tmp_path / "numba"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), DACDR_WARM="1")
    args = ["run", "--no-figures", "paper/case2", "--duration", "0.3"]
    here = tmp_path / "elsewhere"                  # a user's folder, not the checkout
    here.mkdir()
    # a second core free, whatever the suite's other worker does
    free = "import dacdr.threads; dacdr.threads.free_cores = lambda *a, **k: 2\n"
    said = {}
    for name in ("first", "next"):
        done = subprocess.run([sys.executable, "-c", free + _COUNTED, *args, "--out", str(tmp_path / name)], cwd=here,
                              env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-3000:]
        said[name] = json.loads(done.stdout.strip().splitlines()[-1])
        assert said[name]["code"] == 0
        if name == "first":
            logs = list(cache.glob("*/warm/*.log"))
            assert len(logs) == 1, logs
            text = logs[0].read_text()
            assert READY in text and "row step and the steps of a period from Python" in text, text
            assert "the loop of whole periods on 2 threads" in text, text
            assert logs[0].with_suffix("").exists()                   # the marker: the next run starts nothing
    own = set(said["first"]["compiled"])
    # the protocol's C functions (its equations inlined), their linear matrices, the plant's steps, the force
    # callback (with what it calls)
    assert {"protocol_real", "protocol_complex", "linear_matrix", "gather_states", "command_thrust",
            "max_tilt", "csr_product", "_apply_linear"} <= own, own
    beside = {"advance_rows", "advance_serial", "run_periods"}
    assert not own & beside, own & beside
    assert said["next"]["compiled"] == [], said["next"]
    assert main([*args, "--out", str(tmp_path / "alone")]) == 0           # this process (DACDR_WARM=0), everything
    runs = {d: json.loads((tmp_path / d / "summary.json").read_text()) for d in ("first", "next", "alone")}
    assert runs["first"]["compiled_periods"] == 0 and runs["first"]["threads"] == 1
    assert runs["next"]["compiled_periods"] > 250 and runs["next"]["threads"] == 2
    for d in ("first", "next"):
        for key in ("final_error", "peak_control", "max_attitude_error_rad", "controller_split_periods"):
            assert runs[d][key] == runs["alone"][key], (d, key)
        np.testing.assert_array_equal(load_run(tmp_path / d).x, load_run(tmp_path / "alone").x)


def test_a_run_takes_the_loop_once_the_process_compiling_it_beside_has_ended(paper_dir, monkeypatch):
    """A run with a process recorded as compiling ahead of it (a real one: it says READY, then
    ends when the run's progress passes t = 1 s) steps its periods from Python until that
    process has ended with exit code 0, then takes the loop of whole periods on the threads that
    process compiled it for, from the next log sample: some of the run's periods compiled, none
    before t = 1 s, and the run bit for bit that of the loop from its start.  A process that
    ends with another code leaves the run stepping from Python to its end, and so does one that
    compiled the loop for two threads where one core is free."""
    from controllers import numba_cache
    from dacdr.config import loads_experiment
    from dacdr.runner import simulate
    from dacdr import threads
    from dacdr.threads import pinned
    from dacdr.tomlio import dumps_toml
    import tomllib
    monkeypatch.setattr(threads, "free_cores", lambda *a, **k: 1)       # one core free when it ends
    doc = tomllib.loads((paper_dir / "case2.toml").read_text())
    doc["experiment"]["duration"] = 3.0
    text = dumps_toml(doc)

    def setup():
        return build_setup(loads_experiment(text, source=str(paper_dir / "case2.toml")).resolve(plant="mujoco"))

    def beside(code):               # a shell: it ends within a millisecond of its input's end
        return subprocess.Popen(["sh", "-c", f"printf '%s\\n' {shlex.quote(READY)}; cat >/dev/null; exit {code}"],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE)

    with pinned(1):
        whole, info = simulate(setup())
        assert info["compiled_periods"] == 3000 and info["threads"] == 1
        for code, compiled_for, taken in ((0, 1, True), (3, 1, False), (0, 2, False)):
            process = beside(code)
            numba_cache.compiling_ahead(process, compiled_for)
            ends = []

            def progress(t, process=process, ends=ends):
                if t >= 1.0 and not process.stdin.closed:
                    process.stdin.close()               # it ends now
                    ends.append(t)
            try:
                out, got = simulate(setup(), progress=progress)
            finally:
                numba_cache.done_ahead(process)
                process.kill()
                process.wait()
            assert ends and ends[0] >= 1.0
            if taken:
                assert 0 < got["compiled_periods"] <= 3000 - 1000, got["compiled_periods"]
                assert got["threads"] == 1
            else:
                assert got["compiled_periods"] == 0
            for key in ("x", "u", "theta", "alpha", "dhat"):
                np.testing.assert_array_equal(out[key], whole[key], err_msg=(code, compiled_for, key))


def test_dacdr_warm_on_a_plant_stepped_from_python_leaves_nothing_for_the_run_to_compile(tmp_path):
    """``dacdr warm paper/case2 --plant linear-sampled`` on an empty numba cache (a new machine)
    runs a few control periods, writing nothing, after which a run of it in a new process compiles
    nothing at all (numba's compile events counted): the protocol's equations, the row step and
    the plant's step all come from the cache."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"), DACDR_WARM="1")
    here = tmp_path / "elsewhere"
    here.mkdir()
    warmed = subprocess.run([sys.executable, "-m", "dacdr.cli", "warm", "paper/case2", "--plant", "linear-sampled"],
                            cwd=here, env=env, capture_output=True, text=True, timeout=600)
    assert warmed.returncode == 0, warmed.stderr[-3000:]
    assert "the protocol's equations, the controllers' row step and what the linear-sampled plant compiles" in \
        warmed.stdout, warmed.stdout
    assert list(here.iterdir()) == []                                    # nothing written where it ran
    run = subprocess.run([sys.executable, "-c", _COUNTED, "run", "paper/case2", "--plant", "linear-sampled",
                          "--duration", "0.5", "--no-figures", "--out", str(tmp_path / "run")], cwd=here, env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    said = json.loads(run.stdout.strip().splitlines()[-1])
    assert said == {"code": 0, "compiled": []}, said


def test_dacdr_warm_marks_the_experiment_ready(tmp_path, capsys, monkeypatch):
    """``dacdr warm`` says what it made ready and marks the experiment, after which a run starts
    no process beside itself (``--beside``, a run's other share, does not mark it); on a plant
    stepped from Python it runs a few periods, and a run on it starts no process beside; on one
    solved whole it has nothing to compile; DACDR_WARM=0 starts none either; a file that is not there is refused with
    exit code 2, in one line."""
    from dacdr import threads
    from dacdr.assets import find_experiment
    from dacdr import warm
    from dacdr.warm import ahead, marker
    path, exp = find_experiment("paper/case1"), load_experiment(find_experiment("paper/case1"))
    monkeypatch.setattr(threads, "free_cores", lambda *a, **k: 2)
    monkeypatch.setenv("DACDR_WARM", "1")
    ready = marker(path, [], None, threads.choose())
    if ready.exists():
        ready.unlink()
    assert main(["warm", "paper/case1"]) == 0
    out = capsys.readouterr().out
    assert "ready in" in out and "the mujoco plant's force callback" in out and "the loop of whole periods" in out, out
    assert ready.exists()
    with ahead(path, [], None, exp) as process:
        assert process is None
    ready.unlink()
    assert main(["warm", "paper/case1", "--beside"]) == 0       # a share: the run beside it marks the experiment
    assert "row step" in capsys.readouterr().out and not ready.exists()
    assert main(["warm", "paper/case1", "--plant", "linear-sampled"]) == 0      # stepped from Python: periods run
    assert "what the linear-sampled plant compiles (a few control periods run)" in capsys.readouterr().out
    assert main(["warm", "paper/case1", "--plant", "linear"]) == 0              # solved whole
    assert "nothing to compile ahead on the linear plant" in capsys.readouterr().out
    with ahead(path, [], "linear-sampled", exp) as process:
        assert process is None
    (tmp_path / "file").write_text("")                  # a cache folder that cannot be made: no process, no error
    monkeypatch.setattr(warm, "marker", lambda *a: tmp_path / "file" / "warm" / "key")
    with ahead(path, [], None, exp) as process:
        assert process is None
    monkeypatch.setenv("DACDR_WARM", "0")
    with ahead(path, [], None, exp) as process:
        assert process is None
    assert main(["warm", str(tmp_path / "nothing.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dacdr: error: ") and "nothing.toml" in err[0], err


_FORKED = r"""
import io, json, sys, threading
from dacdr import warm
from dacdr.cli import main
said = {}
with open(sys.argv[1], "wb") as err:
    sys.stdout = io.StringIO()                   # a capture of this process's output (as pytest's)
    p = warm._beside(["experiments"], err)
    sys.stdout = sys.__stdout__
    said["alone"] = [type(p).__name__, p.communicate()[0].decode(), p.returncode]
    p = warm._beside(["warm", "nothing.toml"], err)            # refused: its exit code
    said["refused"] = [type(p).__name__, p.communicate()[0].decode(), p.returncode]
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    p = warm._beside(["experiments"], err)                    # a thread beside this one: no fork
    said["thread"] = [type(p).__name__, p.communicate()[0].decode(), p.returncode]
    stop.set()
    t.join()
main(["experiments"])
print(json.dumps(said))
"""


def test_the_process_beside_is_a_fork_where_nothing_else_runs(tmp_path):
    """The process a run starts beside itself (``dacdr warm --beside``) is a fork of the run where
    this thread is its only one: its standard output is the pipe the run reads, whatever the run's
    ``sys.stdout`` is, and its exit code is the command's; where another thread runs (a live view's
    server), a new interpreter; both say what ``dacdr`` in this process says."""
    done = subprocess.run([sys.executable, "-c", _FORKED, str(tmp_path / "err.log")], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    lines = done.stdout.splitlines()
    said, own = json.loads(lines[-1]), "\n".join(lines[:-1]) + "\n"
    assert said["alone"] == ["Forked", own, 0] and said["thread"] == ["Popen", own, 0], said
    assert said["refused"] == ["Forked", "", 2], said
    assert "nothing.toml" in (tmp_path / "err.log").read_text()
