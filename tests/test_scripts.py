"""The study scripts (scripts/*.py) on small sweep directories built from the tiny run file:
what each reads from the run files, and what it writes."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from scipy.special import jn_zeros

from activegran import io, stats
from tests.test_analysis import write_csv

SCRIPTS = Path(__file__).parents[1] / "scripts"


def script(name):
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def sweep_dir(tmp_path, tiny_run_file, files, **columns):
    """DIR/index.csv naming ``files`` (copies of the tiny run, with ``{name: edit(config)}``)."""
    folder = tmp_path / "sweep"
    (folder / "points").mkdir(parents=True)
    for name, edit in files.items():
        path = folder / "points" / name
        shutil.copyfile(tiny_run_file, path)
        if edit is not None:
            with h5py.File(path, "a") as f:
                text = edit(io.as_str(f["parameters/config"][()]))
                del f["parameters/config"]
                f["parameters/config"] = text
    n = len(next(iter(columns.values())))
    write_csv({**{k: np.asarray(v) for k, v in columns.items()},
               "file": np.array([f"points/{name}" for name in files] * (n // len(files)))},
              folder / "index.csv")
    return folder


def test_normal_stress_parts_splits_the_run_files_series(tiny_run_file, tmp_path, capsys):
    """contact + kinetic = both, each the block mean of the file's own steady-state samples."""
    folder = sweep_dir(tmp_path, tiny_run_file, {"a.h5": None},
                       inertial_number=[0.1], activity=[0.5])
    mod = script("normal_stress_parts")
    got = mod.parts(folder / "points" / "a.h5")
    series = io.read_observables(tiny_run_file)
    keep = series["strain"][1] >= series["strain"][1][-1] - io.read_summary(
        tiny_run_file)["strain_averaged"] - 1e-9
    kin = (series["kinetic_xx"][1] - series["kinetic_yy"][1])[keep]
    assert got["kinetic"][0] == pytest.approx(kin.mean(), rel=1e-12)
    assert got["both"][0] == pytest.approx(got["contact"][0] + got["kinetic"][0], rel=1e-12)
    assert got["kinetic"][1] == pytest.approx(stats.block_average(kin, 10)[1], rel=1e-12)
    assert mod.main([str(folder), "-o", str(tmp_path / "t.md")]) == 0
    assert "| 0.1 | 0.5 |" in capsys.readouterr().out and (tmp_path / "t.md").is_file()
    assert mod.main([str(tmp_path / "nowhere")]) == 1


