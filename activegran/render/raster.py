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
"""

import math
from dataclasses import dataclass
from functools import cache, lru_cache
from pathlib import Path

import numpy as np

from activegran import geometry
from activegran.frame import Box, Frame
from activegran.render import colormap

EDGE_COLOUR = (60, 60, 60)
ARROW_COLOUR = (15, 15, 15)
OUTLINE_COLOUR = (40, 40, 40)
TEXT_COLOUR = (20, 20, 20)

# Palette slots of the kernel (one small field, filled once).
_BACKGROUND, _NAN, _EDGE, _ARROW, _OUTLINE = range(5)


def font(size: int):
    """A TrueType font of ``size`` px: matplotlib's DejaVu Sans (has "δ"), else Pillow's."""
    try:
        from PIL import ImageFont
    except ImportError as exc:
        raise RuntimeError("Pillow is needed to draw text: pip install pillow") from exc
    return _font_cached(int(size), ImageFont)


@lru_cache(maxsize=32)
def _font_cached(size, image_font):
    try:
        import matplotlib

        return image_font.truetype(
            str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"), size
        )
    except (ImportError, OSError):
        return image_font.load_default(size=size)


def check_frame(frame: Frame, need_theta: bool = False) -> None:
    """One-line ValueError if the frame's arrays do not fit together."""
    n = frame.position.shape[0]
    if frame.position.ndim != 2 or frame.position.shape[1] != 2:
        raise ValueError(f"frame.position must have shape (N, 2), got {frame.position.shape}")
    for name in ("diameter", "delta_z") + (("theta",) if need_theta else ()):
        values = getattr(frame, name)
        if values is None:
            need = "orientation arrows need the body angle" if name == "theta" else "it is required"
            raise ValueError(f"frame.{name} is None: {need}")
        if np.shape(values) != (n,):
            raise ValueError(f"frame.{name} must have shape ({n},), got {np.shape(values)}")
    if not (frame.box.lx > 0 and frame.box.ly > 0):
        raise ValueError(f"box lengths must be positive, got lx={frame.box.lx}, ly={frame.box.ly}")


def periodic_images(position, reach, box: Box):
    """Copies of each disk that reach into the cell (docs/model.md section 4, Lees-Edwards).

    position (N, 2) [d]; reach (N,) [d]: how far from its centre a disk matters.
    A disk near the bottom has a copy in the row above at ``(x + offset, y + Ly)``,
    one near the top a copy below at ``(x - offset, y - Ly)``; every copy is wrapped
    into ``[-Lx/2, Lx/2)`` in x, and one near the left/right edge gets a copy at
    ``x +- Lx``.  A copy is kept when its square of half-side ``reach`` meets the cell.
    Returns (centre (M, 2), source (M,) int64), ordered by source grain index.
    """
    lx, ly, offset = box.lx, box.ly, box.offset
    wrapped, _ = geometry.wrap(np.asarray(position, dtype=float), None, lx, ly, offset, 0.0)
    reach = np.broadcast_to(np.asarray(reach, dtype=float), wrapped.shape[:1])
    index = np.arange(wrapped.shape[0])
    below = np.flatnonzero(wrapped[:, 1] < -0.5 * ly + reach)  # copy in the row above
    above = np.flatnonzero(wrapped[:, 1] >= 0.5 * ly - reach)  # copy in the row below
    source = np.concatenate([index, below, above])
    row = np.concatenate([np.zeros(index.size), np.ones(below.size), -np.ones(above.size)])
    x = wrapped[source, 0] + row * offset
    x -= lx * np.floor((x + 0.5 * lx) / lx)
    y = wrapped[source, 1] + row * ly
    keep = np.abs(y) < 0.5 * ly + reach[source]
    source, x, y = source[keep], x[keep], y[keep]
    left = np.flatnonzero(x < -0.5 * lx + reach[source])  # copy at x + Lx
    right = np.flatnonzero(x >= 0.5 * lx - reach[source])  # copy at x - Lx
    centre = np.empty((source.size + left.size + right.size, 2))
    centre[:, 0] = np.concatenate([x, x[left] + lx, x[right] - lx])
    centre[:, 1] = np.concatenate([y, y[left], y[right]])
    source = np.concatenate([source, source[left], source[right]])
    order = np.argsort(source, kind="stable")
    return centre[order], source[order]


@dataclass(frozen=True)
class CellLayout:
    """Where the cell lies in the picture.

    Pixel coordinates ``(col, row) = (left, top) + scale * (x + Lx/2, Ly/2 - y)``;
    pixel ``(row, col)`` covers ``[col, col+1) x [row, row+1)``.
    """

    left: float
    top: float
    scale: float
    lx: float
    ly: float

    @property
    def right(self) -> float:
        return self.left + self.lx * self.scale

    @property
    def bottom(self) -> float:
        return self.top + self.ly * self.scale

    def to_pixel(self, points) -> np.ndarray:
        """Continuous pixel coordinates (col, row) of world points (..., 2) [d]."""
        points = np.asarray(points, dtype=float)
        col = self.left + (points[..., 0] + 0.5 * self.lx) * self.scale
        row = self.top + (0.5 * self.ly - points[..., 1]) * self.scale
        return np.stack([col, row], axis=-1)

    def pixel_index(self, point) -> tuple[int, int]:
        """(row, col) of the pixel containing the world point (x, y) [d]."""
        col, row = self.to_pixel(point)
        return int(math.floor(row)), int(math.floor(col))


