"""Runs an experiment end to end: resolve, check, simulate, log, summarise, plot.

The run directory is written under a temporary name beside its final place and
renamed only when everything is in it, so a failed run never leaves a directory
that looks complete.  Timing has one owner: this module fixes the log period from
``log_rate`` (and, for sampled plants, checks the control and physics periods).
"""

from __future__ import annotations

import datetime as _dt
import json
import shutil
import signal
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from dacdr.assets import shown
from dacdr.config import Experiment
from dacdr.errors import RunError, RunTimeout, StorageError
from dacdr.files import why_not_written
from dacdr.metrics import RunningSummary
from dacdr.models import units
from dacdr.plants import plant as plant_kind, said
from dacdr.runlog import RunWriter, load_run, run_metadata
from dacdr.assembly import Setup, build_setup, design_record

__all__ = ["run_experiment", "log_times", "simulate", "warm_up"]


def log_times(duration: float, log_rate: float) -> np.ndarray:
    """Sample times 0, 1/log_rate, ..., up to and including ``duration`` when it falls on the grid."""
    n = int(np.floor(duration * log_rate + 1e-9))
    t = np.arange(n + 1) / log_rate
    if duration - t[-1] > 1e-12:
        t = np.append(t, duration)
    return t


class _Progress:
    """The run's progress in sim time, a tqdm bar on stderr, only on a terminal."""

    def __init__(self, total: float, label: str):
        from tqdm import tqdm
        self._bar = tqdm(total=float(total), desc=label, unit="sim s", disable=None, leave=True, mininterval=0.2,
                         bar_format="{desc} {bar} {percentage:5.1f}%  t = {n:7.2f} s  {elapsed} wall", file=sys.stderr)

    def __call__(self, t: float) -> None:
        bar = self._bar
        if not bar.disable and t > bar.n:
            bar.update(min(float(t), bar.total) - bar.n)

    def close(self) -> None:
        self._bar.close()


def checked_for_plant(exp):
    """The checks of the experiment's plant (its rates, where sampled, and its own, such as the
    mujoco plant's model), which ``dacdr run`` and ``dacdr design`` make before anything else;
    returns the sampled timing or None.  Raises ConfigError."""
    e = exp.experiment
    kind = plant_kind(e.plant)
    kind.load()                          # a registration that cannot be loaded: said here, before any write
    if not kind.sampled:
        kind.check_experiment(exp)
        return None
    from dacdr.sampled import check_rates
    timing = check_rates(physics_rate=e.physics_rate, control_rate=e.control_rate, log_rate=e.log_rate,
                         duration=e.duration)
    kind.check_experiment(exp)
    return timing


def simulate(setup: Setup, *, progress=None, sink=None, keep: bool = True):
    """Run the setup's plant; returns (outputs dict with t, info dict).

    ``sink(t, sample)`` receives each log sample as it is made (sampled plants stream;
    the continuous reference hands its samples over when its solve ends).  ``keep=False``: a
    sampled plant's outputs are ``t`` alone, its samples not kept (they went to the sink).
    """
    e = setup.experiment.experiment
    timing = checked_for_plant(setup.experiment)
    kind = plant_kind(e.plant)
    if not kind.sampled:
        try:
            out, info = kind.load()(setup, log_times(e.duration, e.log_rate), progress=progress)
        except KeyboardInterrupt:
            return {"t": np.zeros(0)}, {"interrupted": True}
        if sink is not None:
            for k, t in enumerate(out["t"]):
                sink(float(t), {key: a[k] for key, a in out.items() if key != "t"})
        info["interrupted"] = False
        info.setdefault("diverged", None)         # the keys of a sampled plant's summary (a solver failure raises)
        return out, info
    from dacdr.sampled import run_sampled
    from dacdr.threads import for_run
    with for_run(e.threads) as threads, kind.open(setup, timing) as p:
        try:
            _plant_info(setup, p)                 # its keys, before any period
        except RunError:
            raise
        except Exception:                         # an info() that needs the run first: checked at its end
            pass
        result = run_sampled(setup, p, timing, progress=progress, sink=sink, keep=keep)
        info = _plant_info(setup, p)
    info["threads"] = threads if result.threads is None else result.threads
    info["controller_split_periods"] = result.controller_splits
    info["interrupted"] = result.interrupted
    info["diverged"] = result.diverged
    if result.layers.network.general:
        info["links"] = result.layers.network.link_stats()
        # the totals as scalars: a campaign's table has a column of each (a trigger's threshold swept)
        info["messages_sent"] = sum(ln["sent"] for ln in info["links"])
        info["messages_delivered"] = sum(ln["delivered"] for ln in info["links"])
    return result.outputs, info