def test_size_study_reads_n_from_the_run_files_and_finds_a_t(tiny_run_file, tmp_path, capsys):
    """mu(A) falling on a line to zero at A = 0.55 gives A_t = 0.55, per N read from the run
    file's config (40 grains here); points at another I are left out."""
    a = np.array([0.0, 0.2, 0.4, 0.5, 0.6, 0.7, 0.8])
    mu = np.where(a <= 0.2, 0.25, np.clip(0.25 * (0.55 - a) / 0.35, 0.0, None))
    i = np.full(a.size, 0.003)
    i[-1] = 0.01
    folder = sweep_dir(tmp_path, tiny_run_file, {"a.h5": None}, inertial_number=i,
                       activity=a, mu=mu, mu_err=np.full(a.size, 0.005),
                       delta_z=np.zeros(a.size), delta_z_err=np.full(a.size, 0.01),
                       strain_averaged=np.full(a.size, 10.0))
    mod = script("size_study")
    rows = mod.read(folder)
    assert {r["particles"] for r in rows} == {40} and len(rows) == a.size - 1
    rt, _ = mod.transition(rows)[40]
    assert rt.a_t == pytest.approx(0.55, abs=1e-6)
    a_half, a_half_err = mod.half_point(mod.transition(rows)[40][1])
    assert a_half == pytest.approx(0.375, abs=1e-9)       # 0.25 (0.55 - A)/0.35 = 0.125
    # errors: 0.005 on each mu, through dA/dmu1, dA/dmu2, dA/dmu0 of the interpolation
    dmu = 0.25 - 0.25 * 0.15 / 0.35
    grads = (0.2 * (0.125 - 0.25 * 0.15 / 0.35) / dmu**2, 0.2 * 0.125 / dmu**2, -0.1 / dmu)
    assert a_half_err == pytest.approx(0.005 * np.sqrt(sum(g * g for g in grads)), rel=1e-9)
    assert mod.main([str(folder), "-o", str(tmp_path / "out")]) == 0
    assert "| 40 |" in capsys.readouterr().out
    assert {p.name for p in (tmp_path / "out").iterdir()} == {"table.md", "a_t_vs_n.png",
                                                              "points.csv"}
    # with verdicts: a banded point (its mu an average over two states) is left out, listed
    bad = mu.copy()
    bad[3] = 0.2
    folder = sweep_dir(tmp_path / "v", tiny_run_file, {"a.h5": None}, inertial_number=i,
                       activity=a, mu=bad, mu_err=np.full(a.size, 0.005),
                       delta_z=np.zeros(a.size), delta_z_err=np.full(a.size, 0.01),
                       strain_averaged=np.full(a.size, 10.0), stationary=np.ones(a.size),
                       homogeneous=(a != 0.5).astype(float),
                       homogeneous_note=np.where(a == 0.5, "banded 40 %", ""))
    assert mod.main([str(folder)]) == 0
    out = capsys.readouterr().out
    assert "1 of 6 points left out" in out and "0 without verdicts" in out
    assert "* N = 40, A = 0.5: not homogeneous (banded 40 %)" in out
    assert "| 40 | 0, 0.2, 0.4, 0.6, 0.7 (10) |" in out      # A = 0.5 not in the fit


def test_size_study_keeps_short_windows_only_on_request_and_never_a_drift(tiny_run_file,
                                                                          tmp_path, capsys):
    """--keep-short-windows keeps a homogeneous point whose window was too short to test (no
    drift: p >= the drift test's alpha) and still leaves out one that drifts or bands."""
    from activegran.stats import DRIFT_ALPHA

    a = np.array([0.0, 0.2, 0.4, 0.5, 0.6])
    p = np.array([0.5, 0.5, 0.3, 0.5, DRIFT_ALPHA / 2])    # A = 0.6 drifts
    folder = sweep_dir(tmp_path, tiny_run_file, {"a.h5": None},
                       inertial_number=np.full(a.size, 0.003), activity=a,
                       mu=0.25 - 0.4 * a, mu_err=np.full(a.size, 0.005),
                       delta_z=np.zeros(a.size), delta_z_err=np.full(a.size, 0.01),
                       strain_averaged=np.full(a.size, 10.0),
                       stationary=(a == 0.0).astype(float), stationary_p=p,
                       stationary_note=np.where(a == 0.0, "", "too short or drifting"),
                       homogeneous=(a != 0.5).astype(float))
    mod = script("size_study")
    assert [r["left_out"] != "" for r in mod.read(folder)] == [False, True, True, True, True]
    rows = mod.read(folder, keep_short=True)
    assert [r["left_out"] != "" for r in rows] == [False, False, False, True, True]
    assert [r["short_window"] for r in rows] == [False, True, True, False, False]
    assert "not stationary" in rows[4]["left_out"] and "not homogeneous" in rows[3]["left_out"]
    assert "not stationary" not in rows[3]["left_out"]    # banded: left out for that alone
    assert mod.main([str(folder), "--keep-short-windows"]) == 0
    out = capsys.readouterr().out
    assert "2 of 5 points left out" in out and "| 40 | 0, 0.2, 0.4 (10) |" in out
    assert "2 kept whose window is too short to test stationarity" in out


