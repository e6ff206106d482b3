"""Rheology analysis (docs/model.md 7): fits, constant-volume view, report. Fast, no Taichi."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from activegran.analysis import (
    REQUIRED_COLUMNS,
    ConstantVolume,
    FluidityLimit,
    IsostaticityCrossing,
    NewtonianRegime,
    NormalStressDifference,
    RheologyFits,
    RigidityTransition,
    analyze,
    fit_mu_of_i,
    fit_phi_of_i,
    line_root,
    load_index,
    make_report,
    maximal_fluidity,
    mu_of_i,
    pool_monotone,
    quasi_static,
    sign_changes,
)

REPLICAS = 200

# Synthetic rheology used by several tests (docs/model.md 7 laws with known parameters).
A_T = 0.5
MU_PLATEAU = 0.28
DELTA_MU, I_0 = 0.5, 0.05
PHI0, PHI_SLOPE_A, B = 0.80, 0.25, 0.4
C_SIGMA = 0.3


def mu_c_true(a):
    a = np.asarray(a, float)
    falling = MU_PLATEAU * (A_T - a) / (A_T - 0.2)
    return np.where(a <= 0.2, MU_PLATEAU, np.clip(falling, 0.0, None))


def synthetic_index(rng, activities=np.linspace(0, 1, 11), inertial=np.geomspace(3e-4, 0.3, 8),
                    noise=1e-3, histograms=True):
    """A full index table from known laws, with Gaussian noise of the quoted error."""
    a, i = (g.ravel() for g in np.meshgrid(activities, inertial, indexing="ij"))
    n = a.size
    err = np.full(n, noise)
    mu = mu_of_i(i, mu_c_true(a), DELTA_MU, I_0)
    phi = PHI0 - PHI_SLOPE_A * a - B * i
    delta_z = -0.3 + 0.8 * a + 2.0 * i
    table = {
        "inertial_number": i, "activity": a,
        "mu": mu + rng.normal(0, noise, n), "phi": phi + rng.normal(0, noise, n),
        "coordination": 3.5 - 0.8 * a, "sliding_fraction": 0.1 + 0.0 * a,
        "delta_z": delta_z + rng.normal(0, noise, n),
        "delta_sigma": C_SIGMA * np.clip(a - A_T, 0, None) + rng.normal(0, noise, n),
        "delta_sigma_ck": 2 * C_SIGMA * np.clip(a - A_T, 0, None) + rng.normal(0, noise, n),
        "axis_ex_raw": 30 * a, "amp_ex": 0.1 * a, "amp_ex_floor": np.full(n, 0.05),
        "angle_ev_raw": 10 + 5 * a, "amp_ev": 0.2 * a, "amp_ev_floor": np.full(n, 0.05),
        "frac_dz2": 0.1 + 0.4 * a, "strain_averaged": np.full(n, 120.0),
    }
    for angle, amp in (("axis_ex", "amp_ex"), ("angle_ev", "amp_ev")):   # NaN: undetermined
        table[angle] = np.where(table[amp] > table[amp + "_floor"], table[angle + "_raw"], np.nan)
        table[angle + "_err"] = np.where(np.isfinite(table[angle]), err, np.nan)
    for name in ("mu", "phi", "coordination", "sliding_fraction", "delta_z", "delta_sigma",
                 "delta_sigma_ck", "frac_dz2"):
        table[name + "_err"] = err.copy()
    if histograms:
        centres = np.linspace(-3, 3, 25)[:-1] + 0.125
        table["dz_hist"] = np.array([np.round(1000 * np.exp(-0.5 * ((centres - m) / 0.8) ** 2))
                                     for m in delta_z])
    return table


def write_csv(table, path):
    """What the sweep runner writes: a header, dz_hist as a JSON list string."""
    names = list(table)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for k in range(len(table["activity"])):
            w.writerow([json.dumps(table[c][k].tolist()) if c == "dz_hist" else table[c][k]
                        for c in names])


def coverage(estimates, errors, truth, k=2.0):
    estimates, errors = np.asarray(estimates), np.asarray(errors)
    return float(np.mean(np.abs(estimates - truth) <= k * errors))


# --------------------------------------------------------------------------- fits


def test_mu_fit_recovers_parameters_with_honest_errors():
    rng = np.random.default_rng(1)
    i = np.geomspace(1e-4, 0.3, 12)
    truth = {"mu_c": 0.25, "delta_mu": 0.35, "i_0": 0.03}
    truth["a"] = truth["delta_mu"] / truth["i_0"]
    clean = mu_of_i(i, truth["mu_c"], truth["delta_mu"], truth["i_0"])
    sigma = np.full(i.size, 0.005)
    fits = [fit_mu_of_i(i, clean + rng.normal(0, sigma), sigma) for _ in range(REPLICAS)]
    assert all(f.ok and f.weighted for f in fits)
    for name, value in truth.items():
        est = np.array([f.params[name] for f in fits])
        err = np.array([f.errors[name] for f in fits])
        assert np.all(np.isfinite(err)) and np.all(err > 0)
        assert 0.9 <= coverage(est, err, value) <= 0.99, name
        assert abs(np.median(est) - value) < 0.5 * np.median(err), name
    chi2 = np.array([f.chi2_red for f in fits])
    assert 0.8 < chi2.mean() < 1.2


def test_mu_fit_without_errors_and_with_too_few_points():
    i = np.geomspace(1e-3, 0.3, 6)
    mu = mu_of_i(i, 0.2, 0.3, 0.02)
    fit = fit_mu_of_i(i, mu, None)
    assert fit.ok and not fit.weighted and np.isnan(fit.chi2_red)
    np.testing.assert_allclose([fit.params[n] for n in ("mu_c", "delta_mu", "i_0")],
                               [0.2, 0.3, 0.02], rtol=1e-5)
    # a NaN error bar makes the series unweighted rather than dropping the fit
    assert not fit_mu_of_i(i, mu, np.r_[np.nan, np.ones(5)]).weighted
    few = fit_mu_of_i(i[:2], mu[:2], np.full(2, 0.01))
    assert not few.ok and "distinct I" in few.reason and np.isnan(few.params["mu_c"])
    d = few.as_dict()
    assert d["mu_c"]["value"] is None and d["reason"]


def test_mu_fit_newtonian_branch_has_mu_c_at_its_bound():
    i = np.geomspace(1e-3, 0.3, 8)
    mu = mu_of_i(i, 0.0, 0.6, 0.1)
    fit = fit_mu_of_i(i, mu + 1e-4 * np.sin(7 * i), np.full(i.size, 1e-4))
    assert fit.ok and fit.params["mu_c"] < 1e-3
    assert fit.params["a"] == pytest.approx(6.0, rel=1e-2)
    assert fit.note and "mu_c" in fit.note


def test_phi_fit_recovers_parameters_with_honest_errors():
    rng = np.random.default_rng(2)
    i = np.geomspace(1e-4, 0.3, 8)
    sigma = np.full(i.size, 2e-3)
    fits = [fit_phi_of_i(i, 0.81 - 0.37 * i + rng.normal(0, sigma), sigma)
            for _ in range(REPLICAS)]
    for name, value in (("phi_c", 0.81), ("b", 0.37)):
        est = [f.params[name] for f in fits]
        err = [f.errors[name] for f in fits]
        assert 0.9 <= coverage(est, err, value) <= 0.99
    assert not fit_phi_of_i([0.01], [0.8]).ok


def test_rheology_fits_per_activity():
    table = synthetic_index(np.random.default_rng(3))
    rheo = RheologyFits().compute(table)
    np.testing.assert_allclose(rheo.activity, np.linspace(0, 1, 11))
    mu_c, mu_c_err = rheo.values("mu_c")
    assert np.all(np.abs(mu_c - mu_c_true(rheo.activity)) < 4 * mu_c_err + 1e-3)
    phi_c, phi_c_err = rheo.values("phi_c")
    np.testing.assert_allclose(phi_c, PHI0 - PHI_SLOPE_A * rheo.activity, atol=5 * phi_c_err.max())
    b, _ = rheo.values("b")
    np.testing.assert_allclose(b, B, atol=0.02)


# --------------------------------------------------------------------------- transitions


def test_rigidity_transition_recovers_a_t_with_honest_error():
    """The hinge's root over replicas of a noisy mu_c(A): unbiased, and its bootstrap error
    the size of the replicas' scatter; the line through the falling part agrees."""
    rng = np.random.default_rng(4)
    a = np.linspace(0, 1, 21)
    sigma = np.full(a.size, 0.005)
    results = []
    for _ in range(30):
        mu_c = np.clip(mu_c_true(a) + rng.normal(0, sigma), 0, None)
        rig = RigidityTransition(bootstrap=60).compute(a, mu_c, sigma)
        assert rig.fit.ok and rig.line.ok
        # on the fall: above the plateau's end (0.2), below A_t
        assert np.all((rig.activity[rig.used] > 0.15) & (rig.activity[rig.used] <= A_T))
        results.append((rig.a_t, rig.a_t_err, rig.line.params["root"]))
    est, err, line = np.array(results).T
    assert abs(est.mean() - A_T) < 3 * est.std() / np.sqrt(est.size)
    assert 0.6 < np.median(err) / est.std() < 1.6
    assert coverage(est, err, A_T) >= 0.8
    assert np.median(err) < 0.01
    np.testing.assert_allclose(line, est, atol=0.01)


