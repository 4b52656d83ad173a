"""The ``dacdr`` command line: ``design``, ``run``, ``plot``.

Any failure is one line on stderr and exit code 2; no traceback.  A path is printed as
:func:`dacdr.assets.shown` gives it (a shipped file by its name, ``paper/case2``).  A reader that
closes the pipe early (``dacdr design --json | head -1``) ends the command quietly, exit code 0.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import sys
import warnings
from pathlib import Path

import numpy as np

from dacdr.assets import shown, shown_class
from dacdr.errors import ConfigError, DacdrError, RunError
from dacdr.plants import forms as plant_forms, plant_names

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"dacdr: error: {message} (see dacdr --help)\n")


def _load(file, sets=()):
    from dacdr.assets import find_experiment
    from dacdr.config import load_experiment
    from dacdr.overrides import parse_set

    return load_experiment(find_experiment(file), [parse_set(s) for s in sets or ()])


def _cmd_design(args) -> int:
    from dacdr.assembly import build_design, build_protocol, build_schedule, design_record, protocol_checks
    from dacdr.design import bound_applies
    from dacdr.runner import checked_for_plant

    sets = list(args.set or ())
    plant = _plant_given(args.plant, sets)
    given = _load(args.file, sets + _checked_as_run(plant, None))
    exp = given.resolve()                                 # the protocol's checks see its initial states
    checked_for_plant(exp)                                # what the run's plant refuses, design refuses too
    schedule = build_schedule(exp)
    graph, model, S, des = build_design(exp, schedule)
    protocol = build_protocol(exp, graph, model, S, des)
    checks = protocol_checks(exp, graph, des, schedule, protocol)
    d = design_record(des, graph)                     # with Theorem 3's W, where each follower goes
    for name, passed, detail in checks:
        d["checks"][name] = {"passed": bool(passed), "detail": detail}
    p = exp.protocol
    decl = p.protocol
    written = set(given.doc.get("protocol") or {})        # the file's keys and --set's
    d["protocol"] = {"name": decl.name, "class": shown_class(p.cls), "params": p.params,
                     "defaults": [name for name in decl.params if name not in written],
                     "states": {name: st.describe(given.initial.get(name)) for name, st in decl.states.items()},
                     "sends": decl.describe()["sends"], "trigger": protocol.triggered,
                     "outputs": list(decl.outputs)}
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    np.set_printoptions(precision=4, suppress=True, linewidth=120)
    print(f"experiment   {exp.experiment.name}  ({shown(exp.source)})")
    print(f"followers    {list(graph.followers)}   leaders {list(graph.leaders)}")
    if "containment" in d:
        print(f"containment  the followers go to x_F* = (W (x) I) x_L, W = -(L1)^-1 L2 (Lemma 5), a row per "
              f"follower, a column per leader:\n{np.asarray(d['containment']['W'])}")
    print(f"protocol     {decl.name}" + (f"  ({shown_class(p.cls)})" if p.cls else "  (built in)"))
    for name in decl.states:
        print(f"  state      {d['protocol']['states'][name]}")      # initial as the experiment gives it
    for name, prm in decl.params.items():
        left = " (the default; not in the file)" if name in d["protocol"]["defaults"] else ""
        print(f"  parameter  {name} = {p.params[name]!r}{left}   ({prm.describe()})")
    print(f"  sends      {d['protocol']['sends'] or 'nothing'}" + ("  (when send_when says so)" if protocol.triggered
                                                                   else ""))
    for name, out in decl.outputs.items():
        size = "a number" if out.size is None else f"size {out.size}"
        when = f", where {out.when} is true" if out.when else ""
        print(f"  output     {name} ({size} per follower, logged{when})" + (f": {out.doc}" if out.doc else ""))
    print(f"c            {des.c:.6g}")
    print(f"g            {np.round(des.g, 6).tolist()}")
    print(f"lambda0      {des.lambda0:.6g}")
    if bound_applies(decl.params):
        print(f"rho_min      {des.rho_min:.6g}   (Theorem 1: rho >= 4 c g_max / lambda_0)")
    for name in ("P", "K", "Gamma", "L", "F"):
        print(f"{name} =\n{np.asarray(d[name])}")
    print("checks:")
    for name, chk in d["checks"].items():
        print(f"  [{'ok' if chk['passed'] else 'FAIL'}] {name}: {chk['detail']}")
    return 0


def _cmd_protocols(args) -> int:
    from controllers import BUILT_IN

    if args.file:
        rows = [(cls.name, f"class = {spec!r}", cls) for spec, cls in _protocols_of(args.file)]
    else:
        rows = [(name, f"built in: kind = {name!r}", cls) for name, cls in BUILT_IN.items()]
        rows += [(cls.name, f"class = {spec!r} beside experiments/{folder}", cls)
                 for folder, spec, cls in _shipped_protocols()]
    for name, where, cls in rows:
        info = cls.describe()
        print(f"{name}  ({where})" + (f"\n  {info['doc']}" if info["doc"] else ""))
        for label, items in (("state", info["states"]), ("parameter", info["params"])):
            for item in items or ["none"]:
                print(f"  {label:10s} {item}")
        print(f"  {'sends':10s} {info['sends'] or 'nothing'}" + ("  (when send_when says so)" if info["trigger"] else ""))
        print()
    return 0


def _cmd_run(args) -> int:
    from dacdr.runner import run_experiment

    if not args.live and (args.port is not None or args.host is not None or args.realtime is not None):
        given = [f"--{k}" for k in ("port", "host", "realtime") if getattr(args, k) is not None]
        raise ConfigError(f"{', '.join(given)} set the live view: add --live")
    sets = list(args.set or ())
    if args.threads is not None:                 # --threads N is [experiment] threads = N
        sets.append(f"experiment.threads={args.threads}")
    args.plant = _plant_given(args.plant, sets)
    exp = _load(args.file, sets + _checked_as_run(args.plant, args.duration))
    video = {"width": args.width, "height": args.height, "fps": args.fps} if args.video else None
    live = None
    if args.live:                   # listening first: a port in use stops the run before it starts
        from dacdr.live import DEFAULT_PORT, LiveView
        live = LiveView(host=args.host or "127.0.0.1", port=DEFAULT_PORT if args.port is None else args.port,
                        realtime=args.realtime, name=f"dacdr {Path(args.file).stem}")
        print(f"dacdr: live view at {live.url} (Foxglove: Open connection -> Foxglove WebSocket)", file=sys.stderr,
              flush=True)
    from dacdr.assets import find_experiment
    from dacdr.warm import ahead
    try:
        with ahead(find_experiment(args.file), sets, args.plant, exp) as beside:   # on a cold cache: the loop
            out = run_experiment(exp, Path(args.out) if args.out else None, seed=args.seed, duration=args.duration,
                                 plant=args.plant, figures=not args.no_figures, quiet=False, video=args.video,
                                 video_options=video, live=live)
            summary = json.loads((out / "summary.json").read_text())
            if beside is not None and beside.poll() is None:       # compiled for later runs, beside this one
                if summary.get("interrupted"):
                    beside.kill()
                else:
                    print("dacdr: a first run on this numba cache: finishing the loop of whole periods for the runs "
                          "after it", file=sys.stderr, flush=True)
    finally:
        if live is not None:
            live.close()
    ct, fe, pk = summary["convergence_time"], summary["final_error"], summary["peak_control"]
    print(f"{shown(out)}  converged={summary['converged']}  "
          f"convergence_time={'-' if ct is None else f'{ct:.3f} s'}  "
          f"final_error={'-' if fe is None else f'{fe:.3e}'}  peak_control={'-' if pk is None else f'{pk:.4g}'}  "
          f"wall={summary['wall_time_s']:.2f} s" + ("  (interrupted)" if summary.get("interrupted") else ""))
    if summary.get("diverged"):
        print(f"dacdr: the run diverged: {summary['diverged']} (its log is kept in {shown(out)})", file=sys.stderr)
        return 1
    return 130 if summary.get("interrupted") else 0


def _cmd_warm(args) -> int:
    import time

    from controllers.numba_cache import READY
    from dacdr.assets import find_experiment
    from dacdr.threads import choose, pinned
    from dacdr.warm import mark_ready, warm

    sets = list(args.set or ())
    args.plant = _plant_given(args.plant, sets)
    t0 = time.perf_counter()
    exp = _load(args.file, sets + ([f"experiment.threads={args.threads}"] if args.threads is not None else [])
                + _checked_as_run(args.plant, None))
    threads = choose(exp.experiment.threads)
    with pinned(threads):
        made = warm(exp, plant=args.plant, beside=args.beside,
                    ready=(lambda: print(READY, flush=True)) if args.beside else None)
    if not args.beside:                          # (beside a run, the run marks it once both ended well)
        mark_ready(find_experiment(args.file), sets, args.plant, threads)      # what dacdr run looks for
    print(f"{shown(args.file)}  ready in {time.perf_counter() - t0:.1f} s: "
          + (", ".join(made) if made else
             f"nothing to compile ahead on the {exp.experiment.plant if args.plant is None else args.plant} plant"))
    return 0


def _check_campaign(args) -> int:
    """``dacdr sweep --check``: the campaign parsed, every run expanded and checked as a run would
    be (as before a campaign starts), designed with its protocol's checks (as the run makes them
    before it starts), and counted; nothing runs and nothing is written."""
    from dacdr.campaigns.spec import designed_runs, load_campaign_file
    if args.resume:
        raise ConfigError("--check runs nothing: give it without --resume")
    campaign = load_campaign_file(args.file)
    runs, designs = designed_runs(campaign)
    unique = len({r.run_id for r in runs})
    keys = ", ".join(campaign.keys) or "none"
    print(f"{shown(args.file)}  runs={len(runs)}  unique={unique}  points={len({r.point for r in runs})}"
          f"  designs={designs}  sampler={campaign.sampler}  swept={keys}  (checked and designed; nothing run)")
    return 0


def _cmd_render(args) -> int:
    from dacdr.render import render_run
    from dacdr.runlog import load_run

    run = load_run(args.run)
    out = Path(args.out) if args.out else (Path(args.run) / "video.mp4" if Path(args.run).is_dir()
                                           else Path(args.run).with_suffix(".mp4"))
    info = render_run(run, out, width=args.width, height=args.height, fps=args.fps, speed=args.speed)
    print(f"{shown(out)}  {info['frames']} frames {info['width']}x{info['height']} at {info['fps']:g} fps "
          f"({info['gl']})")
    return 0


def _cmd_report(args) -> int:
    from dacdr.report import write_report

    out = Path(args.out) if args.out else Path(args.runs[0]) / "report.html"
    if len(args.runs) == 1 and (Path(args.runs[0]) / "campaign.toml").is_file():
        from dacdr.campaigns.report import write_campaign_report
        print(shown(write_campaign_report(args.runs[0], out)))
        return 0
    print(shown(write_report(args.runs, out)))
    return 0


def _cmd_sweep(args) -> int:
    from dacdr.assets import find_experiment
    from dacdr.campaigns.execute import run_campaign

    args.file = str(find_experiment(args.file))       # a path, or a shipped campaign (studies/sigma_filter)

    if args.resume and args.out and Path(args.out) != Path(args.resume):
        raise ConfigError("give --out or --resume, not both: --resume DIR goes on in DIR")
    if args.check:
        return _check_campaign(args)
    out = args.resume or args.out
    root, counts = run_campaign(args.file, out, workers=args.workers, scheduler=args.scheduler, keep=args.keep,
                                resume=args.resume is not None)
    total = sum(counts.values())
    print(f"{shown(root)}  runs={total}  " + "  ".join(f"{k}={v}" for k, v in sorted(counts.items())))
    bad = counts.get("failed", 0) + counts.get("timeout", 0)
    if bad:
        print(f"dacdr: {bad} run(s) failed or timed out; their rows say why (dacdr report {shown(root)})",
              file=sys.stderr)
        return 1
    return 0


def _figure_dir(out, default: Path) -> Path:
    outdir = Path(out) if out else default
    if outdir.exists() and not outdir.is_dir():
        raise RunError(f"--out {shown(outdir)} is a file; figures are written into a directory")
    return outdir


def _cmd_plot(args) -> int:
    from dacdr.figures import check_formats, plot_compare, plot_run
    from dacdr.runlog import load_run

    formats = check_formats(args.format, args.dpi)
    run = load_run(args.run)
    other = load_run(args.compare) if args.compare else None
    outdir = _figure_dir(args.out, Path(args.run) / "figures" if Path(args.run).is_dir() else Path("figures"))
    paths = plot_run(run, outdir, formats=formats, dpi=args.dpi)
    if other is not None:
        paths += plot_compare(run, other, outdir, formats=formats, dpi=args.dpi)
    for p in paths:
        print(shown(p))
    return 0


def _cmd_fig2(args) -> int:
    from dacdr.figures import check_formats, plot_fig2
    from dacdr.runlog import load_run

    formats = check_formats(args.format, args.dpi)
    runs = [load_run(r) for r in (args.case1, args.case2, args.nofilter)]
    outdir = _figure_dir(args.out, Path("figures"))
    for p in plot_fig2(*runs, outdir / "fig2", formats=formats, dpi=args.dpi):
        print(shown(p))
    return 0


def _cmd_layout(args) -> int:
    from dacdr.foxglove import layout

    src = Path(args.source)
    if src.is_dir() or src.suffix == ".mcap":
        from dacdr.runlog import read_layout
        lay, name = read_layout(src)
        followers = lay["followers"]
    else:
        from dacdr.assembly import build_graph
        exp = _load(args.source, args.set)
        followers, name = list(build_graph(exp).followers), exp.experiment.name
    text = layout(followers, title=name)
    if args.out is None:
        print(text)
        return 0
    out = Path(args.out)
    if out.is_dir():
        raise RunError(f"--out {shown(out)} is a directory; give the layout's file name")
    from dacdr.files import write_text
    print(shown(write_text(out, text + "\n")))
    return 0


def _cmd_list(args) -> int:
    from dacdr.assets import shipped

    files = shipped()
    width = max(len(f.name) for f in files)
    for kind, title in (("experiment", "experiments (dacdr run NAME, dacdr design NAME)"),
                        ("campaign", "campaigns (dacdr sweep NAME)")):
        if kind == "campaign":
            print()
        print(f"{title}:")
        for f in files:
            if f.kind == kind:
                print(f"  {f.name:{width}s}  {f.description}".rstrip())
    return 0


def _protocols_of(given: str) -> list:
    """("FILE.py:Class", class) of the protocol ``given`` names (``FILE.py:Class``), or of every
    protocol in ``FILE.py``; a ConfigError in one line where there is none."""
    from controllers.custom import load_protocol
    from controllers.protocol import ProtocolError
    where, _, name = given.rpartition(":")
    if not where.endswith(".py"):                       # no :Class (or a colon in the path itself)
        where, name = given, ""
    path = Path(where).expanduser().resolve()
    if not where.endswith(".py"):
        raise ConfigError(f"dacdr protocols FILE: a protocol's file, FILE.py or FILE.py:Class: got {given!r}")
    if not path.is_file():
        raise ConfigError(f"dacdr protocols: no file {shown(path)}")
    try:
        found = [(name, load_protocol(None, f"{path}:{name}"))] if name else _protocols_in(path)
    except ProtocolError as exc:
        raise ConfigError(f"dacdr protocols {given}: {exc}") from None
    if not found:
        raise ConfigError(f"dacdr protocols: {shown(path)} defines no protocol (a class of controllers.Protocol)")
    return [(f"{shown(path)}:{n}", cls) for n, cls in found]


def _protocols_in(path: Path) -> list:
    """(name, class) of every protocol a Python file defines (``class NAME(...)`` lines whose class
    subclasses controllers.Protocol, the paper's own that it imports left out)."""
    import inspect

    from controllers import Protocol
    from controllers.custom import load_class
    out = []
    for name in sorted(set(re.findall(r"^class (\w+)\(", path.read_text(), flags=re.M))):
        obj = load_class(f"{path}:{name}")
        if inspect.isclass(obj) and issubclass(obj, Protocol) and obj.__module__ != "controllers.paper":
            out.append((name, obj))
    return out


def _shipped_protocols() -> list:
    """(folder, "FILE.py:Class", class) of every protocol in the shipped experiments' Python files."""
    from dacdr.assets import experiments_dir
    return [(path.parent.name, f"{path.name}:{name}", obj) for path in sorted(experiments_dir().glob("*/*.py"))
            if path.name not in ("__init__.py", "figure.py") for name, obj in _protocols_in(path)]


def _count(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"should be an integer >= 0: got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"should be an integer >= 0: got {v}")
    return v


def _frame_size(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"should be an even positive integer: got {text!r}") from None
    if v <= 0 or v % 2:
        raise argparse.ArgumentTypeError(f"should be an even positive integer (H.264 4:2:0 needs even frame "
                                         f"sizes): got {v}")
    return v


def _figure_args(p):
    p.add_argument("--format", default="png", help="png, pdf, svg, or several comma-separated (default png)")
    p.add_argument("--dpi", type=_positive_float, help="dots per inch of PNG (default 200)")


def _positive_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"should be a number > 0: got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"should be a finite number > 0: got {text}")
    return v


def _plant_arg(text):
    """``--plant``: a registered plant's name, or a plant of your own as ``FILE.py:NAME`` (relative to
    this folder: the file made absolute here) or ``package.module:NAME``, as ``experiment.plant``."""
    if ":" not in text:
        if text not in plant_names():
            raise argparse.ArgumentTypeError(f"should be {plant_forms()}: got {text!r}")
        return text
    where, _, name = text.rpartition(":")
    if where.endswith(".py"):
        path = Path(where).expanduser()
        if not path.is_file():
            raise argparse.ArgumentTypeError(f"no file {where} (a relative path is taken from this folder): "
                                             f"got {text!r}")
        return f"{path.resolve()}:{name}"
    import importlib.util
    try:
        found = importlib.util.find_spec(where) is not None
    except (ImportError, ValueError):             # a dotted name whose package is not there
        found = False
    if not found:
        hint = (f"the file is named with its .py: --plant {where}.py:{name}" if Path(f"{where}.py").is_file()
                else "a file is named FILE.py:NAME, relative to this folder")
        raise argparse.ArgumentTypeError(f"no module named {where!r} ({hint}): got {text!r}")
    return text


def _plant_help() -> str:
    return (f"the plant instead of the file's: {', '.join(plant_names())}, or FILE.py:NAME (relative to this "
            "folder) / package.module:NAME for a plant of your own")


def _plant_given(plant: str | None, sets: list) -> str | None:
    """What ``--plant`` hands the run: a registered plant's name as it is; a plant of your own
    appended to ``sets`` as ``experiment.plant`` (so loading the file imports its module, and the
    marker of a compile ahead is keyed by it) and None returned."""
    if plant is None or ":" not in plant:
        return plant
    sets.append(f"experiment.plant={json.dumps(plant)}")
    return None


def _checked_as_run(plant: str | None, duration: float | None) -> list:
    """``--set`` items for a registered ``--plant`` and ``--duration``, so that the file is checked as
    the run it makes (its real conditions against the plant that runs them, a fault's time against
    the run's length), not only run so."""
    return (([f"experiment.plant={json.dumps(plant)}"] if plant is not None else [])
            + ([f"experiment.duration={duration!r}"] if duration is not None else []))


def _port(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"should be a TCP port, 0 to 65535: got {text!r}") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"should be a TCP port, 0 to 65535: got {v}")
    return v


def _set_arg(p) -> None:
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a key of the file (dotted, the value in TOML syntax), e.g. protocol.sigma=0.5; "
                        "repeatable")


