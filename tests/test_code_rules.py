"""Rules of the code base, checked over its source.

* No module reaches into a dependency's private names: an attribute with a leading underscore
  (not a dunder) is read only where the project itself defines that name, and nothing private
  is imported from another package.
* Configuration is data: ``dacdr/config.py`` imports none of graphs, models, design, nor the
  controllers' compiled runtime; of ``controllers`` only a protocol's description and its loading
  (``controllers.protocol``, ``controllers.custom``: a protocol declares the keys of ``[protocol]``
  and ``[initial]``).
* The layout table of the README matches the tree.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = ("dacdr", "controllers", "tests", "benchmarks", "experiments")
SOURCES = sorted(p for d in ("dacdr", "controllers", "benchmarks", "experiments") for p in (ROOT / d).rglob("*.py"))


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _defined_names(trees) -> set[str]:
    """Every private name the project defines: functions, classes, arguments, assignment targets
    (``x._y = ...`` too), dataclass fields, ``__slots__`` entries, imports of its own modules."""
    names: set[str] = set()
    for tree in trees:
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                names.add(node.name)
            elif isinstance(node, ast.arg):
                names.add(node.arg)
            elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                names.add(node.id)
            elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
                names.add(node.attr)
            elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                names.add(node.target.id)
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and re.fullmatch(r"_\w+", node.value):
                names.add(node.value)                              # __slots__ entries, getattr of our own
            elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in OURS:
                names.update(a.asname or a.name for a in node.names)
    return {n for n in names if _private(n)}


def _trees():
    return {p: ast.parse(p.read_text(), filename=str(p)) for p in SOURCES}


def _our_methods_and_module_names(trees) -> tuple[set[str], set[str]]:
    """The private names another object of ours may be asked for: methods of our classes
    (``g._check_reachable``), and module-level names of our modules (``forces._native``, read on a
    name the module imported from one of ours)."""
    methods: set[str] = set()
    module_level: set[str] = set()
    for tree in trees:
        for node in tree.body:
            if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
                module_level.add(node.name)
            elif isinstance(node, ast.Assign):
                module_level.update(t.id for t in node.targets if isinstance(t, ast.Name))
            if isinstance(node, ast.ClassDef):
                methods.update(n.name for n in node.body if isinstance(n, ast.FunctionDef))
    return {n for n in methods if _private(n)}, {n for n in module_level if _private(n)}


def _our_imports(tree) -> set[str]:
    """Names a module binds to something imported from one of our packages."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in OURS:
            names.update(a.asname or a.name for a in node.names)
        elif isinstance(node, ast.Import):
            names.update(a.asname or a.name.split(".")[0] for a in node.names if a.name.split(".")[0] in OURS)
    return names


#: names with a leading underscore that the standard library documents as public, by module
DOCUMENTED = {"os": {"_exit"}}


def private_reads(trees: dict) -> list[str]:
    """Every place in ``trees`` ({name: ast}) that reads a private name that is not ours: an
    attribute with a leading underscore read on ``self``/``cls`` that the project never defines
    (a dependency's base class's), read on any other object unless it is a method of one of our
    classes or a module-level name of one of our modules, a private module or name imported from
    another package, or ``getattr`` of one."""
    ours = _defined_names(trees.values())
    methods, module_level = _our_methods_and_module_names(trees.values())
    found = []
    for rel, tree in trees.items():
        imported = _our_imports(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and _private(node.attr) and isinstance(node.ctx, ast.Load):
                base = node.value.id if isinstance(node.value, ast.Name) else None
                allowed = (ours if base in ("self", "cls") else
                           methods | module_level if base in imported else methods)
                if node.attr not in allowed and node.attr not in DOCUMENTED.get(base, ()):
                    found.append(f"{rel}:{node.lineno}: .{node.attr}")
            elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] not in OURS:
                if _private(node.module.split(".")[-1]) or any(_private(a.name) for a in node.names):
                    found.append(f"{rel}:{node.lineno}: from {node.module} import "
                                 f"{', '.join(a.name for a in node.names)}")
            elif isinstance(node, ast.Import):
                found += [f"{rel}:{node.lineno}: import {a.name}" for a in node.names
                          if a.name.split(".")[0] not in OURS and any(_private(p) for p in a.name.split("."))]
            elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("getattr", "setattr",
                  "hasattr") and len(node.args) > 1 and isinstance(node.args[1], ast.Constant)
                  and isinstance(node.args[1].value, str) and _private(node.args[1].value)
                  and node.args[1].value not in methods | module_level):
                found.append(f"{rel}:{node.lineno}: {node.func.id}(..., {node.args[1].value!r})")
    return found


