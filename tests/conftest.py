import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "experiments" / "paper"

os.environ.setdefault("MPLBACKEND", "Agg")

# MuJoCo reads MUJOCO_GL when first imported, and test modules import it at collection
from dacdr.gl import select_gl  # noqa: E402

select_gl(required=False)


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


def _run_cached(tmp_path_factory, name, plant="linear", **kw):
    from dacdr.config import load_experiment
    from dacdr.runlog import load_run
    from dacdr.runner import run_experiment

    key = (name, plant, tuple(sorted(kw.items())))
    if key not in _CACHE:
        out = tmp_path_factory.mktemp(f"{name}-{plant}") / "run"
        run_experiment(load_experiment(PAPER / f"{name}.toml"), out, plant=plant, figures=False, **kw)
        _CACHE[key] = load_run(out)
    return _CACHE[key]


_CACHE: dict = {}


@pytest.fixture(scope="session")
def paper_run(tmp_path_factory):
    """``paper_run(name, plant)``: run an experiment of experiments/paper once per session."""
    def get(name, plant="linear", **kw):
        return _run_cached(tmp_path_factory, name, plant, **kw)
    return get


@pytest.fixture(scope="session")
def mujoco_run(tmp_path_factory, paper_dir):
    """``dacdr run`` of case 2 on mujoco for 2 s (100 Hz log): its run directory, shared."""
    pytest.importorskip("mujoco")
    from dacdr.cli import main
    out = tmp_path_factory.mktemp("fox") / "run"
    assert main(["run", str(paper_dir / "case2.toml"), "--out", str(out), "--duration", "2"]) == 0
    return out