#: the keys of ``summary.json`` that the run itself writes (:func:`run_summary`, :func:`simulate` and
#: the metrics of :mod:`dacdr.metrics`), which a plant's ``info()`` may not give
RUN_KEYS = frozenset({
    "converged", "convergence_time", "final_error", "max_error", "error_kind", "tolerance", "peak_control",
    "peak_control_time", "peak_control_agent", "final_alpha", "final_b", "final_states",
    "name", "plant", "protocol", "protocol_class", "observer", "protocol_params", "duration", "seed", "overrides",
    "n_followers", "n_leaders", "samples", "simulated_until", "wall_time_s",
    "threads", "controller_split_periods", "interrupted", "diverged", "links", "messages_sent", "messages_delivered",
    "orbit", "faults",
    "conditions_not_applied"})


def _plant_info(setup: Setup, p) -> dict:
    """The sampled plant ``p``'s ``info()``: a RunError in one line where it is not a dict or gives
    a key of the run's own summary (:data:`RUN_KEYS`), which would overwrite the run's number."""
    info = p.info()
    plant = said(setup.experiment.experiment.plant, p)
    if not isinstance(info, dict):
        raise RunError(f"{plant}: info() gave a {type(info).__name__}; expected a dict of what the run's summary "
                       "says of the plant")
    clash = sorted(RUN_KEYS.intersection(info))
    if clash:
        raise RunError(f"{plant}: info() gives {', '.join(map(repr, clash))}, which the run's summary.json says "
                       "itself; give the plant's own under other names (the run's keys: "
                       "dacdr.runner.RUN_KEYS)")
    return info


def _source_bytes(exp: Experiment, fallback: str) -> bytes:
    try:
        return Path(exp.source).read_bytes()
    except OSError:
        return fallback.encode()


def scheduled_events(setup: Setup) -> list[tuple]:
    """(time s, level, message) of what the experiment makes happen at known times: graph
    switches, link outages, thruster faults, agents that fail (``/log``, as the run passes them)."""
    c = setup.experiment.conditions
    ev = []
    for mode in (setup.schedule.modes[1:] if setup.schedule is not None else ()):
        ev.append((mode.start, "info", f"graph switched to mode {mode.index}: edges "
                                       f"{[list(e) for e in mode.graph.edges]}"
                                       + ("" if mode.spanning else " (no spanning tree by itself)")))
    if c.network is not None:
        for e, ls in sorted(c.network.links.items()):
            for t0, t1 in ls.down:
                ev.append((t0, "warning", f"link {list(e)} down (until t = {t1:g} s)"))
                if t1 < setup.experiment.experiment.duration:
                    ev.append((t1, "info", f"link {list(e)} up again"))
    thrusters = "thrusters" in plant_kind(setup.experiment.experiment.plant).applies    # else not flown: not said
    for f in (c.thrusters.faults if c.thrusters is not None and thrusters else ()):
        ev.append((f.at, "error", f"thruster {f.thruster} of agent {f.agent} {'fails off' if f.mode == 'off' else 'is stuck on'}"))
    for f in c.agent_faults:
        ev.append((f.at, "error", f"agent {f.agent} " + ("falls silent (stops sending)" if f.mode == "silent" else
                                                        "dies (stops sending and thrusting)")))
    return sorted(ev, key=lambda e: e[0])


def conditions_summary(setup: Setup) -> dict:
    """The real conditions that were active, with the draws made once for the run (for
    ``summary.json``); empty in the ideal world."""
    import dataclasses
    c = setup.experiment.conditions
    out: dict = {}
    if c.sensing is not None:
        out["sensing"] = dataclasses.asdict(c.sensing)
    if c.network is not None:
        out["network"] = {"default": dataclasses.asdict(c.network.default),
                          "links": [{"edge": list(e), **dataclasses.asdict(ls)} for e, ls in sorted(c.network.links.items())]}
    if setup.schedule is not None and setup.schedule.switching:
        modes = setup.schedule.modes
        out["switching"] = {"dwell": c.dwell, "modes": len(modes),
                            "modes_without_spanning_tree": sum(not m.spanning for m in modes), "first_modes": [
            {"from": m.start, "edges": [list(e) for e in m.graph.edges], "weights": list(m.graph.weights),
             "spanning_tree": m.spanning} for m in modes[:20]]}
    if c.thrusters is not None and "thrusters" in plant_kind(setup.experiment.experiment.plant).applies:
        out["thrusters"] = dataclasses.asdict(c.thrusters)         # (else in conditions_not_applied)
    if c.mismatch is not None:
        pt = setup.plant
        out["mismatch"] = {**dataclasses.asdict(c.mismatch), "agents": list(setup.graph.agents),
                           "mass_kg": pt.mass.tolist(), "inertia_kg_m2": pt.inertia.tolist(), "plant_eta0": pt.eta0}
    if c.agent_faults:
        out["agents"] = [dataclasses.asdict(f) for f in c.agent_faults]
    return out


