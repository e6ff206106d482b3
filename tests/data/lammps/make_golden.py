"""Writes the LAMMPS peer's golden files (tests/test_lammps.py): the data file and inputs of two
small cases, a passive one (standard damping calibration, one diameter bin) and an active one
(exact calibration, three bins, the contact + kinetic barostat).  Rerun it only when the
mapping to LAMMPS is meant to change, and say why in the commit:

    python tests/data/lammps/make_golden.py
"""

from pathlib import Path

import numpy as np

from activegran import config, lammps, units

HERE = Path(__file__).parent
CASES = {
    "passive": {"system.particles": 40, "contact.damping_calibration": "standard",
                "flow.inertial_number": 0.1},
    "active": {"system.particles": 40, "flow.activity": 0.6, "flow.inertial_number": 0.01,
               "barostat.stress": "total"},
}


def packing(seed=3):
    """A fixed hand-made packing of 40 grains on an 8 x 5 grid of spacing 1.05, none touching
    (diameters 0.8-0.95), with random velocities, spins and axes."""
    rng = np.random.default_rng(seed)
    lx, ly = 8.4, 5.25
    g = np.stack(np.meshgrid(np.arange(8), np.arange(5)), axis=-1).reshape(-1, 2)
    x = (g + 0.5) * [lx / 8, ly / 5] - [lx / 2, ly / 2] + rng.uniform(-0.02, 0.02, (40, 2))
    return dict(x=x, u=rng.normal(0, 0.1, (40, 2)), omega=rng.normal(0, 0.5, 40),
                diameter=rng.uniform(0.8, 0.95, 40), theta=rng.uniform(0, 2 * np.pi, 40),
                box=(lx, ly, 0.125))


def outputs(name):
    cfg = config.load(overrides=CASES[name])
    d = units.derive(cfg)
    bins = 1 if name == "passive" else 3
    text, centres = lammps.data_text(packing(), cfg, d.shear_rate, bins)
    sample, _ = lammps.lammps_sample_steps(cfg, d)
    return {f"{name}.data": text,
            f"{name}.in": lammps.lammps_input(cfg, d, centres, warmup=100, steps=1000,
                                              physics=False),
            f"{name}.physics.in": lammps.lammps_input(cfg, d, centres, warmup=0, steps=1000,
                                                      physics=True, sample_steps=sample,
                                                      area=30.5)}


if __name__ == "__main__":
    for case in CASES:
        for file, text in outputs(case).items():
            (HERE / file).write_text(text)
            print(f"wrote {HERE / file}")
