"""The log through Foxglove's SDK, held against Foxglove's own published schemas; the
live view over Foxglove's WebSocket protocol; logs of the writer before it still load."""

import asyncio
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from foxglove_official import check_schema, decode, log_entries, official, read
from dacdr.cli import main
from dacdr.runlog import RunWriter, load_run

FIXTURE = Path(__file__).parent / "fixtures" / "old_writer_case2_mujoco.mcap"
FOXGLOVE = {"/tf": "foxglove.FrameTransforms", "/scene": "foxglove.SceneUpdate", "/log": "foxglove.Log"}


@pytest.fixture
def case2(mujoco_run):
    return mujoco_run


def _summary(path):
    from mcap.reader import make_reader
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        return reader.get_summary(), {m.name: m.metadata for m in reader.iter_metadata()}, \
            {a.name: a for a in reader.iter_attachments()}


def _check_every_foxglove_message(path):
    """Every message on a foxglove.* schema decodes with the official classes, byte for byte;
    the schemas the log carries are the official definitions."""
    summary, _, _ = _summary(path)
    fox = {c.topic for c in summary.channels.values() if summary.schemas[c.schema_id].name.startswith("foxglove.")}
    assert fox == set(FOXGLOVE)
    for c in summary.channels.values():
        sc = summary.schemas[c.schema_id]
        if c.topic in FOXGLOVE:
            assert sc.name == FOXGLOVE[c.topic] and c.message_encoding == "protobuf"
            check_schema(sc)
        else:
            assert c.message_encoding == "json" and sc.encoding == "jsonschema" and sc.name.startswith("dacdr.")
    msgs = read(path, FOXGLOVE)                                  # decode() asserts each one
    n = {t: sum(1 for _, tp, _ in msgs if tp == t) for t in FOXGLOVE}
    assert n == {t: summary.statistics.channel_message_counts[c.id] for c in summary.channels.values()
                 for t in [c.topic] if t in FOXGLOVE}
    return msgs


