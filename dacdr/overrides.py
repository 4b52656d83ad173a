"""Overrides of an experiment file's keys: ``KEY=VALUE`` with a dotted key and a TOML value.

``dacdr run FILE --set protocol.sigma=0.5 --set 'network.loss={ gilbert_elliott = { p = 0.05, r = 0.3 } }'``
and a campaign's ``[sweep.set]``, ``[sweep.grid]`` and ``[sweep.ranges]`` all go through here: the
value is put into the document at the key (tables made where missing) and the document is then
validated exactly as if the value had been written in the file (an unknown key or a bad value is
the parser's own error, naming the key).
"""

from __future__ import annotations

import copy
import re
import tomllib
from pathlib import Path

from dacdr.errors import ConfigError

__all__ = ["parse_set", "apply_overrides", "check_key", "absolute_class"]

_KEY = re.compile(r"^[A-Za-z0-9_-]+(\.[A-Za-z0-9_-]+)*$")


def check_key(key: str, where: str = "--set") -> list[str]:
    """The parts of a dotted key (``section.key`` or deeper into inline tables)."""
    if not isinstance(key, str) or not _KEY.match(key) or "." not in key:
        raise ConfigError(f"{where}: {key!r} is no dotted key; expected section.key, such as protocol.sigma")
    return key.split(".")


def absolute_class(value, base=None):
    """``"FILE.py:Name"`` with FILE.py made absolute against ``base`` (a folder; None: the working
    directory); anything else as it is."""
    if not isinstance(value, str):
        return value
    where, _, name = value.rpartition(":")
    if not where.endswith(".py"):
        return value
    path = Path(where).expanduser()
    if not path.is_absolute():
        path = (Path(base) if base is not None else Path.cwd()) / path
    return f"{path.resolve()}:{name}"


def parse_set(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` (VALUE in TOML syntax) -> (key, value)."""
    key, eq, value = text.partition("=")
    key, value = key.strip(), value.strip()
    if not eq or not key or not value:
        raise ConfigError(f"--set {text!r} should be KEY=VALUE, such as protocol.sigma=0.5 (the value in TOML syntax)")
    check_key(key)
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"--set {key}={value}: the value is not TOML ({exc}); a string is quoted, as in "
                          "--set 'experiment.plant=\"mujoco\"'") from None
    return key, parsed


def apply_overrides(doc: dict, overrides, where: str = "--set", *, base=None) -> dict:
    """A copy of ``doc`` with each (dotted key, value) of ``overrides`` put in place.

    ``protocol.kind`` and ``protocol.class`` both name the protocol: setting one drops the
    other.  A ``protocol.class`` of the form ``"FILE.py:Name"`` with a relative path is taken from
    ``base``, the folder of the file that names it (the campaign's; the working directory for
    ``--set``, the default), and made absolute."""
    doc = copy.deepcopy(doc)
    for key, value in overrides:
        if key in ("protocol.class", "protocol.kind") and isinstance(doc.get("protocol"), dict):
            doc["protocol"].pop("kind" if key == "protocol.class" else "class", None)
        if key == "protocol.class":
            value = absolute_class(value, base)
        parts = check_key(key, where)
        node = doc
        for depth, part in enumerate(parts[:-1]):
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"{where}: {key} goes into {'.'.join(parts[:depth + 1])}, which is no table "
                                  f"(it holds {nxt!r:.40})")
            node = nxt
        node[parts[-1]] = copy.deepcopy(value)
    return doc