def test_rigidity_transition_with_one_point_on_the_fall():
    """The campaign's mu_c(A) at N = 1000 (one point between the plateau and the zeros): the
    line through the falling part cannot be made, the hinge can, and its root lies between
    the last point above zero and the first at zero, with an error under that interval."""
    a = np.array([0.0, 0.2, 0.4, 0.5, 0.6, 0.7, 0.8, 1.0])
    mu_c = np.array([0.2583, 0.2044, 0.0645, 0.0101, 0.0, 0.0, 0.0, 0.0])
    err = np.array([0.0025, 0.0118, 0.0191, 0.0116, 0.0095, 0.0023, 0.0024, 0.0020])
    rig = RigidityTransition().compute(a, mu_c, err)
    assert not rig.line.ok and "1 point(s) on its falling part" in rig.line.reason
    assert rig.fit.ok and 0.45 < rig.a_t < 0.6 and 0 < rig.a_t_err < 0.05
    assert list(rig.activity[rig.used]) == [0.2, 0.4, 0.5]
    assert rig.fit.params["plateau"] == pytest.approx(0.258, abs=0.005)
    # the same points shifted by 0.1 in A: the root moves with them
    moved = RigidityTransition().compute(a + 0.1, mu_c, err)
    assert moved.a_t == pytest.approx(rig.a_t + 0.1, abs=0.002)


def test_rigidity_transition_without_a_zero_says_why():
    a = np.linspace(0, 0.2, 5)
    rig = RigidityTransition().compute(a, np.full(5, 0.28), np.full(5, 0.01))
    assert not rig.fit.ok and np.isnan(rig.a_t) and "not reached zero" in rig.reason
    falling = RigidityTransition().compute(a, 0.28 - a, np.full(5, 0.01))   # still falling
    assert not falling.fit.ok and "extrapolation" in falling.reason
    assert not RigidityTransition().compute([0.0], [0.3]).fit.ok


