"""Issue 4: the log in Foxglove's terms, crash safety, video, report."""

import json
import os
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

from dacdr.cli import main
from dacdr.runlog import TornLogWarning, load_run

FIELDS = ("x", "u", "xi", "theta", "d", "dhat", "alpha", "b")


@pytest.fixture(scope="module")
def mujoco_run(tmp_path_factory, paper_dir):
    pytest.importorskip("mujoco")
    out = tmp_path_factory.mktemp("fox") / "run"
    assert main(["run", str(paper_dir / "case2.toml"), "--out", str(out), "--duration", "2"]) == 0
    return out


def test_mcap_opens_with_foxglove_schemas_topics_metadata_attachments(mujoco_run):
    from mcap.reader import make_reader
    with open(mujoco_run / "run.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        schemas = {s.name for s in summary.schemas.values()}
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert {"foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.Log"} <= schemas
        assert topics["/tf"] == "foxglove.FrameTransforms"
        assert topics["/scene"] == "foxglove.SceneUpdate"
        assert topics["/log"] == "foxglove.Log"
        for t in ("/agents/x", "/agents/u", "/agents/quat", "/agents/thrust", "/followers/xi",
                  "/followers/error_norm", "/followers/alpha", "/followers/b", "/followers/dhat"):
            assert t in topics
        assert all(c.message_encoding == "json" for c in summary.channels.values())
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert "toml" in meta["dacdr.config"] and "json" in meta["dacdr.design"]
        run_meta = meta["dacdr.run"]
        assert run_meta["plant"] == "mujoco" and run_meta["version.mujoco"] not in ("", "not installed")
        assert "git_revision" in run_meta and "version.numpy" in run_meta
        att = {a.name: a for a in reader.iter_attachments()}
        assert {"experiment.toml", "config.resolved.toml", "mjcf/scene.xml", "mjcf/spacecraft.xml"} <= set(att)
        assert b"<mujoco" in att["mjcf/spacecraft.xml"].data
        # log_time is sim time in ns; the transforms name every spacecraft
        msgs = list(reader.iter_messages(topics=["/tf"]))
        assert msgs[1][2].log_time == 10_000_000                  # second sample at t = 0.01 s
        tf = json.loads(msgs[0][2].data)
        assert [x["child_frame_id"] for x in tf["transforms"]] == [f"agent_{a}" for a in range(6)]
        scene = json.loads(next(reader.iter_messages(topics=["/scene"]))[2].data)
        graph = [e for e in scene["entities"] if e["id"] == "graph"][0]
        assert len(graph["lines"][0]["points"]) == 2 * 7           # one segment per edge
        logs = [json.loads(m[2].data)["message"] for m in reader.iter_messages(topics=["/log"])]
        assert logs                                               # at least the convergence verdict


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
    assert main(["run", str(out.parent / ".killed.partial" / "config.resolved.toml"), "--out", str(full),
                 "--duration", f"{torn.t[-1] + 0.5:.2f}"]) == 0
    ref = load_run(full)
    T = len(torn.t)
    np.testing.assert_array_equal(torn.t, ref.t[:T])
    for f in FIELDS:
        assert np.array_equal(getattr(torn, f), getattr(ref, f)[:T], equal_nan=True), f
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


def test_log_chunks_are_zstd_level_1_and_mcap_is_left_as_it_was(tmp_path):
    """Every chunk of a run log is zstd at level 1 (its data is exactly zstandard's level-1
    frame of its records) and, once written, mcap's writer compresses with zstandard again."""
    import mcap.writer
    import zstandard
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader
    from dacdr.runlog import RunWriter
    rng = np.random.default_rng(5)
    layout = {"agents": [0, 1, 2], "leaders": [0], "followers": [1, 2], "edges": [[1, 0], [2, 1]]}
    w = RunWriter(tmp_path / "run.mcap", config_toml="", design={}, layout=layout, flush_sim_s=0.5, flush_wall_s=1e9)
    for k in range(120):
        w.write_sample(k * 0.01, {"x": rng.normal(size=(3, 6)), "xi": rng.normal(size=(2, 6))})
    w.event(1.2, "info", "done")
    w.close()
    assert mcap.writer.zstandard is zstandard
    with open(tmp_path / "run.mcap", "rb") as fh:
        chunks = [r for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) == 3 and all(c.compression == "zstd" for c in chunks)
    for c in chunks:
        raw = zstandard.decompress(c.data, c.uncompressed_size)
        assert c.data == zstandard.compress(raw, 1) != zstandard.compress(raw, 3)


def test_batched_message_writes_match_mcaps_own_writer_byte_for_byte(tmp_path):
    """The writer appends a sample's messages to the open chunk in one go (dacdr.runlog._Messages);
    the file is the same, byte for byte, as the one mcap's Writer.add_message makes, and reads back
    (statistics, chunk and message indexes, NaN as NaN) with the mcap reader."""
    from mcap.reader import make_reader
    from dacdr.runlog import RunWriter
    rng = np.random.default_rng(3)
    layout = {"agents": [0, 1, 2, 3], "leaders": [0], "followers": [1, 2, 3], "edges": [[0, 1], [1, 2], [2, 3]]}
    samples = []
    for k in range(250):
        s = {"x": rng.normal(size=(4, 6)), "u": rng.normal(size=(4, 3)), "xi": rng.normal(size=(3, 6)),
             "error_norm": rng.random(3), "theta": rng.normal(size=(3, 6)), "d": rng.normal(size=(3, 2)),
             "dhat": rng.normal(size=(3, 2)), "alpha": rng.random(3), "b": rng.random(3),
             "quat": np.tile([1.0, 0, 0, 0], (4, 1))}
        if k == 7:
            s["xi"][1, 2] = np.nan
        samples.append((k * 0.01, s))
    files = {}
    for fast in (True, False):
        path = tmp_path / f"{fast}.mcap"
        w = RunWriter(path, config_toml="", design={}, layout=layout, flush_sim_s=0.5, flush_wall_s=1e9)
        assert w._messages.ok                                   # this mcap's layout is the one it knows
        w._messages.ok = fast                                   # False: through Writer.add_message
        for t, s in samples:
            w.write_sample(t, s)
        w.event(2.0, "info", "done")
        w.close()
        files[fast] = path.read_bytes()
    assert files[True] == files[False]
    with open(tmp_path / "True.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        msgs = list(reader.iter_messages())
    n_per = 10 + 1                                              # ten fields and /tf; /scene every 0.1 s
    assert summary.statistics.message_count == len(msgs) == 250 * n_per + 25 + 1
    assert summary.statistics.message_start_time == 0 and summary.statistics.message_end_time == 2_490_000_000
    assert len(summary.chunk_indexes) == 5                      # flushed at 0.5, 1, 1.5, 2 s; then the rest
    xi = load_run(tmp_path / "True.mcap").xi
    assert np.isnan(xi[7, 1, 2]) and np.array_equal(xi, np.stack([s["xi"] for _, s in samples]), equal_nan=True)


def test_frame_transforms_encoder_writes_the_dict_messages_bytes():
    """The log's /tf messages come from a template (dacdr.foxglove.FrameTransformsEncoder): byte for
    byte what orjson writes for the message built as dicts (frame_transforms), for 0, 1, 6 and 1001
    agents, with and without attitudes, over floats from 1e-300 to 1e300, -0.0, whole numbers, NaN
    (null) and inf, and they parse back to the numbers given."""
    from dacdr.foxglove import FrameTransformsEncoder, frame_transforms
    rng = np.random.default_rng(11)
    for n in (0, 1, 6, 1001):
        agents = [int(a) for a in rng.permutation(n) * 3]
        enc = FrameTransformsEncoder(agents)
        for _ in range(3):
            x = rng.normal(size=(n, 6)) * 10.0 ** rng.integers(-300, 300, size=(n, 6))
            q = rng.normal(size=(n, 4))
            if n:
                x[0, :3] = (np.nan, -0.0, 3.0)
                q[0, :2] = (np.inf, 1e16)
            for quat in (q, None):
                t = float(rng.uniform(0, 100))
                data = enc(t, x, quat)
                assert data == frame_transforms(t, agents, x, quat)
        if n > 1:
            tf = json.loads(enc(1.5, x, q))["transforms"]
            assert [d["child_frame_id"] for d in tf] == [f"agent_{a}" for a in agents]
            assert tf[0]["timestamp"] == {"sec": 1, "nsec": 500_000_000}
            assert [tf[1]["translation"][k] for k in "xyz"] == x[1, :3].tolist()
            assert [tf[1]["rotation"][k] for k in "xyzw"] == [*q[1, 1:], q[1, 0]]


def test_scene_update_encoder_writes_the_dict_messages_bytes():
    """The log's /scene messages come from a template (dacdr.foxglove.SceneUpdateEncoder): byte for
    byte scene_update's dicts through orjson, for graphs of 1, 5 and 1000 followers and with no
    edges, over odd floats; and the graph's line list holds each edge's sender then receiver."""
    from dacdr.foxglove import SceneUpdateEncoder, scene_update
    from dacdr.graphs import random_digraph
    rng = np.random.default_rng(5)
    for N in (1, 5, 1000):
        g = random_digraph(N, extra_in_degree=2, seed=1, window=10)
        agents, edges = list(g.agents), [list(e) for e in g.edges]
        for E in (edges, []):
            enc = SceneUpdateEncoder(agents, g.leaders, E)
            for _ in range(2):
                x = rng.normal(size=(len(agents), 6)) * 10.0 ** rng.integers(-300, 300, size=(len(agents), 6))
                x[0, 0], x[-1, 1] = np.nan, -0.0
                t = float(rng.uniform(0, 1e4))
                assert enc(t, x) == scene_update(t, agents, g.leaders, E, x)
        x = rng.normal(size=(len(agents), 6))
        msg = json.loads(SceneUpdateEncoder(agents, g.leaders, edges)(0.25, x))
        pts = [e for e in msg["entities"] if e["id"] == "graph"][0]["lines"][0]["points"]
        row = {a: k for k, a in enumerate(agents)}
        i, j = edges[-1]                                           # [receiver, sender]
        assert [pts[-2][k] for k in "xyz"] == x[row[j], :3].tolist()
        assert [pts[-1][k] for k in "xyz"] == x[row[i], :3].tolist()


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
