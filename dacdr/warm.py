"""Compiling ahead: what a run compiles that its protocol's equations do not change.

On a new machine (or after an edit of dacdr, which makes numba's cache a new folder:
:mod:`controllers.numba_cache`) a run on the ``mujoco`` plant would compile, one after the other
on one core, its protocol's equations (when the experiment is checked), the controllers' row
step, the plant's force callback and then the compiled loop of whole periods (the largest
part).  The loop takes the protocol as addresses (:mod:`dacdr.testbed.loop`), so its types, and
its compiled code, do not depend on the protocol: :func:`warm` compiles it without compiling
the protocol at all, typing it with :class:`controllers.agent.LoopTypes`.

``dacdr warm FILE`` does that alone: a cluster's node or a CI image filled ahead of its runs.
``dacdr run`` shares it with a process beside itself (:func:`ahead`): where this experiment was
not made ahead in this cache yet and a second core is free, it starts ``dacdr warm --beside`` in
another process (a fork of itself where it can: it starts compiling some 1 s sooner than a new
interpreter).  That one compiles first what the run steps its periods with (the controllers'
row step and serial step; with fault layers, their functions but :func:`run_layer_fns` and what
a period from Python calls of the plant and the layers), says so
(:data:`controllers.numba_cache.READY`), and then compiles the loop of whole periods for the
runs after this one.  The run meanwhile compiles its protocol's equations, designs, builds the
scene, compiles its share (:func:`run_share`) and the force callback, waits for that line
(:func:`controllers.numba_cache.wait_ahead`, before its first period), reads the rest from the
cache, and steps its periods from Python on one thread (the same sequence of the same compiled
functions as the loop, bit for bit: tested), which costs it some 1-2 s over a run's 40,000
periods against the loop's compile of 5-8 s before its first.  Where that process ends before
the run does (a long run), the run takes the loop it compiled from the cache at the next log
sample, on the threads it was compiled for (the core it compiled on is free then:
:meth:`dacdr.sampled._Loop.whole`), and runs the rest of its periods in it.  At its end the run
waits for that process and marks the experiment ready, so that later runs start nothing and take
the loop from the cache.  ``DACDR_WARM=0`` turns it off: the run compiles everything itself, the loop too.
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np

__all__ = ["warm", "run_share", "ahead", "marker", "mark_ready"]

#: ``dacdr`` in another process, importing this very copy of it (the folder above this package, first
#: argument): numba keys its cache by the source files' paths, and ``python -c`` would put the
#: current folder first (a clone's sources beside an installed copy are other files to numba)
_CLI = "import sys; sys.path.insert(0, sys.argv.pop(1)); from dacdr.cli import main; sys.exit(main(sys.argv[1:]))"
_HERE = str(Path(__file__).resolve().parents[1])


def warm(exp, *, plant: str | None = None, beside: bool = False, ready=None) -> list[str]:
    """Compile (or read from numba's cache) what a run of the experiment ``exp`` on its plant
    (``plant``: another) compiles that its protocol's equations do not change: the controllers'
    row step and the fault layers' functions, then the loop of whole periods of this run's kind
    (its fault layers, its thrusters, and the threads it would take now,
    :func:`dacdr.threads.choose`), then the plant's force callback.  ``beside``: for a run beside
    this process (:func:`ahead`), first what that run steps its periods with but its own share
    (:func:`run_share`), then ``ready()``, then the loop; not the force callback, which that run
    compiles itself meanwhile.  Nothing is run and the protocol's equations are not compiled.  A sampled
    plant stepped from Python (``linear-sampled``, most of your own) has no loop of whole periods:
    its first few control periods are run instead (:func:`dacdr.runner.warm_up`, nothing
    written), which compiles the protocol's equations too.  Returns what it made ready, one line
    each."""
    from controllers.agent import LoopTypes
    from dacdr.assembly import build_setup
    from dacdr.plants import plant as plant_kind
    from dacdr.runner import checked_for_plant
    from dacdr.sampled import LAYER_FNS, build_layers
    from dacdr.threads import for_run

    setup = build_setup(exp.resolve(plant=plant), check_equations_too=False, compile_protocol=False)
    e = setup.experiment.experiment
    kind = plant_kind(e.plant)
    if not kind.sampled:
        return []                              # solved whole: compiled as it goes
    if not _compiles_periods(kind):            # stepped from Python: a few control periods run, nothing written
        if beside:
            return []
        from dacdr.runner import warm_up
        kind.load()
        with for_run(e.threads):
            warm_up(exp, plant=plant)
        return [f"the protocol's equations, the controllers' row step and what the {e.plant} plant compiles "
                "(a few control periods run)"]
    timing = checked_for_plant(setup.experiment)
    made = []
    with for_run(e.threads) as threads:
        if setup.protocol.has_dynamics:
            layers = build_layers(setup, timing)
            types = LoopTypes(setup.protocol)
            types.stepper(timing.control_dt)           # the row step
            layers.compile_functions([f for f in LAYER_FNS if not beside or f not in run_layer_fns(layers)])
            p = kind.load()(setup, timing)
            if beside:                                 # what the run beside steps its periods with
                if not layers.ideal:                   # (else the run's own share: run_share)
                    _period_steps(setup, layers, p)
                types.compile_serial(timing.control_dt, timing.physics_per_control)
            made.append("the controllers' row step" + ("" if layers.ideal else " and the fault layers' functions")
                        + (" and the steps of a period from Python" if beside else ""))
            if ready is not None:
                ready()
            p.compile_periods(types, layers)
            made.append(f"the loop of whole periods on {threads} thread{'s' if threads > 1 else ''}")
        elif ready is not None:
            ready()
        if not beside:
            with kind.open(setup, timing):
                made.append(f"the {e.plant} plant's force callback")
    if made:
        made[-1] += " (the protocol's equations compile at its first run)"
    return made


def _beside(args: list[str], err):
    """``dacdr`` ``args`` in another process, its standard output a pipe this one reads and its
    errors into the file ``err``: a fork of this one where no other Python thread runs (it has
    imported dacdr and read the experiment already: it starts compiling some 1 s sooner than a
    new interpreter would; a library's own pool, OpenBLAS's, survives a fork as it does under
    multiprocessing's), else a new interpreter (:data:`_CLI`).  A :class:`subprocess.Popen`, or
    a :class:`Forked` that answers as one."""
    import threading
    if not hasattr(os, "fork") or threading.active_count() > 1:       # a live view's server: no fork
        return subprocess.Popen([sys.executable, "-c", _CLI, _HERE, *args], stdin=subprocess.DEVNULL,
                                stdout=subprocess.PIPE, stderr=err)
    for stream in (sys.stdout, sys.stderr):       # nothing of this process's output written twice
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):     # closed, or not there
            pass
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                     # the child: dacdr warm --beside, then gone, running nothing of the parent's
        code = 1
        try:
            os.close(r)
            null = os.open(os.devnull, os.O_RDONLY)
            os.dup2(null, 0)
            os.dup2(w, 1)
            os.dup2(err.fileno(), 2)
            os.close(null)
            os.close(w)
            # the files themselves, whatever this process's sys.stdout was (a test's capture, say)
            sys.stdout = open(1, "w", buffering=1, closefd=False)
            sys.stderr = open(2, "w", buffering=1, closefd=False)
            from dacdr.cli import main
            code = main(args)
            sys.stdout.flush()
        except BaseException:                # Ctrl-C, or a failure: said in the log; the run compiles alone
            import traceback
            traceback.print_exc()
        finally:
            try:
                sys.stderr.flush()
            finally:
                os._exit(code)
    os.close(w)
    return Forked(pid, os.fdopen(r, "rb", buffering=0))


class Forked:
    """A forked child process, answering as the parts of :class:`subprocess.Popen` that
    :func:`ahead` and :func:`controllers.numba_cache.wait_ahead` use: ``stdout`` (the read end
    of its standard output), ``kill``, ``wait``, ``communicate`` and ``returncode``."""

    def __init__(self, pid: int, stdout):
        self.pid, self.stdout, self.returncode = pid, stdout, None

    def poll(self):
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self):
        if self.returncode is None:
            self.returncode = os.waitstatus_to_exitcode(os.waitpid(self.pid, 0)[1])
        return self.returncode

    def kill(self):
        if self.poll() is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def communicate(self):
        """What it writes on its standard output until it ends, and None (no errors read)."""
        try:
            out = self.stdout.read()
        finally:
            self.stdout.close()
        self.wait()
        return out, None


def run_share(setup, timing, plant) -> None:
    """A run's own share of a compile ahead, where a process beside this one compiles ahead
    (:func:`ahead`), made now, before the run waits for that process: the protocol's linear
    states' matrices (compiled code of the protocol's, kept by it; else made at the first period),
    then the fault layers' :func:`run_layer_fns`, or where the layers are ideal what a period
    from Python calls of the ``plant`` and the layers: so that the two shares end together (measured,
    ``docs/performance.md``).  The plant compiles its force callback next.  Called by
    :meth:`dacdr.plants.Plant.open`."""
    from controllers.numba_cache import ahead_of_this
    from dacdr.sampled import build_layers
    if ahead_of_this() and setup.protocol.has_dynamics:
        setup.protocol.linear_matrices()
        layers = build_layers(setup, timing)
        if not layers.ideal:
            layers.compile_functions(run_layer_fns(layers))
        elif hasattr(plant, "compile_steps"):
            _period_steps(setup, layers, plant)


def _period_steps(setup, layers, plant) -> None:
    """Compile what stepping a period from Python calls of the ``plant`` (its ``compile_steps``)
    and of the ``layers`` (the exact measurement's products, on states of the run's shapes)."""
    plant.compile_steps()
    g, n = setup.graph, setup.model.n
    layers.sensing.xi(np.zeros((len(g.followers), n)), np.zeros((len(g.leaders), n)))


def run_layer_fns(layers) -> tuple:
    """The fault layers' functions (:data:`dacdr.sampled.LAYER_FNS` names) a run compiles itself
    beside ``dacdr warm --beside`` (:func:`run_share`), which compiles the others: so that the two
    end their shares together (measured, ``docs/performance.md``).  ``sense``, and ``deliver`` too
    where the sensing layer adds no error of its own to an edge's measurement (its function then
    :func:`dacdr.faults.sensing.sense_exact`, compiled in some 1.5 s less)."""
    from dacdr.faults.sensing import sense_exact
    return ("sense", "deliver") if layers.sensing.function is sense_exact else ("sense",)


def _compiles_periods(kind) -> bool:
    """Whether the plant ``kind`` (:class:`dacdr.plants.Plant`) runs whole periods compiled (its
    registration's ``whole_periods``: known without importing its module, which for ``mujoco``
    takes some 0.6 s that the process beside a run need not wait for): the only kind there is
    something to compile ahead for."""
    return kind.sampled and kind.whole_periods


def mark_ready(path, sets=(), plant: str | None = None, threads: int | None = None) -> None:
    """Write the :func:`marker` of the experiment file ``path`` (after :func:`warm` made all of it
    ready; :func:`ahead` writes it after a run that the process it started beside ended well with)."""
    done = marker(path, sets, plant, threads)
    done.parent.mkdir(parents=True, exist_ok=True)
    done.touch()


def marker(path, sets=(), plant: str | None = None, threads: int | None = None) -> Path:
    """The file that says the experiment file ``path`` (with ``--set`` ``sets``, on ``plant``,
    on ``threads``) was made ready by :func:`warm` in this numba cache; it need not exist."""
    from controllers.numba_cache import configure
    h = hashlib.sha1(Path(path).read_bytes())
    sets = sorted(s for s in sets if not s.replace(" ", "").startswith("experiment.threads="))   # in ``threads``
    h.update(repr((sets, plant, threads)).encode())
    return Path(configure() or ".") / "warm" / h.hexdigest()[:20]


@contextmanager
def ahead(path, sets, plant: str | None, exp):
    """For ``dacdr run`` of the experiment file ``path`` (``exp`` as loaded from it with
    ``sets``, on ``plant``): where it is worth it (a sampled plant that runs whole periods
    compiled, this experiment not made ready in this cache before, a second core free), start
    ``dacdr warm --beside`` for it in another process (:func:`_beside`), recorded with
    :func:`controllers.numba_cache.compiling_ahead`, with the thread count later runs will take
    (:func:`dacdr.threads.choose`, now); this run takes one thread (the other core compiles),
    unless its file or ``--threads`` says how many.  Where the run ends well, it waits for that
    process, and where that one ended well too, writes the experiment's :func:`marker`; where
    the run raises, that process is stopped.  Yields it, or None."""
    from controllers.numba_cache import compiling_ahead, done_ahead, said_ahead
    from dacdr.plants import plant as plant_kind
    from dacdr.threads import choose, free_cores, pinned

    if os.environ.get("DACDR_WARM", "1") == "0" or not _compiles_periods(plant_kind(plant or exp.experiment.plant)):
        yield None
        return
    free = free_cores()
    threads = choose(exp.experiment.threads, free=free)
    done = marker(path, sets, plant, threads)
    if free < 2 or done.exists():
        yield None
        return
    args = ["warm", str(path), "--threads", str(threads), "--beside"]
    args += [a for s in sets for a in ("--set", s)] + (["--plant", plant] if plant else [])
    try:
        done.parent.mkdir(parents=True, exist_ok=True)
        log = done.with_suffix(".log")
        with open(log, "wb") as err:
            process = _beside(args, err)
    except OSError:                  # a cache folder this user cannot write: the run compiles alone, as numba can
        yield None
        return
    compiling_ahead(process, threads)
    ended = False
    try:
        with pinned(1 if exp.experiment.threads is None else threads):
            yield process
        ended = True
    finally:
        if not ended:
            process.kill()
        said = said_ahead(process)
        done_ahead(process)
        try:
            said += process.communicate()[0]        # the loop's compile, for later runs
        except KeyboardInterrupt:     # Ctrl-C while it finishes: stopped, the run's results are written
            process.kill()
            process.wait()
            ended = False
        with open(log, "ab") as f:
            f.write(said)
        if ended and process.returncode == 0:      # in the cache: later runs start nothing
            done.touch()