def test_rigidity_transition_with_no_point_on_the_fall_is_only_bracketed():
    """A plateau at A = 0 and zeros from 0.7 on, nothing between: the hinge's root could be
    anywhere in (0, 0.7], so A_t is not determined; the bracket is (0, 0.7] (the point at
    0.7 counts although it is among the two smallest activities) and the fits above the
    transition start from 0.7.  One point on the fall (0.2 at A = 0.4) determines it."""
    a = np.array([0.0, 0.7, 0.8, 1.0])
    rig = RigidityTransition().compute(a, np.array([0.26, 0.0, 0.0, 0.001]), np.full(4, 0.003))
    assert not rig.fit.ok and np.isnan(rig.a_t) and "no point on its fall" in rig.reason
    assert rig.bracket == (0.0, 0.7)
    assert rig.threshold()[0] == 0.7
    flat = RigidityTransition().compute(np.array([0.0, 0.2, 0.7, 0.8, 1.0]),
                                        np.array([0.26, 0.25, 0.0, 0.0, 0.0]), np.full(5, 0.003))
    assert "no point on its fall" in flat.reason          # 0.25 is on the plateau (0.02)
    a5 = np.array([0.0, 0.2, 0.4, 0.7, 0.8, 1.0])
    one = RigidityTransition().compute(a5, np.array([0.26, 0.26, 0.13, 0.0, 0.0, 0.0]),
                                       np.full(6, 0.003))
    assert one.fit.ok and 0.4 < one.a_t <= 0.7


def test_sign_change_located_with_propagated_error():
    a = np.linspace(0, 1, 11)
    crossings = sign_changes(a, -0.3 + 0.8 * a)  # exact root at 0.375
    assert len(crossings) == 1 and crossings[0][0] == pytest.approx(0.375)
    # the propagated error matches the scatter of the interpolated root
    rng = np.random.default_rng(5)
    s = np.full(a.size, 0.005)  # small against the bracketing values: linear regime
    roots = [sign_changes(a, -0.3 + 0.8 * a + rng.normal(0, s), s) for _ in range(2000)]
    single = [r[0] for r in roots if len(r) == 1]
    x0, e0 = np.array(single).T
    assert np.std(x0) == pytest.approx(np.median(e0), rel=0.15)
    assert abs(np.mean(x0) - 0.375) < 0.01
    iso = IsostaticityCrossing().compute(a, -0.3 + 0.8 * a, s)
    assert iso.a_iso == pytest.approx(0.375) and iso.a_iso_err > 0 and iso.reason is None
    none = IsostaticityCrossing().compute(a, 1 + a)
    assert np.isnan(none.a_iso) and "does not change sign" in none.reason
    # two crossings both reported, in ascending A
    assert [round(x, 6) for x, _ in sign_changes(a, np.abs(a - 0.5) - 0.25)] == [0.25, 0.75]


def test_delta_z_extrapolated_to_zero_inertial_number():
    """delta_Z = d0(A) + c sqrt(I): the I -> 0 values are d0, the crossing where d0 turns
    from negative to positive (the loss of rigidity) is a_iso, every crossing is listed."""
    from activegran.analysis.fits import extrapolate_delta_z

    rng = np.random.default_rng(11)
    acts = np.array([0.0, 0.2, 0.4, 0.6, 0.8])
    d0 = np.array([0.1, -0.3, -0.2, 0.6, 1.2])      # crossings at A = 0.05 and 0.45
    rows = {"inertial_number": [], "activity": [], "delta_z": [], "delta_z_err": []}
    for a, d in zip(acts, d0):
        for i in (0.003, 0.01, 0.03, 0.1):
            rows["inertial_number"].append(i)
            rows["activity"].append(a)
            rows["delta_z"].append(d + 6.0 * np.sqrt(i) + rng.normal(0, 0.01))
            rows["delta_z_err"].append(0.01)
    table = {k: np.array(v) for k, v in rows.items()}
    q = extrapolate_delta_z(table, points=3)
    assert np.allclose(q["activity"], acts)
    assert np.all(np.abs(q["delta_z"] - d0) < 4 * q["delta_z_err"])
    assert np.all(q["delta_z_err"] < 0.05) and np.allclose(q["smallest_i"], 0.003)
    iso = IsostaticityCrossing().compute_from_index(table)
    assert [x for x, _ in iso.crossings] == pytest.approx([0.05, 0.45], abs=0.02)
    assert iso.a_iso == pytest.approx(0.4 + 0.2 * 0.2 / 0.8, abs=0.02)   # d0: -0.2 -> 0.6
    # at the smallest I alone delta_Z never changes sign here: the extrapolation matters
    assert not sign_changes(acts, d0 + 6.0 * np.sqrt(0.003))


def test_line_root_error_from_covariance():
    rng = np.random.default_rng(6)
    x = np.linspace(0.6, 0.75, 5)
    s = np.full(x.size, 0.05)
    res = [line_root(x, 8.0 * (0.8 - x) + rng.normal(0, s), s) for _ in range(REPLICAS)]
    est = [r.params["root"] for r in res]
    err = [r.errors["root"] for r in res]
    assert 0.9 <= coverage(est, err, 0.8) <= 0.99
    assert not line_root([1.0, 1.0], [0.0, 1.0]).ok


def test_newtonian_regime_and_normal_stress_difference():
    table = synthetic_index(np.random.default_rng(7), noise=1e-4)
    newt = NewtonianRegime(i_max=3e-3).compute(table, A_T)
    auto = NewtonianRegime().compute(table, A_T, {a: I_0 for a in newt.activity})
    np.testing.assert_allclose(auto.i_cut, 0.2 * I_0)
    np.testing.assert_allclose(auto.a[0], DELTA_MU / I_0, rtol=0.15)
    assert np.all(newt.activity > A_T)
    a, a_err = newt.a
    np.testing.assert_allclose(a, DELTA_MU / I_0, rtol=0.1)  # mu ~ a I at I << I_0
    slope, _ = newt.slope
    np.testing.assert_allclose(slope, 1.0, atol=0.1)
    assert "A_t not determined" in NewtonianRegime().compute(table, np.nan).reason

    qs = quasi_static(table)
    nsd = NormalStressDifference().compute(qs["activity"], qs["delta_sigma"],
                                           qs["delta_sigma_err"], A_T, 0.01)
    assert abs(nsd.c - C_SIGMA) < 3 * nsd.c_err
    assert nsd.free_fit.params["root"] == pytest.approx(A_T, abs=0.01)
    bare = NormalStressDifference().compute(qs["activity"], qs["delta_sigma"],
                                            qs["delta_sigma_err"], A_T)
    assert bare.c_err < nsd.c_err  # the A_t error is propagated into c
    assert not NormalStressDifference().compute(qs["activity"], qs["delta_sigma"], None,
                                                np.nan).fit.ok


