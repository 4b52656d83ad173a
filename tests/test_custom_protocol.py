"""Protocols of your own (``[protocol] class = "FILE.py:ClassName"``): the paper's adaptive protocol
re-declared in a user file from the public description alone, on every plant and with faults;
derived Jacobians against central differences and against the test's own analytic ones; parameters
in the file, on the command line and in a campaign; bad protocols refused before anything runs."""

import json
import re
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from conftest import held, shared_dir
from dacdr.cli import main
from dacdr.tomlio import dumps_toml

pytestmark = pytest.mark.xdist_group("custom_protocol")   # its module fixtures made once (on one pytest-xdist worker)

#: the built-in adaptive protocol (controllers/paper.py) written again as a user would, from
#: docs/protocols.md: the same equations, so the same numbers
MINE = (Path(__file__).parent / "my_adaptive.py").read_text()


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    d = tmp_path_factory.mktemp("lab")
    (d / "mine.py").write_text(MINE)
    return d


def _case2(paper_dir, **protocol):
    doc = tomllib.loads((paper_dir / "case2.toml").read_text())
    doc["protocol"].update(protocol)
    if "class" in protocol:
        del doc["protocol"]["kind"]
    doc["experiment"].update(duration=2.0, log_rate=100.0)
    return doc


def _run(doc, folder, plant, name="exp.toml"):
    from dacdr.assembly import build_setup
    from dacdr.config import load_experiment
    from dacdr.runner import simulate
    f = folder / name
    f.write_text(dumps_toml(doc))
    setup = build_setup(load_experiment(f).resolve(plant=plant))
    out, info = simulate(setup)
    return out, info, setup


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def test_redeclared_adaptive_protocol_is_the_built_in_bit_for_bit(paper_dir, lab):
    """MyAdaptive, written in a user file from the public description, gives the built-in
    adaptive protocol's run bit for bit on linear-sampled (its equations compiled from its file,
    stepped by the same generic compiled step) and on mujoco (its whole periods compiled too:
    every period but the log samples'), and the continuous reference to round-off."""
    mine = _case2(paper_dir, **{"class": "mine.py:MyAdaptive"})
    builtin = _case2(paper_dir)
    a, _, sa = _run(mine, lab, "linear-sampled")
    b, _, _ = _run(builtin, lab, "linear-sampled")
    assert sa.protocol.name == "MyAdaptive" and sa.experiment.protocol.cls.endswith("mine.py:MyAdaptive")
    for key in ("x", "u", "theta", "alpha", "b", "z", "dhat"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    pytest.importorskip("mujoco")
    a, ia, _ = _run(mine, lab, "mujoco")
    b, ib, _ = _run(builtin, lab, "mujoco")
    assert ia["compiled_periods"] == ib["compiled_periods"] > 0.8 * 2000
    for key in ("x", "theta", "alpha", "dhat"):
        assert _rel(a[key], b[key]) <= 1e-12, key
    a, _, _ = _run(mine, lab, "linear")
    b, _, _ = _run(builtin, lab, "linear")
    assert _rel(a["x"], b["x"]) < 1e-12


def test_a_protocol_of_your_own_runs_with_delay_and_loss_on_both_sampled_plants(paper_dir, lab):
    """With a 10 ms message delay and 20 % Bernoulli loss on every link, MyAdaptive runs on
    linear-sampled and on mujoco (its faulty periods compiled), and the two plants agree on the
    positions to 1e-6 (the plant-against-plant bar of docs/validation.md; measured ~1e-9), with the same link
    statistics (the same channel draws)."""
    pytest.importorskip("mujoco")
    doc = _case2(paper_dir, **{"class": "mine.py:MyAdaptive"})
    doc["network"] = {"delay": 0.01, "loss": 0.2}
    lin, il, _ = _run(doc, lab, "linear-sampled")
    muj, im, _ = _run(doc, lab, "mujoco")
    assert il["diverged"] is None and im["diverged"] is None
    assert im["compiled_periods"] > 0.8 * 2000
    assert _rel(muj["x"][..., :3], lin["x"][..., :3]) < 1e-6
    assert [ln["lost"] for ln in il["links"]] == [ln["lost"] for ln in im["links"]]
    assert all(ln["lost"] > 0.1 * ln["sent"] for ln in il["links"])


def test_derived_jacobians_agree_with_central_differences_and_with_the_papers_own(paper_dir, lab):
    """For every built-in protocol and for MyAdaptive, at states within [-1, 1] (the gains alpha
    in [1, 2] above b in [0.1, 0.9]), the derived Jacobians (complex step) of rates, control and
    message agree with central differences (Richardson-extrapolated) to 1e-6 relative, and with the
    Jacobians the test writes by hand (tests/paper_equations.py) to 1e-12."""
    from paper_equations import equations
    from dacdr.assembly import build_setup
    from dacdr.config import load_experiment
    from controllers.custom import _central
    f = lab / "mine_case2.toml"
    f.write_text(dumps_toml(_case2(paper_dir, **{"class": "mine.py:MyAdaptive"})))
    rng = np.random.default_rng(3)
    for case in ("case1", "case2", "case2_nofilter", "baseline_lv", "case1_noobserver", "containment", "mine"):
        path = f if case == "mine" else paper_dir / f"{case}.toml"
        setup = build_setup(load_experiment(path).resolve(), check_equations_too=False)
        pr = setup.protocol
        k = pr.k
        states = {}
        for name in pr.state_names:
            shape = (k,) + setup.experiment.protocol.protocol.states[name].shape(setup.experiment.dims())
            states[name] = rng.uniform(-1.0, 1.0, size=shape)
        if "alpha" in states:
            states["alpha"] = rng.uniform(1.0, 2.0, size=k)
        if "b" in states:
            states["b"] = rng.uniform(0.1, 0.9, size=k)
        q = pr.pack(states)
        xi, e = rng.uniform(-1.0, 1.0, size=(k, pr.n)), rng.uniform(-1.0, 1.0, size=(k, pr.P))
        J = pr.jacobians(q, xi, e)
        args = {"q": q, "xi": xi, "e": e}
        for fkey, f_ in (("F", lambda a: pr.rates(a["q"], a["xi"], a["e"])),
                         ("U", lambda a: pr.control(a["q"], a["xi"], a["e"])),
                         ("M", lambda a: pr.message(a["q"], a["xi"]))):
            for v in ("q", "xi", "e"):
                key = f"{fkey}{v}"
                if key not in J or J[key].size == 0:
                    continue
                fd, _ = _central(f_, args, v, args[v])
                assert np.max(np.abs(J[key] - fd)) <= 1e-6 * (1.0 + np.max(np.abs(fd))), (case, key)
        mine = equations(setup if case != "mine" else build_setup(load_experiment(paper_dir / "case2.toml").resolve(),
                                                                   check_equations_too=False))
        want = mine.jacobians(states, xi, e)
        for key, W in want.items():
            if W.size:
                assert np.max(np.abs(J[key] - W)) <= 1e-12 * (1.0 + np.max(np.abs(W))), (case, key)


def test_a_protocol_of_your_own_from_the_command_line(paper_dir, lab, tmp_path):
    """`dacdr run` with the class on mujoco: the summary names it and its parameters, the resolved
    file names it by its absolute path and every parameter (so it reruns from the run directory,
    bit for bit), the log has a series per state (z too) and carries the protocol's source."""
    pytest.importorskip("mujoco")
    from mcap.reader import make_reader
    from dacdr.runlog import load_run
    doc = _case2(paper_dir, **{"class": "mine.py:MyAdaptive", "sigma": [0.5, 0.4, 0.3, 0.2, 0.1]})
    doc["experiment"]["duration"] = 0.5
    f = lab / "cli.toml"
    f.write_text(dumps_toml(doc))
    out = tmp_path / "run"
    assert main(["run", "--no-figures", str(f), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["protocol_class"] == f"{(lab / 'mine.py').resolve()}:MyAdaptive"
    assert summary["protocol"] == "MyAdaptive" and summary["protocol_params"]["sigma"] == [0.5, 0.4, 0.3, 0.2, 0.1]
    assert summary["compiled_periods"] > 0
    resolved = tomllib.loads((out / "config.resolved.toml").read_text())
    assert resolved["protocol"]["class"] == summary["protocol_class"]
    assert {"k", "sigma", "filter_rate", "observer"} <= set(resolved["protocol"])
    with open(out / "run.mcap", "rb") as fh:
        reader = make_reader(fh)
        att = {a.name: a.data for a in reader.iter_attachments()}
    assert att["protocol/mine.py"] == MINE.encode()
    run = load_run(out)
    assert set(run.states) == {"theta", "alpha", "b", "z"} and run.z.shape == (len(run.t), 5, 2)
    np.testing.assert_allclose(run.dhat, run.z + np.einsum("sn,tin->tis", np.asarray(run.design["L"]), run.xi),
                               rtol=1e-12, atol=1e-12)
    again = tmp_path / "again"
    assert main(["run", "--no-figures", str(out / "config.resolved.toml"), "--out", str(again)]) == 0
    np.testing.assert_array_equal(load_run(again).x, run.x)


def test_a_declared_parameter_is_validated_overridden_and_swept(paper_dir, lab, tmp_path, capsys):
    """A parameter of the protocol is a key of [protocol]: a wrong shape, a per-agent list of the
    wrong length and a value out of range stop the run (exit 2, one line naming protocol.KEY);
    --set overrides it (resolved into config.resolved.toml); a campaign sweeps it and its results
    table has its column."""
    from conftest import assert_run_refused
    base = _case2(paper_dir, **{"class": str(lab / "mine.py") + ":MyAdaptive"})
    for value, match in (([[0.5, 0.5]], r"protocol.sigma should be a number or a list of 5 numbers \(one per follower "
                                        r"\[1, 2, 3, 4, 5\]\): got a list of lists"),
                         ([0.5, 0.5], r"protocol.sigma has the wrong length; expected 5 \(one per follower "
                                      r"\[1, 2, 3, 4, 5\], ascending id\), got 2"),
                         (-0.1, r"protocol.sigma should be >= 0: got -0.1"),
                         ([0.5, 0.5, -1.0, 0.5, 0.5], r"protocol.sigma should be >= 0 \(entry 2, follower 3\): got -1"),
                         ("0.5", r"protocol.sigma should be a number: got a string")):
        d = tmp_path / f"bad{abs(hash(str(value)))}"
        d.mkdir()
        doc = json.loads(json.dumps(base))
        doc["protocol"]["sigma"] = value
        assert_run_refused(d, capsys, doc, match)
    f = tmp_path / "good.toml"
    base["experiment"].update(duration=0.05, plant="linear-sampled")
    f.write_text(dumps_toml(base))
    out = tmp_path / "set"
    assert main(["run", "--no-figures", str(f), "--out", str(out), "--set", "protocol.filter_rate=2.5"]) == 0
    assert tomllib.loads((out / "config.resolved.toml").read_text())["protocol"]["filter_rate"] == 2.5
    camp = tmp_path / "camp.toml"
    camp.write_text(f'[sweep]\nexperiment = "{f.name}"\nseeds = 1\n[sweep.grid]\n"protocol.filter_rate" = [0.5, 2.0]\n')
    assert main(["sweep", str(camp), "--workers", "0", "--out", str(tmp_path / "c"), "--keep", "summaries"]) == 0
    from dacdr.campaigns.results import load_campaign
    table = load_campaign(tmp_path / "c")
    assert sorted(table["protocol.filter_rate"]) == [0.5, 2.0] and (table["status"] == "ok").all()


def test_a_relative_class_resolves_against_the_file_that_names_it(lab, monkeypatch):
    """protocol.class "mine.py:MyAdaptive" in a campaign's grid is found beside the campaign, even
    over a shipped experiment (whose protocol.kind it replaces); given with --set, in the working
    directory."""
    from dacdr.assets import find_experiment
    from dacdr.campaigns.spec import load_campaign_file
    from dacdr.config import load_experiment
    from dacdr.overrides import parse_set
    camp = lab / "over_shipped.toml"
    camp.write_text('[sweep]\nexperiment = "paper/case2"\nseeds = 1\n[sweep.set]\n"experiment.duration" = 1.0\n'
                    '[sweep.grid]\n"protocol.class" = ["mine.py:MyAdaptive"]\n')
    runs = load_campaign_file(camp).runs()
    prot = tomllib.loads(runs[0].toml)["protocol"]
    assert prot["class"] == f"{(lab / 'mine.py').resolve()}:MyAdaptive" and "kind" not in prot
    monkeypatch.chdir(lab)
    exp = load_experiment(find_experiment("paper/case2"), [parse_set('protocol.class="mine.py:MyAdaptive"')])
    assert exp.protocol.cls == f"{(lab / 'mine.py').resolve()}:MyAdaptive" and exp.protocol.name == "MyAdaptive"


#: a protocol whose rate calls a helper of a module beside its file (undecorated), and its twin
#: with the same helper in its own file
BESIDE = """from controllers import Protocol, State, mv
{how}


def theta_rate(theta, xi):
    return follow(theta, xi)


class Follows(Protocol):
    theta = State("n", rate=theta_rate)

    def control(theta, K, c):
        return c * mv(K, theta)
"""
FOLLOW = "def follow(theta, xi):\n    return xi - 0.5 * theta\n"


def test_a_helper_in_a_module_beside_the_protocol_imports_and_compiles(paper_dir, tmp_path):
    """A protocol file that imports a plain function from a module of its own beside it (``from
    my_helpers import follow``, no decorator) loads without that folder on the import path, its
    equations compile with the helper (the helper's file is among its sources), and it runs as its
    twin with the helper in its own file does, bit for bit, on linear-sampled; the import path is
    as it was after."""
    from controllers.compile import source_files
    from controllers.custom import load_class
    (tmp_path / "my_helpers.py").write_text(FOLLOW)
    (tmp_path / "beside.py").write_text(BESIDE.format(how="from my_helpers import follow"))
    (tmp_path / "own.py").write_text(BESIDE.format(how="\n\n" + FOLLOW))
    path = list(sys.path)
    assert (tmp_path / "my_helpers.py").resolve() in source_files(load_class(f"{tmp_path / 'beside.py'}:Follows"))
    assert sys.path == path
    runs = []
    for name in ("beside", "own"):
        doc = _case2(paper_dir, **{"class": f"{name}.py:Follows"})
        doc["protocol"] = {k: v for k, v in doc["protocol"].items() if k in ("class", "c", "mu", "P")}
        doc["initial"] = {k: doc["initial"][k] for k in ("x", "d")}
        doc["experiment"]["duration"] = 0.2
        runs.append(_run(doc, tmp_path, "linear-sampled", name=f"{name}.toml")[0])
    assert np.all(np.isfinite(runs[0]["x"])) and np.abs(runs[0]["theta"]).max() > 0
    for key in ("x", "u", "theta"):
        np.testing.assert_array_equal(runs[0][key], runs[1][key], err_msg=key)


#: a protocol whose constants() is written beside its class, where it is not the protocol's
LOOSE_CONSTANTS = '''from controllers import Protocol, State, mv


def constants(K):
    return {"GK": 2.0 * K}


def follow(theta, xi):
    return xi - theta


class Gained(Protocol):
    theta = State("n", rate=follow)

    def control(theta, GK):
        return mv(GK, theta)
'''


#: a helper that fills an array it made with np.zeros: real, where the derivatives give it complex numbers
TWICE = """def twice(v):
    out = np.zeros(v.shape[0])
    for j in range(v.shape[0]):
        out[j] = 2.0 * v[j]
    return out


"""


def _line(src: str, text: str) -> int:
    """The line of ``src`` (from 1) that holds ``text``, the one line a message should name."""
    (n,) = [i + 1 for i, ln in enumerate(src.splitlines()) if text in ln]
    return n


MIN_OF_A_STATE = MINE.replace("    return filter_rate * (alpha - b)", "    return filter_rate * (min(alpha, 9.0) - b)")
HELPER_SCRATCH = "import numpy as np\n" + MINE.replace("def theta_rate(", TWICE + "def theta_rate(").replace(
    "    return mv(Acl, theta) + (alpha", "    return 0.5 * twice(mv(Acl, theta)) + (alpha")

BAD = {
    "syntax error": ("def control(:\n    pass\n", "Broken", r"importing .*broken.py failed: SyntaxError: .*line 1"),
    "an exception in a rate": (MINE.replace("    return filter_rate * (alpha - b)",
                                            "    raise ValueError('b is not written yet')"),
                               "MyAdaptive", r"protocol 'MyAdaptive' \(broken.py\): the rate of b \(b_rate\(\)\) raised "
                                             r"ValueError: b is not written yet \(broken.py, line \d+\) at a state of follower 1$"),
    "a rate of the wrong shape": (MINE.replace("    return mv(Acl, theta) + (alpha + quad(r, Pinv)) * mv(BK, r)",
                                               "    return (mv(Acl, theta) + (alpha + quad(r, Pinv)) * mv(BK, r))[:3]"),
                                  "MyAdaptive", r"protocol 'MyAdaptive' \(broken.py\): the rate of theta \(theta_rate\(\)\) "
                                                r"gave the rate of theta of shape \(3,\); expected shape \(6,\)"),
    "a state used but not declared": (MINE.replace("def b_rate(alpha, b, filter_rate):",
                                                   "def b_rate(alpha, b, filter_rate, gamma_hat):"),
                                      "MyAdaptive", r"protocol 'MyAdaptive' \(broken.py\): the rate of b \(b_rate\(\)\) "
                                                    r"takes 'gamma_hat', which is no state, parameter or input"),
    "constants beside the class": (LOOSE_CONSTANTS, "Gained", r"protocol 'Gained' \(broken.py\): control\(\) takes 'GK', "
                                                              r"which is no state, parameter or input .*; constants\(\) is "
                                                              r"defined beside the class Gained, not in it: an equation of "
                                                              r"the protocol is a function of the class's body"),
    "a Jacobian that disagrees": (MINE + '''
import numpy as np


def wrong_jacobian(theta, alpha, b, z, xi, e, Acl):
    Fq = np.zeros((10, 10))
    for i in range(6):          # element by element: a slice assigned from an array compiles 3 s longer
        for j in range(6):
            Fq[i, j] = Acl[i, j]
    return Fq, np.zeros((10, 6)), np.zeros((10, 6))


MyAdaptive.rates_jacobian = staticmethod(wrong_jacobian)
''', "MyAdaptive", r"rates_jacobian\(\) gives d theta\[0\]/d theta\[0\] = .*, the derived one is .*look at "
                   r"rates_jacobian\(\)'s Fq|rates_jacobian\(\) gives d theta\[\d\]/d alpha"),
    "an unknown parameter": (MINE, "MyAdaptive", r"unknown key protocol.power \(protocol 'MyAdaptive' has the "
                                                 r"parameters k, sigma, filter_rate, observer"),
    "not a protocol": (MINE + "\nclass Helper:\n    pass\n", "Helper", r"Helper is not a protocol: a protocol subclasses "
                                                                       r"controllers.Protocol"),
    "no such class": (MINE, "Theirs", r"broken.py has no class Theirs"),
    # numba's own errors, with the equation and (where numba says it) the line: an order of complex
    # numbers (the derivatives' copy), the abs of an array
    "a min of a state": (MIN_OF_A_STATE, "MyAdaptive",
                         rf"numba cannot compile its equations \(the rate of b \(b_rate\(\)\), broken.py, line "
                         rf"{_line(MIN_OF_A_STATE, 'min(alpha')}\): .*complex128.* compare the real part of a state, xi "
                         r"or e and keep the value itself where it passes, x if x.real < c else c \+ 0.0 \* x; "
                         r"min\(x.real, c\) would drop its derivative\)$"),
    "a helper's real scratch array": (HELPER_SCRATCH, "MyAdaptive",
                                      rf"numba cannot compile its equations \(the rate of theta \(theta_rate\(\)\), "
                                      rf"broken.py, line {_line(HELPER_SCRATCH, '0.5 * twice(')}; in twice\(\), "
                                      rf"broken.py, line {_line(HELPER_SCRATCH, 'out[j] = 2.0')}\): TypingError: No "
                                      r"implementation of function Function\(<built-in function setitem>\) found for "
                                      r"signature: >>> setitem\(array\(float64, 1d, C\), int64, complex128\) \(the "
                                      r"derivatives call it with complex numbers: where it fills an array it made real, "
                                      r"np.zeros\(...\), make that array from its input instead, v \* 0.0\)$"),
    "a parameter's default of the wrong type": (MINE.replace("sigma = Param(0.5,", 'sigma = Param("0.5",'), "MyAdaptive",
                                                r"importing .*broken.py failed: ProtocolError: Param: the default '0.5' "
                                                r"is a string; expected a number .* \(line 40\)$"),
    "a trigger that gives an array": (MINE.replace("    def constants(A, B, K, L, c):",
                                                   "    def send_when(theta, sent):\n        return abs(theta - sent) > 0.1"
                                                   "\n\n    def constants(A, B, K, L, c):"), "MyAdaptive",
                                      r"protocol 'MyAdaptive' \(broken.py\): send_when\(\) returned ndarray of shape "
                                      r"\(6,\); expected a boolean \(True: the agent sends now\): one test of the whole "
                                      r"message, a norm \(sq\(x - sent\) > delta \* delta for a sent state x\) or np.any\(...\)$"),
    "abs of an array": (MINE.replace("    return mv(Acl, theta) + (alpha", "    return abs(mv(Acl, theta)) + (alpha"),
                        "MyAdaptive", r"numba cannot compile its equations \(the rate of theta \(theta_rate\(\)\), "
                                      r"broken.py, line 10\): TypingError: No implementation of function "
                                      r"Function\(<built-in function abs>\) found for signature: >>> abs\(array"),
}


#: what dacdr run and dacdr sweep print before they run a protocol file's code
NOTICE = "dacdr: running protocol code from {} (it runs as Python with your permissions)"


def test_run_and_sweep_say_which_protocol_file_they_run(tmp_path, capsys):
    """A protocol named by a file is code that runs: `dacdr run` and `dacdr sweep` (fresh
    processes, as a user runs them) print the file on stderr, once, before the run, as every
    path is printed (a shipped file by its name, one elsewhere by its path: the bad protocols'
    test below); a built-in protocol prints nothing of the kind (`dacdr run` in this process)."""
    import subprocess
    import sys
    root = Path(__file__).resolve().parents[1]
    lit = root / "experiments" / "literature"
    r = subprocess.run([sys.executable, "-m", "dacdr.cli", "run", "--no-figures", str(lit / "li2015.toml"),
                        "--plant", "linear", "--duration", "0.1", "--out", str(tmp_path / "run")], capture_output=True,
                       text=True, cwd=root, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stderr.splitlines().count(NOTICE.format("literature/li2015.py")) == 1, r.stderr   # a shipped file: its name
    camp = tmp_path / "c.toml"
    camp.write_text(f'[sweep]\nexperiment = "{lit / "li2015.toml"}"\nseeds = 2\n[sweep.set]\n'
                    '"experiment.duration" = 0.1\n"experiment.plant" = "linear"\n')
    r = subprocess.run([sys.executable, "-m", "dacdr.cli", "sweep", str(camp), "--out", str(tmp_path / "camp"),
                        "--workers", "0"], capture_output=True, text=True, cwd=root, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stderr.splitlines().count(NOTICE.format("literature/li2015.py")) == 1, r.stderr
    from dacdr.cli import main
    capsys.readouterr()
    assert main(["run", "--no-figures", "paper/case2", "--plant", "linear-sampled", "--duration", "0.1",
                 "--out", str(tmp_path / "builtin")]) == 0
    err = capsys.readouterr().err
    assert "protocol code" not in err, err


@pytest.mark.parametrize("command", ["design", "run"])
@pytest.mark.parametrize("label", list(BAD), ids=list(BAD))
def test_bad_protocols_are_refused_with_one_line_and_nothing_written(paper_dir, tmp_path, tmp_path_factory, capsys,
                                                                    label, command):
    source, cls, match = BAD[label]
    # the protocol's file at one path for the session, written once: what design compiled of it
    # (a Jacobian checked against the derived one), run reads from numba's cache
    d = shared_dir(tmp_path_factory) / "bad-protocols" / re.sub(r"\W+", "-", label)
    with held(shared_dir(tmp_path_factory) / "bad-protocols.lock"):
        d.mkdir(parents=True, exist_ok=True)
        if not (d / "broken.py").is_file():
            (d / "broken.py").write_text(source)
    for name, module in list(sys.modules.items()):
        if getattr(module, "__file__", None) == str(d / "broken.py"):
            del sys.modules[name]            # as in a fresh process: the file is loaded (and named) again
    doc = _case2(paper_dir, **{"class": f"{d / 'broken.py'}:{cls}"})
    if label == "an unknown parameter":
        doc["protocol"]["power"] = 1.0
    f = tmp_path / "exp.toml"
    f.write_text(dumps_toml(doc))
    out = tmp_path / "runs" / "run"
    code = main([command, str(f)] + (["--out", str(out)] if command == "run" else []))
    captured = capsys.readouterr()
    err = captured.err
    assert code == 2
    lines = err.strip().splitlines()
    assert lines[0] == NOTICE.format(d / "broken.py"), err    # which file of code it runs, before it runs it
    lines = lines[1:]
    assert len(lines) == 1 and lines[0].startswith("dacdr: error: ") and "Traceback" not in err, err
    assert re.search(match, lines[0]), lines[0]
    assert not (tmp_path / "runs").exists() and captured.out == ""


@pytest.mark.parametrize("plant, how", [("linear-sampled", 1.0), ("mujoco", 1.0), ("linear-sampled", 2.0)],
                         ids=["raises-linear-sampled", "raises-mujoco", "divides-by-zero"])
def test_an_equation_that_fails_inside_a_control_period_is_named(paper_dir, tmp_path, capsys, plant, how):
    """An equation that raises past a time inside a control period (at the second stage of the
    implicit step, t = 0.051 s of the period from 0.050 s, not at the period's start where Python
    would first look) stops the run in one line with the Python error, its equation, the follower
    by its id and the stage's time, exit code 2, nothing written; on the sampled plants as on the
    mujoco plant's compiled loop.  One that divides by zero there (numpy gives inf, numba's complex
    arithmetic of the derivatives raises) is said to give a value that is not finite."""
    protos = Path(__file__).parent / "failing_protocols.py"
    doc = _case2(paper_dir, **{"class": f"{protos}:LateFail", "how": how})
    doc["experiment"]["duration"] = 0.1
    f = tmp_path / "exp.toml"
    f.write_text(dumps_toml(doc))
    capsys.readouterr()
    assert main(["run", str(f), "--plant", plant, "--no-figures", "--out", str(tmp_path / "run")]) == 2
    captured = capsys.readouterr()
    lines = [ln for ln in captured.err.strip().splitlines() if "running protocol code" not in ln]
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    if how == 1.0:
        assert re.fullmatch(r"dacdr: error: RuntimeError: this protocol gives up past its time \(raised by protocol "
                            r"'LateFail' \(failing_protocols\.py\): the rate of theta \(late\(\)\), follower 1, "
                            r"t = 0\.051 s\); nothing of the run is kept", lines[0]), lines[0]
    else:
        assert re.fullmatch(r"dacdr: error: protocol 'LateFail' \(failing_protocols\.py\): its compiled rates failed "
                            r"for follower 1 at t = 0\.05\d* s, .* not finite .*; nothing of the run is kept",
                            lines[0]), lines[0]
    assert not (tmp_path / "run").exists()


def test_a_derivative_that_is_not_finite_is_named_on_the_continuous_reference(paper_dir, tmp_path, capsys):
    """A control saturated with np.tanh of a large argument (numba's complex tanh gives nan past a
    real part of some 355, numpy 1) has finite values but derivatives that are not: the continuous
    reference, which takes them, stops in one line that names the derivative, the follower
    and the time, exit code 2, nothing written (not the stiff solver's traceback)."""
    (tmp_path / "sat.py").write_text("import numpy as np\n" + MINE.replace(
        "        u = c * mv(K, theta)\n", "        u = c * mv(K, theta) + 50.0 * np.tanh(1e3 * mv(K, xi) / 50.0)\n"))
    doc = _case2(paper_dir, **{"class": "sat.py:MyAdaptive"})
    doc["experiment"]["duration"] = 0.1
    f = tmp_path / "exp.toml"
    f.write_text(dumps_toml(doc))
    capsys.readouterr()
    assert main(["run", str(f), "--plant", "linear", "--no-figures", "--out", str(tmp_path / "run")]) == 2
    captured = capsys.readouterr()
    lines = [ln for ln in captured.err.strip().splitlines() if "running protocol code" not in ln]
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    assert re.match(r"dacdr: error: protocol 'MyAdaptive' \(sat\.py\): the derivatives of its control by "
                    r"(its states|xi) \((Uq|Uxi)\) are not finite \(inf or nan\) for follower \d+ at t = [0-9.e-]+ s: .*np\.tanh", lines[0]), lines[0]
    assert not (tmp_path / "run").exists()


OUTPUTS = '''
from controllers import Output, Protocol, State, mv, quad


def energy(xi, Pinv):
    return quad(xi, Pinv)


def half(xi):
    return 0.5 * xi


class Watched(Protocol):
    """Case 1's static coupling, with what it logs beside its state."""

    w = State(initial=0.0, rate=lambda w: -w)
    V = Output(None, energy, doc="xi^T P^-1 xi")
    h = Output("n", half)

    def control(xi, K):
        return 40.0 * mv(K, xi)
'''


@pytest.mark.parametrize("plant", ["linear", "linear-sampled"])
def test_a_scalar_output_is_a_number_per_follower_as_a_scalar_state_is(paper_dir, tmp_path, plant):
    """An Output of size None is logged as a scalar state is, (samples, followers), and a vector
    one as (samples, followers, size): both the equations' values at the logged xi, computed here
    from the design's P^-1."""
    (tmp_path / "watched.py").write_text(OUTPUTS)
    doc = _case2(paper_dir, **{"class": "watched.py:Watched"})
    doc["protocol"] = {k: v for k, v in doc["protocol"].items() if k in ("class", "c")}
    doc["initial"] = {k: v for k, v in doc["initial"].items() if k in ("x", "d")}
    doc["experiment"]["duration"] = 0.3
    out, info, setup = _run(doc, tmp_path, plant)
    xi = out["xi"]
    assert out["V"].shape == xi.shape[:2] and out["h"].shape == xi.shape
    np.testing.assert_allclose(out["V"], np.einsum("tin,nm,tim->ti", xi, setup.design.Pinv, xi), rtol=1e-12)
    np.testing.assert_array_equal(out["h"], 0.5 * xi)
    # a key it does not declare, of a protocol of no parameters
    from dacdr.config import load_experiment
    from dacdr.errors import ConfigError
    doc["protocol"]["power"] = 2.0
    (tmp_path / "bad.toml").write_text(dumps_toml(doc))
    with pytest.raises(ConfigError, match=r"^unknown key protocol.power \(protocol 'Watched' has no parameters but "
                                          r"the design's c, mu, P and lmi_margin\)"):
        load_experiment(tmp_path / "bad.toml")


def test_an_equation_that_complex_step_cannot_differentiate_is_named_before_anything_runs(paper_dir, tmp_path, capsys):
    """abs() of a state in a rate: its complex step gives no derivative (Im |x + ih| = 0), so the
    derived Jacobian disagrees with central differences, and dacdr design refuses the protocol in
    one line naming the entry, the equation that gives it and what to write instead."""
    (tmp_path / "absolute.py").write_text(MINE.replace("    return filter_rate * (alpha - b)",
                                                       "    return filter_rate * abs(alpha - b)"))
    doc = _case2(paper_dir, **{"class": f"{tmp_path / 'absolute.py'}:MyAdaptive"})
    f = tmp_path / "exp.toml"
    f.write_text(dumps_toml(doc))
    assert main(["design", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0] == NOTICE.format(f.parent / "absolute.py"), err           # the file named first
    err = err[1:]
    assert len(err) == 1 and re.fullmatch(
        r"dacdr: error: protocol 'MyAdaptive' \(absolute.py\): the derived d b/d (alpha|b) of the rate of b "
        r"\(b_rate\(\)\) is 0 where central differences give -?[\d.e+-]+, at follower \d+: the rate of b "
        r"\(b_rate\(\)\) is not complex-differentiable there \(abs, comparisons, min or max of a state, xi or e\? "
        r"write x \* x, compare x.real\)", err[0]), err


def test_a_complex_number_stored_into_a_real_array_gets_the_hint_of_what_to_write():
    """An equation that fills an array it made real (np.zeros) compiles in its real copy and fails
    in its complex one (the derivatives by complex step); numba's own error for it, a setitem of a
    complex into a float64 array, element or slice, gets the hint of making the array from the
    input (x * 0.0), which then compiles; an error that is not about complex numbers gets none."""
    import numba
    from controllers.compile import _hint

    def fills(v):
        out = np.zeros(v.shape[0])
        for j in range(v.shape[0]):
            out[j] = 2.0 * v[j]
        return out

    def slices(v):
        out = np.zeros(v.shape[0])
        out[:] = 2.0 * v
        return out

    def fixed(v):
        out = v * 0.0
        for j in range(v.shape[0]):
            out[j] = 2.0 * v[j]
        return out

    real, cplx = np.ones(3), np.ones(3) + 1j
    for fn in (fills, slices):
        np.testing.assert_array_equal(numba.njit(fn)(real), 2.0 * real)
        with pytest.raises(numba.core.errors.TypingError) as failed:
            numba.njit(fn)(cplx)
        assert "setitem" in str(failed.value) and "complex128" in str(failed.value)
        assert _hint(failed.value) == (" (the derivatives run the equations on complex numbers, which an array "
                                       "made real, np.zeros(...), cannot hold: make that array from one of the "
                                       "equation's inputs instead, x * 0.0 for an input x)")
    np.testing.assert_array_equal(numba.njit(fixed)(cplx), 2.0 * cplx)
    with pytest.raises(numba.core.errors.TypingError) as other:
        numba.njit(lambda v: v.no_such_attribute)(real)
    assert _hint(other.value) == ""


def test_a_matrix_parameter_takes_its_shape_one_number_or_one_per_follower():
    """Param(shape=...): the key takes an array of that shape, or one number for every entry (so
    that a default of 0.0 is a zero vector); with per_agent, also one array per follower
    (N,) + shape; any other shape is refused naming the key, the shapes it takes and the one got.
    The array an equation reads is (N,) + shape for a per-agent parameter."""
    from controllers import Param, ProtocolError
    dims, ids = {"n": 4, "m": 2, "s": 2}, (1, 2, 3)
    offset = Param(0.0, shape=("n",))
    assert offset.parse(0.0, "protocol.h", followers=ids, dims=dims) == [0.0, 0.0, 0.0, 0.0]
    assert offset.parse([1, 2, 3, 4], "protocol.h", followers=ids, dims=dims) == [1.0, 2.0, 3.0, 4.0]
    with pytest.raises(ProtocolError, match=r"^protocol.h has the wrong shape; expected \(4,\) or one number \(every "
                                            r"entry\), got \(2,\)$"):
        offset.parse([1.0, 2.0], "protocol.h", followers=ids, dims=dims)
    each = Param(0.0, shape=("n",), per_agent=True)
    rows = [[float(i)] * 4 for i in ids]
    np.testing.assert_array_equal(each.array(each.parse(rows, "protocol.h", followers=ids, dims=dims), 3, dims),
                                  np.array(rows))
    np.testing.assert_array_equal(each.array(each.parse(2.5, "protocol.h", followers=ids, dims=dims), 3, dims),
                                  np.full((3, 4), 2.5))
    with pytest.raises(ProtocolError, match=r"^protocol.h has the wrong shape; expected \(4,\) or \(3, 4\) \(one per "
                                            r"follower \[1, 2, 3\]\) or one number \(every entry\), got \(2, 4\)$"):
        each.parse(rows[:2], "protocol.h", followers=ids, dims=dims)


def test_dacdr_protocols_describes_a_file_of_your_own(tmp_path, capsys):
    """``dacdr protocols FILE.py`` describes every protocol of a file of your own as it lists the
    shipped ones (states, parameters, what it sends), ``FILE.py:Class`` one of them; a file that
    is not there, a class it has not, a file that is not a protocol's, each in one line, exit 2."""
    mine = Path(__file__).parent / "my_adaptive.py"
    capsys.readouterr()
    assert main(["protocols", str(mine)]) == 0
    out = capsys.readouterr().out
    from dacdr.assets import shown
    assert out.startswith(f"MyAdaptive  (class = '{shown(mine)}:MyAdaptive')"), out     # the file as paths are shown
    for line in ("  state      theta", "  state      alpha", "  parameter  k ", "  parameter  sigma "):
        assert line in out, (line, out)
    assert main(["protocols", f"{mine}:MyAdaptive"]) == 0 and capsys.readouterr().out == out
    for given, said in [(str(tmp_path / "none.py"), "dacdr protocols: no file "),
                        (f"{mine}:Theirs", "my_adaptive.py has no class Theirs"),
                        (str(tmp_path / "exp.toml"), "a protocol's file, FILE.py or FILE.py:Class")]:
        assert main(["protocols", given]) == 2
        err = [ln for ln in capsys.readouterr().err.strip().splitlines() if "running protocol code" not in ln]
        assert len(err) == 1 and err[0].startswith("dacdr: error: ") and said in err[0], err
