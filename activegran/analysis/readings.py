"""Settings of the model changed one at a time from the defaults, and what each does to the
rheology: the table of ``scripts/sweeps/viscosity.toml`` (docs/validation.md, row 4 and the
readings section; ``python scripts/viscosity_table.py DIR``).

Each point of a sweep changes at most one of ``keys`` from the defaults (read from its run
file's config: :func:`label`).  A reading's row at one inertial number averages its seeds
that are steady and homogeneous (the index's verdicts; a point without verdicts is kept),
each quantity's error the combined block error of the seeds ``sqrt(sum err^2) / n``; the seeds
left out are named.  Per row: the Newtonian coefficient ``a = mu / I`` at the activities
above the transition (:data:`FLUID`), ``mu`` at :data:`MIDDLE` and at every activity (where
``mu`` falls, the transition), and ``phi``, ``delta_Z`` and the study's ``delta_sigma =
sigma_xx / P - 1`` at :data:`MIDDLE`; each with ``z = (x - x_defaults) / sqrt(err^2 +
err_defaults^2)`` against the defaults' row at the same inertial number.
"""

from __future__ import annotations

import csv
import math
import tomllib
from pathlib import Path

# the settings scripts/sweeps/viscosity.toml changes, one at a time
KEYS = ("contact.stiffness", "system.aspect", "contact.restitution", "contact.friction")
DEFAULTS = "defaults"
FLUID = 0.8          # the activity of the Newtonian coefficient (above the transition)
MIDDLE = 0.5         # the activity of the table's single-activity columns
QUANTITIES = ("mu", "phi", "delta_z", "delta_sigma")


def label(config: dict, keys=KEYS) -> str:
    """What a config (a parsed TOML) changes from the defaults among ``keys``, ``key =
    value, ...``, or :data:`DEFAULTS`."""
    from activegran import config as cfgmod

    default = cfgmod.load()
    changed = []
    for key in keys:
        section, name = key.split(".")
        value = config.get(section, {}).get(name, getattr(getattr(default, section), name))
        if value != getattr(getattr(default, section), name):
            text = (str(value).lower() if isinstance(value, bool) else
                    f"{value:g}" if isinstance(value, float) else str(value))
            changed.append(f"{key} = {text}")
    return ", ".join(changed) or DEFAULTS


def write_table(sweep: Path, output: Path, text: str, points: int, command: str):
    """``output``/index.csv (the sweep's) and ``output``/table.md (``text`` and how it was
    made)."""
    import shutil

    output.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(Path(sweep) / "index.csv", output / "index.csv")
    (output / "table.md").write_text(f"{text}\n\n{points} points done; made by `{command}`\n")


def passes(text) -> bool:
    """An index verdict cell: 1/0, True/False; empty (no verdicts, kept unchecked): True."""
    t = str(text).strip().lower()
    return t in ("", "1", "1.0", "true", "nan")


def read_points(directory: Path, keys=KEYS, config_of=None) -> list[dict]:
    """The points of a sweep directory (its index.csv and run files): reading, inertial
    number, activity, seed, whether steady and homogeneous, and :data:`QUANTITIES` with
    errors.  ``config_of(path)``: the config text of a run file (default: read from it)."""
    from activegran.io import read_config_text

    config_of = config_of or read_config_text
    index = Path(directory) / "index.csv"
    if not index.is_file():
        raise FileNotFoundError(f"{index} not found: run 'activegran sweep "
                                f"scripts/sweeps/viscosity.toml {directory}' first")
    points = []
    with index.open() as fh:
        for row in csv.DictReader(fh):
            p = dict(reading=label(tomllib.loads(config_of(Path(directory) / row["file"])), keys),
                     inertial_number=float(row["inertial_number"]),
                     activity=float(row["activity"]), seed=int(float(row.get("seed", 1))),
                     steady=passes(row.get("stationary", "")) and
                     passes(row.get("homogeneous", "")))
            for q in QUANTITIES:
                p[q], p[q + "_err"] = float(row.get(q, "nan")), float(row.get(q + "_err", "nan"))
            points.append(p)
    return points


def failed_points(directory: Path, keys=KEYS) -> list[dict]:
    """The sweep's runs that failed (``points/<id>.h5.failed-<n>``, kept by the sweep), one per
    point, its latest attempt: reading, inertial number, activity, seed, the strain it reached,
    how many attempts failed and the run's one-line reason."""
    from activegran.io import RunFileError, as_str, open_run

    latest = {}
    for path in sorted(Path(directory, "points").glob("*.h5.failed-*")):
        name, _, n = path.name.rpartition(".failed-")
        if n.isdigit() and int(n) >= latest.get(name, (0, None))[0]:
            latest[name] = (int(n), path)
    out = []
    for name, (attempts, path) in sorted(latest.items()):
        try:
            with open_run(path) as f:
                config = tomllib.loads(str(as_str(f["parameters/config"][()])))
                reason = str(f.attrs.get("failure", "")) or "no reason recorded"
                strain = f["observables"]["strain/value"]
                reached = float(strain[-1]) if strain.shape[0] else 0.0
        except (RunFileError, OSError, KeyError, tomllib.TOMLDecodeError) as exc:
            out.append(dict(point=name, reading="?", inertial_number=math.nan,
                            activity=math.nan, seed=0, strain=math.nan, attempts=attempts,
                            reason=f"unreadable: {exc}"))
            continue
        flow = config.get("flow", {})
        out.append(dict(point=name, reading=label(config, keys),
                        inertial_number=float(flow.get("inertial_number", math.nan)),
                        activity=float(flow.get("activity", math.nan)),
                        seed=int(config.get("system", {}).get("seed", 1)), strain=reached,
                        attempts=attempts, reason=reason))
    return out