# --------------------------------------------------------------------------- constant volume


def analytic_fluidity(phi, gamma, mu):
    """G(Gamma) at fixed phi for phi(I, A) = PHI0 - k A - B I (docs/model.md 1: I = Gamma sqrt(A)).

    With s = sqrt(A): k s^2 + B Gamma s - (PHI0 - phi) = 0, then G = s I / mu(I, A).
    """
    k = PHI_SLOPE_A
    s = (-B * gamma + np.sqrt((B * gamma) ** 2 + 4 * k * (PHI0 - phi))) / (2 * k)
    i = gamma * s
    return s * i / mu(i, s * s)


def test_constant_volume_interpolation_returns_known_fluidity():
    def mu(i, a):
        return mu_of_i(i, 0.02 + 0.3 * (1 - a), DELTA_MU, I_0)

    activities = np.linspace(0.05, 1.0, 20)
    inertial = np.geomspace(1e-4, 0.3, 80)
    a, i = (g.ravel() for g in np.meshgrid(activities, inertial, indexing="ij"))
    table = {"activity": a, "inertial_number": i, "mu": mu(i, a),
             "phi": PHI0 - PHI_SLOPE_A * a - B * i, "delta_z": a - 0.5,
             "mu_err": np.full(a.size, 1e-3), "phi_err": np.full(a.size, 1e-3)}
    phis = [0.62, 0.66, 0.70, 0.74]
    cv = ConstantVolume(phi_values=phis).compute(table)
    np.testing.assert_allclose(cv.phi, phis)
    assert cv.fluidity.shape == (4, 20)
    for k, phi in enumerate(phis):
        gamma, g, g_err = cv.curve(k)
        assert gamma.size >= 4
        np.testing.assert_allclose(g, analytic_fluidity(phi, gamma, mu), rtol=5e-3)
        assert np.all(np.isfinite(g_err) & (g_err > 0))
        # each A column: Gamma is I*(A) / sqrt(A) with I* = (phi_c(A) - phi) / B
        cols = np.isfinite(cv.gamma[k])
        i_star = (PHI0 - PHI_SLOPE_A * cv.activity[cols] - phi) / B
        np.testing.assert_allclose(cv.gamma[k][cols], i_star / np.sqrt(cv.activity[cols]),
                                   rtol=2e-3)
    # activity 0 is excluded (Gamma needs A > 0); default phi grid lies inside the data
    table0 = {n: np.r_[v, v[:5]] for n, v in table.items()}
    table0["activity"][-5:] = 0.0
    cv0 = ConstantVolume().compute(table0)
    assert np.all(cv0.activity > 0) and cv0.phi.size == 8
    assert np.nanmin(cv0.fluidity) > 0


def test_pool_monotone_removes_violations():
    phi = np.array([0.80, 0.79, 0.792, 0.77, 0.76])
    pooled, cols = pool_monotone(phi, {"x": np.arange(5.0)}, decreasing=True)
    assert np.all(np.diff(pooled) < 0)
    np.testing.assert_allclose(pooled, [0.80, 0.791, 0.77, 0.76])
    np.testing.assert_allclose(cols["x"], [0, 1.5, 3, 4])
    same, _ = pool_monotone(phi[[0, 1, 3, 4]], {}, decreasing=True)
    np.testing.assert_allclose(same, phi[[0, 1, 3, 4]])


def test_fluidity_limit_recovers_g_c_and_phi_t():
    rng = np.random.default_rng(8)
    phi = np.linspace(0.60, 0.76, 9)
    phi_t = 0.70
    g_c = np.clip(20.0 * (phi_t - phi), 0, None)
    gamma = np.tile(np.geomspace(1e-3, 1e-1, 6), (phi.size, 1))
    sigma = 1e-3
    fluidity = g_c[:, None] + 3.0 * gamma + rng.normal(0, sigma, gamma.shape)
    lim = FluidityLimit().compute(phi, gamma, fluidity, np.full(gamma.shape, sigma))
    est, err = lim.g_c
    assert np.all(np.abs(est - g_c) < 4 * err)
    assert abs(lim.phi_t - phi_t) < 3 * lim.phi_t_err + 1e-4
    assert np.all(phi[lim.used] < phi_t)
    empty = FluidityLimit().compute(phi[:1], gamma[:1, :1], fluidity[:1, :1])
    assert not empty.root_fit.ok and np.isnan(empty.phi_t)


def test_max_fluidity_line():
    gamma = np.geomspace(1e-3, 1.0, 13)
    peak = np.array([0.01, 0.1, 2.0])  # the last one lies beyond the sampled range
    g = np.exp(-0.5 * ((np.log(gamma)[None, :] - np.log(peak)[:, None]) / 0.8) ** 2)
    gamma_max, g_max, interior = maximal_fluidity(np.tile(gamma, (3, 1)), g)
    np.testing.assert_array_equal(interior, [True, True, False])
    np.testing.assert_allclose(gamma_max[:2], peak[:2], rtol=0.05)
    np.testing.assert_allclose(g_max[:2], 1.0, atol=0.02)
    assert gamma_max[2] == gamma[-1]


