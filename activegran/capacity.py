"""The neighbour rows' capacity (``engine.neighbour_capacity``), grown as the rows fill.

A Verlet row holds a fixed number of slots (Taichi fields do not resize).  A Simulation moves
its systems to an engine with wider rows (:func:`regrow`: the whole state copied over, the
rows padded) whenever a row has filled past :data:`GROW_AT` of the slots at a check
(:func:`fit`, called after every stretch of steps by ``Simulation.check_health``), so that a
packing that densifies (the preparation's compression, a squeeze to an area fraction, a
dense slab) never overflows its rows.  Where the rows overflow at a refresh (the lists built
at a state that does not move), they grow and the refresh is made again (:func:`refresh`).
Slots past a row's length are never read, so an engine with wider rows takes the same steps
bit for bit.  A row that overflows within one stretch of steps from below :data:`GROW_AT`
(its neighbourhood a third denser within a few hundred steps: a collapse) still fails its
system (:func:`activegran.health.check`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import pool
from .neighbours import FLAG_NEIGHBOUR_OVERFLOW, widened

GROW_AT = 0.75        # rows longer than this share of the slots grow
MOST = 1024           # slots a row (the mirror slots are 16-bit: config's upper bound)


def most(engine) -> int:
    """The widest rows ``engine``'s batch may have: :data:`MOST`, and a row field within
    Taichi's 32-bit indices."""
    return min(MOST, (2**31 - 1) // (engine.B * engine.N))


def wider(capacity: int, longest: int, limit: int = MOST) -> int:
    """The capacity rows of ``longest`` grow to: twice, or more, until they fill at most half
    (at most ``limit``)."""
    c = int(capacity)
    while c < limit and int(longest) > c // 2:
        c *= 2
    return min(c, limit)


def regrow(sim, capacity: int, state: dict | None = None):
    """Move ``sim`` to an engine whose rows have ``capacity`` slots, with its engine's state
    (or the snapshot ``state`` of it) copied over."""
    old = sim.engine
    state = widened(old.snapshot() if state is None else state, capacity)
    params = dataclasses.replace(old.params, neighbour_capacity=int(capacity))
    sim.engine = pool.relend(sim, old, params)
    sim.engine.restore(state)
    sim.invalidate_view()


def fit(sim):
    """Rows filled past :data:`GROW_AT`: the engine moves to one with wider rows."""
    e = sim.engine
    longest = int(e.neighbours.longest().max())
    if longest > GROW_AT * e.neighbours.C and e.neighbours.C < most(e):
        regrow(sim, wider(e.neighbours.C, longest, most(e)))


def refresh(sim):
    """``sim.engine.refresh()``: the lists rebuilt and the forces evaluated at the present
    state; where a row overflowed, the state from before the refresh goes to an engine with
    wider rows, which refreshes again (the histories the overflowed rows dropped come back
    with it: the result is that of wide enough rows from the start)."""
    before = sim.engine.snapshot()
    sim.engine.refresh()
    while _overflowed(sim.engine) and sim.engine.neighbours.C < most(sim.engine):
        e = sim.engine
        regrow(sim, wider(2 * e.neighbours.C, e.neighbours.C, most(e)), before)
        sim.engine.refresh()
    fit(sim)


def _overflowed(engine) -> bool:
    return bool(np.any(engine.flags.to_numpy() & FLAG_NEIGHBOUR_OVERFLOW))
