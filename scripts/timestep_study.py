"""The time-step study: steady-state rheology and binary-collision restitution against dt.

    activegran sweep scripts/sweeps/timestep.toml runs/timestep    # the sheared points
    python scripts/timestep_study.py runs/timestep                   # the table (markdown)
    python scripts/timestep_study.py --restitution-only              # the collisions alone

For every (I, A) of the sweep and every time step dt = f t_c (``run.time_step_fraction``,
t_c the undamped collision time of the lightest pair), the seeds' mean of mu, phi, Z, delta_Z
and delta_sigma with its error (the points' block errors combined, sqrt(sum err^2) / n), and
whether it agrees with the smallest time step of the sweep: the z = (x_f - x_ref) / sqrt(err_f^2
+ err_ref^2) of every observable of every (I, A) jointly (chi^2 p-value >= 0.01) and singly
(|z| <= 3).  The restitution is that of a head-on
collision of two grains of the lightest pair (the shortest contact, the worst case) and of two
mean grains, with the default contact law and calibration, through the engine itself.  The
largest fraction that agrees everywhere is the one to use (docs/model.md "Time step").
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from activegran.analysis.agreement import combine, markdown, print_verdicts, read_points
from activegran.collisions import restitution


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweep", nargs="?", type=Path, help="the time-step sweep's directory")
    p.add_argument("--restitution-only", action="store_true")
    args = p.parse_args(argv)
    from activegran import config

    cfg = config.load()
    fractions = (0.01, 0.02, 0.04, 0.0667)
    table = {}
    if not args.restitution_only:
        if args.sweep is None:
            p.error("give the sweep directory (or --restitution-only)")
        table = combine(read_points(args.sweep))
        fractions = sorted({f for cells in table.values() for f in cells})
    collisions = {f: (restitution(f, cfg.system.diameter_min), restitution(f, 1.0))
                  for f in fractions}
    print(f"target restitution e = {cfg.contact.restitution} "
          f"(contact.damping_calibration = {cfg.contact.damping_calibration})\n")
    print(markdown(table, collisions))
    if table:
        print()
        print_verdicts(table, "the smallest time step")
    return 0


if __name__ == "__main__":
    sys.exit(main())
