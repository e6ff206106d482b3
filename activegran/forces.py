"""The ``lists_forces_kick`` phase of a step (:mod:`activegran.step`): the Verlet rows of the
grains whose system rebuilds its lists, then the forces on each grain from its listed pairs
(the law of :mod:`activegran.contact`), the active force, the second half kick and the
per-block partial sums of stress, contacts, momentum and kinetic stress.

One pair body (:meth:`Forces._slot`) in two traversals, the same numbers bit for bit:

* from both sides (:meth:`Forces.block`, per block of grains: the ``grains`` form and the
  forces at the present state): each grain takes every slot of its row and writes only its
  own force, torque and history, so the threads need no atomics;
* once (:meth:`Forces.system`, a whole system on one thread: the ``systems`` form): each
  pair by its lower-numbered grain, which also adds ``-f_ij`` and the partner's moment to the
  partner's sums and writes the history in both rows.

Both evaluate a pair as its lower grain sees it (:meth:`Forces._pair`: the same expressions on
the same numbers, and kernels compiled without fast math), and rows are sorted by partner,
so each grain's sums take the same terms in the same order, starting from zero, either way.
"""

import taichi as ti

from .contact import arm_share, law_from, pair_force, touching
from .state import NRAW


@ti.data_oriented
class Forces:
    """Contact and active forces on ``state``'s grains from ``neighbours``' rows; the second
    half kick by ``integrator``.  It writes the grains' force, torque, contacts, sliding
    contacts and delta_Z, the rows' histories, and the per-block partial sums."""

    def __init__(self, state, neighbours, integrator):
        self.s = state
        self.neighbours = neighbours
        self.integrator = integrator
        B, N, real = state.B, state.N, state.real
        # the once traversal's running stress sums of the partners (rewritten before read)
        self.pair_stress = ti.Vector.field(4, real, shape=(B, N))

    @ti.func
    def _constants(self, b, advance: ti.template()):
        """What every pair of system b shares, read once for many pairs: the law, the lever
        arms' overlap share, the velocity of the image above and the history's time step."""
        s = self.s
        step_dt = ti.cast(0.0, s.real)
        if ti.static(advance):
            step_dt = ti.cast(s.time_step[None], s.real)
        return ti.Struct(law=law_from(s.law_constants), share=arm_share(s.law_constants),
                         image_velocity=ti.cast(s.shear_rate[b] * s.ly[b], s.real),
                         step_dt=step_dt)

    @ti.func
    def _pair(self, b, lo, hi, dr, kimg, xi, c, advance: ti.template()):
        """The law for the touching pair of grains lo < hi of system b, as lo sees it (``dr``
        = r_lo - r_hi through the image ``kimg`` of hi), whichever grain asks: ``(f_lo_hi,
        a_lo f_t, a_hi f_t, xi_new, sliding, overlap)``
        (:func:`~activegran.contact.pair_force`); ``c``: :meth:`_constants`."""
        s = self.s
        ul, pl, wl = self.integrator.velocities(b, lo, advance)
        uh, ph, wh = self.integrator.velocities(b, hi, advance)
        # tangential increment: half-step velocities (midpoint rule);
        # normal damping: predicted full-step velocities (VV predictor)
        du = ul - uh
        du[0] -= kimg * c.image_velocity
        dp = pl - ph
        dp[0] -= kimg * c.image_velocity
        return pair_force(c.law, c.share, dr, 0.5 * s.diameter[b, lo], 0.5 * s.diameter[b, hi],
                          du, dp, wl, wh, s.mass[b, lo], s.mass[b, hi], xi, c.step_dt)

    @ti.func
    def _slot(self, b, i, k, ri, radius_i, box, c, f, tq, sums, z, sl, ovl,
              advance: ti.template(), once: ti.template()):
        """The pair body: slot k of grain i's row added to i's sums (force ``f``, torque,
        stress ``sums``, contacts, sliding ones, largest overlap), returned; the history kept,
        grown (``advance``: a real step) or, where the contact has ended, cleared.  ``once``:
        the slot's partner is above i and gets its own terms here (plain stores: one thread
        a system; ``+=`` on a field would be an atomic), its history slot too."""
        st, nl = self.s, self.neighbours
        j, dr, kimg = nl.pair(b, i, k, ri, box)
        xi = nl.xi[b, i, k]
        if touching(dr, radius_i + 0.5 * st.diameter[b, j]):
            lo, hi, dr_lo, kimg_lo = i, j, dr, kimg
            if ti.static(not once):
                if j < i:   # the pair as j sees it
                    lo, hi = j, i
                    dr_lo = nl.seen_from(b, i, k, box)
                    kimg_lo = -kimg
            flo, moment_lo, moment_hi, xi, sliding, overlap = self._pair(
                b, lo, hi, dr_lo, kimg_lo, xi, c, advance)
            term = ti.Vector([flo[0] * dr_lo[0], flo[0] * dr_lo[1], flo[1] * dr_lo[0],
                              flo[1] * dr_lo[1]])   # f^a r^b, the same from either side
            if j > i:
                f += flo
                tq -= moment_lo
            else:
                f -= flo
                tq -= moment_hi
            sums += term
            z += 1
            sl += sliding
            ovl = ti.max(ovl, ti.cast(overlap, ti.f64))
            if ti.static(once):
                st.force[b, j] = st.force[b, j] - flo
                st.torque[b, j] = st.torque[b, j] - moment_hi
                self.pair_stress[b, j] = self.pair_stress[b, j] + term
                st.contacts[b, j] = st.contacts[b, j] + 1
                st.sliding[b, j] = st.sliding[b, j] + sliding
            if ti.static(advance):
                nl.xi[b, i, k] = xi
                if ti.static(once):
                    nl.xi[b, j, ti.cast(nl.mirror_slot[b, i, k], ti.i32)] = xi
        elif xi != 0.0:  # the contact has ended: its history goes
            nl.xi[b, i, k] = 0.0
            if ti.static(once):
                nl.xi[b, j, ti.cast(nl.mirror_slot[b, i, k], ti.i32)] = 0.0
        return f, tq, sums, z, sl, ovl

    @ti.func
    def _rows(self, b, blk, advance: ti.template(), once: ti.template()):
        """The forces of block blk of system b from its grains' rows (``once``: the slots
        above each grain, onto sums the lower partners have begun), each grain finished
        (:meth:`_finish`) once its row is done, and the block's partial sums stored.  In the
        once traversal a grain's sums are complete once its own pairs are done (the terms of
        its lower partners came first), and the kick its finish gives changes nothing a later
        pair reads (half-step and predicted velocities)."""
        st, nl = self.s, self.neighbours
        box = st.box(b)
        c = self._constants(b, advance)
        ovl = ti.cast(0.0, ti.f64)
        acc = ti.Vector.zero(ti.f64, NRAW)
        for i in range(blk * st.BS, ti.min((blk + 1) * st.BS, st.N)):
            ri = st.x[b, i]
            radius_i = 0.5 * st.diameter[b, i]
            f = ti.Vector([0.0, 0.0])
            tq = 0.0
            sums = ti.Vector([0.0, 0.0, 0.0, 0.0])
            z = 0
            sl = 0
            first = 0
            if ti.static(once):
                f, tq, sums = st.force[b, i], st.torque[b, i], self.pair_stress[b, i]
                z, sl, first = st.contacts[b, i], st.sliding[b, i], nl.half[b, i]
            for k in range(first, nl.nb_n[b, i]):
                f, tq, sums, z, sl, ovl = self._slot(b, i, k, ri, radius_i, box, c, f, tq, sums,
                                                     z, sl, ovl, advance, once)
            acc += self._finish(b, i, f, tq, sums, z, sl, advance)
        for q in ti.static(range(NRAW)):
            st.partial[b, blk, q] = acc[q]
        st.partial_overlap[b, blk] = ovl

    @ti.func
    def block(self, b, blk, advance: ti.template()):
        """The phase for block blk of system b, each pair from both sides: the block's rows
        built where the system rebuilds (:meth:`NeighbourList.build`), then its forces.
        ``advance``: a real step (history grows by v_t dt, velocities are kicked); otherwise
        forces at the present state only.  A grain's row is built, and read, by the block
        that holds the grain only; the force loop reads the partners' wrapped positions and
        velocities (the wrap_and_bin phase), no other row."""
        for i in range(blk * self.s.BS, ti.min((blk + 1) * self.s.BS, self.s.N)):
            self.neighbours.build(b, i)
        if self.s.running[b]:
            self._rows(b, blk, advance, False)

    @ti.func
    def system(self, b):
        """The phase for the whole of system b in a real step on one thread, each pair once:
        every row built where the system rebuilds, the rows' mirror slots where they are not
        known (:meth:`NeighbourList.mirror`), the sums zeroed, then block by block."""
        st, nl = self.s, self.neighbours
        for i in range(st.N):
            nl.build(b, i)
        if not nl.mirrored[b]:
            nl.mirror(b)
        if st.running[b]:
            for i in range(st.N):
                st.force[b, i] = ti.Vector([0.0, 0.0])
                st.torque[b, i] = 0.0
                self.pair_stress[b, i] = ti.Vector([0.0, 0.0, 0.0, 0.0])
                st.contacts[b, i] = 0
                st.sliding[b, i] = 0
            for blk in range(st.NB):
                self._rows(b, blk, True, True)

    @ti.func
    def _finish(self, b, i, fc, tq, sums, z, sl, advance: ti.template()):
        """Grain i of system b, given the sums over its contacts (force ``fc``, torque, stress,
        contacts, sliding ones): the active force, the force, torque, contacts and delta_Z
        stored, the second half kick (in a real step), and the grain's terms of the
        per-block partial sums (f64 whatever the precision)."""
        f64 = ti.f64
        st = self.s
        ri = st.x[b, i]
        ui, _, wi = self.integrator.velocities(b, i, advance)
        mi = st.mass[b, i]
        f = fc
        fa = ti.cast(st.force_now[b], st.real)
        va = ti.Vector.zero(f64, 8)   # e^a r^b: unwrapped r, r since the start
        if fa != 0.0:
            e = st.axis[b, i]
            f += fa * e
            ed = ti.cast(e, f64)
            r = st.unwrapped(b, i, ri)
            q = r - st.x_start[b, i]
            va = ti.Vector([ed[0] * r[0], ed[0] * r[1], ed[1] * r[0], ed[1] * r[1],
                            ed[0] * q[0], ed[0] * q[1], ed[1] * q[0], ed[1] * q[1]])
        st.force[b, i] = f
        st.torque[b, i] = tq
        if ti.static(advance):
            self.integrator.kick(b, i, ui, wi, f, tq)
        st.contacts[b, i] = z
        st.sliding[b, i] = sl
        zeta = 0.0
        if z > 0:
            zeta = sl / z
        st.delta_z[b, i] = 3.0 + zeta - z
        # non-affine-frame velocity w = u - gamma_dot y x (v_cm removed by the totals phase)
        w = ti.cast(st.u[b, i], f64)
        w[0] -= st.shear_rate[b] * ri[1]
        m, sd = ti.cast(mi, f64), ti.cast(sums, f64)
        return ti.Vector([
            sd[0], sd[1], sd[2], sd[3], ti.cast(z, f64), ti.cast(sl, f64),
            m * w[0], m * w[1], m * w[0] * w[0], m * w[0] * w[1], m * w[1] * w[1],
            ti.cast(st.inertia[b, i] * st.omega[b, i] ** 2, f64),
            va[0], va[1], va[2], va[3], va[4], va[5], va[6], va[7],
        ])