def test_no_module_reaches_into_a_dependencys_private_names():
    trees = {str(p.relative_to(ROOT)): t for p, t in _trees().items()}
    found = private_reads(trees)
    assert not found, "private names of other packages:\n" + "\n".join(found)


def test_the_check_sees_a_private_name_of_a_dependency():
    """The check itself (the same function, over the project's sources and one more module): a
    module reading mujoco's ``_address``, another object's ``_writer`` (a name the project uses
    for an attribute of its own), a dependency's base class's private attribute through ``self``,
    a private ``getattr`` or a private module is caught; a method of one of our classes on one of
    our objects is not, nor a name the standard library documents (``os._exit``), while another
    private name of the same module is."""
    trees = {str(p.relative_to(ROOT)): t for p, t in _trees().items()}
    assert "_writer" in _our_methods_and_module_names(trees.values())[1]     # a name of ours (a function)
    toy = ast.parse("import mujoco\nd = mujoco.MjData(m)\na = d._address\nb = getattr(w, '_Writer__chunk_builder')\n"
                    "from foxglove._foxglove_py import BaseChannel\nc = log._writer\n"
                    "class Mine(Base):\n    def f(self):\n        return self._base_private\n"
                    "def ok(g):\n    return g._check_reachable(0)\n"
                    "import os\nos._exit(0)\nos._wrap_close\n")
    found = sorted(f for f in private_reads({**trees, "toy.py": toy}) if f.startswith("toy.py"))
    assert found == ["toy.py:14: ._wrap_close", "toy.py:3: ._address", "toy.py:4: getattr(..., '_Writer__chunk_builder')",
                     "toy.py:5: from foxglove._foxglove_py import BaseChannel", "toy.py:6: ._writer",
                     "toy.py:9: ._base_private"], found


def _imports(path):
    tree = ast.parse(path.read_text())
    modules, names = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            modules.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            modules.update(a.name for a in node.names)
    return modules, names


@pytest.mark.parametrize("module", ["dacdr.graphs", "dacdr.models", "dacdr.design", "controllers.compile",
                                    "controllers.bound", "controllers.kernels", "controllers.agent", "controllers.derive",
                                    "controllers.abi", "controllers.paper"])
def test_config_imports_none_of_the_things_it_describes(module):
    modules, names = _imports(ROOT / "dacdr" / "config.py")
    imported = modules | names
    assert not any(m == module or m.startswith(module + ".") for m in imported), sorted(imported)
    assert not re.search(r"\b(build_graph|build_model|exosystems|bind)\b", (ROOT / "dacdr" / "config.py").read_text())


def test_config_reads_only_a_protocols_description():
    """Of controllers, config imports the description and its loader, which import only
    descriptions themselves (the paper's protocols, their helpers): no compiled runtime (a
    protocol's equations are compiled when a setup is built)."""
    modules, _ = _imports(ROOT / "dacdr" / "config.py")
    assert {m for m in modules if m.split(".")[0] == "controllers"} == {"controllers.protocol", "controllers.custom"}
    descriptions = {"controllers.protocol", "controllers.paper", "controllers.ops"}
    for name in ("protocol.py", "custom.py", "paper.py", "ops.py"):
        mods, _ = _imports(ROOT / "controllers" / name)
        ours = {m for m in mods if m.split(".")[0] == "controllers"}
        assert ours <= descriptions, (name, ours)


