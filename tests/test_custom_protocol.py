"""Protocols of your own: ``[protocol] class = "FILE.py:ClassName"`` on every plant, and its bad input."""

import json
import re
import tomllib

import numpy as np
import pytest

from dacdr.cli import main
from dacdr.tomlio import dumps_toml

PROTOCOLS = '''
import numpy as np
from controllers import AdaptiveObserver, StaticCoupling


class DoubleRho(StaticCoupling):
    """(4) with twice the static coupling: the built-in static protocol with rho doubled."""

    def _gain(self, q, beta):
        return 2.0 * self.rho * (1.0 + beta), np.full_like(beta, 2.0 * self.rho)


class WrongSlope(StaticCoupling):
    """A gain whose derivative is not the one returned (d/dbeta of rho beta^2 / 10 is rho beta / 5)."""

    def _gain(self, q, beta):
        return self.rho * (1.0 + beta ** 2 / 10.0), np.full_like(beta, self.rho)


class Raises(AdaptiveObserver):
    def nominal(self, q, xi, e):
        raise RuntimeError("not written yet")
'''


@pytest.fixture()
def mine(tmp_path):
    d = tmp_path / "lab"
    d.mkdir()
    (d / "mine.py").write_text(PROTOCOLS)
    (d / "broken.py").write_text("1 / 0\n")
    return d


def _case1(paper_dir, **protocol):
    doc = tomllib.loads((paper_dir / "case1.toml").read_text())
    doc["protocol"].update(protocol)
    doc["experiment"].update(duration=3.0, log_rate=100.0)
    return doc


def _run(doc, folder, plant):
    from dacdr.config import load_experiment
    from dacdr.runner import simulate
    from dacdr.assembly import build_setup
    f = folder / "exp.toml"
    f.write_text(dumps_toml(doc))
    setup = build_setup(load_experiment(f).resolve(plant=plant))
    return simulate(setup)[0], setup


def _rel(a, b):
    return float(np.max(np.abs(a[..., :3] - b[..., :3])) / np.max(np.abs(b[..., :3])))


def test_a_protocol_of_your_own_runs_on_every_plant(paper_dir, mine):
    """DoubleRho (a StaticCoupling subclass in a file beside the experiment, relative path) is what
    runs: on the continuous reference it gives the built-in static protocol with rho = 64 bit for bit
    (its rates and analytic Jacobian enter the stiff solver), not rho = 32's trajectory (3.7e-4 apart in
    position over 3 s: the graph, not the coupling, sets the pace); on linear-sampled at 1 kHz (its
    controllers on the numpy path) it stays within issue 3's 3e-2 of that reference (measured 2.2e-3)
    and within 1e-3 of the built-in rho = 64 on the compiled path (measured 2.7e-4: the numpy path halves
    the stiff first periods' substeps for the fleet together, the compiled one agent by agent, and the
    static protocol's sampled loop amplifies that ~1e-3 difference in theta over its first 0.1 s)."""
    doc = _case1(paper_dir, **{"class": "mine.py:DoubleRho"})
    ref_mine, setup = _run(doc, mine, "linear")
    assert type(setup.protocol).__name__ == "DoubleRho" and setup.protocol.rho == 32.0
    ref64, _ = _run(_case1(paper_dir, rho=64.0), mine, "linear")
    ref32, _ = _run(_case1(paper_dir), mine, "linear")
    np.testing.assert_array_equal(ref_mine["x"], ref64["x"])
    assert _rel(ref32["x"], ref64["x"]) > 1e-4                   # a different protocol, not the file's rho
    sampled, s_setup = _run(doc, mine, "linear-sampled")
    np.testing.assert_array_equal(sampled["x"][0], ref64["x"][0])
    assert _rel(sampled["x"], ref64["x"]) < 3e-2
    builtin64, _ = _run(_case1(paper_dir, rho=64.0), mine, "linear-sampled")
    assert _rel(sampled["x"], builtin64["x"]) < 1e-3
    assert not np.array_equal(sampled["x"], builtin64["x"])      # the numpy path, not the compiled one


