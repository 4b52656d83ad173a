"""Generated experiment files, --set values and protocol declarations, from the schema the parser
itself knows and the description's own vocabulary.

Each input is a shipped experiment with one to three mutations: a key of any table set to a value
of the right type but out of range (negative, zero, NaN, inf, huge, empty, ragged, non-square,
asymmetric or indefinite matrices, agents out of range, duplicate edges, self-loops) or of the
wrong type (strings, unicode, booleans, tables, deep nesting), a key or a table removed, or an
unknown one added.  :func:`check` gives one to ``dacdr design`` (the parser, every check and the
LMI design; nothing simulated) and says what was wrong with the answer: every input is either
accepted (exit 0) or refused with exit 2 and one line ``dacdr: error: ...``, never a traceback,
never a hang, and nothing written but the input.  With ``command="run"`` (0.05 s on
linear-sampled: :func:`for_run`) a run that becomes unstable may also end as documented: its
run directory kept with ``"diverged"`` in its summary, one line, exit 1.  :func:`protocol_sources`
writes a module of a protocol of one's own (states, parameters, what it sends, outputs and
equations, of the right kind or not) and case 2's file naming it, given to ``dacdr design`` the
same way.  :func:`campaign_documents` makes campaign files from the shipped ones, given to
``dacdr sweep --check`` (every run expanded and checked, nothing run).

``tests/test_fuzz.py`` runs a bounded number of examples; this file, run as a script, runs many::

    python tests/fuzz.py [--examples 10000] [--runs 0] [--campaigns 2000] [--protocols 500] [--seed 0]

and prints every input that broke a rule, with its answer.
"""

from __future__ import annotations

import copy
import io
import os
import sys
import time
import tomllib
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
BASES = ["paper/case2", "paper/containment", "robustness/loss", "robustness/switching", "robustness/pwm",
         "paper/case1"]
#: how many answers of each exit code :func:`check` has seen (the script prints them)
ANSWERS: dict = {}
#: the last refusal's line (the script and the tests tell what was refused)
LAST_ERROR = [""]
#: an answer slower than this is a hang (the design of a shipped experiment takes ~30 ms)
HANG_S = 10.0


def _bases() -> dict:
    return {name: tomllib.loads((ROOT / "experiments" / f"{name}.toml").read_text()) for name in BASES}


def schema_keys() -> dict:
    """{table: sorted keys} of every table the parser knows (dacdr.config's schema)."""
    from dacdr.config import _SCHEMA
    return {t: sorted(k) for t, k in _SCHEMA.items()}


_finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
_special = st.sampled_from([0.0, -0.0, -1.0, 1e-300, -1e300, 1e300, float("nan"), float("inf"), float("-inf"),
                            2 ** 63, -(2 ** 63), 10 ** 30, 0, -1, 1, 2, 3, 7, 10 ** 6])
_number = st.one_of(_special, _finite, st.integers(-10 ** 20, 10 ** 20))
_text = st.one_of(st.text(max_size=12), st.sampled_from(["", "mujoco", "linear", "adaptive", "hill", "∞", "é",
                                                         "x" * 300, "paper/case2", "../../etc/passwd"]))
_scalar = st.one_of(_number, st.booleans(), _text)


def _matrix(n_max: int = 4):
    """Square, non-square, ragged, asymmetric, indefinite or non-finite matrices."""
    rows = st.lists(st.lists(_number, min_size=0, max_size=n_max), min_size=0, max_size=n_max)
    square = st.integers(1, n_max).flatmap(
        lambda n: st.lists(st.lists(_number, min_size=n, max_size=n), min_size=n, max_size=n))
    return st.one_of(rows, square)


def _edges():
    agent = st.one_of(st.integers(-3, 12), st.sampled_from([10 ** 9, -(10 ** 9), 2 ** 62]), _finite, _text)
    edge = st.one_of(st.lists(agent, min_size=2, max_size=2), st.lists(agent, max_size=4), agent)
    return st.lists(edge, max_size=8)


