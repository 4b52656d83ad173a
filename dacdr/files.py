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
import uuid
from pathlib import Path

from dacdr.assets import shown
from dacdr.errors import RunError

__all__ = ["replacing", "write_text", "PARTIAL"]

#: glob of the temporary names of :func:`replacing` (what a killed writer leaves)
PARTIAL = ".*.partial*"


@contextlib.contextmanager
def replacing(path, *, what: str = "", suffix: str | None = None):
    """Yield a temporary path beside ``path`` to write; when the block ends without an error it
    replaces ``path``, and it is removed in every case.  ``path``'s folder is made where missing.

    ``suffix``: what the temporary name ends in, for writers that choose the format by the name
    (ffmpeg).  An OSError becomes a :class:`~dacdr.errors.RunError`,
    ``cannot write <what> <path>: <reason>``."""
    path = Path(path)
    tag = uuid.uuid4().hex[:8]
    tmp = path.with_name(f".{path.stem}.{tag}.partial{suffix}" if suffix else f".{path.name}.{tag}.partial")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        reason = exc.strerror or " ".join(str(exc).split())[:300]
        raise RunError(f"cannot write {what + ' ' if what else ''}{shown(path)}: {reason}") from None
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)


def write_text(path, text: str, *, what: str = "") -> Path:
    """Write ``text`` to ``path`` whole or not at all (:func:`replacing`); returns ``path``."""
    path = Path(path)
    with replacing(path, what=what) as tmp:
        tmp.write_text(text)
    return path
