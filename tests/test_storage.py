"""A full disk and a file size limit: a run stops with one line and exit 2 and leaves nothing; a
campaign stops at the first run that cannot be written, keeps what was whole, and ``--resume``
completes it once there is room (dacdr.errors.StorageError).

The disk is a real one that fills: a tmpfs of a few hundred kB mounted in a mount namespace of
its own (``unshare -rm``: no privileges needed where unprivileged user namespaces are allowed;
the tests say so and skip where they are not).  The file size limit is the process's
``RLIMIT_FSIZE`` (``ulimit -f``), available everywhere.
"""

import json
import os
import resource
import shlex
import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest

from dacdr.campaigns.execute import run_campaign
from dacdr.campaigns.results import load_campaign
from tables import same_table, sigma_campaign

ROOT = Path(__file__).resolve().parents[1]
PY = shlex.quote(sys.executable)


def _small_fs_works(tmp: Path) -> str | None:
    """Why a tmpfs cannot be mounted in a namespace of our own here (None: it can)."""
    mnt = tmp / "probe"
    mnt.mkdir()
    try:
        r = subprocess.run(["unshare", "-rm", "sh", "-c", f"mount -t tmpfs -o size=64k tmpfs {shlex.quote(str(mnt))}"],
                           capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"unshare: {exc}"
    return None if r.returncode == 0 else f"unshare -rm cannot mount a tmpfs here: {r.stderr.strip()[:200]}"


@pytest.fixture
def small_fs(tmp_path):
    """A function running a shell script in a mount namespace where ``$DISK`` is a tmpfs of the
    given size (kB); returns its CompletedProcess.  ``remount N`` in the script gives the disk N kB."""
    why = _small_fs_works(tmp_path)
    if why:
        pytest.skip(why)
    disk = tmp_path / "disk"
    disk.mkdir()

    def run(script: str, kb: int, timeout: float = 600):
        prelude = (f"DISK={shlex.quote(str(disk))}; mount -t tmpfs -o size={kb}k tmpfs \"$DISK\" || exit 99\n"
                   'remount() { mount -o remount,size="$1"k "$DISK"; }\n')
        return subprocess.run(["unshare", "-rm", "sh", "-c", prelude + textwrap.dedent(script)], cwd=ROOT,
                              capture_output=True, text=True, timeout=timeout)
    return run


def _one_error_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("dacdr: error: "), stderr
    assert "Traceback" not in stderr
    return lines[0]


def test_a_run_whose_disk_fills_stops_in_one_line_and_leaves_nothing(small_fs, tmp_path):
    """Case 2 on linear-sampled into a 200 kB disk: the log fills it a second or so into the run
    (its first chunks and attachments fit); exit 2, one line that says the disk is full and that
    nothing is kept, and the disk is empty again (no run directory, no .partial)."""
    r = small_fs(f"""
        {PY} -m dacdr.cli run experiments/paper/case2.toml --plant linear-sampled --out "$DISK/run"
        echo "rc=$?" >&2
        ls -A "$DISK" >&2
        df -k "$DISK" | tail -1 >&2
        """, kb=200)
    err = r.stderr.splitlines()
    assert "rc=2" in err, r.stderr
    line = _one_error_line("\n".join(err[:err.index("rc=2")]))
    assert "cannot write the log" in line and "No space left on device" in line and "nothing of the run" in line
    assert err[err.index("rc=2") + 1].split()[2] == "0", r.stderr      # df: nothing used (ls printed nothing)


def _limited(kb: int):
    def preexec():
        resource.setrlimit(resource.RLIMIT_FSIZE, (kb * 1024, resource.RLIM_INFINITY))
    return preexec


def test_a_run_past_the_file_size_limit_stops_in_one_line_and_leaves_nothing(tmp_path):
    """``ulimit -f`` of 100 kB (RLIMIT_FSIZE; Python ignores SIGXFSZ, so the write fails with
    EFBIG): the log stops growing mid-run; exit 2, one line naming the limit, nothing left of the
    run beside its would-be directory."""
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "dacdr.cli", "run", "experiments/paper/case2.toml", "--plant",
                        "linear-sampled", "--out", str(out)], cwd=ROOT, capture_output=True, text=True,
                       preexec_fn=_limited(100), timeout=600)
    assert r.returncode == 2, r.stderr
    line = _one_error_line(r.stderr)
    assert "cannot write the log" in line and "the file size limit, ulimit -f, is 102400 bytes" in line
    assert list(tmp_path.iterdir()) == []


