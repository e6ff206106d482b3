"""Pictures (docs/model.md section 8): snapshot colours and periodic copies, kymograph lines, videos."""

import dataclasses
import warnings

import imageio.v2 as imageio
import imageio.v3 as imageio3
import numpy as np
import pytest

from activegran import geometry
from activegran.frame import Box, Frame
from activegran.render import colormap, kymograph, raster, video

LX, LY = 10.0, 8.0


def make_frame(position, delta_z, diameter=None, offset=0.0, theta=None, lx=LX, ly=LY):
    position = np.asarray(position, dtype=float).reshape(-1, 2)
    n = position.shape[0]
    diameter = np.ones(n) if diameter is None else np.asarray(diameter, dtype=float)
    return Frame(
        position=position,
        diameter=diameter,
        box=Box(lx, ly, offset),
        delta_z=np.asarray(delta_z, dtype=float),
        theta=None if theta is None else np.asarray(theta, dtype=float),
    )


@pytest.fixture(scope="module")
def renderer():
    return raster.SnapshotRenderer(256)


def expected_colour(delta_z):
    return colormap.lut()[colormap.lut_index(delta_z)]


def pixel_at(renderer, picture, frame, point):
    row, col = renderer.layout(frame.box).pixel_index(point)
    return picture[row, col]


# --- colour map -------------------------------------------------------------


def test_lookup_rule_and_diverging_colours():
    table = colormap.lut()
    assert table.shape == (256, 3) and table.dtype == np.uint8
    index = colormap.lut_index([-3.0, 0.0, 3.0, np.nan, -7.0, 9.0])
    assert index.tolist() == [0, 128, 255, -1, 0, 255]
    blue, red = table[0].astype(int), table[255].astype(int)
    assert blue[2] > blue[0] and red[0] > red[2]  # hyperstatic blue, hypostatic red
    assert colormap.colours(np.nan).tolist() == list(colormap.NAN_COLOUR)


def test_unknown_colour_map_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown colour map"):
        colormap.lut("no_such_map")


# --- snapshot ---------------------------------------------------------------


def test_disk_centre_has_its_lut_colour_and_gap_is_background(renderer):
    values = [-3.0, -1.2, 0.4, 2.7]
    centres = [(-3.0, 2.0), (2.0, 2.5), (-2.5, -2.0), (3.0, -1.5)]
    frame = make_frame(centres, values, diameter=[1.0, 0.8, 1.2, 1.0])
    picture = renderer.render(frame)
    assert picture.shape == renderer.shape and picture.dtype == np.uint8
    for centre, value in zip(centres, values, strict=True):
        assert pixel_at(renderer, picture, frame, centre).tolist() == expected_colour(value).tolist()
    for gap in [(0.0, 0.0), (-4.0, -3.5), (4.2, 3.3)]:
        assert pixel_at(renderer, picture, frame, gap).tolist() == list(renderer.background)


def test_disk_crossing_right_edge_appears_on_the_left(renderer):
    frame = make_frame([(LX / 2 - 0.2, 0.5)], [-2.0])
    picture = renderer.render(frame)
    colour = expected_colour(-2.0).tolist()
    assert pixel_at(renderer, picture, frame, (LX / 2 - 0.1, 0.5)).tolist() == colour
    assert pixel_at(renderer, picture, frame, (-LX / 2 + 0.1, 0.5)).tolist() == colour
    assert pixel_at(renderer, picture, frame, (-LX / 2 + 0.1, 2.5)).tolist() == list(renderer.background)


@pytest.mark.parametrize("offset", [3.0, 13.0, -7.0])
def test_disk_crossing_sheared_top_edge_appears_at_bottom_shifted(renderer, offset):
    # Image below a disk near the top: (x - offset, y - Ly), wrapped in x (docs/model.md section 4).
    top = (1.0, LY / 2 - 0.2)
    bottom = (-4.0, -LY / 2 + 0.2)  # its image above is at x + offset = -1 (mod Lx)
    frame = make_frame([top, bottom], [2.0, -2.5], offset=offset)
    picture = renderer.render(frame)
    red, blue = expected_colour(2.0).tolist(), expected_colour(-2.5).tolist()
    background = list(renderer.background)
    assert pixel_at(renderer, picture, frame, (1.0 - 3.0, -LY / 2 + 0.1)).tolist() == red
    assert pixel_at(renderer, picture, frame, (1.0, -LY / 2 + 0.1)).tolist() == background
    assert pixel_at(renderer, picture, frame, (-4.0 + 3.0, LY / 2 - 0.1)).tolist() == blue
    assert pixel_at(renderer, picture, frame, (-4.0, LY / 2 - 0.1)).tolist() == background


