"""Spatio-temporal diagram of delta_Z along the central line of the cell (docs/model.md section 8).

:func:`kymograph_line` samples, at one time, the ``delta_Z_i`` (docs/model.md section 6)
of the grain covering each of ``width`` points of the line ``y = 0``; stacking
lines over time gives the kymograph (``x`` across, time down), drawn with the
same lookup table as the snapshots (:mod:`activegran.render.colormap`).

Sample ``j`` sits at ``x_j = -Lx/2 + (j + 1/2) Lx / width``.  A point is covered
by a disk when it lies strictly inside it (periodic copies included); where
disks overlap, the higher grain index wins, as in the snapshot, which paints
higher indices on top.  No disk: NaN (drawn in the background colour).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from activegran import geometry
from activegran.frame import Frame
from activegran.render import colormap
from activegran.render.layout import check_frame, periodic_images


def sample_positions(lx: float, width: int) -> np.ndarray:
    """The ``width`` sample abscissae [d] of a kymograph line."""
    return -0.5 * lx + (np.arange(int(width)) + 0.5) * (lx / int(width))


def kymograph_line(frame: Frame, width: int) -> np.ndarray:
    """delta_Z of the grain covering each sample of the line y = 0; (width,) float32.

    Vectorised, O(N + width): each disk crossing the line covers an interval of
    samples given by its half chord ``sqrt(r^2 - y^2)``.
    """
    width = int(width)
    if width < 1:
        raise ValueError(f"kymograph width must be a positive number of samples, got {width}")
    check_frame(frame)
    lx = frame.box.lx
    radius = 0.5 * np.asarray(frame.diameter, dtype=float)
    # Only disks near the line (or, in a cell thinner than a disk, near its edges) can cover it.
    y = np.asarray(frame.position, dtype=float)[:, 1]
    y = geometry.periodic(y, frame.box.ly)
    near = np.flatnonzero((np.abs(y) < radius) | (np.abs(y) > 0.5 * frame.box.ly - radius))
    centre, source = periodic_images(frame.position[near], radius[near], frame.box)
    source = near[source]
    on_line = np.abs(centre[:, 1]) < radius[source]
    centre, source = centre[on_line], source[on_line]
    half_chord = np.sqrt(radius[source] ** 2 - centre[:, 1] ** 2)
    spacing = lx / width
    # Samples strictly inside (x - h, x + h).
    first = np.floor((centre[:, 0] - half_chord + 0.5 * lx) / spacing - 0.5).astype(np.int64) + 1
    last = np.ceil((centre[:, 0] + half_chord + 0.5 * lx) / spacing - 0.5).astype(np.int64) - 1
    first = np.clip(first, 0, None)
    last = np.clip(last, None, width - 1)
    count = np.clip(last - first + 1, 0, None)
    sample = np.repeat(first - np.cumsum(count) + count, count) + np.arange(int(count.sum()))
    winner = np.full(width, -1, np.int64)
    np.maximum.at(winner, sample, np.repeat(source, count))
    delta_z = np.asarray(frame.delta_z, dtype=np.float32)
    line = np.full(width, np.nan, np.float32)
    covered = winner >= 0
    line[covered] = delta_z[winner[covered]]
    return line


def _check_lines(lines, times=None):
    lines = np.asarray(lines, dtype=np.float32)
    if lines.ndim != 2 or lines.shape[0] < 1 or lines.shape[1] < 1:
        raise ValueError(f"kymograph lines must have shape (times, width), got {lines.shape}")
    if times is None:
        return lines, None
    times = np.asarray(times, dtype=float)
    if times.shape != (lines.shape[0],):
        raise ValueError(
            f"times must have one entry per kymograph line: {times.shape} vs {lines.shape[0]} lines"
        )
    if np.any(np.diff(times) <= 0):
        raise ValueError("kymograph times must increase strictly: sort the lines by time")
    return lines, times


def kymograph_colours(
    lines, colormap_name: str = colormap.DEFAULT_COLORMAP, background=colormap.BACKGROUND
) -> np.ndarray:
    """RGB image of stacked lines, one row per time: (T, width, 3) uint8, NaN -> background."""
    lines, _ = _check_lines(lines)
    return colormap.colours(lines, colormap_name, nan_colour=colormap.as_rgb(background, "background"))


class GrowingKymograph:
    """Labelled kymograph figure (axes in d and tau, colour bar), drawn once by matplotlib.

    ``picture(rows)`` shows the first ``rows`` lines (the rest blank), so a video
    of a growing kymograph costs one array copy per frame.  Data pixels are
    nearest samples of :func:`kymograph_colours` (exact LUT colours); a pixel row
    takes the line whose time is nearest, so uneven output times are placed right.
    """

    def __init__(
        self,
        lines,
        times,
        lx: float,
        *,
        colormap_name: str = colormap.DEFAULT_COLORMAP,
        background=colormap.BACKGROUND,
        title: str | None = None,
        figure_size: tuple[float, float] = (8.0, 6.0),
        dpi: int = 120,
    ):
        lines, times = _check_lines(lines, times)
        if not lx > 0:
            raise ValueError(f"cell length lx must be positive, got {lx}")
        self.rows = lines.shape[0]
        self.times = times
        background = colormap.as_rgb(background, "background")
        colours = kymograph_colours(lines, colormap_name, background)
        template, (top, bottom, left, right), (t_top, t_bottom) = _figure_template(
            times, lx, colormap_name, background, title, figure_size, dpi
        )
        # Pixel centres of the data area -> nearest line (time) and sample (x).
        pixel_time = t_top + (np.arange(top, bottom) + 0.5 - top) / (bottom - top) * (t_bottom - t_top)
        self._row_line = np.searchsorted(0.5 * (times[1:] + times[:-1]), pixel_time)
        column = ((np.arange(left, right) + 0.5 - left) / (right - left) * lines.shape[1]).astype(int)
        self._data = colours[self._row_line][:, np.clip(column, 0, lines.shape[1] - 1)]
        self._template = template
        self._area = (top, bottom, left, right)

    @property
    def shape(self) -> tuple[int, int, int]:
        return self._template.shape

    def picture(self, rows: int | None = None) -> np.ndarray:
        """The figure with lines ``[0, rows)`` drawn (all by default): (H, W, 3) uint8."""
        rows = self.rows if rows is None else int(np.clip(rows, 0, self.rows))
        picture = self._template.copy()
        top, _, left, right = self._area
        shown = int(np.searchsorted(self._row_line, rows, side="left"))
        picture[top : top + shown, left:right] = self._data[:shown]
        return picture


def _figure_template(times, lx, colormap_name, background, title, figure_size, dpi):
    """Empty labelled axes as an RGB array, the inner data area (pixels) and its time range."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.cm import ScalarMappable
        from matplotlib.colors import ListedColormap, Normalize
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise RuntimeError("matplotlib is needed for the labelled kymograph: pip install matplotlib") from exc
    if times.size > 1:
        t_top = times[0] - 0.5 * (times[1] - times[0])
        t_bottom = times[-1] + 0.5 * (times[-1] - times[-2])
    else:
        t_top, t_bottom = times[0] - 0.5, times[0] + 0.5
    figure = Figure(figsize=figure_size, dpi=dpi, layout="constrained")
    canvas = FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    axes.set_facecolor(np.asarray(background) / 255.0)
    axes.set_xlim(-0.5 * lx, 0.5 * lx)
    axes.set_ylim(t_bottom, t_top)  # time runs down
    axes.set_xlabel(r"$x\,/\,d$  (line $y = 0$)")
    axes.set_ylabel(r"time $t\,/\,\tau$")
    axes.tick_params(direction="out")
    if title:
        axes.set_title(title)
    vmin, vmax = colormap.DELTA_Z_RANGE
    mappable = ScalarMappable(Normalize(vmin, vmax), ListedColormap(colormap.lut(colormap_name) / 255.0))
    bar = figure.colorbar(mappable, ax=axes, ticks=np.arange(int(vmin), int(vmax) + 1))
    bar.set_label(r"$\delta Z_i$")
    canvas.draw()
    template = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    height = template.shape[0]
    extent = axes.get_window_extent()
    inset = 0.5 * axes.spines["left"].get_linewidth() * dpi / 72.0
    left = int(np.ceil(extent.x0 + inset))
    right = int(np.floor(extent.x1 - inset))
    top = int(np.ceil(height - extent.y1 + inset))
    bottom = int(np.floor(height - extent.y0 - inset))
    if right - left < 2 or bottom - top < 2:
        raise ValueError("kymograph figure too small for its labels: enlarge figure_size or dpi")
    return template, (top, bottom, left, right), (t_top, t_bottom)


def render_kymograph(
    lines,
    times,
    lx: float,
    path=None,
    *,
    colormap_name: str = colormap.DEFAULT_COLORMAP,
    background=colormap.BACKGROUND,
    title: str | None = None,
    figure_size: tuple[float, float] = (8.0, 6.0),
    dpi: int = 120,
) -> np.ndarray:
    """The kymograph of ``lines`` (T, width) taken at ``times`` (T,) [tau] in a cell of ``lx`` [d].

    Returns the raw picture, one row per time: (T, width, 3) uint8.  With
    ``path``, also writes the labelled figure (x / d across, time down, colour
    bar) as PNG there.
    """
    lines, times = _check_lines(lines, times)
    colours = kymograph_colours(lines, colormap_name, background)
    if path is not None:
        from PIL import Image

        figure = GrowingKymograph(
            lines,
            times,
            lx,
            colormap_name=colormap_name,
            background=background,
            title=title,
            figure_size=figure_size,
            dpi=dpi,
        )
        Image.fromarray(figure.picture()).save(Path(path))
    return colours
