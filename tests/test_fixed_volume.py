"""The constant-volume campaign's analysis (activegran.analysis.fixed_volume) on a constructed
campaign with a known G_c(phi) and a maximum of G(Gamma) at Gamma = 0.8."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from activegran.analysis import fixed_volume

PHI_T, SLOPE, PEAK = 0.77, 5.0, 0.8
GAMMAS = (0.01, 0.03, 0.1, 0.3, 1.0, 3.0)


def g_of(phi, gamma):
    return SLOPE * max(PHI_T - phi, 0.0) + gamma * math.exp(-gamma / PEAK)


def campaign(volumes=(0.70, 0.72, 0.74, 0.76, 0.78, 0.80), spread=0.01):
    """Rows as a sweep index has them: I = Gamma at A = 1 up to Gamma = 0.3, then I = 0.3 and
    A = (0.3 / Gamma)^2; two seeds whose mu differ by +-spread."""
    rows = {k: [] for k in ("inertial_number", "activity", "mu", "mu_err", "phi", "seed")}
    for phi in volumes:
        for gamma in GAMMAS:
            inertial, activity = (gamma, 1.0) if gamma <= 0.3 else (0.3, (0.3 / gamma) ** 2)
            mu = math.sqrt(activity) * inertial / g_of(phi, gamma)
            for seed, sign in ((1, 1.0), (2, -1.0)):
                for k, v in (("inertial_number", inertial), ("activity", activity),
                             ("mu", mu * (1 + sign * spread)), ("mu_err", 0.01 * mu),
                             ("phi", phi + 1e-7 * sign), ("seed", seed)):
                    rows[k].append(v)
    return {k: np.array(v, dtype=float) for k, v in rows.items()}


def test_fluidity_groups_volumes_and_gammas_and_averages_the_seeds():
    f = fixed_volume.fluidity(campaign())
    np.testing.assert_allclose(f.phi, [0.70, 0.72, 0.74, 0.76, 0.78, 0.80])
    for k, phi in enumerate(f.phi):
        np.testing.assert_allclose(f.gamma[k], GAMMAS, rtol=1e-12)
        want = [g_of(phi, gm) for gm in GAMMAS]
        # the mean of G at mu (1 +- 0.01): G (1 + 1e-4 + ...)
        np.testing.assert_allclose(f.g[k], want, rtol=2e-4)
        np.testing.assert_allclose(f.g_err[k], np.array(f.g[k]) * 0.01 / math.sqrt(2),
                                   rtol=0.03)
        assert list(f.seeds[k]) == [2] * len(GAMMAS)


def test_critical_fluidity_and_phi_t_are_recovered():
    """G_c from the three smallest Gamma, the maximum of G near Gamma = 0.8 (interior), and
    phi_t where the fluid side's line through G_c crosses zero: 0.77."""
    r = fixed_volume.analyse(campaign())
    for row in r["volumes"]:
        want = SLOPE * max(PHI_T - row["phi"], 0.0)
        assert row["g_c"] == pytest.approx(want, abs=0.01)
        if row["phi"] >= PHI_T:
            assert row["gamma_max"] == 1.0 and row["interior"]
    t = r["phi_t"]
    assert t.ok and t.params["root"] == pytest.approx(PHI_T, abs=2e-3)
    assert t.params["slope"] == pytest.approx(SLOPE, rel=0.02)
    assert 0 < t.errors["root"] < 0.01 and t.n_points == 6
    text = fixed_volume.markdown(r)
    assert "phi_t = 0.77" in text and text.count("\n| 0.") == 6


def test_phi_t_is_not_determined_outside_the_campaign():
    """Solid at every volume, fluid at every volume (phi_t denser than the densest), too few
    volumes: each with its reason."""
    solid = fixed_volume.transition([0.78, 0.79, 0.80], [0.0, 0.001, -0.001], [0.01] * 3)
    assert not solid.ok and "solid at every" in solid.reason
    fluid = fixed_volume.analyse(campaign(volumes=(0.70, 0.72, 0.74)))["phi_t"]
    assert not fluid.ok and "denser than the campaign" in fluid.reason
    few = fixed_volume.transition([0.70, 0.72], [0.3, 0.2], [0.01, 0.01])
    assert not few.ok and "needs three" in few.reason
    r = fixed_volume.analyse(campaign(volumes=(0.70, 0.72, 0.74)))
    assert "phi_t not determined" in fixed_volume.markdown(r)


def test_a_g_c_near_zero_with_a_tiny_error_counts_as_zero():
    """G_c falling on a line to zero at 0.81, the densest volume a little above zero with a
    line-fit error far below the model's (a solid's G_c is zero only as the line's limit):
    phi_t = 0.81, not "denser than the campaign"; red when the error floor or the zero
    tolerance goes (zero_tolerance = 0)."""
    phi = np.array([0.70, 0.74, 0.77, 0.80, 0.82])
    g_c = np.r_[5.0 * (0.81 - phi[:4]), 0.0008]
    err = np.array([0.02, 0.02, 0.003, 0.001, 0.0001])
    t = fixed_volume.transition(phi, g_c, err)
    assert t.ok and t.params["root"] == pytest.approx(0.81, abs=3e-3)
    strict = fixed_volume.transition(phi, g_c, err, zero_tolerance=0.0)
    assert not strict.ok and "denser than the campaign" in strict.reason


