"""Files shipped with dacdr: experiment files and MJCF, found the same way whether dacdr
runs from a checkout, an editable install or an installed wheel."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["experiments_dir", "mjcf_dir", "find_experiment", "list_experiments"]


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


def find_experiment(name) -> Path:
    """A path as given when it exists, else the shipped experiment of that name.

    ``paper/case2``, ``paper/case2.toml`` and ``experiments/paper/case2.toml`` all name
    the shipped Case 2 when no such file exists in the current directory.
    """
    p = Path(name)
    if p.exists():
        return p
    rel = p.with_suffix(".toml") if p.suffix != ".toml" else p
    parts = rel.parts[1:] if rel.parts and rel.parts[0] == "experiments" else rel.parts
    cand = experiments_dir().joinpath(*parts) if parts else None
    if cand is not None and cand.is_file():
        return cand
    return p
