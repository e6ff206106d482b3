"""The sweep index (docs/model.md 6): its columns, and :func:`load_index` reading and validating it.

Pure numpy: no Taichi here.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

# Columns of the sweep index (docs/model.md 6); each of ERROR_COLUMNS has a ``NAME_err`` companion.
ERROR_COLUMNS = ("mu", "phi", "coordination", "sliding_fraction", "delta_z", "delta_sigma",
                 "frac_dz2")
# orientation statistics (docs/model.md 6): e-x axis and e-v angle [deg], NaN when undetermined
# (amplitude not above the noise floor), their raw values, amplitudes and floors
ORIENTATION_COLUMNS = ("axis_ex", "axis_ex_err", "axis_ex_raw", "amp_ex", "amp_ex_floor",
                       "angle_ev", "angle_ev_err", "angle_ev_raw", "amp_ev", "amp_ev_floor")
MAY_BE_UNDETERMINED = ("axis_ex", "axis_ex_err", "angle_ev", "angle_ev_err")
REQUIRED_COLUMNS = (("inertial_number", "activity") + ERROR_COLUMNS
                    + tuple(f"{c}_err" for c in ERROR_COLUMNS)
                    + ORIENTATION_COLUMNS + ("strain_averaged",))
HISTOGRAM_COLUMN = "dz_hist"  # per-grain delta_Z counts over bin edges -3..3 (JSON list in CSV)
HISTOGRAM_RANGE = (-3.0, 3.0)
MIN_STRAIN = 100.0  # docs/model.md 6: average over a strain of at least 100


# --------------------------------------------------------------------------- loading


def load_index(path_or_dict) -> dict[str, np.ndarray]:
    """The sweep index as a dict of numpy arrays, validated.

    Accepts a mapping of columns, a CSV file with a header, or a directory holding
    ``index.csv`` (what the sweep runner writes). Every column of ``REQUIRED_COLUMNS``
    must be present and numeric (empty cells read as NaN); ``dz_hist``, when present,
    becomes an ``(n_rows, n_bins)`` float array (NaN rows where empty). Other columns
    are kept, as floats when they all parse, else as strings.
    Raises ValueError with a one-line message naming the offending column.
    """
    if isinstance(path_or_dict, Mapping):
        source = "index"
        raw = {str(k): v for k, v in path_or_dict.items()}
    else:
        path = Path(path_or_dict)
        if path.is_dir():
            path = path / "index.csv"
        source = str(path)
        try:
            with open(path, newline="") as fh:
                reader = csv.DictReader(fh)
                if reader.fieldnames is None:
                    raise ValueError(f"{source}: empty file, no header")
                rows = list(reader)
        except (UnicodeDecodeError, csv.Error) as exc:
            detail = " ".join(str(exc).split())
            raise ValueError(f"{source} is not a CSV index written by activegran sweep ({detail}): "
                             "re-run the sweep to rewrite it") from None
        except OSError as exc:
            raise ValueError(f"{source} cannot be read: {exc.strerror or exc}") from None
        raw = {name.strip(): [r[name] for r in rows] for name in reader.fieldnames}
    for name in REQUIRED_COLUMNS:
        if name not in raw and name not in ORIENTATION_COLUMNS:
            raise ValueError(f"{source}: missing column '{name}'")
    n = len(raw["inertial_number"])
    table: dict[str, np.ndarray] = {}
    for name, values in raw.items():
        if name == HISTOGRAM_COLUMN:
            table[name] = _histograms(values, source)
        elif name in REQUIRED_COLUMNS:
            table[name] = _floats(values, name, source)
        else:
            try:
                table[name] = _floats(values, name, source)
            except ValueError:
                table[name] = np.asarray(values, dtype=str)
        if len(table[name]) != n:
            raise ValueError(f"{source}: column '{name}' has {len(table[name])} rows, "
                             f"expected {n}")
    return table


def index_csv(source) -> Path:
    """The index file a source names: a sweep directory (its ``index.csv``) or the CSV."""
    path = Path(source)
    return path / "index.csv" if path.is_dir() else path


def join_indexes(sources) -> tuple[dict[str, np.ndarray], Path]:
    """Several sweep indexes read as one (:func:`load_index` each), and the folder their run
    files are named from: their folders' common one, each row's ``file`` rewritten relative to
    it. A column one index lacks is NaN (or "") in its rows; a point (``point_id``) in two of
    them is an error, with the sweeps named."""
    paths = [index_csv(s) for s in sources]
    tables = [load_index(p) for p in paths]
    folders = [p.resolve().parent for p in paths]
    base = Path(os.path.commonpath(folders))
    seen: dict[str, Path] = {}
    for path, table in zip(paths, tables):
        for pid in table.get("point_id", ()):
            if str(pid) in seen:
                raise ValueError(f"point {pid} is in both {seen[str(pid)]} and {path}: "
                                 "give each sweep once")
            seen[str(pid)] = path
    for folder, table in zip(folders, tables):
        if "file" in table and table["file"].dtype.kind in "US":   # (all empty: NaN floats)
            table["file"] = np.asarray([os.path.relpath(folder / str(f), base) if str(f) else ""
                                        for f in table["file"]], dtype=str)
    names = list(dict.fromkeys(n for t in tables for n in t))
    joined: dict[str, np.ndarray] = {}
    for name in names:
        parts = []
        for table in tables:
            rows = len(table["inertial_number"])
            if name in table:
                parts.append(table[name])
                continue
            like = next(t[name] for t in tables if name in t)
            if like.dtype.kind in "US":
                parts.append(np.full(rows, "", dtype=str))
            else:
                parts.append(np.full((rows,) + like.shape[1:], np.nan))
        if len({p.shape[1:] for p in parts}) > 1:
            raise ValueError(f"column '{name}' has different widths in {', '.join(map(str, paths))}")
        kinds = {p.dtype.kind for p in parts}
        joined[name] = (np.concatenate([p.astype(str) for p in parts]) if kinds & {"U", "S"}
                        else np.concatenate(parts))
    return joined, base


def _floats(values, name: str, source: str) -> np.ndarray:
    if isinstance(values, np.ndarray) and values.dtype.kind in "fiub":
        return values.astype(float)
    out = np.empty(len(values))
    for k, v in enumerate(values):
        if isinstance(v, str) and v.strip() == "":
            out[k] = np.nan
            continue
        try:
            out[k] = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{source}: column '{name}' row {k}: non-numeric value {v!r}") \
                from None
    return out


def _histograms(values, source: str) -> np.ndarray:
    if isinstance(values, np.ndarray) and values.ndim == 2:
        return values.astype(float)
    rows = []
    for k, v in enumerate(values):
        if isinstance(v, str):
            v = v.strip()
            try:
                v = json.loads(v) if v else None
            except json.JSONDecodeError:
                raise ValueError(f"{source}: column '{HISTOGRAM_COLUMN}' row {k}: "
                                 "not a JSON list") from None
        try:
            rows.append(None if v is None else np.asarray(v, float).ravel())
        except (TypeError, ValueError):
            raise ValueError(f"{source}: column '{HISTOGRAM_COLUMN}' row {k}: "
                             "not a list of numbers") from None
    lengths = {r.size for r in rows if r is not None}
    if len(lengths) > 1:
        raise ValueError(f"{source}: column '{HISTOGRAM_COLUMN}' has rows of different "
                         f"lengths {sorted(lengths)}")
    n_bins = lengths.pop() if lengths else 0
    return np.array([np.full(n_bins, np.nan) if r is None else r for r in rows]).reshape(
        len(rows), n_bins)
