"""The documentation against the code: README's size, links, the commands it shows, the pages.

* README.md is a user's guide of at most 8000 characters; the depth is in docs/.
* Every relative link (and image) in README.md and docs/*.md points at a file that exists, and
  an anchor into a Markdown page at one of its headings.
* Every ``dacdr <command>`` written in a code span or block names a real subcommand, and every
  ``--option`` after it on the same command is one its ``--help`` lists.
* Every test cited as ``tests/<file>.py::<name>`` exists.
* The docs pages exist, and the pages of the real conditions and the orbit name every key.
"""

from __future__ import annotations

import contextlib
import io
import re
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"

PAGES = ["validation", "performance", "testbed", "protocols", "faults", "campaigns", "orbit", "architecture",
         "conventions", "foxglove", "runs"]
MAX_README = 8000


def _documents() -> list[Path]:
    return [README, *sorted(DOCS.glob("*.md"))]


def _ids(paths):
    return [str(p.relative_to(ROOT)) for p in paths]


FENCE = re.compile(r"^[ \t]*(`{3,}|~{3,})[^\n]*\n(.*?)^[ \t]*\1[ \t]*$", re.S | re.M)
SPAN = re.compile(r"(`+)(.+?)\1", re.S)


def _split_code(text: str) -> tuple[str, list[str]]:
    """(the prose with code removed, the code: each fenced block's lines and each code span)."""
    code: list[str] = []

    def block(m):
        code.extend(m.group(2).splitlines())
        return "\n" * m.group(0).count("\n")

    prose = FENCE.sub(block, text)

    def span(m):
        code.append(" ".join(m.group(2).split()))        # a span is inline: its line breaks are spaces
        return " "

    prose = SPAN.sub(span, prose)
    return prose, code


# ------------------------------------------------------------------------------------ size and pages
def test_readme_is_at_most_8000_characters():
    n = len(README.read_text())
    assert n <= MAX_README, f"README.md has {n} characters; at most {MAX_README}: move depth into docs/"


@pytest.mark.parametrize("page", PAGES)
def test_docs_page_exists(page):
    path = DOCS / f"{page}.md"
    assert path.is_file(), f"docs/{page}.md is missing"
    assert path.read_text().startswith("# "), f"docs/{page}.md should open with a '# ' title"


def test_readme_links_every_docs_page():
    prose, _ = _split_code(README.read_text())
    linked = {Path(t.split("#")[0]).name for t in _link_targets(prose)}
    missing = [p for p in PAGES if f"{p}.md" not in linked]
    assert not missing, f"README.md links no docs page for: {', '.join(missing)}"


