"""What a step and a sample read of the state: the ``totals`` phase of a step
(:mod:`activegran.step`: the force phase's per-block partial sums totalled in a fixed order,
deterministic for any thread count, into the instantaneous observables of
:data:`activegran.observables.INSTANT` and their running sums) and, at a sample, the
orientation histograms and elastic energy (:meth:`Observation.observe`).
"""

import math

import taichi as ti

from .contact import elastic_energy_half, law_from
from .state import NQ, NRAW, Q, R


@ti.data_oriented
class Observation:
    """Observables of ``state``'s systems; ``neighbours``: the rows the elastic energy sums.
    It writes the observables (``inst``, ``acc``, ``acc_steps``), the largest overlap, the
    histograms and the energy's per-block sums."""

    def __init__(self, state, neighbours):
        self.s = state
        self.neighbours = neighbours

    @ti.func
    def totals(self, b):
        """System b's partial sums totalled in block order -> its instantaneous observables,
        added to their running sums."""
        st = self.s
        if st.running[b]:
            raw = ti.Vector.zero(ti.f64, NRAW)
            ovl = st.max_overlap[b]
            for blk in range(st.NB):
                for q in ti.static(range(NRAW)):
                    raw[q] += st.partial[b, blk, q]
                ovl = ti.max(ovl, st.partial_overlap[b, blk])
            st.max_overlap[b] = ovl
            area = st.lx[b] * st.ly[b]
            mtot = st.total_mass[b]
            vx, vy = raw[R.p_x] / mtot, raw[R.p_y] / mtot
            # contact stress s_ab = (1/2S) sum_i sum_j f_ij^a r_ij^b
            for q, r in ti.static(((Q.sigma_xx, R.s_xx), (Q.sigma_xy, R.s_xy),
                                   (Q.sigma_yx, R.s_yx), (Q.sigma_yy, R.s_yy))):
                st.inst[b, q] = raw[r] / (2 * area)
            # the active forces' virial (1/S) F sum_i e_i^a r_i^b, r_i unwrapped (as LAMMPS
            # adds a fix's virial) or since the shear began (the swim stress)
            fa = st.force_now[b]
            for q, r in ti.static(((Q.active_xx, R.a_xx), (Q.active_xy, R.a_xy),
                                   (Q.active_yx, R.a_yx), (Q.active_yy, R.a_yy),
                                   (Q.swim_xx, R.w_xx), (Q.swim_xy, R.w_xy),
                                   (Q.swim_yx, R.w_yx), (Q.swim_yy, R.w_yy))):
                st.inst[b, q] = fa * raw[r] / area
            # kinetic stress (1/S) sum_i m v^a v^b with the non-affine v
            st.inst[b, Q.kinetic_xx] = (raw[R.k_xx] - mtot * vx * vx) / area
            st.inst[b, Q.kinetic_xy] = (raw[R.k_xy] - mtot * vx * vy) / area
            st.inst[b, Q.kinetic_yy] = (raw[R.k_yy] - mtot * vy * vy) / area
            st.inst[b, Q.coordination] = raw[R.contacts] / st.N
            st.inst[b, Q.sliding_per_grain] = raw[R.sliding] / st.N
            st.inst[b, Q.velocity_cm_x] = vx
            st.inst[b, Q.velocity_cm_y] = vy
            st.inst[b, Q.kinetic_energy] = 0.5 * (
                raw[R.k_xx] + raw[R.k_yy] - mtot * (vx * vx + vy * vy)
            )
            st.inst[b, Q.rotational_energy] = 0.5 * raw[R.k_rot]
            st.inst[b, Q.area_fraction] = st.area_grains[b] / area
            st.inst[b, Q.box_lx] = st.lx[b]
            st.inst[b, Q.box_ly] = st.ly[b]
            for q in ti.static(range(NQ)):
                st.acc[b, q] = st.acc[b, q] + st.inst[b, q]
            st.acc_steps[b] = st.acc_steps[b] + 1

    @ti.kernel
    def observe(self):
        """Orientation histograms (e vs x, e vs v) and elastic energy halves."""
        st, nl = self.s, self.neighbours
        bins = st.nbins
        for b, k in ti.ndrange(st.B, bins):
            st.hist_x[b, k] = 0
            st.hist_v[b, k] = 0
        for b, blk in ti.ndrange(st.B, st.NB):
            energy = ti.cast(0.0, ti.f64)   # sums in f64 whatever the precision
            rate = st.shear_rate[b]
            law = law_from(st.law_constants)
            box = st.box(b)
            vcm = ti.Vector([st.inst[b, Q.velocity_cm_x], st.inst[b, Q.velocity_cm_y]])
            two_pi = 2.0 * math.pi
            for i in range(blk * st.BS, ti.min((blk + 1) * st.BS, st.N)):
                th = st.theta[b, i]
                a = th - two_pi * ti.floor(th / two_pi)
                kx = ti.min(ti.cast(a / two_pi * bins, ti.i32), bins - 1)
                ti.atomic_add(st.hist_x[b, kx], 1)
                v = st.u[b, i] - vcm
                v[0] -= rate * st.x[b, i][1]
                if v.norm_sqr() > 0.0:
                    e = ti.Vector([ti.cos(th), ti.sin(th)])
                    ang = ti.atan2(e[0] * v[1] - e[1] * v[0], e.dot(v))  # angle from e to v
                    kv = ti.min(ti.cast((ang + math.pi) / two_pi * bins, ti.i32), bins - 1)
                    ti.atomic_add(st.hist_v[b, kv], 1)
                # elastic energy, half of each contact from each side
                for k in range(nl.nb_n[b, i]):
                    j, dr, _ = nl.pair(b, i, k, st.x[b, i], box)
                    ov = 0.5 * (st.diameter[b, i] + st.diameter[b, j]) - dr.norm()
                    if ov > 0.0:
                        energy += elastic_energy_half(law, ov, nl.xi[b, i, k])
            st.obs_partial[b, blk, 0] = energy
