"""Read and write the TOML subset used by experiment files.

Reading uses the standard library's ``tomllib``, writing ``tomli-w`` (the standard library
has no TOML writer); floats read back bit for bit.
"""

from __future__ import annotations

import re
import tomllib

import tomli_w

from dacdr.assets import shown, suggested
from dacdr.errors import ConfigError

__all__ = ["load_toml", "loads_toml", "dumps_toml"]


def loads_toml(text: str, *, source: str = "<string>") -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        at = re.search(r"\(at line (\d+), column \d+\)", str(exc))
        lines = text.splitlines()
        line = lines[int(at.group(1)) - 1].strip() if at and 0 < int(at.group(1)) <= len(lines) else ""
        raise ConfigError(f"{shown(source)} is not valid TOML: {exc}" + (f": {line[:80]}" if line else "")) from None


def load_toml(path) -> dict:
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise ConfigError(f"cannot read experiment file {shown(path)}: {exc.strerror}"
                          + (suggested(path) if isinstance(exc, FileNotFoundError) else "")) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{shown(path)} is not valid TOML: not UTF-8 text") from None
    return loads_toml(text, source=str(path))


def dumps_toml(doc: dict, *, header: str = "") -> str:
    """Write ``{section: {key: value}}`` as TOML text (tomli-w), ``header`` as comment lines.

    Floats are written in their shortest round-trip form, so they read back bit for bit (NaN and
    the infinities too)."""
    head = "".join(f"# {line}\n" for line in header.splitlines()) + ("\n" if header else "")
    return head + tomli_w.dumps(doc)
