"""Compiling ahead: what a run compiles that its protocol's equations do not change.

On a new machine (or after an edit of dacdr, which makes numba's cache a new folder:
:mod:`controllers.numba_cache`) a run on the ``mujoco`` plant compiles two things one after
the other on one core: its protocol's equations (when the experiment is checked) and then the
compiled loop of whole periods with the plant's force callback (when the simulation starts,
the larger part).  The loop takes the protocol as addresses (:mod:`dacdr.testbed.loop`), so its
types, and its compiled code, do not depend on the protocol: :func:`warm` compiles it without
compiling the protocol at all, typing it with :class:`controllers.agent.LoopTypes`.

``dacdr warm FILE`` does that alone: a cluster's node or a CI image filled ahead of its runs.
``dacdr run`` shares it with a process beside itself (:func:`ahead`): where this experiment was
not made ahead in this cache yet and a second core is free, it starts ``dacdr warm --beside`` in
another process, which compiles what the loop calls through addresses (the controllers' row
step, the fault layers' ``sense``) and the plant's force callback, while the run compiles its
protocol's equations, designs, builds the scene and then compiles the loop itself
(:func:`run_share`, typed without what the other process compiles: the same types) and the
fault layers' other functions.  The run
waits for that process where it would compile what that one compiles
(:func:`controllers.numba_cache.wait_ahead`: before the force callback is installed), then reads
it from the cache.  The two shares are of some equal size on this project's machine
(``docs/performance.md``).  Both type the same loop: the run's thread count is chosen before the
other process starts, and both take it.  ``DACDR_WARM=0`` turns it off.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

__all__ = ["warm", "run_share", "ahead", "marker", "mark_ready"]

#: ``dacdr`` in another process, importing this very copy of it (the folder above this package, first
#: argument): numba keys its cache by the source files' paths, and ``python -c`` would put the
#: current folder first (a clone's sources beside an installed copy are other files to numba)
_CLI = "import sys; sys.path.insert(0, sys.argv.pop(1)); from dacdr.cli import main; sys.exit(main(sys.argv[1:]))"
_HERE = str(Path(__file__).resolve().parents[1])


def warm(exp, *, plant: str | None = None, beside: bool = False) -> list[str]:
    """Compile (or read from numba's cache) what a run of the experiment ``exp`` on its plant
    (``plant``: another) compiles that its protocol's equations do not change: the loop of whole
    periods of this run's kind (its fault layers, its thrusters, and the threads it would take
    now, :func:`dacdr.threads.choose`) with the controllers' row step and the fault layers'
    functions it calls, then the plant's force callback.  ``beside``:
    all but the loop itself and the fault layers' :data:`RUN_LAYER_FNS`, which a run beside this
    process compiles meanwhile (:func:`run_share`).  Nothing is run and the protocol's equations
    are not compiled.  A sampled plant stepped from Python (``linear-sampled``, most of your own)
    has no loop of whole periods: its first few control periods are run instead
    (:func:`dacdr.runner.warm_up`, nothing written), which compiles the protocol's equations too.
    Returns what it made ready, one line each."""
    from controllers.agent import LoopTypes
    from dacdr.assembly import build_setup
    from dacdr.plants import plant as plant_kind
    from dacdr.runner import check_plant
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
    timing = check_plant(setup)
    made = []
    with for_run(e.threads) as threads:
        if setup.protocol.has_dynamics:
            layers = build_layers(setup, timing)
            if beside:                         # what the loop calls through addresses, less the run's share
                LoopTypes(setup.protocol).stepper(timing.control_dt)
                own = tuple(f for f in LAYER_FNS if f not in RUN_LAYER_FNS)
                layers.loop_parts(own)
                made.append("the controllers' row step"
                            + ("" if layers.ideal else f" and the fault layers' {', '.join(own)}"))
            else:
                kind.load()(setup, timing).compile_periods(LoopTypes(setup.protocol), layers)
                made.append(f"the loop of whole periods on {threads} thread{'s' if threads > 1 else ''}")
        with kind.open(setup, timing):
            made.append(f"the {e.plant} plant's force callback")
    made[-1] += " (the protocol's equations compile at its first run)"
    return made


def run_share(setup, timing, plant) -> None:
    """A run's own share of a compile ahead: where a process beside this one compiles ahead into
    the cache (:func:`ahead`: ``dacdr warm --beside``, the row step, the fault layers' ``sense``
    and the force callback), compile the loop of whole periods that ``plant`` (just made, its
    force callback not installed yet) runs, typed with :class:`controllers.agent.LoopTypes`
    without what that process compiles (the same types), then the fault layers'
    :data:`RUN_LAYER_FNS` and the protocol's linear states' matrices, so that the two processes
    compile at the same time.  Called by
    :meth:`dacdr.plants.Plant.open`; nothing where no process is ahead."""
    from controllers.agent import LoopTypes
    from controllers.numba_cache import ahead_of_this
    from dacdr.sampled import build_layers

    if not ahead_of_this():
        return
    if hasattr(plant, "compile_periods") and setup.protocol.has_dynamics:
        layers = build_layers(setup, timing)
        plant.compile_periods(LoopTypes(setup.protocol, row_step=False), layers, fns=False)
        layers.loop_parts(RUN_LAYER_FNS)
        setup.protocol.linear_matrices()       # (the controllers' own, kept: made now, while that one compiles)
    _shared["loop"] = True


#: the fault layers' functions (:class:`dacdr.sampled.LayerFns`) a run compiles itself after its
#: loop, beside ``dacdr warm --beside``, which compiles the others (``sense``, ``deliver``): so the
#: two shares are of some equal size (measured, ``docs/performance.md``)
RUN_LAYER_FNS = ("route",)


#: whether this run's share of the compile ahead (:func:`run_share`) is done
_shared = {"loop": False}


def _compiles_periods(kind) -> bool:
    """Whether the plant ``kind`` (:class:`dacdr.plants.Plant`) runs whole periods compiled (its
    registration's ``whole_periods``: known without importing its module, which for ``mujoco``
    takes some 0.6 s that the process beside a run need not wait for): the only kind there is
    something to compile ahead for."""
    return kind.sampled and kind.whole_periods


def mark_ready(path, sets=(), plant: str | None = None, threads: int | None = None) -> None:
    """Write the :func:`marker` of the experiment file ``path`` (after :func:`warm` made all of it
    ready; :func:`ahead` writes it after both shares of a compile beside a run)."""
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
    ``sets``, on ``plant``): where it is worth it (a sampled plant, this experiment not made
    ready in this cache before, a second core free), start ``dacdr warm`` for it in another
    process, recorded with :func:`controllers.numba_cache.compiling_ahead`, and hold the run's
    threads at the count chosen now (:func:`dacdr.threads.pinned`), which that process takes too.
    That process is stopped at the end where it still runs; where it ended well and the run
    compiled its own share (:func:`run_share`), the experiment's :func:`marker` is written.
    Yields it, or None."""
    from controllers.numba_cache import compiling_ahead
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
    cmd = [sys.executable, "-c", _CLI, _HERE, "warm", str(path), "--threads", str(threads), "--beside"]
    cmd += [a for s in sets for a in ("--set", s)] + (["--plant", plant] if plant else [])
    try:
        done.parent.mkdir(parents=True, exist_ok=True)
        with open(done.with_suffix(".log"), "w") as log:
            process = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
    except OSError:                  # a cache folder this user cannot write: the run compiles alone, as numba can
        yield None
        return
    compiling_ahead(process)
    _shared["loop"] = False
    try:
        with pinned(threads):
            yield process
    finally:
        if process.poll() is None:
            process.kill()
        if process.wait() == 0 and _shared["loop"]:     # both shares in the cache: later runs start nothing
            done.touch()
