"""The normal stress difference of a sweep, part by part, from its run files' observables.

    python scripts/normal_stress_parts.py runs/quick -o media/quick_report/normal_stress_parts.md

For every point of ``DIR/index.csv``, over the samples of its steady state
(``activegran.io.steady_start``), in units of the imposed pressure P and with block errors
(``run.error_blocks`` blocks, as the run's own summary):

* contact: ``(sigma_xx - sigma_yy) / P``, what the barostat and ``delta_sigma`` see;
* kinetic: ``(K_xx - K_yy) / P``, the streaming stress of the non-affine velocities;
* both: their sum, the ``delta_sigma_ck`` reading (docs/model.md 6), which a run file written
  before the readings existed does not hold in its summary.

Works on any sweep directory; the readings that need the active virial are not rebuilt.
"""

from __future__ import annotations

import argparse
import csv
import sys
import tomllib
from pathlib import Path

import numpy as np

PARTS = ("contact", "kinetic", "both")


def parts(path: Path) -> dict:
    from activegran import config as cfgmod
    from activegran import io, stats

    config = tomllib.loads(io.read_config_text(path))   # raw: older files may lack new keys
    default = cfgmod.load()
    pressure = float(config.get("flow", {}).get("pressure", default.flow.pressure))
    blocks = int(config.get("run", {}).get("error_blocks", default.run.error_blocks))
    series = io.read_observables(path)
    strain = series["strain"][1]
    keep = strain >= io.steady_start(path) - 1e-9

    def diff(a, b):
        return (series[a][1] - series[b][1])[keep] / pressure

    values = {"contact": diff("sigma_xx", "sigma_yy"), "kinetic": diff("kinetic_xx", "kinetic_yy")}
    values["both"] = values["contact"] + values["kinetic"]
    return {k: stats.block_average(v, blocks) for k, v in values.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("directory", help="sweep directory holding index.csv and the run files")
    p.add_argument("-o", "--output", help="markdown file for the table")
    args = p.parse_args(argv)
    folder = Path(args.directory)
    index = folder / "index.csv"
    if not index.is_file():
        print(f"normal_stress_parts: {index} not found (run the sweep first)", file=sys.stderr)
        return 1
    rows = []
    with index.open() as fh:
        for r in csv.DictReader(fh):
            rows.append((float(r["inertial_number"]), float(r["activity"]),
                         parts(folder / r["file"])))
    rows.sort(key=lambda t: (t[0], t[1]))
    lines = ["| I | A | contact (sigma_xx - sigma_yy)/P | kinetic (K_xx - K_yy)/P | both |",
             "|---|---|---|---|---|"]
    for i, a, v in rows:
        cells = " | ".join(f"{v[k][0]:+.4f} ± {v[k][1]:.4f}" if np.isfinite(v[k][1])
                           else f"{v[k][0]:+.4f}" for k in PARTS)
        lines.append(f"| {i:.3g} | {a:.3g} | {cells} |")
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if args.output:
        Path(args.output).write_text(
            "# Normal stress difference by part\n\nMade by `python scripts/normal_stress_parts.py "
            "DIR -o FILE` from the run files of the sweep (steady-state samples, block errors)."
            "\n\n" + text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
