"""Files written whole or not at all.

Everything dacdr writes for a user to open (a report, a video, a layout, a campaign's tables and
records) is written beside its target under a hidden temporary name and renamed into place
when complete (``os.replace``: atomic on one file system).  A reader never sees half a file, a
failure leaves no file behind and an existing file stays until the new one replaces it.  The
temporary names are unique (two workers of a campaign writing the same record at once do not
write into one file), start with a dot and hold ``.partial``: :data:`PARTIAL` matches the ones a
killed writer left.
"""

from __future__ import annotations

import contextlib
import os
import resource
import uuid
from pathlib import Path

from dacdr.assets import shown
from dacdr.errors import StorageError

__all__ = ["replacing", "write_text", "writing", "not_written", "why_not_written", "PARTIAL"]

#: glob of the temporary names of :func:`replacing` (what a killed writer leaves)
PARTIAL = ".*.partial*"


@contextlib.contextmanager
def replacing(path, *, what: str = "", suffix: str | None = None):
    """Yield a temporary path beside ``path`` to write; when the block ends without an error it
    replaces ``path``, and it is removed in every case.  ``path``'s folder is made where missing.

    ``suffix``: what the temporary name ends in, for writers that choose the format by the name
    (ffmpeg).  An OSError becomes a :class:`~dacdr.errors.StorageError`,
    ``cannot write <what> <path>: <reason>`` (:func:`why_not_written`)."""
    path = Path(path)
    tag = uuid.uuid4().hex[:8]
    tmp = path.with_name(f".{path.stem}.{tag}.partial{suffix}" if suffix else f".{path.name}.{tag}.partial")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        raise not_written(exc, path, what) from None
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)


def not_written(exc: BaseException | None, path, what: str = "", *, verb: str = "write") -> StorageError:
    """The StorageError of ``path`` that could not be written (or made: ``verb``), ``cannot
    <verb> <what> <path>: <reason>`` (:func:`why_not_written`)."""
    return StorageError(f"cannot {verb} {what + ' ' if what else ''}{shown(path)}: {why_not_written(exc, path)}")


@contextlib.contextmanager
def writing(path, what: str = "", *, verb: str = "write"):
    """An OSError inside the block, writing ``path``, raised as :func:`not_written`'s StorageError."""
    try:
        yield
    except OSError as exc:
        raise not_written(exc, path, what, verb=verb) from None


def why_not_written(exc: BaseException | None, path) -> str:
    """Why a file could not be written, in words: the OSError's reason (``No space left on
    device``, ``File too large``, ``Permission denied``) or, for a writer that does not say why
    (``exc`` None), what the file system says: no space left, or the process's file size limit
    reached; with the file size limit where that is the reason, and the space left on the file
    system of ``path``."""
    path = Path(path)
    reason = (getattr(exc, "strerror", None) or " ".join(str(exc).split())[:300]) if exc is not None else ""
    free = None
    for where in (path, *path.parents):
        try:
            st = os.statvfs(where)
        except OSError:
            continue
        free = st.f_bavail * st.f_frsize
        break
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if not reason:
        try:
            size = path.stat().st_size
        except OSError:
            size = 0
        if free is not None and free < 1 << 20:
            reason = "No space left on device"
        elif limit != resource.RLIM_INFINITY and size >= limit - (1 << 20):
            reason = "File too large"
        else:
            reason = "the writer failed and did not say why"
    if reason == "File too large" and limit != resource.RLIM_INFINITY:
        reason += f" (the file size limit, ulimit -f, is {limit} bytes)"
    if free is not None:
        reason += f" ({_bytes(free)} free on its file system)"
    return reason


def _bytes(n: int) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} bytes"


def write_text(path, text: str, *, what: str = "") -> Path:
    """Write ``text`` to ``path`` whole or not at all (:func:`replacing`); returns ``path``."""
    path = Path(path)
    with replacing(path, what=what) as tmp:
        tmp.write_text(text)
    return path
