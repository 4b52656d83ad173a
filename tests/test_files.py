"""dacdr.files: a file is written whole or not at all."""

from __future__ import annotations

import pytest

from dacdr.errors import RunError
from dacdr.files import PARTIAL, replacing, write_text


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "report.html"
    target.write_text("old")
    with pytest.raises(ZeroDivisionError):
        with replacing(target) as tmp:
            tmp.write_text("half of the new one")
            assert tmp.parent == tmp_path and list(tmp_path.glob(PARTIAL)) == [tmp]
            1 / 0
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.html"]


def test_two_writers_of_one_file_write_apart_and_the_last_rename_wins(tmp_path):
    target = tmp_path / "sub" / "record.json"              # the folder is made
    with replacing(target) as a, replacing(target) as b:
        assert a != b
        a.write_text("first")
        b.write_text("second")
        assert sorted(p.name for p in target.parent.glob(PARTIAL)) == sorted([a.name, b.name])
    assert target.read_text() == "first"                   # a's block ends last: its rename is the last
    assert [p.name for p in target.parent.iterdir()] == ["record.json"]


def test_an_unwritable_place_is_one_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(RunError, match=r"^cannot write the report .*file/out\.html: "):
        write_text(blocker / "out.html", "x", what="the report")
    assert [p.name for p in tmp_path.iterdir()] == ["file"]


def test_the_temporary_name_can_keep_a_suffix_for_writers_that_need_it(tmp_path):
    with replacing(tmp_path / "video.mp4", suffix=".mp4") as tmp:
        assert tmp.suffix == ".mp4" and tmp.name.startswith(".video.") and ".partial" in tmp.name
        tmp.write_bytes(b"frames")
    assert (tmp_path / "video.mp4").read_bytes() == b"frames"
