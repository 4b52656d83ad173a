"""Readers of TOML values for the experiment file: each checks a key's type and range and
names the key, expected vs got, in its :class:`~dacdr.errors.ConfigError`."""

from __future__ import annotations

import math

import numpy as np

from dacdr.errors import ConfigError

__all__ = ["type_name", "check_sizes", "check_keys", "names_unknown_key", "is_number", "is_integer", "number", "integer", "string", "boolean", "array"]


def check_keys(table: dict, known, where: str, *, owner: str = "", header: bool = True) -> None:
    """ConfigError ``unknown key WHERE.KEY (known keys of [WHERE]: ...)`` for the first key of
    ``table`` (in sorted order) that is not in ``known``; ``owner``, said after the key instead of
    that list, says what the table takes (the protocol that does not declare the key, and what it
    declares), ``header=False`` for a table that is no ``[section]`` of the file (an inline or
    array table): ``(known keys: ...)``."""
    unknown = sorted(set(table) - set(known))
    if unknown:
        of = f" of [{where}]" if header else ""
        said = owner or f" (known keys{of}: {', '.join(sorted(known))})"
        hint = did_you_mean(unknown[0], known, where + ".")
        raise ConfigError(f"unknown key {where}.{unknown[0]}" + said.replace(" (", f" ({hint}", 1))


def did_you_mean(name: str, known, prefix: str = "") -> str:
    """``"did you mean PREFIXNAME? "`` for the one of ``known`` closest to a misspelt ``name``, or
    an empty string where none is close."""
    import difflib
    close = difflib.get_close_matches(str(name), sorted(map(str, known)), n=1, cutoff=0.75)
    return f"did you mean {prefix}{close[0]}? " if close else ""


def names_unknown_key(exc, key: str) -> bool:
    """Whether the error ``exc`` is :func:`check_keys`'s refusal of the dotted ``key`` itself."""
    return f"{exc} ".startswith(f"unknown key {key} ")


#: the largest integer a file may give (TOML's are 64-bit; a --set value's are not)
MAX_INT = 2 ** 63 - 1


def check_sizes(doc, where: str = "") -> None:
    """ConfigError naming the first integer of ``doc`` (nested tables and lists) beyond 64 bits,
    which no float holds exactly and some not at all."""
    if isinstance(doc, dict):
        items = ((f"{where}.{k}" if where else str(k), v) for k, v in doc.items())
    elif isinstance(doc, list):
        items = ((f"{where}[{i}]", v) for i, v in enumerate(doc))
    else:
        return
    for here, v in items:
        if isinstance(v, int) and not isinstance(v, bool) and abs(v) > MAX_INT:
            raise ConfigError(f"{here} should fit in 64 bits: got an integer of {len(str(abs(v)))} digits")
        if isinstance(v, (dict, list)):
            check_sizes(v, here)


def is_number(v) -> bool:
    """A number of a file or an argument: an int or a float (numpy's too), not a boolean (which
    Python counts as an int)."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def is_integer(v) -> bool:
    """An int (numpy's too), not a boolean."""
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def type_name(v) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
            dict: "a table"}.get(type(v), type(v).__name__)


def number(tbl, key, where, default=None, *, positive=False, nonneg=False, required=False):
    if key not in tbl:
        if required:
            raise ConfigError(f"{where}.{key} is missing")
        return default
    v = tbl[key]
    if not is_number(v):
        raise ConfigError(f"{where}.{key} should be a number: got {type_name(v)} ({v!r:.60})")
    v = float(v)
    if not math.isfinite(v):
        raise ConfigError(f"{where}.{key} should be finite: got {v}")
    if positive and not v > 0:
        raise ConfigError(f"{where}.{key} should be > 0: got {v}")
    if nonneg and v < 0:
        raise ConfigError(f"{where}.{key} should be >= 0: got {v}")
    return v


def integer(tbl, key, where, default=None, *, nonneg=False):
    if key not in tbl:
        return default
    v = tbl[key]
    if not is_integer(v):
        raise ConfigError(f"{where}.{key} should be an integer: got {type_name(v)} ({v!r:.60})")
    if nonneg and v < 0:
        raise ConfigError(f"{where}.{key} should be >= 0: got {v}")
    return v


def string(tbl, key, where, default=None, *, choices=None):
    if key not in tbl:
        return default
    v = tbl[key]
    if not isinstance(v, str):
        raise ConfigError(f"{where}.{key} should be a string: got {type_name(v)} ({v!r:.60})")
    if choices is not None and v not in choices:
        raise ConfigError(f"{where}.{key} should be one of {', '.join(repr(c) for c in choices)}: got {v!r}")
    return v


def boolean(tbl, key, where, default):
    if key not in tbl:
        return default
    v = tbl[key]
    if not isinstance(v, bool):
        raise ConfigError(f"{where}.{key} should be true or false: got {type_name(v)} ({v!r:.60})")
    return v


def _ragged(v, key: str) -> str:
    """Where the nested lists ``v`` first stop being a block: ``": KEY[i] has a entries where
    KEY[0] has b"`` (a number counted as no list), or an empty string."""
    def size(x):
        return f"{len(x)} entr{'y' if len(x) == 1 else 'ies'}" if isinstance(x, list) else "a number"

    def walk(x, at):
        if not isinstance(x, list) or not x:
            return ""
        first = x[0]
        for i, y in enumerate(x[1:], 1):
            if isinstance(y, list) != isinstance(first, list) or (isinstance(y, list) and len(y) != len(first)):
                name = key + "".join(f"[{j}]" for j in at)
                return f": {name}[{i}] has {size(y)} where {name}[0] has {size(first)}"
        for i, y in enumerate(x):
            found = walk(y, at + (i,))
            if found:
                return found
        return ""
    return walk(v, ())


def array(v, key, *, shape=None, ndim=None, what: str = ""):
    """Numeric array from nested lists, with the shape checked (None entries = any); ``what``: what
    the array is, said where its number of dimensions is wrong."""
    def bad_leaf(x, at):
        """The index path of the first entry that is not a number, or None."""
        if isinstance(x, list):
            for i, y in enumerate(x):
                found = bad_leaf(y, at + (i,))
                if found is not None:
                    return found
            return None
        return None if is_number(x) else (at, x)
    if not isinstance(v, list):
        raise ConfigError(f"{key} should be a list of numbers (nested lists for matrices): got {v!r:.80}")
    bad = bad_leaf(v, ())
    if bad is not None:
        at, x = bad
        raise ConfigError(f"{key}{''.join(f'[{i}]' for i in at)} should be a number: got {x!r:.60}")
    try:
        a = np.array(v, dtype=float)
    except ValueError:
        raise ConfigError(f"{key} has rows of unequal length{_ragged(v, key)}"
                          f"{f' ({what})' if what else ''}") from None
    if ndim is not None and a.ndim != ndim:
        raise ConfigError(f"{key} should be {ndim}-dimensional{f' ({what})' if what else ''}; got an array of shape "
                          f"{a.shape}")
    if shape is not None:
        if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
            want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
            raise ConfigError(f"{key} has the wrong shape; expected {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{key} has non-finite entries")
    return a
