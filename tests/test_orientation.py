"""Orientation statistics on synthetic histograms (docs/model.md 6): the e-x angle is axial (second
harmonic, mod 180 degrees), the e-v angle polar (first harmonic); both come with a noise
floor, and an amplitude not above it gives "undetermined", never a bare number."""

import math

import numpy as np
import pytest

from activegran import observables, stats

BINS = 36
GRAINS = 1000


def histograms(rng, samples, density, grains=GRAINS, centres_from=0.0):
    """``samples`` histograms of ``grains`` angles drawn from ``density`` (on [0, 2 pi)) by
    rejection, binned over [centres_from, centres_from + 2 pi)."""
    out = []
    for _ in range(samples):
        a = np.empty(0)
        while a.size < grains:
            trial = rng.uniform(0, 2 * np.pi, 4 * grains)
            keep = rng.uniform(0, 2.0, trial.size) < density(trial)
            a = np.concatenate([a, trial[keep]])
        a = (a[:grains] - centres_from) % (2 * np.pi)
        out.append(np.histogram(a, bins=BINS, range=(0, 2 * np.pi))[0])
    return np.array(out)


def test_axial_angle_is_read_from_the_second_harmonic():
    """p(a) ~ 1 + 0.4 cos(2 (a - 25 deg)): axis 25 deg (and 205 deg is the same axis), whose
    first harmonic is zero."""
    rng = np.random.default_rng(1)
    axis = math.radians(25.0)
    h = histograms(rng, 40, lambda a: 1 + 0.4 * np.cos(2 * (a - axis)))
    x = observables.angle_centres(BINS)["x"]
    r = stats.orientation(h, x, 2, GRAINS, blocks=10)
    assert r["angle"] == pytest.approx(25.0, abs=3 * r["error"] + 0.2)
    assert 0.0 < r["error"] < 1.0
    assert r["amplitude"] == pytest.approx(0.4, abs=0.01)
    assert r["note"] == "" and r["amplitude"] > 3 * r["floor"]
    _, polar_amp = stats.first_harmonic(h.sum(axis=0), x)
    assert polar_amp < 0.02   # the first harmonic sees no direction in an axial density
    # the axis is reported in (-90, 90]: 115 deg is -65 deg
    h2 = histograms(rng, 10, lambda a: 1 + 0.4 * np.cos(2 * (a - math.radians(115))))
    assert stats.orientation(h2, x, 2, GRAINS)["angle"] == pytest.approx(-65.0, abs=2.0)


def test_polar_angle_is_read_from_the_first_harmonic():
    """p(a) ~ 1 + 0.3 cos(a + 40 deg) on the e-v histogram's bins [-pi, pi): -40 deg."""
    rng = np.random.default_rng(2)
    h = histograms(rng, 30, lambda a: 1 + 0.3 * np.cos(a + math.radians(40.0)),
                   centres_from=-np.pi)
    v = observables.angle_centres(BINS)["v"]
    r = stats.orientation(h, v, 1, GRAINS, blocks=10)
    assert r["angle"] == pytest.approx(-40.0, abs=3 * r["error"] + 0.3)
    assert r["amplitude"] == pytest.approx(0.3, abs=0.01)


def test_isotropic_angles_are_undetermined_with_the_reason():
    rng = np.random.default_rng(3)
    undetermined = 0
    for _ in range(20):
        h = histograms(rng, 20, lambda a: np.ones_like(a))
        for order, key in ((2, "x"), (1, "v")):
            r = stats.orientation(h, observables.angle_centres(BINS)[key], order, GRAINS)
            assert r["floor"] >= stats.single_sample_floor(GRAINS)
            if math.isnan(r["angle"]):
                undetermined += 1
                assert r["note"].startswith("undetermined: amplitude")
                assert math.isfinite(r["raw"]) and r["amplitude"] <= r["floor"]
    assert undetermined >= 36   # the floor is a 5 % level: at most a few of 40 get through


def test_single_snapshot_floor_is_the_rayleigh_level():
    """An isotropic snapshot of n angles exceeds the floor in 5 % of draws."""
    rng = np.random.default_rng(4)
    n, draws = 200, 4000
    a = rng.uniform(0, 2 * np.pi, (draws, n))
    amp = 2 * np.abs(np.exp(2j * a).mean(axis=1))
    assert np.mean(amp > stats.single_sample_floor(n)) == pytest.approx(0.05, abs=0.012)


def test_binning_is_corrected():
    """A density sampled exactly at the bin centres: the harmonic's sinc attenuation is
    divided out, so the amplitude is exact even with 8 bins."""
    bins = 8
    c = (np.arange(bins) + 0.5) * 2 * np.pi / bins
    # expected counts of p(a) = 1 + 0.5 cos(2 (a - 0.3)) integrated over each bin
    w = 2 * np.pi / bins
    lo = c - w / 2
    counts = w + 0.5 / 2 * (np.sin(2 * (lo + w - 0.3)) - np.sin(2 * (lo - 0.3)))
    axis, amp = stats.second_harmonic(counts, c)
    assert amp == pytest.approx(0.5, rel=1e-12)
    assert axis == pytest.approx(0.3, rel=1e-12)


def test_summary_keys_and_text():
    rng = np.random.default_rng(5)
    hx = histograms(rng, 20, lambda a: 1 + 0.5 * np.cos(2 * (a - 0.5)))
    hv = histograms(rng, 20, lambda a: np.ones_like(a), centres_from=-np.pi)
    s = observables.orientation_summary(hx, hv, GRAINS, blocks=10)
    assert s["axis_ex"] == pytest.approx(math.degrees(0.5), abs=2.0)
    assert math.isnan(s["angle_ev"]) and s["angle_ev_note"].startswith("undetermined")
    text = "\n".join(observables.orientation_text(s))
    assert "deg" in text and "noise floor" in text and "undetermined" in text
