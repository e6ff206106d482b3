"""Offscreen snapshot of the sheared cell, rasterised in one Taichi kernel (docs/model.md section 8).

Every disk is drawn to scale, coloured by its ``delta_Z_i`` (docs/model.md section 6) through
the lookup table of :mod:`activegran.render.colormap`, together with its periodic
copies: ``x +- Lx`` near the left/right edges and ``(x -+ offset, y -+ Ly)`` near the
sheared top/bottom edges (docs/model.md section 4).  The picture shows the axis-aligned cell
``[-Lx/2, Lx/2) x [-Ly/2, Ly/2)`` with its outline, a legend bar on the right, and
optional orientation arrows along ``e_i = (cos theta_i, sin theta_i)``.

Method: per pixel, over tiles.  In numpy, the disk copies are binned into square
tiles of pixels (compressed lists, ordered by grain index); the kernel runs one
thread per pixel, which composites the disks of its tile in that order ("over"
operator, higher grain index on top), so the result is deterministic.  Edges are
anti-aliased by coverage: ``alpha = clamp(radius + 1/2 - distance, 0, 1)`` in pixels
(the signed distance to the disk edge, one pixel wide ramp).  A pixel whose disk
coverage is 1 (a disk centre, arrows off) has exactly the LUT colour; a pixel
that no disk reaches has exactly the background colour.

Taichi is imported and started (through :func:`activegran.backend.init`) only
when a :class:`SnapshotRenderer` is created, so this module imports without it.

The pieces live beside this module (their names are importable from here too):
:mod:`~activegran.render.raster_kernel` (the Taichi kernel and its palette slots),
:mod:`~activegran.render.layout` (frame checks, periodic copies, :class:`CellLayout`),
:mod:`~activegran.render.style` (line colours, :func:`font`).
"""

import math
from pathlib import Path

import numpy as np

from activegran.frame import Box, Frame
from activegran.render import colormap
from activegran.render.layout import CellLayout, check_frame, periodic_images
from activegran.render.raster_kernel import _ARROW, _BACKGROUND, _EDGE, _NAN, _OUTLINE, _raster_core
from activegran.render.style import ARROW_COLOUR, EDGE_COLOUR, OUTLINE_COLOUR, TEXT_COLOUR, font

__all__ = [
    "ARROW_COLOUR",
    "EDGE_COLOUR",
    "OUTLINE_COLOUR",
    "TEXT_COLOUR",
    "CellLayout",
    "SnapshotRenderer",
    "check_frame",
    "font",
    "periodic_images",
    "render_snapshot",
]


