"""Host-side geometry of a snapshot: frame checks, the periodic copies of the disks that
reach into the cell (docs/model.md section 4, Lees-Edwards), and where the cell lies in
the picture (:class:`CellLayout`). Plain numpy: no Taichi here.
"""

import math
from dataclasses import dataclass

import numpy as np

from activegran import geometry
from activegran.frame import Box, Frame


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
    x = geometry.periodic(x, lx)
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
