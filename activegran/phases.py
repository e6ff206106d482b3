"""The grain and system state of an engine and the phases of one velocity-Verlet step.

The step's order is in :mod:`activegran.engine`; here each phase is a ``ti.func`` on one
system (the per-system box and totals) or one grain / block of grains (drift, forces), with
the neighbour-list phases (decide, bin, list build) in :mod:`activegran.neighbours`, the pair
law in
:mod:`activegran.contact` and the barostat, locostat and onset rules in
:mod:`activegran.control`.
"""

from types import SimpleNamespace

import numpy as np
import taichi as ti

from . import backend, cell
from .contact import LAW_CONSTANTS, law_values
from .control import active_amplitude, box_scale, relaxed_share
from .forces import ForcePhase
from .gates import Gates
from .neighbours import NeighbourList
from .observables import INSTANT

_Q = {name: k for k, name in enumerate(INSTANT)}
NQ = len(INSTANT)
Q = SimpleNamespace(**_Q)  # Q.sigma_xx: column of that observable
# raw partial sums per block (written by the force phase)
_RAW = ("s_xx", "s_xy", "s_yx", "s_yy", "contacts", "sliding", "p_x", "p_y",
        "k_xx", "k_xy", "k_yy", "k_rot",
        # sum_i e_i^a r_i^b, unwrapped r_i (a_) and its displacement since the shear began (w_)
        "a_xx", "a_xy", "a_yx", "a_yy", "w_xx", "w_xy", "w_yx", "w_yy")
_R = {name: k for k, name in enumerate(_RAW)}
NRAW = len(_RAW)
R = SimpleNamespace(**_R)

# grains a force block on the CPU: enough grains that a block's partial sums are written
# rarely, few enough that the threads share a system evenly (docs/performance.md, "Force
# blocks of 64 grains")
CPU_BLOCK = 64

MODE_COMPRESS = 0  # isotropic pressure control, no shear, no activity (docs/model.md 4b)
MODE_SHEAR = 1     # Lees-Edwards shear, barostat on L_y, activity on (docs/model.md 4)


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


def time_step_in(dt: float, real) -> float:
    """The time step as a number of the engine's precision ``real``: in float32 the nearest
    float32, so that the grains' drift and the box's clocks advance by the same dt."""
    return float(np.float32(dt)) if real == ti.f32 else float(dt)


