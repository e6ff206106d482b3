"""Error bars of correlated series, the drift test and the two verdicts on synthetic series
(docs/model.md 6, "Steady and homogeneous")."""

import numpy as np
import pytest
from scipy.signal import lfilter

from activegran import stats, steadiness


def ar1(n, tau, rng):
    """A stationary AR(1) series of unit variance whose integrated autocorrelation time
    (1 + 2 sum rho) is ``tau`` samples."""
    r = (tau - 1.0) / (tau + 1.0)
    return lfilter([1.0], [1.0, -r], rng.normal(size=n) * np.sqrt(1.0 - r * r))


@pytest.mark.parametrize("tau", [1.0, 10.0, 40.0])
def test_the_autocorrelation_time_and_the_error_of_the_mean(tau):
    rng = np.random.default_rng(7)
    runs = [stats.correlated_average(ar1(4000, tau, rng)) for _ in range(150)]
    assert np.median([r["tau"] for r in runs]) == pytest.approx(tau, rel=0.15)
    spread = np.std([r["mean"] for r in runs])          # the true error of one run's mean
    assert np.median([r["error"] for r in runs]) == pytest.approx(spread, rel=0.2)
    assert spread == pytest.approx(np.sqrt(tau / 4000), rel=0.2)


def test_a_series_too_short_for_its_autocorrelation_time_is_flagged():
    rng = np.random.default_rng(3)
    r = stats.correlated_average(ar1(5000, 400.0, rng))
    assert r["tau"] > 200 and r["short"]      # fewer than 4 blocks of 5 tau fit
    assert not stats.correlated_average(ar1(5000, 10.0, rng))["short"]


def test_the_drift_test_false_alarm_rate_on_stationary_series():
    """At the level DRIFT_ALPHA = 1 %, on windows of 25 to 5000 autocorrelation times (the
    stationarity verdict needs at least 20), the measured false-alarm rate stays below 4 %
    (6 % on the shortest windows, which measure 3-4 % on 1000 series)."""
    rng = np.random.default_rng(11)
    for n, tau in ((5000, 1.0), (5000, 10.0), (5000, 50.0), (1000, 40.0)):
        p = np.array([stats.drift_test(ar1(n, tau, rng))["p"] for _ in range(200)])
        assert np.all(np.isfinite(p))
        assert np.mean(p < stats.DRIFT_ALPHA) < (0.04 if n / tau > 50 else 0.06), (n, tau)


