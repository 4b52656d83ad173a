"""A campaign's tables: ``points.parquet`` (what will run) and ``results.parquet`` (what ran).

One row per run (point, replicate), in that order: ``run_id``, ``point``, ``replicate``,
``seed``, one column per swept key (named by the key), ``status`` (``ok`` | ``diverged`` |
``failed`` | ``timeout``; empty until the run is done), ``error`` (the one-line error of a
failed or timed-out run, the reason of a diverged one), every scalar of the run's
``summary.json`` (lists such as ``final_alpha`` as their mean and max: ``final_alpha_mean``,
``final_alpha_max``; every scalar state of the protocol so: ``final_d_i_mean``, ...), ``task_wall_s`` and ``worker``.  Both are written under a temporary name
and renamed, so a reader never sees half a table.

One type per column (:func:`typed`): a numeric column is float64 with NaN where a run has no
value (``convergence_time`` of a run that did not converge, every metric of a failed or
pending run), integers stay int64 where every run has one; a text column is text; a flag with
a missing value is pandas' nullable ``boolean``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dacdr.assets import shown
from dacdr.files import replacing

__all__ = ["write_points", "write_results", "table", "typed", "load_campaign", "VARYING", "TEXT"]

#: columns that differ between two runs of the same campaign (timing, placement and the threads
#: a run took, which follow the free cores: dacdr.threads)
VARYING = ("task_wall_s", "worker", "wall_time_s", "integration_wall_time_s", "threads")
#: the text columns that may have no value in any row (every run ok, a built-in protocol): they
#: stay text; any other column without a value is a number that no run has (NaN)
TEXT = ("run_id", "status", "error", "worker", "diverged", "protocol_class")


def _cell(v):
    """A swept value as a table cell: numbers and strings as they are, anything else as JSON."""
    if isinstance(v, bool) or isinstance(v, (int, float, str)):
        return v
    return json.dumps(v, sort_keys=True)


def _write(frame, path: Path) -> None:
    with replacing(path, what="the table") as tmp:
        frame.to_parquet(tmp, index=False)


def write_points(path, campaign, runs) -> None:
    import pandas as pd
    rows = [{"run_id": r.run_id, "point": r.point, "replicate": r.replicate, "seed": r.seed,
             **{k: _cell(r.values[k]) for k in campaign.keys}} for r in runs]
    _write(pd.DataFrame(rows), Path(path))


def _scalars(summary: dict) -> dict:
    out = {}
    for k, v in summary.items():
        if isinstance(v, (bool, int, float, str)) or v is None:
            out[k] = v
        elif k in ("final_alpha", "final_b") and isinstance(v, list) and v:
            out[f"{k}_mean"] = float(np.mean(v))
            out[f"{k}_max"] = float(np.max(v))
        elif k == "final_states" and isinstance(v, dict):      # every scalar state of the protocol
            for name, vals in v.items():
                if name not in ("alpha", "b") and isinstance(vals, list) and vals:
                    out[f"final_{name}_mean"] = float(np.mean(vals))
                    out[f"final_{name}_max"] = float(np.max(vals))
    return out


def table(campaign, runs, records: dict):
    """The results DataFrame of ``runs`` with the ``records`` of those finished."""
    import pandas as pd
    rows = []
    for r in runs:
        rec = records.get(r.run_id)
        row = {"run_id": r.run_id, "point": r.point, "replicate": r.replicate, "seed": r.seed,
               **{k: _cell(r.values[k]) for k in campaign.keys}}
        if rec is None:
            row.update(status=None, error=None)
        else:
            row.update(status=rec["status"], error=rec.get("error"))
            row.update(_scalars(rec.get("summary") or {}))
            row.update(task_wall_s=rec.get("task_wall_s"), worker=rec.get("worker"))
        rows.append(row)
    frame = pd.DataFrame(rows)
    for col in frame.columns:                               # one type per column: missing numbers as NaN
        if frame[col].dtype == object and frame[col].map(lambda v: isinstance(v, str) or v is None).all():
            continue
        if frame[col].dtype == object:
            frame[col] = frame[col].map(lambda v: json.dumps(v) if isinstance(v, (list, dict)) else v)
    return typed(frame)


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def typed(frame):
    """``frame`` with one type per column: numbers as float64 with NaN for a missing value (int64
    where none is missing), text as text, flags with a missing value as ``boolean``; a column
    without any value is text when :data:`TEXT` names it, else float64 (all NaN)."""
    import pandas as pd
    text = frame["run_id"].dtype if "run_id" in frame else object      # the frame's own text type
    for col in frame.columns:
        s = frame[col]
        if s.dtype != object:                   # float64, int64, bool, str: one type already
            continue
        present = s[s.notna()]
        if present.empty:
            frame[col] = s.astype(text) if col in TEXT else s.astype(float)
        elif present.map(_is_number).all():
            frame[col] = pd.to_numeric(s).astype(float)
        elif present.map(lambda v: isinstance(v, (bool, np.bool_))).all():
            frame[col] = s.astype("boolean")
        elif present.map(lambda v: isinstance(v, str)).all():
            frame[col] = s.astype(text)
    return frame


def write_results(path, campaign, runs, records: dict) -> None:
    _write(table(campaign, runs, records), Path(path))


def load_campaign(path):
    """A campaign directory's ``results.parquet`` as a pandas DataFrame, one row per run, one
    type per column (:func:`typed`: ``convergence_time`` float64, NaN where a run did not
    converge)."""
    import pandas as pd

    from dacdr.errors import RunError
    p = Path(path)
    f = p / "results.parquet" if p.is_dir() else p
    if not f.is_file():
        raise RunError(f"no campaign results at {shown(f)}")
    return typed(pd.read_parquet(f))
