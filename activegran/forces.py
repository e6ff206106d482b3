"""Phases 5 and 6 of a step, per block of grains: the Verlet rows of the block's grains where
their system rebuilds its lists (phase 5: a grain's own row only), then the forces on each grain
from its listed pairs (each pair from both sides, the law of :mod:`activegran.contact`), the
active force, the second half kick and the per-block partial sums of stress, contacts,
momentum and kinetic stress."""

import taichi as ti

from .contact import arm_share, law_from, pair_force, touching


class ForcePhase:
    """Phase 6 of :class:`activegran.phases.Phases` (a mixin on its fields)."""

    @ti.func
    def _velocities(self, b, i, advance: ti.template()):
        """What the contact law sees of grain i: in a real step the half-step velocity, the
        predicted full-step velocity and the half-step spin; otherwise (forces re-evaluated at
        the present state) the present velocity twice and the present spin."""
        u, p, w = self.uh[b, i], self.up[b, i], self.omegah[b, i]
        if ti.static(not advance):
            u, p, w = self.u[b, i], self.u[b, i], self.omega[b, i]
        return u, p, w

    @ti.func
    def _forces(self, b, blk, advance: ti.template()):
        """Phases 5 and 6 of block blk of system b: the block's Verlet rows where the system
        rebuilds (:meth:`NeighbourList.build`), then forces from both sides of each pair, the
        active force, the second half kick, partial sums.  ``advance``: a real step (history
        grows by v_t dt, velocities are kicked); otherwise forces at the present state only.
        A grain's row is built, and read, by the block that holds the grain only; the force
        loop reads the partners' wrapped positions and velocities (phase 4), no other row."""
        for i in range(blk * self.BS, ti.min((blk + 1) * self.BS, self.N)):
            self.neighbours.build(b, i)
        if self.running[b]:
            nl = self.neighbours
            f64, real = ti.f64, self.real
            dt = ti.cast(self.time_step[None], real)
            rate = self.shear_rate[b]
            image_velocity = ti.cast(rate * self.ly[b], real)
            fa = ti.cast(self.force_now[b], real)
            box = nl.box(b)
            law = law_from(self.law_constants)
            step_dt = 0.0
            if ti.static(advance):
                step_dt = dt
            ovl = ti.cast(0.0, f64)
            acc = ti.Vector.zero(f64, self.nraw)
            for i in range(blk * self.BS, ti.min((blk + 1) * self.BS, self.N)):
                ri = self.x[b, i]
                ui, pi, wi = self._velocities(b, i, advance)
                radius_i = 0.5 * self.diameter[b, i]
                mi = self.mass[b, i]
                f = ti.Vector([0.0, 0.0])
                tq = 0.0
                s = ti.Vector([0.0, 0.0, 0.0, 0.0])
                z = 0
                sl = 0
                for k in range(nl.nb_n[b, i]):
                    j, dr, kimg = nl.pair(b, i, k, ri, box)
                    radius_j = 0.5 * self.diameter[b, j]
                    xi = nl.xi[b, i, k]
                    if touching(dr, radius_i + radius_j):
                        uj, pj, wj = self._velocities(b, j, advance)
                        # tangential increment: half-step velocities (midpoint rule);
                        # normal damping: predicted full-step velocities (VV predictor)
                        du = ui - uj
                        du[0] -= kimg * image_velocity
                        dp = pi - pj
                        dp[0] -= kimg * image_velocity
                        fij, moment, xi, sliding, overlap = pair_force(
                            law, arm_share(self.law_constants), dr, radius_i, radius_j, du, dp,
                            wi, wj, mi, self.mass[b, j], xi, step_dt)
                        f += fij
                        tq -= moment
                        s += ti.Vector([fij[0] * dr[0], fij[0] * dr[1],
                                        fij[1] * dr[0], fij[1] * dr[1]])
                        z += 1
                        sl += sliding
                        ovl = ti.max(ovl, ti.cast(overlap, f64))
                        if ti.static(advance):
                            nl.xi[b, i, k] = xi
                    elif xi != 0.0:  # the contact has ended: its history goes
                        nl.xi[b, i, k] = 0.0
                va = ti.Vector.zero(f64, 8)   # e^a r^b: unwrapped r, r since the start
                if fa != 0.0:
                    e = self.axis[b, i]
                    f += fa * e
                    ed = ti.cast(e, f64)
                    r = self.unwrapped(b, i, ri)
                    q = r - self.x_start[b, i]
                    va = ti.Vector([ed[0] * r[0], ed[0] * r[1], ed[1] * r[0], ed[1] * r[1],
                                    ed[0] * q[0], ed[0] * q[1], ed[1] * q[0], ed[1] * q[1]])
                self.force[b, i] = f
                self.torque[b, i] = tq
                if ti.static(advance):
                    self.u[b, i] = ui + 0.5 * dt * f / mi
                    self.omega[b, i] = wi + 0.5 * dt * tq / self.inertia[b, i]
                self.contacts[b, i] = z
                self.sliding[b, i] = sl
                zeta = 0.0
                if z > 0:
                    zeta = sl / z
                self.delta_z[b, i] = 3.0 + zeta - z
                # non-affine-frame velocity w = u - gamma_dot y x (v_cm removed in phase 7);
                # the sums in f64 whatever the precision
                w = ti.cast(self.u[b, i], f64)
                w[0] -= rate * ri[1]
                m, sd = ti.cast(mi, f64), ti.cast(s, f64)
                acc += ti.Vector([
                    sd[0], sd[1], sd[2], sd[3], ti.cast(z, f64), ti.cast(sl, f64),
                    m * w[0], m * w[1], m * w[0] * w[0], m * w[0] * w[1], m * w[1] * w[1],
                    ti.cast(self.inertia[b, i] * self.omega[b, i] ** 2, f64),
                    va[0], va[1], va[2], va[3], va[4], va[5], va[6], va[7],
                ])
            for q in ti.static(range(self.nraw)):
                self.partial[b, blk, q] = acc[q]
            self.partial_overlap[b, blk] = ovl

