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
import sys
import time
from pathlib import Path

import numpy as np

from dacdr.config import Experiment
from dacdr.errors import ConfigError, RunError
from dacdr.metrics import summarize
from dacdr.runlog import RunWriter, load_run
from dacdr.setup import Setup, build_setup

__all__ = ["run_experiment", "log_times", "simulate"]


def log_times(duration: float, log_rate: float) -> np.ndarray:
    """Sample times 0, 1/log_rate, ..., up to and including ``duration`` when it falls on the grid."""
    n = int(np.floor(duration * log_rate + 1e-9))
    t = np.arange(n + 1) / log_rate
    if duration - t[-1] > 1e-12:
        t = np.append(t, duration)
    return t


class _Progress:
    """A one-line progress bar on stderr, only on a terminal."""

    def __init__(self, total: float, label: str):
        self.total, self.label = total, label
        self.enabled = sys.stderr.isatty()
        self._last = 0.0
        self._t0 = time.perf_counter()

    def __call__(self, t: float) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < 0.2:
            return
        self._last = now
        frac = min(max(t / self.total, 0.0), 1.0)
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {100 * frac:5.1f}%  t = {t:7.2f} s  {now - self._t0:6.1f} s wall")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def check_plant(setup: Setup):
    """Plant-specific checks, made before anything is written; returns the sampled timing or None."""
    e = setup.experiment.experiment
    if e.plant == "linear":
        return None
    from dacdr.sampled import check_rates
    timing = check_rates(physics_rate=e.physics_rate, control_rate=e.control_rate, log_rate=e.log_rate,
                         duration=e.duration)
    if e.plant == "mujoco":
        from dacdr.testbed.plant import check_model
        check_model(setup.experiment)
    return timing


def simulate(setup: Setup, *, progress=None):
    """Run the setup's plant; returns (outputs dict with t, info dict)."""
    e = setup.experiment.experiment
    timing = check_plant(setup)
    if e.plant == "linear":
        from dacdr.plants.linear import run_linear
        return run_linear(setup, log_times(e.duration, e.log_rate), progress=progress)
    from dacdr.sampled import LinearSampledPlant, run_sampled
    if e.plant == "linear-sampled":
        plant = LinearSampledPlant(setup, timing.control_dt)
        out = run_sampled(setup, plant, timing, progress=progress)
        info = {"control_rate": e.control_rate}
    elif e.plant == "mujoco":
        from dacdr.testbed.plant import MujocoPlant
        with MujocoPlant(setup, timing) as plant:
            out = run_sampled(setup, plant, timing, progress=progress)
            info = plant.info()
    else:  # pragma: no cover - the parser only lets known plants through
        raise ConfigError(f"unknown experiment.plant {e.plant!r}")
    info["controller_split_periods"] = int(out.pop("_controller_splits"))
    return out, info


def default_run_dir(name: str) -> Path:
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
    return Path("runs") / f"{name}-{stamp}"


def run_experiment(exp: Experiment, out: Path | None = None, *, seed=None, duration=None, plant=None,
                   figures: bool = True, quiet: bool = True) -> Path:
    """Run an experiment and write its run directory; returns its path.

    Parameters
    ----------
    exp : Experiment
        As loaded; uniform draws are resolved here from the seed.
    out : path, optional
        Run directory; ``runs/<name>-<UTC time>/`` by default.  Must not exist or be empty.
    seed, duration, plant : optional
        Overrides of ``[experiment]``.
    """
    resolved = exp.resolve(seed=seed, duration=duration, plant=plant)
    setup = build_setup(resolved)          # every check before anything is written
    check_plant(setup)
    e = resolved.experiment
    out = Path(out) if out is not None else default_run_dir(e.name)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise RunError(f"--out {out} already exists and is not empty; choose another directory")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        config_toml = resolved.to_toml(header=f"resolved from {exp.source}: every draw made explicit (seed {e.seed})")
        (tmp / "config.resolved.toml").write_text(config_toml)
        bar = _Progress(e.duration, e.name) if not quiet else None
        t0 = time.perf_counter()
        outputs, info = simulate(setup, progress=bar)
        wall = time.perf_counter() - t0
        if bar is not None:
            bar.close()
        t = outputs.pop("t")
        outputs["error_norm"] = np.linalg.norm(outputs["xi"], axis=2)
        des = setup.design.to_dict()
        layout = {"agents": list(setup.graph.agents), "leaders": list(setup.graph.leaders),
                  "followers": list(setup.graph.followers)}
        writer = RunWriter(tmp / "run.mcap", config_toml=config_toml, design=des, layout=layout,
                           extra_metadata={"plant": e.plant, "source": exp.source})
        writer.write(t, outputs)
        writer.close()
        W = setup.graph.containment_weights if setup.containment else None
        summary = summarize(t, outputs, tolerance=e.tolerance, containment=setup.containment,
                            agents=setup.graph.agents, leaders=setup.graph.leaders, W=W)
        summary.update({"name": e.name, "plant": e.plant, "protocol": resolved.protocol.kind,
                        "observer": resolved.protocol.observer, "duration": e.duration, "seed": e.seed,
                        "n_followers": setup.graph.n_followers, "n_leaders": setup.graph.n_leaders,
                        "wall_time_s": wall, "interrupted": False, **info})
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        if figures:
            from dacdr.figures import plot_run
            plot_run(load_run(tmp), tmp / "figures")
        if out.exists():
            out.rmdir()
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