def _layout_rows():
    text = (ROOT / "README.md").read_text()
    block = text[text.index("## Layout"):]
    block = block[:block.index("\n## ", 4)]
    rows = []
    for line in block.splitlines():
        if not line.startswith("| `"):
            continue
        cell = line.split("|")[1]
        paths, base = [], ""
        for span in re.findall(r"`([^`]+)`", cell):
            if "/" in span.rstrip("/"):
                base = span.rsplit("/", 1)[0] + "/" if not span.endswith("/") else ""
                paths.append(span)
            else:
                paths.append(base + span if span.endswith(".py") else span)
        rows.append(paths)
    return rows


def test_readme_layout_matches_the_tree():
    """Every path of the README's layout table exists, and every package, top-level folder and
    module of dacdr is in it (a module by its own name or by its package)."""
    listed = [p for row in _layout_rows() for p in row]
    assert listed
    for p in listed:
        assert (ROOT / p).exists(), f"README layout names {p}, which is not in the tree"
    named = {p.rstrip("/") for p in listed}
    for d in ("controllers", "experiments", "mjcf", "benchmarks", "docs", "tests", "dacdr/plants", "dacdr/testbed",
              "dacdr/faults", "dacdr/campaigns"):
        if (ROOT / d).is_dir() and d not in ("docs", "tests"):
            assert d in named, f"{d}/ is missing from the README's layout"
    for mod in sorted((ROOT / "dacdr").glob("*.py")):
        rel = f"dacdr/{mod.name}"
        if mod.name == "__init__.py":
            continue
        assert rel in named or mod.stem in _SUPPORT, f"{rel} is missing from the README's layout"


#: small support modules the layout names by what they serve (each in docs/architecture.md)
_SUPPORT = {"assets", "errors", "files", "readers", "tomlio", "overrides", "csr", "metrics", "disturbance", "figures", "gl"}


def test_architecture_page_names_every_module():
    page = (ROOT / "docs" / "architecture.md").read_text()
    for mod in sorted((ROOT / "dacdr").rglob("*.py")):
        if mod.name == "__init__.py":
            continue
        rel = mod.relative_to(ROOT).as_posix()
        short = rel.split("/", 1)[1]
        assert rel in page or short in page or mod.name in page, f"docs/architecture.md does not name {rel}"


#: the paper's protocols' own words: none of them may appear in the code that runs every protocol
_PROTOCOL_WORDS = {"theta", "alpha", "beta", "rho", "sigma", "tau", "Gamma", "Pinv", "BK", "Acl", "LBK", "dhat",
                   "static", "adaptive", "lv", "STATIC", "ADAPTIVE", "LV", "observer", "unom", "nominal"}


def _code_words(path) -> set:
    """Every name, attribute, argument and string of a module's code (docstrings left out)."""
    tree = ast.parse(path.read_text())
    docs = {id(n.body[0].value) for n in ast.walk(tree)
            if isinstance(n, (ast.Module, ast.FunctionDef, ast.ClassDef)) and n.body
            and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
    words = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Name):
            words.add(node.id)
        elif isinstance(node, ast.Attribute):
            words.add(node.attr)
        elif isinstance(node, ast.arg):
            words.add(node.arg)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            words.update(re.findall(r"[A-Za-z_]+", node.value))
    return words


@pytest.mark.parametrize("name", ["kernels.py", "derive.py", "abi.py", "compile.py", "bound.py", "agent.py"])
def test_the_generic_code_holds_no_protocols_equation(name):
    """The step, its derivatives, the glue and the controllers are the same code for every protocol:
    no kind, state, parameter or matrix of the paper's protocols is named in them."""
    found = _code_words(ROOT / "controllers" / name) & _PROTOCOL_WORDS
    assert not found, f"controllers/{name} names {sorted(found)}"


