"""``activegran export RUN.h5 -o RUN.gsd``: every field read back with ``gsd.hoomd`` against the run file.

One tiny active run (N = 40, strain 0.3, a frame every 0.1: 4 frames) serves every test.
"""

import sys

import numpy as np
import pytest

from activegran import cli, config, io
from activegran.export import INSTALL, into_tilted_box, quaternion

gsd_hoomd = pytest.importorskip("gsd.hoomd", reason="gsd not installed: pip install 'activegran[gsd]'")

from tests.conftest import TINY_RUN_GRAINS  # noqa: E402

N = TINY_RUN_GRAINS
F32 = dict(rtol=2e-6, atol=2e-6)   # GSD keeps particle data in single precision


@pytest.fixture(scope="module")
def run_file(tiny_run_file):
    return tiny_run_file


@pytest.fixture(scope="module")
def exported(run_file):
    out = run_file.with_name("exported.gsd")
    assert cli.main(["export", str(run_file), "-o", str(out), "--quiet"]) == 0
    return out


def rotate_x_axis(q):
    """The body x axis (1, 0, 0) turned by unit quaternions q = (w, x, y, z)."""
    w, x, y, z = q.T
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], axis=-1)


def test_every_frame_and_field_matches_the_run_file(run_file, exported):
    with io.open_run(run_file) as f:
        g = f["particles/grains"]
        raw = {name: g[f"{name}/value"][:] for name in
               ("position", "velocity", "theta", "omega", "delta_z", "contact_count", "sliding_count")}
        step, time = g["position/step"][:], g["position/time"][:]
        edges = g["box/edges/value"][:]
        diameter, mass = g["diameter"][:], g["mass"][:]
        shear_rate = float(f["parameters"].attrs["shear_rate"])
    count = raw["position"].shape[0]
    assert count == 4
    moved = 0
    with gsd_hoomd.open(exported, "r") as traj:
        assert len(traj) == count
        for k, fr in enumerate(traj):
            lx, ly, offset = edges[k, 0, 0], edges[k, 1, 1], edges[k, 1, 0]
            c, p = fr.configuration, fr.particles
            assert c.dimensions == 2 and c.step == step[k]
            np.testing.assert_allclose(c.box, [lx, ly, 0, offset / ly, 0, 0], **F32)
            assert p.N == N and list(p.types) == ["grain"] and np.all(p.typeid == 0)
            np.testing.assert_allclose(p.diameter, diameter, **F32)
            np.testing.assert_allclose(p.mass, mass, **F32)
            # the same points up to lattice vectors (L_x, 0), inside HOOMD's tilted, centred cell
            pos = p.position.astype(float)
            assert np.all(pos[:, 2] == 0)
            np.testing.assert_allclose(pos[:, 1], raw["position"][k][:, 1], **F32)
            shift = (pos[:, 0] - raw["position"][k][:, 0]) / lx
            np.testing.assert_allclose(shift, np.round(shift), atol=1e-5)
            moved += int(np.count_nonzero(np.round(shift)))
            frac = (pos[:, 0] - c.box[3] * pos[:, 1]) / lx
            assert np.all(frac >= -0.5 - 1e-6) and np.all(frac < 0.5 + 1e-6)
            assert np.all(np.abs(pos[:, 1] / ly) <= 0.5 + 1e-6)
            # orientation: the body axis e_i = (cos theta, sin theta) is the turned x axis
            theta = raw["theta"][k]
            np.testing.assert_allclose(np.linalg.norm(p.orientation, axis=1), 1, **F32)
            np.testing.assert_allclose(rotate_x_axis(p.orientation.astype(float)),
                                       np.stack([np.cos(theta), np.sin(theta), 0 * theta], -1),
                                       atol=1e-5)
            np.testing.assert_allclose(p.velocity[:, :2], raw["velocity"][k], **F32)
            assert np.all(p.velocity[:, 2] == 0)
            log = fr.log
            np.testing.assert_allclose(log["particles/delta_Z"], raw["delta_z"][k], **F32)
            np.testing.assert_allclose(log["particles/omega"], raw["omega"][k], **F32)
            np.testing.assert_array_equal(log["particles/contacts"], raw["contact_count"][k])
            np.testing.assert_array_equal(log["particles/sliding_contacts"], raw["sliding_count"][k])
            np.testing.assert_allclose(log["activegran/time"], [time[k]])
            np.testing.assert_allclose(log["activegran/strain"], [shear_rate * time[k]])
            np.testing.assert_allclose(log["activegran/offset"], [offset])
    # the run is active and sheared: angles turned, the cell is tilted, per-grain values vary
    assert not np.allclose(raw["theta"][0], raw["theta"][-1])
    assert np.ptp(raw["delta_z"][-1]) > 0
    assert abs(edges[-1, 1, 0]) > 0.1 and moved > 0   # some grains crossed into the tilted cell


