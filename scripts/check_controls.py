"""Barostat stability at the fast end and locostat independence (docs/model.md 4), one batched run.

    python scripts/check_controls.py [-N 400] [--strain 6]

Systems (all advanced together, same seed):
  * I = 0.32 (the fastest barostat, T_b = 0.1 tau) at A = 0, 0.5, 1: sigma_yy held at P?
  * I = 0.1, A = 0.5 with the locostat read as a time of 8e-4 tau (default), as a time of
    8e-3 tau, and as a rate of 8e-4 / tau: mu and phi independent of it?
Prints one JSON line per system and a table.
"""

import argparse
import json

from activegran import config
from activegran.simulation import Simulation


def main():
    p = argparse.ArgumentParser()
    p.add_argument("-N", "--particles", type=int, default=400)
    p.add_argument("--strain", type=float, default=6.0)
    a = p.parse_args()
    base = config.load(overrides={"system.particles": a.particles, "run.strain": a.strain,
                                  "run.transient_strain": a.strain / 3})
    cases = [
        ("I=0.32 A=0", dict(flow__inertial_number=0.32, flow__activity=0.0)),
        ("I=0.32 A=0.5", dict(flow__inertial_number=0.32, flow__activity=0.5)),
        ("I=0.32 A=1", dict(flow__inertial_number=0.32, flow__activity=1.0)),
        ("I=0.1 A=0.5 loco time 8e-4", dict(flow__inertial_number=0.1, flow__activity=0.5)),
        ("I=0.1 A=0.5 loco time 8e-3", dict(flow__inertial_number=0.1, flow__activity=0.5,
                                            locostat__constant=8e-3)),
        ("I=0.1 A=0.5 loco rate 8e-4", dict(flow__inertial_number=0.1, flow__activity=0.5,
                                            locostat__reading="rate")),
    ]
    sim = Simulation([base.replace(**kw) for _, kw in cases])
    rows = sim.run(progress=True)
    for (name, _), r in zip(cases, rows):
        keep = ("mu", "mu_err", "phi", "phi_err", "sigma_yy", "sigma_yy_err", "delta_z")
        print(json.dumps({"case": name, **{k: round(float(r[k]), 5) for k in keep}}))


if __name__ == "__main__":
    main()