def test_the_loops_hold_no_protocols_equation():
    for path in (ROOT / "dacdr" / "testbed" / "loop.py", ROOT / "dacdr" / "sampled.py", ROOT / "dacdr" / "reference.py"):
        found = _code_words(path) & _PROTOCOL_WORDS
        assert not found, f"{path.relative_to(ROOT)} names {sorted(found)}"


def test_shipped_protocols_and_their_docs_use_no_underscore_hook():
    """A protocol is written with the public description alone: no attribute of a shipped protocol
    class, and no hook named in docs/protocols.md, starts with an underscore."""
    import inspect

    from dacdr.cli import _shipped_protocols
    from controllers import BUILT_IN
    classes = list(BUILT_IN.values()) + [cls for _, _, cls in _shipped_protocols()]
    assert len(classes) >= 8
    for cls in classes:
        own = [k for k in vars(cls) if k.startswith("_") and not (k.startswith("__") and k.endswith("__"))]
        assert not own, (cls.name, own)
        assert inspect.getsourcefile(cls)
    text = (ROOT / "docs" / "protocols.md").read_text()
    assert not re.findall(r"`[\w.]*\._\w+|`_[a-z]\w*\(", text)


def _tracked_text():
    import subprocess
    names = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for name in names:
        path = ROOT / name
        if path.suffix in {".py", ".md", ".toml", ".xml", ".json", ".txt", ".cfg", ".mplstyle"} or name == ".ci/run":
            if path.is_file():
                yield name, path.read_text(errors="replace")


# a path into the repository, as code, docs and experiment files cite them
_CITED_PATH = re.compile(r"(?<![\w/.-])((?:docs|tests|experiments|benchmarks|controllers|dacdr|mjcf|shared)/[\w./-]*\w"
                         r"\.(?:md|py|toml|xml|json|mplstyle))\b")


def test_nothing_points_at_a_file_that_is_not_in_the_repository():
    """Every path into the repository that a tracked file names exists (``docs/x.md``,
    ``tests/y.py``, ...), and nothing cites the notes kept outside it (``NOTES.md``, ``STYLE.md``):
    what a reader needs is in docs/."""
    bad = []
    for name, text in _tracked_text():
        if name == "tests/test_code_rules.py":                       # this check's own examples
            continue
        for m in _CITED_PATH.finditer(text):
            target = m.group(1)
            if "*" in target or "<" in target:
                continue
            if not (ROOT / target).exists() and not (ROOT / Path(name).parent / target).exists():
                bad.append(f"{name}: {target}")
        for outside in ("NOTES.md", "STYLE.md"):
            if outside in text:
                bad.append(f"{name}: cites {outside}, which is not in the repository")
    assert not bad, "\n".join(bad)


def test_the_reference_check_sees_a_missing_file(tmp_path):
    """The pattern of the check above finds a path to a file that does not exist."""
    text = ("see docs/no-such-page.md and tests/test_docs.py, not `experiments/paper/case9.toml` or the notes "
            "beside the repository (`shared/notes/x.md`)")
    found = [m.group(1) for m in _CITED_PATH.finditer(text)]
    assert found == ["docs/no-such-page.md", "tests/test_docs.py", "experiments/paper/case9.toml", "shared/notes/x.md"]
    assert [f for f in found if not (ROOT / f).exists()] == ["docs/no-such-page.md", "experiments/paper/case9.toml",
                                                             "shared/notes/x.md"]


def test_no_issue_numbers_in_code_tests_or_docs():
    """Code, tests and docs say what is, not which issue asked for it."""
    pattern = re.compile(r"\bissues? #?\d+", re.I)
    bad = [f"{name}: {m.group(0)}" for name, text in _tracked_text() if name != "tests/test_code_rules.py"
           for m in pattern.finditer(text)]
    assert not bad, "\n".join(bad)


