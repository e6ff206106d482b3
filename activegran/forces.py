"""Phases 5 and 6 of a step, in two loops over blocks of grains: (a) the block's Verlet rows
where they are rebuilt (phase 5), then each listed pair once, by its lower-numbered grain (the
law of :mod:`activegran.contact`), its force and moments stored in that grain's slot, and the
per-block partial sums of the contact stress; (b) each grain gathers the forces of its pairs
in the fixed order of its row (deterministic for any thread count: no float atomics), adds
the active force, takes the second half kick and the per-block partial sums of contacts,
momentum and kinetic stress."""

import taichi as ti

from .contact import arm_share, law_from, pair_force, touching

# the per-block partial sums (Phases.partial's columns): those of the pair loop (6a), then
# those of the grain loop (6b)
PAIR_SUMS = ("s_xx", "s_xy", "s_yx", "s_yy")
NPAIR = len(PAIR_SUMS)
GRAIN_SUMS = ("contacts", "sliding", "p_x", "p_y", "k_xx", "k_xy", "k_yy", "k_rot")
NGRAIN = len(GRAIN_SUMS)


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
    def _pairs(self, b, blk, advance: ti.template()):
        """Phases 5 and 6a of block blk of system b: the Verlet rows of its grains where the
        system rebuilds its lists (:meth:`NeighbourList.build`: a grain's own row only), then
        the pairs (i, j > i) of its grains, each evaluated once; the pair's force on i and
        moments go to i's slot, the contact stress and the largest overlap to the block's
        partial sums.  ``advance``: a real step (history grows by v_t dt); otherwise forces
        at the present state only."""
        for i in range(blk * self.BS, ti.min((blk + 1) * self.BS, self.N)):
            self.neighbours.build(b, i)
        if self.running[b]:
            nl = self.neighbours
            rate = self.shear_rate[b]
            image_velocity = rate * self.ly[b]
            law = law_from(self.law_constants)
            step_dt = 0.0
            if ti.static(advance):
                step_dt = self.time_step[None]
            ovl = 0.0
            s = ti.Vector([0.0, 0.0, 0.0, 0.0])
            for i in range(blk * self.BS, ti.min((blk + 1) * self.BS, self.N)):
                ri = self.x[b, i]
                ui, pi, wi = self._velocities(b, i, advance)
                radius_i = 0.5 * self.diameter[b, i]
                mi = self.mass[b, i]
                for k in range(nl.nb_n[b, i]):
                    if nl.nb[b, i, k] < i:
                        continue
                    j, dr, kimg = nl.pair(b, i, k, ri)
                    radius_j = 0.5 * self.diameter[b, j]
                    xi = nl.xi[b, i, k]
                    state = 0
                    if touching(dr, radius_i + radius_j):
                        uj, pj, wj = self._velocities(b, j, advance)
                        # tangential increment: half-step velocities (midpoint rule);
                        # normal damping: predicted full-step velocities (VV predictor)
                        du = ui - uj
                        du[0] -= kimg * image_velocity
                        dp = pi - pj
                        dp[0] -= kimg * image_velocity
                        fij, moment_i, moment_j, xi, sliding, overlap = pair_force(
                            law, arm_share(self.law_constants), dr, radius_i, radius_j, du, dp,
                            wi, wj, mi, self.mass[b, j], xi, step_dt)
                        nl.pair_force[b, i, k] = fij
                        nl.pair_moment[b, i, k] = ti.Vector([moment_i, moment_j])
                        state = 1 + sliding
                        s += ti.Vector([fij[0] * dr[0], fij[0] * dr[1],
                                        fij[1] * dr[0], fij[1] * dr[1]])
                        ovl = ti.max(ovl, overlap)
                        if ti.static(advance):
                            nl.xi[b, i, k] = xi
                    elif xi != 0.0:  # the contact has ended: its history goes
                        nl.xi[b, i, k] = 0.0
                    nl.pair_state[b, i, k] = ti.cast(state, ti.i8)
            for q in ti.static(range(NPAIR)):
                self.partial[b, blk, q] = s[q]
            self.partial_overlap[b, blk] = ovl

    @ti.func
    def _forces(self, b, blk, advance: ti.template()):
        """Phase 6b of block blk of system b: each grain's force and torque from its row's
        pairs (its own slot for j > i, the mirror slot of j's row for j < i: ``-f``, the
        torque of the same sign; in a step that rebuilt the lists the mirror slots are looked
        up first), the active force, the second half kick (``advance``), contacts, sliding
        contacts, delta_Z and the partial sums of momentum and kinetic stress."""
        if self.running[b]:
            nl = self.neighbours
            rebuilt = nl.need_rebuild[b]
            dt = self.time_step[None]
            rate = self.shear_rate[b]
            fa = self.force_now[b]
            acc = ti.Vector.zero(ti.f64, NGRAIN)
            for i in range(blk * self.BS, ti.min((blk + 1) * self.BS, self.N)):
                ui, _, wi = self._velocities(b, i, advance)
                mi = self.mass[b, i]
                f = ti.Vector([0.0, 0.0])
                tq = 0.0
                z = 0
                sl = 0
                for k in range(nl.nb_n[b, i]):
                    j = nl.nb[b, i, k]
                    state = 0
                    if j > i:
                        state = ti.cast(nl.pair_state[b, i, k], ti.i32)
                        if state > 0:
                            f += nl.pair_force[b, i, k]
                            tq -= nl.pair_moment[b, i, k][0]
                    else:
                        if rebuilt:
                            nl.mirror[b, i, k] = nl.slot_of(b, j, i)
                        m = nl.mirror[b, i, k]
                        if m >= 0:
                            state = ti.cast(nl.pair_state[b, j, m], ti.i32)
                            if state > 0:
                                f -= nl.pair_force[b, j, m]
                                tq -= nl.pair_moment[b, j, m][1]
                    if state > 0:
                        z += 1
                        sl += state - 1
                if fa != 0.0:
                    th = self.theta[b, i]
                    f += fa * ti.Vector([ti.cos(th), ti.sin(th)])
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
                # non-affine-frame velocity w = u - gamma_dot y x (v_cm removed in phase 7)
                w = self.u[b, i]
                w[0] -= rate * self.x[b, i][1]
                acc += ti.Vector([
                    ti.cast(z, ti.f64), ti.cast(sl, ti.f64),
                    mi * w[0], mi * w[1], mi * w[0] * w[0], mi * w[0] * w[1], mi * w[1] * w[1],
                    self.inertia[b, i] * self.omega[b, i] ** 2,
                ])
            for q in ti.static(range(NGRAIN)):
                self.partial[b, blk, NPAIR + q] = acc[q]