def failed_markdown(failed: list[dict]) -> str:
    """The failed runs as a markdown table ("" when none)."""
    if not failed:
        return ""
    lines = ["Runs that failed (not in the table; their files kept as `points/<id>.h5.failed-<n>`):",
             "", "| reading | I | A | seed | strain reached | attempts | reason |",
             "|---|---|---|---|---|---|---|"]
    for r in failed:
        lines.append(f"| {r['reading']} | {r['inertial_number']:g} | {r['activity']:g} | "
                     f"{r['seed']} | {r['strain']:.3g} | {r['attempts']} | {r['reason']} |")
    return "\n".join(lines)


def combine(points: list[dict]) -> dict:
    """``{(reading, I, A): cell}``: each quantity averaged over the steady seeds with the
    combined error; ``seeds`` used, ``left_out`` the seeds that were not steady and
    homogeneous (a cell whose every seed was left out has NaN values)."""
    cells: dict = {}
    for p in points:
        cells.setdefault((p["reading"], p["inertial_number"], p["activity"]), []).append(p)
    out = {}
    for key, group in cells.items():
        used = [p for p in group if p["steady"]]
        cell = dict(seeds=sorted(p["seed"] for p in used),
                    left_out=sorted(p["seed"] for p in group if not p["steady"]))
        for q in QUANTITIES:
            n = len(used)
            cell[q] = sum(p[q] for p in used) / n if n else math.nan
            cell[q + "_err"] = math.sqrt(sum(p[q + "_err"] ** 2 for p in used)) / n if n else math.nan
        out[key] = cell
    return out


def rows(cells: dict) -> list[dict]:
    """One row per (reading, I): the Newtonian ``a`` at :data:`FLUID`, ``mu`` at every
    activity, and :data:`QUANTITIES` at :data:`MIDDLE`, with their z against the defaults."""
    nan = math.nan
    out = []
    order = lambda k: (-k[1], k[0] != DEFAULTS, k[0])   # noqa: E731 (I down, defaults first)
    for reading, inertial in sorted({(r, i) for r, i, _ in cells}, key=order):
        mine = {a: c for (r, i, a), c in cells.items() if r == reading and i == inertial}
        fluid, mid = mine.get(FLUID, {}), mine.get(MIDDLE, {})
        row = dict(reading=reading, inertial_number=inertial,
                   a=fluid.get("mu", nan) / inertial, a_err=fluid.get("mu_err", nan) / inertial,
                   mu_by_activity={a: (c["mu"], c["mu_err"]) for a, c in sorted(mine.items())},
                   left_out=sorted((a, s) for a, c in mine.items() for s in c["left_out"]))
        for q in QUANTITIES:
            row[q], row[q + "_err"] = mid.get(q, nan), mid.get(q + "_err", nan)
        out.append(row)
    base = {r["inertial_number"]: r for r in out if r["reading"] == DEFAULTS}
    for r in out:
        b = base.get(r["inertial_number"])
        for q in ("a",) + QUANTITIES:
            r[q + "_z"] = (z(r[q], r[q + "_err"], b[q], b[q + "_err"])
                           if b is not None and b is not r else nan)
    return out


def z(x, ex, y, ey) -> float:
    """``(x - y) / sqrt(ex^2 + ey^2)`` (NaN where that is not finite)."""
    s = math.hypot(ex, ey)
    return (x - y) / s if s > 0 and math.isfinite(s) else math.nan


def _cell(x, e, zz=math.nan, digits=4) -> str:
    if not math.isfinite(x):
        return "-"
    text = f"{x:.{digits}f} ± {e:.{digits}f}"
    return text + (f" ({zz:+.1f})" if math.isfinite(zz) else "")


def markdown(table: list[dict]) -> str:
    """The rows as a markdown table (z against the defaults in brackets)."""
    head = (f"| reading | I | a = mu/I (A = {FLUID:g}) | mu (A = {MIDDLE:g}) | phi | delta_Z | "
            "delta_sigma | mu by A | seeds left out (A: seed) |")
    lines = [head, "|" + "---|" * 9]
    for r in table:
        by_a = ", ".join(f"{a:g}: {m:.3f}" if math.isfinite(m) else f"{a:g}: -"
                         for a, (m, _) in r["mu_by_activity"].items())
        left = ", ".join(f"{a:g}: {s}" for a, s in r["left_out"]) or "-"
        lines.append(f"| {r['reading']} | {r['inertial_number']:g} | "
                     f"{_cell(r['a'], r['a_err'], r['a_z'], 2)} | "
                     + " | ".join(_cell(r[q], r[q + '_err'], r[q + '_z']) for q in QUANTITIES)
                     + f" | {by_a} | {left} |")
    return "\n".join(lines)