# each small rule of the code, the one place it lives, and what a copy of it looks like
_RULES = {
    "a time to a control period (ceil(t / dt - 1e-9))":
        ("dacdr/faults/spec.py", "def period_at(", re.compile(r"ceil\((?!np\.log2)[^\n]*/ ?[\w.\[\]]+ - 1e-9\)")),
    "the bool-or-number test":
        ("dacdr/readers.py", "def is_number(",
         re.compile(r"isinstance\((\w+), bool\) or not isinstance|"
                    r"isinstance\((\w+), \(?(?:np\.integer, )?int\)?\) and not isinstance\(\2, bool\)")),
    "the unknown-key check": ("dacdr/readers.py", "def check_keys(", re.compile(r"f\"unknown key ")),
    "Theorem 1's bound (4 c g_max / lambda_0)":
        ("dacdr/design.py", "def theorem1_bound(", re.compile(r"\b4(?:\.0)? \* [\w.()]*\bc\b")),
    "an agent fault's first period":
        ("dacdr/faults/spec.py", "def agent_fault_periods(", re.compile(r"\bf\.at / ")),
}


@pytest.mark.parametrize("rule", list(_RULES))
def test_each_small_rule_lives_once(rule):
    """The rule is written in its one function; nothing else writes it again.  (The controllers
    package, which imports nothing of dacdr, keeps its own bool-or-number test for a
    protocol's declaration.)"""
    home, definition, pattern = _RULES[rule]
    copies = [f"{p.relative_to(ROOT)}:{text[:m.start()].count(chr(10)) + 1}"
              for p in sorted((ROOT / "dacdr").rglob("*.py")) + sorted((ROOT / "controllers").rglob("*.py"))
              for text in [p.read_text()] for m in pattern.finditer(text)]
    allowed = {home} | ({"controllers/protocol.py"} if rule == "the bool-or-number test" else set())
    assert [c for c in copies if c.rsplit(":", 1)[0] not in allowed] == [], copies
    assert definition in (ROOT / home).read_text()


def test_the_rule_patterns_find_the_copies_they_were_written_for():
    """Each pattern above matches the copy it replaced, as it was written."""
    was = {"a time to a control period (ceil(t / dt - 1e-9))": "d = int(math.ceil(sp.delay / control_dt - 1e-9))",
           "the bool-or-number test": "any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v)",
           "the unknown-key check": 'raise ConfigError(f"unknown key orbit.{unknown[0]} (known keys',
           "Theorem 1's bound (4 c g_max / lambda_0)": 'bound = 4.0 * des.c * mode["g_max"] / mode["lambda0"]',
           "an agent fault's first period": "quiet[row[f.agent]] = int(math.ceil(f.at / control_dt - 1e-9))"}
    for rule, text in was.items():
        assert _RULES[rule][2].search(text), rule


# ------------------------------------------------------------------ the compiled boundary
#: the most positional arguments of a compiled function called from Python, and the most fields
#: of a tuple unpacked by position (``a, b, ... = t``; a parallel assignment of named values,
#: ``a, b = x.a, x.b``, unpacks nothing)
MAX_BOUNDARY_ARGS, MAX_UNPACKED = 12, 6
_COMPILERS = {"njit", "jit", "cfunc", "intrinsic", "generated_jit", "vectorize", "guvectorize"}


def _compiled(fn) -> bool:
    return any(getattr(n, "id", getattr(n, "attr", None)) in _COMPILERS for d in fn.decorator_list for n in ast.walk(d))


