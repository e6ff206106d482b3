"""``activegran demo`` (docs/model.md section 8): the live loop, headless, and its no-display message."""

import argparse

import imageio.v3 as imageio
import numpy as np
import pytest

from activegran import demo

N = 40
WIDTH = 256
SMALL = ["-N", N, "--preparation", 1.0, "--steps-per-frame", 20, "--width", WIDTH, "--quiet"]


def parse(*argv):
    parser = argparse.ArgumentParser(prog="activegran")
    sub = parser.add_subparsers(dest="command", required=True)
    demo.add_demo_parser(sub)
    return parser.parse_args(["demo", *map(str, argv)])


@pytest.fixture(scope="module")
def loop():
    return demo.DemoLoop(N, 0.05, 0.0, steps_per_frame=20, width=WIDTH, preparation=1.0).start()


def test_offscreen_demo_writes_a_decodable_video(tmp_path, capsys):
    out = tmp_path / "demo.mp4"
    assert demo.demo_main(parse(*SMALL, "--offscreen", out, "--frames", 3, "-A", 0.3)) == 0
    frames = imageio.imread(out, index=None)
    shape = demo.DemoLoop(N, width=WIDTH).picture_shape
    assert frames.shape == (3, shape[0] + shape[0] % 2, shape[1] + shape[1] % 2, 3)
    assert np.ptp(frames[-1].astype(int)) > 100  # a picture, not a blank
    assert capsys.readouterr().err == ""  # --quiet


def test_loop_advances_and_reads_out(loop):
    steps = int(loop.sim.engine.steps[0])
    strain = loop.readout()["strain"]
    values = loop.step_frame()
    assert int(loop.sim.engine.steps[0]) == steps + 20
    assert values["strain"] > strain
    assert set(values) >= {"mu", "phi", "delta_z", "coordination", "sliding_fraction"}
    assert 0.0 < values["phi"] < 1.0 and np.isfinite(values["mu"])
    loop.paused = True
    try:
        loop.step_frame()
        assert int(loop.sim.engine.steps[0]) == steps + 20
        assert "(paused)" in loop.caption()
    finally:
        loop.paused = False


def test_readout_is_the_state_shown(loop):
    """With one step a frame, the readout is that step's state: Z, zeta and delta_Z as the
    per-grain contact counts give them, phi as the grains and the box give it."""
    engine = loop.sim.engine
    every = loop.steps_per_frame
    loop.steps_per_frame = 1
    try:
        values = loop.step_frame()
    finally:
        loop.steps_per_frame = every
    contacts = engine.contacts.to_numpy()[0].sum()
    sliding = engine.sliding.to_numpy()[0].sum()
    assert contacts > 0
    z = contacts / N
    assert values["coordination"] == pytest.approx(z, rel=1e-12)
    assert values["sliding_fraction"] == pytest.approx(sliding / contacts, rel=1e-12)
    assert values["delta_z"] == pytest.approx(3.0 + sliding / contacts - z, rel=1e-12)
    d = engine.diameter.to_numpy()[0]
    area = float(engine.lx[0]) * float(engine.ly[0])
    assert values["phi"] == pytest.approx(np.sum(np.pi * d**2 / 4) / area, rel=1e-12)


def test_activity_changes_the_active_force(loop):
    engine = loop.sim.engine
    loop.set_activity(0.4)
    assert engine.force_target[0] == pytest.approx(0.4)  # F = A P d, P = d = 1
    loop.step_frame()
    assert engine.force_now[0] == pytest.approx(0.4)
    assert "A = 0.40" in loop.caption()
    loop.set_activity(0.0)
    loop.step_frame()
    assert engine.force_now[0] == 0.0


def test_inertial_number_changes_the_shear_rate(loop):
    engine = loop.sim.engine
    loop.set_inertial_number(0.1)
    assert engine.shear_rate[0] == pytest.approx(0.1)  # gamma_dot = I sqrt(P/rho)/d
    strain = float(engine.strain[0])
    loop.step_frame()
    assert float(engine.strain[0]) - strain == pytest.approx(0.1 * loop.sim.dt * 20, rel=1e-6)
    loop.set_inertial_number(0.05)
    assert engine.shear_rate[0] == pytest.approx(0.05)


def test_picture_has_the_announced_shape(loop):
    picture = loop.picture()
    assert picture.shape == loop.picture_shape and picture.dtype == np.uint8


def test_window_sliders_drive_the_loop_headless(loop):
    height, width, _ = loop.picture_shape
    gui = demo.open_window(width, height, show=False)  # ti.GUI without a window
    view = demo.WindowView(loop, gui)
    assert view.activity_slider.value == pytest.approx(loop.activity)
    steps = int(loop.sim.engine.steps[0])
    view.activity_slider.value = 0.25
    view.inertial_slider.value = -1.5
    assert view.run(max_frames=2) == 2
    assert int(loop.sim.engine.steps[0]) == steps + 40
    assert loop.activity == pytest.approx(0.25, abs=1e-4)
    assert loop.inertial_number == pytest.approx(10**-1.5, rel=1e-3)
    assert loop.sim.engine.force_target[0] == pytest.approx(0.25, abs=1e-4)
    assert loop.sim.engine.shear_rate[0] == pytest.approx(10**-1.5, rel=1e-3)
    loop.set_activity(0.0)
    loop.set_inertial_number(0.05)


def test_no_display_prints_one_line(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr(demo.sys, "platform", "linux")
    assert demo.demo_main(parse(*SMALL)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no display found" in err and "--offscreen OUT.mp4" in err


def test_failing_window_prints_the_same_line(monkeypatch, capsys):
    import taichi as ti

    def no_window(*args, **kwargs):
        raise RuntimeError("Taichi fails to create a window")

    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setattr(ti, "GUI", no_window)
    assert demo.demo_main(parse(*SMALL)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no display found" in err and "--offscreen" in err


def test_bad_offscreen_name_is_a_one_line_error(tmp_path):
    with pytest.raises(ValueError, match="use a .mp4 or .gif name"):
        demo.demo_main(parse(*SMALL, "--offscreen", tmp_path / "demo.avi"))
    with pytest.raises(ValueError, match="at least 1"):
        demo.demo_main(parse(*SMALL, "--offscreen", tmp_path / "demo.gif", "--frames", 0))