def test_case2_log_conforms_to_foxglove_schemas(case2):
    """case 2 on mujoco: /tf, /scene and /log hold Foxglove's typed messages; each decodes with
    Foxglove's own protobuf classes; the scene draws every spacecraft with its id, its thrust as
    an arrow along the applied force, and the graph's edges between the logged positions."""
    from foxglove.messages import Log
    msgs = _check_every_foxglove_message(case2 / "run.mcap")
    run = load_run(case2)
    rows = {a: k for k, a in enumerate(run.agents)}
    tfs = [(t, m) for t, tp, m in msgs if tp == "/tf"]
    assert len(tfs) == len(run.t) and [round(t * 1e9) for t, _ in tfs] == np.round(run.t * 1e9).astype(int).tolist()
    for k in (0, 57, len(run.t) - 1):
        tf = tfs[k][1]
        assert [f.child_frame_id for f in tf.transforms] == [f"agent_{a}" for a in run.agents] + ["formation"]
        assert {f.parent_frame_id for f in tf.transforms} == {"world"}
        assert tf.transforms[0].timestamp.ToNanoseconds() == round(run.t[k] * 1e9)
        agents, formation = tf.transforms[:-1], tf.transforms[-1]
        np.testing.assert_array_equal([[f.translation.x, f.translation.y, f.translation.z] for f in agents],
                                      run.x[k, :, :3])
        np.testing.assert_array_equal([[f.rotation.w, f.rotation.x, f.rotation.y, f.rotation.z] for f in agents],
                                      run.quat[k])
        # the frame the 3D panel follows: the centre of the agents' bounding box, not turned
        box = run.x[k, :, :3]
        np.testing.assert_allclose([formation.translation.x, formation.translation.y, formation.translation.z],
                                   (box.min(axis=0) + box.max(axis=0)) / 2, rtol=1e-15, atol=1e-12)
        assert (formation.rotation.w, formation.rotation.x, formation.rotation.y, formation.rotation.z) == (1, 0, 0, 0)
    scenes = [(t, m) for t, tp, m in msgs if tp == "/scene"]
    assert [t for t, _ in scenes] == pytest.approx(np.arange(0, 2.0001, 0.1))          # every 0.1 s
    layout = json.loads(_summary(case2 / "run.mcap")[1]["dacdr.layout"]["edges"])
    for t, sc in scenes[:3] + scenes[-2:]:
        k = int(round(t * 100))
        ents = {e.id: e for e in sc.entities}
        assert set(ents) == {f"spacecraft_{a}" for a in run.agents} | {"graph"}
        for a in run.agents:
            e = ents[f"spacecraft_{a}"]
            assert e.frame_id == f"agent_{a}" and e.frame_locked
            assert [x.text for x in e.texts] == [str(a)] and len(e.cubes) == 1
            leader = a in run.leaders
            assert e.cubes[0].color.r == pytest.approx(0.95 if leader else 0.78)
            if leader:
                assert len(e.arrows) == 0                       # no thrusters fire on a leader
                continue
            # the arrow, turned by the body's attitude, points along R(q) f_body / m; its length
            # is 0.1 m per m/s^2 (shaft and head)
            (arrow,) = e.arrows
            o = arrow.pose.orientation
            q_rel = np.array([o.w, o.x, o.y, o.z])
            direction = _rotate(run.quat[k, rows[a]], _rotate(q_rel, np.array([1.0, 0.0, 0.0])))
            length = arrow.shaft_length + arrow.head_length
            accel = length / 0.1 * direction
            # what the thrusters pushed: the twelve applied thrusts along their axes, over the mass
            f_body = _thruster_force(run.thrust[k, rows[a]])
            want = _rotate(run.quat[k, rows[a]], f_body) / run.config["spacecraft"]["mass"]
            np.testing.assert_allclose(accel, want, rtol=1e-9, atol=1e-12)
        g = ents["graph"]
        assert g.frame_id == "world" and len(g.lines) == 1
        pts = np.array([[p.x, p.y, p.z] for p in g.lines[0].points])
        np.testing.assert_array_equal(pts, run.x[k, :, :3])
        ends = pts[list(g.lines[0].indices)].reshape(-1, 2, 3)
        want = np.array([[run.x[k, rows[j], :3], run.x[k, rows[i], :3]] for i, j in layout])   # sender -> receiver
        np.testing.assert_array_equal(ends, want)
    logs = log_entries(case2 / "run.mcap")
    assert logs and all(isinstance(m, str) for _, _, m in logs)
    # the verdict said is the summary's: this 2 s run has not converged, at its last sample
    summary = json.loads((case2 / "summary.json").read_text())
    verdicts = [(t, m) for t, _, m in logs if m.startswith(("converged", "not converged"))]
    assert summary["converged"] is False
    assert verdicts == [(pytest.approx(run.t[-1]), f"not converged: final error {summary['final_error']:.3e}")]
    # the schema name the SDK writes is the one of Foxglove's own published protobuf definitions
    assert Log.get_schema().name == official("foxglove.Log").DESCRIPTOR.full_name


def _rotate(q, v):
    w, r = q[0], np.asarray(q[1:])
    t = 2.0 * np.cross(r, v)
    return v + w * t + np.cross(r, t)


def _thruster_force(thrust):
    """Body force of the twelve thrusters from the MJCF's own sites (their z axes)."""
    import mujoco
    from dacdr.assets import mjcf_dir
    m = mujoco.MjModel.from_xml_path(str(mjcf_dir() / "spacecraft.xml"))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    sites = [k for k in range(m.nsite) if mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SITE, k).startswith("thruster_")]
    assert len(sites) == 12
    axes = np.array([d.site_xmat[k].reshape(3, 3)[:, 2] for k in sites])
    return np.asarray(thrust) @ axes


