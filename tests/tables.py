"""Campaign tables compared as a rerun must reproduce them: every column but those that differ
between two runs of one campaign (dacdr.campaigns.results.VARYING: wall times, workers, threads)."""

import pandas as pd

from dacdr.campaigns.results import VARYING


def same_table(a: pd.DataFrame, b: pd.DataFrame) -> None:
    """``a`` and ``b`` hold the same columns and, outside VARYING, the same values, row for row."""
    cols = [c for c in a.columns if c not in VARYING]
    assert sorted(cols) == sorted(c for c in b.columns if c not in VARYING)
    pd.testing.assert_frame_equal(a[cols].reset_index(drop=True), b[cols].reset_index(drop=True))
