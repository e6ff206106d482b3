"""Velocity correlation length against system size: is it the flow's, or the cell's?

    for n in 250 1000 4000; do for a in 0 1; do
      activegran run -q -I 0.03 -A $a -N $n --strain 5 --transient 1 \\
          --set run.frame_interval=0.5 -o runs/correlation/N${n}_A${a}.h5
    done; done
    python scripts/correlation_size.py runs/correlation -o media/velocity_correlation
    python scripts/correlation_size.py runs/size -o media/size_study/correlation   # a sweep

Each argument is a run file or a directory (its ``*.h5`` and ``points/*.h5``). For each run:
N (from its config), I, A, half the shorter cell side, ``xi_zero`` (the first zero of the
non-affine velocities' correlation C(r), with its jackknife error over the steady frames,
:mod:`activegran.analysis.correlation`) and ``xi_zero`` over half the cell. One transverse wave
of the cell, ``cos(2 pi y / L)``, gives ``C(r) = J_0(2 pi r / L)`` and a ratio of
``j_01 / pi = 0.766``: ratios near it at every N mean the cell sets the length. Writes
``table.md``, ``points.csv`` and ``xi_vs_cell.png`` with -o.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

import numpy as np

WAVE_RATIO = 2.404825557695773 / np.pi   # j_{0,1} / pi: xi_zero / (L / 2) of one cell wave


def run_files(paths) -> list[Path]:
    out = []
    for p in map(Path, paths):
        out += sorted(p.glob("*.h5")) + sorted(p.glob("points/*.h5")) if p.is_dir() else [p]
    return out


def measure(path: Path) -> dict:
    from activegran.analysis.correlation import run_correlation
    from activegran.io import read_config_text, read_summary

    config = tomllib.loads(read_config_text(path))
    summary = read_summary(path)
    rc = run_correlation(path)
    return dict(file=path.name, particles=int(config["system"]["particles"]),
                inertial_number=float(summary["inertial_number"]),
                activity=float(summary["activity"]), cell=rc.cell, xi_zero=rc.xi_zero,
                xi_zero_err=rc.xi_zero_err, ratio=rc.xi_zero / rc.cell, frames=rc.frames)


def table(rows) -> str:
    lines = ["| N | I | A | half cell [d] | xi_zero [d] | xi_zero / half cell | frames |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['particles']} | {r['inertial_number']:.3g} | {r['activity']:.3g} | "
                     f"{r['cell']:.1f} | {r['xi_zero']:.2f} ± {r['xi_zero_err']:.2f} | "
                     f"{r['ratio']:.3f} | {r['frames']} |")
    return "\n".join(lines) + (f"\n\nOne transverse wave of the cell gives xi_zero / half cell = "
                               f"{WAVE_RATIO:.3f}.\n")


def figure(rows, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.5, 4.2), layout="constrained")
    ax = fig.add_subplot()
    for k, a in enumerate(sorted({r["activity"] for r in rows})):
        mine = [r for r in rows if r["activity"] == a]
        ax.errorbar([r["cell"] for r in mine], [r["xi_zero"] for r in mine],
                    yerr=[r["xi_zero_err"] for r in mine], fmt="o", capsize=2,
                    color=f"C{k}", label=f"A = {a:g}")
    cells = np.array([0.0, max(r["cell"] for r in rows) * 1.05])
    ax.plot(cells, WAVE_RATIO * cells, "k--", lw=1, label=r"one cell wave, $J_0(2\pi r/L)$")
    ax.set_xlabel(r"half the cell side $L/2$ [$d$]")
    ax.set_ylabel(r"$\xi_0$, first zero of $C(r)$ [$d$]")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("paths", nargs="+", help="run files or directories of them")
    p.add_argument("-o", "--output", help="folder for table.md, points.csv, xi_vs_cell.png")
    args = p.parse_args(argv)
    files = run_files(args.paths)
    if not files:
        print("correlation_size: no run files found in " + ", ".join(args.paths), file=sys.stderr)
        return 1
    rows = []
    for f in files:
        try:
            rows.append(measure(f))
        except (OSError, KeyError, ValueError) as exc:   # unfinished, or not a run file
            print(f"correlation_size: skipped {f}: {' '.join(str(exc).split())}", file=sys.stderr)
    if not rows:
        return 1
    rows.sort(key=lambda r: (r["inertial_number"], r["activity"], r["particles"]))
    text = table(rows)
    print(text)
    if args.output:
        out = Path(args.output)
        out.mkdir(parents=True, exist_ok=True)
        (out / "table.md").write_text(text)
        keys = list(rows[0])
        (out / "points.csv").write_text("\n".join([",".join(keys)] + [
            ",".join(str(r[k]) for k in keys) for r in rows]) + "\n")
        figure(rows, out / "xi_vs_cell.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