def test_rows_without_a_positive_mu_are_left_out_and_figures_are_drawn(tmp_path):
    t = campaign(volumes=(0.70, 0.72, 0.80))
    t["mu"][0] = -0.01
    f = fixed_volume.fluidity(t)
    assert f.seeds[0][0] == 1                        # one seed left at the smallest Gamma
    fixed_volume.figures(fixed_volume.analyse(t), tmp_path)
    for name in ("g_of_gamma.png", "g_c_of_phi.png"):
        assert (tmp_path / name).stat().st_size > 1000


def test_left_out_points_are_the_longest_runs_no_kept_run_replaces(tmp_path):
    """A volume's Gamma = 0.003 with two lengths (the longer is drawn), one with mu < 0 (no G),
    and a left-out run whose volume, Gamma and seed a kept run has (not drawn)."""
    def rows(*entries):
        keys = ("phi", "inertial_number", "activity", "seed", "strain_averaged", "mu",
                "mu_err", "delta_z")
        return {k: np.array([e[i] for e in entries], float) for i, k in enumerate(keys)}

    kept = rows((0.78, 0.01, 1.0, 1, 20, 0.10, 0.01, 0.4))
    left = rows((0.78, 0.003, 1.0, 1, 20, 0.15, 0.01, -0.2),
                (0.78, 0.003, 1.0, 1, 40, 0.12, 0.01, -0.1),
                (0.76, 0.003, 1.0, 2, 40, -0.04, 0.01, -0.5),
                (0.78, 0.01, 1.0, 1, 40, 0.20, 0.01, 0.3))
    points = fixed_volume.left_out_points(kept, left)
    assert [(p["phi"], p["gamma"], p["strain"]) for p in points] == [
        (0.76, 0.003, 40.0), (0.78, 0.003, 40.0)]
    assert math.isnan(points[0]["g"])
    assert points[1]["g"] == pytest.approx(0.003 / 0.12)
    assert points[1]["g_err"] == pytest.approx(0.003 / 0.12 * 0.01 / 0.12)
    t = campaign(volumes=(0.70, 0.72, 0.78))
    fixed_volume.figures(fixed_volume.analyse(t), tmp_path, points)
    assert (tmp_path / "g_of_gamma.png").stat().st_size > 1000


def test_every_shipped_sweep_file_loads_and_the_constant_volume_one_fixes_the_box():
    from pathlib import Path

    from activegran.sweep import spec

    folder = Path(__file__).parents[1] / "scripts" / "sweeps"
    for path in sorted(folder.glob("*.toml")):
        assert spec.load(path).points, path.name
    points = spec.load(folder / "constant_volume.toml").points
    assert len(points) == 73   # 8 area fractions x 6 Gamma, 0.82 at the 3 smallest, 12 longer,
    #                            4 at Gamma = 0.003, 3 of those longer, 3 of them with seed 2
    assert all(not p.config.barostat.enabled and p.config.barostat.area_fraction > 0
               for p in points)
    short = [p for p in points if p.config.run.strain == 22.0 and
             p.config.flow.inertial_number >= 0.01]
    gammas = {round(p.config.flow.inertial_number / math.sqrt(p.config.flow.activity), 6)
              for p in short}
    assert len(short) == 51 and gammas == set(GAMMAS)
    # the points continued to a strain of 40 are the campaign's own but for the strain

    def but_strain(p):
        return repr(dataclasses.replace(p.config, run=dataclasses.replace(p.config.run,
                                                                          strain=0.0)))

    slower = [p for p in points if p.config.flow.inertial_number == 0.003]
    first = [p for p in slower if p.config.run.strain == 22.0]
    assert sorted(p.config.barostat.area_fraction for p in first) == [0.76, 0.77, 0.78, 0.80]
    longer = [p for p in points if p.config.run.strain == 42.0 and p.config.system.seed == 1]
    assert len(longer) == 15 and {but_strain(p) for p in longer} <= {
        but_strain(p) for p in short + first}
    again = [p for p in points if p.config.system.seed != 1]
    assert sorted((p.config.barostat.area_fraction, p.config.flow.inertial_number,
                   p.config.run.strain) for p in again) == [
        (0.76, 0.003, 42.0), (0.77, 0.003, 42.0), (0.78, 0.003, 42.0)]