def _nested(depth: int):
    v = st.just([1.0])
    for _ in range(depth):
        v = v.map(lambda x: [x])
    return v


values = st.one_of(
    _scalar,
    st.lists(_number, max_size=8),
    st.lists(_scalar, max_size=4),
    _matrix(),
    st.lists(_matrix(3), max_size=3),
    _edges(),
    st.dictionaries(_text, _scalar, max_size=3),
    st.dictionaries(st.sampled_from(["uniform", "value", "lo", "hi"]), st.lists(_number, max_size=3), max_size=2),
    st.integers(5, 40).flatmap(_nested),
    st.just([]), st.just({}),
)


@st.composite
def mutation(draw, tables: dict):
    """(kind, table, key, value): 'set', 'drop', 'drop_table', 'unknown_key', 'unknown_table'."""
    kind = draw(st.sampled_from(["set", "set", "set", "set", "drop", "drop_table", "unknown_key", "unknown_table"]))
    table = draw(st.sampled_from(sorted(tables)))
    keys = tables[table] or ["x"]
    if kind == "set":
        return kind, table, draw(st.sampled_from(keys)), draw(values)
    if kind == "drop":
        return kind, table, draw(st.sampled_from(keys)), None
    if kind == "unknown_key":
        return kind, table, draw(st.sampled_from(["colour", "ω", "durations", "Edges", "", "a.b"])), draw(_scalar)
    if kind == "unknown_table":
        return kind, draw(st.sampled_from(["experiments", "noise", "ω", "sensor"])), "x", draw(_scalar)
    return kind, table, None, None


@st.composite
def _perturbed(draw, v, depth=0):
    """``v`` of the same shape with one part changed: a number out of range or of another type, a
    list one entry shorter or longer (ragged where it is a row), a string of other text."""
    if isinstance(v, list) and v and depth < 6:
        v = list(v)
        how = draw(st.sampled_from(["entry", "entry", "entry", "shorter", "longer", "empty"]))
        i = draw(st.integers(0, len(v) - 1))
        if how == "entry":
            v[i] = draw(_perturbed(v[i], depth + 1))
        elif how == "shorter":
            del v[i]
        elif how == "longer":
            v.insert(i, copy.deepcopy(v[i]))
        else:
            v = []
        return v
    if isinstance(v, dict) and v and depth < 6:
        v = dict(v)
        k = draw(st.sampled_from(sorted(v)))
        v[k] = draw(_perturbed(v[k], depth + 1))
        return v
    if isinstance(v, bool):
        return draw(st.one_of(st.booleans(), _number, _text))
    if isinstance(v, (int, float)):
        return draw(st.one_of(_special, _special, _number, st.booleans(), _text))
    return draw(st.one_of(_text, _number, values))


@st.composite
def documents(draw):
    """(base name, mutated document, the mutations)."""
    bases = _bases()
    name = draw(st.sampled_from(sorted(bases)))
    doc = copy.deepcopy(bases[name])
    tables = schema_keys()
    muts = draw(st.lists(mutation(tables), min_size=0, max_size=2))
    present = sorted((t, k) for t, v in doc.items() if isinstance(v, dict) for k in v)
    for _ in range(draw(st.integers(0 if muts else 1, 3))):      # a key the file has, its value perturbed
        t, k = draw(st.sampled_from(present))
        muts.append(("set", t, k, draw(_perturbed(doc[t][k]))))
    for kind, table, key, value in muts:
        if kind in ("set", "unknown_key", "unknown_table"):
            t = doc.setdefault(table, {})
            if isinstance(t, dict):
                t[key] = value
            else:
                doc[table] = {key: value}
        elif kind == "drop" and isinstance(doc.get(table), dict):
            doc[table].pop(key, None)
        elif kind == "drop_table":
            doc.pop(table, None)
    return name, doc, muts