def boundary_findings(trees: dict) -> list[str]:
    """Compiled functions of more than MAX_BOUNDARY_ARGS positional arguments called from Python,
    and tuples of more than MAX_UNPACKED fields unpacked by position, in ``trees`` ({name: ast})."""
    compiled = {}
    for tree in trees.values():
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef) and _compiled(node):
                compiled.setdefault(node.name, []).append(len(node.args.args))
    found = []

    def visit(node, rel, in_compiled):
        for child in ast.iter_child_nodes(node):
            inside = in_compiled or (isinstance(child, ast.FunctionDef) and _compiled(child))
            if isinstance(child, ast.Call) and not in_compiled:
                f = child.func
                name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None
                n = max(compiled.get(name, [0]))
                if n > MAX_BOUNDARY_ARGS:
                    found.append(f"{rel}:{child.lineno}: Python calls compiled {name}() of {n} positional arguments")
            targets = (child.targets if isinstance(child, ast.Assign) else
                       [child.target] if isinstance(child, (ast.For, ast.comprehension)) else [])
            value = getattr(child, "value", None)
            for t in targets:
                if isinstance(t, (ast.Tuple, ast.List)) and len(t.elts) > MAX_UNPACKED and not isinstance(value, ast.Tuple):
                    found.append(f"{rel}:{getattr(child, 'lineno', None) or node.lineno}: a tuple of {len(t.elts)} fields "
                                 "unpacked by position")
            visit(child, rel, inside)

    for rel, tree in trees.items():
        visit(tree, rel, False)
    return found


def test_the_compiled_boundary_takes_named_structures():
    """No function crosses the Python-compiled boundary with more than 12 positional arguments,
    and no tuple of more than 6 fields is unpacked by position: what goes across is a named
    structure (a namedtuple numba compiles), read by field name on both sides."""
    trees = {str(p.relative_to(ROOT)): ast.parse(p.read_text()) for d in ("dacdr", "controllers")
             for p in sorted((ROOT / d).rglob("*.py"))}
    assert boundary_findings(trees) == []


def test_the_boundary_check_sees_a_long_call_and_a_long_unpack():
    """The check itself, on the shapes it was written against: the loop of 44 positional arguments
    called from Python, a layer's 23 arrays unpacked by position in a compiled function."""
    src = ("from numba import njit\n"
           f"@njit(cache=True)\ndef run_periods({', '.join(f'a{i}' for i in range(44))}):\n    return 0\n"
           "@njit\ndef sense(S):\n"
           f"    ({', '.join(f's{i}' for i in range(23))}) = S\n"
           "    a, b, c, d, e, f, g = S.a, S.b, S.c, S.d, S.e, S.f, S.g\n    return a\n"
           "def caller(x):\n"
           f"    return run_periods({', '.join(['x'] * 44)})\n")
    found = boundary_findings({"toy.py": ast.parse(src)})
    assert len(found) == 2, found
    assert "toy.py:11: Python calls compiled run_periods() of 44 positional arguments" in found
    assert any("a tuple of 23 fields unpacked by position" in f for f in found)


def test_one_body_each_for_the_periods_and_the_stage_forces():
    """The ideal world and the faulty one are one loop, the linear Hill terms and the exact orbit one
    stage-force function: a branch on an argument that is None, which numba compiles out."""
    defined = {p.name: {n.name for n in ast.walk(ast.parse(p.read_text())) if isinstance(n, ast.FunctionDef)}
               for p in ((ROOT / "dacdr/testbed/loop.py"), (ROOT / "dacdr/testbed/forces.py"))}
    assert "run_periods" in defined["loop.py"] and not any(n.startswith("run_periods_") for n in defined["loop.py"])
    assert "stage_forces" in defined["forces.py"] and not any(n.endswith("_stage_forces") for n in defined["forces.py"])


def _layer_attributes() -> dict:
    """The data attributes (not methods) of a run's fault layers, thrusters and controllers, by
    the class that holds them: what a plant must not read."""
    import dataclasses

    from controllers import AgentController
    from dacdr.assembly import build_setup
    from dacdr.config import load_experiment
    from dacdr.faults.actuation import Thrusters
    from dacdr.sampled import build_layers, check_rates
    exp = load_experiment(ROOT / "experiments/robustness/loss.toml").resolve()
    setup = build_setup(exp)
    e = exp.experiment
    timing = check_rates(physics_rate=e.physics_rate, control_rate=e.control_rate, log_rate=e.log_rate,
                         duration=e.duration)
    layers = build_layers(setup, timing)
    ctrl = AgentController(setup.protocol, np.zeros((setup.protocol.k, setup.protocol.p)), setup.graph.in_degree)
    th = Thrusters(None, setup.graph.agents, np.zeros((12, 3)), np.eye(3)[np.arange(12) % 3], 10.0, timing.control_dt)
    out = {}
    for obj in (layers.sensing, layers.network, th, ctrl):
        out[type(obj).__name__] = {a for a in vars(obj) if not callable(getattr(obj, a))}
    out["Layers"] = {f.name for f in dataclasses.fields(layers)}
    return out