def _log_events(writer: RunWriter, summary: dict, info: dict, t) -> None:
    """Events for Foxglove's log panel (foxglove.Log on /log)."""
    end = float(t[-1]) if len(t) else 0.0
    if summary.get("converged"):
        writer.event(summary["convergence_time"], "info",
                     f"converged: error below {summary['tolerance']:g} from t = {summary['convergence_time']:.3f} s")
    elif len(t):
        writer.event(end, "warning", f"not converged: final error {summary['final_error']:.3e}")
    if info.get("saturated_control_periods"):
        writer.event(end, "warning", f"thrusters saturated in {info['saturated_control_periods']} control periods")
    if info.get("controller_split_periods"):
        writer.event(end, "info", f"controllers split {info['controller_split_periods']} control periods into "
                                   "implicit substeps (stiff transient)")
    if info.get("interrupted"):
        writer.event(end, "warning", f"interrupted at t = {end:.3f} s")
    if info.get("diverged"):
        writer.event(end, "error", f"diverged: {info['diverged']}")


@contextmanager
def _whole_samples(write):
    """``write`` wrapped so that Ctrl-C never lands inside it: while a sample (and the chunk it
    may flush) is being written and counted, SIGINT is held and raised as KeyboardInterrupt once the write
    is done.  Elsewhere Ctrl-C acts at once, as usual.  Only in the main thread (where Python
    delivers signals) and where SIGINT is not ignored; otherwise ``write`` is returned as it is."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) in (
            signal.SIG_IGN, None):
        yield write
        return
    state = {"inside": False, "held": False}

    def on_sigint(signum, frame):
        if state["inside"]:
            state["held"] = True
        else:
            raise KeyboardInterrupt

    def whole(t, sample):
        state["inside"] = True
        try:
            write(t, sample)
        finally:
            state["inside"] = False
        if state["held"]:
            state["held"] = False
            raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield whole
    finally:
        signal.signal(signal.SIGINT, previous)


def _both(first, second):
    """One progress callable that tells two."""
    def both(t):
        first(t)
        second(t)
    return both


def _deadline(progress, t0: float, timeout: float | None):
    """``progress`` that also raises RunTimeout once ``timeout`` s have passed since t0."""
    if timeout is None:
        return progress

    def check(t):
        if time.perf_counter() - t0 > timeout:
            raise RunTimeout(f"timeout: the run took more than {timeout:g} s of wall time (stopped at t = {t:.6g} s "
                             "of sim time)")
        if progress is not None:
            progress(t)
    return check


def warm_up(exp: Experiment, *, plant: str | None = None) -> None:
    """Compile (and cache) every compiled function a run of ``exp`` uses, in this process, writing
    nothing: its protocol's own (its setup is built) and, by running the first few control periods
    (sampled plants), the generic ones.  A protocol of your own is not run here (it might take the
    process with it): the periods run the built-in adaptive protocol in its place, which compiles
    the same generic code.  ``plant``: another plant than the file's."""
    setup = build_setup(exp.resolve(plant=plant))
    e = setup.experiment.experiment
    if not plant_kind(e.plant).sampled:
        return
    from controllers import BUILT_IN
    if setup.experiment.protocol.protocol not in BUILT_IN.values():
        from dacdr.config import parse_experiment
        doc = dict(exp.doc)
        p = doc["protocol"]
        doc["protocol"] = {"kind": "adaptive", **{k: p[k] for k in ("c", "mu", "P", "lmi_margin") if k in p}}
        doc["initial"] = {k: v for k, v in doc.get("initial", {}).items() if k in ("x", "d", "offset")}
        setup = build_setup(parse_experiment(doc, source=exp.source).resolve(plant=plant))
    from dacdr.sampled import check_rates, run_sampled
    timing = check_rates(physics_rate=e.physics_rate, control_rate=e.control_rate, log_rate=e.control_rate,
                         duration=3.0 / e.control_rate)
    import dataclasses
    timing = dataclasses.replace(timing, controls_per_log=2)     # a log sample's period and a compiled one
    with plant_kind(e.plant).open(setup, timing) as p:
        run_sampled(setup, p, timing)


