"""The states of long runs: how much of each run is banded, when the first band opens, and the
averages of the homogeneous and the banded state apart (docs/model.md 6, "Steady and
homogeneous"), as a table and a figure over (A, N).  Pure numpy/matplotlib: no Taichi here.
"""

from __future__ import annotations

import csv
import tomllib
from pathlib import Path

import numpy as np

from activegran import stats, steadiness

QUANTITIES = ("mu", "phi", "delta_z")


def states(strain, series: dict) -> dict:
    """The state figures of one run's averaging window (``strain`` per sample, ``series``
    {name: values} with ``banded``, ``gas_fraction`` and :data:`QUANTITIES`): the verdicts of
    :mod:`activegran.steadiness`, and for the homogeneous samples (outside every banded
    episode) and the banded ones apart: the strain they cover and ``STATE_Q``, ``STATE_Q_err``
    for each quantity Q (NaN when the state has fewer than 4 samples)."""
    strain = np.asarray(strain, dtype=float)
    out = steadiness.homogeneity(strain, series)
    spacing = float(np.mean(np.diff(strain))) if strain.size > 1 else float("nan")
    out.update(steadiness.stationarity({q: series[q] for q in steadiness.TESTED}, spacing))
    calm = steadiness.homogeneous_samples(strain, series["banded"])
    seen = np.isfinite(np.asarray(series["banded"], dtype=float))   # with the observables
    for state, mask in (("homogeneous", calm), ("banded", ~calm & seen)):
        out[f"{state}_strain"] = float(mask.sum() * spacing)
        for q in QUANTITIES:
            r = stats.correlated_average(np.asarray(series[q], dtype=float)[mask])
            ok = mask.sum() >= stats.MIN_BLOCKS
            out[f"{state}_{q}"] = r["mean"] if ok else float("nan")
            out[f"{state}_{q}_err"] = r["error"] if ok else float("nan")
    return out


def run_states(path, upto: float | None = None, since: float | None = None) -> dict:
    """:func:`states` of a finished run file, after its transient (or from the strain
    ``since``: a longer transient) and up to the strain ``upto`` (what a run that long
    recorded), with its N, I, A, seed and the strain averaged over."""
    from activegran import config, io

    cfg = config.from_dict(tomllib.loads(io.read_config_text(path)))   # defaults filled in
    obs = io.read_observables(path)
    strain = obs["strain"][1]
    start = cfg.run.transient_strain if since is None else float(since)
    keep = (strain >= start) & (strain <= (np.inf if upto is None else upto * (1 + 1e-9)))
    series = {k: obs[k][1][keep] for k in ("banded", "gas_fraction", *QUANTITIES)}
    row = dict(file=Path(path).name, particles=cfg.system.particles,
               inertial_number=cfg.flow.inertial_number, activity=cfg.flow.activity,
               seed=cfg.system.seed,
               strain_averaged=float(strain[keep][-1] - start) if keep.any() else 0.0)
    row.update(states(strain[keep], series))
    return row


COLUMNS = ("particles", "inertial_number", "activity", "seed", "strain_averaged", "stationary",
           "homogeneous", "banded_share", "banded_episodes", "first_band_strain", "band_start",
           "band_end", "gas_fraction_max", "homogeneous_strain",
           *(f"homogeneous_{q}{e}" for q in QUANTITIES for e in ("", "_err")),
           "banded_strain", *(f"banded_{q}{e}" for q in QUANTITIES for e in ("", "_err")),
           "stationary_note", "homogeneous_note", "file",
           *(f"earlier_{q}{e}" for q in QUANTITIES for e in ("", "_err")))


def sweep_states(directory, upto: float | None = None,
                 since: float | None = None) -> tuple[list[dict], list[str]]:
    """:func:`run_states` of every finished run file ``DIR/points/*.h5`` (from the strain
    ``since``, up to ``upto``); and the files skipped (unfinished, unreadable or without
    homogeneity observables), with why."""
    from activegran import io

    rows, skipped = [], []
    for path in sorted(Path(directory, "points").glob("*.h5")):
        try:
            with io.open_run(path) as f:
                if str(f.attrs.get("status", "")) != "complete":
                    skipped.append(f"{path.name}: not complete")
                    continue
            rows.append(run_states(path, upto, since))
        except (io.RunFileError, KeyError, ValueError, OSError) as exc:
            skipped.append(f"{path.name}: {' '.join(str(exc).split())}")
    rows.sort(key=row_order)
    return rows, skipped


def attach_earlier(rows: list[dict], index) -> tuple[int, bool]:
    """Give each row the values of an earlier sweep's ``index.csv`` (the same settings run
    before, e.g. before the verdicts existed) at its inertial number, activity and seed (and N
    where that index has a ``particles`` column; a sweep index has none, so give one of the
    same N): ``earlier_Q``, ``earlier_Q_err`` for :data:`QUANTITIES`, NaN where it has no such
    point.  Returns how many rows found one, and whether the index has N."""
    found = {}
    with open(index, newline="") as fh:
        table = csv.DictReader(fh)
        for cells in table:
            key = (float(cells["inertial_number"]), float(cells["activity"]),
                   int(float(cells.get("seed") or 1)),
                   int(float(cells["particles"])) if cells.get("particles") else None)
            found[key] = cells
    matched = 0
    for r in rows:
        key = (float(r["inertial_number"]), float(r["activity"]), int(r["seed"]))
        cells = found.get(key + (int(r["particles"]),), found.get(key + (None,)))
        matched += cells is not None
        for q in QUANTITIES:
            for e in ("", "_err"):
                text = (cells or {}).get(q + e, "")
                r[f"earlier_{q}{e}"] = float(text) if text else np.nan
    return matched, "particles" in (table.fieldnames or ())