# --------------------------------------------------------------------------- io and report


def test_load_index_names_the_missing_column(tmp_path):
    table = synthetic_index(np.random.default_rng(9))
    for name in ("mu", "delta_z_err", "strain_averaged"):
        broken = {k: v for k, v in table.items() if k != name}
        with pytest.raises(ValueError, match=f"missing column '{name}'") as info:
            load_index(broken)
        assert "\n" not in str(info.value)
        write_csv(broken, tmp_path / "index.csv")
        with pytest.raises(ValueError, match=f"missing column '{name}'"):
            load_index(tmp_path)
    bad = dict(table, mu=np.array(["x"] * table["mu"].size, dtype=object))
    with pytest.raises(ValueError, match="column 'mu' row 0"):
        load_index(bad)


def test_load_index_csv_round_trip(tmp_path):
    table = synthetic_index(np.random.default_rng(10))
    table["run"] = np.array([f"run{k:03d}" for k in range(table["mu"].size)])
    write_csv(table, tmp_path / "index.csv")
    back = load_index(tmp_path / "index.csv")
    assert set(REQUIRED_COLUMNS) <= set(back)
    np.testing.assert_array_equal(back["mu"], table["mu"])
    np.testing.assert_array_equal(back["dz_hist"], table["dz_hist"])
    assert back["run"][3] == "run003"


def test_make_report_writes_every_file(tmp_path):
    table = synthetic_index(np.random.default_rng(11), noise=2e-3)
    write_csv(table, tmp_path / "index.csv")
    report = analyze(tmp_path, tmp_path / "report")
    out = tmp_path / "report"
    expected = ["mu_of_i", "phi_of_i", "mu_c_of_a", "mu_parameters_of_a", "newtonian",
                "phi_c_of_a", "delta_sigma_of_a", "delta_z_of_a", "angles_of_a",
                "stress_readings_of_a", "frac_dz2_of_a", "dz_histograms", "g_of_gamma",
                "g_c_of_phi", "phase_diagram_a_i", "phase_diagram_phi_gamma"]
    md = (out / "report.md").read_text()
    for name in expected:
        png = out / f"{name}.png"
        assert png.stat().st_size > 1000 and png.read_bytes()[:4] == b"\x89PNG"
        assert f"]({name}.png)" in md
    assert {p.name for p in report.files} == {f"{n}.png" for n in expected} | {
        "fit_parameters.csv", "fit_parameters.json", "report.md"}
    params = json.loads((out / "fit_parameters.json").read_text())
    a_t = params["rigidity_transition"]["A_t"]
    assert abs(a_t["value"] - A_T) < 4 * a_t["error"] + 0.01
    assert params["isostaticity"]["A_iso"]["value"] == pytest.approx(0.37, abs=0.02)
    assert params["normal_stress_difference"]["c"]["value"] == pytest.approx(C_SIGMA, rel=0.1)
    ck = params["normal_stress_difference_ck"]["c"]   # the contact + kinetic reading apart
    assert ck["value"] == pytest.approx(2 * C_SIGMA, rel=0.1)
    assert "delta_sigma_ck = c (A - A_t)" in md
    assert params["constant_volume"]["phi"] and params["per_activity"][0]["mu_of_i"]["mu_c"]
    with open(out / "fit_parameters.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {"A_t", "mu_c", "delta_mu", "i_0", "a", "phi_c", "b", "c", "phi_t", "G_c"} <= {
        r["parameter"] for r in rows}
    assert "A_t" in md and "±" in md


def test_a_t_cross_check_on_mu_at_the_smallest_i_keeps_activities_the_mu_fits_lose(tmp_path):
    """Two activities on the fall kept at the smallest I only (as a point that is steady and
    homogeneous there but not at the larger I): the mu(I) fits, which need three I, lose them,
    the hinge on mu at the smallest I keeps them and finds A_t there (mu(I) - mu_c at I =
    3e-4 is 0.003: a bias well under the tolerance)."""
    table = synthetic_index(np.random.default_rng(12))
    i_min = table["inertial_number"].min()
    keep = ~(np.isin(np.round(table["activity"], 6), [0.3, 0.4]) & (table["inertial_number"] > i_min))
    table = {k: v[keep] for k, v in table.items()}
    rt = make_report(table, tmp_path).parameters["rigidity_transition"]
    low = rt["at_smallest_i"]
    assert low["inertial_number"] == pytest.approx(i_min)
    assert {0.3, 0.4} <= set(np.round(low["activities"], 6))
    assert not {0.3, 0.4} & set(np.round(rt["activities_used"], 6))   # not in the mu_c fits
    assert low["A_t"]["value"] == pytest.approx(A_T, abs=0.015) and 0 < low["A_t"]["error"] < 0.05
    assert "The same hinge fitted to `mu` at the smallest inertial number" in (
        tmp_path / "report.md").read_text()