@st.composite
def set_values(draw):
    """(base name, a --set KEY=VALUE string)."""
    tables = schema_keys()
    table = draw(st.sampled_from(sorted(tables)))
    key = draw(st.sampled_from(tables[table] or ["x"]))
    value = draw(st.one_of(
        st.sampled_from(["nan", "inf", "-inf", "1e400", "-1", "0", "[]", "[[1, 2], [3]]", '"∞"', "true", "{}",
                         "[1, 2", "'", '"', "{a = 1}", "[[1,0],[0,-1]]", "1" * 400]),
        _text))
    return draw(st.sampled_from(BASES)), f"{table}.{key}={value}"


# ----------------------------------------------------------------------------- protocol declarations
_STATE_NAMES = ["theta", "alpha", "w", "z2", "gain_i", "x", "xi", "t", "A", "K", "e", "u", "d", "ω", "_q", "name"]
_SIZES = ["None", "1", "2", "'n'", "'m'", "'s'", "0", "-1", "1.5", "'q'", "True", "10 ** 9", "'N'"]
_INITIAL = ["0.0", "1.0", "-3", "float('nan')", "float('inf')", "uniform(-1.0, 1.0)", "uniform(1.0, -1.0)",
            "uniform(0.0, float('inf'))", "'a'", "[1.0, 2.0]", "None", "1e308", "True"]
_PARAM_NAMES = ["k", "gain", "sigma", "Q", "x", "A", "c", "é", "observer", "theta"]
_DEFAULTS = ["1.0", "-1.0", "0", "True", "'a'", "None", "[1.0, 2.0]", "[[1.0, 0.0], [0.0, 1.0]]", "float('nan')",
             "float('inf')", "10 ** 400 if False else 1e300"]
_BOUNDS = ["", ", gt=0.0", ", ge=0.0", ", lt=0.0", ", gt=1.0, lt=0.0", ", le=float('nan')", ", gt='a'"]
_SHAPES = ["", ", shape=(2, 2)", ", shape=('n', 'n')", ", shape=(0,)", ", shape=(-1,)", ", shape='n'", ", shape=(3.5,)"]


def _rate_expr(draw, name: str, size: str) -> str:
    """A rate for state ``name``: one of its shape (-name, with xi or e where they fit), or not."""
    good = {"None": f"-1.0 * {name}", "1": f"-1.0 * {name}", "2": f"-1.0 * {name}",
            "'n'": f"-1.0 * {name} + 0.1 * (e - xi)", "'m'": f"-1.0 * {name} + 0.1 * xi[:3]",
            "'s'": f"-1.0 * {name}"}.get(size, f"-1.0 * {name}")
    return draw(st.sampled_from([good, good, good, f"{name} * float('nan')", "np.zeros(7)", "gamma_hat * 2.0",
                                 f"1.0 / ({name} * 0.0)", "(1.0, 2.0)", "'text'", f"abs({name})", "None",
                                 f"{name} if t.real > 0.5 else -{name}", f"np.exp(1e3 * {name})"]))


