"""The sheared cell's own moves, done where a system rebuilds its neighbour lists
(docs/model.md 4): the Lees-Edwards offset wrapped back into ``[-L_x/2, L_x/2)`` and each grain
wrapped into the cell, its velocities jumping by the image's velocity and its image counts
keeping its unwrapped position.  ``ti.func``s on a :class:`~activegran.state.State`, with
geometry's pure functions (:func:`activegran.geometry.taichi_funcs`) doing the arithmetic;
the neighbour list only reads the result.
"""

import taichi as ti

from .geometry import taichi_funcs

_GEO = taichi_funcs()


@ti.func
def wrap_offset(s: ti.template(), b):
    """System b's offset brought back into the cell, the whole turns it lost counted in
    ``offset_wraps`` (so that ``offset + offset_wraps L_x`` stays the unwrapped offset)."""
    wrapped = _GEO.wrap_offset(s.offset[b], s.lx[b])
    turns = ti.cast(ti.round((s.offset[b] - wrapped) / s.lx[b]), ti.i32)
    s.offset_wraps[b] = s.offset_wraps[b] + turns
    s.offset[b] = wrapped


@ti.func
def wrap_grain(s: ti.template(), b, i):
    """Grain i of system b brought into the cell: a crossing of the sheared edge k times
    changes u_x by ``-k gamma_dot L_y`` (its half-step and predicted velocities too), and the
    image counts take what the position lost, so its unwrapped position is unchanged."""
    old = s.x[b, i]
    r, k = _GEO.wrap(old, s.lx[b], s.ly[b], s.offset[b])
    jump = ti.cast(ti.Vector([k * s.shear_rate[b] * s.ly[b], 0.0]), s.real)
    s.x[b, i] = r
    # the same unwrapped position: x lost k a_2 + m a_1 - k n L_x (offset = D - n L_x)
    m = ti.round((old[0] - k * s.offset[b] - r[0]) / s.lx[b])
    n = ti.Vector([ti.cast(m, ti.i32) - ti.cast(k, ti.i32) * s.offset_wraps[b],
                   ti.cast(k, ti.i32)])
    s.image[b, i] = s.image[b, i] + n
    s.u[b, i] = s.u[b, i] - jump
    s.uh[b, i] = s.uh[b, i] - jump
    s.up[b, i] = s.up[b, i] - jump


@ti.func
def decide(s: ti.template(), neighbours: ti.template(), b, force_rebuild: ti.template()):
    """The rebuild_decision phase of system b: whether its lists are rebuilt (the neighbour
    list's skin criterion), and where they are the offset wrapped back into the cell."""
    neighbours.decide(b, force_rebuild)
    if neighbours.need_rebuild[b]:
        wrap_offset(s, b)


@ti.func
def bin_grain(s: ti.template(), neighbours: ti.template(), b, i):
    """The wrap_and_bin phase of grain i of system b: where its system rebuilds, the grain
    wrapped into the cell, then binned by the neighbour list."""
    if neighbours.need_rebuild[b]:
        wrap_grain(s, b, i)
    neighbours.bin(b, i)
