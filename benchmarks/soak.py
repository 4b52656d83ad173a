"""The soak: one full orbit of case 2 on mujoco with every real condition on, logged, watched.

    python benchmarks/soak.py                      # benchmarks/soak.toml: 6283 s of sim time (~10 min)
    python benchmarks/soak.py --duration 600       # a shorter look
    python benchmarks/soak.py --json soak.json     # the numbers as JSON too

The run is ``dacdr.run_experiment`` of ``benchmarks/soak.toml`` (the paper's case 2 at a 1 kHz
physics rate, 100 Hz control, with sensing noise, network delay, Gilbert-Elliott loss, a
switching schedule, PWM thrusters and a thruster stuck on from 60 s), in this process.  A
thread reads this process's resident memory (``VmRSS`` of ``/proc/self/status``) and the size
of the log being written every half second, with the sim time the run has reached.  Then the
finished run is read back three ways.  What is checked, each a line ``[ok]`` or ``[FAIL]``:

* memory: resident memory at each tenth of the orbit; from the first tenth on (the first
  minutes: compiling, the first chunks) it grows by at most 5 %;
* log size: the bytes the log gained in each tenth, each within 5 % of their mean (linear in
  sim time);
* ``load_run`` reads the log whole: every sample of the run, every series finite where logged;
* Foxglove's own reader (the ``mcap`` package) reads every message, each ``foxglove.*`` one
  decoded by Foxglove's published protobuf classes byte for byte (``tests/foxglove_official.py``)
  and each JSON one parsed, as many as the log's statistics say;
* the summary recomputed from the log (:func:`dacdr.metrics.summarize` of what ``load_run``
  gives) equals ``summary.json``'s metrics exactly.

Exit code 0 when every check holds, 1 otherwise.  The run directory is kept with ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))             # foxglove_official: the published schemas' reader


def rss_bytes() -> int:
    """This process's resident memory (bytes)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


