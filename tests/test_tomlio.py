"""The TOML writer (tomli-w through dacdr.tomlio): what it writes reads back bit for bit."""

import math
import tomllib

import numpy as np

from dacdr.tomlio import dumps_toml


def test_floats_read_back_bit_for_bit():
    rng = np.random.default_rng(17)
    odd = [0.0, -0.0, 5e-324, -2.2250738585072014e-308, 1.7976931348623157e308, 0.1 + 0.2, 1 / 3, 1e16, 123456789.0,
           float("inf"), float("-inf")]
    wide = (rng.normal(size=500) * 10.0 ** rng.integers(-300, 300, size=500)).tolist()
    doc = {"experiment": {"name": "a \"quoted\" name\nwith a line", "duration": 40.0, "seed": 3, "flag": True},
           "initial": {"x": [odd, wide], "alpha": [math.nan, 2.5]},
           "graph": {"switch": [{"at": 0.1, "edges": [[1, 0]]}, {"at": 0.30000000000000004, "edges": [[2, 1]]}]}}
    text = dumps_toml(doc, header="resolved from somewhere\nsecond line")
    assert text.startswith("# resolved from somewhere\n# second line\n\n")
    back = tomllib.loads(text)
    got = back["initial"]["x"]
    want = doc["initial"]["x"]
    assert [[np.float64(v).tobytes() for v in row] for row in got] == [[np.float64(v).tobytes() for v in row]
                                                                        for row in want]
    assert math.isnan(back["initial"]["alpha"][0]) and back["initial"]["alpha"][1] == 2.5
    assert back["experiment"] == doc["experiment"] and back["graph"] == doc["graph"]


def test_a_resolved_experiment_reads_back_as_itself(paper_dir):
    """to_toml of a resolved case 2 (its uniform draws explicit) parses back to the same document."""
    from dacdr.config import load_experiment, loads_experiment
    exp = load_experiment(paper_dir / "case2.toml").resolve(seed=5)
    again = loads_experiment(exp.to_toml(header="x"))
    assert again.doc == exp.doc
    for key, v in exp.initial.items():
        assert np.asarray(again.initial[key]).tobytes() == np.asarray(v).tobytes(), key
