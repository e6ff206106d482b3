"""Is a sheared packing homogeneous?  Profiles along y, the local area fraction on a grid, gas
voids and the grains' polarisation (docs/model.md 6, "Steady and homogeneous").

:func:`measure` reads one system at one time (positions wrapped into the cell, lab-frame
velocities, body angles, per-grain delta_Z) and returns

* three profiles along y, in ``bins`` layers of height ``L_y / bins`` (the count is fixed at
  the first sample, :func:`profile_bins`, so the layers stretch with the box): the area
  fraction ``phi(y)``, the mean non-affine velocity ``u_x(y) - gamma_dot y - v_cm`` and the
  mean per-grain ``delta_Z(y)``;
* scalars: the spread of the local area fraction over a grid of cells of about
  ``GRID_CELL`` diameters (Lees-Edwards aware), the share of the cell that is gas (cells whose
  local area fraction is below ``GAS_THRESHOLD``), the area share of the largest connected
  gas void and the share of the cell's width that the most extended void spans, the banding
  flag (a void spans the whole width), the velocity profile's deviation from the affine one,
  and the polarisation ``|<e_i>|`` of all grains and of those in dense cells.

Areas are deposited by quadrature: each disk puts ``1/QUADRATURE`` of its area at each of
``QUADRATURE`` equal-area points inside it (a Vogel spiral), wrapped through the periodic and
Lees-Edwards images like grain centres.  Plain numpy (and scipy.ndimage): no Taichi here.
"""

from __future__ import annotations

import math

import numpy as np

from . import geometry
from .frame import Box

PROFILE_BIN = 2.0      # [d] height of a profile layer at the first sample
GRID_CELL = 3.0        # [d] side of a local-area-fraction cell (the grid follows the box)
GAS_THRESHOLD = 0.4    # a cell whose local area fraction is below this is gas
BAND_SPAN = 1.0        # a sample is banded when one gas void spans this share of the width
QUADRATURE = 16        # area quadrature points per disk

PROFILES = ("phi_profile", "velocity_profile", "delta_z_profile")
SCALARS = ("phi_local_spread", "gas_fraction", "void_area", "void_span", "banded",
           "velocity_deviation", "polarisation", "polarisation_dense")


def _spiral(n: int) -> np.ndarray:
    """``n`` equal-area points in the unit disk (Vogel's sunflower spiral)."""
    k = np.arange(n) + 0.5
    r = np.sqrt(k / n)
    a = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


_POINTS = _spiral(QUADRATURE)


def profile_bins(box: Box, height: float = PROFILE_BIN) -> int:
    """Number of profile layers of about ``height`` in a cell of ``box`` (1 for a box that is
    not finite: a system in trouble, which its health check stops)."""
    return max(1, int(round(box.ly / height))) if math.isfinite(box.ly) else 1


def grid_shape(box: Box, cell: float = GRID_CELL) -> tuple[int, int]:
    """(rows along y, columns along x) of the local-area-fraction grid of ``box``."""
    return max(1, int(round(box.ly / cell))), max(1, int(round(box.lx / cell)))


def area_points(position, diameter, box: Box):
    """Quadrature points of every disk wrapped into the cell, and the area each carries:
    ((N * QUADRATURE, 2), (N * QUADRATURE,))."""
    r = 0.5 * np.asarray(diameter, dtype=float)
    pts = np.asarray(position, dtype=float)[:, None, :] + r[:, None, None] * _POINTS[None]
    pts, _ = geometry.wrap(pts.reshape(-1, 2), None, box.lx, box.ly, box.offset, 0.0)
    weight = np.repeat(math.pi * r * r / QUADRATURE, QUADRATURE)
    return pts, weight


def _index(coord, length, n):
    """Bin index in ``[0, n)`` of coordinates in ``[-length/2, length/2)``."""
    return np.clip(np.floor((np.asarray(coord) / length + 0.5) * n).astype(np.int64), 0, n - 1)


def _cell_of(pos, box: Box, shape) -> np.ndarray:
    """Flat grid cell (row * columns + column) of points in the cell."""
    ny, nx = shape
    return _index(pos[:, 1], box.ly, ny) * nx + _index(pos[:, 0], box.lx, nx)


def local_area_fraction(points, weight, box: Box, shape: tuple[int, int]) -> np.ndarray:
    """Area fraction of each cell of a (rows, columns) grid over the cell, from the quadrature
    points of :func:`area_points`; row 0 at the bottom (y = -L_y/2), column 0 at x = -L_x/2."""
    ny, nx = shape
    area = np.bincount(_cell_of(points, box, shape), weights=weight, minlength=ny * nx)
    return (area / (box.area / (ny * nx))).reshape(ny, nx)