def test_metadata_attachments_and_json_series(case2):
    summary, meta, att = _summary(case2 / "run.mcap")
    assert "toml" in meta["dacdr.config"] and "json" in meta["dacdr.design"]
    run_meta = meta["dacdr.run"]
    assert run_meta["plant"] == "mujoco" and run_meta["version.mujoco"] not in ("", "not installed")
    assert "git_revision" in run_meta and "version.numpy" in run_meta
    assert {"experiment.toml", "config.resolved.toml", "mjcf/scene.xml", "mjcf/spacecraft.xml"} <= set(att)
    assert b"<mujoco" in att["mjcf/spacecraft.xml"].data
    topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    for t in ("/agents/x", "/agents/u", "/agents/quat", "/agents/thrust", "/followers/xi",
              "/followers/error_norm", "/followers/alpha", "/followers/b", "/followers/dhat"):
        sc = json.loads(topics[t].data)
        name = t.rsplit("/", 1)[1]
        assert sc["type"] == "object" and set(sc["properties"]) == {"t", name}
    assert all(c.compression == "zstd" for c in summary.chunk_indexes)
    # the plot panel's path: /followers/error_norm.error_norm[k] is the k-th follower's norm
    from mcap.reader import make_reader
    with open(case2 / "run.mcap", "rb") as fh:
        first = next(m for _, _, m in make_reader(fh).iter_messages(topics=["/followers/error_norm"]))
    run = load_run(case2)
    assert json.loads(first.data) == {"t": 0.0, "error_norm": run.error_norm[0].tolist()}


def test_a_1000_follower_log_conforms_and_reads_back(tmp_path):
    """The writer at 1000 followers (2757 edges): every foxglove.* message decodes with the
    official classes; the JSON series read back bit for bit, NaN as NaN; chunks are flushed at
    the sim-time period asked."""
    from dacdr.graphs import random_digraph
    g = random_digraph(1000, extra_in_degree=2, seed=0, window=10)
    agents = list(g.agents)
    layout = {"agents": agents, "leaders": list(g.leaders), "followers": list(g.followers),
              "edges": [list(e) for e in g.edges]}
    rng = np.random.default_rng(4)
    w = RunWriter(tmp_path / "run.mcap", config_toml="a = 1\n", design={}, layout=layout, flush_sim_s=0.05,
                  flush_wall_s=1e9)
    xs, xis = [], []
    for k in range(12):
        q = rng.normal(size=(1001, 4))
        q /= np.linalg.norm(q, axis=1)[:, None]
        s = {"x": rng.normal(size=(1001, 6)) * 50, "u": rng.normal(size=(1001, 3)), "xi": rng.normal(size=(1000, 6)),
             "quat": q, "thrust_accel": rng.normal(size=(1001, 3)), "theta": rng.normal(size=(1000, 6)),
             "d": rng.normal(size=(1000, 3)), "dhat": rng.normal(size=(1000, 3)), "alpha": rng.random(1000),
             "b": rng.random(1000)}
        if k == 3:
            s["xi"][10, 2] = np.nan
        xs.append(s["x"])
        xis.append(s["xi"])
        w.write_sample(k * 0.01, s)
    w.event(0.11, "warning", "done")
    w.close()
    summary, _, _ = _summary(tmp_path / "run.mcap")
    msgs = _check_every_foxglove_message(tmp_path / "run.mcap")
    scenes = [m for _, tp, m in msgs if tp == "/scene"]
    assert len(scenes) == 2                                      # t = 0 and 0.1
    ents = {e.id: e for e in scenes[1].entities}
    assert len(ents) == 1002 and len(ents["graph"].lines[0].indices) == 2 * len(g.edges)
    assert sum(len(e.arrows) for e in scenes[1].entities) == 1001
    assert len(summary.chunk_indexes) >= 2                        # flushed every 0.05 s of sim time
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run = load_run(tmp_path / "run.mcap")
    assert np.array_equal(run.x, np.stack(xs)) and np.array_equal(run.xi, np.stack(xis), equal_nan=True)
    assert np.isnan(run.xi[3, 10, 2])