def test_stress_readings_figure_plots_each_reading_over_its_own_pressure():
    """friction mu_R / pressure_R and (sigma_xx - sigma_yy) / pressure_R per reading; an
    index without the readings gets a note instead."""
    from matplotlib.figure import Figure

    from activegran.analysis.figures import STRESS_READINGS, plot_stress_readings

    a = np.array([0.0, 0.5, 1.0])
    qs = {"activity": a, "mu": np.full(3, 0.3), "mu_err": np.full(3, 0.01),
          "delta_sigma": np.zeros(3), "delta_sigma_err": np.full(3, 0.01)}
    for k, (r, _) in enumerate(STRESS_READINGS):
        qs[f"pressure_{r}"] = 1.0 + (k + 1) * a
        qs[f"mu_{r}"] = 0.3 - 0.1 * a
        qs[f"delta_sigma_{r}"] = 0.05 * (k + 1) * a
        for q in ("pressure", "mu", "delta_sigma"):
            qs[f"{q}_{r}_err"] = np.full(3, 0.01)
    ax_mu, ax_ds = Figure().subplots(1, 2)
    plot_stress_readings(ax_mu, ax_ds, qs)
    lines_mu = [ln.get_ydata() for ln in ax_mu.get_lines()]
    lines_ds = [ln.get_ydata() for ln in ax_ds.get_lines()]
    for r, _ in STRESS_READINGS:
        want_mu = qs[f"mu_{r}"] / qs[f"pressure_{r}"]
        want_ds = qs[f"delta_sigma_{r}"] / qs[f"pressure_{r}"]
        assert any(np.allclose(y, want_mu) for y in lines_mu), r
        assert any(np.allclose(y, want_ds) for y in lines_ds), r
    bare = Figure().subplots(1, 2)
    plot_stress_readings(*bare, {"activity": a, "mu": qs["mu"]})
    assert "no stress readings" in bare[0].texts[0].get_text()


def test_make_report_degrades_with_one_inertial_number_per_activity(tmp_path):
    table = synthetic_index(np.random.default_rng(12), inertial=np.array([1e-3]),
                            histograms=False)
    table["strain_averaged"][:] = 20.0
    report = make_report(table, tmp_path)
    params = json.loads((tmp_path / "fit_parameters.json").read_text())
    first = params["per_activity"][0]["mu_of_i"]
    assert first["mu_c"]["value"] is None and "distinct I" in first["reason"]
    a_t = params["rigidity_transition"]["A_t"]
    assert a_t["value"] is None and a_t["reason"]
    assert params["normal_stress_difference"]["c"]["value"] is None
    assert params["constant_volume"]["phi_t"]["value"] is None
    assert params["isostaticity"]["A_iso"]["value"] is not None  # needs one I only
    assert any("strain" in w for w in params["warnings"])
    assert any("dz_hist" in w for w in params["warnings"])
    md = (tmp_path / "report.md").read_text()
    assert "distinct I" in md and "n/a" in md
    for path in report.files:
        assert path.exists()
        if path.suffix == ".png":
            assert f"]({path.name})" in md
    assert not (tmp_path / "dz_histograms.png").exists()


@pytest.mark.parametrize("case", ["single point", "header only", "passive only"])
def test_make_report_on_degenerate_tables(tmp_path, case):
    full = synthetic_index(np.random.default_rng(13))
    rows = {"single point": slice(0, 1), "header only": slice(0, 0),
            "passive only": full["activity"] == 0}[case]
    write_csv({k: v[rows] for k, v in full.items()}, tmp_path / "index.csv")
    report = analyze(tmp_path / "index.csv", tmp_path / "out")
    md = (tmp_path / "out" / "report.md").read_text()
    assert all(p.exists() for p in report.files) and len(report.files) > 10
    phi_t = report.parameters["constant_volume"]["phi_t"]
    assert phi_t["value"] is None and "A > 0" in phi_t["reason"]
    assert report.parameters["rigidity_transition"]["A_t"]["reason"]
    assert "n/a" in md


