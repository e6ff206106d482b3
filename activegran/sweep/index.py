"""A point's run file, checked (:func:`inspect_run_file`), and ``DIR/index.csv``, one row per done point."""

from __future__ import annotations

import csv
import itertools
import json
import os
from pathlib import Path

import numpy as np

from ..errors import one_line
from .spec import Point

HISTOGRAM = "dz_hist"


def _required_columns() -> tuple[str, ...]:
    from ..analysis.report import REQUIRED_COLUMNS

    return tuple(REQUIRED_COLUMNS)


def inspect_run_file(path, expected_toml: str | None = None) -> tuple[dict | None, str | None]:
    """``(summary, None)`` when ``path`` is a finished point, else ``(None, why not)``."""
    from ..io import RunFileError, open_run

    try:
        with open_run(path) as f:
            status = f.attrs.get("status", "unknown")
            status = status.decode() if isinstance(status, bytes) else str(status)
            if status != "complete":
                return None, f"has status {status!r}, not 'complete' (killed or failed run)"
            if expected_toml is not None:
                why = _config_differs(f, expected_toml)
                if why is not None:
                    return None, why
            if "summary" not in f:
                return None, "has no summary"
            summary = {k: f["summary"][k][()] for k in f["summary"]}
    except RunFileError as exc:
        return None, one_line(str(exc)).replace(f"{path} ", "", 1)
    except Exception as exc:  # noqa: BLE001 - h5py raises many kinds on damaged files
        return None, f"is unreadable ({one_line(exc)})"
    wanted = (*_required_columns(), HISTOGRAM)
    missing = [k for k in wanted if k not in summary]
    if missing:
        return None, f"has a summary without {', '.join(missing)}"
    from ..analysis.report import MAY_BE_UNDETERMINED

    bad = []
    for k in (k for k in wanted if k not in MAY_BE_UNDETERMINED):
        try:
            if not np.all(np.isfinite(np.asarray(summary[k], dtype=float))):
                bad.append(k)
        except (TypeError, ValueError):
            bad.append(k)
    if bad:
        return None, f"has non-finite {', '.join(bad)} in its summary"
    return summary, None


def stored_config(f) -> tuple[str, int]:
    """The config TOML text and model version a run file (open) was written with (files
    of before ``config.MODEL_VERSION`` was recorded: version 1)."""
    text = f["parameters/config"][()]
    text = text.decode(errors="replace") if isinstance(text, bytes) else str(text)
    return text, int(f["parameters"].attrs.get("model_version", 1))


def _config_differs(f, expected_toml: str) -> str | None:
    """Why the run file ``f`` does not hold the point of ``expected_toml``, or None: the same
    physics (:func:`~activegran.sweep.spec.physics_text`: values that differ from this
    activegran's defaults, model version), however many keys its activegran had."""
    import tomllib

    from .. import config as cfgmod
    from .spec import physics_text

    text, version = stored_config(f)
    if version != cfgmod.MODEL_VERSION:
        return (f"was written by model version {version}, not this activegran's "
                f"{cfgmod.MODEL_VERSION}")
    try:
        stored = cfgmod.from_dict(tomllib.loads(text))
    except ValueError as exc:   # TOMLDecodeError, ConfigError: a key this activegran lacks
        return f"holds a config this activegran cannot read ({one_line(exc)})"
    if physics_text(stored) != physics_text(cfgmod.from_dict(tomllib.loads(expected_toml))):
        return "holds another config than its name says"
    return None


def _set_aside(path: Path, tag: str, name: str | None = None) -> Path:
    """Rename ``path`` to ``<name>.<tag>-<n>`` (name: path's own) with the first free n."""
    name = name or path.name
    for n in itertools.count(1):
        target = path.with_name(f"{name}.{tag}-{n}")
        if not target.exists():
            os.replace(path, target)
            return target
    raise AssertionError  # pragma: no cover


def index_row(point: Point, summary: dict) -> dict:
    """One index.csv row: ids, seed, every scalar of the summary, dz_hist as JSON."""
    row = {"point_id": point.id, "seed": point.config.system.seed}
    for k in sorted(summary):
        v = np.asarray(summary[k])
        if k == HISTOGRAM:
            continue
        if v.ndim == 0 and v.dtype.kind == "b":
            row[k] = int(v.item())   # the verdicts: 0 or 1
        elif v.ndim == 0 and v.dtype.kind in "fiu":
            row[k] = v.item()
        elif v.ndim == 0 and k.endswith("_note"):
            row[k] = str(v.item().decode() if isinstance(v.item(), bytes) else v.item())
    hist = np.asarray(summary[HISTOGRAM]).ravel()
    row[HISTOGRAM] = json.dumps(hist.astype(int).tolist() if hist.dtype.kind in "iub"
                                else hist.astype(float).tolist())
    row["file"] = f"points/{point.file_name}"
    return row


def _cell(v) -> str:
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_index(path, rows: list[dict]):
    """Write rows atomically (``index.csv.tmp`` then rename), fixed column order."""
    path = Path(path)
    required = _required_columns()
    rest = sorted({k for r in rows for k in r} - set(required)
                  - {"point_id", "seed", HISTOGRAM, "file"})
    columns = ["point_id", "seed", *required, *rest, HISTOGRAM, "file"]
    rows = sorted(rows, key=lambda r: (r["inertial_number"], r["activity"], r["seed"],
                                       r["point_id"]))
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            w.writerow([_cell(r.get(c, "")) for c in columns])
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
