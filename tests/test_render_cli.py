"""``activegran render`` (docs/model.md section 8): pictures and videos of a run file, one-line errors.

One tiny run (N = 40, strain 0.3: 4 frames, 15 kymograph lines) serves every test.
"""

import argparse

import imageio.v3 as imageio
import numpy as np
import pytest

from activegran import config, io
from activegran.render import commands, video
from activegran.render.raster import SnapshotRenderer
from tests.conftest import TINY_RUN_GRAINS  # noqa: E402

N = TINY_RUN_GRAINS
WIDTH = 320


@pytest.fixture(scope="module")
def run_file(tiny_run_file):
    return tiny_run_file


@pytest.fixture(scope="module")
def empty_run(tmp_path_factory):
    """A valid run file that holds neither frames nor kymograph lines."""
    path = tmp_path_factory.mktemp("render_cli_empty") / "empty.h5"
    cfg = config.load(None, {"system.particles": N})
    io.RunWriter(path, cfg.to_toml(), 1, np.ones(N), np.ones(N)).close()
    return path


def parse(*argv):
    parser = argparse.ArgumentParser(prog="activegran")
    sub = parser.add_subparsers(dest="command", required=True)
    commands.add_render_parser(sub)
    return parser.parse_args(["render", *map(str, argv)])


def render(*argv) -> int:
    return commands.render_main(parse(*argv, "--quiet"))


def even(shape):
    return (shape[0] + shape[0] % 2, shape[1] + shape[1] % 2)


def test_tiny_run_has_what_the_tests_expect(run_file):
    assert io.frame_count(run_file) == 4
    assert io.read_observables(run_file)["kymograph"][1].shape[0] == 15


def test_snapshot_png_is_the_renderer_picture_under_a_caption(run_file, tmp_path):
    out = tmp_path / "snap.png"
    assert render(run_file, "--snapshot", out, "--width", WIDTH) == 0
    picture = imageio.imread(out)
    expected = SnapshotRenderer(WIDTH).render(io.read_frame(run_file, -1))
    assert picture.shape[1] == WIDTH and picture.shape[0] > expected.shape[0]
    assert np.array_equal(picture[-expected.shape[0]:], expected)
    bare = tmp_path / "bare.png"
    render(run_file, "--snapshot", bare, "--width", WIDTH, "--no-caption", "--frame", 0)
    assert np.array_equal(imageio.imread(bare), SnapshotRenderer(WIDTH).render(io.read_frame(run_file, 0)))


def test_caption_has_run_time_strain_mu_phi(run_file):
    data = commands.RunPictureData.read(run_file)
    first, last = data.frame(0), data.frame(-1)
    assert "N = 40" in data.caption(first) and "I = 0.1" in data.caption(first)
    assert "\u03b3 = 0.000" in data.caption(first)  # strain of frame 0 is 0, not the first sample's
    assert "\u03bc = " in data.caption(first)  # the first sample lies one interval after frame 0
    assert data.value_at("mu", last.time + 10.0) is None  # no extrapolation beyond the samples
    text = data.caption(last)
    assert "\u03b3 = 0.300" in text and "\u03bc = " in text and "\u03c6 = " in text
    times, mu = io.read_observables(run_file)["mu"]
    assert f"\u03bc = {np.interp(last.time, times, mu):.3f}" in text


def test_kymograph_png_is_labelled_figure(run_file, tmp_path):
    out = tmp_path / "kymo.png"
    assert render(run_file, "--kymograph", out, "--width", WIDTH) == 0
    picture = imageio.imread(out)
    assert picture.shape == (240, WIDTH, 3)  # 8 x 6 inches at WIDTH / 8 dpi
    assert len(np.unique(picture.reshape(-1, 3), axis=0)) > 20  # data, labels and colour bar


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_videos_decode_to_every_frame(run_file, tmp_path, suffix):
    out, kymo = tmp_path / f"frames{suffix}", tmp_path / f"kymo{suffix}"
    assert render(run_file, "--video", out, "--kymograph-video", kymo, "--width", WIDTH, "--fps", 10) == 0
    frames = imageio.imread(out, index=None)
    snapshot = tmp_path / "snap.png"
    render(run_file, "--snapshot", snapshot, "--width", WIDTH)
    assert frames.shape[0] == io.frame_count(run_file)
    assert frames.shape[1:3] == even(imageio.imread(snapshot).shape)
    lines = imageio.imread(kymo, index=None)
    assert lines.shape[0] == 15 and lines.shape[1:3] == (240, WIDTH)