@st.composite
def protocol_sources(draw):
    """(source of a module defining ``class Gen(Protocol)``, the [protocol] values an experiment
    gives it): states, parameters, what it sends, outputs and equations generated from the
    description's own vocabulary (docs/protocols.md), in or out of range, of the right kind or not."""
    lines = ["import numpy as np", "from controllers import Message, Output, Param, Protocol, State, mv, quad, uniform",
             ""]
    body = []
    states = []
    for i in range(draw(st.integers(0, 3))):
        name = draw(st.sampled_from(_STATE_NAMES))
        size = draw(st.sampled_from(_SIZES[:6] * 3 + _SIZES[6:]))       # mostly sizes a state may have
        states.append((name, size))
        args = ", ".join(dict.fromkeys([name, "xi", "e", "t"]))
        lines += [f"def rate_{i}({args}):", f"    return {_rate_expr(draw, name, size)}", ""]
        linear = draw(st.sampled_from(["", "", ", linear=True", ", linear='yes'"]))
        rate = draw(st.sampled_from([f", rate=rate_{i}", f", rate=rate_{i}", f", rate=rate_{i}", "", ", rate=5"]))
        initial = draw(st.sampled_from(_INITIAL[:6] * 2 + _INITIAL[6:]))
        body.append(f"    {name} = State({size}, initial={initial}{linear}{rate})")
    params = []
    for _ in range(draw(st.integers(0, 2))):
        name = draw(st.sampled_from(_PARAM_NAMES))
        default = draw(st.sampled_from(_DEFAULTS + ["REQ"]))
        args = [] if default == "REQ" else [default]
        args += [a.lstrip(", ") for a in (draw(st.sampled_from(["", ", per_agent=True"])), draw(st.sampled_from(_BOUNDS)),
                                          draw(st.sampled_from(_SHAPES))) if a]
        body.append(f"    {name} = Param({', '.join(args)})")
        params.append(name)
    vec = [n for n, sz in states if sz == "'n'"]
    msg = draw(st.sampled_from(["0.5 * xi", "xi[:2]", "xi * float('nan')"]))
    lines += [f"def message({draw(st.sampled_from(['xi', 'xi', 'xi, e']))}):", f"    return {msg}", ""]
    sends = draw(st.sampled_from(["None", "'nope'", "5", "Message('n', message)", "Message(-1, message)",
                                  "Message('n', message, when='flag')"] + [repr(v) for v in vec] * 3))
    body.append(f"    sends = {sends}")
    if draw(st.booleans()):
        out = draw(st.sampled_from(["xi[:2]", "xi", "1.0", "undefined_name"]))
        lines += ["def out_fn(xi):", f"    return {out}", ""]
        body.append(f"    out = Output({draw(st.sampled_from(['2', 's', repr('s'), '0', 'None']))}, out_fn)")
    used = [n for n, sz in states if sz in ("None", "1")][:1]
    control = draw(st.sampled_from(["-1.0 * xi[:3]", "-1.0 * xi[:3]", "-1.0 * xi", "np.zeros(3)", "xi[:3] * unknown",
                                    "-1.0 * mv(K, xi)"] + [f"-{n} * xi[:3]" for n in used]))
    cargs = ", ".join(dict.fromkeys(["xi", "K"] + used + [p for p in params if p.isidentifier()][:1]))
    body += ["", f"    def control({cargs}):", f"        return {control}"]
    lines += ["", "class Gen(Protocol):", '    """Generated."""'] + body + [""]
    values = {}
    for name in params + [draw(st.sampled_from(["power", "k", "flag"]))]:
        if draw(st.booleans()):
            values[name] = draw(st.one_of(_special, st.booleans(), _text, st.lists(_number, max_size=6),
                                          st.lists(st.lists(_number, min_size=2, max_size=2), max_size=3)))
    return "\n".join(lines), values


@st.composite
def protocol_documents(draw):
    """(source, experiment document naming ``lab/gen.py:Gen``): case 2's file with the generated
    protocol in place of its own, and values for its parameters."""
    source, values = draw(protocol_sources())
    doc = copy.deepcopy(_bases()["paper/case2"])
    doc["protocol"] = {"class": "lab/gen.py:Gen", **values}
    doc["initial"] = {k: v for k, v in doc["initial"].items() if k in ("x", "d")}
    return source, doc


def check_protocol(source: str, doc: dict, tmp: Path) -> str | None:
    """:func:`check` of ``doc`` with the generated protocol ``source`` as ``tmp/lab/gen.py``."""
    (tmp / "lab").mkdir(parents=True, exist_ok=True)
    (tmp / "lab" / "gen.py").write_text(source, encoding="utf-8")
    return check(doc, tmp)


