"""Spatial correlation of the non-affine velocities, from a run file's saved frames (docs/model.md 7).

For one frame, with ``v_i = u_i - gamma_dot y_i x_hat - v_cm`` (docs/model.md 6) and the
Lees-Edwards minimum image ``r_ij``, the correlation ``C(r) = <v_i . v_j>_{|r_ij| = r} /
<|v_i|^2>`` (pairs ``i != j`` binned in ``r`` up to half the shorter side of the cell), summed
over the frames of the steady state. The length ``xi_zero`` is where ``C(r)`` first crosses zero
(linear interpolation between bin centres), with its jackknife error over the frames (frames
are saved a strain of ``run.frame_interval`` apart, so they are nearly independent in a flowing
packing). The cell bounds it: ``v_cm = 0`` forces ``sum_j v_i . v_j = -|v_i|^2``, so ``C(r)``
must turn negative within the cell whatever the physics; compare ``xi_zero`` with half the cell
side (``cell``), and across system sizes, before reading it as a property of the flow.

Pure numpy: no Taichi here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from activegran import geometry, io

BIN_WIDTH = 0.25   # [d]
_ROWS = 512        # grains per chunk of the pair loop (memory ~ _ROWS * N * 40 bytes)


@dataclass(frozen=True)
class FrameSums:
    """One frame's pair sums per ``r`` bin (so that frames and jackknife samples add up)."""

    pair_sum: np.ndarray    # sum over pairs of v_i . v_j
    pair_count: np.ndarray  # pairs
    v2: float               # sum over grains of |v_i|^2
    n: int


def non_affine(frame, shear_rate: float, mass) -> np.ndarray:
    """``v_i = u_i - gamma_dot y_i x_hat - v_cm`` (mass-weighted ``v_cm``), shape (N, 2)."""
    if frame.velocity is None:
        raise ValueError("the frame holds no velocities: velocity correlations need them")
    v = np.array(frame.velocity, dtype=float)
    v[:, 0] -= shear_rate * frame.position[:, 1]
    m = np.asarray(mass, dtype=float)
    return v - (m[:, None] * v).sum(axis=0) / m.sum()


def frame_sums(frame, shear_rate: float, mass, r_max: float,
               bin_width: float = BIN_WIDTH) -> FrameSums:
    """Pair sums of one frame for :func:`curve` (pairs counted once, ``i < j``)."""
    v = non_affine(frame, shear_rate, mass)
    r = np.asarray(frame.position, dtype=float)
    n = r.shape[0]
    bins = int(np.floor(r_max / bin_width))
    pair_sum, pair_count = np.zeros(bins), np.zeros(bins)
    for start in range(0, n, _ROWS):
        rows = slice(start, min(start + _ROWS, n))
        dr, _ = geometry.displacement(r[rows, None, :], r[None, :, :], frame.box.lx,
                                      frame.box.ly, frame.box.offset)
        k = np.floor(np.hypot(dr[..., 0], dr[..., 1]) / bin_width).astype(int)
        use = (np.arange(n)[None, :] > np.arange(start, rows.stop)[:, None]) & (k < bins)
        pair_sum += np.bincount(k[use], (v[rows] @ v.T)[use], bins)
        pair_count += np.bincount(k[use], None, bins)
    return FrameSums(pair_sum, pair_count, float((v * v).sum()), n)


def curve(sums) -> np.ndarray:
    """``C(r)`` per bin from one or more :class:`FrameSums` (NaN in empty bins)."""
    count = sum(s.pair_count for s in sums)
    mean = np.divide(sum(s.pair_sum for s in sums), count, out=np.full(count.shape, np.nan),
                     where=count > 0)
    return mean / (sum(s.v2 for s in sums) / sum(s.n for s in sums))


