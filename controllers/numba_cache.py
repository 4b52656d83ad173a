"""numba's on-disk cache, in a folder named after the sources it was compiled from.

numba invalidates a cached function when its own file changes, but not when a function it
calls from another file does (a documented limitation of its cache).  The compiled loop of
whole periods (``dacdr/testbed/loop.py``) calls functions of the fault layer, the controllers
and the thrust allocation from half a dozen files, so an edit of one of them would leave the
loop running a stale copy of it, silently.  :func:`configure` therefore points numba's cache
at ``<base>/<hash of every source file of dacdr and controllers>``: any edit makes a new
folder and a fresh compile.  ``<base>`` is ``$NUMBA_CACHE_DIR`` where set, else
``$XDG_CACHE_HOME/dacdr/numba`` (``~/.cache/dacdr/numba``).  It must run before the first
compiled function is defined: both packages call it first thing.

Another process may be compiling into the same folder ahead of this one (``dacdr run`` starts
``dacdr warm --beside`` beside itself: :mod:`dacdr.warm`).  :func:`compiling_ahead` records it, and
:func:`wait_ahead`, called before this process needs what that one compiles first, waits until
that one says it is in the cache (:data:`READY` on its standard output) or ends, so that numba
then reads it from the cache instead of compiling it a second time.  :func:`ahead_of_this` stays
true while it is recorded: it compiles the loop of whole periods after that, for later runs.

Processes that share a cache and were not started together (runs side by side on a new machine,
the workers of a cluster on one file system, the test suite's workers) may each need the same
function at the same time.  :func:`compile_once` compiles a cached numba function for one signature
while holding a lock of the cache's on that function and signature (``flock``, let go by the
system where the process dies): the first process to take it compiles and writes the cache, and
the others, waiting meanwhile, then read it from there.
"""

from __future__ import annotations

import hashlib
import os
import time
from contextlib import contextmanager
from pathlib import Path

__all__ = ["OPT_LEVEL", "READY", "configure", "source_hash", "compiling_ahead", "ahead_of_this", "wait_ahead",
           "ended_ahead", "done_ahead", "said_ahead", "compile_once", "one_compiler"]

_ROOT = Path(__file__).resolve().parents[1]


