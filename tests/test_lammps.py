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


def test_compare_lammps_seeds_takes_the_spread_of_the_runs():
    """--seeds: each code's mean over runs of one case and its standard error from the runs'
    own spread (sample standard deviation / sqrt(n)), not from one run's block errors."""
    cl = lammps

    def run(mu_ag, mu_lm, inertial_number=0.01):
        return {"inertial_number": inertial_number, "particles": 1000,
                "physics": {"activity": 0.3, "strain": 10.0,
                            "activegran": {"mu": mu_ag, "mu_err": 1e-4},
                            "lammps": {"mu": mu_lm, "mu_err": 1e-4}}}

    table = cl.seed_table([run(0.1, 0.2), run(0.2, 0.2), run(0.3, 0.2)])
    row = next(line for line in table.splitlines() if line.startswith("| mu |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == "0.1000, 0.2000, 0.3000"
    assert cells[2] == "0.2000 ± 0.0577"            # sd 0.1 (n - 1) over sqrt(3)
    assert cells[4] == "0.2000 ± 0.0000" and cells[5] == "+0.0000"
    with pytest.raises(cl.CompareError, match="not of one case"):
        cl.seed_table([run(0.1, 0.2), run(0.2, 0.2, inertial_number=0.1)])
    with pytest.raises(cl.CompareError, match="at least two"):
        cl.seed_table([run(0.1, 0.2)])


def test_the_throughput_table_takes_each_rate_s_median_over_the_rounds():
    from activegran.lammps.compare import median_rows

    rounds = [[dict(code="LAMMPS", count=1, rate=r), dict(code="activegran", count=1, rate=2 * r)]
              for r in (3.0, 1.0, 2.0)]
    rows = median_rows(rounds)
    assert [r["rate"] for r in rows] == [2.0, 4.0]
    assert rows[0]["rates"] == [3.0, 1.0, 2.0]


def test_the_comparison_refuses_options_it_cannot_run():
    import argparse

    from activegran.lammps.compare import check_args

    cfg = config.load()
    args = argparse.Namespace(physics=False, transient=1.0, strain=4.0, repeat=1, workers=[],
                              no_throughput=True)
    with pytest.raises(lammps.CompareError, match="nothing to do"):
        check_args(args, cfg)
    with pytest.raises(lammps.CompareError, match="--transient"):
        check_args(argparse.Namespace(**{**vars(args), "physics": True, "transient": 5.0}), cfg)
    with pytest.raises(lammps.CompareError, match="disks"):
        check_args(args, cfg.replace(system__body="sphere"))


@pytest.mark.slow
def test_the_activegran_worker_times_sheared_steps_in_a_process_of_its_own(tmp_path):
    """The worker of the comparison (python -m activegran.lammps.worker) prepares, exports the
    packing LAMMPS starts from and times the steps; its result comes back as one JSON line."""
    import io

    from activegran.lammps.worker import run_worker

    spec = dict(mode="bench", overrides={"system.particles": 40, "flow.inertial_number": 0.1},
                threads=1, batches=2, steps=20, warmup=10, packing=str(tmp_path / "p.npz"))
    res = run_worker(spec, io.StringIO())
    assert res["steps"] == 20 and res["batches"] == 2 and res["particle_steps_per_s"] > 0
    packing = np.load(tmp_path / "p.npz")
    assert packing["x"].shape == (40, 2) and 0.5 < float(packing["phi"]) < 0.95