def test_series_of_any_array_layout_read_back_as_float64(tmp_path):
    """The series are written from whatever the sample holds: a strided view, Fortran order,
    float32, integers, nested lists; each reads back as the float64 of its values, bit for bit
    (a quantity that appears only from the second sample on is written from there)."""
    layout = {"agents": [0, 1, 2], "leaders": [0], "followers": [1, 2], "edges": [[1, 0], [2, 1]]}
    rng = np.random.default_rng(7)
    w = RunWriter(tmp_path / "run.mcap", config_toml="a = 1\n", design={}, layout=layout)
    late = RunWriter(tmp_path / "late.mcap", config_toml="a = 1\n", design={}, layout=layout)
    want = []
    for k in range(3):
        big = rng.normal(size=(3, 12))
        s = {"x": big[:, ::2], "u": np.asfortranarray(rng.normal(size=(3, 3))),
             "xi": rng.normal(size=(2, 6)).astype(np.float32), "theta": rng.integers(-5, 5, size=(2, 6)),
             "d": rng.normal(size=(2, 2)).tolist(), "dhat": rng.normal(size=(2, 2)), "alpha": rng.random(2),
             "b": rng.random(2)}
        w.write_sample(k * 0.01, s)
        if k:
            s["omega"] = rng.normal(size=(3, 3))
        late.write_sample(k * 0.01, s)
        want.append({name: np.array(a, dtype=float) for name, a in s.items()})
    w.close()
    late.close()
    run = load_run(tmp_path / "run.mcap")
    for name in ("x", "u", "xi", "theta", "d", "dhat", "alpha", "b"):
        np.testing.assert_array_equal(getattr(run, name), np.stack([v[name] for v in want]), err_msg=name)
        assert getattr(run, name).dtype == np.float64
    from mcap.reader import make_reader
    with open(tmp_path / "late.mcap", "rb") as fh:
        omega = [json.loads(m.data) for _, _, m in make_reader(fh).iter_messages(topics=["/agents/omega"])]
    assert [o["t"] for o in omega] == [0.01, 0.02]
    np.testing.assert_array_equal(np.array([o["omega"] for o in omega]), np.stack([v["omega"] for v in want[1:]]))


def test_thrust_arrows_point_along_the_world_force():
    """thrust_arrows: turned by the body's attitude, x goes onto the acceleration's direction,
    also for the opposite of x and for no attitude; zero acceleration is length zero."""
    from dacdr.foxglove import thrust_arrows
    rng = np.random.default_rng(2)
    a = rng.normal(size=(50, 3))
    a[0] = (-2.0, 0.0, 0.0)
    a[1] = (3.0, 0.0, 0.0)
    a[2] = 0.0
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    for quat in (q, None):
        L, qr = thrust_arrows(a, quat, 0.5)
        np.testing.assert_allclose(L, 0.5 * np.linalg.norm(a, axis=1), rtol=1e-15)
        for k in range(3, 50) if quat is None else range(50):
            if k == 2:
                continue
            world = _rotate(qr[k], np.array([1.0, 0, 0])) if quat is None else \
                _rotate(quat[k], _rotate(qr[k], np.array([1.0, 0, 0])))
            np.testing.assert_allclose(world, a[k] / np.linalg.norm(a[k]), atol=1e-12)
    assert L[2] == 0.0


def test_logs_of_the_old_writer_still_load(paper_dir):
    """A log written by the writer before the SDK (mcap's, JSON /tf and /scene; a 1 s run of
    case 2 on mujoco at 20 Hz, kept as a fixture) loads, and equals a run of its own resolved
    configuration made now (a resolved file of before protocols declared their parameters: the
    keys its protocol does not have, dropped and said)."""
    pytest.importorskip("mujoco")
    from dacdr.config import LegacyConfigWarning, loads_experiment
    from dacdr.runner import simulate
    from dacdr.assembly import build_setup
    old = load_run(FIXTURE)
    assert not old.torn and old.x.shape == (21, 6, 6) and old.agents == list(range(6))
    from mcap.reader import make_reader
    with open(FIXTURE, "rb") as fh:
        toml = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}["dacdr.config"]["toml"]
    with pytest.warns(LegacyConfigWarning, match="dropped protocol.allow_below_bound, protocol.tau, "
                                                 "which protocol 'adaptive' does not have"):
        exp = loads_experiment(toml)
    out, _ = simulate(build_setup(exp))
    assert np.array_equal(old.t, out["t"])
    for f in ("x", "u", "xi", "theta", "d", "dhat", "alpha", "b", "quat", "thrust"):
        np.testing.assert_allclose(getattr(old, f), out[f], rtol=1e-9, atol=1e-12, err_msg=f)