def test_readings_table_names_each_points_setting_and_its_z(tiny_run_file, tmp_path, capsys):
    """The setting a point changes is read from its run file's config; z is the difference
    from the defaults' row in combined errors."""
    from activegran import config

    def defaults(text):   # the tiny run's one setting of READINGS that is not the default's
        step = config.load().run.time_step_fraction
        return text.replace("time_step_fraction = 0.02", f"time_step_fraction = {step}")

    def total(text):
        return defaults(text).replace('stress = "contact"', 'stress = "total"')

    mod = script("readings_table")
    columns = {"activity": [0.8, 0.8], "inertial_number": [0.003, 0.003],
               "strain_averaged": [10.0, 10.0], "stationary": [1.0, 0.0],
               "homogeneous": [1.0, 0.0], "banded_share": [0.0, 0.41]}
    for k, _ in mod.SCALARS:
        columns[k], columns[k + "_err"] = [0.10, 0.16], [0.02, 0.02]
    for k, amp, _ in mod.ANGLES:
        columns.update({k: [np.nan, 5.0], k + "_err": [np.nan, 1.0], amp: [0.1, 0.3],
                        amp + "_floor": [0.2, 0.2]})
    folder = sweep_dir(tmp_path, tiny_run_file, {"d.h5": defaults, "t.h5": total}, **columns)
    assert mod.main([str(folder), "-o", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "| 0.8 | defaults |" in out
    total_row = next(line for line in out.splitlines() if "barostat.stress = total" in line)
    assert total_row.count("(+2.1)") == len(mod.SCALARS)     # 0.06 / (0.02 sqrt 2)
    assert "undetermined" in out and "5.0 ± 1.0" in total_row
    assert "| 0.8 | defaults | 10.0 | yes |" in out
    assert "| banded 41 %; not stationary |" in total_row
    assert (tmp_path / "out" / "table.md").is_file()


def test_readings_table_says_which_verdicts_failed_and_which_points_had_none():
    verdict = script("readings_table").verdict
    assert verdict({"stationary": "True", "homogeneous": "True", "banded_share": "0.01"}) == "yes"
    assert verdict({"stationary": "1.0", "homogeneous": "0.0", "banded_share": "0.25"}) == \
        "banded 25 %"
    assert verdict({"stationary": "False", "homogeneous": "True"}) == "not stationary"
    assert verdict({"mu": "0.1"}) == "-"                      # an index from before the verdicts
    assert verdict({"stationary": "nan", "homogeneous": "nan"}) == "-"


def test_viscosity_table_reads_each_point_s_setting_from_its_run_file(tiny_run_file, tmp_path,
                                                                      capsys):
    """scripts/viscosity_table.py: the reading of each point from its run file's config (the
    tiny run has the default stiffness; a copy with k_n = 1e3), a row per reading, z against
    the defaults, the files written."""
    def stiff(text):
        import tomllib

        assert "stiffness" in tomllib.loads(text)["contact"]
        return text.replace("stiffness = 10000.0", "stiffness = 1000.0")

    columns = {"activity": [0.8, 0.8], "inertial_number": [0.01, 0.01], "seed": [1, 1],
               "stationary": [1, 1], "homogeneous": [1, 1]}
    for q in ("mu", "phi", "delta_z", "delta_sigma"):
        columns[q], columns[q + "_err"] = [0.010, 0.016], [0.002, 0.002]
    folder = sweep_dir(tmp_path, tiny_run_file, {"d.h5": None, "k.h5": stiff}, **columns)
    mod = script("viscosity_table")
    assert mod.main([str(folder), "-o", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if "contact.stiffness = 1000 |" in line)
    assert "1.60 ± 0.20 (+2.1)" in row            # a = mu / I, (0.6 / (0.2 sqrt 2))
    assert "| defaults | 0.01 | 1.00 ± 0.20 |" in out
    assert (tmp_path / "out" / "table.md").is_file()


def test_correlation_size_script(tiny_run_file, tmp_path, capsys):
    """scripts/correlation_size.py on a directory: one row per run file, the files written,
    a file it cannot read skipped with its name."""
    mod = script("correlation_size")
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / "a.h5").symlink_to(tiny_run_file)
    (runs / "broken.h5").write_bytes(b"not hdf5")
    assert mod.main([str(runs), "-o", str(tmp_path / "out")]) == 0
    out, err = capsys.readouterr()
    assert "broken.h5" in err and out.count("| 40 | 0.1 | 0.5 |") == 1
    assert {p.name for p in (tmp_path / "out").iterdir()} == {"table.md", "points.csv",
                                                              "xi_vs_cell.png"}
    assert mod.WAVE_RATIO == pytest.approx(jn_zeros(0, 1)[0] / np.pi)


def test_state_table_reads_the_states_of_the_run_files(tiny_run_file, tmp_path, capsys):
    folder = sweep_dir(tmp_path, tiny_run_file, {"a.h5": None}, inertial_number=[0.1],
                       activity=[0.5])
    (folder / "points" / "b.h5.part").write_bytes(b"unfinished")
    mod = script("state_table")
    assert mod.main([str(folder), "-o", str(tmp_path / "out")]) == 0
    text = capsys.readouterr().out
    assert "| 40 |" in text or "| N |" in text
    rows = (tmp_path / "out" / "points.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[0].startswith("particles,inertial_number,activity")
    assert (tmp_path / "out" / "states.png").stat().st_size > 1000
    # a row of an earlier session whose run file is gone is kept with --keep-earlier, and
    # the rows read back are the rows written
    from activegran.analysis import states

    earlier = dict(states.read_csv(tmp_path / "out" / "points.csv")[0], file="gone.h5",
                   particles=500)
    states.write_csv([earlier], tmp_path / "out" / "points.csv")
    assert mod.main([str(folder), "-o", str(tmp_path / "out"), "--keep-earlier"]) == 0
    back = states.read_csv(tmp_path / "out" / "points.csv")
    assert [r["file"] for r in back] == ["a.h5", "gone.h5"]
    assert {k: v for k, v in back[1].items() if v == v} == {
        k: v for k, v in earlier.items() if v == v}          # NaN cells aside
    assert mod.main([str(folder), "-o", str(tmp_path / "out")]) == 0   # without: dropped
    assert [r["file"] for r in states.read_csv(tmp_path / "out" / "points.csv")] == ["a.h5"]
    assert mod.main([str(tmp_path / "nowhere")]) == 1
    # --upto: each run read up to that strain, as a run that long
    whole = states.read_csv(tmp_path / "out" / "points.csv")[0]["strain_averaged"]
    assert mod.main([str(folder), "-o", str(tmp_path / "half"), "--upto", "0.15"]) == 0
    half = states.read_csv(tmp_path / "half" / "points.csv")[0]["strain_averaged"]
    assert whole > 0.25 and 0.12 < half <= 0.15
    # --since: from that strain on, as a run with that transient
    assert mod.main([str(folder), "-o", str(tmp_path / "late"), "--since", "0.15"]) == 0
    late = states.read_csv(tmp_path / "late" / "points.csv")[0]["strain_averaged"]
    assert late == pytest.approx(whole - 0.15, abs=1e-6)
    assert mod.main([str(folder), "--since", "-1"]) == 2
    other = tmp_path / "other"                      # a second sweep directory: one table
    (other / "points").mkdir(parents=True)
    shutil.copyfile(folder / "points" / "a.h5", other / "points" / "b.h5")
    assert mod.main([str(folder), str(other), "-o", str(tmp_path / "both")]) == 0
    assert [r["file"] for r in states.read_csv(tmp_path / "both" / "points.csv")] == ["a.h5",
                                                                                     "b.h5"]
    # --earlier: an earlier sweep's values beside each run, matched on I, A, seed (and N when
    # that index has it: an index of another N is not matched)
    index = tmp_path / "earlier.csv"
    index.write_text("inertial_number,activity,seed,mu,mu_err,phi,phi_err,delta_z,delta_z_err\n"
                     "0.1,0.3,1,0.5,0.1,0.6,0.1,0.7,0.1\n"
                     "0.1,0.5,1,0.123,0.004,0.777,0.002,0.45,0.03\n")
    capsys.readouterr()
    assert mod.main([str(folder), "--earlier", str(index)]) == 0
    out, err = capsys.readouterr()
    assert "earlier: mu, phi, delta_Z |" in out and "| 0.123 ± 0.004, 0.777 ± 0.002, 0.45 ± 0.03 |" in out
    assert "1 of 1 run(s) found" in err
    index.write_text("particles,inertial_number,activity,seed,mu,phi,delta_z\n"
                     "500,0.1,0.5,1,0.123,0.777,0.45\n")
    assert mod.main([str(folder), "--earlier", str(index)]) == 0
    out, err = capsys.readouterr()
    assert "earlier" not in out and "0 of 1 run(s) found" in err
    assert mod.main([str(folder), "--earlier", str(tmp_path / "none.csv")]) == 2


def test_swim_table_reads_the_windows_of_the_run_files(tiny_run_file, tmp_path, capsys):
    """The tiny run's own windows (24 x 0.1 of strain: its strain of 0.3 reaches three) are
    tabulated with --every-run (it is too short to be stationary, and left out without it); a
    file without them (an earlier activegran's) is skipped with the reason."""
    folder = sweep_dir(tmp_path, tiny_run_file, {"a.h5": None, "b.h5": None},
                       inertial_number=[0.1, 0.1], activity=[0.5, 0.5])
    with h5py.File(folder / "points" / "b.h5", "a") as f:
        for k in [k for k in f["summary"] if "swim" in k or "ckw" in k]:
            del f["summary"][k]
    mod = script("swim_table")
    assert mod.main([str(folder)]) == 1        # the tiny run is too short to be stationary
    assert "a.h5: not stationary" in capsys.readouterr().err
    assert mod.main([str(folder), "-o", str(tmp_path / "out"), "--every", "1",
                     "--every-run"]) == 0
    captured = capsys.readouterr()
    assert "b.h5: no swim windows" in captured.err
    text = captured.out
    assert "A = 0.5, I = 0.1, seeds 1:" in text and text.count("\n| 0.") >= 2
    assert (tmp_path / "out" / "table.md").read_text() + "\n" == text
    assert (tmp_path / "out" / "swim_windows.png").stat().st_size > 1000
    with h5py.File(folder / "points" / "a.h5", "a") as f:
        del f["summary"]["swim_windows"]
    assert mod.main([str(folder), "--every-run"]) == 1
    assert mod.main([str(tmp_path / "nowhere")]) == 1


def test_timestep_study_reads_the_committed_index_and_measures_the_collisions(capsys):
    """scripts/timestep_study.py on media/timestep_study: the table of the committed points,
    the head-on restitution at each time step through the engine (near the target e = 0.1 at
    t_c/25 and below), and the verdicts against the smallest time step."""
    mod = script("timestep_study")
    assert mod.main([str(SCRIPTS.parent / "media" / "timestep_study")]) == 0
    text = capsys.readouterr().out
    assert "t_c/25 agrees with the smallest time step" in text
    assert "t_c/15 DISAGREES" in text
    row = next(line for line in text.splitlines() if line.startswith("| t_c/25 |"))
    lightest, mean = (float(c) for c in row.strip("|").split("|")[1:3])
    assert 0.08 < lightest < 0.1 and 0.09 < mean < 0.105


@pytest.mark.parametrize("path", sorted(SCRIPTS.glob("*.py")), ids=lambda p: p.stem)
def test_every_script_answers_help(path):
    """Each script imports (its package code is there) and says what it takes."""
    res = subprocess.run([sys.executable, str(path), "--help"], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "usage:" in res.stdout
