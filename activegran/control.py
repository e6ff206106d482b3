"""Barostat, locostat and the active force's onset (docs/model.md sections 4, 4b).

Each rule is a ``ti.func`` that the engine's box phase calls once per system and step, with a
numpy twin of the same arithmetic (``*_np``) for tests and for reading a run by hand.
"""

import math

import taichi as ti


@ti.func
def box_scale(coefficient, stress, pressure, dt):
    """Barostat: the factor a box length takes in one step, ``exp(c (s - P) dt)``, the exact
    integral of ``d ln L/dt = c (s - P)`` with ``c = 1/(K P T_b)`` and the held stress s."""
    return ti.exp(coefficient * (stress - pressure) * dt)


def box_scale_np(coefficient, stress, pressure, dt):
    return math.exp(coefficient * (stress - pressure) * dt)


@ti.func
def relaxed_share(dt, relaxation_time):
    """Locostat: the share ``c = 1 - exp(-dt/T)`` of the centre-of-mass velocity and of its
    excursion removed in one step."""
    return 1.0 - ti.exp(-dt / relaxation_time)


def relaxed_share_np(dt, relaxation_time):
    return 1.0 - math.exp(-dt / relaxation_time)


@ti.func
def active_amplitude(target, strain, ramp_strain):
    """The active force's amplitude at this strain: ``F`` (abrupt onset, ramp_strain 0) or
    ``F min(1, strain / ramp_strain)`` (linear ramp)."""
    f = target
    if ramp_strain > 0.0:
        f *= ti.min(1.0, strain / ramp_strain)
    return f


def active_amplitude_np(target, strain, ramp_strain):
    return target * min(1.0, strain / ramp_strain) if ramp_strain > 0.0 else target
