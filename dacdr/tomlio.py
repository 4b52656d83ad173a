"""Read and write the TOML subset used by experiment files.

Reading uses the standard library's ``tomllib``.  Writing is done here (Python has
no TOML writer in the standard library) for the shapes a resolved configuration
holds: tables of scalars, strings, booleans and nested lists of numbers.  Floats are
written with ``repr`` so that they read back bit for bit.
"""

from __future__ import annotations

import math
import tomllib

from dacdr.errors import ConfigError

__all__ = ["load_toml", "loads_toml", "dumps_toml"]


def loads_toml(text: str, *, source: str = "<string>") -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source} is not valid TOML: {exc}") from None


def load_toml(path) -> dict:
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise ConfigError(f"cannot read experiment file {path}: {exc.strerror}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path} is not valid TOML: not UTF-8 text") from None
    return loads_toml(text, source=str(path))


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        r = repr(v)
        return r if any(ch in r for ch in ".eEn") else r + ".0"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps_toml(doc: dict, *, header: str = "") -> str:
    """Write ``{section: {key: value}}`` as TOML text."""
    lines = [f"# {line}" for line in header.splitlines()] if header else []
    for section, table in doc.items():
        if lines:
            lines.append("")
        lines.append(f"[{section}]")
        for key, val in table.items():
            lines.append(f"{key} = {_value(val)}")
    return "\n".join(lines) + "\n"