def voids(gas: np.ndarray, offset: float, lx: float) -> tuple[np.ndarray, int]:
    """Connected gas regions of a (rows, columns) mask, periodic in x and joined across the
    top and bottom rows through the Lees-Edwards shift ``offset`` (the image above the cell is
    displaced by ``+offset``).  Returns (label per cell, 0 where not gas; number of regions)."""
    from scipy import ndimage

    ny, nx = gas.shape
    labels, count = ndimage.label(gas)
    if count == 0:
        return labels, 0
    parent = np.arange(count + 1)

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    def union(a, b):
        if a and b:
            ra, rb = find(a), find(b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)

    for row in range(ny):   # periodic in x
        union(labels[row, 0], labels[row, nx - 1])
    width = lx / nx
    shift = geometry.wrap_offset(offset, lx) / width   # in columns
    for col in range(nx):   # the top row touches the bottom row of the image above
        if not labels[ny - 1, col]:
            continue
        s = col - shift     # the bottom-row columns under [col, col + 1) of the top row
        j0 = math.floor(s)
        for j, overlap in ((j0, j0 + 1 - s), (j0 + 1, s - j0)):
            if overlap > 1e-9:
                union(labels[ny - 1, col], labels[0, j % nx])
    roots = np.array([find(a) for a in range(count + 1)])
    kept = np.unique(roots[1:])                # the roots of the voids, 1 ... count
    number = np.zeros(count + 1, dtype=int)    # label 0 (not gas) stays 0, even where no
    number[kept] = np.arange(1, len(kept) + 1)  # cell is dense (one void fills the grid)
    return number[roots[labels]], len(kept)


def void_sizes(labels: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Per void (1..count): its share of the cells and the share of the columns it covers."""
    ny, nx = labels.shape
    if count == 0:
        return np.zeros(0), np.zeros(0)
    area = np.bincount(labels.ravel(), minlength=count + 1)[1:] / labels.size
    cols = np.unique(labels * nx + np.arange(nx)[None, :])   # distinct (void, column) pairs
    cols = cols[cols >= nx]                                   # drop label 0
    span = np.bincount(cols // nx, minlength=count + 1)[1:] / nx
    return area, span


def _undefined(bins: int) -> dict:
    """What :func:`measure` returns for a state it cannot read (a box or positions not
    finite): NaN profiles and scalars."""
    nan = float("nan")
    return {**{k: np.full(bins, nan) for k in PROFILES}, **{k: nan for k in SCALARS}}


def measure(position, diameter, box: Box, velocity, theta, delta_z, shear_rate: float,
            bins: int, gas_threshold: float = GAS_THRESHOLD, band_span: float = BAND_SPAN,
            mass=None) -> dict:
    """The homogeneity observables of one system at one time (see the module docstring).

    position (N, 2) wrapped into the cell, velocity (N, 2) lab frame (with the Lees-Edwards
    jump of the wrap), theta (N,) body angles, delta_z (N,) per-grain delta_Z, mass (N,) the
    grains' masses, which weight the velocities (default: disks of one density, ~ d^2; pass
    :func:`activegran.units.grain_mass_inertia`'s for spheres, ~ d^3).
    """
    pos = np.asarray(position, dtype=float)
    d = np.asarray(diameter, dtype=float)
    if not (math.isfinite(box.lx * box.ly) and box.lx > 0 and box.ly > 0
            and np.isfinite(pos).all() and np.isfinite(velocity).all()):
        return _undefined(bins)     # a system in trouble: its health check stops it
    mass = d * d if mass is None else np.asarray(mass, dtype=float)
    layer = _index(pos[:, 1], box.ly, bins)
    pts, w = area_points(pos, d, box)
    phi_profile = np.bincount(_index(pts[:, 1], box.ly, bins), weights=w, minlength=bins)
    phi_profile = phi_profile / (box.area / bins)
    grains = np.bincount(layer, minlength=bins)
    weight = np.bincount(layer, weights=mass, minlength=bins)

    def layer_mean(values, weights=None):
        s = np.bincount(layer, weights=values * (1.0 if weights is None else weights),
                        minlength=bins)
        n = grains if weights is None else weight
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, s / np.maximum(n, 1e-300), np.nan)

    nonaffine = np.asarray(velocity, dtype=float)[:, 0] - shear_rate * pos[:, 1]
    nonaffine = nonaffine - np.sum(mass * nonaffine) / np.sum(mass)
    velocity_profile = layer_mean(nonaffine, mass)
    filled = grains > 0
    scale = abs(shear_rate) * box.ly
    deviation = (math.sqrt(np.average(velocity_profile[filled] ** 2, weights=weight[filled]))
                 / scale if scale > 0 and filled.any() else float("nan"))

    shape = grid_shape(box)
    local = local_area_fraction(pts, w, box, shape)
    gas = local < gas_threshold
    labels, count = voids(gas, box.offset, box.lx)
    area, span = void_sizes(labels, count)
    e = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    dense = ~gas.ravel()[_cell_of(pos, box, shape)]
    widest = float(span.max()) if count else 0.0
    return dict(
        phi_profile=phi_profile, velocity_profile=velocity_profile,
        delta_z_profile=layer_mean(np.asarray(delta_z, dtype=float)),
        phi_local_spread=float(local.std()), gas_fraction=float(gas.mean()),
        void_area=float(area.max()) if count else 0.0, void_span=widest,
        banded=float(widest >= band_span - 1e-9), velocity_deviation=float(deviation),
        polarisation=float(np.linalg.norm(e.mean(axis=0))),
        polarisation_dense=float(np.linalg.norm(e[dense].mean(axis=0))) if dense.any()
        else float("nan"),
    )
