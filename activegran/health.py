"""Per-system health checks of a running engine (docs/model.md section 11).

:func:`check` looks at every system of an :class:`~activegran.engine.Engine` and returns,
for each one in trouble, a one-line reason naming the likely cause and the parameter to
change: a neighbour list or cell overflow, a non-finite state, an overlap above
:data:`MAX_OVERLAP`, an area fraction outside :data:`RUNAWAY_PHI` (a barostat runaway).
The Simulation stops such a system and marks its run file; the live demo stops.
"""

from __future__ import annotations

import numpy as np

from . import capacity, geometry

MAX_OVERLAP = 0.05                      # [d]: far from the rigid limit (k_n = 1e4 P: ~1e-4)
RUNAWAY_PHI = (0.01, 0.95)              # area fractions outside: the box exploded or collapsed


def check(engine, skip=()) -> dict[int, str]:
    """{system: why} for every system of ``engine`` not in ``skip`` that is in trouble."""
    from .engine import FLAG_CELL_OVERFLOW, FLAG_NEIGHBOUR_OVERFLOW, Q

    e = engine
    flags = e.flags.to_numpy()
    inst = e.instant()
    overlap = e.largest_overlap()
    found = {}
    for b in range(e.B):
        if b in skip:
            continue
        if flags[b] & FLAG_NEIGHBOUR_OVERFLOW:
            grain, _ = e.neighbours.most_listed(b)
            found[b] = (f"grain {grain} has more than {e.neighbours.C} listed neighbours "
                        f"(rows grow past {capacity.GROW_AT:.0%} full: this one overflowed "
                        f"between two checks, or could grow no wider): the packing collapsed "
                        f"(time step too large?)")
        elif flags[b] & FLAG_CELL_OVERFLOW:
            found[b] = ("a neighbour cell overflowed: the packing collapsed "
                        "(barostat runaway or time step too large?)")
        elif not np.all(np.isfinite(inst[b])):
            x, u = e.x.to_numpy()[b], e.u.to_numpy()[b]
            bad = np.flatnonzero(~(np.isfinite(x).all(axis=1) & np.isfinite(u).all(axis=1)))
            who = f"grain {bad[0]} has a non-finite position or velocity" if len(bad) else \
                "the stress or box became non-finite"
            found[b] = (f"{who}: time step too large (run.time_step_fraction) "
                        f"or unstable barostat (barostat.relaxation_time)")
        elif overlap[b] > MAX_OVERLAP:
            i, j, ov = worst_pair(e, b)
            found[b] = (f"grains {i} and {j} overlap by {ov:.3g} d (largest so far "
                        f"{overlap[b]:.3g} d > {MAX_OVERLAP} d): the grains are too soft or "
                        f"the time step too large (contact.stiffness, run.time_step_fraction)")
        elif not RUNAWAY_PHI[0] < inst[b, Q.area_fraction] < RUNAWAY_PHI[1]:
            phi = inst[b, Q.area_fraction]
            how = "exploded" if phi <= RUNAWAY_PHI[0] else "collapsed"
            found[b] = (f"barostat runaway: the box {how} (area fraction {phi:.3g}, "
                        f"L_x = {inst[b, Q.box_lx]:.4g}, L_y = {inst[b, Q.box_ly]:.4g}): "
                        f"barostat.relaxation_time too short or the time step too large")
    return found


def worst_pair(engine, b: int) -> tuple[int, int, float]:
    """The listed pair of system b that overlaps most now: (i, j, overlap [d])."""
    e = engine
    x, d = e.x.to_numpy()[b], e.diameter.to_numpy()[b]
    i, j, kk, mm = e.neighbours.listed_pairs(b)
    if len(i) == 0:
        return -1, -1, 0.0
    dr = geometry.image_displacement(x[i], x[j], kk, mm, float(e.lx[b]), float(e.ly[b]),
                                     float(e.offset[b]))
    ov = 0.5 * (d[i] + d[j]) - np.hypot(dr[:, 0], dr[:, 1])
    k = int(np.nanargmax(ov)) if np.any(np.isfinite(ov)) else 0
    return int(i[k]), int(j[k]), float(ov[k])