def first_zero(r, c) -> float:
    """Where ``c(r)`` first crosses zero from above, interpolated; NaN if it never does."""
    ok = np.isfinite(c)
    r, c = np.asarray(r)[ok], np.asarray(c)[ok]
    below = np.nonzero(c <= 0)[0]
    if below.size == 0 or below[0] == 0:
        return float("nan")
    k = below[0]
    return float(r[k - 1] + (r[k] - r[k - 1]) * c[k - 1] / (c[k - 1] - c[k]))


def jackknife_zero(centres, sums) -> tuple[float, float]:
    """:func:`first_zero` of all frames' curve and its jackknife error (NaN from fewer than
    2 frames, or where a frame left out moves the crossing out of the cell)."""
    full = first_zero(centres, curve(sums))
    k = len(sums)
    if k < 2:
        return full, float("nan")
    loo = np.array([first_zero(centres, curve(sums[:j] + sums[j + 1:])) for j in range(k)])
    return full, float(np.sqrt((k - 1) / k * ((loo - loo.mean()) ** 2).sum()))


@dataclass(frozen=True)
class RunCorrelation:
    """The frame-averaged ``C(r)`` of one run and its first zero."""

    r: np.ndarray          # bin centres [d]
    c: np.ndarray
    xi_zero: float
    xi_zero_err: float
    frames: int
    cell: float            # half the shorter side of the cell [d]: the bound on xi_zero


def run_correlation(path, bin_width: float = BIN_WIDTH) -> RunCorrelation:
    """The velocity correlation of a finished run file over its steady-state frames (those
    saved after the transient, :func:`activegran.io.steady_start`)."""
    summary = io.read_summary(path)
    with io.open_run(path) as f:
        mass = f["particles/grains/mass"][:]
    frames = [io.read_frame(path, k) for k in range(io.frame_count(path))]
    if not frames:
        raise ValueError(f"{path} holds no frames: nothing to correlate")
    start = io.steady_start(path) - 1e-6   # a frame's strain is gamma_dot t: rounding
    kept, seen = [], set()
    for fr in frames:   # the final state is saved as a frame of its own, at times a repeat
        if fr.strain >= start and fr.step not in seen:
            kept.append(fr)
            seen.add(fr.step)
    cell = 0.5 * min(min(fr.box.lx, fr.box.ly) for fr in kept)
    sums = [frame_sums(fr, float(summary["shear_rate"]), mass, cell, bin_width) for fr in kept]
    centres = (np.arange(sums[0].pair_sum.size) + 0.5) * bin_width
    xi, err = jackknife_zero(centres, sums)
    return RunCorrelation(centres, curve(sums), xi, err, len(kept), cell)


def _shown(path: Path) -> str:
    """``path`` relative to the working directory when it lies under it, else absolute."""
    import os

    full = Path(os.path.abspath(path))
    try:
        return str(full.relative_to(Path.cwd()))
    except ValueError:
        return str(full)


def sweep_correlations(table, base: Path) -> tuple[list[dict], str | None]:
    """One row per index row whose run file (column ``file``, relative to ``base``) can be
    read: ``file, inertial_number, activity, xi_zero, xi_zero_err, frames, cell`` and the
    curve ``r, c``; and a warning for the report naming the files skipped (None when none
    was)."""
    files = table.get("file")
    if files is None:
        return [], "the index has no file column: velocity correlations skipped"
    rows, skipped = [], []
    for i, name in enumerate(files):
        path = base / str(name)
        try:
            rc = run_correlation(path)
        except (OSError, KeyError, ValueError) as exc:   # io.RunFileError is a ValueError
            # named as from the working directory (a joined index's base may be '/')
            shown = _shown(path)
            why = " ".join(str(exc).split()).replace(str(path), shown)
            skipped.append(f"{shown} ({why})")
            continue
        rows.append(dict(file=str(name), inertial_number=float(table["inertial_number"][i]),
                         activity=float(table["activity"][i]), xi_zero=rc.xi_zero,
                         xi_zero_err=rc.xi_zero_err, frames=rc.frames, cell=rc.cell, r=rc.r,
                         c=rc.c))
    if not skipped:
        return rows, None
    return rows, (f"velocity correlations skipped for {len(skipped)} run file(s): "
                  + "; ".join(skipped[:3]) + ("; ..." if len(skipped) > 3 else ""))