def default_run_dir(name: str) -> Path:
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
    return Path("runs") / f"{name}-{stamp}"


def run_experiment(exp: Experiment, out: Path | None = None, *, seed=None, duration=None, plant=None,
                   figures: bool = True, quiet: bool = True, video: bool = False, video_options=None,
                   timeout: float | None = None, live=None, log: bool = True, progress=None) -> Path:
    """Run an experiment and write its run directory; returns its path.

    Parameters
    ----------
    exp : Experiment
        As loaded; uniform draws are resolved here from the seed.
    out : path, optional
        Run directory; ``runs/<name>-<UTC time>/`` by default.  Must not exist or be empty.
    seed, duration, plant : optional
        Overrides of ``[experiment]``.
    figures : bool
        Also plot the run's figures into ``figures/``.
    quiet : bool
        No progress bar.
    video : bool
        Also render ``video.mp4`` from the log (after the run), with ``video_options``
        (:func:`dacdr.render.render_run`'s keywords).
    timeout : float, optional
        Wall time (s) the simulation may take: past it the run stops at its next log sample (or
        solver step) with :class:`~dacdr.errors.RunTimeout`, and nothing is left of it.
    live : dacdr.live.LiveView, optional
        A live view (already listening): the log's channels are made in its context, so its
        clients get every message the log does, and it paces the run (``realtime``).  The
        caller closes it.
    log : bool
        Write ``run.mcap`` (and what is made from it: figures, video).  Without it the run
        directory holds ``config.resolved.toml`` and ``summary.json`` only, the summary made from
        the samples in memory, as a logged run's is (a campaign's ``--keep summaries``).
    progress : callable, optional
        Called with the sim time (s) as the run goes, at least once a log sample (a notebook's own
        progress, or ``benchmarks/soak.py``'s memory trace); it runs between samples, in the run's
        thread.

    The phases: everything checked (:func:`_checked`), the run directory under its temporary
    name (:func:`_partial_dir`), the log opened (:func:`_open_log`), the simulation streamed into
    it (:func:`_simulate_logged`), the summary (:func:`run_summary`) and the log's events, the
    figures and the video (:func:`_products`), then the rename.  The log streams while the run
    goes, so a killed run leaves ``.NAME.partial/run.mcap`` readable to its last flush.  Ctrl-C
    ends the run cleanly: the log is finished and the summary says ``"interrupted": true``.
    """
    if not log and (figures or video or live is not None):
        raise ValueError("figures, a video and a live view are made from the log: they need log=True")
    resolved, setup = _checked(exp, seed=seed, duration=duration, plant=plant,
                               video_options=video_options if video else None)
    out, tmp = _partial_dir(out, resolved.experiment.name)
    video_failed = None
    writer = None
    try:
        config_toml = _write_config(tmp, exp, resolved)
        writer = _open_log(tmp, exp, resolved, setup, config_toml, live) if log else None
        t, metrics, info, wall = _simulate_logged(writer, setup, quiet=quiet, timeout=timeout, live=live,
                                                  progress=progress)
        summary = run_summary(resolved, setup, t, metrics, info, wall)
        _close_log(writer, summary, info, t)
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        video_failed = _products(tmp, len(t) > 0, figures=figures, video=video, video_options=video_options)
        if out.exists():
            out.rmdir()
        tmp.rename(out)
    except (OSError, StorageError) as exc:     # the disk full, a file size limit: nothing kept
        _abandon(writer, tmp)
        raise _not_written(exc, out, tmp) from None
    except BaseException:
        _abandon(writer, tmp)
        raise
    if video_failed is not None:
        raise RunError(f"the run is complete in {shown(out)}, but its video could not be rendered: {video_failed}; "
                       f"try again with dacdr render {shown(out)}")
    return out


def _not_written(exc, out: Path, tmp: Path) -> StorageError:
    """The StorageError of a run that could not be written (``exc`` an OSError or the log's own
    StorageError), saying that nothing of it is kept."""
    if isinstance(exc, StorageError):
        return StorageError(f"{exc}; nothing of the run {shown(out)} is kept")
    where = Path(exc.filename) if exc.filename else tmp
    return StorageError(f"cannot write the run {shown(out)}: {why_not_written(exc, where)} ({shown(where)}); "
                        "nothing of it is kept")


