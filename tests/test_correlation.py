"""Velocity correlations of the non-affine velocities (activegran.analysis.correlation)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from scipy.special import j0, jn_zeros

from activegran.analysis import correlation
from activegran.frame import Box, Frame

L = 40.0
N = 2000
SHEAR = 0.5


def wave_frame(rng, offset=13.0, amplitude=0.01):
    """Random points in a sheared cell; lab velocities = the affine flow (large) + a
    transverse wave ``amplitude cos(2 pi y / L) x_hat`` (periodic whatever the offset)."""
    r = rng.uniform(-L / 2, L / 2, (N, 2))
    u = np.zeros((N, 2))
    u[:, 0] = SHEAR * r[:, 1] + amplitude * np.cos(2 * np.pi * r[:, 1] / L)
    return Frame(position=r, diameter=np.ones(N), box=Box(L, L, offset),
                 delta_z=np.zeros(N), velocity=u)


def test_one_wave_gives_the_bessel_curve_and_its_first_zero():
    """For v = cos(k y) x_hat the isotropic pair average is <cos(k r sin a)>_a / 1 = J0(k r):
    C(r) follows J0 and its first zero is j_{0,1} / k = 0.383 L. Red when the affine flow is
    not subtracted (or with the wrong sign: it outweighs the wave 500-fold)."""
    rng = np.random.default_rng(3)
    mass = rng.uniform(1.0, 2.0, N)
    sums = [correlation.frame_sums(wave_frame(rng), SHEAR, mass, L / 2) for _ in range(3)]
    centres = (np.arange(sums[0].pair_sum.size) + 0.5) * correlation.BIN_WIDTH
    c = correlation.curve(sums)
    k = 2 * np.pi / L
    assert np.nanmax(np.abs(c - j0(k * centres))[centres > 1]) < 0.03
    xi, err = correlation.jackknife_zero(centres, sums)
    assert xi == pytest.approx(jn_zeros(0, 1)[0] / k, abs=0.2)
    assert 0 < err < 0.2


def test_minimum_image_crosses_the_sheared_edge():
    """Grains on either side of the top/bottom edge are neighbours through the shifted image:
    two grains 0.5 apart across the edge (x differs by the offset) fall in the r = 0.5 bin."""
    r = np.array([[0.0, L / 2 - 0.25], [-13.0, -L / 2 + 0.25]])   # the image above is +13 in x
    frame = Frame(position=r, diameter=np.ones(2), box=Box(L, L, 13.0),
                  delta_z=np.zeros(2), velocity=np.array([[1.0, 0.0], [1.0, 0.0]]))
    s = correlation.frame_sums(frame, 0.0, np.ones(2), L / 2, bin_width=0.25)
    assert s.pair_count.sum() == 1 and s.pair_count[2] == 1


def test_first_zero_interpolates_and_says_when_there_is_none():
    r = np.arange(20) + 0.5
    assert correlation.first_zero(r, 1 - r / 7.3) == pytest.approx(7.3)
    assert np.isnan(correlation.first_zero(r, np.exp(-r)))
    assert np.isnan(correlation.first_zero(r, -np.ones(20)))


@pytest.mark.slow
def test_run_file_and_report(tiny_run_file, tmp_path):
    """A run file's frames give a curve that starts positive (neighbours move together) with
    the final state counted once; the report of a sweep index naming it writes the figure,
    the table and the csv, and names a missing run file in a warning."""
    from activegran.analysis import analyze
    from activegran.io import frame_count

    rc = correlation.run_correlation(tiny_run_file)
    assert rc.frames == frame_count(tiny_run_file) and rc.frames >= 2
    assert rc.r.size == rc.c.size == int(rc.cell / correlation.BIN_WIDTH)
    assert np.isfinite(rc.c).sum() > rc.c.size // 2
    sweep = tmp_path / "sweep"
    (sweep / "points").mkdir(parents=True)
    (sweep / "points" / "a.h5").symlink_to(tiny_run_file)
    table = {"file": np.array(["points/a.h5", "points/gone.h5"]),
             "inertial_number": np.array([0.1, 0.1]), "activity": np.array([0.5, 0.5])}
    rows, warning = correlation.sweep_correlations(table, sweep)
    assert [r["file"] for r in rows] == ["points/a.h5"] and "gone.h5" in warning
    correlation.write_csv(tmp_path / "c.csv", rows)
    back = list(csv.DictReader(open(tmp_path / "c.csv")))
    assert float(back[0]["cell"]) == pytest.approx(rc.cell)
    assert back[0]["xi_zero"] == ("" if np.isnan(rc.xi_zero) else str(rc.xi_zero))

    from tests.test_analysis import synthetic_index, write_csv
    index = synthetic_index(np.random.default_rng(1))
    index["file"] = np.array(["points/a.h5"] * index["mu"].size)
    write_csv(index, sweep / "index.csv")
    report = analyze(sweep, tmp_path / "report")
    names = {p.name for p in report.files}
    assert {"velocity_correlation.png", "velocity_correlation.csv"} <= names
    assert "## Velocity correlation lengths" in (tmp_path / "report" / "report.md").read_text()



def test_a_skipped_run_file_is_named_from_the_working_directory(tmp_path, monkeypatch):
    """A joined index's base can be '/' (its folders' common path): the warning names a missing
    run file from the working directory, not by a path from the root."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sweep").mkdir()
    gone = (tmp_path / "sweep" / "points" / "gone.h5").relative_to("/")
    table = {"file": np.array([str(gone)]), "inertial_number": np.array([0.1]),
             "activity": np.array([0.5])}
    rows, warning = correlation.sweep_correlations(table, Path("/"))
    assert rows == [] and warning.startswith(
        "velocity correlations skipped for 1 run file(s): sweep/points/gone.h5 (")
    assert str(tmp_path) not in warning
