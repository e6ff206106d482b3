"""The sheared cell's own moves, done where a system rebuilds its neighbour lists
(docs/model.md 4): the Lees-Edwards offset wrapped back into ``[-L_x/2, L_x/2)`` and each grain
wrapped into the cell, its velocities jumping by the image's velocity and its image counts
keeping its unwrapped position.  ``ti.func``s on an engine, with geometry's pure functions
(:func:`activegran.geometry.taichi_funcs`) doing the arithmetic; the neighbour list only
reads the result.
"""

import taichi as ti

from .geometry import taichi_funcs

_GEO = taichi_funcs()


@ti.func
def wrap_offset(e: ti.template(), b):
    """System b's offset brought back into the cell, the whole turns it lost counted in
    ``offset_wraps`` (so that ``offset + offset_wraps L_x`` stays the unwrapped offset)."""
    wrapped = _GEO.wrap_offset(e.offset[b], e.lx[b])
    turns = ti.cast(ti.round((e.offset[b] - wrapped) / e.lx[b]), ti.i32)
    e.offset_wraps[b] = e.offset_wraps[b] + turns
    e.offset[b] = wrapped


@ti.func
def wrap_grain(e: ti.template(), b, i):
    """Grain i of system b brought into the cell: a crossing of the sheared edge k times
    changes u_x by ``-k gamma_dot L_y`` (its half-step and predicted velocities too), and the
    image counts take what the position lost, so its unwrapped position is unchanged."""
    old = e.x[b, i]
    r, k = _GEO.wrap(old, e.lx[b], e.ly[b], e.offset[b])
    jump = ti.cast(ti.Vector([k * e.shear_rate[b] * e.ly[b], 0.0]), e.real)
    e.x[b, i] = r
    # the same unwrapped position: x lost k a_2 + m a_1 - k n L_x (offset = D - n L_x)
    m = ti.round((old[0] - k * e.offset[b] - r[0]) / e.lx[b])
    n = ti.Vector([ti.cast(m, ti.i32) - ti.cast(k, ti.i32) * e.offset_wraps[b],
                   ti.cast(k, ti.i32)])
    e.image[b, i] = e.image[b, i] + n
    e.u[b, i] = e.u[b, i] - jump
    e.uh[b, i] = e.uh[b, i] - jump
    e.up[b, i] = e.up[b, i] - jump


@ti.func
def decide(e: ti.template(), b, force_rebuild: ti.template()):
    """The decide phase of system b: whether its lists are rebuilt (the neighbour list's skin
    criterion), and where they are the offset wrapped back into the cell."""
    e.neighbours.decide(b, force_rebuild)
    if e.neighbours.need_rebuild[b]:
        wrap_offset(e, b)


@ti.func
def bin_grain(e: ti.template(), b, i):
    """The bin phase of grain i of system b: where its system rebuilds, the grain wrapped into
    the cell, then binned by the neighbour list."""
    if e.neighbours.need_rebuild[b]:
        wrap_grain(e, b, i)
    e.neighbours.bin(b, i)
