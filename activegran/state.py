"""The state of B x N grains: every field of the grains and of their systems, owned here.

Fields all carry a leading system axis ``b``.  The parts of an engine
(:class:`activegran.engine.Engine`) read and write them: the controls the per-system box,
clocks and locostat, the integrator the grains' motion, the forces the contact sums and the
per-block partial sums, the observation the observables.  The neighbour list
(:class:`activegran.neighbours.NeighbourList`) keeps fields of its own and places its
per-system ones in this state's record (:meth:`State.per_system`).
"""

import math
from types import SimpleNamespace

import numpy as np
import taichi as ti

from . import backend
from .contact import LAW_CONSTANTS, law_values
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


def time_step_in(dt: float, real) -> float:
    """The time step as a number of the engine's precision ``real``: in float32 the nearest
    float32, so that the grains' drift and the box's clocks advance by the same dt."""
    return float(np.float32(dt)) if real == ti.f32 else float(dt)


@ti.data_oriented
class State:
    """``systems`` x ``particles`` grains: per-grain fields (positions ... histories of the
    grains' physics), per-system fields (parameters, box, clocks, controls, flags: one record
    a system), the per-block partial sums of the force phase, the observables, and the
    contact law's constants and the time step (in fields: changing them needs no recompile).
    ``block_size``: grains a force block (None: :data:`CPU_BLOCK` on the CPU, 32 on CUDA)."""

    def __init__(self, systems: int, particles: int, *, time_step: float, histogram_bins: int,
                 block_size: int | None = None):
        B, N = int(systems), int(particles)
        self.B, self.N = B, N
        if block_size is None:
            # on the CPU, blocks of CPU_BLOCK grains whatever the batch: few partial sums to
            # write and add (the totals phase), and the same sums in both parallel modes
            block_size = CPU_BLOCK if backend.current_arch() == "cpu" else 32
        self.BS = int(block_size)
        self.NB = (N + self.BS - 1) // self.BS
        self.real = backend.real()   # engine.precision
        self.dt = time_step_in(time_step, self.real)
        self.law_constants = ti.field(self.real, shape=len(LAW_CONSTANTS))
        self.time_step = ti.field(ti.f64, shape=())
        self.nbins = int(histogram_bins)
        self.nq, self.nraw = NQ, NRAW
        self._record = []
        self._allocate(B, N)

    def per_system(self, dtype, n=0):
        """A per-system field in the one record per system: what a thread stepping a system
        writes sits together, apart from the other systems' (no false sharing).  The record is
        placed by :meth:`place_record`, once every part has added its fields (no field may be
        written before)."""
        f = ti.Vector.field(n, dtype) if n else ti.field(dtype)
        self._record.append(f)
        return f

    def place_record(self):
        """The per-system record placed; then the time step into its field."""
        ti.root.dense(ti.i, self.B).place(*self._record)
        self.time_step[None] = self.dt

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
        # active system (no trigonometry a step); set from theta by set_axis
        self.axis = ti.Vector.field(2, real, shape=(B, N))
        self.omega = ti.field(real, shape=(B, N))
        self.force = ti.Vector.field(2, real, shape=(B, N))   # contacts + active
        self.torque = ti.field(real, shape=(B, N))
        self.inertia = ti.field(real, shape=(B, N))
        self.contacts = ti.field(i32, shape=(B, N))           # Z_i
        self.sliding = ti.field(i32, shape=(B, N))            # sliding contacts of i
        self.delta_z = ti.field(real, shape=(B, N))           # 3 + zeta_i - Z_i
        # unwrapped position x + n_x a_1 + n_y a_2 on the image lattice a_1 = (L_x, 0),
        # a_2 = (D, L_y) that moves with the flow (D: the offset, unwrapped): the image
        # counts (n_x, n_y), and the unwrapped position when the shear began
        self.image = ti.Vector.field(2, i32, shape=(B, N))
        self.x_start = ti.Vector.field(2, f64, shape=(B, N))
        ps = self.per_system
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
        # the force phase's per-block partial sums, totalled by the totals phase
        self.partial = ti.field(f64, shape=(B, self.NB, self.nraw))
        self.partial_overlap = ti.field(f64, shape=(B, self.NB))   # largest overlap per block
        # observables: of the last step, summed since the last reset, and the observe kernel's
        self.inst = ti.field(f64, shape=(B, self.nq))
        self.acc = ti.field(f64, shape=(B, self.nq))
        self.hist_x = ti.field(i32, shape=(B, self.nbins))
        self.hist_v = ti.field(i32, shape=(B, self.nbins))
        self.obs_partial = ti.field(f64, shape=(B, self.NB, 2))

    def fields(self) -> dict:
        """Every Taichi field of the state by attribute name."""
        from taichi.lang.field import Field

        return {k: v for k, v in vars(self).items() if isinstance(v, Field)}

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

    def instant(self):
        """The instantaneous observables of the last step, (B, len(INSTANT)) numpy."""
        return self.inst.to_numpy()

    @ti.kernel
    def reset_accumulators(self):
        for b, q in ti.ndrange(self.B, self.nq):
            self.acc[b, q] = 0.0
        for b in range(self.B):
            self.acc_steps[b] = 0

    @ti.kernel
    def restart_sums(self, b: ti.i32):
        """System b's running sums from zero: a reader that has taken its interval mean
        starts the next one here, so that no sum grows over the run (a sum of n steps rounds
        each step's addend to its last place, up to eps n of the addend: a constant area
        fraction spread by 2.4e-9 of itself over 2e7 steps)."""
        for q in range(self.nq):
            self.acc[b, q] = 0.0
        self.acc_steps[b] = 0

    @ti.kernel
    def init_system_sums(self):
        for b in range(self.B):
            a = ti.cast(0.0, ti.f64)   # sums in f64 whatever the precision
            m = ti.cast(0.0, ti.f64)
            for i in range(self.N):
                a += 0.25 * math.pi * self.diameter[b, i] ** 2
                m += self.mass[b, i]
            self.area_grains[b] = a
            self.total_mass[b] = m

    @ti.kernel
    def add_affine_profile(self, b: ti.i32, rate: ti.f64):
        """u_x += gamma_dot y (shear starts from the affine profile)."""
        for i in range(self.N):
            self.u[b, i][0] += ti.cast(rate * self.x[b, i][1], self.real)

    @ti.kernel
    def rescale_cell(self, b: ti.i32, factor: ti.f64):
        """Every length of system b times ``factor`` about the cell's centre, affinely: the
        positions and the box (velocities and spins kept; the lists rebuilt by the next
        :meth:`refresh`)."""
        for i in range(self.N):
            self.x[b, i] = self.x[b, i] * factor
        self.lx[b] = self.lx[b] * factor
        self.ly[b] = self.ly[b] * factor

    def elastic_energy(self) -> np.ndarray:
        return self.obs_partial.to_numpy()[:, :, 0].sum(axis=1)

    def running_sums(self) -> tuple[np.ndarray, np.ndarray]:
        """The per-step observables (:data:`activegran.observables.INSTANT`) summed since the
        last reset (:meth:`restart_sums`), (B, columns), and the steps summed, (B,):
        :func:`activegran.observables.interval_mean` of two readings is the mean between."""
        return self.acc.to_numpy(), self.acc_steps.to_numpy()

    def largest_overlap(self) -> np.ndarray:
        """Largest overlap delta [d] seen so far, per system."""
        return self.max_overlap.to_numpy()

    def unwrapped_positions(self) -> np.ndarray:
        """(B, N, 2) positions on the image lattice that moves with the flow (the active
        virial's): x + n_x (L_x, 0) + n_y (D, L_y), D the unwrapped Lees-Edwards offset."""
        n = self.image.to_numpy().astype(float)
        lx, ly = self.lx.to_numpy()[:, None], self.ly.to_numpy()[:, None]
        d = self.offset.to_numpy()[:, None] + self.offset_wraps.to_numpy()[:, None] * lx
        x = self.x.to_numpy()
        return np.stack([x[..., 0] + n[..., 0] * lx + n[..., 1] * d,
                         x[..., 1] + n[..., 1] * ly], axis=-1)

    def set_time_step(self, time_step: float):
        self.dt = time_step_in(time_step, self.real)
        self.time_step[None] = self.dt

    @ti.func
    def unwrapped(self, b, i, r):
        """The unwrapped position of grain i at (its possibly unwrapped) position r."""
        n = self.image[b, i]
        lx = self.lx[b]
        d = self.offset[b] + self.offset_wraps[b] * lx
        return ti.Vector([r[0] + n[0] * lx + n[1] * d, r[1] + n[1] * self.ly[b]])

    @ti.func
    def box(self, b):
        """(L_x, L_y, offset) of system b, read once for the pairs of many grains."""
        return ti.Vector([self.lx[b], self.ly[b], self.offset[b]])

    @ti.func
    def set_axis(self, b, i):
        """e_i = (cos theta_i, sin theta_i)."""
        th = self.theta[b, i]
        self.axis[b, i] = ti.cast(ti.Vector([ti.cos(th), ti.sin(th)]), self.real)