# --------------------------------------------------------------------------- report outputs

CSV_COLUMNS = ("file", "inertial_number", "activity", "xi_zero", "xi_zero_err", "frames", "cell")


def write_csv(path: Path, rows) -> None:
    """One line per run: :data:`CSV_COLUMNS` (lengths in ``d``, empty cells where NaN)."""
    def cell(v):
        return "" if isinstance(v, float) and not np.isfinite(v) else str(v)
    lines = [",".join(CSV_COLUMNS)] + [",".join(cell(r[k]) for k in CSV_COLUMNS) for r in rows]
    path.write_text("\n".join(lines) + "\n")


def plot(ax_curves, ax_lengths, rows) -> None:
    """Left: ``C(r)`` of every run at the smallest ``I``, coloured by ``A``; right: ``xi_zero``
    against ``A``, one line per ``I``, with half the cell side (the bound) dotted."""
    from activegran.analysis.plotting import colour_scale, error_bars, note_on_axes

    if not rows:
        for ax in (ax_curves, ax_lengths):
            note_on_axes(ax, "no run files with frames beside the index")
        return
    i_min = min(r["inertial_number"] for r in rows)
    colour = colour_scale(ax_curves, [r["activity"] for r in rows], r"activity $A$")
    for r in rows:
        if np.isclose(r["inertial_number"], i_min):
            ax_curves.plot(r["r"], r["c"], "-", lw=1, color=colour(r["activity"]))
    ax_curves.axhline(0.0, color="0.5", lw=0.8)
    ax_curves.set_xlabel(r"$r$ [$d$]")
    ax_curves.set_ylabel(rf"$C(r)$ at $I = {i_min:.3g}$")
    by_i = colour_scale(ax_lengths, [r["inertial_number"] for r in rows],
                        r"inertial number $I$", log=True)
    for i in sorted({r["inertial_number"] for r in rows}):
        sel = sorted((r for r in rows if r["inertial_number"] == i), key=lambda r: r["activity"])
        a = np.array([r["activity"] for r in sel])
        ax_lengths.errorbar(a, [r["xi_zero"] for r in sel],
                            yerr=error_bars([r["xi_zero_err"] for r in sel]), fmt="o-", ms=3,
                            lw=1, capsize=2, color=by_i(i))
        ax_lengths.plot(a, [r["cell"] for r in sel], ":", lw=1, color=by_i(i))
    ax_lengths.set_xlabel(r"activity $A$")
    ax_lengths.set_ylabel(r"$\xi_0$, first zero of $C(r)$ [$d$] (dotted: half the cell)")


def markdown(rows) -> list[str]:
    """The report's section: one line per run."""
    if not rows:
        return []
    def pm(v, e):
        return "n/a" if not np.isfinite(v) else (f"{v:.2f}" if not np.isfinite(e)
                                                  else f"{v:.2f} ± {e:.2f}")
    lines = ["## Velocity correlation lengths", "",
             "Non-affine velocities of the saved steady-state frames (docs/model.md 7): "
             "`xi_zero` where their correlation C(r) first crosses zero, with jackknife errors "
             "over the frames. The cell bounds it (the centre-of-mass velocity is removed, so "
             "C(r) must turn negative within the cell): compare it with half the cell side.", "",
             "| I | A | xi_zero [d] | frames | half cell [d] |",
             "|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["inertial_number"], r["activity"])):
        lines.append(f"| {r['inertial_number']:.3g} | {r['activity']:.3g} | "
                     f"{pm(r['xi_zero'], r['xi_zero_err'])} | {r['frames']} | {r['cell']:.1f} |")
    return lines + [""]
