import fcntl
import os
import sys
from contextlib import contextmanager
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "experiments" / "paper"

os.environ.setdefault("MPLBACKEND", "Agg")
# the suite starts some sixty Python processes (its workers, campaign workers, clusters, dacdr
# commands): where PYTHONDONTWRITEBYTECODE is set (as on this project's machines) and nothing was
# byte-compiled at install (the README's uv pip install byte-compiles nothing), each compiled every
# module it imported from source again, some 1.5 s of each process's start (docs/performance.md);
# so this process and those it starts write the bytecode they compile, as Python does by default
sys.dont_write_bytecode = False
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
# dacdr run compiles its loop in a second process on a cold cache (dacdr/warm.py): in the suite, whose
# workers hold every core, each in-process run would start one; tests/test_warm.py turns it on
os.environ.setdefault("DACDR_WARM", "0")

# MuJoCo reads MUJOCO_GL when first imported, and test modules import it at collection
import dacdr  # noqa: E402
from dacdr.gl import select_gl  # noqa: E402

select_gl(required=False)

# every process a test starts imports the dacdr this suite imports (the checkout, from the suite's
# working directory, even beside an installed copy): numba's cache is kept per source folder, so a
# process that imported the other copy would compile every kernel again into a cache of its own
os.environ["PYTHONPATH"] = os.pathsep.join(
    [str(Path(dacdr.__file__).resolve().parents[1]), *filter(None, [os.environ.get("PYTHONPATH")])])


def assert_run_refused(tmp_path, capsys, doc, match):
    """``dacdr run`` of the experiment ``doc`` (written to tmp_path/bad.toml): exit code 2, one
    line ``dacdr: error: ...`` matching the regex ``match``, no traceback, nothing written."""
    import re

    from dacdr.cli import main
    from dacdr.tomlio import dumps_toml

    f = tmp_path / "bad.toml"
    f.write_text(dumps_toml(doc))
    code = main(["run", str(f), "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dacdr: error: ") and "Traceback" not in err, err
    assert re.search(match, lines[0]), lines[0]
    assert list(tmp_path.iterdir()) == [f]


@pytest.fixture(scope="session")
def paper_dir():
    return PAPER


def big_experiment(duration: float) -> tuple[dict, object]:
    """A 1000-follower experiment (bench_testbed's random digraph, 2757 edges) on linear-sampled,
    ``duration`` s, as a TOML document, and its graph."""
    import numpy as np
    from dacdr.graphs import random_digraph
    g = random_digraph(1000, extra_in_degree=2, seed=0, window=10)
    rng = np.random.default_rng(0)
    return {"experiment": {"name": "big", "duration": duration, "plant": "linear-sampled", "log_rate": 100.0},
            "dynamics": {"model": "hill"}, "graph": {"leaders": [0], "edges": [list(e) for e in g.edges]},
            "disturbance": {"omega": rng.uniform(0.5, 2.5, 1000).tolist()},
            "protocol": {"kind": "adaptive", "c": 14 / 17}}, g


def own_model_experiment(dynamics: dict, disturbance: dict | None = None) -> dict:
    """Case 2's graph and protocol on the ``[dynamics]`` of a model of your own, as a TOML
    document: its P designed again (the paper's is case 2's 6 x 6) and its initial states drawn
    (the paper's fixed ones are of Hill's 6 states); ``disturbance`` replaces case 2's."""
    import tomllib
    doc = tomllib.loads((PAPER / "case2.toml").read_text())
    doc["dynamics"] = dynamics
    if disturbance is not None:
        doc["disturbance"] = disturbance
    doc["protocol"].pop("P", None)
    doc["initial"] = {k: v for k, v in doc["initial"].items() if k in ("x", "d", "alpha", "b", "theta", "z")}
    return doc


#: the pytest-xdist worker this process is ("gw0", ...), None in a suite run in one process
WORKER = os.environ.get("PYTEST_XDIST_WORKER")


def shared_dir(tmp_path_factory) -> Path:
    """A folder every process of this test session shares: the session's base temporary folder,
    above each pytest-xdist worker's own."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if WORKER else base


@contextmanager
def held(lock: Path):
    """An exclusive ``flock`` of the file ``lock`` (made where missing) across the session's processes."""
    with open(lock, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _run_cached(tmp_path_factory, name, plant="linear", **kw):
    """The run of experiments/paper/``name``.toml, made once per session by whichever process
    asks first (the others wait for it and read its directory)."""
    from dacdr.config import load_experiment
    from dacdr.runlog import load_run
    from dacdr.runner import run_experiment

    key = (name, plant, tuple(sorted(kw.items())))
    if key not in _CACHE:
        slug = "-".join([name, plant, *(f"{k}={v}" for k, v in key[2])])
        out = shared_dir(tmp_path_factory) / "paper-runs" / slug
        out.parent.mkdir(exist_ok=True)
        with held(out.parent / f"{slug}.lock"):
            if not out.exists():
                run_experiment(load_experiment(PAPER / f"{name}.toml"), out, plant=plant, figures=False, **kw)
        _CACHE[key] = load_run(out)
    return _CACHE[key]


_CACHE: dict = {}


@pytest.fixture(autouse=True)
def one_thread_on_a_worker(request):
    """On the suite's pytest-xdist workers (one per core) a run takes one thread, as a campaign's
    worker's does (``dacdr.threads.pinned``): a second thread would wait at every period for a
    core the other worker holds.  Tests marked ``threads`` choose their own."""
    if WORKER is None or request.node.get_closest_marker("threads"):
        yield
        return
    from dacdr import threads
    with threads.pinned(1):
        yield


@pytest.fixture(scope="session")
def paper_run(tmp_path_factory):
    """``paper_run(name, plant)``: run an experiment of experiments/paper once per session."""
    def get(name, plant="linear", **kw):
        return _run_cached(tmp_path_factory, name, plant, **kw)
    return get


@pytest.fixture(scope="session")
def mujoco_run(tmp_path_factory, paper_dir):
    """``dacdr run`` of case 2 on mujoco for 2 s (100 Hz log): its run directory, shared by the
    session's processes (read, never written)."""
    pytest.importorskip("mujoco")
    from dacdr.cli import main
    out = shared_dir(tmp_path_factory) / "case2-mujoco-2s"
    with held(out.with_suffix(".lock")):
        if not out.exists():
            assert main(["run", str(paper_dir / "case2.toml"), "--out", str(out), "--duration", "2"]) == 0
    return out