def test_into_tilted_box_and_quaternion_conventions():
    lx, ly, offset = 10.0, 8.0, 2.0                 # xy = 0.25
    r = np.array([[4.9, 3.9], [-4.9, -3.9], [0.0, 0.0], [-4.0, 3.0]])
    got = into_tilted_box(r, lx, ly, offset)
    # fractional x = (x - 0.25 y)/10: 0.39 -> stays; -0.392 -> stays; 0; (-4 - 0.75)/10 = -0.475
    np.testing.assert_allclose(got, r)
    r2 = np.array([[-4.9, 3.9], [4.9, -3.9]])       # fractional -0.5875 and 0.5875: moved
    np.testing.assert_allclose(into_tilted_box(r2, lx, ly, offset), [[5.1, 3.9], [-5.1, -3.9]])
    q = quaternion(np.array([0.0, np.pi / 2, np.pi]))
    np.testing.assert_allclose(q, [[1, 0, 0, 0], [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], [0, 0, 0, 1]],
                               atol=1e-15)


def test_missing_gsd_is_one_line_naming_the_extra(run_file, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "gsd", None)
    monkeypatch.setitem(sys.modules, "gsd.hoomd", None)
    out = tmp_path / "x.gsd"
    assert cli.main(["export", str(run_file), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and INSTALL in err and "activegran[gsd]" in INSTALL
    assert not out.exists()


def test_bad_exports_are_one_line_and_keep_what_exists(run_file, tmp_path, capsys):
    empty = tmp_path / "empty.h5"
    cfg = config.load(None, {"system.particles": N})
    io.RunWriter(empty, cfg.to_toml(), 1, np.ones(N), np.ones(N)).close()
    kept = tmp_path / "kept.gsd"
    kept.write_bytes(b"an earlier export")
    cases = [
        ([str(empty), "-o", str(kept)], "holds no frames"),
        ([str(run_file), "-o", str(tmp_path / "run.h5")], "should end in .gsd"),
        ([str(run_file), "-o", str(tmp_path / "no" / "such" / "dir.gsd")], "does not exist"),
        ([str(tmp_path / "missing.h5"), "-o", str(kept)], "does not exist"),
    ]
    for argv, words in cases:
        assert cli.main(["export", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, (argv, err)
    assert kept.read_bytes() == b"an earlier export"
    assert not list(tmp_path.glob("*.new"))


def test_default_output_is_next_to_the_run_file(run_file, capsys):
    out = run_file.with_suffix(".gsd")
    out.unlink(missing_ok=True)
    assert cli.main(["export", str(run_file)]) == 0
    assert out.exists() and "4 frame(s)" in capsys.readouterr().out
    with gsd_hoomd.open(out, "r") as traj:
        assert len(traj) == 4


def test_a_write_error_midway_keeps_the_earlier_export(run_file, tmp_path, monkeypatch, capsys):
    kept = tmp_path / "kept.gsd"
    kept.write_bytes(b"an earlier export")
    real_append, calls = gsd_hoomd.HOOMDTrajectory.append, []

    def append_then_fail(self, frame):
        calls.append(1)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real_append(self, frame)

    monkeypatch.setattr(gsd_hoomd.HOOMDTrajectory, "append", append_then_fail)
    assert cli.main(["export", str(run_file), "-o", str(kept)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left on device" in err
    assert kept.read_bytes() == b"an earlier export"
    assert not list(tmp_path.glob("*.new"))