def test_everything_at_once_prints_one_line_per_file(run_file, tmp_path, capsys):
    names = ["s.png", "k.png", "v.gif", "kv.gif"]
    flags = ["--snapshot", "--kymograph", "--video", "--kymograph-video"]
    argv = [run_file, "--width", 128, "--arrows"]
    for flag, name in zip(flags, names):
        argv += [flag, tmp_path / "sub" / name]
    assert commands.render_main(parse(*argv)) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 4 and all(line.startswith("wrote ") for line in out)
    assert all((tmp_path / "sub" / name).stat().st_size > 0 for name in names)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--snapshot", "s.jpg"], "use a .png name"),
        (["--kymograph", "k"], "use a .png name"),
        (["--video", "v.avi"], "use a .mp4 or .gif name"),
        (["--kymograph-video", "k.png"], "use a .mp4 or .gif name"),
        ([], "nothing to render"),
        (["--snapshot", "s.png", "--frame", 4], "out of range"),
        (["--snapshot", "s.png", "--frame", -5], "holds 4 frames"),
        (["--snapshot", "s.png", "--width", 10], "at least 64"),
        (["--video", "v.gif", "--quality", 11], "outside 0 .. 10"),
    ],
)
def test_bad_arguments_are_one_line_errors(run_file, tmp_path, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=message) as error:
        render(run_file, *argv)
    assert "\n" not in str(error.value)
    assert not list(tmp_path.iterdir())  # checked before anything is written


def test_missing_and_foreign_files(tmp_path):
    with pytest.raises(ValueError, match="does not exist: give a .h5 file"):
        render(tmp_path / "nope.h5", "--snapshot", tmp_path / "s.png")
    foreign = tmp_path / "foreign.h5"
    foreign.write_bytes(b"not hdf5")
    with pytest.raises(ValueError, match="not a readable HDF5 file"):
        render(foreign, "--snapshot", tmp_path / "s.png")


def test_file_without_frames_or_kymograph(empty_run, tmp_path):
    with pytest.raises(ValueError, match="no saved frames: re-run with frames on"):
        render(empty_run, "--snapshot", tmp_path / "s.png")
    with pytest.raises(ValueError, match="no saved frames"):
        render(empty_run, "--video", tmp_path / "v.gif")
    with pytest.raises(ValueError, match="no kymograph lines.*run.kymograph_interval"):
        render(empty_run, "--kymograph", tmp_path / "k.png")
    assert not list(tmp_path.iterdir())


def test_mp4_without_ffmpeg_names_the_fix(run_file, tmp_path, monkeypatch):
    monkeypatch.setattr(video, "ffmpeg_available", lambda: False)
    for flag in ("--video", "--kymograph-video"):
        with pytest.raises(ValueError, match="ffmpeg not found: pip install imageio-ffmpeg, or ask for a"):
            render(run_file, flag, tmp_path / "v.mp4")
    assert render(run_file, "--kymograph-video", tmp_path / "k.gif", "--width", 128) == 0


def test_profile_kymograph_of_a_run_and_of_a_file_without_profiles(run_file, tmp_path, capsys):
    import shutil

    import h5py

    from activegran.cli import main
    from activegran.render.profiles import read_profiles

    p = read_profiles(run_file)
    assert p["phi"].shape == (len(p["strain"]), p["phi"].shape[1]) and np.all(p["phi"] >= 0)
    assert main(["render", str(run_file), "--profile-kymograph", str(tmp_path / "p.png"),
                 "-q"]) == 0
    assert imageio.imread(tmp_path / "p.png").shape[2] in (3, 4)
    old = tmp_path / "old.h5"
    shutil.copyfile(run_file, old)
    with h5py.File(old, "a") as f:
        del f["observables/phi_profile"]
    assert main(["render", str(old), "--profile-kymograph", str(tmp_path / "q.png")]) == 2
    err = capsys.readouterr().err
    assert "holds no profiles" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "q.png").exists()