def test_the_drift_test_sees_a_drift_and_an_excursion():
    rng = np.random.default_rng(5)
    n, tau = 5000, 10.0
    err = np.sqrt(tau / (n / 4))          # the error of a quarter's mean
    found = [stats.drift_test(ar1(n, tau, rng) + np.linspace(0, 12 * err, n))["p"]
             for _ in range(50)]
    assert np.mean(np.array(found) < stats.DRIFT_ALPHA) > 0.9
    bump = np.zeros(n)
    bump[n // 4: 3 * n // 4] = 5 * err    # a long excursion that returns: same ends
    found = [stats.drift_test(ar1(n, tau, rng) + bump)["p"] for _ in range(50)]
    assert np.mean(np.array(found) < stats.DRIFT_ALPHA) > 0.9


def test_a_series_constant_to_rounding_does_not_drift():
    """The area fraction at constant volume: the same number but for the last bits of each
    sample's mean; a drift a millionth of its size is still seen."""
    rng = np.random.default_rng(8)
    phi = 0.76 * (1 + rng.choice([-1, 0, 1], 4000) * np.finfo(float).eps)
    test = stats.drift_test(phi)
    assert test["p"] == 1.0 and test["chi2"] == 0.0
    verdict = steadiness.stationarity(dict(series(rng), phi=phi), 0.02)
    assert verdict["stationary"], verdict["stationary_note"]
    drift = 0.76 + 1e-6 * np.linspace(0, 1, 4000) + 1e-8 * rng.normal(size=4000)
    assert stats.drift_test(drift)["p"] < stats.DRIFT_ALPHA


def series(rng, n=5000, tau=5.0, shift=0.0):
    return {name: ar1(n, tau, rng) * 0.01 + base + shift * (np.arange(n) > n // 3)
            for name, base in (("mu", 0.3), ("phi", 0.8), ("delta_z", 0.1))}


def test_the_stationarity_verdict():
    rng = np.random.default_rng(2)
    ok = steadiness.stationarity(series(rng))
    assert ok["stationary"] and ok["stationary_note"] == ""
    assert ok["mu_tau"] == pytest.approx(5.0, rel=0.3)
    moved = steadiness.stationarity(series(rng, shift=0.02))
    assert not moved["stationary"] and "mu drifts" in moved["stationary_note"]
    short = steadiness.stationarity(series(rng, n=200, tau=40.0))
    assert not short["stationary"] and "too short to test" in short["stationary_note"]


def test_a_window_just_short_of_the_need_does_not_read_as_the_need(monkeypatch):
    """1000 samples at an autocorrelation time of 50.2 hold 19.92 of them: the note says 19.9
    (rounded it said 20, 20 needed)."""
    rng = np.random.default_rng(3)
    monkeypatch.setattr(stats, "autocorrelation_time", lambda v: 50.2)
    v = steadiness.stationarity({k: 0.3 + 1e-3 * rng.normal(size=1000) for k in
                                 ("mu", "phi", "delta_z")})
    assert not v["stationary"]
    assert "too short to test mu (19.9), phi (19.9), delta_z (19.9)" in v["stationary_note"]


def test_the_homogeneity_verdict_and_its_warning_line():
    strain = np.arange(0.0, 100.0, 0.02)
    banded = ((strain > 21) & (strain < 86)).astype(float)
    banded[(strain > 50) & (strain < 50.5)] = 0.0      # a flicker inside the episode
    gas = 0.3 * banded
    v = steadiness.homogeneity(strain, {"banded": banded, "gas_fraction": gas})
    assert not v["homogeneous"]
    assert v["banded_episodes"] == 1
    assert v["band_start"] == pytest.approx(21.0, abs=0.03)
    assert v["band_end"] == pytest.approx(86.0, abs=0.03)
    assert v["first_band_strain"] == pytest.approx(21.0, abs=0.03)
    assert v["homogeneous_note"].startswith("banded from strain 21.0 to 86.0, gas fraction up "
                                            "to 0.30")
    keep = steadiness.homogeneous_samples(strain, banded)
    assert keep.sum() * 0.02 == pytest.approx(100 - 65, abs=0.1)
    # a few banded samples (below 5 %) leave it homogeneous
    rare = np.zeros_like(strain)
    rare[::100] = 1.0
    assert steadiness.homogeneity(strain, {"banded": rare, "gas_fraction": rare})["homogeneous"]
    none = np.zeros_like(strain)
    clean = steadiness.homogeneity(strain, {"banded": none, "gas_fraction": none})
    assert clean["homogeneous"] and clean["homogeneous_note"] == ""


def test_a_run_averaged_over_its_homogeneous_samples_only():
    """steady_state on a synthetic track: a banded episode (mu = 0, phi = 0.6) inside a dense
    state (mu = 0.3, phi = 0.78); the whole window mixes them, the homogeneous samples don't."""
    from activegran import config
    from activegran.observables import AVERAGED, steady_state
    from activegran.operations import Track

    cfg = config.load(overrides={"run.strain": 100.0, "run.transient_strain": 2.0,
                                 "engine.histogram_bins": 4})
    rng = np.random.default_rng(4)
    strain = np.arange(0.02, 100.0 + 1e-9, 0.02)
    band = (strain > 21) & (strain < 86)
    t = Track(total_steps=1, obs_every=1, frame_every=1, kymo_every=1)
    noise = ar1(len(strain), 5.0, rng) * 0.005
    for k, s in enumerate(strain):
        sample = {key: 0.0 for key in AVERAGED}
        sample.update(strain=float(s), mu=(0.0 if band[k] else 0.3) + noise[k],
                      phi=(0.6 if band[k] else 0.78) + noise[k], delta_z=0.1 + noise[k],
                      banded=float(band[k]), gas_fraction=0.3 * band[k])
        t.samples.append(sample)
        t.hist_x.append(np.ones(4, int))
        t.hist_v.append(np.ones(4, int))
        t.dz_hist.append(np.ones(24, int))
    mixed = steady_state(cfg, t)
    assert not mixed["homogeneous"] and 0.05 < mixed["mu"] < 0.25
    assert mixed["homogeneous_note"].startswith("banded from strain 21.0 to 86.0")
    clean = steady_state(cfg, t, homogeneous_only=True)
    assert clean["mu"] == pytest.approx(0.3, abs=0.002)
    assert clean["phi"] == pytest.approx(0.78, abs=0.002)
    assert clean["strain_kept"] == pytest.approx(98.0 - 65.0, abs=0.1)
    assert clean["samples"] == pytest.approx(clean["strain_kept"] / 0.02, abs=1)


def test_the_states_of_a_run_are_averaged_apart():
    from activegran.analysis.states import states

    rng = np.random.default_rng(8)
    strain = np.arange(2.0, 102.0, 0.02)
    band = (strain > 30) & (strain < 70)
    noise = ar1(len(strain), 5.0, rng) * 0.004
    series = {"banded": band.astype(float), "gas_fraction": 0.25 * band,
              "mu": np.where(band, -0.02, 0.04) + noise, "phi": np.where(band, 0.62, 0.77) + noise,
              "delta_z": np.where(band, 0.4, -0.1) + noise}
    s = states(strain, series)
    assert s["homogeneous_strain"] == pytest.approx(60.0, abs=0.1)
    assert s["banded_strain"] == pytest.approx(40.0, abs=0.1)
    assert s["homogeneous_phi"] == pytest.approx(0.77, abs=0.003)
    assert s["banded_phi"] == pytest.approx(0.62, abs=0.003)
    assert s["banded_mu"] == pytest.approx(-0.02, abs=0.003) and s["banded_mu_err"] > 0
    assert not s["homogeneous"] and s["first_band_strain"] == pytest.approx(30.0, abs=0.03)


def test_the_warning_line_of_several_episodes_names_their_span_and_the_longest():
    strain = np.arange(0.0, 100.0, 0.02)
    banded = (((strain > 20.3) & (strain < 51.9)) | ((strain > 53.1) & (strain < 75.6))
              | ((strain > 82.9) & (strain < 89.1))).astype(float)
    v = steadiness.homogeneity(strain, {"banded": banded, "gas_fraction": 0.36 * banded})
    assert v["banded_episodes"] == 3
    assert v["homogeneous_note"].startswith(
        "banded in 3 episodes from strain 20.3 to 89.1 (the longest from strain 20.3 to 51.9), "
        "gas fraction up to 0.36")
    assert v["last_band_strain"] == pytest.approx(89.1, abs=0.03)


def test_samples_without_the_observables_count_in_neither_state():
    """A run resumed from a checkpoint written before the homogeneity observables existed has
    NaN ``banded`` in its first samples: the banded share is that of the samples observed, the
    note says how many were not, and neither state's averages take them."""
    from activegran.analysis.states import states

    strain = np.arange(0.0, 100.0, 0.02)
    banded = np.zeros_like(strain)
    banded[: 3000] = np.nan                               # 60 of 100 unobserved
    banded[(strain > 80) & (strain < 84)] = 1.0           # 10 % of the 40 observed
    v = steadiness.homogeneity(strain, {"banded": banded, "gas_fraction": 0.3 * banded})
    assert v["banded_share"] == pytest.approx(0.1, abs=0.002)
    assert not v["homogeneous"]
    assert "3000 of 5000 samples without homogeneity observables" in v["homogeneous_note"]
    keep = steadiness.homogeneous_samples(strain, banded)
    assert keep.sum() == pytest.approx(1800, abs=2)
    assert not keep[:3000].any()
    rng = np.random.default_rng(1)
    mu = np.where(strain < 60, 5.0, 0.3) + 0.01 * rng.standard_normal(strain.size)
    s = states(strain, {"banded": banded, "gas_fraction": 0.3 * banded, "mu": mu,
                        "phi": 0.7 + 0 * mu, "delta_z": 0 * mu})
    assert s["homogeneous_mu"] == pytest.approx(0.3, abs=0.01)
    assert s["banded_mu"] == pytest.approx(0.3, abs=0.01)
    assert s["banded_strain"] == pytest.approx(4.0, abs=0.1)