def test_analysis_imports_without_taichi():
    code = ("import sys, activegran.analysis, activegran.analysis.report; "
            "assert 'taichi' not in sys.modules; assert 'matplotlib.pyplot' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_points_not_steady_or_not_homogeneous_are_left_out_of_the_fits(tmp_path):
    """A banded point whose average mixes a dense and a gas state (mu far off its law) moves
    mu_c when fitted; with its verdict homogeneous = 0 it is left out, listed with the reason,
    and the fit recovers the law.  Every reading's delta_sigma gets its c (A - A_t)."""
    table = synthetic_index(np.random.default_rng(11), noise=2e-3)
    n = len(table["activity"])
    table["stationary"], table["homogeneous"] = np.ones(n), np.ones(n)
    table["banded_share"] = np.zeros(n)
    bad = int(np.flatnonzero((table["activity"] == 0) & (table["inertial_number"]
                                                          == table["inertial_number"].min()))[0])
    table["mu"][bad] = -0.05
    table["homogeneous"][bad] = 0.0
    table["banded_share"][bad] = 0.65
    table["delta_sigma_p_ck"] = table["delta_sigma_ck"].copy()
    table["delta_sigma_p_ck_err"] = table["delta_sigma_ck_err"].copy()
    write_csv(table, tmp_path / "index.csv")
    params = analyze(tmp_path, tmp_path / "report").parameters
    assert params["n_points_all"] == n and params["n_points"] == n - 1
    assert [r["activity"] for r in params["left_out"]] == [0.0]
    assert "not homogeneous (banded 65 % of the samples)" in params["left_out"][0]["reason"]
    mu_c = params["per_activity"][0]["mu_of_i"]["mu_c"]
    assert abs(mu_c["value"] - MU_PLATEAU) < 4 * mu_c["error"] + 0.005
    md = (tmp_path / "report" / "report.md").read_text()
    assert "## Points left out" in md and "banded 65 %" in md
    c = params["normal_stress_readings"]["delta_sigma_p_ck"]["c"]
    assert c["value"] == pytest.approx(2 * C_SIGMA, rel=0.1)
    # the same point kept (no verdicts): the outlier pulls mu_c down
    table["homogeneous"][bad] = 1.0
    write_csv(table, tmp_path / "index.csv")
    kept = analyze(tmp_path, tmp_path / "report2").parameters
    assert kept["per_activity"][0]["mu_of_i"]["mu_c"]["value"] < mu_c["value"] - 0.01


def test_a_bracketed_a_t_lets_the_fits_above_the_transition_start_at_the_first_zero():
    """mu_c with one point on its fall: the hinge's A_t is not determined (too few
    activities), but the bracket (0.4, 0.5] is, and the fits above the transition take the
    activities above the first zero of mu_c, A > 0.5, and say so."""
    from activegran.analysis.rigidity import RigidityTransition

    a = np.array([0.0, 0.2, 0.4, 0.5, 0.6, 0.8])
    mu_c = np.array([0.26, 0.25, 0.10, 0.004, 0.001, 0.0])
    rig = RigidityTransition(min_points=8).compute(a, mu_c, np.full(a.size, 0.005))
    assert not np.isfinite(rig.a_t)
    assert rig.bracket == (0.4, 0.5)
    value, err, note = rig.threshold()
    assert value == 0.5 and np.isnan(err) and "A > 0.5" in note and "(0.4, 0.5]" in note
    full = RigidityTransition().compute(a, mu_c, np.full(a.size, 0.005))
    assert np.isfinite(full.a_t) and full.threshold() == (full.a_t, full.a_t_err, None)
    none = RigidityTransition(min_points=8).compute(a[:3], mu_c[:3], np.full(3, 0.005))
    assert np.isnan(none.threshold()[0])


def test_several_sweeps_are_analysed_as_one_index(tmp_path):
    """Two sweep directories read together give the report of their union: the same fits as
    one index holding every point; a column one of them lacks (the verdicts of an older
    sweep) is NaN there, so its rows count as unchecked while the other's banded point is left
    out; run files are named from the directories' common folder; a point in both is an
    error."""
    from activegran.analysis.cli import AnalyzeError, add_analyze_parser, analyze_main
    from activegran.analysis.sweep_index import join_indexes

    table = synthetic_index(np.random.default_rng(12), noise=2e-3)
    n = len(table["activity"])
    table["point_id"] = np.array([f"p{k:03d}" for k in range(n)])
    table["file"] = np.array([f"points/p{k:03d}.h5" for k in range(n)])
    newer = table["activity"] >= 0.45
    parts = {"old": {k: v[~newer] for k, v in table.items()},
             "new": {k: v[newer] for k, v in table.items()}}
    m = int(newer.sum())
    parts["new"].update(stationary=np.ones(m), homogeneous=np.ones(m), banded_share=np.zeros(m))
    parts["new"]["homogeneous"][0], parts["new"]["banded_share"][0] = 0.0, 0.5
    for name, part in parts.items():
        write_csv(part, tmp_path / "sweeps" / name / "index.csv")
    one = dict(table, stationary=np.full(n, np.nan), homogeneous=np.full(n, np.nan),
               banded_share=np.full(n, np.nan))
    for key in ("stationary", "homogeneous", "banded_share"):
        one[key][newer] = parts["new"][key]
    write_csv(one, tmp_path / "one" / "index.csv")

    joined, base = join_indexes([tmp_path / "sweeps" / "old", tmp_path / "sweeps" / "new"])
    assert base == (tmp_path / "sweeps").resolve()
    assert joined["file"][0] == "old/points/p000.h5"
    assert joined["file"][-1] == f"new/points/p{np.flatnonzero(newer)[-1]:03d}.h5"
    assert np.isnan(joined["homogeneous"][: n - m]).all()

    both = analyze([tmp_path / "sweeps" / "old", tmp_path / "sweeps" / "new" / "index.csv"],
                   tmp_path / "report").parameters
    single = analyze(tmp_path / "one", tmp_path / "report1").parameters
    assert both["n_points_all"] == n and both["n_points"] == n - 1
    assert [r["point_id"] for r in both["left_out"]] == [f"p{np.flatnonzero(newer)[0]:03d}"]
    assert both["rigidity_transition"] == single["rigidity_transition"]
    md = (tmp_path / "report" / "report.md").read_text()
    assert f"{n - m} point(s) carry no stationarity or homogeneity verdict" in md

    with pytest.raises(ValueError, match="point p000 is in both .*give each sweep once"):
        join_indexes([tmp_path / "sweeps" / "old", tmp_path / "sweeps" / "old" / "index.csv"])
    import argparse

    sub = argparse.ArgumentParser().add_subparsers(dest="command")
    add_analyze_parser(sub)
    args = sub.choices["analyze"].parse_args([str(tmp_path / "sweeps" / "old"),
                                              str(tmp_path / "sweeps" / "new")])
    with pytest.raises(AnalyzeError, match="several sweeps need the report's directory: add -o"):
        analyze_main(args)
    args.output = str(tmp_path / "report2")
    assert analyze_main(args) == 0 and (tmp_path / "report2" / "report.md").is_file()


def test_a_point_left_out_on_request_is_listed_and_not_fitted(tmp_path):
    """--leave-out POINT_ID: the point leaves the fits, listed with the reason; an id the index
    does not hold is a one-line error."""
    from activegran.analysis.cli import add_analyze_parser, analyze_main

    table = synthetic_index(np.random.default_rng(13), noise=2e-3)
    n = len(table["activity"])
    table["point_id"] = np.array([f"p{k:03d}" for k in range(n)])
    bad = int(np.flatnonzero(table["activity"] == 0)[0])
    table["mu"][bad] = -0.05                         # an outlier, no verdicts
    write_csv(table, tmp_path / "index.csv")
    kept = analyze(tmp_path, tmp_path / "r1").parameters
    assert kept["n_points"] == n and not kept["left_out"]
    params = analyze(tmp_path, tmp_path / "r2", leave=(f"p{bad:03d}",)).parameters
    assert params["n_points"] == n - 1
    assert params["left_out"][0]["point_id"] == f"p{bad:03d}"
    assert params["left_out"][0]["reason"] == "left out on request (--leave-out)"
    mu_c = params["per_activity"][0]["mu_of_i"]["mu_c"]["value"]
    assert mu_c > kept["per_activity"][0]["mu_of_i"]["mu_c"]["value"] + 0.01
    assert "left out on request" in (tmp_path / "r2" / "report.md").read_text()
    with pytest.raises(ValueError, match="--leave-out nope: no such point_id in the index"):
        analyze(tmp_path, tmp_path / "r3", leave=("nope",))
    import argparse

    sub = argparse.ArgumentParser().add_subparsers(dest="command")
    add_analyze_parser(sub)
    args = sub.choices["analyze"].parse_args([str(tmp_path), "-o", str(tmp_path / "r4"),
                                              "--leave-out", f"p{bad:03d}"])
    assert analyze_main(args) == 0
    assert "left out on request" in (tmp_path / "r4" / "report.md").read_text()


def test_homogeneous_only_re_averages_the_rows_with_run_files(tiny_run_file):
    """--homogeneous-only: a row whose run file is readable takes that file's summary over its
    homogeneous samples (numbers and notes, also into a note column that every index row left
    empty, so that it was read as NaN numbers: two joined sweeps' indexes), a row without one
    keeps its values."""
    from activegran.analysis.report import reread
    from activegran.analysis.selection import run_summary

    table = {"activity": np.array([0.5, 0.5]), "mu": np.array([99.0, 7.0]),
             "samples": np.array([1, 2]), "angle_ev_note": np.full(2, np.nan),
             "file": np.array([tiny_run_file.name, "missing.h5"])}
    out = reread(table, tiny_run_file.parent, homogeneous=True)
    want = run_summary(tiny_run_file, homogeneous_only=True)
    assert out["mu"][0] == want["mu"] and out["mu"][1] == 7.0
    assert out["samples"].tolist() == [want["samples"], 2]
    assert out["angle_ev_note"].tolist() == [want["angle_ev_note"], ""]
    assert out["strain_kept"][0] == want["strain_kept"] and np.isnan(out["strain_kept"][1])
    assert table["mu"][0] == 99.0   # the index given is left as it was


def test_since_re_averages_each_point_from_a_later_strain(tiny_run_file, tmp_path):
    """--since S: each point with a run file averaged from strain S on, as a run with that
    transient would have been (its samples from S, its strain averaged from S), noted in
    averaged_since and in the report's warnings; a negative S is a one-line error."""
    import argparse

    from activegran import io
    from activegran.analysis.cli import AnalyzeError, add_analyze_parser, analyze_main
    from activegran.analysis.report import reread
    from activegran.analysis.selection import run_summary

    strain = io.read_observables(tiny_run_file)["strain"][1]
    whole, late = run_summary(tiny_run_file), run_summary(tiny_run_file, since=0.15)
    assert late["samples"] == int(np.sum(strain >= 0.15)) < whole["samples"]
    assert late["strain_averaged"] == pytest.approx(strain[-1] - 0.15)
    assert late["mu"] != whole["mu"]
    table = {"activity": np.array([0.5, 0.5]), "mu": np.array([99.0, 7.0]),
             "file": np.array([tiny_run_file.name, "missing.h5"])}
    out = reread(table, tiny_run_file.parent, since=0.15)
    assert out["mu"].tolist() == [late["mu"], 7.0]
    assert out["averaged_since"][0] == 0.15 and np.isnan(out["averaged_since"][1])
    sub = argparse.ArgumentParser().add_subparsers(dest="command")
    add_analyze_parser(sub)
    args = sub.choices["analyze"].parse_args([str(tmp_path), "--since", "-1"])
    with pytest.raises(AnalyzeError, match="--since must be a strain >= 0, got -1"):
        analyze_main(args)


def test_keep_short_windows_keeps_only_homogeneous_points_without_a_drift(tmp_path):
    """--keep-short-windows: a homogeneous point not stationary only for a short window (its
    smallest drift p-value >= DRIFT_ALPHA) joins the fits and is listed apart; one with a drift
    (p < DRIFT_ALPHA) and a banded one with a short window stay out."""
    from activegran.analysis.cli import add_analyze_parser, analyze_main
    from activegran.stats import DRIFT_ALPHA

    table = synthetic_index(np.random.default_rng(14), noise=2e-3)
    n = len(table["activity"])
    table["point_id"] = np.array([f"p{k:03d}" for k in range(n)])
    table["stationary"], table["homogeneous"] = np.ones(n), np.ones(n)
    table["banded_share"], table["stationary_p"] = np.zeros(n), np.full(n, 0.5)
    short, drift, banded = (int(k) for k in np.flatnonzero(table["activity"] == 0)[:3])
    table["stationary"][[short, drift, banded]] = 0.0
    table["stationary_p"][short] = 2 * DRIFT_ALPHA
    table["stationary_p"][drift] = DRIFT_ALPHA / 2
    table["stationary_p"][banded] = 2 * DRIFT_ALPHA
    table["homogeneous"][banded], table["banded_share"][banded] = 0.0, 0.4
    write_csv(table, tmp_path / "index.csv")
    strict = analyze(tmp_path, tmp_path / "r1").parameters
    assert strict["n_points"] == n - 3 and not strict["kept_short_windows"]
    params = analyze(tmp_path, tmp_path / "r2", keep_short_windows=True).parameters
    assert params["n_points"] == n - 2
    assert [r["point_id"] for r in params["kept_short_windows"]] == [f"p{short:03d}"]
    assert sorted(r["point_id"] for r in params["left_out"]) == sorted(
        [f"p{drift:03d}", f"p{banded:03d}"])
    md = (tmp_path / "r2" / "report.md").read_text()
    assert "## Points kept with a short window" in md and "1 point(s) not stationary only" in md
    import argparse

    sub = argparse.ArgumentParser().add_subparsers(dest="command")
    add_analyze_parser(sub)
    args = sub.choices["analyze"].parse_args([str(tmp_path), "-o", str(tmp_path / "r3"),
                                              "--keep-short-windows"])
    assert analyze_main(args) == 0
    assert "## Points kept with a short window" in (tmp_path / "r3" / "report.md").read_text()
