"""Generated inputs (tests/fuzz.py): every experiment file and --set value either designs or is
refused with exit 2 and one line, never a traceback or a hang, nothing written; and each failure
the generator found, fixed, with a test of its own."""

import pytest

pytest.importorskip("hypothesis")

from hypothesis import HealthCheck, given, settings  # noqa: E402

import fuzz  # noqa: E402
from conftest import PAPER, assert_run_refused  # noqa: E402
from dacdr.tomlio import load_toml  # noqa: E402

_FEW = settings(max_examples=150, deadline=None, database=None, derandomize=True,
                suppress_health_check=list(HealthCheck))


@pytest.fixture(scope="module", autouse=True)
def _warm():
    fuzz.warm()


@_FEW
@given(case=fuzz.documents())
def test_generated_experiment_files_design_or_are_refused_in_one_line(tmp_path_factory, case):
    name, doc, muts = case
    problem = fuzz.check(doc, tmp_path_factory.mktemp("fuzz"))
    assert problem is None, (problem, name, muts)


@settings(max_examples=60, deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(case=fuzz.set_values())
def test_generated_set_values_design_or_are_refused_in_one_line(tmp_path_factory, case):
    base, s = case
    problem = fuzz.check(None, tmp_path_factory.mktemp("fuzzset"), sets=[s], base=base)
    assert problem is None, (problem, base, s)


@settings(max_examples=30, deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(case=fuzz.documents())
def test_generated_experiment_files_run_or_are_refused_in_one_line(tmp_path_factory, case, monkeypatch):
    """The same, run (0.05 s on linear-sampled): exit 0 with the run directory, 2 and one line
    with nothing written, or 1 for a run that became unstable, its directory kept."""
    monkeypatch.setattr(fuzz, "HANG_S", 120.0)     # the first compile of a run's loop is no hang
    name, doc, muts = case
    problem = fuzz.check(fuzz.for_run(doc), tmp_path_factory.mktemp("fuzzrun"), command="run")
    assert problem is None, (problem, name, muts)


def _case2():
    return load_toml(PAPER / "case2.toml")


@pytest.mark.parametrize("value", [float("inf"), float("-inf"), float("nan")])
def test_a_non_finite_disturbance_frequency_is_refused(tmp_path, capsys, value):
    doc = _case2()
    doc["disturbance"]["omega"][4] = value
    assert_run_refused(tmp_path, capsys, doc, r"disturbance\.omega should be finite .*entry 4 is")


def test_a_mean_motion_whose_square_overflows_is_refused(tmp_path, capsys):
    doc = _case2()
    doc["dynamics"]["eta0"] = 1e300
    assert_run_refused(tmp_path, capsys, doc, r"dynamics\.eta0 should be a mean motion of at most 1000 rad/s")


def test_a_repeat_that_would_make_too_many_switches_is_refused_at_once(tmp_path, capsys):
    import time
    doc = load_toml(PAPER.parent / "robustness" / "switching.toml")
    doc["experiment"]["duration"] = 3e16
    t0 = time.perf_counter()
    assert_run_refused(tmp_path, capsys, doc, r"graph\.repeat = .* makes some .* switches of the graph: at most 1e\+06")
    assert time.perf_counter() - t0 < 5.0


def test_a_huge_integer_and_a_value_with_line_breaks_are_one_line(capsys):
    from dacdr.cli import main
    assert main(["design", "paper/case2", "--set", "sensing.delay=" + "1" * 400]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sensing.delay should fit in 64 bits: got an integer of 400 digits" in err[0], err
    assert main(["design", "paper/case2", "--set", "sensing.bias=\x97\x1c`V\nx"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "\\x1c" in err and "\\x0a" in err, err


def test_a_uniform_draw_between_zero_and_minus_zero_is_zero(tmp_path):
    """[0.0, -0.0] is a range of one value (numpy refused it: high - low < 0)."""
    from dacdr.config import parse_experiment
    doc = _case2()
    doc["initial"]["b"] = {"uniform": [0.0, -0.0]}
    exp = parse_experiment(doc).resolve()
    assert exp.doc["initial"]["b"] == [0.0] * 5


@settings(max_examples=15, deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(case=fuzz.protocol_documents())
def test_generated_protocol_declarations_design_or_are_refused_in_one_line(tmp_path_factory, case, monkeypatch):
    """A protocol of one's own generated from the description's vocabulary (states of any size and
    name, parameters of any default, bounds and shape, what it sends, outputs, equations of the
    wrong shape, of unknown names or that raise), named by case 2's file: designed, or refused
    with exit 2 and one line, nothing written."""
    monkeypatch.setattr(fuzz, "HANG_S", 120.0)     # a protocol's first compile is no hang
    source, doc = case
    problem = fuzz.check_protocol(source, doc, tmp_path_factory.mktemp("fuzzproto"))
    assert problem is None, (problem, source, doc["protocol"])


@settings(max_examples=40, deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(case=fuzz.campaign_documents())
def test_generated_campaign_files_check_or_are_refused_in_one_line(tmp_path_factory, case, monkeypatch):
    """A shipped campaign with its [sweep] keys, sets, grids and ranges generated (out of range,
    of the wrong type, unknown keys, grids of up to 10^3 values), given to ``dacdr sweep
    --check``: every run checked, or one line and exit 2; nothing written either way."""
    monkeypatch.setattr(fuzz, "HANG_S", 120.0)     # checking 10^4 runs takes some seconds: work, no hang
    name, doc, muts = case
    problem = fuzz.check_campaign(doc, tmp_path_factory.mktemp("fuzzcamp"))
    assert problem is None, (problem, name, muts)


def test_a_campaign_of_too_many_runs_is_refused_before_expanding(tmp_path, capsys):
    """seeds = 10^9 (or a grid whose product is as large): refused at once, naming the count and
    the limit, instead of expanding a billion runs; --check of a fair one counts its runs."""
    import time

    from dacdr.campaigns.spec import MAX_RUNS
    from dacdr.cli import main
    path = tmp_path / "c.toml"
    path.write_text('[sweep]\nexperiment = "paper/case2"\nseeds = 1000000000\n[sweep.grid]\n"protocol.sigma" = [0.0, 0.5]\n')
    t0 = time.monotonic()
    assert main(["sweep", str(path), "--check"]) == 2
    assert time.monotonic() - t0 < 5
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"the campaign has 2000000000 runs (2 points x 1000000000 replicates): at most {MAX_RUNS}" \
        in err[0], err
    path.write_text('[sweep]\nexperiment = "paper/case2"\nseeds = 3\n[sweep.grid]\n"protocol.sigma" = [0.0, 0.5]\n')
    assert main(["sweep", str(path), "--check", "--out", str(tmp_path / "camp")]) == 0
    out = capsys.readouterr().out
    assert "runs=6  unique=6  points=2  designs=1  sampler=grid  swept=protocol.sigma  (checked and designed; nothing " \
        "run)" in out, out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]
