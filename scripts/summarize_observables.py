"""Steady-state averages straight from a run file's observables (also for unfinished runs).

    python scripts/summarize_observables.py RUN.h5 [--transient 5] [--until 20] [--blocks 10]
"""

import argparse
import json

import numpy as np

from activegran import io, stats


def main():
    p = argparse.ArgumentParser()
    p.add_argument("run_files", nargs="+")
    p.add_argument("--transient", type=float, default=5.0)
    p.add_argument("--until", type=float, default=np.inf, help="last strain used")
    p.add_argument("--blocks", type=int, default=10)
    a = p.parse_args()
    for path in a.run_files:
        obs = io.read_observables(path)
        strain = obs["strain"][1]
        keep = (strain >= a.transient) & (strain <= a.until)
        row = {"file": path, "strain_averaged": float(strain[keep].max() - a.transient)}
        for key in ("mu", "phi", "coordination", "sliding_fraction", "delta_z", "sigma_yy"):
            m, e = stats.block_average(obs[key][1][keep], a.blocks)
            row[key], row[key + "_err"] = round(m, 5), round(e, 5)
        print(json.dumps(row))


if __name__ == "__main__":
    main()