def _close_log(writer: RunWriter | None, summary: dict, info: dict, t) -> None:
    """The log's events of the run's end (:func:`_log_events`), and the log closed."""
    if writer is not None:
        _log_events(writer, summary, info, t)
        writer.close()


def _abandon(writer: RunWriter | None, tmp: Path) -> None:
    """A run that failed or was stopped: its log closed (its channels leave a live view too), its
    temporary directory removed."""
    if writer is not None:
        try:
            writer.close()
        except Exception:                # pragma: no cover - the first error is the one to tell
            pass
    shutil.rmtree(tmp, ignore_errors=True)


def _checked(exp: Experiment, *, seed, duration, plant, video_options) -> tuple:
    """(the resolved experiment, its setup), every check made before anything is written; the
    video's options (None: no video) are checked now, as the video is made at the end."""
    resolved = exp.resolve(seed=seed, duration=duration, plant=plant)
    setup = build_setup(resolved)
    checked_for_plant(setup.experiment)
    if video_options is not None:
        from dacdr.gl import select_gl
        from dacdr.render import check_video_options
        check_video_options(**{k: v for k, v in video_options.items() if k in ("width", "height", "fps", "speed")})
        select_gl()
    return resolved, setup


def _partial_dir(out, name: str) -> tuple[Path, Path]:
    """(the run directory, the empty temporary one beside it that becomes it at the end)."""
    out = Path(out) if out is not None else default_run_dir(name)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise RunError(f"--out {shown(out)} already exists and is not empty; choose another directory")
    tmp = out.parent / f".{out.name}.partial"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
    except OSError as exc:
        raise RunError(f"cannot create the run directory {shown(out)}: {exc.strerror}") from None
    return out, tmp


def _write_config(tmp: Path, exp: Experiment, resolved: Experiment) -> str:
    """``config.resolved.toml`` written (every draw made explicit); returns its text."""
    config_toml = resolved.to_toml(header=f"resolved from {shown(exp.source)}: every draw made explicit "
                                          f"(seed {resolved.experiment.seed})")
    (tmp / "config.resolved.toml").write_text(config_toml)
    return config_toml


def _units(model: str, decl) -> dict:
    """The log's units: the protocol's states' and outputs', where it declares one (``"x"``,
    ``"u"``, ``"d"``: that quantity's in the model, :func:`dacdr.models.units`), and on a model of
    your own the plant's quantities' (Hill's are the log's own)."""
    mu = units(model)
    out = {} if model == "hill" else {"x": mu["x"], "u": mu["u"], "d": mu["d"], "xi": f"{mu['x']} (exact)",
                                      "xi_measured": f"{mu['x']} (as the controllers measured it)"}
    for k, v in [*decl.states.items(), *decl.outputs.items()]:
        if v.unit:
            out[k] = mu[v.unit] if v.unit in ("x", "u", "d") else v.unit
    return out


def _open_log(tmp: Path, exp: Experiment, resolved: Experiment, setup: Setup, config_toml: str, live) -> RunWriter:
    """The run's log opened with what it carries before the first sample: the configuration, the
    design, the layout, the metadata, the attachments (the experiment file, a protocol of your
    own's source, the plant's files), the graphs and the events the experiment schedules."""
    e = resolved.experiment
    pr = setup.protocol
    decl = pr.protocol
    layout = {"agents": list(setup.graph.agents), "leaders": list(setup.graph.leaders),
              "followers": list(setup.graph.followers), "edges": [list(ed) for ed in setup.graph.edges],
              "states": pr.state_names, "outputs": pr.output_names, "positions": list(resolved.dynamics.positions),
              "units": _units(resolved.dynamics.model, decl)}
    attachments = {"experiment.toml": ("application/toml", _source_bytes(exp, config_toml)),
                   "config.resolved.toml": ("application/toml", config_toml.encode())}
    where = (resolved.protocol.cls or "").rpartition(":")[0]
    if where.endswith(".py"):                                  # a protocol of your own: its source
        attachments[f"protocol/{Path(where).name}"] = ("text/x-python", Path(where).read_bytes())
    attachments.update(plant_kind(e.plant).files())
    graphs = [(m.start, [list(ed) for ed in m.graph.edges]) for m in setup.schedule.modes]
    return RunWriter(tmp / "run.mcap", config_toml=config_toml, design=design_record(setup.design, setup.graph), layout=layout,
                     metadata=run_metadata(e.plant, exp.source), attachments=attachments, graphs=graphs,
                     events=scheduled_events(setup), context=live.context if live is not None else None)