def _video_args(p) -> None:
    p.add_argument("--width", type=_frame_size, default=640, help="pixels (default 640)")
    p.add_argument("--height", type=_frame_size, default=480, help="pixels (default 480)")
    p.add_argument("--fps", type=_positive_float, default=30.0, help="video frames per second (default 30)")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="dacdr", description="Distributed adaptive consensus disturbance rejection testbed")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    d = sub.add_parser("design", help="print the gain design and the checks of an experiment file")
    d.add_argument("file")
    d.add_argument("--json", action="store_true", help="print a JSON object")
    d.add_argument("--plant", type=_plant_arg, metavar="PLANT", help=_plant_help())
    _set_arg(d)
    d.set_defaults(func=_cmd_design)
    r = sub.add_parser("run", help="run an experiment file and write a run directory")
    r.add_argument("file")
    r.add_argument("--out", help="run directory (default runs/<name>-<UTC time>/)")
    r.add_argument("--plant", type=_plant_arg, metavar="PLANT", help=_plant_help())
    r.add_argument("--seed", type=int)
    r.add_argument("--duration", type=float)
    r.add_argument("--threads", type=int, help="threads of the compiled step (default: the cores free when the run "
                                               "starts; as [experiment] threads)")
    r.add_argument("--video", action="store_true", help="also render video.mp4 (offscreen, EGL)")
    r.add_argument("--no-figures", action="store_true",
                   help="write no figures/ (they take a second or so: many short runs from a script; dacdr plot RUN "
                        "draws them later)")
    r.add_argument("--live", action="store_true",
                   help="serve the run's channels over Foxglove's WebSocket protocol while it runs")
    r.add_argument("--host", help="interface the live view listens on (default 127.0.0.1; 0.0.0.0 for all)")
    r.add_argument("--port", type=_port, help="TCP port of the live view (default 8765)")
    r.add_argument("--realtime", type=_positive_float, metavar="X",
                   help="pace the live run at X times the wall clock (default: as fast as it runs)")
    _set_arg(r)
    _video_args(r)
    r.set_defaults(func=_cmd_run)
    w = sub.add_parser("warm", help="compile ahead what a run of an experiment file compiles (on mujoco all but its "
                                    "protocol's equations) into numba's cache: a new machine, a cluster's node")
    w.add_argument("file")
    w.add_argument("--plant", type=_plant_arg, metavar="PLANT", help=_plant_help())
    w.add_argument("--threads", type=int, help="the threads the runs will take (default: as dacdr run chooses)")
    w.add_argument("--beside", action="store_true",
                   help="what dacdr run on a cold cache starts beside itself: the row step and the fault layers' "
                        "functions, then the loop for later runs (not the force callback, which the run compiles)")
    _set_arg(w)
    w.set_defaults(func=_cmd_warm)
    v = sub.add_parser("render", help="render a finished run to MP4 from its log")
    v.add_argument("run")
    v.add_argument("--out", help="the MP4 file (default RUN/video.mp4)")
    v.add_argument("--speed", type=_positive_float, default=4.0,
                   help="sim seconds per video second (default 4: a 40 s run is a 10 s video)")
    _video_args(v)
    v.set_defaults(func=_cmd_render)
    rp = sub.add_parser("report", help="one HTML page: design, metrics side by side, plots, videos")
    rp.add_argument("runs", nargs="+")
    rp.add_argument("--out")
    rp.set_defaults(func=_cmd_report)
    p = sub.add_parser("plot", help="plot a run (Fig. 2); --compare adds another run's errors and alpha dashed")
    p.add_argument("run")
    p.add_argument("--compare")
    p.add_argument("--out")
    _figure_args(p)
    p.set_defaults(func=_cmd_plot)
    f2 = sub.add_parser("fig2", help="the paper's Fig. 2 from three runs: case 1, case 2 and case 2 without filter")
    f2.add_argument("case1")
    f2.add_argument("case2")
    f2.add_argument("nofilter")
    f2.add_argument("--out", help="the folder of fig2.<format> (default figures/)")
    _figure_args(f2)
    f2.set_defaults(func=_cmd_fig2)
    sw = sub.add_parser("sweep", help="run a campaign: a parameter sweep or Monte Carlo, on Dask")
    sw.add_argument("file", help="the campaign file (with --resume: the one the directory was started from)")
    sw.add_argument("--out", help="campaign directory (default campaigns/<file name>/)")
    sw.add_argument("--workers", type=_count, help="worker processes of a local cluster (default: as many as cores); "
                                                   "0: serially in this process")
    sw.add_argument("--scheduler", help="address of an existing Dask cluster, e.g. tcp://host:8786")
    sw.add_argument("--keep", choices=("logs", "summaries"), default=None,
                    help="what each run keeps: its whole directory (the default), or only summary.json and "
                         "config.resolved.toml; a resume keeps what the campaign started with")
    sw.add_argument("--resume", metavar="DIR", help="run what a campaign directory is missing")
    sw.add_argument("--check", action="store_true",
                    help="check every run of the campaign and count them; nothing runs, nothing is written")
    sw.set_defaults(func=_cmd_sweep)
    lo = sub.add_parser("layout", help="a Foxglove layout for a run or an experiment file: the 3D panel, "
                                       "plots of ||xi_i|| and alpha_i of every follower, the log")
    lo.add_argument("source", help="a run directory, a run.mcap, or an experiment file")
    lo.add_argument("--out", help="write the layout here (default: print it)")
    _set_arg(lo)
    lo.set_defaults(func=_cmd_layout)
    ls = sub.add_parser("experiments", help="list the experiment and campaign files shipped with dacdr, by name")
    ls.set_defaults(func=_cmd_list)
    pr = sub.add_parser("protocols", help="list the built-in and shipped protocols with their states and parameters, "
                                          "or those of a file of your own")
    pr.add_argument("file", nargs="?", metavar="FILE.py[:Class]",
                    help="a protocol's file (every protocol in it) or one class of it")
    pr.set_defaults(func=_cmd_protocols)
    return ap


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    """Warnings at the command line as one line each (a torn log recovered, a numpy overflow)."""
    return f"dacdr: warning: {message}\n"