# ----------------------------------------------------------------------------- live view

def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _live(args, tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "dacdr.cli", "run", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


async def _client(port, *, want_tf=3, on_tf=None, deadline=90.0):
    """A client of Foxglove's WebSocket protocol (foxglove.sdk.v1): the server's info, the
    advertisements, a subscription to /tf; returns (server info, channels, [(log time, tf)],
    how the connection ended)."""
    import websockets
    t_end = time.monotonic() + deadline
    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
            break
        except OSError:
            if time.monotonic() > t_end:
                raise
            await asyncio.sleep(0.1)
    assert ws.subprotocol == "foxglove.sdk.v1"
    info, channels, tfs, subscribed, ended = None, {}, [], False, None
    try:
        while time.monotonic() < t_end:
            m = await asyncio.wait_for(ws.recv(), timeout=t_end - time.monotonic())
            if isinstance(m, str):
                op = json.loads(m)
                if op["op"] == "serverInfo":
                    info = op
                elif op["op"] == "advertise":
                    channels.update({c["topic"]: c for c in op["channels"]})
                if not subscribed and "/tf" in channels and "/scene" in channels:
                    await ws.send(json.dumps({"op": "subscribe",
                                              "subscriptions": [{"id": 1, "channelId": channels["/tf"]["id"]}]}))
                    subscribed = True
            elif m[0] == 1:                                          # message data
                sub, ns = struct.unpack_from("<IQ", m, 1)
                assert sub == 1
                tfs.append((ns, decode("foxglove.FrameTransforms", m[13:])))
                if len(tfs) == want_tf and on_tf is not None:
                    on_tf()
    except Exception as exc:                                         # the server closed the connection
        ended = type(exc).__name__
    finally:
        await ws.close()
    return info, channels, tfs, ended


def _listening(port: int) -> set:
    """The local addresses of the sockets listening on TCP ``port`` (/proc/net/tcp and tcp6)."""
    found = set()
    for table, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        try:
            lines = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.split(":")
            if state == "0A" and int(p, 16) == port:                 # LISTEN
                raw = bytes.fromhex(addr)
                words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))   # each 32-bit word is host order
                found.add(socket.inet_ntop(socket.AF_INET if width == 8 else socket.AF_INET6, words))
    return found


def test_live_view_serves_the_runs_channels(tmp_path, paper_dir):
    """dacdr run --live: a client speaking Foxglove's protocol gets the server's info and the
    advertisements of /tf and /scene, subscribes, and decodes /tf messages whose positions are
    those the log holds for their time; --realtime 4 paces the 3 s run to >= 0.75 s of wall
    time; at the end the server closes the connection and the run exits 0.  Without --host the
    server listens on 127.0.0.1 alone (this machine only)."""
    port = _free_port()
    out = tmp_path / "live"
    proc = _live([str(paper_dir / "case2.toml"), "--plant", "linear-sampled", "--duration", "3", "--out", str(out),
                  "--live", "--port", str(port), "--realtime", "4"], tmp_path)
    seen = set()
    info, channels, tfs, ended = asyncio.run(_client(port, on_tf=lambda: seen.update(_listening(port))))
    assert seen == {"127.0.0.1"}, seen
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    assert f"live view at ws://localhost:{port}" in stderr
    assert info["capabilities"] == ["time"] and info["name"] == "dacdr case2"
    assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms" and channels["/tf"]["encoding"] == "protobuf"
    assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert ended is not None                                     # closed by the server at the end
    run = load_run(out)
    assert len(tfs) > 50
    for ns, tf in tfs:
        k = int(np.flatnonzero(np.round(run.t * 1e9) == ns)[0])
        np.testing.assert_array_equal([[f.translation.x, f.translation.y, f.translation.z] for f in tf.transforms[:-1]],
                                      run.x[k, :, :3])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["wall_time_s"] >= 3.0 / 4 - 0.02               # paced: 3 s of sim at 4x