def test_the_study_script_reads_an_index_and_writes_the_report(tmp_path, capsys):
    import importlib.util
    import json

    from activegran.analysis.sweep_index import REQUIRED_COLUMNS
    from tests.test_analysis import write_csv

    t = campaign()
    n = len(t["mu"])
    table = {c: np.full(n, np.nan) for c in REQUIRED_COLUMNS}
    table.update(t, stationary=np.ones(n), homogeneous=np.ones(n))
    table["homogeneous"][0] = 0.0
    (tmp_path / "cv").mkdir()
    write_csv(table, tmp_path / "cv" / "index.csv")
    path = Path(__file__).parents[1] / "scripts" / "constant_volume_study.py"
    spec = importlib.util.spec_from_file_location("constant_volume_study", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main([str(tmp_path / "cv"), "-o", str(tmp_path / "out")]) == 0
    text = capsys.readouterr().out
    assert f"{n - 1} of {n} points steady and homogeneous" in text and "Left out" in text
    fit = json.loads((tmp_path / "out" / "fit.json").read_text())
    assert fit["phi_t"]["root"]["value"] == pytest.approx(PHI_T, abs=2e-3)
    assert (tmp_path / "out" / "report.md").read_text() + "\n" == text
    assert "pressure_view" not in fit
    table["sigma_yy"] = 1.0 / (1.2 - 5.0 * (table["phi"] - 0.70))
    write_csv(table, tmp_path / "cv" / "index.csv")
    assert mod.main([str(tmp_path / "cv"), "-o", str(tmp_path / "out"), "--a-t", "0.95"]) == 0
    assert "Where A' falls through A_t" in capsys.readouterr().out
    fit = json.loads((tmp_path / "out" / "fit.json").read_text())
    assert fit["pressure_view"]["crossings"][0]["phi_t_p"] == pytest.approx(0.75, abs=1e-6)
    assert mod.main([str(tmp_path / "cv"), "--a-t", "0.95", "--reference",
                     str(tmp_path / "cv" / "index.csv")]) == 0
    assert "pressure-controlled runs at (I', A') |" in capsys.readouterr().out
    assert mod.main([str(tmp_path / "cv"), "--a-t", "0.95", "--reference",
                     str(tmp_path / "nowhere")]) == 1
    assert mod.main([str(tmp_path / "nowhere")]) == 1


def test_pressure_view_puts_each_volume_at_its_own_pressure():
    """A volume's own pressure P' = sigma_yy makes its activity A' = A P / P': with
    sigma_yy = 1 / (1.2 - 5 (phi - 0.70)) at A = 1, A' = 1.2 - 5 (phi - 0.70) falls through
    A_t = 0.95 at phi = 0.75 exactly (between the volumes 0.74 and 0.76), at every Gamma that
    has A = 1; I' = I sqrt(P / P') and mu' = mu P / P'."""
    t = campaign()
    t["sigma_yy"] = 1.0 / (1.2 - 5.0 * (t["phi"] - 0.70))
    view = fixed_volume.pressure_view(t, 0.95)
    for c in view["crossings"]:
        if c["gamma"] <= 0.3:
            assert c["phi_t_p"] == pytest.approx(0.75, abs=1e-6), c
    k = 7                                     # every row is a point, in the table's order
    p = view["points"][k]
    assert p["phi"] == round(t["phi"][k], 4) and len(view["points"]) == len(t["mu"])
    assert p["activity"] == pytest.approx(t["activity"][k] / t["sigma_yy"][k], rel=1e-6)
    assert p["inertial_number"] == pytest.approx(t["inertial_number"][k] / math.sqrt(t["sigma_yy"][k]),
                                                 rel=1e-6)
    assert p["mu"] == pytest.approx(t["mu"][k] / t["sigma_yy"][k], rel=1e-6)
    text = fixed_volume.pressure_markdown(view, fixed_volume.analyse(t))
    assert "| 0.74 | 0.01 |" in text and "fluid (A' > A_t)" in text and "solid (A' < A_t)" in text
    assert "Gamma = 0.01: phi_t_p = 0.7500" in text and "pressure-controlled runs at" not in text
    # pressure-controlled runs whose phi is linear in (log I, A): phi_p at (I', A') exactly
    li, aa = np.meshgrid(np.linspace(-3.5, 0, 8), np.linspace(0, 1.5, 7))
    ref = {"inertial_number": 10 ** li.ravel(), "activity": aa.ravel(),
           "phi": 0.82 - 0.1 * aa.ravel() - 0.01 * li.ravel()}
    view = fixed_volume.pressure_view(t, 0.95, ref)
    for q in view["points"]:
        want = 0.82 - 0.1 * q["activity"] - 0.01 * math.log10(q["inertial_number"])
        inside = q["activity"] <= 1.5 and q["inertial_number"] <= 1.0
        assert (q["phi_p"] == pytest.approx(want, abs=1e-9)) if inside else math.isnan(q["phi_p"])
    assert "pressure-controlled runs at (I', A') |" in fixed_volume.pressure_markdown(view)