def main(argv=None) -> int:
    fmt, warnings.formatwarning = warnings.formatwarning, _one_line_warning
    try:
        try:
            code = _main(argv)
        finally:
            sys.stdout.flush()          # a closed pipe shows here (after --help too), not when the interpreter exits
        return code
    except BrokenPipeError:             # the reader has what it wanted (dacdr design --json | head -1)
        _drop_stdout()
        return 0
    finally:
        warnings.formatwarning = fmt


def _drop_stdout() -> None:
    """Point stdout at the null device, so that what its buffer holds, flushed at exit, goes
    nowhere instead of raising BrokenPipeError again."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):     # not a file (a test's capture): nothing to flush into a pipe
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
    finally:
        os.close(devnull)


#: what Python's str.splitlines breaks a line at, and the other control characters
_BREAKS = {c: f"\\x{c:02x}" if c < 0x100 else f"\\u{c:04x}" for c in
           [*range(0x00, 0x20), 0x7f, 0x85, 0x2028, 0x2029] if chr(c) not in " "}


def one_line(text: str) -> str:
    """``text`` as one line: line breaks and control characters (a value a user gave, echoed back)
    written as escapes."""
    return text.translate(_BREAKS)


@contextlib.contextmanager
def _protocol_notices(on: bool):
    """Every command that loads a file of protocol code an experiment names (``dacdr design``,
    ``run``, ``sweep``, ``warm``, ``render`` of such a run, ...) says on stderr which file it runs
    (:data:`controllers.custom.log`), before it runs it; not ``dacdr protocols``, the listing of
    the shipped ones."""
    if not on:
        yield
        return
    import logging
    from controllers.custom import log
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("dacdr: %(message)s"))

    def as_shown(record):                # the file as a path you can use (a shipped one by its name)
        record.args = tuple(shown(a) if isinstance(a, (str, Path)) else a for a in (record.args or ()))
        return True
    handler.addFilter(as_shown)
    level, propagate = log.level, log.propagate
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    log.propagate = False
    try:
        yield
    finally:
        log.removeHandler(handler)
        log.setLevel(level)
        log.propagate = propagate


def _main(argv) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "duration", None) is not None and not args.duration > 0:
        print(f"dacdr: error: --duration should be > 0: got {args.duration}", file=sys.stderr)
        return 2
    if getattr(args, "seed", None) is not None and args.seed < 0:
        print(f"dacdr: error: --seed should be >= 0: got {args.seed}", file=sys.stderr)
        return 2
    try:
        with _protocol_notices(args.func is not _cmd_protocols or bool(getattr(args, "file", None))):
            return args.func(args)
    except DacdrError as exc:
        print(f"dacdr: error: {one_line(str(exc))}", file=sys.stderr)
        return 2
    except BrokenPipeError:            # stdout's reader went away: main ends quietly
        raise
    except OSError as exc:             # a file that cannot be read or written (disk full, permissions)
        where = f": {shown(exc.filename)}" if exc.filename else ""
        print(f"dacdr: error: {one_line(str(exc.strerror or exc))}{one_line(where)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:                # (a campaign's says how to go on)
        print("dacdr: interrupted" + (f"; {one_line(str(exc))}" if str(exc) else ""), file=sys.stderr)
        return 130
    except Exception as exc:          # an equation of a protocol of your own raised while the run went
        from controllers import ProtocolFailed
        if isinstance(exc, ProtocolFailed):          # ... where Python does not raise the same
            print(f"dacdr: error: {one_line(str(exc))}; nothing of the run is kept", file=sys.stderr)
            return 2
        notes = [n for n in getattr(exc, "__notes__", ()) if n.startswith("raised by protocol")]
        if not notes:
            raise
        print(f"dacdr: error: {type(exc).__name__}: {exc} ({notes[0]}); nothing of the run is kept", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