class Trace:
    """(wall s, sim time s, resident bytes, log bytes) every ``every`` s, from a thread."""

    def __init__(self, log_path: Path, every: float = 0.5):
        self.log_path, self.every = log_path, every
        self.sim_t = 0.0
        self.rows: list[tuple[float, float, int, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._t0 = time.perf_counter()

    def progress(self, t: float) -> None:          # run_experiment's progress: the sim time reached
        self.sim_t = t

    def _sample(self) -> None:
        try:
            size = self.log_path.stat().st_size
        except OSError:
            size = 0
        self.rows.append((time.perf_counter() - self._t0, self.sim_t, rss_bytes(), size))

    def _run(self) -> None:
        while not self._stop.wait(self.every):
            self._sample()

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self._sample()


def at_tenths(rows, duration: float):
    """The first trace row at or past each tenth of the run (k = 1 .. 10)."""
    out = []
    for k in range(1, 11):
        goal = duration * k / 10 - 1e-9
        out.append(next((r for r in rows if r[1] >= goal), rows[-1]))
    return out


def read_with_foxglove(path: Path) -> tuple[int, int, dict]:
    """(messages read, messages the statistics count, per topic) with Foxglove's reader: each
    foxglove.* message decoded by the official classes, each JSON one parsed."""
    from mcap.reader import make_reader

    from foxglove_official import check_schema, decode
    per_topic: dict = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        for sc in summary.schemas.values():
            if sc.name.startswith("foxglove."):
                check_schema(sc)
        expected = summary.statistics.message_count
        for schema, ch, m in reader.iter_messages():
            if schema.name.startswith("foxglove."):
                decode(schema.name, m.data)                 # asserts the official encoding
            else:
                json.loads(m.data)
            per_topic[ch.topic] = per_topic.get(ch.topic, 0) + 1
    return sum(per_topic.values()), expected, per_topic


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--file", default=str(ROOT / "benchmarks" / "soak.toml"))
    ap.add_argument("--duration", type=float, help="sim time s (default: the file's, one orbit)")
    ap.add_argument("--out", help="keep the run here (default: a temporary directory, removed)")
    ap.add_argument("--json", help="also write the numbers to this JSON file")
    args = ap.parse_args(argv)

    from dacdr import load_run
    from dacdr.config import load_experiment
    from dacdr.metrics import summarize
    from dacdr.runner import run_experiment

    exp = load_experiment(args.file)
    duration = args.duration or exp.experiment.duration
    scratch = None
    if args.out:
        out = Path(args.out)
    else:
        scratch = Path(tempfile.mkdtemp(prefix="dacdr-soak-"))
        out = scratch / "run"
    partial_log = out.parent / f".{out.name}.partial" / "run.mcap"
    print(f"soak: {args.file}, {duration:g} s of sim time on {exp.experiment.plant} "
          f"(orbit 2 pi / eta0 = {2 * math.pi / exp.dynamics.eta0:.2f} s), physics {exp.experiment.physics_rate:g} Hz, "
          f"control {exp.experiment.control_rate:g} Hz, log {exp.experiment.log_rate:g} Hz", flush=True)
    checks: list[tuple[bool, str]] = []
    t0 = time.perf_counter()
    with Trace(partial_log) as trace:
        run_experiment(exp, out, duration=duration, figures=False, progress=trace.progress)
    wall = time.perf_counter() - t0
    summary = json.loads((out / "summary.json").read_text())
    log_bytes = (out / "run.mcap").stat().st_size
    print(f"run: {wall:.1f} s of wall time ({summary['wall_time_s']:.1f} s simulating), {summary['samples']} samples, "
          f"log {log_bytes / 1e6:.1f} MB; final error {summary['final_error']:.4g}, diverged {summary.get('diverged')}")

    tenths = at_tenths(trace.rows, duration)
    print("\n| tenth | sim time s | wall s | resident MB | log MB | log gained MB |")
    print("|---|---|---|---|---|---|")
    prev = 0
    gained = []
    for k, (w, st, rss, size) in enumerate(tenths, start=1):
        if k == 10:
            size = log_bytes                                      # the finished file (summary, footer)
        gained.append(size - prev)
        print(f"| {k}/10 | {st:.1f} | {w:.1f} | {rss / 1e6:.1f} | {size / 1e6:.2f} | {(size - prev) / 1e6:.2f} |")
        prev = size
    base = tenths[0][2]
    peak_after = max(r[2] for r in trace.rows if r[1] >= tenths[0][1])
    growth = peak_after / base - 1
    checks.append((bool(growth <= 0.05), f"memory: {base / 1e6:.1f} MB at the first tenth, at most {peak_after / 1e6:.1f} MB "
                                   f"after it: growth {100 * growth:+.2f} % (at most 5 %)"))
    inner = np.array(gained[1:9], float)                           # the first holds the attachments, the last the footer
    spread = float(np.max(np.abs(inner / inner.mean() - 1)))
    checks.append((bool(spread <= 0.05), f"log size: {inner.mean() / 1e6:.2f} MB a tenth (tenths 2 to 9), each within "
                                   f"{100 * spread:.2f} % of it (at most 5 %); {log_bytes / duration / 1e3:.1f} kB per sim s"))

    r0 = time.perf_counter()
    run = load_run(out)
    expected_samples = int(np.floor(duration * exp.experiment.log_rate + 1e-9)) + 1
    finite = bool(all(np.all(np.isfinite(getattr(run, k))) for k in ("x", "u", "xi", "theta", "dhat", "alpha", "b")))
    last = (expected_samples - 1) / exp.experiment.log_rate                # the last sample on the log's grid
    checks.append((len(run.t) == summary["samples"] == expected_samples and finite and abs(run.t[-1] - last) < 1e-6,
                   f"load_run: {len(run.t)} samples (the summary {summary['samples']}, the grid {expected_samples}), "
                   f"to t = {run.t[-1]:.3f} s, every series finite: {finite} ({time.perf_counter() - r0:.1f} s)"))

    r0 = time.perf_counter()
    read, counted, per_topic = read_with_foxglove(out / "run.mcap")
    checks.append((bool(read == counted and read > 0), f"Foxglove's reader: {read} messages decoded of the {counted} the "
                                                 f"statistics count, on {len(per_topic)} topics "
                                                 f"({time.perf_counter() - r0:.1f} s)"))

    outputs = {"x": run.x, "u": run.u, "xi": run.xi, "alpha": run.alpha, "b": run.b,
               **{k: v for k, v in run.states.items()}}
    again = summarize(run.t, outputs, tolerance=exp.experiment.tolerance, containment=False, agents=run.agents,
                      leaders=run.leaders, states=list(run.states))
    differ = [k for k, v in again.items() if summary.get(k) != v]
    checks.append((not differ, f"summary recomputed from the log: {len(again)} metrics equal to summary.json's"
                               + (f"; differ: {differ}" if differ else "")))

    print()
    for ok, line in checks:
        print(f"[{'ok' if ok else 'FAIL'}] {line}")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "duration": duration, "wall_s": wall, "samples": summary["samples"], "log_bytes": log_bytes,
            "tenths": [{"sim_t": st, "wall_s": w, "rss_bytes": rss, "log_bytes": size} for w, st, rss, size in tenths],
            "trace": trace.rows, "checks": [{"ok": bool(ok), "line": line} for ok, line in checks],
            "final_error": summary["final_error"]}, indent=1) + "\n")
    if scratch is not None:
        shutil.rmtree(scratch, ignore_errors=True)
    return 0 if all(ok for ok, _ in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