@cache
def _raster_core_class():
    """Build the Taichi class once per process (after :func:`backend.init`)."""
    from activegran import backend

    ti = backend.init(backend.current_arch() or "cpu")

    vec2 = ti.types.vector(2, ti.f64)

    @ti.func
    def segment_distance(p, a, b):
        ab = b - a
        t = ti.math.clamp((p - a).dot(ab) / ti.max(ab.dot(ab), 1e-12), 0.0, 1.0)
        return (p - a - t * ab).norm()

    @ti.func
    def arrow_distance(p, c, u, r):
        # Shaft from the centre c along e_i (unit u, in pixels), then a two-stroke head.
        tip = c + 0.75 * r * u
        back = 0.264 * r * u
        side = 0.144 * r * vec2(-u.y, u.x)
        shaft = segment_distance(p, c, tip)
        left = segment_distance(p, tip, tip - back + side)
        right = segment_distance(p, tip, tip - back - side)
        return ti.min(shaft, left, right)

    @ti.data_oriented
    class RasterCore:
        """The LUT and palette fields; one kernel writes the cell panel of a picture."""

        def __init__(self, lut: np.ndarray, palette: np.ndarray):
            self.lut = ti.Vector.field(3, dtype=ti.f64, shape=lut.shape[0])
            self.palette = ti.Vector.field(3, dtype=ti.f64, shape=palette.shape[0])
            self.lut.from_numpy(lut.astype(np.float64))
            self.palette.from_numpy(palette.astype(np.float64))

        @ti.kernel
        def rasterise(
            self,
            picture: ti.types.ndarray(dtype=ti.u8, ndim=3),
            centre: ti.types.ndarray(dtype=ti.f32, ndim=2),
            radius: ti.types.ndarray(dtype=ti.f32, ndim=1),
            colour_index: ti.types.ndarray(dtype=ti.i32, ndim=1),
            direction: ti.types.ndarray(dtype=ti.f32, ndim=2),
            tile_start: ti.types.ndarray(dtype=ti.i32, ndim=1),
            tile_entry: ti.types.ndarray(dtype=ti.i32, ndim=1),
            panel_width: ti.i32,
            tile_size: ti.i32,
            tiles_x: ti.i32,
            cell_left: ti.f32,
            cell_top: ti.f32,
            cell_right: ti.f32,
            cell_bottom: ti.f32,
            outline_width: ti.f32,
            edge_width: ti.f32,
            arrows: ti.i32,
        ):
            # Rows in parallel, columns in order: cheaper than a flat pixel loop on CPUs.
            for row in range(picture.shape[0]):
                for col in range(panel_width):
                    p = vec2(col + 0.5, row + 0.5)
                    colour = self.palette[_BACKGROUND]
                    if cell_left <= p.x < cell_right and cell_top <= p.y < cell_bottom:
                        tile = (row // tile_size) * tiles_x + col // tile_size
                        for k in range(tile_start[tile], tile_start[tile + 1]):
                            e = tile_entry[k]
                            c = vec2(centre[e, 0], centre[e, 1])
                            r = radius[e]
                            offset = p - c
                            squared = offset.dot(offset)
                            if squared < (r + 0.5) * (r + 0.5):
                                distance = ti.sqrt(squared)
                                coverage = ti.math.clamp(r + 0.5 - distance, 0.0, 1.0)
                                fill = self.palette[_NAN]
                                if colour_index[e] >= 0:
                                    fill = self.lut[colour_index[e]]
                                if edge_width > 0.0:
                                    inner = r - ti.min(edge_width, 0.2 * r)
                                    ring = ti.math.clamp(distance - inner + 0.5, 0.0, 1.0)
                                    fill = fill * (1.0 - ring) + self.palette[_EDGE] * ring
                                if arrows != 0:
                                    u = vec2(direction[e, 0], direction[e, 1])
                                    a = ti.math.clamp(
                                        ti.max(0.5, 0.06 * r) + 0.5 - arrow_distance(p, c, u, r),
                                        0.0,
                                        1.0,
                                    )
                                    fill = fill * (1.0 - a) + self.palette[_ARROW] * a
                                colour = colour * (1.0 - coverage) + fill * coverage
                    elif (
                        cell_left - outline_width <= p.x < cell_right + outline_width
                        and cell_top - outline_width <= p.y < cell_bottom + outline_width
                    ):
                        colour = self.palette[_OUTLINE]
                    colour = ti.math.clamp(ti.round(colour), 0.0, 255.0)
                    for channel in ti.static(range(3)):
                        picture[row, col, channel] = ti.cast(colour[channel], ti.u8)

    return RasterCore


@cache
def _raster_core(colormap_name: str, palette: tuple):
    """One core (LUT field sampled once, compiled kernel) per colour map and palette.

    Renderers that differ only in size, scale or arrows share it, so they compile once.
    """
    return _raster_core_class()(colormap.lut(colormap_name), np.asarray(palette, dtype=float))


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