def test_corner_disk_has_all_its_sheared_copies(renderer):
    # Near the top-right corner; its copy below is shifted by -offset and wraps in x.
    frame = make_frame([(LX / 2 - 0.2, LY / 2 - 0.2)], [1.0], diameter=[1.6], offset=0.05)
    picture = renderer.render(frame)
    colour = expected_colour(1.0).tolist()
    for point in [
        (LX / 2 - 0.1, LY / 2 - 0.1),
        (-LX / 2 + 0.1, LY / 2 - 0.1),
        (LX / 2 - 0.3, -LY / 2 + 0.1),
        (-LX / 2 + 0.1, -LY / 2 + 0.1),
    ]:
        assert pixel_at(renderer, picture, frame, point).tolist() == colour


def reference_picture(renderer, frame):
    """Numpy twin of the kernel: every disk copy against every pixel, no tiles."""
    layout = renderer.layout(frame.box)
    radius_world = 0.5 * frame.diameter
    world, source = raster.periodic_images(frame.position, radius_world + 2.0 / layout.scale, frame.box)
    centre = layout.to_pixel(world)
    radius = radius_world[source] * layout.scale
    fills = colormap.colours(frame.delta_z[source]).astype(float)
    cols, rows = np.meshgrid(np.arange(renderer.panel_width) + 0.5, np.arange(renderer.height) + 0.5)
    colour = np.empty(cols.shape + (3,))
    colour[:] = renderer.background
    inside = (cols >= layout.left) & (cols < layout.right) & (rows >= layout.top) & (rows < layout.bottom)
    for (cx, cy), r, fill in zip(centre, radius, fills, strict=True):
        distance = np.hypot(cols - cx, rows - cy)
        coverage = (np.clip(r + 0.5 - distance, 0, 1) * inside)[..., None]
        ring = np.clip(distance - (r - min(renderer.edge_width, 0.2 * r)) + 0.5, 0, 1)[..., None]
        shade = fill * (1 - ring) + np.asarray(raster.EDGE_COLOUR, float) * ring
        colour = colour * (1 - coverage) + shade * coverage
    width = renderer.outline_width
    band = (
        (cols >= layout.left - width)
        & (cols < layout.right + width)
        & (rows >= layout.top - width)
        & (rows < layout.bottom + width)
        & ~inside
    )
    colour[band] = raster.OUTLINE_COLOUR
    return np.rint(colour).astype(np.uint8)


@pytest.mark.parametrize("seed", [0, 1])
def test_kernel_matches_numpy_twin_with_all_periodic_copies(renderer, seed):
    rng = np.random.default_rng(seed)
    n = 30
    position = rng.uniform([-LX / 2, -LY / 2], [LX / 2, LY / 2], (n, 2))
    position[:8, 0] = rng.choice([-1, 1], 8) * (LX / 2 - rng.uniform(0, 0.5, 8))
    position[8:16, 1] = rng.choice([-1, 1], 8) * (LY / 2 - rng.uniform(0, 0.5, 8))
    values = rng.uniform(-3, 3, n)
    values[0] = np.nan
    frame = make_frame(position, values, rng.uniform(0.8, 1.2, n), offset=rng.uniform(-20, 20))
    picture = renderer.render(frame)[:, : renderer.panel_width].astype(int)
    reference = reference_picture(renderer, frame).astype(int)
    assert np.abs(picture - reference).max() <= 1
    assert np.mean(picture == reference) > 0.999


def test_overlaps_are_deterministic_higher_index_on_top(renderer):
    frame = make_frame([(0.0, 0.0), (0.3, 0.0)], [-3.0, 3.0])
    first, second = renderer.render(frame), renderer.render(frame)
    assert np.array_equal(first, second)
    assert pixel_at(renderer, first, frame, (0.15, 0.0)).tolist() == expected_colour(3.0).tolist()