def test_a_protocol_of_your_own_on_mujoco_from_the_command_line(paper_dir, mine, tmp_path):
    """`dacdr run` with the class on mujoco: the same controllers give the linear-sampled plant's positions
    to 1e-6 (issue 3's plant-against-plant bar), the summary and the resolved file name the class by its
    absolute path (so the resolved file reruns from the run directory, bit for bit), and the log carries
    the protocol's source as an attachment."""
    pytest.importorskip("mujoco")
    from mcap.reader import make_reader
    from dacdr.runlog import load_run
    doc = _case1(paper_dir, **{"class": "mine.py:DoubleRho"})
    doc["experiment"]["duration"] = 0.5
    f = mine / "exp.toml"
    f.write_text(dumps_toml(doc))
    out = tmp_path / "run"
    assert main(["run", str(f), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["protocol_class"] == f"{(mine / 'mine.py').resolve()}:DoubleRho"
    assert summary["plant"] == "mujoco" and summary["diverged"] is None
    assert summary["compiled_periods"] == 0                      # a protocol of your own runs from Python
    resolved = tomllib.loads((out / "config.resolved.toml").read_text())
    assert resolved["protocol"]["class"] == summary["protocol_class"]
    with open(out / "run.mcap", "rb") as fh:
        att = {a.name: a.data for a in make_reader(fh).iter_attachments()}
    assert att["protocol/mine.py"] == PROTOCOLS.encode()
    run = load_run(out)
    lin, _ = _run(doc, mine, "linear-sampled")
    assert _rel(run.x, lin["x"]) < 1e-6
    again = tmp_path / "again"
    assert main(["run", str(out / "config.resolved.toml"), "--out", str(again)]) == 0
    np.testing.assert_array_equal(load_run(again).x, run.x)


BAD = [
    ("not FILE:Class", {"class": "mine.py"}, r"protocol.class should be 'FILE.py:ClassName' or "
                                             r"'package.module:ClassName': got 'mine.py'"),
    ("no such file", {"class": "theirs.py:DoubleRho"}, r"protocol.class: no file .*lab/theirs.py"),
    ("no such class", {"class": "mine.py:TripleRho"}, r"mine.py has no class TripleRho"),
    ("not a subclass of the kind's class", {"class": "mine.py:Raises"},
     r"Raises is not a subclass of StaticCoupling \(the class of protocol kind 'static'\)"),
    ("wrong Jacobian", {"class": "mine.py:WrongSlope"},
     r"jacobians\(\)\['F(e|xi)'\] disagrees with central differences of rates\(\): agent row \d+, entry \[\d+, \d+\]"),
    ("import fails", {"class": "broken.py:X"}, r"importing .*broken.py failed: ZeroDivisionError: division by zero"),
    ("no such module", {"class": "no_such_pkg.protocols:X"},
     r"importing module 'no_such_pkg.protocols' failed: ModuleNotFoundError"),
    ("raises when evaluated", {"kind": "adaptive", "class": "mine.py:Raises"},
     r"building and evaluating it failed: RuntimeError: not written yet"),
]


@pytest.mark.parametrize("label, protocol, match", BAD, ids=[b[0] for b in BAD])
def test_bad_protocol_class_exit_2_one_line_nothing_written(paper_dir, mine, tmp_path, capsys, label, protocol, match):
    f = mine / "exp.toml"
    f.write_text(dumps_toml(_case1(paper_dir, **protocol)))
    out = tmp_path / "runs" / "run"
    code = main(["run", str(f), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dacdr: error: ") and "Traceback" not in err, err
    assert re.search(match, lines[0]), lines[0]
    assert not (tmp_path / "runs").exists()


def test_check_jacobians_passes_every_built_in_protocol(paper_dir):
    """The finite-difference check a protocol of your own must pass holds for the built-in ones (their
    analytic Jacobians: static, adaptive with and without the filter, [30], the observer off)."""
    from controllers.custom import check_jacobians
    from dacdr.config import load_experiment
    from dacdr.assembly import build_setup
    for case in ("case1", "case2", "case2_nofilter", "baseline_lv", "case1_noobserver", "containment"):
        check_jacobians(build_setup(load_experiment(paper_dir / f"{case}.toml").resolve()).protocol, points=5)
