"""The studies that hold a setting against a reference (the time-step and precision studies,
docs/model.md "Time step", docs/performance.md "float32"): each (I, A) cell's seeds combined,
the z of every observable against the reference, the joint and single verdicts, the markdown
table.  Pure numpy: no Taichi here.
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

OBSERVABLES = ("mu", "phi", "coordination", "delta_z", "delta_sigma")
LABELS = {"mu": "mu", "phi": "phi", "coordination": "Z", "delta_z": "delta_Z",
          "delta_sigma": "delta_sigma"}
# a time step agrees with the smallest when the chi^2 of all its comparisons has a p-value of at
# least P_MIN and no single comparison is off by more than Z_MAX errors (with 20 comparisons a
# time step, isolated 2-sigma differences are expected by chance)
P_MIN = 0.01
Z_MAX = 3.0


def read_points(sweep: Path, study: str = "timestep") -> list[dict]:
    """The done points of the sweep's index.csv, each with its time-step fraction and its
    run file (``file``, relative to the sweep)."""
    from activegran import config, units

    index = sweep / "index.csv"
    if not index.is_file():
        raise SystemExit(f"{study}_study: {index} not found: run "
                         f"'activegran sweep scripts/sweeps/{study}.toml {sweep}' first")
    t_c = units.collision_time(config.load())
    rows = []
    with index.open() as fh:
        for row in csv.DictReader(fh):
            r = {k: float(row[k]) for k in ("inertial_number", "activity", "time_step")}
            for k in OBSERVABLES:
                r[k], r[k + "_err"] = float(row[k]), float(row[k + "_err"])
            r["fraction"] = round(r["time_step"] / t_c, 4)
            r["strain"] = float(row["strain_averaged"])
            r["file"] = row["file"]
            rows.append(r)
    return rows


def combine(rows: list[dict], key: str = "fraction") -> dict:
    """{(I, A): {variant: {obs: (mean, err), "n": seeds, "strain": per seed}}}, the variant
    the rows' ``key`` (the time-step fraction)."""
    groups = defaultdict(list)
    for r in rows:
        groups[r["inertial_number"], r["activity"], r[key]].append(r)
    out: dict = defaultdict(dict)
    for (i, a, f), members in groups.items():
        cell = {"n": len(members), "strain": min(m["strain"] for m in members)}
        for k in OBSERVABLES:
            v = np.array([m[k] for m in members])
            e = np.array([m[k + "_err"] for m in members])
            cell[k] = (float(v.mean()), float(np.sqrt(np.sum(e**2)) / len(v)))
        out[i, a][f] = cell
    return out


def fraction_label(f) -> str:
    return f"t_c/{1 / f:.0f}"


def agreement(table: dict, reference=min, label=fraction_label) -> dict:
    """{variant: (z values, chi^2, its p-value, the worst comparison)} against the reference
    variant of each (I, A) (``reference(variants)``: the smallest time-step fraction):
    z = (x_f - x_ref) / sqrt(err_f^2 + err_ref^2) for every observable of every (I, A),
    chi^2 = sum z^2 with as many degrees of freedom (an upper bound on the evidence: phi, Z
    and delta_Z of a point are correlated)."""
    from scipy.stats import chi2

    zs = defaultdict(list)
    for (i, a), cells in table.items():
        ref_f = reference(cells)
        ref = cells[ref_f]
        for f, cell in cells.items():
            if f == ref_f:
                continue
            for k in OBSERVABLES:
                (x, ex), (y, ey) = cell[k], ref[k]
                z = (x - y) / math.hypot(ex, ey)
                zs[f].append((z, f"{LABELS[k]} at I = {i:g}, A = {a:g}: {x:.4f} +- {ex:.4f} "
                                 f"against {y:.4f} +- {ey:.4f} at {label(ref_f)}"))
    out = {}
    for f, items in zs.items():
        c2 = sum(z * z for z, _ in items)
        worst = max(items, key=lambda t: abs(t[0]))
        out[f] = ([z for z, _ in items], c2, float(chi2.sf(c2, len(items))), worst)
    return out


def print_verdicts(table: dict, against: str, reference=min, label=fraction_label):
    """One line per variant: whether it agrees with the reference variant (:func:`agrees`),
    its chi^2 and the worst comparison; ``against`` names the reference in the line."""
    for f, v in sorted(agreement(table, reference, label).items()):
        zs, c2, pv, (zw, what) = v
        word = "agrees" if agrees(v) else "DISAGREES"
        print(f"{label(f)} {word} with {against}: chi^2 = {c2:.1f} for {len(zs)} comparisons "
              f"(p = {pv:.3g}); largest |z| = {abs(zw):.2f} ({what})")


def agrees(verdict) -> bool:
    """The decision rule: chi^2 p-value >= P_MIN and no |z| above Z_MAX."""
    zs, _, p, _ = verdict
    return p >= P_MIN and max(abs(z) for z in zs) <= Z_MAX


def markdown(table: dict, collisions: dict, column: str = "dt", label=fraction_label) -> str:
    """The rheology of every (I, A) and variant (the variants named by ``label`` in a column
    ``column``), then the restitution of each variant's collisions."""
    lines = []
    if table:
        lines = [f"| I | A | {column} | seeds x strain | "
                 + " | ".join(LABELS[k] for k in OBSERVABLES)
                 + " |", "|---|---|---|---|" + "---|" * len(OBSERVABLES)]
        for (i, a) in sorted(table):
            for f in sorted(table[i, a]):
                c = table[i, a][f]
                vals = " | ".join(f"{c[k][0]:.4f} +- {c[k][1]:.4f}" for k in OBSERVABLES)
                lines.append(f"| {i:g} | {a:g} | {label(f)} | {c['n']} x {c['strain']:.1f} | "
                             f"{vals} |")
        lines.append("")
    lines += [f"| {column} | restitution, lightest pair | restitution, mean pair |",
              "|---|---|---|"]
    for f in sorted(collisions):
        lo, mean = collisions[f]
        lines.append(f"| {label(f)} | {lo:.4f} | {mean:.4f} |")
    return "\n".join(lines)
