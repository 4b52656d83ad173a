"""The log in Foxglove's terms, crash safety, video, report."""

import html
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from dacdr.cli import main
from dacdr.runlog import TornLogWarning, load_run

FIELDS = ("x", "u", "xi", "theta", "d", "dhat", "alpha", "b")


def _read_with_mcap(path):
    """(metadata, series, times, torn) of an MCAP file as the mcap package's own reader gives
    them (``StreamReader(validate_crcs=True)``, its records one by one): the reader
    :func:`dacdr.runlog.load_run` is held against."""
    import orjson
    from mcap.records import Channel, Footer, Message, Metadata
    from mcap.stream_reader import StreamReader
    from dacdr.runlog import _series_name
    meta, series, times, channels = {}, {}, {}, {}
    torn = True
    with open(path, "rb") as fh:
        try:
            for rec in StreamReader(fh, validate_crcs=True).records:
                if isinstance(rec, Metadata):
                    meta[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message) and _series_name(channels.get(rec.channel_id)) is not None:
                    name, obj = _series_name(channels[rec.channel_id]), orjson.loads(rec.data)
                    series.setdefault(name, []).append(obj[name])
                    times.setdefault(name, []).append(obj["t"])
                elif isinstance(rec, Footer):
                    torn = False
        except Exception:
            torn = True
    return meta, series, times, torn


def test_the_logs_reader_reads_what_the_mcap_package_reads(tmp_path, mujoco_run):
    """dacdr's reader of a run's log against the mcap package's own, on a run's whole log (case 2
    on mujoco, 2 s), cut at 24 places (a killed run's log, within a chunk, a record or the magic)
    and with a byte changed at 24 (a damaged chunk fails its CRC): the same metadata, series,
    times and torn flag each time."""
    from dacdr.runlog import _read_records
    data = (mujoco_run / "run.mcap").read_bytes()
    rng = np.random.default_rng(7)
    variants = [data] + [data[:int(c)] for c in [0, 7, 8, 9, len(data) - 8, len(data) - 1,
                                                 *rng.integers(9, len(data), 18)]]
    for k in rng.integers(8, len(data), 24):
        damaged = bytearray(data)
        damaged[k] ^= 0x5A
        variants.append(bytes(damaged))
    torn = []
    for d in variants:
        f = tmp_path / "v.mcap"
        f.write_bytes(d)
        with open(f, "rb") as fh:
            ours = _read_records(fh)
        assert ours == _read_with_mcap(f)
        torn.append(ours[3])
    assert torn[0] is False and all(torn[1:25]) and sum(torn[25:]) >= 12, torn      # most damage is in chunks


