"""A plain-numpy snapshot of one system: what io, render and analysis work on.

No Taichi here: io, render and analysis import without Taichi.
Coordinates: the cell is centred on the origin, ``x in [-Lx/2, Lx/2)``,
``y in [-Ly/2, Ly/2)``; the periodic image above is shifted by ``+offset`` in
``x`` (Lees-Edwards, docs/model.md section 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    """Sheared periodic cell: lengths [d] and the Lees-Edwards offset [d] of the image above."""

    lx: float
    ly: float
    offset: float = 0.0

    @property
    def area(self) -> float:
        return self.lx * self.ly

    def edges(self) -> np.ndarray:
        """H5MD edge vectors as rows: ``[[lx, 0], [offset, ly]]``."""
        return np.array([[self.lx, 0.0], [self.offset, self.ly]])

    @classmethod
    def from_edges(cls, edges) -> Box:
        e = np.asarray(edges, dtype=float)
        return cls(float(e[0, 0]), float(e[1, 1]), float(e[1, 0]))


@dataclass(frozen=True)
class Frame:
    """One system at one time.

    position (N, 2) [d], diameter (N,) [d], theta (N,) body angle [rad],
    delta_z (N,) per-grain distance to isostaticity (docs/model.md section 6),
    velocity (N, 2) lab-frame [d/tau] (optional), time [tau], strain.
    """

    position: np.ndarray
    diameter: np.ndarray
    box: Box
    delta_z: np.ndarray
    theta: np.ndarray | None = None
    velocity: np.ndarray | None = None
    time: float = 0.0
    strain: float = 0.0
    step: int = 0

    @property
    def n(self) -> int:
        return int(self.position.shape[0])
