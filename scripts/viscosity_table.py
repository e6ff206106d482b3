"""The settings of scripts/sweeps/viscosity.toml, each changed alone: their table.

    activegran sweep scripts/sweeps/viscosity.toml runs/viscosity    # the points (resumable)
    python scripts/viscosity_table.py runs/viscosity                 # the table (markdown)
    python scripts/viscosity_table.py runs/viscosity -o media/viscosity   # + index.csv, table.md

Per reading (contact.stiffness, system.aspect, contact.restitution, contact.friction) and
inertial number: the Newtonian a = mu/I at A = 0.8, mu at every activity (where it falls),
phi, delta_Z and the study's delta_sigma at A = 0.5, averaged over the seeds that are steady
and homogeneous, with z against the defaults (:mod:`activegran.analysis.readings`); below it
the runs that failed (their latest reason, e.g. an overlap past the engine's gate).
"""

import argparse
import sys
from pathlib import Path

from activegran.analysis import readings


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweep", type=Path, help="the viscosity sweep's directory")
    p.add_argument("-o", "--output", type=Path,
                   help="also write index.csv and table.md into this directory")
    args = p.parse_args(argv)
    try:
        points = readings.read_points(args.sweep)
    except FileNotFoundError as exc:
        print(f"viscosity_table: {exc}", file=sys.stderr)
        return 2
    text = readings.markdown(readings.rows(readings.combine(points)))
    failed = readings.failed_markdown(readings.failed_points(args.sweep))
    if failed:
        text += "\n\n" + failed
    print(text)
    print(f"\n{len(points)} points done")
    if args.output:
        readings.write_table(args.sweep, args.output, text, len(points),
                             f"python scripts/viscosity_table.py {args.sweep} -o {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
