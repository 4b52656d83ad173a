"""What the command line lists and how it prints paths.

* ``dacdr experiments`` lists the shipped experiments and campaigns apart, each by the name the
  commands take and the first line of its file's leading comment, never a path of the installed
  package.
* A path is printed as the user can use it: a shipped file by its name (``paper/case2``), a path
  under the working directory relative to it (:func:`dacdr.assets.shown`).
* A campaign file given to ``dacdr run`` (an experiment file to ``dacdr sweep``) is one line
  naming the command that takes it, exit code 2.
* A reader that closes the pipe early ends the command quietly: exit code 0, nothing on stderr.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import dacdr
from dacdr.assets import experiments_dir, shown
from dacdr.cli import main

ROOT = Path(__file__).resolve().parents[1]
PKG = Path(dacdr.__file__).resolve().parent.parent        # the installed copy (here the checkout)
SHIPPED = sorted((ROOT / "experiments").rglob("*.toml"))


def _no_installed_path(text: str) -> None:
    assert str(PKG) not in text and "site-packages" not in text and str(experiments_dir()) not in text, text


def _first_comment(path: Path) -> str:
    """The file's first line, which is its description: ``# `` and a closing ``.`` or ``:`` off."""
    first = path.read_text(encoding="utf-8").splitlines()[0]
    assert first.startswith("# "), f"{path.name} does not start with a comment line: {first!r}"
    return first[2:].strip().rstrip(".:")


def _name(path: Path) -> str:
    return path.relative_to(ROOT / "experiments").with_suffix("").as_posix()


@pytest.mark.parametrize("path", SHIPPED, ids=[_name(p) for p in SHIPPED])
def test_every_shipped_file_starts_with_a_one_line_description(path):
    """Line 1 is a comment that says in one whole sentence what the file is (it ends with a full
    stop or a colon, so the listing never shows half a sentence), short enough for one line."""
    first = path.read_text(encoding="utf-8").splitlines()[0]
    assert first.startswith("# ") and first.rstrip()[-1] in ".:", first
    assert 20 <= len(first) <= 110, (len(first), first)


def test_experiments_lists_experiments_and_campaigns_apart(tmp_path, monkeypatch, capsys):
    """From a directory outside the checkout: two sections; each shipped file in the one of its
    kind (a campaign has a [sweep] table), by its name and its description; no absolute path."""
    monkeypatch.chdir(tmp_path)
    assert main(["experiments"]) == 0
    out = capsys.readouterr().out
    _no_installed_path(out)
    head, _, tail = out.partition("\n\n")
    assert head.splitlines()[0] == "experiments (dacdr run NAME, dacdr design NAME):"
    assert tail.splitlines()[0] == "campaigns (dacdr sweep NAME):"
    row = re.compile(r"^  (\S+) +(\S.*)$")
    listed = {}
    for section, kind in ((head, "experiment"), (tail, "campaign")):
        for line in section.splitlines()[1:]:
            m = row.match(line)
            assert m, line
            listed[m.group(1)] = (kind, m.group(2))
    want = {}
    for path in SHIPPED:
        kind = "campaign" if "sweep" in tomllib.loads(path.read_text()) else "experiment"
        want[_name(path)] = (kind, _first_comment(path))
    assert listed == want
    assert listed["paper/case2"][0] == "experiment" and listed["orbit/observer_absorbs"][0] == "campaign"
    assert listed["paper/case2"][1] == ("The paper's Section V, Case 2: Theorem 2 (adaptive observer with low-pass "
                                        "filter)")


def test_shown_names_a_shipped_file_and_a_path_under_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert shown(experiments_dir() / "paper" / "case2.toml") == "paper/case2"
    assert shown(experiments_dir() / "literature" / "li2015.py") == "literature/li2015.py"
    assert shown(tmp_path / "runs" / "a") == str(Path("runs") / "a")
    assert shown("runs/a") == "runs/a"                              # relative: as given
    assert shown("/elsewhere/run") == "/elsewhere/run"              # outside both: as given


@pytest.mark.parametrize("name, protocol", [("paper/case2", "adaptive  (built in)"),
                                            ("literature/li2015", "li2015  (literature/li2015.py:Li2015)")])
