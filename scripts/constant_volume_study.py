"""The constant-volume campaign: G(Gamma) at each area fraction, G_c(phi) and phi_t.

    activegran sweep scripts/sweeps/constant_volume.toml runs/constant_volume
    python scripts/constant_volume_study.py runs/constant_volume -o media/constant_volume_report
    python scripts/constant_volume_study.py runs/constant_volume --a-t 0.512   # + each volume
                         # in the variables of the pressure-controlled runs, whose A_t is 0.512
        --reference media/quasistatic_report/index.csv   # + their phi at its (I', A')

Reads the sweep's index.csv, keeps its steady, homogeneous points (those left out are listed
with why), and writes ``report.md``, ``fit.json``, ``g_of_gamma.png`` and ``g_c_of_phi.png``
into the -o folder (:mod:`activegran.analysis.fixed_volume`); prints the report.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from activegran.analysis import fixed_volume
from activegran.analysis.selection import steady_homogeneous
from activegran.analysis.sweep_index import join_indexes


def _json_row(row: dict) -> dict:
    """A row for fit.json: NaN as null."""
    return {k: (None if isinstance(v, float) and v != v else v) for k, v in row.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("directory", nargs="+",
                   help="sweep directory (its index.csv is read) or the CSV; several: their "
                        "points together")
    p.add_argument("-o", "--output", help="folder for report.md, fit.json and the figures")
    p.add_argument("--a-t", type=float, metavar="A_T",
                   help="the rigidity transition of the pressure-controlled runs (e.g. "
                        "rigidity_transition.a_t of the quasi-static report's "
                        "fit_parameters.json): adds each volume in their variables, and the "
                        "area fraction whose own pressure puts it at A_t")
    p.add_argument("--reference", nargs="+", metavar="INDEX",
                   help="with --a-t: the pressure-controlled sweeps (directories or index.csv "
                        "files); each volume gets their area fraction at its (I', A')")
    args = p.parse_args(argv)
    try:
        table, _ = join_indexes(args.directory)
    except (OSError, ValueError) as exc:
        print(f"constant_volume_study: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    chosen = steady_homogeneous(table)
    result = fixed_volume.analyse(chosen.rows(table))
    left = chosen.left_out(table)
    lines = ["# The constant-volume campaign", "",
             f"{int(chosen.keep.sum())} of {len(chosen.keep)} points steady and homogeneous"
             f" ({chosen.unchecked} without verdicts, kept).", "",
             fixed_volume.markdown(result)]
    view = None
    if args.a_t is not None:
        reference = None
        if args.reference:
            try:
                reference, _ = join_indexes(args.reference)
            except (OSError, ValueError) as exc:
                print(f"constant_volume_study: {' '.join(str(exc).split())}", file=sys.stderr)
                return 1
            reference = steady_homogeneous(reference).rows(reference)
        view = fixed_volume.pressure_view(chosen.rows(table), args.a_t, reference)
        lines.append(fixed_volume.pressure_markdown(view, result))
    hollow = fixed_volume.left_out_points(chosen.rows(table), chosen.rows(table, keep=False))
    if hollow:
        lines += ["The points left out that no kept run replaces (the longest run of each "
                  "volume, Gamma and seed; hollow in g_of_gamma.png):", "",
                  "| phi | Gamma | seed | strain averaged | mu | G | delta_Z |",
                  "|---|---|---|---|---|---|---|"]
        for r in hollow:
            g = f"{r['g']:.4f} ± {r['g_err']:.4f}" if r["g"] == r["g"] else "- (mu <= 0)"
            lines.append(f"| {r['phi']:.4g} | {r['gamma']:.3g} | {r['seed']:g} | "
                         f"{r['strain']:.3g} | {r['mu']:.4f} ± {r['mu_err']:.4f} | {g} | "
                         f"{r['delta_z']:.3f} |")
        lines.append("")
    if left:
        lines += ["Left out:", ""]
        for r in left:
            seed = "-" if r["seed"] is None else f"{r['seed']:g}"
            lines.append(f"* phi = {r['phi']:.4g}, I = {r['inertial_number']:g}, "
                         f"A = {r['activity']:g}, seed {seed}: {r['reason']}")
        lines.append("")
    text = "\n".join(lines)
    print(text)
    if args.output:
        out = Path(args.output)
        out.mkdir(parents=True, exist_ok=True)
        (out / "report.md").write_text(text)
        fit = dict(phi_t=result["phi_t"].as_dict(),
                   volumes=[_json_row(r) for r in result["volumes"]])
        if view is not None:
            fit["pressure_view"] = dict(a_t=view["a_t"],
                                        crossings=[_json_row(c) for c in view["crossings"]])
        (out / "fit.json").write_text(json.dumps(fit, indent=1) + "\n")
        fixed_volume.figures(result, out, hollow)
    return 0


if __name__ == "__main__":
    sys.exit(main())