def test_arrows_mark_the_body_direction(renderer):
    frame = make_frame([(0.0, 0.0)], [0.0], diameter=[2.0], theta=[0.0])
    plain = renderer.render(frame)
    arrows = renderer.render(frame, arrows=True)
    shaft = pixel_at(renderer, arrows, frame, (0.4, 0.0)).astype(int)
    behind = pixel_at(renderer, arrows, frame, (-0.4, 0.0)).tolist()
    assert shaft.sum() < 200  # dark: the arrow colour
    assert behind == expected_colour(0.0).tolist()
    assert not np.array_equal(plain, arrows)
    with pytest.raises(ValueError, match="theta"):
        renderer.render(make_frame([(0.0, 0.0)], [0.0]), arrows=True)


def test_fixed_canvas_for_any_cell_shape_and_legend_panel(renderer):
    tall = make_frame([(0.0, 0.0)], [0.0], ly=14.0)
    assert renderer.render(tall).shape == renderer.shape
    legend = renderer.render(tall)[:, renderer.panel_width :].reshape(-1, 3)
    table = {tuple(colour) for colour in colormap.lut().tolist()}
    shown = {tuple(colour) for colour in legend.tolist()} & table
    assert len(shown) > 50


def test_bad_frame_is_a_clear_error(renderer):
    frame = Frame(np.zeros((3, 2)), np.ones(2), Box(LX, LY), np.zeros(3))
    with pytest.raises(ValueError, match="diameter"):
        renderer.render(frame)


def test_render_snapshot_writes_png(tmp_path):
    frame = make_frame([(0.0, 0.0)], [1.0])
    path = tmp_path / "snapshot.png"
    picture = raster.render_snapshot(frame, path, width=256)
    assert np.array_equal(imageio3.imread(path), picture)


# --- kymograph --------------------------------------------------------------


def brute_force_line(frame, width):
    """Sample by sample: nearest image of every disk (sheared cell), highest index wins."""
    samples = kymograph.sample_positions(frame.box.lx, width)
    line = np.full(width, np.nan, np.float32)
    for j, x in enumerate(samples):
        dr, _ = geometry.displacement(
            np.array([x, 0.0]), frame.position, frame.box.lx, frame.box.ly, frame.box.offset
        )
        covered = np.flatnonzero(np.hypot(dr[:, 0], dr[:, 1]) < 0.5 * frame.diameter)
        if covered.size:
            line[j] = frame.delta_z[covered.max()]
    return line


def test_kymograph_line_by_hand():
    frame = make_frame([(0.0, 0.0), (4.8, 0.1), (-2.0, 2.0), (2.5, -0.45)], [-2.0, 1.5, 3.0, 0.5])
    line = kymograph.kymograph_line(frame, 100)
    x = kymograph.sample_positions(LX, 100)
    assert line.shape == (100,) and line.dtype == np.float32
    at = lambda value: line[np.argmin(np.abs(x - value))]
    assert at(0.05) == -2.0
    assert at(4.95) == 1.5 and at(-4.95) == 1.5  # crosses the x boundary
    assert np.isnan(at(-3.05)) and np.isnan(at(-2.0))  # gap; grain off the line
    assert at(2.55) == 0.5 and np.isnan(at(2.85))  # short chord
    assert not np.any(line == 3.0)
    np.testing.assert_array_equal(line, brute_force_line(frame, 100))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kymograph_line_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = 40
    position = rng.uniform([-LX / 2, -1.5], [LX / 2, 1.5], (n, 2))
    frame = make_frame(position, rng.uniform(-3, 3, n), rng.uniform(0.8, 1.2, n), offset=rng.uniform(-9, 9))
    np.testing.assert_array_equal(kymograph.kymograph_line(frame, 257), brute_force_line(frame, 257))


def test_kymograph_line_through_sheared_boundary_of_a_thin_cell():
    # Ly < d: the line meets copies from the rows above and below (x shifted by offset).
    frame = make_frame([(0.0, 0.4), (3.0, -0.3)], [-1.0, 2.0], offset=2.0, ly=0.9)
    np.testing.assert_array_equal(kymograph.kymograph_line(frame, 200), brute_force_line(frame, 200))


def test_render_kymograph_rows_and_labelled_png(tmp_path):
    rng = np.random.default_rng(0)
    lines = rng.uniform(-3, 3, (7, 50)).astype(np.float32)
    lines[:, :5] = np.nan
    times = np.linspace(0.0, 3.0, 7)
    path = tmp_path / "kymograph.png"
    picture = kymograph.render_kymograph(lines, times, LX, path, figure_size=(4, 3), dpi=80)
    assert picture.shape == (7, 50, 3)
    assert picture[3, 10].tolist() == expected_colour(lines[3, 10]).tolist()
    assert picture[3, 2].tolist() == list(colormap.BACKGROUND)
    assert imageio3.imread(path).shape[:2] == (240, 320)
    with pytest.raises(ValueError, match="one entry per kymograph line"):
        kymograph.render_kymograph(lines, times[:-1], LX)


