"""The Taichi rasteriser of snapshots: one kernel writes the cell panel of a picture.

The method (per pixel over tiles of binned disk copies, "over" compositing in grain
order, coverage anti-aliasing) is described in :mod:`activegran.render.raster`, whose
:class:`~activegran.render.raster.SnapshotRenderer` prepares the kernel's inputs.
Taichi is imported and started (through :func:`activegran.backend.init`) only when the
first core is built, so this module imports without it.
"""

from functools import cache

import numpy as np

from activegran.render import colormap

# Palette slots of the kernel (one small field, filled once).
_BACKGROUND, _NAN, _EDGE, _ARROW, _OUTLINE = range(5)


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