def test_live_view_ctrl_c_closes_server_and_finishes_the_log(tmp_path, paper_dir):
    """Ctrl-C during a live run with a client connected: the run exits 130, the client's
    connection is closed by the server, the log is finished and marks the interruption."""
    port = _free_port()
    out = tmp_path / "live"
    proc = _live([str(paper_dir / "case2.toml"), "--plant", "linear-sampled", "--duration", "400", "--out", str(out),
                  "--live", "--port", str(port), "--realtime", "1"], tmp_path)
    info, channels, tfs, ended = asyncio.run(_client(port, want_tf=20, on_tf=lambda: proc.send_signal(signal.SIGINT)))
    proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert ended is not None and len(tfs) >= 20
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run = load_run(out)
    assert not run.torn and json.loads((out / "summary.json").read_text())["interrupted"] is True
    # nothing listens on the port any more
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))


def test_live_view_on_a_port_in_use_exits_2_before_the_run(tmp_path, paper_dir, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        out = tmp_path / "run"
        assert main(["run", str(paper_dir / "case2.toml"), "--plant", "linear", "--out", str(out), "--live",
                     "--port", str(port)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"dacdr: error: --live cannot listen on 127.0.0.1:{port}: the port is in use (another server "
                   "listens on it); choose another --port"], err
    assert list(tmp_path.iterdir()) == []


def test_live_view_on_a_host_that_is_not_here_exits_2_saying_why(tmp_path, paper_dir, capsys):
    out = tmp_path / "run"
    assert main(["run", str(paper_dir / "case2.toml"), "--plant", "linear", "--out", str(out), "--live",
                 "--host", "192.0.2.1", "--port", "8765"]) == 2          # TEST-NET-1: no address of this machine
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["dacdr: error: --live cannot listen on 192.0.2.1:8765: Cannot assign requested address; "
                   "choose another --host (an address of this machine)"], err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, match", [
    (["--port", "8765"], r"--port set the live view: add --live"),
    (["--realtime", "2"], r"--realtime set the live view: add --live"),
    (["--live", "--realtime", "0"], r"argument --realtime: should be a finite number > 0: got 0"),
    (["--live", "--port", "70000"], r"argument --port: should be a TCP port, 0 to 65535: got 70000"),
])
def test_bad_live_arguments_exit_2(tmp_path, paper_dir, capsys, args, match):
    import re
    try:
        rc = main(["run", str(paper_dir / "case2.toml"), "--out", str(tmp_path / "run"), *args])
    except SystemExit as exc:
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(match, err[0]), err
    assert list(tmp_path.iterdir()) == []


def test_shipped_layout_is_the_one_dacdr_makes_for_case2(capsys):
    """docs/foxglove-layout.json is `dacdr layout paper/case2`: the 3D panel on /scene, its camera
    following the formation frame of /tf in position, one plot series per follower of ||xi_i|| and alpha_i, the log panel."""
    shipped = (Path(__file__).parents[1] / "docs" / "foxglove-layout.json").read_text()
    assert main(["layout", "paper/case2"]) == 0
    assert capsys.readouterr().out == shipped
    lay = json.loads(shipped)
    panels = []

    def walk(node):
        if node.get("type") == "panel":
            panels.append(node)
        for item in node.get("items", []):
            walk(item["content"])
    walk(lay["content"])
    kinds = {p["panelType"]: p for p in panels}
    assert set(kinds) == {"ThreeDee", "Plot", "Log"}
    three_d = kinds["ThreeDee"]["config"]
    assert three_d["followTf"] == "formation" and three_d["followMode"] == "follow-position"
    assert "/scene" in three_d["topics"]
    paths = [s["value"] for p in panels if p["panelType"] == "Plot" for s in p["config"]["paths"]]
    assert paths == [f"/followers/error_norm.error_norm[{k}]" for k in range(5)] + \
                    [f"/followers/alpha.alpha[{k}]" for k in range(5)]


