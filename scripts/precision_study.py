"""The precision study: steady-state rheology and binary-collision restitution in float32
against float64 (``engine.precision``).

    activegran sweep scripts/sweeps/precision.toml runs/precision    # the sheared points
    python scripts/precision_study.py runs/precision                   # the table (markdown)

For every (I, A) of the sweep and both precisions, the seeds' mean of mu, phi, Z, delta_Z and
delta_sigma with its error, and whether float32 agrees with float64 by the rule of the
time-step study (``scripts/timestep_study.py``: the chi^2 of all comparisons has a p-value of
at least 0.01 and none is off by more than 3 errors).  The restitution is that of head-on
collisions of the lightest and of two mean grains at the default time step, each precision in
a process of its own (Taichi's float type is fixed per process).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from activegran.analysis.agreement import combine, markdown, print_verdicts, read_points

PRECISIONS = ("float64", "float32")


def precision_of(run_file: Path) -> str:
    """engine.precision of the config a run file was written with."""
    import tomllib

    from activegran import io

    return tomllib.loads(io.read_config_text(run_file)).get("engine", {}).get("precision",
                                                                               "float64")


def restitution(precision: str) -> tuple[float, float]:
    """(lightest pair, mean pair) head-on restitution at the default time step, in a process
    of the given precision."""
    code = ("import sys; from activegran import backend, config;"
            "backend.init(precision=sys.argv[1]);"
            "from activegran.collisions import restitution; c = config.load();"
            "f = c.run.time_step_fraction;"
            "print(restitution(f, c.system.diameter_min), restitution(f, 1.0))")
    out = subprocess.run([sys.executable, "-c", code, precision], check=True,
                         capture_output=True, text=True).stdout.split()
    return float(out[-2]), float(out[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweep", type=Path, help="the precision sweep's directory")
    args = p.parse_args(argv)
    rows = read_points(args.sweep, study="precision")
    for r in rows:
        r["precision"] = precision_of(args.sweep / r["file"])
    table = combine(rows, key="precision")
    collisions = {name: restitution(name) for name in PRECISIONS}
    print(markdown(table, collisions, column="precision", label=str))
    print()
    print_verdicts(table, "float64", reference=lambda cells: "float64", label=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
