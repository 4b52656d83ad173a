"""The summary made sample by sample (dacdr.metrics.RunningSummary, what a run keeps in memory)
equals the summary of the stacked samples (dacdr.metrics.summarize), number for number: on
generated series with values below, at and above the tolerance, NaN and inf, containment or
tracking; and a real run's summary.json equals summarize() of its log read back."""

import json
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dacdr.metrics import RunningSummary, summarize


def _equal(a: dict, b: dict) -> None:
    """Equal number for number and type for type: their JSON (floats written exactly, NaN as NaN;
    a numpy scalar would not be written at all) is the same text."""
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


SPECIAL = st.sampled_from([0.0, 1e-3, -1e-3, 1.0, -2.0, 1e300, -1e300, math.inf, -math.inf, math.nan, 5e-4])


def _series(draw, T, shape):
    base = draw(st.integers(0, 2 ** 32 - 1))
    a = np.random.default_rng(base).normal(size=(T, *shape)) * draw(st.sampled_from([1e-5, 1e-3, 1.0, 1e3]))
    for _ in range(draw(st.integers(0, 4))):                      # a few special entries anywhere
        idx = tuple(draw(st.integers(0, d - 1)) for d in a.shape)
        a[idx] = draw(SPECIAL)
    if draw(st.booleans()):                                       # a tail that converges
        a[T // 2:] *= 1e-6
    return a


@st.composite
def runs(draw):
    T = draw(st.integers(1, 40))
    nL, nF, n = draw(st.integers(1, 2)), draw(st.integers(1, 4)), draw(st.sampled_from([1, 2, 6]))
    containment = nL > 1 and draw(st.booleans())
    agents = list(range(nL + nF))
    leaders = agents[:nL]
    out = {"x": _series(draw, T, (nL + nF, n)), "xi": _series(draw, T, (nF, n)), "u": _series(draw, T, (nL + nF, 3)),
           "alpha": _series(draw, T, (nF,)), "b": _series(draw, T, (nF,)), "z": _series(draw, T, (nF, 2)),
           "c_i": _series(draw, T, (nF,))}
    if draw(st.booleans()):
        out["alpha"][:] = np.nan                                   # a protocol without alpha
    W = np.full((nF, nL), 1.0 / nL)
    t = np.arange(T) * 0.1
    return t, out, dict(tolerance=draw(st.sampled_from([1e-3, 1.0, 0.0])), containment=containment, agents=agents,
                        leaders=leaders, W=W if containment else None, states=("alpha", "b", "z", "c_i"))


@settings(max_examples=300, deadline=None)
@given(runs())
def test_the_running_summary_is_summarize(run):
    t, out, kw = run
    acc = RunningSummary(**kw)
    for k in range(len(t)):
        acc.add(float(t[k]), {name: a[k] for name, a in out.items()})
    with np.errstate(all="ignore"):
        _equal(acc.result(), summarize(t, out, **kw))


def test_a_logged_run_summary_is_summarize_of_its_log(tmp_path):
    """Case 2 on linear-sampled (2 s), containment on the shipped containment case (2 s): the
    summary.json written from the running summary equals summarize() of load_run's arrays."""
    from dacdr import load_run
    from dacdr.config import load_experiment
    from dacdr.runner import run_experiment
    for name, containment in (("paper/case2", False), ("paper/containment", True)):
        from pathlib import Path
        src = Path(__file__).resolve().parents[1] / "experiments" / f"{name}.toml"
        exp = load_experiment(src)
        out = run_experiment(exp, tmp_path / name.replace("/", "-"), duration=2.0, plant="linear-sampled",
                             figures=False)
        summary = json.loads((out / "summary.json").read_text())
        run = load_run(out)
        arrays = {"x": run.x, "u": run.u, "xi": run.xi, "alpha": run.alpha, "b": run.b, **run.states}
        from dacdr.assembly import build_setup
        W = build_setup(load_experiment(out / "config.resolved.toml")).graph.containment_weights if containment else None
        again = summarize(run.t, arrays, tolerance=exp.experiment.tolerance, containment=containment,
                          agents=run.agents, leaders=run.leaders, W=W, states=list(run.states))
        assert again["error_kind"].startswith("containment" if containment else "tracking")
        _equal({k: summary[k] for k in again}, again)