def test_layout_of_a_run_names_its_followers_and_its_topics(case2, tmp_path):
    """dacdr layout RUN: one series per follower of the run (in the log's order), on topics the
    log has; written under a temporary name and renamed."""
    out = tmp_path / "l" / "layout.json"
    assert main(["layout", str(case2), "--out", str(out)]) == 0
    lay = out.read_text()
    summary, _, _ = _summary(case2 / "run.mcap")
    topics = {c.topic for c in summary.channels.values()}
    for k in range(5):
        assert f'"/followers/error_norm.error_norm[{k}]"' in lay and f'"/followers/alpha.alpha[{k}]"' in lay
    assert '"/followers/error_norm.error_norm[5]"' not in lay
    assert {"/followers/error_norm", "/followers/alpha", "/scene", "/tf"} <= topics
    assert [p.name for p in out.parent.iterdir()] == ["layout.json"]


def test_a_1000_follower_run_conforms(tmp_path):
    """`dacdr run` of a 1000-follower random digraph (linear-sampled, 50 ms): every foxglove.*
    message decodes with Foxglove's own classes, /tf places every agent where the log's x does,
    and the scene's line list holds the graph's 2757 edges."""
    from conftest import big_experiment
    from dacdr.tomlio import dumps_toml
    doc, g = big_experiment(0.05)
    (tmp_path / "big.toml").write_text(dumps_toml(doc))
    out = tmp_path / "run"
    assert main(["run", "--no-figures", str(tmp_path / "big.toml"), "--out", str(out)]) == 0
    msgs = _check_every_foxglove_message(out / "run.mcap")
    run = load_run(out)
    tfs = [m for _, tp, m in msgs if tp == "/tf"]
    assert len(tfs) == len(run.t) == 6
    np.testing.assert_array_equal([[f.translation.x, f.translation.y, f.translation.z] for f in tfs[-1].transforms[:-1]],
                                  run.x[-1, :, :3])
    scene = next(m for _, tp, m in msgs if tp == "/scene")
    graph = next(e for e in scene.entities if e.id == "graph")
    assert len(graph.lines[0].indices) == 2 * 2757 == 2 * len(g.edges)
    assert sum(len(e.texts) for e in scene.entities) == 1001


def _run_own_model(tmp_path, dynamics: dict, disturbance: dict | None = None):
    """``dacdr run`` of case 2's graph and protocol on ``dynamics`` (0.3 s on linear-sampled, its
    P designed again); (the run read back, its folder)."""
    from conftest import own_model_experiment
    from dacdr.tomlio import dumps_toml
    doc = own_model_experiment(dynamics, disturbance)
    doc["experiment"].update(plant="linear-sampled", duration=0.3, log_rate=10.0)
    f = tmp_path / "own.toml"
    f.write_text(dumps_toml(doc))
    out = tmp_path / "run"
    assert main(["run", str(f), "--out", str(out), "--no-figures"]) == 0
    return load_run(out), out


