"""Offscreen pictures (docs/model.md section 8): snapshots, kymographs, videos.

Works on plain-numpy :class:`activegran.frame.Frame` objects.  Importing this
package needs neither Taichi nor matplotlib: Taichi is started (through
:func:`activegran.backend.init`) when a :class:`SnapshotRenderer` is made, and
matplotlib is imported when a colour map is first sampled.
"""

from activegran.render.colormap import (
    BACKGROUND,
    DEFAULT_COLORMAP,
    DELTA_Z_RANGE,
    colours,
    lut,
    lut_index,
)
from activegran.render.kymograph import (
    GrowingKymograph,
    kymograph_colours,
    kymograph_line,
    render_kymograph,
    sample_positions,
)
from activegran.render.raster import CellLayout, SnapshotRenderer, periodic_images, render_snapshot
from activegran.render.video import (
    draw_overlay,
    frame_caption,
    write_kymograph_video,
    write_snapshot_video,
    write_video,
)

__all__ = [
    "BACKGROUND",
    "DEFAULT_COLORMAP",
    "DELTA_Z_RANGE",
    "CellLayout",
    "GrowingKymograph",
    "SnapshotRenderer",
    "colours",
    "draw_overlay",
    "frame_caption",
    "kymograph_colours",
    "kymograph_line",
    "lut",
    "lut_index",
    "periodic_images",
    "render_kymograph",
    "render_snapshot",
    "sample_positions",
    "write_kymograph_video",
    "write_snapshot_video",
    "write_video",
]
