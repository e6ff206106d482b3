"""The list-build and force phases of a step: the Verlet rows of the grains whose system
rebuilds its lists, then the forces on each grain from its listed pairs (the law of
:mod:`activegran.contact`), the active force, the second half kick and the per-block partial
sums of stress, contacts, momentum and kinetic stress.

Two forms of the pair loop, the same numbers bit for bit:

* :meth:`ForcePhase._forces` (per block of grains; the ``grains`` mode and the forces at the
  present state): each pair from both sides, each grain writing only its own force, torque
  and history, so the threads need no atomics;
* :meth:`ForcePhase._forces_once` (a whole system, one thread: the ``systems`` mode): each
  pair once, by its lower-numbered grain, which adds ``-f_ij`` and the partner's moment to
  the partner's sums and writes the history in both rows.

Both evaluate a pair as its lower grain sees it (:meth:`ForcePhase._pair`: the same
expressions on the same numbers, and kernels compiled without fast math), and rows are
sorted by partner, so each grain's sums take the same terms in the same order, starting from
zero, in both forms.
"""

import taichi as ti

from .contact import arm_share, law_from, pair_force, touching


class ForcePhase:
    """The list-build and force phases of :class:`activegran.phases.Phases` (a mixin on its
    fields)."""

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
    def _pair(self, b, lo, hi, dr, kimg, xi, c, advance: ti.template()):
        """The law for the touching pair of grains lo < hi of system b, as lo sees it (``dr``
        = r_lo - r_hi through the image ``kimg`` of hi), whichever grain asks: ``(f_lo_hi,
        a_lo f_t, a_hi f_t, xi_new, sliding, overlap)``
        (:func:`~activegran.contact.pair_force`); ``c``: :meth:`_constants`.  Both forms of
        the pair loop evaluate a pair from the same numbers, in the same expressions."""
        ul, pl, wl = self._velocities(b, lo, advance)
        uh, ph, wh = self._velocities(b, hi, advance)
        # tangential increment: half-step velocities (midpoint rule);
        # normal damping: predicted full-step velocities (VV predictor)
        du = ul - uh
        du[0] -= kimg * c.image_velocity
        dp = pl - ph
        dp[0] -= kimg * c.image_velocity
        return pair_force(c.law, c.share, dr, 0.5 * self.diameter[b, lo],
                          0.5 * self.diameter[b, hi], du, dp, wl, wh, self.mass[b, lo],
                          self.mass[b, hi], xi, c.step_dt)

    @ti.func
    def _constants(self, b, advance: ti.template()):
        """What every pair of system b shares, read once for many pairs: the law, the lever
        arms' overlap share, the velocity of the image above and the history's time step."""
        step_dt = ti.cast(0.0, self.real)
        if ti.static(advance):
            step_dt = ti.cast(self.time_step[None], self.real)
        return ti.Struct(law=law_from(self.law_constants), share=arm_share(self.law_constants),
                         image_velocity=ti.cast(self.shear_rate[b] * self.ly[b], self.real),
                         step_dt=step_dt)

    @ti.func
    def _stress_term(self, f, dr):
        """A pair's term f^a r^b of the contact stress, from its lower grain's f and r (the
        same from the other side)."""
        return ti.Vector([f[0] * dr[0], f[0] * dr[1], f[1] * dr[0], f[1] * dr[1]])

    @ti.func
    def _store_partials(self, b, blk, acc, ovl):
        """Block blk's partial sums and its largest overlap (totalled by the totals phase)."""
        for q in ti.static(range(self.nraw)):
            self.partial[b, blk, q] = acc[q]
        self.partial_overlap[b, blk] = ovl

    @ti.func
    def _forces(self, b, blk, advance: ti.template()):
        """The list build and forces of block blk of system b: the block's Verlet rows where the system
        rebuilds (:meth:`NeighbourList.build`), then forces from both sides of each pair and
        :meth:`_finish`.  ``advance``: a real step (history grows by v_t dt, velocities are
        kicked); otherwise forces at the present state only.  A grain's row is built, and
        read, by the block that holds the grain only; the force loop reads the partners'
        wrapped positions and velocities (the bin phase), no other row."""
        for i in range(blk * self.BS, ti.min((blk + 1) * self.BS, self.N)):
            self.neighbours.build(b, i)
        if self.running[b]:
            nl = self.neighbours
            box = nl.box(b)
            c = self._constants(b, advance)
            ovl = ti.cast(0.0, ti.f64)
            acc = ti.Vector.zero(ti.f64, self.nraw)
            for i in range(blk * self.BS, ti.min((blk + 1) * self.BS, self.N)):
                ri = self.x[b, i]
                radius_i = 0.5 * self.diameter[b, i]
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
                        lo, hi, dr_lo, kimg_lo = i, j, dr, kimg
                        if j < i:   # the pair as j sees it
                            lo, hi = j, i
                            dr_lo = nl.seen_from(b, i, k, box)
                            kimg_lo = -kimg
                        flo, moment_lo, moment_hi, xi, sliding, overlap = self._pair(
                            b, lo, hi, dr_lo, kimg_lo, xi, c, advance)
                        if j > i:
                            f += flo
                            tq -= moment_lo
                        else:
                            f -= flo
                            tq -= moment_hi
                        s += self._stress_term(flo, dr_lo)
                        z += 1
                        sl += sliding
                        ovl = ti.max(ovl, ti.cast(overlap, ti.f64))
                        if ti.static(advance):
                            nl.xi[b, i, k] = xi
                    elif xi != 0.0:  # the contact has ended: its history goes
                        nl.xi[b, i, k] = 0.0
                acc += self._finish(b, i, f, tq, s, z, sl, advance)
            self._store_partials(b, blk, acc, ovl)

    @ti.func
    def _forces_once(self, b):
        """The list build and forces of a real step of system b on one thread: every row where the system
        rebuilds, the rows' mirror slots where they are not known
        (:meth:`NeighbourList.mirror`), then each pair once from its lower grain, its terms
        added to both grains' sums in the order of each grain's row.  A grain's sums are
        complete once its own pairs are done (the terms of its lower partners came first), so
        :meth:`_finish` follows at once, block by block, as in :meth:`_forces`; the kick it
        gives changes nothing a later pair reads (half-step and predicted velocities)."""
        nl = self.neighbours
        for i in range(self.N):
            nl.build(b, i)
        if not nl.mirrored[b]:
            nl.mirror(b)
        if self.running[b]:
            box = nl.box(b)
            c = self._constants(b, True)
            for i in range(self.N):
                self.force[b, i] = ti.Vector([0.0, 0.0])
                self.torque[b, i] = 0.0
                self.pair_stress[b, i] = ti.Vector([0.0, 0.0, 0.0, 0.0])
                self.contacts[b, i] = 0
                self.sliding[b, i] = 0
            for blk in range(self.NB):
                ovl = ti.cast(0.0, ti.f64)
                acc = ti.Vector.zero(ti.f64, self.nraw)
                for i in range(blk * self.BS, ti.min((blk + 1) * self.BS, self.N)):
                    ri = self.x[b, i]
                    radius_i = 0.5 * self.diameter[b, i]
                    f = self.force[b, i]
                    tq = self.torque[b, i]
                    s = self.pair_stress[b, i]
                    z = self.contacts[b, i]
                    sl = self.sliding[b, i]
                    for k in range(nl.half[b, i], nl.nb_n[b, i]):
                        j, dr, kimg = nl.pair(b, i, k, ri, box)
                        radius_j = 0.5 * self.diameter[b, j]
                        xi = nl.xi[b, i, k]
                        if touching(dr, radius_i + radius_j):
                            fij, moment_i, moment_j, xi, sliding, overlap = self._pair(
                                b, i, j, dr, kimg, xi, c, True)
                            sij = self._stress_term(fij, dr)
                            f += fij
                            tq -= moment_i
                            s += sij
                            z += 1
                            sl += sliding
                            # plain stores (one thread a system): += on a field is an atomic
                            self.force[b, j] = self.force[b, j] - fij
                            self.torque[b, j] = self.torque[b, j] - moment_j
                            self.pair_stress[b, j] = self.pair_stress[b, j] + sij
                            self.contacts[b, j] = self.contacts[b, j] + 1
                            self.sliding[b, j] = self.sliding[b, j] + sliding
                            ovl = ti.max(ovl, ti.cast(overlap, ti.f64))
                            nl.xi[b, i, k] = xi
                            nl.xi[b, j, ti.cast(nl.mirror_slot[b, i, k], ti.i32)] = xi
                        elif xi != 0.0:  # the contact has ended: its history goes
                            nl.xi[b, i, k] = 0.0
                            nl.xi[b, j, ti.cast(nl.mirror_slot[b, i, k], ti.i32)] = 0.0
                    acc += self._finish(b, i, f, tq, s, z, sl, True)
                self._store_partials(b, blk, acc, ovl)

    @ti.func
    def _finish(self, b, i, fc, tq, s, z, sl, advance: ti.template()):
        """Grain i of system b, given the sums over its contacts (force ``fc``, torque, stress
        ``s``, contacts, sliding ones): the active force, the force, torque, contacts and
        delta_Z stored, the second half kick (in a real step), and the grain's terms of the
        per-block partial sums (f64 whatever the precision)."""
        f64 = ti.f64
        ri = self.x[b, i]
        ui, _, wi = self._velocities(b, i, advance)
        mi = self.mass[b, i]
        f = fc
        fa = ti.cast(self.force_now[b], self.real)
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
            dt = ti.cast(self.time_step[None], self.real)
            self.u[b, i] = ui + 0.5 * dt * f / mi
            self.omega[b, i] = wi + 0.5 * dt * tq / self.inertia[b, i]
        self.contacts[b, i] = z
        self.sliding[b, i] = sl
        zeta = 0.0
        if z > 0:
            zeta = sl / z
        self.delta_z[b, i] = 3.0 + zeta - z
        # non-affine-frame velocity w = u - gamma_dot y x (v_cm removed by the totals phase)
        w = ti.cast(self.u[b, i], f64)
        w[0] -= self.shear_rate[b] * ri[1]
        m, sd = ti.cast(mi, f64), ti.cast(s, f64)
        return ti.Vector([
            sd[0], sd[1], sd[2], sd[3], ti.cast(z, f64), ti.cast(sl, f64),
            m * w[0], m * w[1], m * w[0] * w[0], m * w[0] * w[1], m * w[1] * w[1],
            ti.cast(self.inertia[b, i] * self.omega[b, i] ** 2, f64),
            va[0], va[1], va[2], va[3], va[4], va[5], va[6], va[7],
        ])