class SnapshotRenderer:
    """Offscreen RGB pictures of frames (docs/model.md section 8), a fixed canvas per renderer.

    width, height: the whole picture [px], legend panel included (``height``
    defaults to a square cell panel).  The cell is fitted into the panel for each
    frame (its height changes under the barostat), unless ``pixels_per_diameter``
    fixes the scale (then a cell too large for the panel is cut off).
    arrows: draw orientation arrows by default (``render(..., arrows=...)``
    overrides per call).  edge_width [px]: a dark rim on each disk (0: none;
    at most a fifth of the radius).  tile_size [px]: binning tile side.

    Usage: ``renderer = SnapshotRenderer(1024); rgb = renderer.render(frame)``.
    """

    def __init__(
        self,
        width: int = 1024,
        height: int | None = None,
        *,
        legend: bool = True,
        arrows: bool = False,
        pixels_per_diameter: float | None = None,
        colormap_name: str = colormap.DEFAULT_COLORMAP,
        background=colormap.BACKGROUND,
        edge_width: float = 1.0,
        tile_size: int = 16,
    ):
        width = int(width)
        if width < 64:
            raise ValueError(f"picture width must be at least 64 px, got {width}")
        if height is not None and int(height) < 32:
            raise ValueError(f"picture height must be at least 32 px, got {height}")
        if pixels_per_diameter is not None and not pixels_per_diameter > 0:
            raise ValueError(f"pixels_per_diameter must be positive, got {pixels_per_diameter}")
        if edge_width < 0:
            raise ValueError(f"edge_width must be >= 0 px, got {edge_width}")
        if int(tile_size) < 1:
            raise ValueError(f"tile_size must be a positive number of pixels, got {tile_size}")
        self.legend_width = max(56, round(0.12 * width)) if legend else 0
        self.panel_width = width - self.legend_width
        self.width = width
        self.height = int(height) if height is not None else self.panel_width
        self.arrows = bool(arrows)
        self.pixels_per_diameter = pixels_per_diameter
        self.colormap_name = colormap_name
        self.background = colormap.as_rgb(background, "background")
        self.edge_width = float(edge_width)
        self.tile_size = int(tile_size)
        self.tiles_x = -(-self.panel_width // self.tile_size)
        self.tiles_y = -(-self.height // self.tile_size)
        self.margin = max(3, round(0.02 * min(self.panel_width, self.height)))
        self.outline_width = max(1, round(min(self.panel_width, self.height) / 600))
        self.lut = colormap.lut(colormap_name)
        palette = [None] * 5
        palette[_BACKGROUND] = self.background
        palette[_NAN] = colormap.NAN_COLOUR
        palette[_EDGE] = EDGE_COLOUR
        palette[_ARROW] = ARROW_COLOUR
        palette[_OUTLINE] = OUTLINE_COLOUR
        self._core = _raster_core(colormap_name, tuple(palette))
        # The picture buffer: the kernel writes the cell panel into it in place
        # (an ndarray argument; cheaper than a field plus to_numpy on CPUs).
        self._picture = np.empty((self.height, self.width, 3), np.uint8)
        self._picture[:] = self.background
        if legend:
            self._picture[:, self.panel_width :] = self._legend_panel()

    @property
    def shape(self) -> tuple[int, int, int]:
        """(height, width, 3) of every picture."""
        return (self.height, self.width, 3)

    def layout(self, box: Box) -> CellLayout:
        """Pixel placement of the cell of ``box`` (centred in the panel, integer corner)."""
        scale = self.pixels_per_diameter
        if scale is None:
            free = 2 * (self.margin + self.outline_width)
            scale = min((self.panel_width - free) / box.lx, (self.height - free) / box.ly)
            if scale <= 0:
                raise ValueError("picture too small for the cell: choose a larger width")
        left = round(0.5 * (self.panel_width - box.lx * scale))
        top = round(0.5 * (self.height - box.ly * scale))
        return CellLayout(float(left), float(top), float(scale), box.lx, box.ly)

    def render(self, frame: Frame, arrows: bool | None = None) -> np.ndarray:
        """The picture of ``frame``: a new (height, width, 3) uint8 array."""
        arrows = self.arrows if arrows is None else bool(arrows)
        check_frame(frame, need_theta=arrows)
        layout = self.layout(frame.box)
        centre, radius, colour_index, direction, tile_start, tile_entry = self._bin(frame, layout, arrows)
        self._core.rasterise(
            self._picture,
            centre,
            radius,
            colour_index,
            direction,
            tile_start,
            tile_entry,
            self.panel_width,
            self.tile_size,
            self.tiles_x,
            layout.left,
            layout.top,
            layout.right,
            layout.bottom,
            float(self.outline_width),
            self.edge_width,
            int(arrows),
        )
        return self._picture.copy()

    def save(self, frame: Frame, path, arrows: bool | None = None) -> Path:
        """Render ``frame`` and write it as PNG to ``path``; returns the path."""
        from PIL import Image

        path = Path(path)
        Image.fromarray(self.render(frame, arrows)).save(path)
        return path

    def _bin(self, frame: Frame, layout: CellLayout, arrows: bool):
        """Disk copies in pixel units and their tile lists (compressed, by grain index)."""
        scale = layout.scale
        radius_world = 0.5 * np.asarray(frame.diameter, dtype=float)
        reach = radius_world + 2.0 / scale
        world, source = periodic_images(frame.position, reach, frame.box)
        pixel = layout.to_pixel(world)
        radius = radius_world[source] * scale
        colour_index = colormap.lut_index(np.asarray(frame.delta_z)[source])
        if arrows:
            theta = np.asarray(frame.theta, dtype=float)[source]
            direction = np.stack([np.cos(theta), -np.sin(theta)], axis=-1)  # rows grow downwards
        else:
            direction = np.zeros((source.size, 2))

        tile = self.tile_size
        col_first = max(0, math.floor(layout.left))
        col_last = min(self.panel_width - 1, math.floor(layout.right))
        row_first = max(0, math.floor(layout.top))
        row_last = min(self.height - 1, math.floor(layout.bottom))
        reach_px = radius + 1.0
        col_lo = np.clip(np.floor(pixel[:, 0] - reach_px), col_first, None).astype(np.int64)
        col_hi = np.clip(np.floor(pixel[:, 0] + reach_px), None, col_last).astype(np.int64)
        row_lo = np.clip(np.floor(pixel[:, 1] - reach_px), row_first, None).astype(np.int64)
        row_hi = np.clip(np.floor(pixel[:, 1] + reach_px), None, row_last).astype(np.int64)
        tx_lo, tx_hi = col_lo // tile, col_hi // tile
        ty_lo, ty_hi = row_lo // tile, row_hi // tile
        nx = tx_hi - tx_lo + 1
        ny = ty_hi - ty_lo + 1
        count = np.where((col_lo <= col_hi) & (row_lo <= row_hi), nx * ny, 0)
        total = int(count.sum())
        image_of_entry = np.repeat(np.arange(source.size), count)
        local = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
        per_row = nx[image_of_entry]
        tile_of_entry = (ty_lo[image_of_entry] + local // per_row) * self.tiles_x + (
            tx_lo[image_of_entry] + local % per_row
        )
        order = np.argsort(tile_of_entry, kind="stable")
        n_tiles = self.tiles_x * self.tiles_y
        tile_start = np.zeros(n_tiles + 1, np.int32)
        np.cumsum(np.bincount(tile_of_entry, minlength=n_tiles), out=tile_start[1:])
        tile_entry = image_of_entry[order].astype(np.int32)

        def padded(array, dtype, shape):
            # Taichi ndarray arguments must not be empty.
            array = np.ascontiguousarray(array, dtype=dtype)
            return array if array.size else np.zeros(shape, dtype)

        return (
            padded(pixel, np.float32, (1, 2)),
            padded(radius, np.float32, (1,)),
            padded(colour_index, np.int32, (1,)),
            padded(direction, np.float32, (1, 2)),
            tile_start,
            padded(tile_entry, np.int32, (1,)),
        )

    def _legend_panel(self) -> np.ndarray:
        """The constant legend: colour bar -3..3 with ticks, labels and the title δZ_i."""
        from PIL import Image, ImageDraw

        width, height = self.legend_width, self.height
        vmin, vmax = colormap.DELTA_Z_RANGE
        size = max(9, round(min(0.2 * width, 0.032 * height)))
        text_font, small_font = font(size), font(max(7, round(0.7 * size)))
        bar_top = max(round(0.2 * height), 3 * size)
        bar_bottom = height - max(round(0.2 * height), 2 * size)
        if bar_bottom - bar_top < 16:
            bar_top, bar_bottom = round(0.1 * height), round(0.9 * height)
        bar_left = round(0.16 * width)
        bar_right = bar_left + max(8, round(0.22 * width))
        panel = np.empty((height, width, 3), np.uint8)
        panel[:] = self.background
        rows = np.arange(bar_top, bar_bottom)
        values = vmax - (rows - bar_top + 0.5) / (bar_bottom - bar_top) * (vmax - vmin)
        panel[bar_top:bar_bottom, bar_left:bar_right] = colormap.colours(values, self.colormap_name)[
            :, None, :
        ]
        image = Image.fromarray(panel)
        draw = ImageDraw.Draw(image)
        draw.rectangle([bar_left - 1, bar_top - 1, bar_right, bar_bottom], outline=OUTLINE_COLOUR, width=1)
        tick = max(3, round(0.05 * width))
        for value in range(int(vmin), int(vmax) + 1):
            y = bar_top + (vmax - value) / (vmax - vmin) * (bar_bottom - bar_top)
            draw.line([bar_right, y, bar_right + tick, y], fill=OUTLINE_COLOUR, width=1)
            label = f"{value:d}".replace("-", "\u2212")
            draw.text((bar_right + tick + 2, y), label, fill=TEXT_COLOUR, font=text_font, anchor="lm")
        # Title "δZ" with a subscript "i".
        title_x = bar_left
        title_y = bar_top - round(0.9 * size)
        draw.text((title_x, title_y), "\u03b4Z", fill=TEXT_COLOUR, font=text_font, anchor="ls")
        title_right = draw.textbbox((title_x, title_y), "\u03b4Z", font=text_font, anchor="ls")[2]
        draw.text(
            (title_right + 1, title_y + round(0.25 * size)),
            "i",
            fill=TEXT_COLOUR,
            font=small_font,
            anchor="ls",
        )
        return np.asarray(image)


_RENDERERS: dict = {}


def render_snapshot(frame: Frame, path=None, width: int = 1024, **options) -> np.ndarray:
    """One picture of ``frame`` (optionally written as PNG to ``path``).

    Keeps one :class:`SnapshotRenderer` per (width, options), so repeated calls
    compile once; ``options`` are those of :class:`SnapshotRenderer`.
    """
    key = (int(width), tuple(sorted((k, repr(v)) for k, v in options.items())))
    if key not in _RENDERERS:
        _RENDERERS[key] = SnapshotRenderer(width, **options)
    picture = _RENDERERS[key].render(frame)
    if path is not None:
        from PIL import Image

        Image.fromarray(picture).save(Path(path))
    return picture