def test_sigkill_leaves_a_readable_prefix(tmp_path, paper_dir):
    """Kill a running `dacdr run` with SIGKILL; the torn log equals an uninterrupted run on its prefix."""
    pytest.importorskip("mujoco")
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "dacdr.cli", "run", str(paper_dir / "case2.toml"), "--out",
                             str(out), "--plant", "linear-sampled", "--duration", "400"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)   # long enough to be alive at the kill
    partial = tmp_path / ".killed.partial" / "run.mcap"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:                          # wait for a few flushes
        if partial.exists() and partial.stat().st_size > 400_000:
            break
        time.sleep(0.2)
    import shutil
    snapshot = tmp_path / "snapshot.mcap"
    shutil.copyfile(partial, snapshot)                          # what was durable 2.5 s before the kill
    time.sleep(2.5)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TornLogWarning)
        before = load_run(snapshot)
    assert not out.exists()                                     # no run directory that looks complete
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        torn = load_run(partial)
    assert torn.torn and any(issubclass(x.category, TornLogWarning) for x in w)
    assert "recovered" in str(w[0].message)
    assert len(torn.t) > 100                                    # more than a second of samples
    # the writer flushes at least every 1 s of wall time: what the run made in the 2.5 s before
    # the kill, up to its last flush, is there too
    assert len(torn.t) > len(before.t)
    np.testing.assert_array_equal(torn.t[:len(before.t)], before.t)
    # every sample up to the last flush interval before the kill: flushes are <= 1 s wall apart
    full = tmp_path / "full"
    assert main(["run", "--no-figures", str(out.parent / ".killed.partial" / "config.resolved.toml"),
                 "--out", str(full), "--duration", f"{torn.t[-1] + 0.5:.2f}"]) == 0
    ref = load_run(full)
    T = len(torn.t)
    np.testing.assert_array_equal(torn.t, ref.t[:T])
    for f in FIELDS:
        assert np.array_equal(getattr(torn, f), getattr(ref, f)[:T], equal_nan=True), f
    # the torn file's Foxglove channels, read with Foxglove's own schemas: one /tf per recovered
    # sample (a chunk holds whole samples), each placing the agents where the log's x does
    from mcap.stream_reader import StreamReader
    from mcap.records import Channel, Message, Schema
    from foxglove_official import decode
    schemas, topics, tfs = {}, {}, []
    with open(partial, "rb") as fh:
        try:
            for rec in StreamReader(fh).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    topics[rec.id] = (rec.topic, rec.schema_id)
                elif isinstance(rec, Message) and topics[rec.channel_id][0] == "/tf":
                    tfs.append((rec.log_time, decode(schemas[topics[rec.channel_id][1]], rec.data)))
        except Exception:
            pass                                                # the torn end
    assert len(tfs) >= T
    for k in (0, T // 2, T - 1):
        ns, tf = tfs[k]
        assert ns == round(torn.t[k] * 1e9)
        got = np.array([[f.translation.x, f.translation.y, f.translation.z] for f in tf.transforms[:-1]])
        np.testing.assert_array_equal(got, torn.x[k, :, :3])
    # at the command line the recovery is said in one line
    proc = subprocess.run([sys.executable, "-m", "dacdr.cli", "plot", str(partial.parent), "--out",
                           str(tmp_path / "figs")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dacdr: warning: ") and "recovered" in lines[0], proc.stderr


def test_ctrl_c_finishes_log_and_marks_summary(tmp_path, paper_dir):
    pytest.importorskip("mujoco")
    out = tmp_path / "interrupted"
    # a child of a background job inherits SIGINT ignored; give it the default so Python maps it
    # to KeyboardInterrupt, as in a terminal
    proc = subprocess.Popen([sys.executable, "-m", "dacdr.cli", "run", str(paper_dir / "case2.toml"), "--out",
                             str(out), "--plant", "linear-sampled", "--duration", "400"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    partial = tmp_path / ".interrupted.partial" / "run.mcap"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (partial.exists() and partial.stat().st_size > 200_000):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=120)
    assert proc.returncode == 130
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and 0 < summary["simulated_until"] < 400.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")                          # a finished log: no torn warning
        run = load_run(out)
    assert not run.torn and len(run.t) == summary["samples"]
    # finished by the writer: its summary counts every sample's /tf, and /log says why it ended
    from mcap.reader import make_reader
    from foxglove_official import log_entries
    with open(out / "run.mcap", "rb") as fh:
        summ = make_reader(fh).get_summary()
    tf_id = next(c.id for c in summ.channels.values() if c.topic == "/tf")
    assert summ.statistics.channel_message_counts[tf_id] == len(run.t)
    assert any(m == f"interrupted at t = {run.t[-1]:.3f} s" for _, _, m in log_entries(out / "run.mcap"))


def test_video_renders_with_egl(tmp_path, mujoco_run):
    pytest.importorskip("mujoco")
    import imageio_ffmpeg
    out = tmp_path / "v.mp4"
    assert main(["render", str(mujoco_run), "--out", str(out), "--width", "320", "--height", "240", "--fps", "20",
                 "--speed", "1"]) == 0
    gen = imageio_ffmpeg.read_frames(str(out))
    meta = next(gen)
    assert tuple(meta["size"]) == (320, 240)
    assert meta["codec"].startswith("h264")
    frames = [np.frombuffer(f, np.uint8).reshape(240, 320, 3) for f in gen]
    assert len(frames) == 41                                    # 2 s at 1 sim s per video s, 20 fps
    assert all(f.std() > 5 for f in frames)                      # not blank
    diffs = [np.abs(frames[k + 10].astype(int) - frames[k].astype(int)).mean() for k in range(0, 30, 10)]
    assert min(diffs) > 0.5                                     # the picture changes over time


def test_report_html(tmp_path, mujoco_run):
    out = tmp_path / "report.html"
    assert main(["report", str(mujoco_run), "--out", str(out)]) == 0
    page = out.read_text()
    assert "<h2>Metrics</h2>" in page and "paper-case2" in page and "data:image/png;base64," in page
    assert "lambda0 = 1.79" in page
    assert "rho_min" not in page                 # Theorem 1's bound: not beside the adaptive protocol's design
    # the protocol's own scalar state b (alpha has its row): its final value per follower, as summary.json has it
    import re
    b = json.loads((mujoco_run / "summary.json").read_text())["final_states"]["b"]
    row = re.search(r"<tr[^>]*><td>final b_i \(a state of the protocol\)</td><td>([^<]*)</td></tr>", page)
    assert row is not None and row.group(1) == ", ".join(f"{v:.4g}" for v in b), page[page.index("<h2>Metrics"):][:3000]
    assert "<td>final alpha_i (a state of the protocol)</td>" not in page          # alpha: its own row


def test_report_says_which_error_each_run_measures(tmp_path, mujoco_run, paper_run):
    """Case 2 (one leader: the tracking error, ||xi|| stacked) beside the containment (several
    leaders: the distance to the leaders' hull) in one report: a row says which error each run's
    final error is, highlighted as the two differ, as each run's summary.json says it."""
    import re
    cont = paper_run("containment", "mujoco").path
    out = tmp_path / "report.html"
    assert main(["report", str(mujoco_run), str(cont), "--out", str(out)]) == 0
    page = out.read_text()
    kinds = [json.loads((Path(d) / "summary.json").read_text())["error_kind"] for d in (mujoco_run, cont)]
    assert kinds[0].startswith("tracking") and kinds[1].startswith("containment")
    row = re.search(r"<tr class='diff'><td>the error measured</td><td>([^<]*)</td><td>([^<]*)</td></tr>", page)
    assert row is not None and [html.unescape(g) for g in row.groups()] == kinds, page[page.index("<h2>Metrics"):][:2000]


def test_report_says_theorem_1s_bound_beside_the_static_coupling(tmp_path, paper_dir):
    """Case 1's protocol has the static coupling rho: its report says the bound rho_min beside
    the design, as ``dacdr design`` does (31.25, the paper's)."""
    run = tmp_path / "case1"
    assert main(["run", str(paper_dir / "case1.toml"), "--plant", "linear", "--duration", "1", "--no-figures",
                 "--out", str(run)]) == 0
    assert main(["report", str(run), "--out", str(tmp_path / "report.html")]) == 0
    assert "rho_min = 4 c g_max / lambda0 = 31.25" in (tmp_path / "report.html").read_text()


def test_report_reuses_the_runs_figures_and_writes_nothing_into_runs(tmp_path, mujoco_run):
    """The report embeds the PNGs `dacdr run` left in figures/, byte for byte; a run without
    them gets plots drawn elsewhere, and its folder is left as it was."""
    import base64
    import shutil
    figs = sorted((mujoco_run / "figures").glob("*.png"))
    assert [f.name for f in figs] == ["alpha_b.png", "error_norms.png"]
    stamps = [f.stat().st_mtime_ns for f in figs]
    out = tmp_path / "a.html"
    assert main(["report", str(mujoco_run), "--out", str(out)]) == 0
    assert [f.stat().st_mtime_ns for f in figs] == stamps         # read, not drawn again
    page = out.read_text()
    for f in figs:
        assert base64.b64encode(f.read_bytes()).decode() in page
    bare = tmp_path / "bare"
    shutil.copytree(mujoco_run, bare)
    shutil.rmtree(bare / "figures")
    before = sorted(str(p.relative_to(bare)) for p in bare.rglob("*"))
    assert main(["report", str(bare), "--out", str(tmp_path / "b.html")]) == 0
    assert sorted(str(p.relative_to(bare)) for p in bare.rglob("*")) == before
    assert (tmp_path / "b.html").read_text().count("data:image/png;base64,") == 2


def test_ctrl_c_inside_a_log_write_lands_after_it():
    """Ctrl-C that arrives while a sample (and the chunk it may flush) is being written is held
    until the write is done, so the log never loses what it counted; outside a write it acts at once."""
    done = []

    def write(t, sample):
        os.kill(os.getpid(), signal.SIGINT)                  # arrives in the middle of the write
        time.sleep(0.01)
        done.append(t)

    # a process started in the background by a non-interactive shell inherits SIGINT ignored, where
    # _whole_samples (rightly) changes nothing: give the test the interactive default
    outer = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        _interrupt_inside_a_write(write, done)
    finally:
        signal.signal(signal.SIGINT, outer)
    assert signal.getsignal(signal.SIGINT) is outer


def _interrupt_inside_a_write(write, done):
    from dacdr.runner import _whole_samples
    before = signal.getsignal(signal.SIGINT)
    with _whole_samples(write) as sink:
        with pytest.raises(KeyboardInterrupt):
            sink(0.0, {})
        assert done == [0.0]
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
    assert signal.getsignal(signal.SIGINT) is before


@pytest.mark.parametrize("log", [True, False])
def test_ctrl_c_between_a_samples_write_and_its_count_keeps_summary_and_log_equal(tmp_path, paper_dir,
                                                                                   monkeypatch, log):
    """Ctrl-C that lands after a sample is written but before the running metrics have counted it
    (a race a CI run hit: a log of 206 samples, a summary of 205) is held until both are done: the
    summary counts the samples the log holds, and its metrics are those of exactly those samples."""
    from dacdr.config import load_experiment
    from dacdr.metrics import RunningSummary
    from dacdr.runner import run_experiment
    add, calls = RunningSummary.add, []

    def add_then_interrupted(self, t, sample):
        calls.append(t)
        if len(calls) == 40:                            # the 40th sample: written, not yet counted
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
        add(self, t, sample)

    monkeypatch.setattr(RunningSummary, "add", add_then_interrupted)
    outer = signal.signal(signal.SIGINT, signal.default_int_handler)   # as in a terminal (see above)
    try:
        out = run_experiment(load_experiment(paper_dir / "case2.toml"), tmp_path / "run", plant="linear-sampled",
                             duration=2.0, quiet=True, figures=False, log=log)
    finally:
        signal.signal(signal.SIGINT, outer)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["samples"] == 40 == len(calls)
    assert summary["simulated_until"] == pytest.approx(0.39)
    if log:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            run = load_run(out)
        assert len(run.t) == 40 and run.t[-1] == pytest.approx(0.39)
        from dacdr.metrics import summarize
        tolerance = load_experiment(paper_dir / "case2.toml").experiment.tolerance
        again = summarize(run.t, {"x": run.x, "u": run.u, "xi": run.xi, "alpha": run.alpha, "b": run.b},
                          tolerance=tolerance, containment=False, agents=run.agents, leaders=run.leaders)
        for key in ("final_error", "peak_control", "convergence_time"):
            assert summary[key] == again[key], key


def test_video_at_1080p_keeps_its_size(tmp_path, mujoco_run):
    """A frame size beyond the scene's 1280x720 offscreen buffer, and one that is no multiple of 16
    (1080), is rendered at the size asked: the decoded video is 1920x1080, not padded to 1088."""
    pytest.importorskip("mujoco")
    import imageio_ffmpeg
    out = tmp_path / "hd.mp4"
    assert main(["render", str(mujoco_run), "--out", str(out), "--width", "1920", "--height", "1080",
                 "--fps", "1", "--speed", "1"]) == 0
    gen = imageio_ffmpeg.read_frames(str(out))
    assert tuple(next(gen)["size"]) == (1920, 1080)
    frames = [np.frombuffer(f, np.uint8).reshape(1080, 1920, 3) for f in gen]
    assert len(frames) == 3 and all(f.std() > 5 for f in frames)      # 2 s at 1 fps: t = 0, 1, 2


_BAD_VIDEO = [
    (["--fps", "0"], r"argument --fps: should be a finite number > 0: got 0"),
    (["--width", "15"], r"argument --width: should be an even positive integer .*got 15"),
    (["--height", "-4"], r"argument --height: should be an even positive integer .*got -4"),
]


@pytest.mark.parametrize("command, args, match", [("render", a, m) for a, m in _BAD_VIDEO] + [
    ("render", ["--speed", "nan"], r"argument --speed: should be a finite number > 0: got nan")] + [
    ("run", a, m) for a, m in _BAD_VIDEO])
def test_bad_video_arguments_exit_2_before_anything_is_written(tmp_path, capsys, mujoco_run, paper_dir, command,
                                                               args, match):
    import re
    if command == "render":
        argv = ["render", str(mujoco_run), "--out", str(tmp_path / "v.mp4")] + args
    else:
        argv = ["run", str(paper_dir / "case2.toml"), "--out", str(tmp_path / "run"), "--video"] + args
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(match, err[0]), err
    assert list(tmp_path.iterdir()) == []


def test_a_failed_render_leaves_no_file_and_keeps_the_old_video(tmp_path, capsys, mujoco_run):
    """A render that fails (here a 100000x2 framebuffer, beyond any OpenGL's renderbuffer size)
    says so in one line, leaves no partial file and keeps the video already at the path byte
    for byte; a directory as the path is refused."""
    pytest.importorskip("mujoco")
    out = tmp_path / "v.mp4"
    assert main(["render", str(mujoco_run), "--out", str(out), "--width", "64", "--height", "48", "--fps", "2"]) == 0
    capsys.readouterr()
    before = out.read_bytes()
    assert main(["render", str(mujoco_run), "--out", str(out), "--width", "100000", "--height", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dacdr: error: cannot create a 100000x2 offscreen renderer"), err
    assert out.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["v.mp4"]
    assert main(["render", str(mujoco_run), "--out", str(tmp_path)]) == 2
    assert "is a directory; give a file name" in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["v.mp4"]


def test_a_run_whose_video_fails_is_kept(tmp_path, capsys, paper_dir):
    """dacdr run --video renders after the run: where that fails the finished run is kept (log,
    summary, figures), and the one line says where it is and how to render it again."""
    pytest.importorskip("mujoco")
    from dacdr.runlog import load_run
    out = tmp_path / "run"
    assert main(["run", str(paper_dir / "case2.toml"), "--out", str(out), "--plant", "linear", "--duration", "0.1",
                 "--video", "--width", "100000", "--height", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"the run is complete in {out}, but its video could not be rendered" in err[0], err
    assert f"dacdr render {out}" in err[0]
    assert sorted(p.name for p in out.iterdir()) == ["config.resolved.toml", "figures", "run.mcap", "summary.json"]
    assert [p.name for p in tmp_path.iterdir()] == ["run"]                  # no partial directory
    assert load_run(out).t[-1] == pytest.approx(0.1)


def test_output_paths_report_plot_run(tmp_path, capsys, mujoco_run, paper_dir):
    """report writes into a folder it makes and refuses a directory as its file; plot refuses a
    file as its directory; run says so in one line where its directory cannot be made."""
    deep = tmp_path / "a" / "b" / "report.html"
    assert main(["report", str(mujoco_run), "--out", str(deep)]) == 0
    assert "<h2>Metrics</h2>" in deep.read_text() and [p.name for p in deep.parent.iterdir()] == ["report.html"]
    capsys.readouterr()
    assert main(["report", str(mujoco_run), "--out", str(tmp_path)]) == 2
    assert "is a directory; give the report's file name" in capsys.readouterr().err
    assert main(["plot", str(mujoco_run), "--out", str(deep)]) == 2
    assert f"--out {deep} is a file" in capsys.readouterr().err
    assert main(["run", str(paper_dir / "case2.toml"), "--out", str(deep / "run"), "--plant", "linear",
                 "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"dacdr: error: cannot create the run directory {deep / 'run'}"), err
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a", "b", "report.html"]


def test_run_with_video_in_a_fresh_process(tmp_path, paper_dir):
    """`dacdr run --video` from a fresh interpreter (the user's path): MUJOCO_GL is chosen before
    mujoco is first imported, so the offscreen renderer opens and the video is there, decoded."""
    pytest.importorskip("mujoco")
    import imageio_ffmpeg
    out = tmp_path / "run"
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    proc = subprocess.run([sys.executable, "-m", "dacdr.cli", "run", str(paper_dir / "case2.toml"), "--out", str(out),
                           "--duration", "0.5", "--video", "--width", "160", "--height", "120", "--fps", "10"],
                          capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    gen = imageio_ffmpeg.read_frames(str(out / "video.mp4"))
    assert tuple(next(gen)["size"]) == (160, 120)
    frames = [np.frombuffer(f, np.uint8).reshape(120, 160, 3) for f in gen]
    assert len(frames) >= 2 and all(f.std() > 5 for f in frames)