def test_design_prints_the_shipped_name(tmp_path, monkeypatch, capsys, name, protocol):
    """The experiment by its shipped name, a shipped protocol's file by its name too (text and
    JSON), from a directory outside the checkout."""
    import json
    monkeypatch.chdir(tmp_path)
    assert main(["design", name]) == 0
    out = capsys.readouterr().out
    _no_installed_path(out)
    assert f"  ({name})\n" in out.splitlines(keepends=True)[0]
    assert f"protocol     {protocol}\n" in out
    if name == "paper/case2":          # the protocol's states' initial values as the file writes them
        states = [ln.split("(", 1)[1].split(")")[0] for ln in out.splitlines() if ln.startswith("  state ")]
        assert states == ["size n; initial uniform in [-10.0, 10.0]", "scalar; initial uniform in [3.0, 10.0]",
                          "scalar; initial uniform in [0.0, 2.0]", "size s, linear; initial uniform in [-10.0, 10.0]"]
        assert "  output     dhat (size s per follower, logged, where observer is true): (7)'s estimate dhat_i\n" in out
        assert "equations: run in Python at 3 states of followers [1, 3, 5]: " in out   # by id, not row
        omega = tomllib.loads((experiments_dir() / "paper" / "case2.toml").read_text())["disturbance"]["omega"]
        by = "; ".join(f"{f}: {w:g}" for f, w in zip(range(1, 6), omega))
        assert ("  [ok] exosystems: Assumption 2: every follower's S_i has distinct eigenvalues on the imaginary axis "
                f"(frequencies, rad/s, by follower: {by})\n") in out
    assert main(["design", "--json", name]) == 0
    text = capsys.readouterr().out
    _no_installed_path(text)
    assert json.loads(text)["protocol"]["class"] == (None if "built in" in protocol else "literature/li2015.py:Li2015")


def test_design_says_the_initial_values_the_experiment_gives_not_the_protocols_defaults(capsys):
    """``[initial]`` values set by the experiment (here by --set: a number, a uniform range other
    than the declared one, one value per follower) are what ``dacdr design`` says of the states,
    in the text and the JSON; a state the file leaves alone keeps its declared default."""
    import json
    from controllers import BUILT_IN
    declared = BUILT_IN["adaptive"].states
    sets = ["--set", "initial.alpha=2.5", "--set", "initial.theta={uniform=[-1,1]}",
            "--set", "initial.b=[0.1,0.2,0.3,0.4,0.5]"]
    assert main(["design", "paper/case2", *sets]) == 0
    out = capsys.readouterr().out
    states = {ln.split()[1]: ln.split("(", 1)[1].split(")")[0] for ln in out.splitlines() if ln.startswith("  state ")}
    assert states == {"theta": "size n; initial uniform in [-1.0, 1.0]", "alpha": "scalar; initial 2.5",
                      "b": "scalar; initial [0.1, 0.2, 0.3, 0.4, 0.5]",
                      "z": "size s, linear; initial uniform in [-10.0, 10.0]"}
    assert declared["alpha"].initial != 2.5 and "initial 2.5" not in declared["alpha"].describe()
    assert main(["design", "--json", "paper/case2", *sets]) == 0
    said = json.loads(capsys.readouterr().out)["protocol"]["states"]
    assert said["alpha"].startswith("alpha (scalar; initial 2.5)") and "[0.1, 0.2, 0.3, 0.4, 0.5]" in said["b"]


def _one_line(capsys) -> str:
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in cap.err and cap.out == "", cap
    _no_installed_path(cap.err)
    return lines[0]


@pytest.mark.parametrize("argv, line", [
    (["run", "orbit/observer_absorbs"], "dacdr: error: orbit/observer_absorbs is a campaign file (it has a [sweep] "
                                        "table), not an experiment: run it with dacdr sweep orbit/observer_absorbs"),
    (["design", "studies/sigma_filter"], "dacdr: error: studies/sigma_filter is a campaign file (it has a [sweep] "
                                         "table), not an experiment: run it with dacdr sweep studies/sigma_filter"),
    (["sweep", "paper/case2"], "dacdr: error: paper/case2 has no [sweep] table, so it is no campaign file: an "
                               "experiment file runs with dacdr run paper/case2"),
])
def test_a_file_given_to_the_other_command_says_which_to_use(tmp_path, monkeypatch, capsys, argv, line):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert _one_line(capsys) == line
    assert list(tmp_path.iterdir()) == []


