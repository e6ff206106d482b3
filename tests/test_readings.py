"""The table of settings changed one at a time (activegran.analysis.readings), on a made-up
sweep: labels from the configs, seeds averaged where steady, z against the defaults."""

import csv
import math

import pytest

from activegran.analysis import readings


def sweep(tmp_path, points):
    """index.csv of ``points`` (config text, I, A, seed, steady, mu, mu_err) and the configs."""
    configs = {}
    with (tmp_path / "index.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["file", "inertial_number", "activity", "seed", "stationary", "homogeneous",
                    *(c for q in readings.QUANTITIES for c in (q, q + "_err"))])
        for k, (text, i, a, seed, steady, mu, err) in enumerate(points):
            name = f"points/p{k}.h5"
            configs[str(tmp_path / name)] = text
            w.writerow([name, i, a, seed, int(steady), 1, mu, err, 0.75, 0.001, 0.1, 0.01,
                        0.02, 0.01])
    return lambda path: configs[str(path)]


def test_a_reading_s_row_averages_its_steady_seeds_against_the_defaults(tmp_path):
    stiff = '[contact]\nstiffness = 1000.0\n'
    config_of = sweep(tmp_path, [
        ("", 0.01, 0.8, 1, True, 0.010, 0.002), ("", 0.01, 0.8, 2, True, 0.012, 0.002),
        ("", 0.01, 0.5, 1, True, 0.040, 0.004),
        (stiff, 0.01, 0.8, 1, True, 0.020, 0.002), (stiff, 0.01, 0.8, 2, False, 0.500, 0.002),
        (stiff, 0.01, 0.5, 1, True, 0.030, 0.004),
    ])
    points = readings.read_points(tmp_path, config_of=config_of)
    assert {p["reading"] for p in points} == {"defaults", "contact.stiffness = 1000"}
    table = readings.rows(readings.combine(points))
    base, soft = table
    assert base["reading"] == "defaults" and soft["reading"] == "contact.stiffness = 1000"
    assert base["a"] == pytest.approx(1.1) and base["a_err"] == pytest.approx(
        math.sqrt(2) * 0.002 / 2 / 0.01)
    assert soft["a"] == pytest.approx(2.0)            # the banded seed 2 left out
    assert soft["left_out"] == [(0.8, 2)]
    assert soft["a_z"] == pytest.approx((2.0 - 1.1) / math.hypot(0.2, base["a_err"]))
    assert soft["mu_z"] == pytest.approx((0.030 - 0.040) / math.hypot(0.004, 0.004))
    assert math.isnan(base["a_z"])
    text = readings.markdown(table)
    assert "| contact.stiffness = 1000 | 0.01 | 2.00 ± 0.20 (+" in text and "0.8: 2" in text


def test_failed_runs_are_listed_once_each_with_their_latest_reason(tmp_path, tiny_run_file):
    """A point that failed twice (``.failed-1``, ``.failed-2``) is one row: its latest reason,
    two attempts, the strain it reached, its reading, I, A and seed from its config."""
    import shutil

    import h5py

    points = tmp_path / "points"
    points.mkdir()
    for n, why in ((1, "first reason"), (2, "grains 1 and 2 overlap by 0.06 d")):
        path = points / f"I0.1_A0.5_abc.h5.failed-{n}"
        shutil.copyfile(tiny_run_file, path)
        with h5py.File(path, "r+") as f:
            f.attrs["status"], f.attrs["failure"] = "failed", why
    (points / "I0.1_A0.5_abc.h5.part").write_bytes(b"")      # not a failure: ignored
    failed = readings.failed_points(tmp_path)
    assert len(failed) == 1
    row = failed[0]
    assert row["attempts"] == 2 and row["reason"] == "grains 1 and 2 overlap by 0.06 d"
    assert (row["reading"], row["inertial_number"], row["activity"], row["seed"]) == (
        "defaults", 0.1, 0.5, 1)
    assert row["strain"] == pytest.approx(0.3, abs=0.01)
    md = readings.failed_markdown(failed)
    assert "| defaults | 0.1 | 0.5 | 1 | 0.3 | 2 | grains 1 and 2 overlap" in md
    assert readings.failed_markdown([]) == ""