def loop_chunk(iterations: int, threads: int, grains: int = 1) -> int:
    """Iterations (of ``grains`` grains each) a thread takes of a parallel loop: one contiguous
    chunk each, at least 512 grains (Taichi's own CPU loop splitting, which backend.init
    switches off, did the same)."""
    return max(-(-512 // grains), -(-iterations // max(1, threads)))


@ti.data_oriented
class Phases(ForcePhase, Gates):
    """The state of ``systems`` x ``particles`` grains and the phases of a step on it
    (:class:`activegran.engine.Engine` adds the kernels that run them)."""

    def __init__(self, systems: int, particles: int, params):
        backend.ensure()   # Taichi on first use (on the arch and threads asked for before)
        B, N = int(systems), int(particles)
        self.B, self.N = B, N
        self.params = params
        block_size = params.block_size
        if block_size is None:
            # on the CPU, blocks of CPU_BLOCK grains whatever the batch: few partial sums to
            # write and add (the totals phase), and the same sums in both parallel modes
            block_size = CPU_BLOCK if backend.current_arch() == "cpu" else 32
        self.BS = int(block_size)
        self.NB = (N + self.BS - 1) // self.BS
        # the "grains" loops on the CPU: one chunk of grains (blocks) a thread (backend.init)
        self.threads = backend.cpu_threads() if backend.current_arch() == "cpu" else 0
        self.chunk_grains = loop_chunk(B * N, self.threads)
        self.chunk_blocks = loop_chunk(B * self.NB, self.threads, self.BS)
        self.setup_gates(B, N)
        self.real = backend.real()   # engine.precision
        self.dt = time_step_in(params.time_step, self.real)
        self.pressure = float(params.pressure)
        # contact constants and time step live in fields: changing them needs no recompile
        self.law_constants = ti.field(self.real, shape=len(LAW_CONSTANTS))
        self.time_step = ti.field(ti.f64, shape=())
        self.nbins = int(params.histogram_bins)
        self.nq, self.nraw = NQ, NRAW
        self._allocate(B, N)
        self.neighbours = NeighbourList(
            self, capacity=params.neighbour_capacity, skin=params.skin,
            max_diameter=params.max_diameter, min_diameter=params.min_diameter,
            max_box=params.max_box, per_system=self._per_system)
        ti.root.dense(ti.i, B).place(*self._record)
        self.set_law(params.normal_stiffness, params.tangential_stiffness, params.friction,
                     params.damping_ratio, params.lever_arm)
        self.time_step[None] = self.dt

    def _per_system(self, dtype, n=0):
        """A per-system field in the one record per system: what a thread stepping a system
        writes sits together, apart from the other systems' (no false sharing)."""
        f = ti.Vector.field(n, dtype) if n else ti.field(dtype)
        self._record.append(f)
        return f

    def _allocate(self, B, N):
        # positions, angles, boxes, clocks, controls and sums: f64; the grains' physics
        # (velocities, forces, spins, axes, sizes, contact histories): the engine's precision
        f64, i32, real = ti.f64, ti.i32, self.real
        # per-grain state; what a grain's partners read sits together (one AOS record)
        self.x = ti.Vector.field(2, f64)
        self.uh = ti.Vector.field(2, real)      # half-step velocity
        self.up = ti.Vector.field(2, real)      # predicted full-step velocity (damping)
        self.omegah = ti.field(real)
        self.diameter = ti.field(real)
        self.mass = ti.field(real)
        ti.root.dense(ti.ij, (B, N)).place(self.x, self.uh, self.up, self.omegah,
                                          self.diameter, self.mass)
        self.u = ti.Vector.field(2, real, shape=(B, N))       # velocity at integer steps
        self.theta = ti.field(f64, shape=(B, N))
        # the body axis e_i = (cos theta_i, sin theta_i), turned with theta every step of an
        # active system (no trigonometry a step); set from theta by refresh() (shear onset)
        self.axis = ti.Vector.field(2, real, shape=(B, N))
        self.omega = ti.field(real, shape=(B, N))
        self.force = ti.Vector.field(2, real, shape=(B, N))   # contacts + active
        self.torque = ti.field(real, shape=(B, N))
        self.inertia = ti.field(real, shape=(B, N))
        self.contacts = ti.field(i32, shape=(B, N))           # Z_i
        self.sliding = ti.field(i32, shape=(B, N))            # sliding contacts of i
        self.delta_z = ti.field(real, shape=(B, N))           # 3 + zeta_i - Z_i
        self.pair_stress = ti.Vector.field(4, real, shape=(B, N))   # scratch of the force phase
        # unwrapped position x + n_x a_1 + n_y a_2 on the image lattice a_1 = (L_x, 0),
        # a_2 = (D, L_y) that moves with the flow (D: the offset, unwrapped): the image
        # counts (n_x, n_y), and the unwrapped position when the shear began
        self.image = ti.Vector.field(2, i32, shape=(B, N))
        self.x_start = ti.Vector.field(2, f64, shape=(B, N))
        self._record = []
        ps = self._per_system
        # per-system parameters
        self.shear_rate, self.force_target, self.force_now = ps(f64), ps(f64), ps(f64)
        self.ramp_strain = ps(f64)     # 0: abrupt onset
        self.baro_coef = ps(f64)       # 1/(K P T_b) [1/(P tau)], 0: off
        self.baro_total = ps(i32)      # 1: hold contact + kinetic stress
        self.loco_time = ps(f64)       # 0: off
        self.mode, self.running = ps(i32), ps(i32)
        # per-system box, clocks, controls, flags
        self.lx, self.ly = ps(f64), ps(f64)
        self.offset = ps(f64)          # wrapped into [-lx/2, lx/2) at builds
        self.offset_wraps = ps(i32)    # L_x taken off the offset so far: D = offset + n L_x
        self.scale = ps(f64, 2)        # box rescale of this step
        self.strain, self.time, self.steps = ps(f64), ps(f64), ps(ti.i64)
        self.area_grains, self.total_mass = ps(f64), ps(f64)
        self.loco_v, self.loco_x = ps(f64, 2), ps(f64, 2)
        self.drift = ps(f64, 2)        # centre-of-mass excursion
        self.flags = ps(i32)
        self.max_overlap = ps(f64)     # largest overlap delta [d] so far
        self.acc_steps = ps(ti.i64)
        # reductions and observation scratch
        self.partial = ti.field(f64, shape=(B, self.NB, self.nraw))
        self.partial_overlap = ti.field(f64, shape=(B, self.NB))   # largest overlap per block
        self.inst = ti.field(f64, shape=(B, self.nq))
        self.acc = ti.field(f64, shape=(B, self.nq))
        self.hist_x = ti.field(i32, shape=(B, self.nbins))
        self.hist_v = ti.field(i32, shape=(B, self.nbins))
        self.obs_partial = ti.field(f64, shape=(B, self.NB, 2))

    def set_law(self, normal_stiffness, tangential_stiffness, friction, damping_ratio,
                lever_arm="contact_point"):
        """Contact constants k_n, k_t, mu_p, damping ratio b and the torque lever arm:
        "contact_point" (d_i/2 - delta/2: the arms of a pair add up to |r_ij|, so angular
        momentum is conserved exactly) or "radius" (d_i/2)."""
        values = law_values(normal_stiffness, tangential_stiffness, friction, damping_ratio,
                            lever_arm)
        for k, v in enumerate(values):
            self.law_constants[k] = v

    # ------------------------------------------------------------------ host side
    def set_box(self, b: int, lx: float, ly: float, offset: float = 0.0):
        self.lx[b], self.ly[b], self.offset[b] = lx, ly, offset

    def set_system(self, b: int, **kw):
        """Per-system numbers: shear_rate, force_target, ramp_strain, baro_coef,
        baro_total, loco_time, mode, running. A passive system's axes are not turned (its
        angles are): switching its activity on sets them from the angles."""
        switched_on = kw.get("force_target", 0.0) != 0.0 and self.force_target[b] == 0.0
        for key, value in kw.items():
            getattr(self, key)[b] = value
        if switched_on:
            self.set_axes(b)

    @ti.kernel
    def set_axes(self, b: ti.i32):
        """The body axes of system b from its angles."""
        for i in range(self.N):
            self._set_axis(b, i)

    def instant(self):
        """The instantaneous observables of the last step, (B, len(INSTANT)) numpy."""
        return self.inst.to_numpy()

    # ------------------------------------------------------------------ phases
    @ti.func
    def unwrapped(self, b, i, r):
        """The unwrapped position of grain i at (its possibly unwrapped) position r."""
        n = self.image[b, i]
        lx = self.lx[b]
        d = self.offset[b] + self.offset_wraps[b] * lx
        return ti.Vector([r[0] + n[0] * lx + n[1] * d, r[1] + n[1] * self.ly[b]])

    @ti.func
    def _set_axis(self, b, i):
        """e_i = (cos theta_i, sin theta_i)."""
        th = self.theta[b, i]
        self.axis[b, i] = ti.cast(ti.Vector([ti.cos(th), ti.sin(th)]), self.real)

    @ti.func
    def _set_axes(self):
        """The axes of every grain from their angles (after theta was set from outside)."""
        for b, i in ti.ndrange(self.B, self.N):
            self._set_axis(b, i)

    @ti.func
    def _each(self, phase: ti.template(), advance: ti.template()):
        """A per-grain phase (per block of grains: "forces") over every system, in parallel.
        On the CPU each thread takes one contiguous chunk (see backend.init)."""
        if ti.static(self.threads > 0):
            ti.loop_config(block_dim=1)
            for t in range(self.threads):
                self._chunk(phase, advance, t, self.chunk_grains, self.chunk_blocks)
        else:
            items = self.B * self.N
            if ti.static(phase == "forces"):
                items = self.B * self.NB
            for k in range(items):
                self._one(phase, advance, k)

    @ti.func
    def _chunk(self, phase: ti.template(), advance: ti.template(), t,
               grains: ti.template(), blocks: ti.template()):
        """Chunk t of a per-grain phase over every system: items ``t * size`` on, ``size``
        = ``grains`` grains (``blocks`` blocks of grains for "forces"), cut at the end."""
        items = self.B * self.N
        size = grains
        if ti.static(phase == "forces"):
            items = self.B * self.NB
            size = blocks
        lo = ti.min(t * size, items)
        for k in range(lo, ti.min(lo + size, items)):
            self._one(phase, advance, k)

    @ti.func
    def _one(self, phase: ti.template(), advance: ti.template(), k):
        if ti.static(phase == "forces"):
            self._forces(k // self.NB, k % self.NB, advance)
        elif ti.static(phase == "drift"):
            self._drift(k // self.N, k % self.N)
        else:
            cell.bin_grain(self, k // self.N, k % self.N)

    @ti.func
    def _serial(self, phase: ti.template(), force_rebuild: ti.template()):
        """A per-system phase over every system, serially (B numbers)."""
        ti.loop_config(serialize=True)
        for b in range(self.B):
            if ti.static(phase == "box"):
                self._box(b)
            elif ti.static(phase == "decide"):
                cell.decide(self, b, force_rebuild)
            else:
                self._totals(b)

    @ti.func
    def _box(self, b):
        """The box phase of system b: locostat, barostat, box, clocks, active-force amplitude."""
        if self.running[b]:
            dt = self.time_step[None]
            rate = self.shear_rate[b]
            # locostat: v_cm and the centre-of-mass excursion each shrink by exp(-dt/T) a
            # step; the excursion grows by the drift of this step, made at the corrected
            # velocity (docs/model.md 4)
            vcm = ti.Vector([self.inst[b, Q.velocity_cm_x], self.inst[b, Q.velocity_cm_y]])
            self.loco_v[b] = ti.Vector([0.0, 0.0])
            self.loco_x[b] = ti.Vector([0.0, 0.0])
            if self.loco_time[b] > 0.0:
                c = relaxed_share(dt, self.loco_time[b])
                self.loco_v[b] = c * vcm
                self.drift[b] = self.drift[b] + dt * (vcm - self.loco_v[b])
                self.loco_x[b] = c * self.drift[b]
                self.drift[b] = self.drift[b] - self.loco_x[b]
            else:
                self.drift[b] = self.drift[b] + dt * vcm
            # barostat: d ln L/dt = (s - P)/(K T_b), integrated exactly over dt
            sx, sy = ti.cast(1.0, ti.f64), ti.cast(1.0, ti.f64)
            if self.baro_coef[b] > 0.0:
                if self.mode[b] == MODE_SHEAR:
                    s = self.inst[b, Q.sigma_yy]
                    if self.baro_total[b]:
                        s += self.inst[b, Q.kinetic_yy]
                    sy = box_scale(self.baro_coef[b], s, self.pressure, dt)
                else:
                    s = 0.5 * (self.inst[b, Q.sigma_xx] + self.inst[b, Q.sigma_yy])
                    if self.baro_total[b]:
                        s += 0.5 * (self.inst[b, Q.kinetic_xx] + self.inst[b, Q.kinetic_yy])
                    sx = box_scale(self.baro_coef[b], s, self.pressure, dt)
                    sy = sx
            self.scale[b] = ti.Vector([sx, sy])
            self.lx[b] = self.lx[b] * sx
            self.ly[b] = self.ly[b] * sy
            self.offset[b] = self.offset[b] * sx
            if self.mode[b] == MODE_SHEAR:
                # not wrapped here: the stored pair images (the list build) assume the offset
                # moves continuously between two builds; it is wrapped at the build
                self.offset[b] = self.offset[b] + rate * self.ly[b] * dt
                self.strain[b] = self.strain[b] + rate * dt
                self.force_now[b] = active_amplitude(self.force_target[b], self.strain[b],
                                                     self.ramp_strain[b])
            else:
                self.force_now[b] = 0.0
            self.time[b] = self.time[b] + dt
            self.steps[b] = self.steps[b] + 1

    @ti.func
    def _drift(self, b, i):
        """The drift phase of grain i of system b: half kick, drift, affine rescale with the box.

        Positions are not wrapped here: between two neighbour builds a grain may leave the
        cell, and each listed pair keeps the image it had at the build.  The
        wrap, with its Lees-Edwards velocity jump, happens at the next build (the bin phase).
        """
        if self.running[b]:
            real = self.real
            dt = ti.cast(self.time_step[None], real)
            sc = self.scale[b]
            inv_m = 1.0 / self.mass[b, i]
            u = (self.u[b, i] - ti.cast(self.loco_v[b], real)
                 + 0.5 * dt * self.force[b, i] * inv_m)
            w = self.omega[b, i] + 0.5 * dt * self.torque[b, i] / self.inertia[b, i]
            p = self.x[b, i] + dt * u - self.loco_x[b]
            # non-affine displacement since the last build (affine part: the decide phase)
            na = u
            na[0] -= ti.cast(self.shear_rate[b] * self.x[b, i][1], real)
            self.neighbours.moved(b, i, self.neighbours.disp[b, i] + dt * na)
            self.x[b, i] = ti.Vector([p[0] * sc[0], p[1] * sc[1]])
            self.uh[b, i] = u
            self.up[b, i] = u + 0.5 * dt * self.force[b, i] * inv_m
            self.omegah[b, i] = w
            self.theta[b, i] = self.theta[b, i] + dt * w
            if self.force_target[b] != 0.0:   # only an active system reads its axes
                self.axis[b, i] = turned(self.axis[b, i], dt * w)

    @ti.func
    def _totals(self, b):
        """The totals phase of system b: fixed-order totals -> instantaneous observables."""
        if self.running[b]:
            raw = ti.Vector.zero(ti.f64, NRAW)
            ovl = self.max_overlap[b]
            for blk in range(self.NB):
                for q in ti.static(range(NRAW)):
                    raw[q] += self.partial[b, blk, q]
                ovl = ti.max(ovl, self.partial_overlap[b, blk])
            self.max_overlap[b] = ovl
            area = self.lx[b] * self.ly[b]
            mtot = self.total_mass[b]
            vx, vy = raw[R.p_x] / mtot, raw[R.p_y] / mtot
            # contact stress s_ab = (1/2S) sum_i sum_j f_ij^a r_ij^b
            for q, r in ti.static(((Q.sigma_xx, R.s_xx), (Q.sigma_xy, R.s_xy),
                                   (Q.sigma_yx, R.s_yx), (Q.sigma_yy, R.s_yy))):
                self.inst[b, q] = raw[r] / (2 * area)
            # the active forces' virial (1/S) F sum_i e_i^a r_i^b, r_i unwrapped (as LAMMPS
            # adds a fix's virial) or since the shear began (the swim stress)
            fa = self.force_now[b]
            for q, r in ti.static(((Q.active_xx, R.a_xx), (Q.active_xy, R.a_xy),
                                   (Q.active_yx, R.a_yx), (Q.active_yy, R.a_yy),
                                   (Q.swim_xx, R.w_xx), (Q.swim_xy, R.w_xy),
                                   (Q.swim_yx, R.w_yx), (Q.swim_yy, R.w_yy))):
                self.inst[b, q] = fa * raw[r] / area
            # kinetic stress (1/S) sum_i m v^a v^b with the non-affine v
            self.inst[b, Q.kinetic_xx] = (raw[R.k_xx] - mtot * vx * vx) / area
            self.inst[b, Q.kinetic_xy] = (raw[R.k_xy] - mtot * vx * vy) / area
            self.inst[b, Q.kinetic_yy] = (raw[R.k_yy] - mtot * vy * vy) / area
            self.inst[b, Q.coordination] = raw[R.contacts] / self.N
            self.inst[b, Q.sliding_per_grain] = raw[R.sliding] / self.N
            self.inst[b, Q.velocity_cm_x] = vx
            self.inst[b, Q.velocity_cm_y] = vy
            self.inst[b, Q.kinetic_energy] = 0.5 * (
                raw[R.k_xx] + raw[R.k_yy] - mtot * (vx * vx + vy * vy)
            )
            self.inst[b, Q.rotational_energy] = 0.5 * raw[R.k_rot]
            self.inst[b, Q.area_fraction] = self.area_grains[b] / area
            self.inst[b, Q.box_lx] = self.lx[b]
            self.inst[b, Q.box_ly] = self.ly[b]
            for q in ti.static(range(NQ)):
                self.acc[b, q] = self.acc[b, q] + self.inst[b, q]
            self.acc_steps[b] = self.acc_steps[b] + 1

    # the phases as single loops (engine "grains" mode, scripts/profile_step.py)
    @ti.func
    def _phase_box(self):
        self._serial("box", False)

    @ti.func
    def _phase_drift(self):
        self._each("drift", False)

    @ti.func
    def _phase_decide(self, force_rebuild: ti.template()):
        self._serial("decide", force_rebuild)

    @ti.func
    def _phase_bin(self):
        self._each("bin", False)

    @ti.func
    def _phase_forces(self, advance: ti.template()):
        self._each("forces", advance)

    @ti.func
    def _phase_totals(self):
        self._serial("totals", False)