def test_a_campaign_or_experiment_of_your_own_by_its_path(tmp_path, monkeypatch, capsys):
    """The same lines for your own files, named as you gave them (relative) or relative to the
    working directory (given absolute)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine").mkdir()
    camp = tmp_path / "mine" / "c.toml"
    camp.write_text('[sweep]\nexperiment = "paper/case2"\n[sweep.grid]\n"protocol.sigma" = [0.0]\n')
    exp = tmp_path / "mine" / "e.toml"
    exp.write_text((ROOT / "experiments" / "paper" / "case2.toml").read_text())
    assert main(["run", str(camp)]) == 2
    assert _one_line(capsys).endswith(f"run it with dacdr sweep {Path('mine', 'c.toml')}")
    assert main(["sweep", "mine/e.toml"]) == 2
    assert _one_line(capsys).endswith("an experiment file runs with dacdr run mine/e.toml")


def test_error_lines_show_paths_relative_to_the_working_directory(tmp_path, monkeypatch, capsys):
    """Paths given absolute come back relative to the working directory in the error lines of
    design, run, render, layout, sweep and load_campaign (a campaign's experiment not found)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "keep.txt").write_text("mine")
    (tmp_path / "broken.toml").write_text("[experiment\n")
    camp = tmp_path / "c.toml"
    camp.write_text('[sweep]\nexperiment = "nothere"\n[sweep.grid]\n"protocol.sigma" = [0.0]\n')
    cases = [
        (["design", str(tmp_path / "broken.toml")], "dacdr: error: broken.toml is not valid TOML: "),
        (["run", str(tmp_path / "nope.toml")], "dacdr: error: cannot read experiment file nope.toml: "),
        (["run", "paper/case2", "--out", str(tmp_path / "taken"), "--plant", "linear"],
         "dacdr: error: --out taken already exists and is not empty; choose another directory"),
        (["render", str(tmp_path / "norun")], "dacdr: error: no run log at norun"),
        (["layout", str(tmp_path / "taken")], "dacdr: error: no run log at taken/run.mcap"),
        (["sweep", str(camp)], "dacdr: error: sweep.experiment = 'nothere': no such file beside c.toml and no "
                               "shipped experiment of that name"),
    ]
    for argv, start in cases:
        assert main(argv) == 2, argv
        line = _one_line(capsys)
        assert line.startswith(start), (argv, line)
        assert str(tmp_path) not in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.toml", "c.toml", "taken"]


def _dacdr() -> list[str]:
    script = shutil.which("dacdr", path=str(Path(sys.executable).parent))
    return [script] if script else [sys.executable, "-m", "dacdr.cli"]


@pytest.mark.parametrize("argv", [["design", "--json", "paper/case2"], ["experiments"], ["protocols"]])
@pytest.mark.parametrize("reader", ["head -1", "true"])
def test_a_closed_pipe_ends_quietly(tmp_path, argv, reader):
    """``dacdr design --json paper/case2 | head -1``: head takes its line and closes the pipe;
    dacdr exits 0 with nothing on stderr (no "Broken pipe", no "Exception ignored").  ``| true``
    closes it before dacdr writes anything, so the write surely finds the pipe closed."""
    import shlex
    cmd = " ".join(shlex.quote(a) for a in _dacdr() + argv)
    proc = subprocess.run(["bash", "-c", f"{cmd} 2>err.txt | {reader}; echo ${{PIPESTATUS[0]}}"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    *shown_lines, code = proc.stdout.splitlines()
    assert code == "0", (code, (tmp_path / "err.txt").read_text())
    assert (tmp_path / "err.txt").read_text() == ""
    first = {"design": "{", "experiments": "experiments (dacdr run NAME, dacdr design NAME):",
             "protocols": "static  (built in: kind = 'static')"}[argv[0]]
    assert shown_lines == ([first] if reader == "head -1" else [])


def test_design_of_a_containment_says_where_each_follower_goes(capsys, paper_dir):
    """With several leaders ``dacdr design`` prints W (Lemma 5), and its JSON holds it: the
    Laplacian of the file's edges built here by hand, W = -(L1)^-1 L2, nonnegative with unit rows;
    with one leader there is no W."""
    import json

    import numpy as np
    g = tomllib.loads((paper_dir / "containment.toml").read_text())["graph"]
    leaders = sorted(g["leaders"])
    followers = sorted({k for e in g["edges"] for k in e} - set(leaders))
    agents = followers + leaders
    L = np.zeros((len(agents), len(agents)))
    for i, j in g["edges"]:                                  # [receiver, sender], unit weights
        L[agents.index(i), agents.index(j)] -= 1.0
        L[agents.index(i), agents.index(i)] += 1.0
    N = len(followers)
    W = -np.linalg.solve(L[:N, :N], L[:N, N:])
    assert main(["design", "--json", "paper/containment"]) == 0
    said = json.loads(capsys.readouterr().out)["containment"]
    assert said["followers"] == followers and said["leaders"] == leaders
    np.testing.assert_allclose(said["W"], W, rtol=1e-12, atol=1e-15)
    assert np.all(W >= 0) and np.allclose(W.sum(axis=1), 1.0)
    assert main(["design", "paper/containment"]) == 0
    assert "containment  the followers go to x_F* = (W (x) I) x_L" in capsys.readouterr().out
    assert main(["design", "--json", "paper/case2"]) == 0
    assert "containment" not in json.loads(capsys.readouterr().out)


def test_a_misspelt_shipped_experiment_is_refused_with_the_one_meant(tmp_path, monkeypatch, capsys):
    """A name one letter off a shipped experiment's (``paper/case_2``, ``paper/cas2``) is refused in
    one line that names the shipped one it is closest to and where the list is; a name close to none
    says only where the list is; a campaign's ``sweep.experiment`` the same."""
    monkeypatch.chdir(tmp_path)
    listing = "dacdr experiments lists the shipped ones)"
    for name, meant in [("paper/case_2", "paper/case2"), ("paper/cas2", "paper/case2"),
                        ("robustness/los", "robustness/loss"), ("nothing/like/this", None)]:
        assert main(["design", name]) == 2
        hint = f" (did you mean {meant}? " if meant else " ("
        assert capsys.readouterr().err.splitlines() == [
            f"dacdr: error: cannot read experiment file {name}: No such file or directory{hint}{listing}"]
    camp = tmp_path / "c.toml"
    camp.write_text('[sweep]\nexperiment = "paper/case_1"\n[sweep.grid]\n"protocol.sigma" = [0.0]\n')
    assert main(["sweep", str(camp)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "dacdr: error: sweep.experiment = 'paper/case_1': no such file beside c.toml and no shipped experiment of that "
        f"name (did you mean paper/case1? {listing}"]


def test_design_marks_the_parameters_the_file_leaves_to_their_defaults(tmp_path, paper_dir, capsys):
    """A parameter neither the file nor ``--set`` gives is said to be the default, in the text and
    in the JSON's ``defaults``; one given (even at the default's value) is not."""
    import json

    from dacdr.tomlio import dumps_toml
    doc = tomllib.loads((paper_dir / "case2.toml").read_text())
    for key in ("k", "observer"):
        del doc["protocol"][key]
    f = tmp_path / "c.toml"
    f.write_text(dumps_toml(doc))
    assert main(["design", str(f), "--set", "protocol.filter_rate=1.0"]) == 0
    lines = {ln.split()[1]: ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("  parameter ")}
    assert sorted(lines) == ["filter_rate", "k", "observer", "sigma"]
    marked = sorted(name for name, ln in lines.items() if "(the default; not in the file)" in ln)
    assert marked == ["k", "observer"], lines
    assert main(["design", "--json", str(f)]) == 0
    assert json.loads(capsys.readouterr().out)["protocol"]["defaults"] == ["k", "observer"]


def test_a_mistyped_path_to_your_own_copy_is_refused_never_the_shipped_file(tmp_path, monkeypatch, capsys):
    """In a folder with its own ``experiments/paper/case2.toml`` (another name, another sigma): a
    path to it with another ending (``.tom``) or a shipped name with one (``paper/case2.xyz``) is
    refused (exit 2, one line, the copy it is closest to named) and never runs the shipped file in
    its place; the path without its ending is the folder's copy; the shipped name alone is the
    shipped file."""
    import json
    from dacdr.tomlio import dumps_toml
    doc = tomllib.loads((experiments_dir() / "paper" / "case2.toml").read_text())
    doc["experiment"]["name"], doc["protocol"]["sigma"] = "my-case2", 1.75
    (tmp_path / "experiments" / "paper").mkdir(parents=True)
    (tmp_path / "experiments" / "paper" / "case2.toml").write_text(dumps_toml(doc))
    monkeypatch.chdir(tmp_path)
    for name, said in (("experiments/paper/case2.tom", "(did you mean experiments/paper/case2.toml?)"),
                       ("paper/case2.xyz", "(did you mean paper/case2? ")):
        assert main(["design", name]) == 2, name
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"dacdr: error: cannot read experiment file {name}") and said in err[0]
    assert main(["run", "experiments/paper/case2.tom", "--out", "r"]) == 2
    capsys.readouterr()
    assert not (tmp_path / "r").exists()
    for name, sigma in (("experiments/paper/case2", 1.75), ("experiments/paper/case2.toml", 1.75), ("paper/case2", 0.5)):
        assert main(["design", "--json", name]) == 0
        assert json.loads(capsys.readouterr().out)["protocol"]["params"]["sigma"] == sigma, name