# ----------------------------------------------------------------------------- campaign files
CAMPAIGN_BASES = ["studies/sigma_filter", "studies/tolerance_adaptive", "orbit/scale_eccentricity",
                  "orbit/long_horizon"]
_EXPERIMENTS = st.sampled_from(["paper/case2", "paper/case1", "nope", "studies/sigma_filter", "../../etc/passwd", "",
                                "/dev/null", "experiments/paper/case2.toml", "∞.toml", "paper/case2.toml"])


def _dotted_keys() -> list[str]:
    """Every ``table.key`` the experiment parser knows, and some it does not."""
    return [f"{t}.{k}" for t, ks in schema_keys().items() for k in ks] + [
        "protocol.power", "nope.x", "experiment", "", "a..b", "experiment.duration.x", "graph.edges[0]"]


@st.composite
def campaign_documents(draw):
    """(base name, mutated campaign document, the mutations): a shipped campaign with its
    ``[sweep]`` keys set out of range or to the wrong type, entries of ``set``, ``grid`` and
    ``ranges`` added (keys the experiment has or not, values of any kind, ranges reversed or not
    finite, grids of any size), keys or the table dropped, unknown ones added."""
    from dacdr.campaigns.spec import _KEYS
    name = draw(st.sampled_from(CAMPAIGN_BASES))
    doc = tomllib.loads((ROOT / "experiments" / f"{name}.toml").read_text())
    sweep = doc["sweep"]
    muts = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["key", "key", "perturb", "set", "grid", "grid", "ranges", "drop", "unknown",
                                     "drop_table", "sampler"]))
        key = draw(st.sampled_from(_dotted_keys()))
        if kind == "key":
            k = draw(st.sampled_from(sorted(_KEYS)))
            v = draw(_EXPERIMENTS) if k == "experiment" and draw(st.booleans()) else draw(values)
            sweep[k] = v
            muts.append((kind, k, v))
        elif kind == "perturb":
            k = draw(st.sampled_from(sorted(sweep))) if sweep else "seeds"
            sweep[k] = draw(_perturbed(sweep.get(k, 1)))
            muts.append((kind, k, sweep[k]))
        elif kind in ("set", "grid", "ranges"):
            v = draw(values) if kind == "set" else draw(st.one_of(
                st.lists(_scalar, max_size=6), st.lists(_number, min_size=2, max_size=2), values,
                st.integers(0, 3).map(lambda n: [0.1 * i for i in range(10 ** n)])))   # a grid of up to 10^3 values
            t = sweep.setdefault(kind, {})
            if isinstance(t, dict):
                t[key] = v
            muts.append((kind, key, v))
        elif kind == "sampler":
            sweep["sampler"] = v = draw(st.sampled_from(["grid", "random", "lhs", "sobol", "Grid", "", "monte-carlo"]))
            if v != "grid":
                sweep.setdefault("ranges", {"protocol.sigma": [0.0, 1.0]})
                sweep["n"] = draw(st.one_of(st.sampled_from([1, 8, 0, -1, 10 ** 9, 2 ** 63]), _number))
            muts.append((kind, v, sweep.get("n")))
        elif kind == "drop" and sweep:
            k = draw(st.sampled_from(sorted(sweep)))
            sweep.pop(k)
            muts.append((kind, k, None))
        elif kind == "unknown":
            doc[draw(st.sampled_from(["sweep2", "experiment", "ω"]))] = {"x": 1}
            muts.append((kind, None, None))
        elif kind == "drop_table":
            doc.pop("sweep", None)
            muts.append((kind, None, None))
            break
    return name, doc, muts


def check_campaign(doc: dict, tmp: Path) -> str | None:
    """:func:`check` of a campaign file by ``dacdr sweep --check`` (every run expanded and checked,
    nothing run, nothing written)."""
    return check(doc, tmp, command="sweep", extra=["--check", "--out", str(tmp / "camp")])


