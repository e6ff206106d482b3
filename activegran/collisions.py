"""Binary collisions through the engine itself: the head-on restitution a time step and a
precision give (the time-step and precision studies, docs/model.md "Time step")."""

from __future__ import annotations

import math

import numpy as np


def restitution(fraction: float, diameter: float, speed: float = 0.5) -> float:
    """Head-on restitution of two grains of ``diameter`` (default config otherwise) at
    dt = fraction * t_c: relative speed out over relative speed in."""
    from activegran import backend, config, pool, units
    from activegran.engine import MODE_SHEAR, EngineParameters, load

    backend.ensure()
    cfg = config.load(overrides={"run.time_step_fraction": fraction})
    d = units.derive(cfg)
    box = (12.0, 12.0)
    e = pool.lend(1, 2, EngineParameters(**units.engine_settings(cfg, d, box)))
    mass, inertia = units.grain_mass_inertia(diameter, cfg.system.density, cfg.system.body)
    gap = 0.02 * diameter
    load(e.x, [[[-0.5 * diameter - gap, 0.0], [0.5 * diameter + gap, 0.0]]])
    load(e.u, [[[speed, 0.0], [-speed, 0.0]]])
    load(e.diameter, np.full((1, 2), diameter))
    load(e.mass, np.full((1, 2), mass))
    load(e.inertia, np.full((1, 2), inertia))
    e.set_box(0, *box)
    e.set_system(0, mode=MODE_SHEAR, running=1, shear_rate=0.0, force_target=0.0,
                 force_now=0.0, baro_coef=0.0, loco_time=0.0, ramp_strain=0.0)
    e.init_system_sums()
    e.refresh()
    # the approach (2 gap at 2 speed) and a contact of about t_c of this pair, twice over
    t_pair = math.pi * math.sqrt(mass / 2 / cfg.contact.stiffness)
    e.advance(int(math.ceil((2 * gap / (2 * speed) + 2 * t_pair) / d.time_step)) + 10)
    u = e.u.to_numpy()[0]
    touching = e.contacts.to_numpy().sum()
    pool.give_back(e)
    if touching:
        raise RuntimeError("the pair is still in contact: advance longer")
    return float((u[1, 0] - u[0, 0]) / (2 * speed))
