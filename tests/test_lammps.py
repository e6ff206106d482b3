"""The LAMMPS peer without LAMMPS (activegran.lammps): the data files and inputs it writes against
golden copies (tests/data/lammps, made by make_golden.py), the logs of those inputs recorded with
stock LAMMPS (22 Jul 2025 - Update 4), the contact law's mapping and the comparison tables."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from activegran import config, lammps, units

DATA = Path(__file__).parent / "data" / "lammps"


def golden():
    spec = importlib.util.spec_from_file_location("make_golden", DATA / "make_golden.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("case", ["passive", "active"])
def test_the_data_file_and_inputs_are_the_golden_ones(case):
    """Any change to what LAMMPS is told turns this red: if it is meant, rerun
    tests/data/lammps/make_golden.py and say why in the commit."""
    for name, text in golden().outputs(case).items():
        assert text == (DATA / name).read_text(), name


def test_the_data_file_holds_the_packing_and_the_affine_profile():
    g = golden()
    p = g.packing()
    cfg = config.load(overrides=g.CASES["active"])
    d = units.derive(cfg)
    text, centres = lammps.data_text(p, cfg, d.shear_rate, 3)
    lines = text.splitlines()
    atoms = lines[lines.index("Atoms # hybrid sphere dipole") + 2:][:40]
    first = [float(v) for v in atoms[0].split()]
    assert first[2:4] == pytest.approx(p["x"][0]) and first[5] == pytest.approx(p["diameter"][0])
    assert first[8:10] == pytest.approx([np.cos(p["theta"][0]), np.sin(p["theta"][0])])
    vel = lines[lines.index("Velocities") + 2:][:40]
    v0 = [float(x) for x in vel[0].split()]
    assert v0[1] == pytest.approx(p["u"][0, 0] + d.shear_rate * p["x"][0, 1])
    assert v0[6] == pytest.approx(p["omega"][0])
    assert f"{p['box'][2]:.16g} 0 0 xy xz yz" in lines
    types, _ = lammps.diameter_types(p["diameter"], 0.8, 1.2, 3)
    assert len(centres) == 3 and set(types) <= {1, 2, 3}


def test_the_recorded_logs_give_their_loop_times():
    """The logs stock LAMMPS wrote running the golden passive and active inputs on one rank:
    the last run's seconds, steps and atoms."""
    t, steps, atoms = lammps.loop_time((DATA / "passive.log").read_text())
    assert (steps, atoms) == (1000, 40) and t == pytest.approx(0.0116655)
    t, steps, atoms = lammps.loop_time((DATA / "active.log").read_text())
    assert (steps, atoms) == (1000, 40) and 0 < t < 1
    assert "ERROR" not in (DATA / "active.log").read_text()
    with pytest.raises(lammps.CompareError, match="no 'Loop time' line"):
        lammps.loop_time("LAMMPS (22 Jul 2025)\nERROR: something\n")


def test_the_damping_maps_onto_lammps_as_documented():
    """standard: LAMMPS's coeff_restitution e; exact: mass_velocity with eta = 2 b sqrt(k_n /
    m_eff) of the bins' centre diameters, one pair_coeff per pair of types."""
    cfg = config.load(overrides={"contact.damping_calibration": "standard"})
    lines, note = lammps.pair_coefficients(cfg, units.derive(cfg), [1.0])
    assert lines == [f"pair_coeff * * hooke 10000 {cfg.contact.restitution:.16g} damping "
                     f"coeff_restitution tangential linear_history 5000 0.0 0.4 limit_damping"]
    cfg = config.load()
    d = units.derive(cfg)
    lines, _ = lammps.pair_coefficients(cfg, d, [0.9, 1.1])
    assert len(lines) == 3 and lines[1].startswith("pair_coeff 1 2 hooke 10000 ")
    m = np.pi * np.array([0.9, 1.1]) ** 2 / 4
    m_eff = m[0] * m[1] / m.sum()
    eta = float(lines[1].split()[5])
    assert eta == pytest.approx(2 * d.damping_ratio * np.sqrt(1e4 / m_eff), rel=1e-14)


def test_the_comparison_rows_wrap_angles_and_mark_raw_ones():
    ag = {"mu": 0.1, "mu_err": 0.01, "axis_ex": 89.0, "axis_ex_err": 1.0}
    lm = {"mu": 0.13, "mu_err": 0.01, "axis_ex": float("nan"), "axis_ex_raw": -89.0}
    rows = {r[1]: r for r in lammps.comparison_rows(ag, lm, active=True)}
    assert rows["mu"][6] == pytest.approx(0.03)
    assert rows["mu"][7] == pytest.approx(0.03 / np.hypot(0.01, 0.01))
    label, _, a, ea, b, eb, diff, _ = rows["axis_ex"]
    assert eb == "raw" and diff == pytest.approx(2.0)        # across the 180-degree wrap
    table = lammps.markdown_table(ag, lm, active=False)
    assert table.splitlines()[2].startswith("| mu | 0.1000 ± 0.0100 | 0.1300 ± 0.0100 | +0.0300")
