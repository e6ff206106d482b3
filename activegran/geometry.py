"""Box geometry: minimum-image displacement and wrapping under Lees-Edwards (docs/model.md section 4).

One small module that everything asks for "displacement between two points"
and "move a point" (after jax-md's ``space.py``).  The box is passed in as
``(lx, ly, offset)`` plus, for velocities, the image velocity ``shear_rate*ly``;
the periodic image above is displaced by ``(offset, ly)`` and moves at
``(shear_rate*ly, 0)``.

Each function exists twice: a numpy twin (used by io, render, analysis and the
tests) and a ``ti.func`` used inside kernels (``taichi_funcs()``), written to
give bit-identical answers from both sides of a pair.
"""

from __future__ import annotations

import numpy as np


def nearest(t):
    """The nearest integer as the kernels take it: ``floor(t + 1/2)`` (``np.round`` rounds
    half-integers to even; the two agree elsewhere, and a pair half a box apart is never a
    neighbour)."""
    return np.floor(np.asarray(t) + 0.5)


def image_index(dy, ly):
    """Which periodic row the partner's nearest image lies in."""
    return nearest(np.asarray(dy) / ly)


def displacement(ri, rj, lx, ly, offset):
    """Minimum-image ``r_i - r_j`` in the sheared cell; returns (dr, k) with k the row index."""
    ri = np.asarray(ri, dtype=float)
    rj = np.asarray(rj, dtype=float)
    dx = ri[..., 0] - rj[..., 0]
    dy = ri[..., 1] - rj[..., 1]
    k = image_index(dy, ly)
    dy = dy - k * ly
    dx = dx - k * offset
    dx = dx - lx * nearest(dx / lx)
    return np.stack([dx, dy], axis=-1), k


def image_displacement(ri, rj, k, m, lx, ly, offset):
    """``r_i - r_j`` through the given image of j: ``- k (offset, L_y) - m (L_x, 0)`` (the
    image a neighbour-list slot stores)."""
    ri = np.asarray(ri, dtype=float)
    rj = np.asarray(rj, dtype=float)
    dx = ((ri[..., 0] - rj[..., 0]) - k * offset) - m * lx
    dy = (ri[..., 1] - rj[..., 1]) - k * ly
    return np.stack([dx, dy], axis=-1)


def wrap_offset(offset, lx):
    """The Lees-Edwards offset brought into ``[-L_x/2, L_x/2)``."""
    return offset - lx * np.floor(offset / lx + 0.5)


def periodic(x, length):
    """``x`` brought into ``[-length/2, length/2)`` (one periodic direction, as :func:`wrap`)."""
    x = np.asarray(x, dtype=float)
    return x - length * np.floor((x + 0.5 * length) / length)


def wrap(r, u, lx, ly, offset, image_velocity):
    """Move points back into the cell; crossing the top/bottom shifts x and jumps u_x.

    Returns new (r, u) arrays.  ``u`` may be None.
    """
    r = np.array(r, dtype=float, copy=True)
    k = np.floor((r[..., 1] + 0.5 * ly) / ly)
    r[..., 1] -= k * ly
    r[..., 0] -= k * offset
    r[..., 0] = periodic(r[..., 0], lx)
    if u is not None:
        u = np.array(u, dtype=float, copy=True)
        u[..., 0] -= k * image_velocity
    return r, u


_TI_FUNCS: dict = {}


def taichi_funcs():
    """The kernel-side twins, built on first use (so this module imports without Taichi).

    Returns a namespace with ``displacement(ri, rj, lx, ly, offset) -> (dr, k)``,
    ``image_displacement(ri, rj, k, m, lx, ly, offset) -> dr``, ``wrap(r, lx, ly, offset) ->
    (r, k)`` and ``wrap_offset(offset, lx)`` as ``ti.func``.
    """
    if not _TI_FUNCS:
        import types

        import taichi as ti

        @ti.func
        def ti_displacement(ri, rj, lx, ly, offset):
            # floor(t + 1/2) rather than round(t): the same away from half-integers (pairs at
            # half a box apart are never neighbours) and one instruction instead of a call
            dx = ri[0] - rj[0]
            dy = ri[1] - rj[1]
            k = ti.floor(dy / ly + 0.5)
            dy -= k * ly
            dx -= k * offset
            dx -= lx * ti.floor(dx / lx + 0.5)
            return ti.Vector([dx, dy]), k

        @ti.func
        def ti_image_displacement(ri, rj, k, m, lx, ly, offset):
            dx = ((ri[0] - rj[0]) - k * offset) - m * lx
            dy = (ri[1] - rj[1]) - k * ly
            return ti.Vector([dx, dy])

        @ti.func
        def ti_wrap_offset(offset, lx):
            return offset - lx * ti.floor(offset / lx + 0.5)

        @ti.func
        def ti_wrap(r, lx, ly, offset):
            k = ti.floor((r[1] + 0.5 * ly) / ly)
            y = r[1] - k * ly
            x = r[0] - k * offset
            x -= lx * ti.floor((x + 0.5 * lx) / lx)
            return ti.Vector([x, y]), k

        _TI_FUNCS["ns"] = types.SimpleNamespace(
            displacement=ti_displacement, image_displacement=ti_image_displacement,
            wrap=ti_wrap, wrap_offset=ti_wrap_offset)
    return _TI_FUNCS["ns"]