def test_a_campaign_whose_disk_fills_stops_and_resumes_once_there_is_room(small_fs, tmp_path):
    """Six runs with their logs (about 240 kB each) on two workers into a 700 kB disk: the driver
    stops with exit 2 and one line that says how many runs are done and how to resume; what it
    left is whole (every kept run reads back, its record and summary parse, the table reads, no
    failed row, no half-written file); with the disk made larger, ``--resume`` runs the rest and
    the table is that of a campaign that ran uninterrupted."""
    path = sigma_campaign(tmp_path)
    first, final = tmp_path / "first", tmp_path / "final"
    r = small_fs(f"""
        {PY} -m dacdr.cli sweep {shlex.quote(str(path))} --out "$DISK/camp" --workers 2
        echo "rc=$?" >&2
        cp -a "$DISK/camp" {shlex.quote(str(first))}
        remount 65536
        {PY} -m dacdr.cli sweep {shlex.quote(str(path))} --resume "$DISK/camp" --workers 2 >/dev/null
        echo "rc=$?" >&2
        cp -a "$DISK/camp" {shlex.quote(str(final))}
        """, kb=700)
    err = r.stderr.splitlines()
    assert err.count("rc=2") == 1 and err[-1] == "rc=0", r.stderr
    line = _one_error_line("\n".join(err[:err.index("rc=2")]))
    assert "No space left on device" in line and "the campaign stopped with" in line
    assert f"--resume {tmp_path / 'disk' / 'camp'}" in line
    # what the stop left: whole or absent
    from dacdr import load_run
    done = [p for p in (first / "runs").iterdir() if p.name != ".tmp"]
    assert 1 <= len(done) < 6, done
    for d in done:
        json.loads((d / "campaign.json").read_text())
        assert json.loads((d / "summary.json").read_text())["samples"] == 101
        assert len(load_run(d).t) == 101
    assert not any((first / "failed").iterdir())                  # a full disk is not the runs' failure
    assert not [p for p in first.rglob("*") if ".partial" in p.name]
    table = pd.read_parquet(first / "results.parquet")
    assert len(table) == 6 and (table["status"] == "ok").sum() == len(done) and table["status"].isna().sum() == 6 - len(done)
    # resumed
    ref, _ = run_campaign(path, tmp_path / "uninterrupted", workers=0, progress=False)
    same_table(load_campaign(final), load_campaign(ref))
    assert sorted(p.name for p in (final / "runs").iterdir()) == sorted(p.name for p in (ref / "runs").iterdir())
    for d in done:                                                  # not run again
        assert len(list((final / "attempts" / d.name).iterdir())) == 1


def test_a_campaign_past_the_file_size_limit_stops_and_resumes(tmp_path, capsys):
    """The same with ``ulimit -f`` (every process has it): serially, the first run's log passes the
    limit, the campaign stops (exit 2, one line, no failed row, nothing half-written), and the
    campaign run again with --resume without the limit completes as an uninterrupted one."""
    path = sigma_campaign(tmp_path, sigmas=(0.0, 0.5))
    root = tmp_path / "camp"
    r = subprocess.run([sys.executable, "-m", "dacdr.cli", "sweep", str(path), "--out", str(root), "--workers", "0"],
                       cwd=ROOT, capture_output=True, text=True, preexec_fn=_limited(150), timeout=600)
    assert r.returncode == 2, r.stderr
    line = _one_error_line(r.stderr)
    assert "the file size limit" in line and "the campaign stopped with 0 of 4 runs done" in line
    assert f"--resume {root} --workers 0" in line
    assert not any((root / "failed").iterdir()) and not [p for p in root.rglob("*") if ".partial" in p.name]
    assert pd.read_parquet(root / "results.parquet")["status"].isna().all()
    from dacdr.cli import main
    assert main(["sweep", str(path), "--resume", str(root), "--workers", "0"]) == 0
    ref, _ = run_campaign(path, tmp_path / "uninterrupted", workers=0, progress=False)
    same_table(load_campaign(root), load_campaign(ref))


def test_an_unwritable_campaign_directory_is_one_line(tmp_path, capsys):
    """A campaign directory that cannot be made (its parent is a file): one line, exit 2."""
    from dacdr.cli import main
    path = sigma_campaign(tmp_path, sigmas=(0.0,))
    (tmp_path / "afile").write_text("x")
    assert main(["sweep", str(path), "--out", str(tmp_path / "afile" / "camp"), "--workers", "0"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "afile" in line
    if os.geteuid() != 0:                                           # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        assert main(["sweep", str(path), "--out", str(ro / "camp"), "--workers", "0"]) == 2
        assert "Permission denied" in _one_error_line(capsys.readouterr().err)
        assert not any(ro.iterdir())


def test_a_run_another_worker_finished_before_the_stop_is_in_the_table(tmp_path, monkeypatch):
    """A run finished (renamed into runs/, whole) whose result the driver has not read when a full
    disk stops it (on two workers: one finished its run while the other met the full disk): the
    table the driver leaves has that run's row, as a resume reads it from the disk."""
    from dacdr.campaigns import execute
    from dacdr.campaigns.spec import load_campaign_file
    from dacdr.errors import StorageError
    path = sigma_campaign(tmp_path, sigmas=(0.0, 0.5), seeds=1, duration=0.1)
    ids = sorted({r.run_id for r in load_campaign_file(path).runs()})
    real, calls = execute.execute_run, []

    def finished_then_the_disk_filled(task):
        calls.append(task["run_id"])
        record = real(task)
        if len(calls) == 2:                   # done on the disk; what reaches the driver is the full disk
            raise StorageError("[Errno 28] No space left on device")
        return record

    monkeypatch.setattr(execute, "execute_run", finished_then_the_disk_filled)
    root = tmp_path / "camp"
    with pytest.raises(StorageError, match=r"the campaign stopped with 2 of 2 runs done"):
        run_campaign(path, root, workers=0, progress=False)
    assert sorted(calls) == ids and all((root / "runs" / rid / "summary.json").is_file() for rid in ids)
    table = pd.read_parquet(root / "results.parquet")
    assert sorted(table.loc[table["status"] == "ok", "run_id"]) == ids
