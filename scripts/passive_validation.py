"""Passive rheology mu(I), phi(I), Z(I) at A = 0 (the passive validation), one batched run.

    python scripts/passive_validation.py -o OUT_DIR [--strain 20] [-N 1000]

Runs I = 0.1, 0.03, 0.01 as three systems of one Simulation (each stops at its own
strain) and prints one JSON line per point plus a table.
"""

import argparse
import json
from pathlib import Path

from activegran import config
from activegran.simulation import Simulation


def main():
    p = argparse.ArgumentParser()
    p.add_argument("-o", "--output", default="validation")
    p.add_argument("--strain", type=float, default=20.0)
    p.add_argument("--transient", type=float, default=5.0)
    p.add_argument("-N", "--particles", type=int, default=1000)
    p.add_argument("--inertial-numbers", default="0.1,0.03,0.01")
    a = p.parse_args()
    out = Path(a.output)
    out.mkdir(parents=True, exist_ok=True)
    base = config.load(overrides={"system.particles": a.particles, "run.strain": a.strain,
                                  "run.transient_strain": a.transient})
    values = [float(v) for v in a.inertial_numbers.split(",")]
    cfgs = [base.replace(flow__inertial_number=i) for i in values]
    sim = Simulation(cfgs)
    paths = [str(out / f"passive_I{i:g}.h5") for i in values]
    rows = sim.run(outputs=paths, progress=True)
    keys = ("inertial_number", "mu", "mu_err", "phi", "phi_err", "coordination",
            "coordination_err", "sliding_fraction", "delta_z", "sigma_yy", "strain_averaged")
    for r in rows:
        print(json.dumps({k: float(r[k]) for k in keys}))
    print(f"{'I':>6} {'mu':>14} {'phi':>14} {'Z':>12}")
    for r in rows:
        print(f"{r['inertial_number']:>6g} {r['mu']:.4f}±{r['mu_err']:.4f} "
              f"{r['phi']:.4f}±{r['phi_err']:.4f} {r['coordination']:.3f}±{r['coordination_err']:.3f}")


if __name__ == "__main__":
    main()
