"""Campaigns of the tests: a small campaign file over protocol.sigma, and campaign tables compared
as a rerun must reproduce them, every column but those that differ between two runs of one
campaign (dacdr.campaigns.results.VARYING: wall times, workers, threads)."""

import textwrap
from pathlib import Path

import pandas as pd

from dacdr.campaigns.results import VARYING


def same_table(a: pd.DataFrame, b: pd.DataFrame) -> None:
    """``a`` and ``b`` hold the same columns and, outside VARYING, the same values, row for row."""
    cols = [c for c in a.columns if c not in VARYING]
    assert sorted(cols) == sorted(c for c in b.columns if c not in VARYING)
    pd.testing.assert_frame_equal(a[cols].reset_index(drop=True), b[cols].reset_index(drop=True))


def sigma_campaign(folder: Path, *, sigmas=(0.0, 0.5, 1.0), seeds=2, duration=1.0) -> Path:
    """``folder/c.toml``: case 2 on linear-sampled for ``duration`` s, a grid over protocol.sigma,
    ``seeds`` replicates each."""
    path = folder / "c.toml"
    path.write_text(textwrap.dedent(f"""\
        [sweep]
        experiment = "paper/case2"
        seed = 0
        seeds = {seeds}
        [sweep.set]
        "experiment.duration" = {duration}
        "experiment.plant" = "linear-sampled"
        [sweep.grid]
        "protocol.sigma" = [{", ".join(map(str, sigmas))}]
        """))
    return path
