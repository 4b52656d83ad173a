"""Files shipped with dacdr: experiment files and MJCF, found the same way whether dacdr
runs from a checkout, an editable install or an installed wheel; and how a path is shown to
a person (:func:`shown`: a shipped file by its shipped name, never the installed copy's
absolute path)."""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

__all__ = ["experiments_dir", "mjcf_dir", "find_experiment", "list_experiments", "Shipped", "shipped",
           "is_campaign", "description", "shipped_name", "shown", "shown_class"]


def _asset_dir(package: str, folder: str) -> Path:
    # installed (wheel or editable): the subpackage; run from a source checkout without
    # installing (e.g. the checkout first on sys.path): the folder beside dacdr/
    try:
        return Path(str(resources.files(package)))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parent.parent / folder


def experiments_dir() -> Path:
    """Folder of the shipped experiment files (``experiments/`` of the checkout)."""
    return _asset_dir("dacdr.experiments", "experiments")


def mjcf_dir() -> Path:
    """Folder of the shipped MJCF models (``mjcf/`` of the checkout)."""
    return _asset_dir("dacdr.mjcf", "mjcf")


def list_experiments() -> list[str]:
    """Names of the shipped experiments, e.g. ``paper/case2``."""
    root = experiments_dir()
    return sorted(str(p.relative_to(root).with_suffix("")) for p in root.rglob("*.toml"))


@dataclass(frozen=True)
class Shipped:
    """A shipped experiment or campaign file."""

    name: str           # what ``dacdr run`` / ``dacdr sweep`` take: ``paper/case2``
    kind: str           # "experiment" or "campaign"
    description: str    # the first line of the file's leading comment


def is_campaign(doc: dict) -> bool:
    """A TOML document is a campaign file when it has a ``[sweep]`` table (``dacdr sweep``);
    else it is an experiment file (``dacdr run``)."""
    return isinstance(doc.get("sweep"), dict)


def description(path) -> str:
    """The first line of a TOML file's leading ``#`` comment, without a closing ``.`` or ``:``
    ("" where the file starts with no comment)."""
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        text = line.strip()
        if not text:
            continue
        if not text.startswith("#"):
            return ""
        text = text.lstrip("#").strip()
        if text:
            return text.rstrip(".:").rstrip()
    return ""


def shipped() -> list[Shipped]:
    """Every shipped experiment and campaign file, by name."""
    root = experiments_dir()
    out = []
    for name in list_experiments():
        path = root / (name + ".toml")
        kind = "campaign" if is_campaign(tomllib.loads(path.read_text(encoding="utf-8"))) else "experiment"
        out.append(Shipped(name, kind, description(path)))
    return out


def shipped_name(path) -> str | None:
    """The name of a shipped file (``paper/case2`` for an experiment or campaign file,
    ``literature/li2015.py`` for another), None for a path outside the shipped experiments."""
    try:
        rel = Path(os.path.realpath(path)).relative_to(os.path.realpath(experiments_dir()))
    except ValueError:
        return None
    if not rel.parts:
        return None
    return rel.with_suffix("").as_posix() if rel.suffix == ".toml" else rel.as_posix()


def shown(path) -> str:
    """``path`` as printed for a person: a relative path as given; a shipped file by its
    shipped name (``paper/case2``); an absolute path under the working directory relative to
    it; any other as given.  Never the absolute path of the installed package's files."""
    p = Path(path)
    if not p.is_absolute():
        return str(path)
    name = shipped_name(p)
    if name is not None:
        return name
    try:
        return str(p.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def shown_class(spec) -> str:
    """A protocol's ``"FILE.py:Name"`` with FILE shown as :func:`shown` does
    (``literature/li2015.py:Li2015``); ``"module:Name"`` as it is."""
    if not isinstance(spec, str):
        return spec
    where, _, name = spec.rpartition(":")
    return f"{shown(where)}:{name}" if where.endswith(".py") else spec


def suggested(name) -> str:
    """What to say after "no such file" for ``name``: the shipped experiment it is closest to, where
    one is close (a misspelt ``paper/case_2``), and where the list is."""
    import difflib
    p = Path(str(name))
    if p.suffix not in ("", ".toml") and p.with_suffix(".toml").is_file():    # case2.tom beside case2.toml
        return f" (did you mean {p.with_suffix('.toml')}?)"
    stem = p.with_suffix("").as_posix() if str(name).endswith(".toml") else str(name)
    stem = stem[len("experiments/"):] if stem.startswith("experiments/") else stem
    close = difflib.get_close_matches(stem, list_experiments(), n=1, cutoff=0.75)
    return (f" (did you mean {close[0]}? " if close else " (") + "dacdr experiments lists the shipped ones)"


def find_experiment(name) -> Path:
    """A path as given when it exists, else the shipped experiment of that name.

    ``paper/case2``, ``paper/case2.toml`` and ``experiments/paper/case2.toml`` all name
    the shipped Case 2 when no such file exists in the current directory; a name without its
    ``.toml`` is a file here first (``experiments/paper/case2`` is this folder's copy where it has
    one).  A name with another ending (``case2.tom``) is no shipped experiment: it is returned as
    given, for the reader to say that it cannot be read, never the shipped file in its place.
    """
    p = Path(name)
    if p.exists():
        return p
    if p.suffix not in ("", ".toml"):
        return p
    rel = p.with_suffix(".toml") if p.suffix != ".toml" else p
    if rel.is_file():                                   # this folder's file, named without its ending
        return rel
    parts = rel.parts[1:] if rel.parts and rel.parts[0] == "experiments" else rel.parts
    cand = experiments_dir().joinpath(*parts) if parts else None
    if cand is not None and cand.is_file():
        return cand
    return p