def test_a_model_of_your_own_with_fewer_than_three_states_is_logged_drawn_and_rendered(tmp_path):
    """A 1-D double integrator (``model = "matrices"``, n = 2, m = s = 1, a constant disturbance)
    on case 2's graph: the run logs, its /tf (Foxglove's decoder) places each agent at
    (p, v, 0), its /scene's edges at the same points, and its video renders and decodes."""
    pytest.importorskip("mujoco")
    import imageio_ffmpeg
    N = 5
    run, out = _run_own_model(tmp_path, {"model": "matrices", "A": [[0.0, 1.0], [0.0, 0.0]], "B": [[0.0], [1.0]],
                                         "E": [[0.0], [1.0]]}, disturbance={"S": [[[0.0]]] * N})
    assert run.x.shape == (len(run.t), N + 1, 2)
    msgs = _check_every_foxglove_message(out / "run.mcap")
    tfs = [m for _, topic, m in msgs if topic == "/tf"]
    assert len(tfs) == len(run.t)
    for k in (0, len(tfs) - 1):
        got = np.array([[tr.translation.x, tr.translation.y, tr.translation.z] for tr in tfs[k].transforms[:-1]])
        np.testing.assert_array_equal(got, np.column_stack([run.x[k], np.zeros(N + 1)]))
    scene = next(m for _, topic, m in msgs if topic == "/scene")
    pts = next(e for e in scene.entities if e.id == "graph").lines[0].points
    np.testing.assert_array_equal([[p.x, p.y, p.z] for p in pts], np.column_stack([run.x[0], np.zeros(N + 1)]))
    assert main(["render", str(out), "--out", str(tmp_path / "v.mp4"), "--fps", "10", "--speed", "1"]) == 0
    frames = list(imageio_ffmpeg.read_frames(str(tmp_path / "v.mp4")))[1:]
    assert len(frames) == 4 and all(np.frombuffer(fr, np.uint8).std() > 5 for fr in frames)   # t = 0, 0.1, 0.2, 0.3 s


def test_the_entries_dynamics_positions_names_are_what_the_log_and_the_video_draw(tmp_path):
    """A planar double integrator, x = (p_x, p_y, v_x, v_y), with ``[dynamics] positions = [0, 1]``:
    /tf (Foxglove's decoder) and the /scene's edges place each agent at (p_x, p_y, 0), not at the
    first three entries (p_x, p_y, v_x), and the video frames every agent at those same points
    (each frame's camera aims at :func:`dacdr.render.frame_formation` of them)."""
    pytest.importorskip("mujoco")
    from dacdr.render import frame_formation
    N = 5
    B = [[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
    run, out = _run_own_model(tmp_path, {"model": "matrices", "A": [[0.0, 0.0, 1.0, 0.0],
                                                                    [0.0, 0.0, 0.0, 1.0], [0.0] * 4, [0.0] * 4],
                                         "B": B, "E": B, "positions": [0, 1]})
    assert run.x.shape == (len(run.t), N + 1, 4) and run.layout["positions"] == [0, 1]
    # the units: those of the model's x and d, not Hill's m, m/s and m/s^2 (the adaptive protocol's
    # theta is in x's units, its z and dhat in d's)
    units = run.layout["units"]
    assert (units["x"], units["theta"], units["z"], units["dhat"], units["u"]) == \
        ("units of x", "units of x", "units of d", "units of d", "units of u"), units
    from dacdr.runner import _units
    from controllers.paper import AdaptiveObserver
    assert {k: _units("hill", AdaptiveObserver)[k] for k in ("theta", "z", "dhat")} == \
        {"theta": "m, m/s", "z": "m/s^2", "dhat": "m/s^2"}

    def drawn(k):
        return np.column_stack([run.x[k][:, 0], run.x[k][:, 1], np.zeros(N + 1)])
    msgs = _check_every_foxglove_message(out / "run.mcap")
    tfs = [m for _, topic, m in msgs if topic == "/tf"]
    assert len(tfs) == len(run.t)
    for k in (0, len(tfs) - 1):
        got = np.array([[tr.translation.x, tr.translation.y, tr.translation.z] for tr in tfs[k].transforms[:-1]])
        np.testing.assert_array_equal(got, drawn(k))
    scene = next(m for _, topic, m in msgs if topic == "/scene")
    pts = next(e for e in scene.entities if e.id == "graph").lines[0].points
    np.testing.assert_array_equal([[p.x, p.y, p.z] for p in pts], drawn(0))
    from dacdr.render import render_run
    info = render_run(run, tmp_path / "v.mp4", width=320, height=240, fps=10.0, speed=1.0)
    for frame, k in enumerate(info["samples"]):
        at, dist = frame_formation(drawn(k), fovy=45.0, aspect=320 / 240)
        np.testing.assert_allclose(info["lookat"][frame], at, rtol=1e-12, atol=1e-12)