def warm() -> None:
    """Design every base once, so that numba's first compile of the protocols' functions (some
    seconds on a fresh cache) is not taken for a hang."""
    from dacdr.cli import main
    with redirect_stderr(io.StringIO()), redirect_stdout(io.StringIO()):
        for name in BASES:
            main(["design", name])


class _Hang(BaseException):
    """An answer that took more than :data:`HANG_S`."""


def _diverged(run: Path) -> bool:
    """Whether ``run`` is a run directory whose summary says it diverged (docs/runs.md: exit 1)."""
    import json
    try:
        return bool(json.loads((run / "summary.json").read_text()).get("diverged"))
    except (OSError, ValueError):
        return False


def for_run(doc: dict) -> dict:
    """``doc`` made quick to run: 0.05 s on linear-sampled (what the run checks beyond the design
    shows in its first periods)."""
    doc = copy.deepcopy(doc)
    e = doc.get("experiment")
    if isinstance(e, dict):
        e["duration"], e["plant"] = 0.05, "linear-sampled"
    return doc


def check(doc: dict | None, tmp: Path, sets=(), base: str | None = None, command: str = "design",
          extra=()) -> str | None:
    """Give ``doc`` (written as tmp/in.toml), or the shipped ``base`` with ``sets``, to
    ``dacdr design`` (or ``run``, into tmp/run); None where the answer keeps the rules, else
    what broke them.  A run may write its run directory, and only where it exits 0."""
    from dacdr.cli import main
    from dacdr.tomlio import dumps_toml

    tmp.mkdir(parents=True, exist_ok=True)
    if doc is not None:
        try:
            text = dumps_toml(doc)
        except Exception:                          # not writable as TOML (a value TOML has no form for)
            return None
        (tmp / "in.toml").write_text(text, encoding="utf-8")
        target = str(tmp / "in.toml")
    else:
        target = base
    before = sorted(p.name for p in tmp.iterdir())
    argv = [command, target] + [a for s in sets for a in ("--set", s)] + list(extra)
    if command == "run":
        argv += ["--out", str(tmp / "run")]
    err, out = io.StringIO(), io.StringIO()
    t0 = time.perf_counter()
    import signal

    def hang(*_):
        raise _Hang()
    before_alarm = signal.signal(signal.SIGALRM, hang)
    signal.alarm(int(HANG_S))
    try:
        with redirect_stderr(err), redirect_stdout(out):
            code = main(argv)
    except SystemExit as exc:                      # argparse's own refusals
        code = exc.code
    except _Hang:
        return f"took more than {HANG_S:g} s"
    except BaseException as exc:                   # a traceback a user would see
        import traceback
        return "raised " + "".join(traceback.format_exception_only(type(exc), exc)).strip()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, before_alarm)
    took = time.perf_counter() - t0
    ANSWERS[code] = ANSWERS.get(code, 0) + 1
    after = sorted(p.name for p in tmp.iterdir())
    lines = err.getvalue().strip().splitlines()
    if took > HANG_S:
        return f"took {took:.1f} s"
    diverged = code == 1 and command == "run" and _diverged(tmp / "run")
    if after != before and not (code in (0, 1) and command == "run" and set(after) - set(before) == {"run"}
                                and (code == 0 or diverged)):
        return f"wrote {sorted(set(after) - set(before))} (exit {code})"
    if code == 0:
        return None
    if diverged:                                   # a run that became unstable: its log kept, exit 1, one line
        ok = lines and all(ln.startswith("dacdr: ") for ln in lines) and "Traceback" not in err.getvalue()
        return None if ok else f"diverged, but said {lines[-3:]}"
    if code != 2:
        return f"exit {code}: {err.getvalue()[-300:]}"
    if "Traceback" in err.getvalue():
        return "a traceback: " + err.getvalue()[-300:]
    errors = [ln for ln in lines if ln.startswith("dacdr: error: ")]
    if len(errors) != 1 or (lines and not lines[-1].startswith("dacdr: error: ")):
        return f"not one error line: {lines[-3:]}"
    LAST_ERROR[0] = errors[0]
    return None


