"""Initial state: polydisperse disks placed at random without overlap (docs/model.md 2, 4b).

Plain numpy.  Placement is random sequential addition in a periodic cell of sides
``L_x / L_y = system.aspect`` (square by default) at ``preparation.area_fraction``;
above ``RSA_LIMIT`` grains (where a Python loop gets slow) the disks sit on a
randomly jittered lattice with randomly
assigned diameters instead, which the isotropic compression then disorders.

Grains are then numbered in space order: in horizontal bands of height
``BAND`` (in units of the largest diameter), left to right within a band.  The
physics does not care how grains are numbered, but the force loop reads each
grain's neighbours, and neighbours that sit near each other in memory keep it
in the cache (measured: 3x faster contact forces at N = 1e5 than a random
numbering).  Simple shear moves grains along x, so the bands hold for long runs:
a grain leaves its band only by the slow diffusion across the flow.
"""

from __future__ import annotations

import math

import numpy as np

from . import capacity
from .units import grain_mass_inertia

RSA_LIMIT = 20_000
BAND = 1.5   # height of the numbering bands [largest diameter]


def draw_diameters(rng, n, d_min, d_max):
    """Diameters uniform in [d_min, d_max] (docs/model.md 2)."""
    return rng.uniform(d_min, d_max, size=n)


def _rsa(rng, diam, lx, ly, max_tries=2000):
    n = len(diam)
    cell = float(diam.max())
    ncx, ncy = max(1, int(lx / cell)), max(1, int(ly / cell))
    grid: dict = {}
    pos = np.empty((n, 2))
    order = np.argsort(-diam)  # large disks first: fewer rejections
    for idx in order:
        for _ in range(max_tries):
            p = rng.uniform([-lx / 2, -ly / 2], [lx / 2, ly / 2])
            cx = int((p[0] / lx + 0.5) * ncx) % ncx
            cy = int((p[1] / ly + 0.5) * ncy) % ncy
            ok = True
            for gx in (cx - 1, cx, cx + 1):
                for gy in (cy - 1, cy, cy + 1):
                    for j in grid.get((gx % ncx, gy % ncy), ()):
                        d = p - pos[j]
                        d[0] -= lx * round(d[0] / lx)
                        d[1] -= ly * round(d[1] / ly)
                        if d @ d < (0.5 * (diam[idx] + diam[j])) ** 2:
                            ok = False
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if ok:
                pos[idx] = p
                grid.setdefault((cx, cy), []).append(idx)
                break
        else:
            raise RuntimeError(
                f"could not place grain {idx} without overlap: lower preparation.area_fraction"
            )
    return pos


def _lattice(rng, diam, lx, ly):
    n = len(diam)
    nx = math.ceil(math.sqrt(n * lx / ly))
    ny = math.ceil(n / nx)
    ax, ay = lx / nx, ly / ny
    sites = np.array([((i + 0.5) * ax - lx / 2, (j + 0.5) * ay - ly / 2)
                      for j in range(ny) for i in range(nx)])[:n]
    sites = sites[rng.permutation(len(sites))]
    room = 0.5 * (min(ax, ay) - diam.max())
    if room < 0:
        raise RuntimeError("lattice too dense for these diameters: lower preparation.area_fraction")
    return sites + rng.uniform(-room, room, size=(n, 2))


def space_order(pos, ly, band):
    """Indices that number grains band by band in y (height ``band`` in a cell of height
    ``ly``), by x within a band."""
    rows = np.floor((pos[:, 1] / ly + 0.5) * max(1, int(ly / band))).astype(np.int64)
    return np.lexsort((pos[:, 0], rows))


def initial_state(cfg, seed: int | None = None) -> dict:
    """Arrays of one system at rest: x, u, theta, omega, diameter, mass, inertia, box."""
    s = cfg.system
    rng = np.random.default_rng(s.seed if seed is None else seed)
    diam = draw_diameters(rng, s.particles, s.diameter_min, s.diameter_max)
    area = float(np.sum(np.pi * diam**2 / 4))
    side = math.sqrt(area / cfg.preparation.area_fraction)
    stretch = math.sqrt(s.aspect)   # L_x / L_y = aspect at the same area (1: square)
    lx, ly = side * stretch, side / stretch
    if s.particles <= RSA_LIMIT:
        pos = _rsa(rng, diam, lx, ly)
    else:
        pos = _lattice(rng, diam, lx, ly)
    order = space_order(pos, ly, BAND * s.diameter_max)
    pos, diam = pos[order], diam[order]
    theta = rng.uniform(0.0, 2 * np.pi, size=s.particles)  # docs/model.md 2: uniform orientations
    mass, inertia = grain_mass_inertia(diam, s.density, s.body)   # docs/model.md 2
    return dict(
        x=pos,
        u=np.zeros((s.particles, 2)),
        theta=theta,
        omega=np.zeros(s.particles),
        diameter=diam,
        mass=mass,
        inertia=inertia,
        box=(lx, ly),
    )


SQUEEZE_STEP = 0.01    # the largest affine step in length towards barostat.area_fraction
SQUEEZE_RELAX = 10.0   # collision times at a fixed box after each step


def to_area_fractions(sim):
    """Constant-volume systems (``barostat.area_fraction`` > 0, docs/model.md 4): from the
    prepared packing to that area fraction in affine steps of at most :data:`SQUEEZE_STEP` in
    length, each followed by :data:`SQUEEZE_RELAX` collision times at a fixed box (the
    isotropic mode with its barostat off), so that the overlaps a squeeze makes relax before
    the next; the Simulation's health check after each (its engine may then be another, with
    wider rows: :mod:`activegran.capacity`)."""
    e, configs = sim.engine, sim.configs
    phi = e.area_grains.to_numpy() / (e.lx.to_numpy() * e.ly.to_numpy())
    factors = [math.sqrt(float(p) / c.barostat.area_fraction)
               if c.barostat.area_fraction > 0 else 1.0 for p, c in zip(phi, configs)]
    if all(f == 1.0 for f in factors):
        return
    parts = max(math.ceil(abs(math.log(f)) / -math.log1p(-SQUEEZE_STEP)) for f in factors)
    relax = math.ceil(SQUEEZE_RELAX / configs[0].run.time_step_fraction)
    for b, f in enumerate(factors):
        if f != 1.0:
            e.set_system(b, baro_coef=0.0)
    for _ in range(parts):
        for b, f in enumerate(factors):
            if f != 1.0:
                sim.engine.rescale_cell(b, f ** (1.0 / parts))
        capacity.refresh(sim)     # the lists of the rescaled cells
        sim.engine.advance(relax)
        sim.check_health(stage="preparation")
