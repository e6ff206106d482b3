"""Readings of the model that could matter, each changed alone: their effect on the rheology.

    activegran sweep scripts/sweeps/readings.toml runs/readings     # the points
    python scripts/readings_table.py runs/readings                   # the table (markdown)
    python scripts/readings_table.py runs/readings -o media/readings # + index.csv, table.md

Each point of ``scripts/sweeps/readings.toml`` changes one setting of :data:`READINGS` from the
defaults (read from its run file's config); the table gives, per activity, the defaults' row
and each reading's values with ``z = (x - x_default) / sqrt(err^2 + err_default^2)`` for the
scalars (block errors of one seed each: the readings share the initial packing, so a |z| of 2-3
is within chance for 16 comparisons a column).  The orientation angles are given with their
amplitude and noise floor (an angle whose amplitude is under its floor is undetermined).  Each
row says whether its point is steady and homogeneous (docs/model.md 6): "yes", what failed
(its banded share, "not stationary"), or "-" for a point run before the verdicts existed.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import tomllib
from pathlib import Path

from activegran.analysis import readings

# the settings the sweep changes, one at a time (scripts/sweeps/readings.toml)
READINGS = ("barostat.stress", "locostat.reading", "locostat.enabled", "contact.lever_arm",
            "contact.damping_calibration", "run.time_step_fraction", "system.body",
            "flow.activity_onset")
# (column, label): scalars compared with the defaults
SCALARS = (("mu", "mu"), ("phi", "phi"), ("delta_z", "delta_Z"), ("delta_sigma", "delta_sigma"),
           ("delta_sigma_ck", "delta_sigma_ck"), ("mu_cka", "mu_cka"),
           ("delta_sigma_cka", "delta_sigma_cka"), ("pressure_cka", "p_cka/P"))
ANGLES = (("axis_ex", "amp_ex", "axis e-x"), ("angle_ev", "amp_ev", "angle e-v"))
DEFAULTS = readings.DEFAULTS


def reading(directory: Path, file: str) -> str:
    """What a point changes from the defaults, ``key = value, ...``, or "defaults"."""
    from activegran.io import read_config_text

    return readings.label(tomllib.loads(read_config_text(directory / file)), READINGS)


def verdict(row: dict) -> str:
    """An index row's verdicts in short: "yes" (stationary and homogeneous), what failed, or
    "-" (no verdicts: an index written before them)."""
    stationary, homogeneous = (str(row.get(k, "")).strip().lower()
                               for k in ("stationary", "homogeneous"))
    if stationary in ("", "nan") or homogeneous in ("", "nan"):
        return "-"
    why = []
    if not readings.passes(homogeneous):
        why.append(f"banded {100 * float(row.get('banded_share') or 'nan'):.0f} %")
    if not readings.passes(stationary):
        why.append("not stationary")
    return "; ".join(why) or "yes"


def read_rows(directory: Path) -> list[dict]:
    index = directory / "index.csv"
    if not index.is_file():
        raise SystemExit(f"readings_table: {index} not found: run 'activegran sweep "
                         f"scripts/sweeps/readings.toml {directory}' first")
    rows = []
    with index.open() as fh:
        for row in csv.DictReader(fh):
            r = {"reading": reading(directory, row["file"]), "activity": float(row["activity"]),
                 "strain": float(row["strain_averaged"]), "steady": verdict(row)}
            for k in [s for s, _ in SCALARS] + [a for a, _, _ in ANGLES]:
                # (an index of older code lacks the stress readings: NaN)
                r[k], r[k + "_err"] = float(row.get(k, "nan")), float(row.get(k + "_err", "nan"))
            for _, amp, _ in ANGLES:
                r[amp], r[amp + "_floor"] = float(row[amp]), float(row[amp + "_floor"])
            rows.append(r)
    return rows


def _z(x, ex, y, ey) -> str:
    s = math.hypot(ex, ey)
    return f"{(x - y) / s:+.1f}" if s > 0 and math.isfinite(s) else "-"


def markdown(rows: list[dict]) -> str:
    head = ("| A | reading | strain | steady, homogeneous | "
            + " | ".join(f"{lab} (z)" for _, lab in SCALARS) + " | "
            + " | ".join(f"{lab} [deg] (amp / floor)" for _, _, lab in ANGLES) + " |")
    lines = [head, "|" + "---|" * (4 + len(SCALARS) + len(ANGLES))]
    for a in sorted({r["activity"] for r in rows}):
        group = [r for r in rows if r["activity"] == a]
        base = next((r for r in group if r["reading"] == DEFAULTS), None)
        group.sort(key=lambda r: (r["reading"] != DEFAULTS, r["reading"]))
        for r in group:
            cells = []
            for k, _ in SCALARS:
                c = f"{r[k]:.4f} ± {r[k + '_err']:.4f}"
                if base is not None and r is not base:
                    c += f" ({_z(r[k], r[k + '_err'], base[k], base[k + '_err'])})"
                cells.append(c)
            for k, amp, _ in ANGLES:
                angle = (f"{r[k]:.1f} ± {r[k + '_err']:.1f}" if math.isfinite(r[k])
                         else "undetermined")
                cells.append(f"{angle} ({r[amp]:.3f} / {r[amp + '_floor']:.3f})")
            lines.append(f"| {a:g} | {r['reading']} | {r['strain']:.1f} | {r['steady']} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweep", type=Path, help="the readings sweep's directory")
    p.add_argument("-o", "--output", type=Path,
                   help="also write index.csv and table.md into this directory")
    args = p.parse_args(argv)
    rows = read_rows(args.sweep)
    text = markdown(rows)
    print(text)
    print(f"\n{len(rows)} points done")
    if args.output:
        readings.write_table(args.sweep, args.output, text, len(rows),
                             f"python scripts/readings_table.py {args.sweep} -o {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