def source_hash() -> str:
    """A hash of every ``.py`` file of the packages ``controllers`` and ``dacdr`` (16 hex digits)."""
    h = hashlib.sha1()
    for pkg in ("controllers", "dacdr"):
        for path in sorted((_ROOT / pkg).rglob("*.py")):
            h.update(str(path.relative_to(_ROOT)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


#: LLVM's optimisation level for what dacdr compiles where ``NUMBA_OPT`` is not set (numba's default
#: is 3): docs/performance.md measures it, the same speed and less compiling
OPT_LEVEL = "1"


def configure() -> str | None:
    """Point numba's cache at the folder of these sources, and numba's optimisation level at
    :data:`OPT_LEVEL` where ``NUMBA_OPT`` is not set; returns the folder (None without numba).

    The level is set in the environment, where numba reads it at every compile (and the
    processes this one starts read it too): a program that imports dacdr compiles its own numba
    functions at that level from then on, unless it sets ``NUMBA_OPT`` itself."""
    os.environ.setdefault("NUMBA_OPT", OPT_LEVEL)
    try:
        import numba
        from numba.core.config import reload_config
    except ImportError:                                   # pragma: no cover - numba is a dependency
        return None
    if not getattr(configure, "done", None):
        base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
            os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "dacdr", "numba")
        configure.done = os.path.join(base, source_hash())
    # numba reads its environment again at every compile and, where it changed since numba last
    # read it, resets every setting to it, the cache folder too: where numba was imported before
    # the level above was set, the first compile would put the folder back to the environment's
    # (and the functions made after it would cache there, beside stale copies).  So numba reads
    # the environment now, and the folder is set after that.
    reload_config()
    numba.config.CACHE_DIR = configure.done
    return configure.done


_ahead: list = []          # processes compiling into this cache ahead of this one (subprocess.Popen)
_heard: dict = {}          # what those of them waited for said on their standard output (bytes)
_threads: dict = {}        # the threads each of them compiles the loop of whole periods for

#: the line a process compiling ahead writes on its standard output once what a run beside it
#: needs first is in the cache (:func:`wait_ahead`)
READY = "dacdr warm: ready for the run beside"


def compiling_ahead(process, threads: int | None = None) -> None:
    """Record ``process`` (a :class:`subprocess.Popen` whose standard output is a pipe) as
    compiling into this cache ahead of this process: :func:`wait_ahead` waits for it.
    ``threads``: the thread count it compiles the loop of whole periods for (:func:`ended_ahead`)."""
    _ahead.append(process)
    _threads[process] = threads


def ended_ahead() -> int | None:
    """Where every process compiling ahead of this one (:func:`compiling_ahead`) has ended, each
    with exit code 0 (all it compiles is in the cache) and all for one thread count: that count;
    else None.  Waits for nothing (a poll of each)."""
    codes = [p.poll() for p in _ahead]
    if not _ahead or any(code != 0 for code in codes):
        return None
    counts = {_threads.get(p) for p in _ahead}
    return counts.pop() if len(counts) == 1 else None


def ahead_of_this() -> bool:
    """Whether a process recorded with :func:`compiling_ahead` (and not :func:`done_ahead` yet)
    compiles ahead of this one."""
    return bool(_ahead)


def done_ahead(process) -> None:
    """``process`` no longer compiles ahead of this one (it ended, or was stopped)."""
    if process in _ahead:
        _ahead.remove(process)
    _heard.pop(process, None)
    _threads.pop(process, None)


def said_ahead(process) -> bytes:
    """What ``process`` wrote on its standard output that :func:`wait_ahead` read."""
    return _heard.get(process, b"")


def wait_ahead(timeout: float = 600.0) -> None:
    """Wait until each process compiling ahead (:func:`compiling_ahead`) has written :data:`READY`
    on its standard output, or has ended, each at most ``timeout`` s (then it is stopped, and this
    process compiles what it needs itself)."""
    import select
    for process in list(_ahead):
        if process in _heard:
            continue
        fd, end = process.stdout.fileno(), time.monotonic() + timeout
        _heard[process] = b""
        while READY.encode() not in _heard[process]:
            left = end - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                process.kill()
                process.wait()
                done_ahead(process)
                break
            chunk = os.read(fd, 4096)
            if not chunk:                        # it ended (what it made is in the cache, or compiled here)
                break
            _heard[process] += chunk


def compile_once(dispatcher, sig: tuple):
    """``dispatcher.compile(sig)`` (numba types), what it returns, compiled by one process of
    those that share this cache at a time where the function is cached (:func:`one_compiler`):
    the others wait and read it from the cache.  Where this process has it already, at once."""
    if tuple(sig) in dispatcher.overloads or dispatcher.stats.cache_path is None:
        return dispatcher.compile(sig)
    fn = dispatcher.py_func
    with one_compiler(f"{fn.__module__}.{fn.__qualname__}", repr(tuple(sig))):
        return dispatcher.compile(sig)


@contextmanager
def one_compiler(name: str, detail: str = "", timeout: float = 120.0):
    """Hold the lock of numba's cache folder on ``name`` and ``detail`` (what is compiled, and its
    signature) while this process compiles it: another process that takes the same lock waits
    until this one has let it go (by leaving, or by dying), at most ``timeout`` s (a compile
    takes seconds; a holder stopped with Ctrl-Z would hold it for ever), and then compiles it
    itself, which where this one wrote it to the cache is a read.  Where the folder
    cannot be written or the system has no ``flock``, no lock: each process compiles alone."""
    try:
        import fcntl
        import numba
        if not numba.config.CACHE_DIR:          # not configured: beside the sources, no lock
            raise OSError
        folder = Path(numba.config.CACHE_DIR) / "locks"
        folder.mkdir(parents=True, exist_ok=True)
        key = hashlib.sha1(f"{name}|{detail}".encode()).hexdigest()[:20]
        fd = os.open(folder / f"{name[-60:]}-{key}.lock", os.O_RDWR | os.O_CREAT, 0o644)
    except (ImportError, OSError):
        yield
        return
    try:
        end = time.monotonic() + timeout
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > end:
                    break
                time.sleep(0.02)
            except OSError:                     # a file system without locks
                break
        yield
    finally:
        os.close(fd)                            # the lock goes with it