def row_order(r: dict) -> tuple:
    """The order of the table's rows: by I, N, A, seed."""
    return r["inertial_number"], r["particles"], r["activity"], r["seed"]


def _cell(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, float):
        return "" if not np.isfinite(v) else f"{v:.6g}"
    return str(v)


def write_csv(rows: list[dict], path):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([_cell(r.get(c, "")) for c in COLUMNS])


_INTEGERS = ("particles", "seed", "banded_episodes")
_FLAGS = ("stationary", "homogeneous")
_TEXTS = ("stationary_note", "homogeneous_note", "file")


def read_csv(path) -> list[dict]:
    """The rows :func:`write_csv` wrote (numbers as numbers, empty cells as NaN)."""
    rows = []
    with open(path, newline="") as fh:
        for cells in csv.DictReader(fh):
            row = {}
            for key, text in cells.items():
                if key in _TEXTS:
                    row[key] = text
                elif key in _INTEGERS:
                    row[key] = int(text)
                elif key in _FLAGS:
                    row[key] = bool(int(text))
                else:
                    row[key] = float(text) if text else np.nan
            rows.append(row)
    return rows


def _pm(r, key, fmt=".3f"):
    v, e = r.get(key, np.nan), r.get(key + "_err", np.nan)
    if not np.isfinite(v):
        return "-"
    return f"{v:{fmt}} ± {e:{fmt}}" if np.isfinite(e) else f"{v:{fmt}}"


def markdown(rows: list[dict]) -> str:
    """The table of states: one line per run (and the earlier sweep's values, where
    :func:`attach_earlier` found any)."""
    earlier = any(np.isfinite(r.get("earlier_mu", np.nan)) for r in rows)
    lines = ["| N | I | A | seed | strain | stationary | banded share | first band | "
             "homogeneous: strain, mu, phi, delta_Z | banded: strain, mu, phi, delta_Z |"
             + (" earlier: mu, phi, delta_Z |" if earlier else ""),
             "|---|---|---|---|---|---|---|---|---|---|" + ("---|" if earlier else "")]
    for r in rows:
        first = r["first_band_strain"]
        then = (f" {_pm(r, 'earlier_mu')}, {_pm(r, 'earlier_phi')}, "
                f"{_pm(r, 'earlier_delta_z', '.2f')} |" if earlier else "")
        lines.append(
            f"| {r['particles']} | {r['inertial_number']:g} | {r['activity']:g} | {r['seed']} | "
            f"{r['strain_averaged']:.0f} | {'yes' if r['stationary'] else 'no'} | "
            f"{r['banded_share']:.2f} | {'-' if not np.isfinite(first) else f'{first:.1f}'} | "
            f"{r['homogeneous_strain']:.0f}: {_pm(r, 'homogeneous_mu')}, "
            f"{_pm(r, 'homogeneous_phi')}, {_pm(r, 'homogeneous_delta_z', '.2f')} | "
            f"{r['banded_strain']:.0f}: {_pm(r, 'banded_mu')}, {_pm(r, 'banded_phi')}, "
            f"{_pm(r, 'banded_delta_z', '.2f')} |" + then)
    return "\n".join(lines) + "\n"


def plot_states(rows: list[dict], path, inertial_number: float = 0.01):
    """The states over (A, N) at one inertial number: the banded share of each run as colour
    (one marker per seed, side by side), hollow when not stationary; and the area fraction of
    each state against A."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    sel = [r for r in rows if np.isclose(r["inertial_number"], inertial_number)]
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    left, right = fig.subplots(1, 2)
    cmap = "magma_r"
    norm = Normalize(0, 1)
    sizes = sorted({r["particles"] for r in sel})
    for r in sel:
        dx = 0.012 * (r["seed"] - 1.5)
        colour = ScalarMappable(norm, cmap).to_rgba(r["banded_share"])
        y = sizes.index(r["particles"])
        left.scatter(r["activity"] + dx, y, s=90, marker="s",
                     facecolors=colour if r["stationary"] else "none", edgecolors=colour,
                     linewidths=1.5)
    left.set_yticks(range(len(sizes)), [str(n) for n in sizes])
    left.set_xlabel(r"activity $A$")
    left.set_ylabel(r"grains $N$")
    left.set_title(f"share of the strain banded, I = {inertial_number:g} (hollow: not stationary)",
                   fontsize=9)
    fig.colorbar(ScalarMappable(norm, cmap), ax=left, label="banded share")
    for state, marker in (("homogeneous", "o"), ("banded", "v")):
        for n, colour in zip(sizes, ("C0", "C1", "C2", "C3")):
            pts = [r for r in sel if r["particles"] == n and np.isfinite(r[f"{state}_phi"])]
            if pts:
                right.errorbar([r["activity"] for r in pts], [r[f"{state}_phi"] for r in pts],
                               yerr=[r[f"{state}_phi_err"] for r in pts], fmt=marker,
                               color=colour, ms=5, capsize=2,
                               mfc=colour if state == "homogeneous" else "none",
                               label=f"N = {n}, {state}")
    right.set_xlabel(r"activity $A$")
    right.set_ylabel(r"area fraction $\phi$ of each state")
    if right.get_legend_handles_labels()[0]:
        right.legend(fontsize=7)
    fig.savefig(path, dpi=110)
    return path
