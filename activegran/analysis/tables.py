"""The sweep index as a table, and its series (docs/model.md section 7).

The sweep index is a mapping of column name to a 1-D numpy array, one row per
simulated ``(I, A)`` point (see :func:`activegran.analysis.report.load_index`).

Pure numpy: no Taichi here.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

Table = Mapping[str, np.ndarray]


def _keys(values: np.ndarray, decimals: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Group float values that differ only by round-off (CSV round trips)."""
    return np.unique(np.round(np.asarray(values, float), decimals), return_inverse=True)


def by_activity(index: Table) -> list[tuple[float, dict[str, np.ndarray]]]:
    """One series per activity ``A`` (ascending), each sorted by inertial number.

    Rows with a non-finite ``A`` or a non-positive / non-finite ``I`` are left out.
    """
    activity = np.asarray(index["activity"], float)
    inertial = np.asarray(index["inertial_number"], float)
    good = np.isfinite(activity) & np.isfinite(inertial) & (inertial > 0)
    rows_all = np.flatnonzero(good)
    if rows_all.size == 0:
        return []
    uniq, inverse = _keys(activity[rows_all])
    out = []
    for k, value in enumerate(uniq):
        rows = rows_all[inverse == k]
        rows = rows[np.argsort(inertial[rows], kind="stable")]
        out.append((float(value), {name: np.asarray(col)[rows] for name, col in index.items()}))
    return out


def by_inertial_number(index: Table) -> list[tuple[float, dict[str, np.ndarray]]]:
    """One series per inertial number ``I`` (ascending), each sorted by activity."""
    activity = np.asarray(index["activity"], float)
    inertial = np.asarray(index["inertial_number"], float)
    rows_all = np.flatnonzero(np.isfinite(activity) & np.isfinite(inertial) & (inertial > 0))
    if rows_all.size == 0:
        return []
    uniq, inverse = _keys(np.log(inertial[rows_all]), decimals=8)
    out = []
    for k in range(uniq.size):
        rows = rows_all[inverse == k]
        rows = rows[np.argsort(activity[rows], kind="stable")]
        out.append((float(np.exp(uniq[k])),
                    {name: np.asarray(col)[rows] for name, col in index.items()}))
    return out


def quasi_static(index: Table) -> dict[str, np.ndarray]:
    """The quasi-static limit: for each activity the row with the smallest ``I`` (docs/model.md 7)."""
    series = by_activity(index)
    if not series:
        return {name: np.asarray(col)[:0] for name, col in index.items()}
    return {name: np.stack([s[name][0] for _, s in series]) for name in index}


def column(table: Table, name: str) -> np.ndarray:
    """A float column, or NaNs of the right length when the table lacks it."""
    n = len(next(iter(table.values()))) if table else 0
    return np.asarray(table[name], float) if name in table else np.full(n, np.nan)


def at_smallest_inertial_number(index: Table) -> tuple[float, dict[str, np.ndarray]]:
    """``(I, rows)``: the smallest inertial number of the table and its rows (one per
    activity run there, sorted by activity); ``(nan, empty)`` for an empty table."""
    series = by_inertial_number(index)
    if not series:
        return float("nan"), {name: np.asarray(col)[:0] for name, col in index.items()}
    return series[0]