# ------------------------------------------------------------------------------------------- links
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def _link_targets(prose: str) -> list[str]:
    return [m.group(1) for m in LINK.finditer(prose)]


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: its text, lower case, without punctuation, spaces as '-'."""
    text = re.sub(r"`|\*\*|__", "", heading.strip())
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    text = re.sub(r"[^\w\- ]", "", text.lower())
    return text.replace(" ", "-")


@lru_cache(maxsize=None)
def _anchors(path: Path) -> frozenset:
    text = FENCE.sub("", path.read_text())
    seen: dict[str, int] = {}
    out = set()
    for m in re.finditer(r"^#{1,6}[ \t]+(.+?)[ \t]*#*[ \t]*$", text, re.M):
        s = _slug(m.group(1))
        k = seen.get(s, 0)
        seen[s] = k + 1
        out.add(s if k == 0 else f"{s}-{k}")
    return frozenset(out)


@pytest.mark.parametrize("doc", _documents(), ids=_ids(_documents()))
def test_relative_links_point_at_files(doc):
    prose, _ = _split_code(doc.read_text())
    bad = []
    for target in _link_targets(prose):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith("//"):
            continue                                  # http(s), mailto and the like
        path, _, fragment = target.partition("#")
        if not path:
            where = doc                               # an anchor into this page
        else:
            where = (doc.parent / path).resolve()
            if not where.exists():
                bad.append(f"{target}: no file {where.relative_to(ROOT) if ROOT in where.parents else where}")
                continue
        if fragment and where.suffix == ".md" and where.is_file() and fragment not in _anchors(where):
            bad.append(f"{target}: no heading with the anchor #{fragment} in {where.name}")
    assert not bad, f"{doc.relative_to(ROOT)}: broken links:\n" + "\n".join(bad)


# ---------------------------------------------------------------------------------------- commands
def _help(argv: list[str]) -> str:
    from dacdr.cli import build_parser

    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        build_parser().parse_args([*argv, "--help"])
    return out.getvalue()


@lru_cache(maxsize=None)
def _subcommands() -> frozenset:
    m = re.search(r"\{([\w,-]+)\}", _help([]))
    assert m, "dacdr --help lists no subcommands"
    return frozenset(m.group(1).split(","))


@lru_cache(maxsize=None)
def _options(command: str) -> frozenset:
    return frozenset(re.findall(r"(?<![\w-])(--[a-z][\w-]*)", _help([command])))


def _commands(code_line: str):
    """(subcommand, [options]) of each ``dacdr`` command on a line of code: one that starts a
    shell command (after nothing, ``$``, ``&&``, ``||``, ``;`` or `` | ``), the program named
    ``dacdr`` or ``.../dacdr``."""
    line = code_line.replace("\\|", "|")
    line = re.sub(r"(^|\s)#.*$", "", line)           # a shell comment
    for segment in re.split(r"&&|\|\||;|\s\|\s", line):
        words = segment.split()
        if words and words[0] == "$":
            words = words[1:]
        if len(words) < 2 or not (words[0] == "dacdr" or words[0].endswith("/dacdr")):
            continue
        options = []
        for w in words[2:]:
            w = w.strip("[](),.'\"")
            m = re.match(r"(--[a-z][\w-]*)", w)
            if m:
                options.append(m.group(1))
        yield words[1], options


def test_the_command_parser_of_commands_in_docs():
    """The parser this test relies on, on lines of the kinds the docs have."""
    got = list(_commands(".venv/bin/dacdr sweep studies/x --keep summaries && .venv/bin/dacdr report campaigns/x"))
    assert got == [("sweep", ["--keep"]), ("report", [])]
    assert list(_commands("dacdr run FILE [--out DIR] [--plant mujoco\\|linear] [--set KEY=VALUE ...]")) == [
        ("run", ["--out", "--plant", "--set"])]
    assert list(_commands("import dacdr")) == [] and list(_commands("from dacdr import x")) == []
    assert list(_commands("dacdr.load_run(path)")) == []
    assert list(_commands("dacdr run a.toml  # then --nothing here")) == [("run", [])]


@pytest.mark.parametrize("doc", _documents(), ids=_ids(_documents()))
def test_commands_in_code_are_real(doc):
    _, code = _split_code(doc.read_text())
    bad = []
    for line in code:
        for command, options in _commands(line):
            if command not in _subcommands():
                if re.fullmatch(r"[a-z][\w-]*", command):           # not a placeholder such as <cmd>
                    bad.append(f"`dacdr {command}`: no such command (dacdr --help: {', '.join(sorted(_subcommands()))})")
                continue
            for opt in options:
                if opt not in _options(command):
                    bad.append(f"`dacdr {command} {opt}`: dacdr {command} --help has no {opt}")
    assert not bad, f"{doc.relative_to(ROOT)}:\n" + "\n".join(sorted(set(bad)))


# ----------------------------------------------------------------------------------- cited tests
CITED = re.compile(r"tests/(test_\w+\.py)::(test_\w+)")


@pytest.mark.parametrize("doc", _documents(), ids=_ids(_documents()))
def test_cited_tests_exist(doc):
    text = doc.read_text()
    bad = []
    for m in CITED.finditer(text):
        path = ROOT / "tests" / m.group(1)
        if not path.is_file():
            bad.append(f"{m.group(0)}: no file tests/{m.group(1)}")
        elif not re.search(rf"^def {m.group(2)}\(", path.read_text(), re.M):
            bad.append(f"{m.group(0)}: no test {m.group(2)} in tests/{m.group(1)}")
    assert not bad, f"{doc.relative_to(ROOT)}:\n" + "\n".join(bad)


# --------------------------------------------------------------------------- every key documented
def undocumented_condition_keys(page: str) -> list[str]:
    """The keys of the real conditions (``SECTIONS``, and ``[graph]``'s schedule keys) that no row
    of the faults page's key table names under their own section: a row whose key cell names
    ``[section]`` (or ``[[section.table]]``) documents the keys it names as words, for that section
    only (``delay`` in the ``[network]`` row says nothing of ``[sensing] delay``)."""
    from dacdr.faults.spec import SCHEDULE_KEYS, SECTIONS

    cells = [line.split(" | ")[0] for line in page.splitlines() if line.startswith("| `")]
    missing = []
    for section, keys in [*SECTIONS.items(), ("graph", SCHEDULE_KEYS)]:
        text = " ".join(c for c in cells if f"[{section}]" in c or f"[[{section}." in c)
        for key in sorted(keys):
            table = f"[[{section}.{key}]]"
            if table not in text and not re.search(rf"(?<![\w.]){re.escape(key)}(?![\w])", text.replace(table, "")):
                missing.append(f"{section}.{key}")
    return missing


def test_faults_page_names_every_key_of_the_real_conditions():
    page = (DOCS / "faults.md").read_text()
    assert undocumented_condition_keys(page) == []
    for key in ("gilbert_elliott", "loss_bad", "loss_good", "on_loss", "down", "uniform", "tau", "std", "stuck-on",
                "silent", "dead", "pwm", "continuous", "weights", "edge = [receiver, sender]"):
        assert key in page, key


def test_the_key_check_reads_each_section_apart():
    """A key documented for one section is not documented for another: without the ``[sensing]
    delay`` row, ``sensing.delay`` is missing although ``[network] delay`` is there."""
    page = (DOCS / "faults.md").read_text()
    row = next(line for line in page.splitlines() if line.startswith("| `[sensing] delay`"))
    assert undocumented_condition_keys(page.replace(row + "\n", "")) == ["sensing.delay"]
    row = next(line for line in page.splitlines() if line.startswith("| `[[thrusters.fault]]"))
    assert undocumented_condition_keys(page.replace(row + "\n", "")) == ["thrusters.fault"]


def test_orbit_page_names_every_key_of_the_orbit():
    from dacdr.config import ORBIT_KEYS as KEYS

    page = (DOCS / "orbit.md").read_text()
    for key in sorted(KEYS) + ["density", "scale_height"]:
        assert f"\n{key} = " in page or f"{{ {key} = " in page or f", {key} = " in page, key
    for key in ("drag_area", "drag_coefficient", "attitude_hold", "initial.offset"):
        assert key in page, key


def test_the_protocols_walkthrough_is_the_shipped_example():
    """docs/protocols.md's li2015.py and li2015.toml, copied from the page alone, are the shipped
    experiments/literature files: the Python block is li2015.py's code (its module docstring
    aside), and its two TOML blocks together are li2015.toml's document (comments aside)."""
    import tomllib
    page = (ROOT / "docs" / "protocols.md").read_text()
    walk = page[page.index("## A protocol from nothing"):page.index("### 3. Check it")]
    python = re.findall(r"```python\n(.*?)```", walk, re.S)
    toml = re.findall(r"```toml\n(.*?)```", walk, re.S)
    lit = ROOT / "experiments" / "literature"
    assert len(python) == 1 and _code(python[0]) == _code((lit / "li2015.py").read_text())
    assert len(toml) == 2 and tomllib.loads("".join(toml)) == tomllib.loads((lit / "li2015.toml").read_text())


def _code(source: str) -> str:
    """A module's code as its syntax tree, without its module docstring."""
    import ast
    body = ast.parse(source).body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]
    return ast.dump(ast.Module(body=body, type_ignores=[]))