def _simulate_logged(writer: RunWriter | None, setup: Setup, *, quiet: bool, timeout, live, progress=None) -> tuple:
    """Simulate, every log sample streamed into ``writer`` (None: no log) and paced by a live view,
    ``progress`` (and the bar) told the sim time; returns (t, the metrics of the samples the log
    holds whole, info, wall s).  Nothing of the samples is kept in memory but their running
    metrics (:class:`dacdr.metrics.RunningSummary`): a run's memory does not grow with its length."""
    e = setup.experiment.experiment
    bar = _Progress(e.duration, e.name) if not quiet else None
    told = progress if bar is None else bar if progress is None else _both(bar, progress)
    metrics = RunningSummary(tolerance=e.tolerance, containment=setup.containment, agents=setup.graph.agents,
                             leaders=setup.graph.leaders, W=setup.graph.containment_weights if setup.containment else None,
                             states=setup.protocol.state_names)

    def record(t, sample):
        """A sample into the log and the running metrics, as one: Ctrl-C is held until both are done
        (:func:`_whole_samples`), so the summary counts every sample the log holds whole."""
        if writer is None:
            metrics.add(t, sample)
            return
        try:
            writer.write_sample(t, sample)
        finally:                         # a write that failed halfway: the sample is counted if it is logged
            if writer.samples > metrics.n:
                metrics.add(t, sample)

    t0 = time.perf_counter()
    with _whole_samples(record) as sink:
        if live is not None:             # the pace is kept outside the write: Ctrl-C acts at once there
            def sink(t, sample, _write=sink, _pace=live.pace):
                _write(t, sample)
                _pace(t)
        outputs, info = simulate(setup, progress=_deadline(told, t0, timeout), sink=sink, keep=False)
    wall = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    t = outputs["t"][:metrics.n]         # Ctrl-C inside the log's write of a sample: that sample is not whole
    return t, (metrics.result() if metrics.n else None), info, wall


def run_summary(resolved: Experiment, setup: Setup, t, metrics: dict | None, info: dict, wall: float) -> dict:
    """What ``summary.json`` says of a run: its metrics (:func:`dacdr.metrics.summarize`'s, made as
    the samples came: :class:`~dacdr.metrics.RunningSummary`; None: no sample), what ran, the
    plant's and the run's information, the orbit and the real conditions."""
    e = resolved.experiment
    if metrics is not None:
        summary = dict(metrics)
    else:
        summary = {"converged": False, "convergence_time": None, "final_error": None, "peak_control": None,
                   "final_alpha": None, "final_b": None}
    summary.update({"name": e.name, "plant": e.plant, "protocol": resolved.protocol.name,
                    "protocol_class": resolved.protocol.cls,
                    "observer": resolved.protocol.observer, "protocol_params": resolved.protocol.params,
                    "duration": e.duration, "seed": e.seed, "overrides": dict(resolved.overrides),
                    "n_followers": setup.graph.n_followers, "n_leaders": setup.graph.n_leaders,
                    "samples": int(len(t)), "simulated_until": float(t[-1]) if len(t) else 0.0,
                    "wall_time_s": wall, **info, "interrupted": bool(info.get("interrupted"))})
    if resolved.orbit is not None:
        summary["orbit"] = {**resolved.orbit.describe(),
                            "applied": "orbit" in plant_kind(e.plant).applies or not resolved.orbit.exact}
    faults = conditions_summary(setup)
    if faults:
        summary["faults"] = faults
    if setup.not_applied:
        summary["conditions_not_applied"] = list(setup.not_applied)
    if "thruster_draws" in summary:
        summary.setdefault("faults", {}).setdefault("thrusters", {}).update(summary.pop("thruster_draws"))
    return summary


def _products(tmp: Path, logged: bool, *, figures: bool, video: bool, video_options) -> str | None:
    """The figures and the video, made from the log read back (where it holds a sample); returns
    why the video failed (the run is kept without it), or None."""
    run = load_run(tmp) if (figures or video) and logged else None
    if run is None:
        return None
    if figures:
        from dacdr.figures import plot_run
        plot_run(run, tmp / "figures")
    if video:
        from dacdr.render import render_run
        try:
            render_run(run, tmp / "video.mp4", **(video_options or {}))
        except RunError as exc:
            return str(exc)
    return None