def test_growing_kymograph_fills_from_the_top():
    lines = np.zeros((5, 20), np.float32) + 3.0
    figure = kymograph.GrowingKymograph(lines, np.arange(5.0), LX, figure_size=(4, 3), dpi=80)
    red = expected_colour(3.0)
    shown = [np.all(figure.picture(rows) == red, axis=-1).sum() for rows in range(6)]
    assert shown[0] == 0 and all(a < b for a, b in zip(shown[:-1], shown[1:], strict=True))


# --- video ------------------------------------------------------------------


def pictures(count, height=47, width=63):
    for index in range(count):
        picture = np.zeros((height, width, 3), np.uint8)
        picture[:, : 10 * (index + 1)] = (200, 40, 40)
        yield picture


def test_mp4_decodes_to_frame_count_and_even_size(tmp_path):
    path = video.write_video(pictures(6), tmp_path / "movie.mp4", fps=10)
    assert path.suffix == ".mp4"
    reader = imageio.get_reader(path)
    assert reader.count_frames() == 6
    assert reader.get_meta_data()["size"] == (64, 48)
    reader.close()


def test_gif_decodes_to_frame_count_and_size(tmp_path):
    path = video.write_video(pictures(4), tmp_path / "movie.gif", fps=10, overlay=["a", "b"])
    decoded = imageio3.imread(path, index=None)
    assert decoded.shape[:3] == (4, 48, 64)
    assert np.abs(decoded[-1, 20, 35, :3].astype(int) - [200, 40, 40]).max() <= 8


def test_mp4_falls_back_to_gif_without_ffmpeg(tmp_path, monkeypatch):
    monkeypatch.setattr(video, "ffmpeg_available", lambda: False)
    with pytest.warns(RuntimeWarning, match="ffmpeg not found"):
        path = video.write_video(pictures(3), tmp_path / "movie.mp4")
    assert path.name == "movie.gif"
    assert imageio3.imread(path, index=None).shape[0] == 3


def test_video_argument_errors(tmp_path):
    with pytest.raises(ValueError, match=".mp4 or .gif"):
        video.write_video(pictures(1), tmp_path / "movie.avi")
    with pytest.raises(ValueError, match="no frames"):
        video.write_video(iter(()), tmp_path / "movie.gif")
    mixed = [next(pictures(1)), next(pictures(1, height=30))]
    with pytest.raises(ValueError, match="size"):
        video.write_video(mixed, tmp_path / "mixed.gif")


def test_overlay_text_changes_the_corner():
    picture = np.full((120, 160, 3), 30, np.uint8)
    marked = video.draw_overlay(picture, "t = 1.00 \u03c4")
    assert marked.shape == picture.shape
    assert not np.array_equal(marked[:20, :60], picture[:20, :60])
    assert np.array_equal(marked[-20:], picture[-20:])


def test_snapshot_and_kymograph_videos(renderer, tmp_path):
    def frames():
        for step in range(3):
            frame = make_frame([(0.5 * step, 0.0), (-3.0, 1.0)], [1.0, -1.0], offset=step)
            yield dataclasses.replace(frame, time=0.1 * step, strain=0.01 * step)

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        path = video.write_snapshot_video(
            frames(), tmp_path / "snapshots.mp4", renderer=renderer, mu=[0.3, 0.31, 0.32]
        )
    reader = imageio.get_reader(path)
    assert reader.count_frames() == 3
    assert reader.get_meta_data()["size"] == (renderer.width, renderer.height)
    reader.close()
    lines = [kymograph.kymograph_line(frame, 64) for frame in frames()]
    path = video.write_kymograph_video(
        lines,
        [0.0, 0.1, 0.2],
        LX,
        tmp_path / "kymograph.gif",
        frame_count=2,
        figure_size=(4, 3),
        dpi=80,
    )
    assert imageio3.imread(path, index=None).shape[:3] == (2, 240, 320)
    caption = video.frame_caption(next(frames()), mu=0.3)
    assert "\u03c6 =" in caption and "\u03bc = 0.300" in caption