def main() -> int:
    import argparse
    import tempfile

    from hypothesis import HealthCheck, given, settings

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--runs", type=int, default=0, help="inputs also run (0.05 s on linear-sampled)")
    ap.add_argument("--protocols", type=int, default=500, help="generated protocol declarations designed")
    ap.add_argument("--campaigns", type=int, default=2000, help="generated campaign files checked (sweep --check)")
    ap.add_argument("--memory-gb", type=float, default=8.0,
                    help="address space of this process: an input that needs more is a MemoryError, found")
    a = ap.parse_args()
    import resource
    limit = int(a.memory_gb * 2 ** 30)
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    os.environ.setdefault("MPLBACKEND", "Agg")
    found: dict[str, tuple] = {}
    counts = {"inputs": 0}
    tmp_root = Path(tempfile.mkdtemp(prefix="dacdr-fuzz-"))

    def record(what, problem, code_ok):
        counts["inputs"] += 1
        if problem is None:
            return
        found.setdefault(problem.splitlines()[0][:160], what)

    cfg = settings(max_examples=a.examples, deadline=None, derandomize=False, database=None,
                   suppress_health_check=list(HealthCheck), phases=("generate",))

    @cfg
    @given(documents())
    def docs(case):
        name, doc, muts = case
        record((name, muts), check(doc, tmp_root / f"d{counts['inputs']}"), True)

    @settings(max_examples=max(1, a.examples // 10), deadline=None, database=None,
              suppress_health_check=list(HealthCheck), phases=("generate",))
    @given(set_values())
    def sets(case):
        base, s = case
        record((base, s), check(None, tmp_root / f"s{counts['inputs']}", sets=[s], base=base), True)

    warm()
    @settings(max_examples=max(1, a.runs), deadline=None, database=None,
              suppress_health_check=list(HealthCheck), phases=("generate",))
    @given(documents())
    def runs(case):
        name, doc, muts = case
        record((name, muts, "run"), check(for_run(doc), tmp_root / f"r{counts['inputs']}", command="run"), True)

    @settings(max_examples=max(1, a.campaigns), deadline=None, database=None,
              suppress_health_check=list(HealthCheck), phases=("generate",))
    @given(campaign_documents())
    def campaigns(case):
        name, doc, muts = case
        record((name, muts, "campaign"), check_campaign(doc, tmp_root / f"c{counts['inputs']}"), True)

    @settings(max_examples=max(1, a.protocols), deadline=None, database=None,
              suppress_health_check=list(HealthCheck), phases=("generate",))
    @given(protocol_documents())
    def protocols(case):
        source, doc = case
        record((source, doc["protocol"], "protocol"), check_protocol(source, doc, tmp_root / f"p{counts['inputs']}"),
               True)

    t0 = time.perf_counter()
    from hypothesis import seed as hseed
    hseed(a.seed)(docs)()
    hseed(a.seed)(sets)()
    global HANG_S
    HANG_S = 120.0                                  # checking a campaign's 10^4 runs; a protocol's first compile
    if a.campaigns:
        hseed(a.seed)(campaigns)()
    if a.protocols:
        hseed(a.seed)(protocols)()
    if a.runs:
        HANG_S = 120.0                              # a run's first compile of its loop
        hseed(a.seed)(runs)()
    print(f"{counts['inputs']} inputs in {time.perf_counter() - t0:.0f} s (exit codes: "
          f"{', '.join(f'{k}: {v}' for k, v in sorted(ANSWERS.items()))}; the rest not writable as TOML); "
          f"{len(found)} distinct problems")
    for problem, what in found.items():
        print(f"- {problem}\n    input: {what!r:.400}")
    return 1 if found else 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
