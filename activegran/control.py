"""Barostat, locostat and the active force's onset (docs/model.md sections 4, 4b).

Each rule is a ``ti.func`` that the controls phase of a step (:class:`Controls`) calls once
per system and step, with a numpy twin of the same arithmetic (``*_np``) for tests and for
reading a run by hand.
"""

import math

import taichi as ti

from .state import MODE_SHEAR, Q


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


@ti.data_oriented
class Controls:
    """The controls phase of a step (:mod:`activegran.step`) on a
    :class:`~activegran.state.State`: it writes the per-system locostat correction, box
    lengths and rescale, Lees-Edwards offset, clocks and active-force amplitude, from the last
    step's observables; ``pressure``: the imposed P the barostat holds."""

    def __init__(self, state, pressure: float):
        self.s = state
        self.pressure = float(pressure)

    @ti.func
    def controls(self, b):
        """System b's locostat, barostat, box, clocks and active-force amplitude."""
        s = self.s
        if s.running[b]:
            dt = s.time_step[None]
            rate = s.shear_rate[b]
            # locostat: v_cm and the centre-of-mass excursion each shrink by exp(-dt/T) a
            # step; the excursion grows by the drift of this step, made at the corrected
            # velocity (docs/model.md 4)
            vcm = ti.Vector([s.inst[b, Q.velocity_cm_x], s.inst[b, Q.velocity_cm_y]])
            s.loco_v[b] = ti.Vector([0.0, 0.0])
            s.loco_x[b] = ti.Vector([0.0, 0.0])
            if s.loco_time[b] > 0.0:
                c = relaxed_share(dt, s.loco_time[b])
                s.loco_v[b] = c * vcm
                s.drift[b] = s.drift[b] + dt * (vcm - s.loco_v[b])
                s.loco_x[b] = c * s.drift[b]
                s.drift[b] = s.drift[b] - s.loco_x[b]
            else:
                s.drift[b] = s.drift[b] + dt * vcm
            # barostat: d ln L/dt = (s - P)/(K T_b), integrated exactly over dt
            sx, sy = ti.cast(1.0, ti.f64), ti.cast(1.0, ti.f64)
            if s.baro_coef[b] > 0.0:
                if s.mode[b] == MODE_SHEAR:
                    held = s.inst[b, Q.sigma_yy]
                    if s.baro_total[b]:
                        held += s.inst[b, Q.kinetic_yy]
                    sy = box_scale(s.baro_coef[b], held, self.pressure, dt)
                else:
                    held = 0.5 * (s.inst[b, Q.sigma_xx] + s.inst[b, Q.sigma_yy])
                    if s.baro_total[b]:
                        held += 0.5 * (s.inst[b, Q.kinetic_xx] + s.inst[b, Q.kinetic_yy])
                    sx = box_scale(s.baro_coef[b], held, self.pressure, dt)
                    sy = sx
            s.scale[b] = ti.Vector([sx, sy])
            s.lx[b] = s.lx[b] * sx
            s.ly[b] = s.ly[b] * sy
            s.offset[b] = s.offset[b] * sx
            if s.mode[b] == MODE_SHEAR:
                # not wrapped here: the stored pair images (the list build) assume the offset
                # moves continuously between two builds; it is wrapped at the build
                s.offset[b] = s.offset[b] + rate * s.ly[b] * dt
                s.strain[b] = s.strain[b] + rate * dt
                s.force_now[b] = active_amplitude(s.force_target[b], s.strain[b],
                                                  s.ramp_strain[b])
            else:
                s.force_now[b] = 0.0
            s.time[b] = s.time[b] + dt
            s.steps[b] = s.steps[b] + 1