def _foreign_reads(tree, forbidden: dict) -> list[str]:
    """Attribute reads ``x.a`` (x not ``self``) of a name in ``forbidden``'s sets."""
    names = {a: cls for cls, attrs in forbidden.items() for a in attrs}
    return [f"{node.lineno}: .{node.attr} (of {names[node.attr]})" for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and node.attr in names
            and not (isinstance(node.value, ast.Name) and node.value.id == "self")]


def test_the_mujoco_plant_reads_no_layers_or_controllers_internals():
    """The plant gives its physics and its state arrays; the layers and the controllers hand the
    compiled loop their own parts (``Layers.loop_parts``, ``AgentController.stepper``,
    ``Thrusters.arrays``): ``plants/mujoco.py`` reads none of their attributes."""
    forbidden = _layer_attributes()
    assert {"compiled", "drop", "A_csr"} <= forbidden["Network"] and "L1_csr" in forbidden["Sensing"]
    assert {"dead_from", "sent", "e_last"} <= forbidden["Layers"] and "kernel" in forbidden["AgentController"]
    found = _foreign_reads(ast.parse((ROOT / "dacdr/plants/mujoco.py").read_text()), forbidden)
    assert found == [], found
    # the check sees the reads the plant made of them before
    was = ("fixed = (layers.sensing.compiled, layers.network.compiled, layers.network.drop, layers.dead_from,"
           " layers.sensing.L1_csr, layers.network.A_csr, parts['prm'], ctrl.kernel, th.on_time)")
    assert len(_foreign_reads(ast.parse(was), forbidden)) == 12       # .sensing and .network (of Layers) too


# ------------------------------------------------------------------ functions that do one thing
#: the longest body (statements' lines, the docstring left out) of the functions that once did
#: several things at once: an experiment's parse, a run, the sampled loop, the MuJoCo plant's build
MAX_BODY_LINES = 30
_SPLIT = {"dacdr/config.py": "parse_experiment", "dacdr/runner.py": "run_experiment", "dacdr/sampled.py": "run_sampled",
          "dacdr/plants/mujoco.py": "__init__"}


def _body_lines(fn) -> int:
    body = fn.body[1:] if (fn.body and isinstance(fn.body[0], ast.Expr)
                           and isinstance(fn.body[0].value, ast.Constant)) else fn.body
    return body[-1].end_lineno - body[0].lineno + 1 if body else 0


@pytest.mark.parametrize("path", list(_SPLIT))
def test_the_long_functions_are_split_into_their_phases(path):
    """Each is a short sequence of its phases, each phase a function of its own."""
    tree = ast.parse((ROOT / path).read_text())
    fn = next(n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == _SPLIT[path])
    assert _body_lines(fn) <= MAX_BODY_LINES, f"{path}: {fn.name} has {_body_lines(fn)} lines"


def test_each_module_keeps_to_its_job():
    """The orbit's physics parses no TOML (``[orbit]`` is read in ``dacdr/config.py``), the run
    pipeline runs no git (the log's metadata is made in ``dacdr/runlog.py``), and the log's
    format names no protocol (its series come from what the protocol declares)."""
    orbit = (ROOT / "dacdr/orbit.py").read_text()
    assert not re.search(r"\b(check_keys|ConfigError|readers)\b", orbit)
    runner = (ROOT / "dacdr/runner.py").read_text()
    assert not re.search(r"\b(subprocess|git)\b", runner)
    assembly = (ROOT / "dacdr/assembly.py").read_text()
    assert not re.search(r"[\"'](adaptive|static|lv|none)[\"']", assembly)
