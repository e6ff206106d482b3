"""The grains' motion in a velocity-Verlet step: the kicks, the drift and the body axis.

:class:`Integrator` runs the ``kick_drift`` phase of a step (:mod:`activegran.step`) and the
second half kick that the force phase gives each grain once its force is known.  It writes
the grains' positions, velocities, spins, angles and axes of a
:class:`~activegran.state.State`, and tells the neighbour list how far each grain has moved
(:meth:`activegran.neighbours.NeighbourList.moved`).
"""

import taichi as ti

# below this angle [rad] a turn of the axis uses the Taylor series of cos and sin (to a^6, a^7:
# the next terms are under 1e-20); a larger one calls them
SMALL_TURN = 0.01


@ti.func
def turned(e, a):
    """The unit vector e turned by the angle a, renormalised (one Newton step for 1/|e|, so
    rounding cannot make |e| drift over a run)."""
    c, s = 0.0, 0.0
    if ti.abs(a) < SMALL_TURN:
        a2 = a * a
        c = 1.0 - 0.5 * a2 * (1.0 - a2 / 12.0 * (1.0 - a2 / 30.0))
        s = a * (1.0 - a2 / 6.0 * (1.0 - a2 / 20.0 * (1.0 - a2 / 42.0)))
    else:
        c, s = ti.cos(a), ti.sin(a)
    r = ti.Vector([c * e[0] - s * e[1], s * e[0] + c * e[1]])
    return r * (1.5 - 0.5 * r.norm_sqr())


@ti.data_oriented
class Integrator:
    """Velocity Verlet on ``state``'s grains; ``neighbours``: the list told of their moves."""

    def __init__(self, state, neighbours):
        self.s = state
        self.neighbours = neighbours

    @ti.func
    def kick_drift(self, b, i):
        """Grain i of system b: half kick, drift, affine rescale with the box (the controls
        phase's ``scale``), the angle and axis turned; its non-affine displacement since the
        last list build to the neighbour list.

        Positions are not wrapped here: between two list builds a grain may leave the cell,
        and each listed pair keeps the image it had at the build.  The wrap, with its
        Lees-Edwards velocity jump, happens at the next build (:func:`activegran.cell.bin_grain`).
        """
        s = self.s
        if s.running[b]:
            real = s.real
            dt = ti.cast(s.time_step[None], real)
            sc = s.scale[b]
            inv_m = 1.0 / s.mass[b, i]
            u = (s.u[b, i] - ti.cast(s.loco_v[b], real)
                 + 0.5 * dt * s.force[b, i] * inv_m)
            w = s.omega[b, i] + 0.5 * dt * s.torque[b, i] / s.inertia[b, i]
            p = s.x[b, i] + dt * u - s.loco_x[b]
            # non-affine displacement since the last build (affine part: the rebuild decision)
            na = u
            na[0] -= ti.cast(s.shear_rate[b] * s.x[b, i][1], real)
            self.neighbours.moved(b, i, self.neighbours.disp[b, i] + dt * na)
            s.x[b, i] = ti.Vector([p[0] * sc[0], p[1] * sc[1]])
            s.uh[b, i] = u
            s.up[b, i] = u + 0.5 * dt * s.force[b, i] * inv_m
            s.omegah[b, i] = w
            s.theta[b, i] = s.theta[b, i] + dt * w
            if s.force_target[b] != 0.0:   # only an active system reads its axes
                s.axis[b, i] = turned(s.axis[b, i], dt * w)

    @ti.func
    def kick(self, b, i, u, w, f, tq):
        """The second half kick of grain i: from its half-step velocity ``u`` and spin ``w``
        by the force ``f`` and torque ``tq`` of this step."""
        s = self.s
        dt = ti.cast(s.time_step[None], s.real)
        s.u[b, i] = u + 0.5 * dt * f / s.mass[b, i]
        s.omega[b, i] = w + 0.5 * dt * tq / s.inertia[b, i]

    @ti.func
    def velocities(self, b, i, advance: ti.template()):
        """What the contact law sees of grain i: in a real step the half-step velocity, the
        predicted full-step velocity and the half-step spin; otherwise (forces re-evaluated at
        the present state) the present velocity twice and the present spin."""
        s = self.s
        u, p, w = s.uh[b, i], s.up[b, i], s.omegah[b, i]
        if ti.static(not advance):
            u, p, w = s.u[b, i], s.u[b, i], s.omega[b, i]
        return u, p, w
