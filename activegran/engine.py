"""The numerical core: B independent sheared systems advanced in the same launches.

Fields all carry a leading system axis ``b``.  :meth:`Engine.advance` makes
velocity-Verlet steps of every running system, each step in this order; with
``parallel = "grains"`` each numbered phase is one top-level loop of a one-step
kernel (the per-grain ones parallel over the grains of every system), with
``"systems"`` one parallel loop hands each thread whole systems, which it takes
through the phases for many steps in one launch (same numbers, bit for bit):

1. per system: locostat correction from the last step's centre-of-mass
   velocity; barostat box rate from the last step's stress; new box lengths,
   Lees-Edwards offset (rate ``gamma_dot * L_y(t)``), strain and time;
   active-force amplitude (abrupt or ramped onset)                 (SPEC 4, 4b)
2. per grain: half kick, drift, affine rescale of positions with the box;
   largest non-affine displacement since the last neighbour build   (SPEC 4, 5)
3. per system: rebuild decision from the skin criterion; reset of the cell bins
4. per grain (only systems that rebuild): Lees-Edwards wrap (position shift and
   velocity jump), then bin into the cell grid
5. per grain (only systems that rebuild): Verlet list from the 3x3 cells around
   the grain, the rows across the sheared boundary looked up at the shifted
   ``x``; sorted by partner index; tangential history carried over
6. per block of grains (sized so that the loop runs in parallel): contact forces
   from both sides of each pair (each grain writes only its own force, torque
   and history: no float atomics), active
   force, second half kick, per-block partial sums of stress, contacts,
   momentum and kinetic stress                                      (SPEC 3, 5, 6)
7. per system: totals of the partial sums in a fixed order (deterministic for
   any thread count), instantaneous observables and their running sums.

Nothing here knows about files, pictures or configs: the Simulation passes
plain numbers in.
"""


import math
from types import SimpleNamespace

import numpy as np

from . import backend
from .config import PARALLEL
from .geometry import taichi_funcs
from .observables import INSTANT

ti = backend.init()

from .contact import ContactLaw, evaluate  # noqa: E402  (needs Taichi initialised)

_Q = {name: k for k, name in enumerate(INSTANT)}
NQ = len(INSTANT)
Q = SimpleNamespace(**_Q)  # Q.sigma_xx: column of that observable
# raw partial sums per block (phase 6)
_RAW = ("s_xx", "s_xy", "s_yx", "s_yy", "contacts", "sliding", "p_x", "p_y",
        "k_xx", "k_xy", "k_yy", "k_rot")
_R = {name: k for k, name in enumerate(_RAW)}
NRAW = len(_RAW)
R = SimpleNamespace(**_R)

MODE_COMPRESS = 0  # isotropic pressure control, no shear, no activity (SPEC 4b)
MODE_SHEAR = 1     # Lees-Edwards shear, barostat on L_y, activity on (SPEC 4)

# Engine.advance in "systems" mode: at most this many steps, and grain-steps a thread, a launch
STEPS_PER_LAUNCH = 256
GRAINS_PER_LAUNCH = 2_000_000
# grains one thread steps in the time the thread hand-offs of one "grains" step cost
# (measured on a 2-core VM with B = 1: one thread in "systems" mode and two in "grains" mode
# are equally fast at N of about 6000; docs/performance.md)
HANDOFF_GRAINS = 3000


def choose_parallel(parallel: str, systems: int, particles: int, arch=None, threads=None) -> str:
    """How the threads share the work (see :meth:`Engine.advance`).

    ``"auto"``: ``"grains"`` on CUDA; on the CPU whichever keeps more threads busy by a
    simple model: in ``"systems"`` mode the B systems are dealt out in ceil(B / T) rounds to
    the T threads; in ``"grains"`` mode each thread steps B N / T grains per step but also
    waits, at each of four parallel loops, for the others to be woken, worth about
    :data:`HANDOFF_GRAINS` grains a step in all.
    """
    if parallel not in PARALLEL:
        raise ValueError(f"engine.parallel = {parallel!r}: choose one of {', '.join(PARALLEL)}")
    if parallel != "auto":
        return parallel
    if (arch or backend.current_arch()) != "cpu":
        return "grains"
    threads = threads or backend.cpu_threads()
    busy_systems = systems / -(-systems // threads)
    share = systems * particles / threads
    busy_grains = threads * share / (share + HANDOFF_GRAINS)
    return "systems" if busy_systems >= busy_grains else "grains"


def loop_chunk(iterations: int, threads: int) -> int:
    """Iterations a thread takes of a parallel grain loop: one contiguous chunk each, at least
    512 (Taichi's own CPU loop splitting, which backend.init switches off, did the same)."""
    return max(512, -(-iterations // max(1, threads)))


FLAG_NEIGHBOUR_OVERFLOW = 1
FLAG_CELL_OVERFLOW = 2


@ti.data_oriented
class Engine:
    """State and kernels for ``systems`` x ``particles`` grains.

    Parameters (plain numbers, shared by all systems): ``time_step`` [tau],
    ``law`` contact constants, ``pressure`` [P d^-1], ``skin`` [d], grid sizes.
    Per-system numbers (shear rate, active force, barostat constants, ...) are set
    with :meth:`set_system`.
    """

    def __init__(
        self,
        systems: int,
        particles: int,
        *,
        time_step: float,
        normal_stiffness: float,
        tangential_stiffness: float,
        friction: float,
        damping_ratio: float,
        pressure: float,
        skin: float,
        max_diameter: float,
        min_diameter: float,
        max_box,
        neighbour_capacity: int = 32,
        histogram_bins: int = 36,
        block_size=None,
        lever_arm="contact_point",
        parallel="auto",
    ):
        B, N = int(systems), int(particles)
        self.B, self.N = B, N
        self.parallel = choose_parallel(parallel, B, N)
        self.C = int(neighbour_capacity)
        if block_size is None:
            # a thread's share of a grain loop is at least 512 iterations (loop_chunk): keep
            # B * N / block_size >= 2048 so that the per-block loop runs in parallel, and
            # blocks as large as that allows (fewer partial sums to add in phase 7).
            if backend.current_arch() == "cpu":
                block_size = max(1, (B * N) // 2048)
            else:
                block_size = 32
        self.BS = int(block_size)
        self.NB = (N + self.BS - 1) // self.BS
        # the "grains" loops on the CPU: one chunk of grains (blocks) a thread (backend.init)
        self.threads = backend.cpu_threads() if backend.current_arch() == "cpu" else 0
        self.chunk_grains = loop_chunk(B * N, self.threads)
        self.chunk_blocks = loop_chunk(B * self.NB, self.threads)
        self.dt = float(time_step)
        self.pressure = float(pressure)
        self.skin = float(skin)
        self.cell_width_min = float(max_diameter + skin)
        # contact constants and time step live in fields: changing them needs no recompile
        self.law_constants = ti.field(ti.f64, shape=5)
        self.time_step = ti.field(ti.f64, shape=())
        # static cell grid: at most cap_x * cap_y cells per system, each with cell_cap slots
        # (rounded up to a multiple of 4 so that similar systems share compiled kernels)
        self.cap_x = 4 * ((max(1, int(max_box[0] / self.cell_width_min)) + 3) // 4)
        self.cap_y = 4 * ((max(1, int(max_box[1] / self.cell_width_min)) + 3) // 4)
        self.cells = self.cap_x * self.cap_y
        w = 1.5 * self.cell_width_min
        self.cell_cap = int(0.907 * (w + min_diameter) ** 2 / (math.pi * min_diameter**2 / 4)) + 4
        self.nbins = int(histogram_bins)
        self.nq, self.nraw = len(INSTANT), len(_RAW)
        for what, size in (("systems x particles x engine.neighbour_capacity", B * N * self.C),
                           ("systems x neighbour cells x cell slots", B * self.cells * self.cell_cap)):
            if size > 2**31 - 1:
                raise ValueError(f"{what} = {size:.3g} is above 2^31 - 1 (Taichi fields have 32-bit "
                                 f"indices): run fewer systems per batch or fewer grains")

        f64, i32 = ti.f64, ti.i32
        # per-grain state
        # what a grain's partners read sits together (one AOS record per grain: few cache lines)
        self.x = ti.Vector.field(2, f64)
        self.uh = ti.Vector.field(2, f64)      # half-step velocity
        self.up = ti.Vector.field(2, f64)      # predicted full-step velocity (damping)
        self.omegah = ti.field(f64)
        self.diameter = ti.field(f64)
        self.mass = ti.field(f64)
        ti.root.dense(ti.ij, (B, N)).place(self.x, self.uh, self.up, self.omegah,
                                          self.diameter, self.mass)
        self.u = ti.Vector.field(2, f64, shape=(B, N))        # velocity at integer steps
        self.theta = ti.field(f64, shape=(B, N))
        self.omega = ti.field(f64, shape=(B, N))
        self.force = ti.Vector.field(2, f64, shape=(B, N))    # contacts + active
        self.torque = ti.field(f64, shape=(B, N))
        self.inertia = ti.field(f64, shape=(B, N))
        self.disp = ti.Vector.field(2, f64, shape=(B, N))     # since the last neighbour build
        self.contacts = ti.field(i32, shape=(B, N))           # Z_i
        self.sliding = ti.field(i32, shape=(B, N))            # sliding contacts of i
        self.delta_z = ti.field(f64, shape=(B, N))            # 3 + zeta_i - Z_i (SPEC 6)
        # Verlet lists and tangential history, one row per grain
        self.nb = ti.field(i32, shape=(B, N, self.C))
        self.nb_n = ti.field(i32, shape=(B, N))
        self.xi = ti.field(f64, shape=(B, N, self.C))
        self.nb_new = ti.field(i32, shape=(B, N, self.C))
        # image of the partner used by each slot: r_ij = r_i - r_j - k (offset, L_y) - m (L_x, 0)
        self.nb_k = ti.field(ti.i8, shape=(B, N, self.C))
        self.nb_m = ti.field(ti.i8, shape=(B, N, self.C))
        self.nb_k_new = ti.field(ti.i8, shape=(B, N, self.C))
        self.nb_m_new = ti.field(ti.i8, shape=(B, N, self.C))
        self.xi_new = ti.field(f64, shape=(B, N, self.C))
        # cell bins
        self.cell_n = ti.field(i32, shape=(B, self.cells))
        self.cell_p = ti.field(i32, shape=(B, self.cells, self.cell_cap))
        # per-system numbers, one record per system: what a thread stepping a system writes
        # sits together, apart from the other systems' (no false sharing in "systems" mode)
        record = []

        def per_system(dtype, n=0):
            f = ti.Vector.field(n, dtype) if n else ti.field(dtype)
            record.append(f)
            return f

        # per-system parameters
        self.shear_rate = per_system(f64)
        self.force_target = per_system(f64)    # F = A P d
        self.force_now = per_system(f64)       # after the onset ramp
        self.ramp_strain = per_system(f64)     # 0: abrupt
        self.baro_coef = per_system(f64)       # 1/(K T_b) [1/(P tau)], 0: off
        self.baro_total = per_system(i32)      # 1: hold contact + kinetic stress
        self.loco_time = per_system(f64)       # 0: off
        self.mode = per_system(i32)
        self.running = per_system(i32)
        # per-system box and clocks
        self.lx = per_system(f64)
        self.ly = per_system(f64)
        self.offset = per_system(f64)          # wrapped into [-lx/2, lx/2) at builds
        self.scale = per_system(f64, 2)  # box rescale of this step
        self.strain = per_system(f64)
        self.time = per_system(f64)
        self.steps = per_system(ti.i64)
        self.area_grains = per_system(f64)
        self.total_mass = per_system(f64)
        self.loco_v = per_system(f64, 2)
        self.loco_x = per_system(f64, 2)
        self.drift = per_system(f64, 2)  # centre-of-mass excursion
        # neighbour bookkeeping
        self.need_rebuild = per_system(i32)
        self.rebuilds = per_system(ti.i64)
        self.build_strain = per_system(f64)
        self.build_lx = per_system(f64)
        self.build_ly = per_system(f64)
        self.ncx = per_system(i32)
        self.ncy = per_system(i32)
        self.flags = per_system(i32)
        self.max_overlap = per_system(f64)  # largest overlap delta [d] so far
        self.max_disp2 = per_system(f64)    # largest |disp|^2 since the build
        # reductions
        self.partial = ti.field(f64, shape=(B, self.NB, self.nraw))
        self.partial_overlap = ti.field(f64, shape=(B, self.NB))   # largest overlap per block
        self.inst = ti.field(f64, shape=(B, self.nq))
        self.acc = ti.field(f64, shape=(B, self.nq))
        self.acc_steps = per_system(ti.i64)
        ti.root.dense(ti.i, B).place(*record)
        # observation scratch (orientation histograms, elastic energy)
        self.hist_x = ti.field(i32, shape=(B, self.nbins))
        self.hist_v = ti.field(i32, shape=(B, self.nbins))
        self.obs_partial = ti.field(f64, shape=(B, self.NB, 2))
        self._geo = taichi_funcs()
        self.set_law(normal_stiffness, tangential_stiffness, friction, damping_ratio, lever_arm)
        self.time_step[None] = self.dt

    def set_law(self, normal_stiffness, tangential_stiffness, friction, damping_ratio,
                lever_arm="contact_point"):
        """Contact constants k_n, k_t, mu_p, damping ratio b (SPEC 3) and the torque lever arm:
        "contact_point" (d_i/2 - delta/2: the arms of a pair add up to |r_ij|, so angular
        momentum is conserved exactly) or "radius" (d_i/2, SPEC 3 literally)."""
        arm = {"contact_point": 1.0, "radius": 0.0}[lever_arm]
        values = (normal_stiffness, tangential_stiffness, friction, damping_ratio, arm)
        for k, v in enumerate(values):
            self.law_constants[k] = float(v)

    # ------------------------------------------------------------------ host side
    def set_box(self, b: int, lx: float, ly: float, offset: float = 0.0):
        self.lx[b], self.ly[b], self.offset[b] = lx, ly, offset

    def set_system(self, b: int, **kw):
        """Per-system numbers: shear_rate, force_target, ramp_strain, baro_coef,
        baro_total, loco_time, mode, running."""
        for key, value in kw.items():
            getattr(self, key)[b] = value

    def instant(self) -> np.ndarray:
        return self.inst.to_numpy()

    # ------------------------------------------------------------------ phases
    @ti.func
    def _each(self, phase: ti.template(), advance: ti.template()):
        """A per-grain phase (per block of grains: "forces") over every system, in parallel.
        On the CPU each thread takes one contiguous chunk (see backend.init)."""
        items = self.B * self.N
        chunk = self.chunk_grains
        if ti.static(phase == "forces"):
            items = self.B * self.NB
            chunk = self.chunk_blocks
        if ti.static(self.threads > 0):
            ti.loop_config(block_dim=1)
            for t in range(self.threads):
                lo = ti.min(t * chunk, items)
                for k in range(lo, ti.min(lo + chunk, items)):
                    self._one(phase, advance, k)
        else:
            for k in range(items):
                self._one(phase, advance, k)

    @ti.func
    def _one(self, phase: ti.template(), advance: ti.template(), k):
        if ti.static(phase == "forces"):
            self._forces(k // self.NB, k % self.NB, advance)
        elif ti.static(phase == "drift"):
            self._drift(k // self.N, k % self.N)
        elif ti.static(phase == "bin"):
            self._bin(k // self.N, k % self.N)
        else:
            self._list(k // self.N, k % self.N)

    @ti.func
    def _phase_box(self):
        """Phase 1 (per system, serial: B numbers)."""
        ti.loop_config(serialize=True)
        for b in range(self.B):
            self._box(b)

    @ti.func
    def _box(self, b):
        """Phase 1 of system b."""
        if self.running[b]:
            dt = self.time_step[None]
            rate = self.shear_rate[b]
            # locostat (SPEC 4): v_cm and the centre-of-mass excursion each shrink by
            # exp(-dt/T) a step; the excursion grows by the drift of this step, made at the
            # corrected velocity (docs/model.md)
            vcm = ti.Vector([self.inst[b, Q.velocity_cm_x], self.inst[b, Q.velocity_cm_y]])
            self.loco_v[b] = ti.Vector([0.0, 0.0])
            self.loco_x[b] = ti.Vector([0.0, 0.0])
            if self.loco_time[b] > 0.0:
                c = 1.0 - ti.exp(-dt / self.loco_time[b])
                self.loco_v[b] = c * vcm
                self.drift[b] += dt * (vcm - self.loco_v[b])
                self.loco_x[b] = c * self.drift[b]
                self.drift[b] -= self.loco_x[b]
            else:
                self.drift[b] += dt * vcm
            # barostat (SPEC 4): d ln L/dt = (s - P)/(K T_b), integrated exactly over dt
            sx, sy = 1.0, 1.0
            if self.baro_coef[b] > 0.0:
                if self.mode[b] == MODE_SHEAR:
                    s = self.inst[b, Q.sigma_yy]
                    if self.baro_total[b]:
                        s += self.inst[b, Q.kinetic_yy]
                    sy = ti.exp(self.baro_coef[b] * (s - self.pressure) * dt)
                else:
                    s = 0.5 * (self.inst[b, Q.sigma_xx] + self.inst[b, Q.sigma_yy])
                    if self.baro_total[b]:
                        s += 0.5 * (self.inst[b, Q.kinetic_xx] + self.inst[b, Q.kinetic_yy])
                    sx = ti.exp(self.baro_coef[b] * (s - self.pressure) * dt)
                    sy = sx
            self.scale[b] = ti.Vector([sx, sy])
            self.lx[b] *= sx
            self.ly[b] *= sy
            self.offset[b] *= sx
            if self.mode[b] == MODE_SHEAR:
                # not wrapped here: the stored pair images (phase 5) assume the offset
                # moves continuously between two builds; it is wrapped at the build
                self.offset[b] += rate * self.ly[b] * dt
                self.strain[b] += rate * dt
                f = self.force_target[b]
                if self.ramp_strain[b] > 0.0:
                    f *= ti.min(1.0, self.strain[b] / self.ramp_strain[b])
                self.force_now[b] = f
            else:
                self.force_now[b] = 0.0
            self.time[b] += dt
            self.steps[b] += 1

    @ti.func
    def _phase_drift(self):
        """Phase 2 (per grain): half kick, drift, affine rescale with the box (SPEC 4, 5).

        Positions are not wrapped here: between two neighbour builds a grain may leave the
        cell, and each listed pair keeps the image it had at the build (phase 5).  The
        wrap, with its Lees-Edwards velocity jump, happens at the next build (phase 4).
        """
        self._each("drift", False)

    @ti.func
    def _drift(self, b, i):
        """Phase 2 of grain i of system b."""
        if self.running[b]:
            dt = self.time_step[None]
            sc = self.scale[b]
            inv_m = 1.0 / self.mass[b, i]
            u = self.u[b, i] - self.loco_v[b] + 0.5 * dt * self.force[b, i] * inv_m
            w = self.omega[b, i] + 0.5 * dt * self.torque[b, i] / self.inertia[b, i]
            p = self.x[b, i] + dt * u - self.loco_x[b]
            # non-affine displacement since the last build (affine part: phase 3)
            na = u
            na[0] -= self.shear_rate[b] * self.x[b, i][1]
            d = self.disp[b, i] + dt * na
            self.disp[b, i] = d
            d2 = d.norm_sqr()
            if d2 > self.max_disp2[b]:
                ti.atomic_max(self.max_disp2[b], d2)
            self.x[b, i] = ti.Vector([p[0] * sc[0], p[1] * sc[1]])
            self.uh[b, i] = u
            self.up[b, i] = u + 0.5 * dt * self.force[b, i] * inv_m
            self.omegah[b, i] = w
            self.theta[b, i] += dt * w

    @ti.func
    def _phase_decide(self, force_rebuild: ti.template()):
        """Phase 3 (per system, serial): skin criterion, grid shape, bin reset."""
        ti.loop_config(serialize=True)
        for b in range(self.B):
            self._decide(b, force_rebuild)

    @ti.func
    def _decide(self, b, force_rebuild: ti.template()):
        """Phase 3 of system b."""
        self.need_rebuild[b] = 0
        if self.running[b]:
            dmax = self.max_disp2[b]
            # A pair's separation changes by at most the two non-affine displacements
            # plus the affine strain and box rescaling acting over the pair distance
            # (bounded by twice the list reach).
            reach2 = 2.0 * self.cell_width_min
            moved = (
                2.0 * ti.sqrt(dmax)
                + reach2 * ti.abs(self.strain[b] - self.build_strain[b])
                + reach2 * ti.abs(ti.log(self.lx[b] / self.build_lx[b]))
                + reach2 * ti.abs(ti.log(self.ly[b] / self.build_ly[b]))
            )
            if ti.static(force_rebuild) or moved > self.skin:
                self.need_rebuild[b] = 1
                self.max_disp2[b] = 0.0
                off = self.offset[b]
                self.offset[b] = off - self.lx[b] * ti.floor(off / self.lx[b] + 0.5)
                self.rebuilds[b] += 1
                self.build_strain[b] = self.strain[b]
                self.build_lx[b] = self.lx[b]
                self.build_ly[b] = self.ly[b]
                nx = ti.cast(self.lx[b] / self.cell_width_min, ti.i32)
                ny = ti.cast(self.ly[b] / self.cell_width_min, ti.i32)
                self.ncx[b] = ti.max(1, ti.min(self.cap_x, nx))
                self.ncy[b] = ti.max(1, ti.min(self.cap_y, ny))
                for c in range(self.ncx[b] * self.ncy[b]):
                    self.cell_n[b, c] = 0

    @ti.func
    def _cell_of(self, b, r):
        cx = ti.cast(ti.floor((r[0] / self.lx[b] + 0.5) * self.ncx[b]), ti.i32)
        cy = ti.cast(ti.floor((r[1] / self.ly[b] + 0.5) * self.ncy[b]), ti.i32)
        cx = ti.min(ti.max(cx, 0), self.ncx[b] - 1)
        cy = ti.min(ti.max(cy, 0), self.ncy[b] - 1)
        return cx, cy

    @ti.func
    def _phase_bin(self):
        """Phase 4 (per grain): cell bins (slot order is irrelevant: lists get sorted)."""
        self._each("bin", False)

    @ti.func
    def _bin(self, b, i):
        """Phase 4 of grain i of system b."""
        if self.need_rebuild[b]:
            # wrap into the cell: x shift and velocity jump across the sheared edge (SPEC 4)
            r, k = self._geo.wrap(self.x[b, i], self.lx[b], self.ly[b], self.offset[b])
            jump = ti.Vector([k * self.shear_rate[b] * self.ly[b], 0.0])
            self.x[b, i] = r
            self.u[b, i] -= jump
            self.uh[b, i] -= jump
            self.up[b, i] -= jump
            cx, cy = self._cell_of(b, r)
            c = cy * self.ncx[b] + cx
            slot = ti.atomic_add(self.cell_n[b, c], 1)
            if slot < self.cell_cap:
                self.cell_p[b, c, slot] = i
            else:
                ti.atomic_or(self.flags[b], FLAG_CELL_OVERFLOW)
            self.disp[b, i] = ti.Vector([0.0, 0.0])

    @ti.func
    def _consider(self, b, i, j):
        """Insert j into i's new list if within (d_i + d_j)/2 + skin, keeping it sorted."""
        if j != i:
            ri, rj = self.x[b, i], self.x[b, j]
            dr, k = self._geo.displacement(ri, rj, self.lx[b], self.ly[b], self.offset[b])
            reach = 0.5 * (self.diameter[b, i] + self.diameter[b, j]) + self.skin
            if dr.norm_sqr() < reach * reach:
                n = self.nb_n[b, i]
                if n < self.C:
                    m = ti.round((ri[0] - rj[0] - k * self.offset[b] - dr[0]) / self.lx[b])
                    pos = n
                    while pos > 0 and self.nb_new[b, i, pos - 1] > j:
                        self.nb_new[b, i, pos] = self.nb_new[b, i, pos - 1]
                        self.nb_k_new[b, i, pos] = self.nb_k_new[b, i, pos - 1]
                        self.nb_m_new[b, i, pos] = self.nb_m_new[b, i, pos - 1]
                        pos -= 1
                    self.nb_new[b, i, pos] = j
                    self.nb_k_new[b, i, pos] = ti.cast(k, ti.i8)
                    self.nb_m_new[b, i, pos] = ti.cast(m, ti.i8)
                    self.nb_n[b, i] = n + 1
                else:
                    ti.atomic_or(self.flags[b], FLAG_NEIGHBOUR_OVERFLOW)

    @ti.func
    def _pair(self, b, i, k, ri):
        """r_ij through the image stored in slot k (exactly -r_ji from j's side)."""
        j = self.nb[b, i, k]
        kk = ti.cast(self.nb_k[b, i, k], ti.f64)
        mm = ti.cast(self.nb_m[b, i, k], ti.f64)
        rj = self.x[b, j]
        dx = ((ri[0] - rj[0]) - kk * self.offset[b]) - mm * self.lx[b]
        dy = (ri[1] - rj[1]) - kk * self.ly[b]
        return j, ti.Vector([dx, dy]), kk

    @ti.func
    def _phase_lists(self):
        """Phase 5 (per grain): Verlet list from the cells, history carried over."""
        self._each("list", False)

    @ti.func
    def _list(self, b, i):
        """Phase 5 of grain i of system b."""
        if self.need_rebuild[b]:
            old_n = self.nb_n[b, i]
            self.nb_n[b, i] = 0
            ncx, ncy = self.ncx[b], self.ncy[b]
            lx, off = self.lx[b], self.offset[b]
            ri = self.x[b, i]
            cwx = lx / ncx
            _, cy = self._cell_of(b, ri)
            reach = self.cell_width_min
            small = ncx < 3 or ncy < 3   # small cell: every cell once (the minimum image
            rows = 3                     # picks the image); otherwise the 3 rows around i
            if small:
                rows = ncy
            for r in range(rows):
                row = r
                c_lo, c_hi = 0, ncx - 1
                if not small:
                    row = cy + r - 1
                    xq = ri[0]
                    if row < 0:  # partners at the top, seen through the image below
                        row += ncy
                        xq += off
                    elif row >= ncy:  # partners at the bottom, seen through the image above
                        row -= ncy
                        xq -= off
                    c_lo = ti.cast(ti.floor((xq - reach + 0.5 * lx) / cwx), ti.i32)
                    c_hi = ti.cast(ti.floor((xq + reach + 0.5 * lx) / cwx), ti.i32)
                for cc in range(c_lo, c_hi + 1):
                    col = cc % ncx
                    if col < 0:
                        col += ncx
                    c = row * ncx + col
                    for s in range(ti.min(self.cell_n[b, c], self.cell_cap)):
                        self._consider(b, i, self.cell_p[b, c, s])
            # carry the tangential history of pairs that stay listed (SPEC 3)
            for k in range(self.nb_n[b, i]):
                j = self.nb_new[b, i, k]
                h = 0.0
                for m in range(old_n):
                    if self.nb[b, i, m] == j:
                        h = self.xi[b, i, m]
                self.xi_new[b, i, k] = h
            for k in range(self.nb_n[b, i]):
                self.nb[b, i, k] = self.nb_new[b, i, k]
                self.nb_k[b, i, k] = self.nb_k_new[b, i, k]
                self.nb_m[b, i, k] = self.nb_m_new[b, i, k]
                self.xi[b, i, k] = self.xi_new[b, i, k]

    @ti.func
    def _law(self):
        kt = self.law_constants[1]
        compliance = 0.0
        if kt > 0.0:
            compliance = 1.0 / kt
        return ContactLaw(normal_stiffness=self.law_constants[0], tangential_stiffness=kt,
                          friction=self.law_constants[2], damping_ratio=self.law_constants[3],
                          tangential_compliance=compliance)

    @ti.func
    def _phase_forces(self, advance: ti.template()):
        """Phase 6 (per grain): forces from both sides, second half kick; then block sums.

        ``advance``: a real step (history grows by v_t dt, velocities are kicked);
        otherwise forces are only re-evaluated at the present state.
        """
        self._each("forces", advance)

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
        """Phase 6 of block blk of system b."""
        if self.running[b]:
            dt = self.time_step[None]
            rate = self.shear_rate[b]
            image_velocity = rate * self.ly[b]
            fa = self.force_now[b]
            law = self._law()
            ovl = 0.0
            acc = ti.Vector.zero(ti.f64, NRAW)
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
                for k in range(self.nb_n[b, i]):
                    j, dr, kimg = self._pair(b, i, k, ri)
                    radius_j = 0.5 * self.diameter[b, j]
                    dist2 = dr.norm_sqr()
                    touch = radius_i + radius_j
                    xi = self.xi[b, i, k]
                    if dist2 < touch * touch and dist2 > 0.0:
                        inv_dist = 1.0 / ti.sqrt(dist2)
                        dist = dist2 * inv_dist
                        n = dr * inv_dist
                        t = ti.Vector([-n[1], n[0]])
                        uj, pj, wj = self._velocities(b, j, advance)
                        # tangential increment: half-step velocities (midpoint rule);
                        # normal damping: predicted full-step velocities (VV predictor)
                        du = ui - uj
                        du[0] -= kimg * image_velocity
                        dp = pi - pj
                        dp[0] -= kimg * image_velocity
                        # lever arms to the contact point (see set_law)
                        half = 0.5 * (touch - dist) * self.law_constants[4]
                        arm_i = radius_i - half
                        arm_j = radius_j - half
                        vt = du.dot(t) - (wi * arm_i + wj * arm_j)
                        mj = self.mass[b, j]
                        m_eff = mi * mj / (mi + mj)
                        step_dt = 0.0
                        if ti.static(advance):
                            step_dt = dt
                        fn, ft, xi, sliding = evaluate(
                            law, touch - dist, dp.dot(n), vt, m_eff, xi, step_dt
                        )
                        fij = fn * n + ft * t
                        f += fij
                        tq -= arm_i * ft
                        s += ti.Vector([fij[0] * dr[0], fij[0] * dr[1],
                                        fij[1] * dr[0], fij[1] * dr[1]])
                        z += 1
                        sl += sliding
                        ovl = ti.max(ovl, touch - dist)
                        if ti.static(advance):
                            self.xi[b, i, k] = xi
                    elif xi != 0.0:  # the contact has ended: its history goes (SPEC 3)
                        self.xi[b, i, k] = 0.0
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
                w[0] -= rate * ri[1]
                contrib = ti.Vector([
                    s[0], s[1], s[2], s[3], ti.cast(z, ti.f64), ti.cast(sl, ti.f64),
                    mi * w[0], mi * w[1], mi * w[0] * w[0], mi * w[0] * w[1], mi * w[1] * w[1],
                    self.inertia[b, i] * self.omega[b, i] ** 2,
                ])
                acc += contrib
            for q in ti.static(range(NRAW)):
                self.partial[b, blk, q] = acc[q]
            self.partial_overlap[b, blk] = ovl

    @ti.func
    def _phase_totals(self):
        """Phase 7 (per system, serial): fixed-order totals -> instantaneous observables."""
        ti.loop_config(serialize=True)
        for b in range(self.B):
            self._totals(b)

    @ti.func
    def _totals(self, b):
        """Phase 7 of system b."""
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
            # contact stress s_ab = (1/2S) sum_i sum_j f_ij^a r_ij^b (SPEC 6)
            self.inst[b, Q.sigma_xx] = raw[R.s_xx] / (2 * area)
            self.inst[b, Q.sigma_xy] = raw[R.s_xy] / (2 * area)
            self.inst[b, Q.sigma_yx] = raw[R.s_yx] / (2 * area)
            self.inst[b, Q.sigma_yy] = raw[R.s_yy] / (2 * area)
            # kinetic stress (1/S) sum_i m v^a v^b with the non-affine v (SPEC 6)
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
                self.acc[b, q] += self.inst[b, q]
            self.acc_steps[b] += 1

    # ------------------------------------------------------------------ kernels
    def advance(self, steps: int = 1):
        """``steps`` velocity-Verlet steps of every running system.

        ``parallel == "systems"``: launches of up to :data:`STEPS_PER_LAUNCH` steps, whose
        one parallel loop hands each thread whole systems to step on their own (phases 1-7 of
        one system, serially, for every step): no thread hand-off between phases and one
        launch for many steps.  ``"grains"``: one launch per step, each phase a loop over
        every grain of every system.  Both give the same numbers bit for bit.
        """
        steps = int(steps)
        if self.parallel == "systems":
            # launches of at most ~0.3 s (one thread steps ~7e6 grains/s): a launch cannot
            # be interrupted, and Ctrl-C waits for it
            per_thread = -(-self.B // max(1, self.threads)) * self.N
            most = max(1, min(STEPS_PER_LAUNCH, GRAINS_PER_LAUNCH // per_thread))
            while steps > 0:
                n = min(steps, most)
                self._advance_systems(n)
                steps -= n
        else:
            for _ in range(steps):
                self._step_grains()

    def step(self):
        """One velocity-Verlet step of every running system (phases 1-7)."""
        self.advance(1)

    @ti.kernel
    def _advance_systems(self, steps: ti.i32):
        ti.loop_config(block_dim=1)   # one system a task: the threads share out the systems
        for b in range(self.B):
            for _ in range(steps):
                self._box(b)
                for i in range(self.N):
                    self._drift(b, i)
                self._decide(b, False)
                if self.need_rebuild[b]:
                    for i in range(self.N):
                        self._bin(b, i)
                    for i in range(self.N):
                        self._list(b, i)
                for blk in range(self.NB):
                    self._forces(b, blk, True)
                self._totals(b)

    @ti.kernel
    def _step_grains(self):
        self._phase_box()
        self._phase_drift()
        self._phase_decide(False)
        self._phase_bin()
        self._phase_lists()
        self._phase_forces(True)
        self._phase_totals()

    @ti.kernel
    def refresh(self):
        """Rebuild the lists and re-evaluate forces at the present state (no motion)."""
        self._phase_decide(True)
        self._phase_bin()
        self._phase_lists()
        self._phase_forces(False)
        self._phase_totals()

    @ti.kernel
    def reset_accumulators(self):
        for b, q in ti.ndrange(self.B, self.nq):
            self.acc[b, q] = 0.0
        for b in range(self.B):
            self.acc_steps[b] = 0

    @ti.kernel
    def observe(self):
        """Orientation histograms (e vs x, e vs v) and elastic energy halves (SPEC 6)."""
        bins = self.nbins
        for b, k in ti.ndrange(self.B, bins):
            self.hist_x[b, k] = 0
            self.hist_v[b, k] = 0
        for b, blk in ti.ndrange(self.B, self.NB):
            energy = 0.0
            rate = self.shear_rate[b]
            vcm = ti.Vector([self.inst[b, Q.velocity_cm_x], self.inst[b, Q.velocity_cm_y]])
            two_pi = 2.0 * math.pi
            for i in range(blk * self.BS, ti.min((blk + 1) * self.BS, self.N)):
                th = self.theta[b, i]
                a = th - two_pi * ti.floor(th / two_pi)
                kx = ti.min(ti.cast(a / two_pi * bins, ti.i32), bins - 1)
                ti.atomic_add(self.hist_x[b, kx], 1)
                v = self.u[b, i] - vcm
                v[0] -= rate * self.x[b, i][1]
                if v.norm_sqr() > 0.0:
                    e = ti.Vector([ti.cos(th), ti.sin(th)])
                    ang = ti.atan2(e[0] * v[1] - e[1] * v[0], e.dot(v))  # angle from e to v
                    kv = ti.min(ti.cast((ang + math.pi) / two_pi * bins, ti.i32), bins - 1)
                    ti.atomic_add(self.hist_v[b, kv], 1)
                # elastic energy, half of each contact from each side
                for k in range(self.nb_n[b, i]):
                    j, dr, _ = self._pair(b, i, k, self.x[b, i])
                    ov = 0.5 * (self.diameter[b, i] + self.diameter[b, j]) - dr.norm()
                    if ov > 0.0:
                        energy += 0.25 * self.law_constants[0] * ov * ov
                        energy += 0.25 * self.law_constants[1] * self.xi[b, i, k] ** 2
            self.obs_partial[b, blk, 0] = energy

    @ti.kernel
    def compute_totals(self):
        self._phase_totals()

    @ti.kernel
    def init_system_sums(self):
        for b in range(self.B):
            a = 0.0
            m = 0.0
            for i in range(self.N):
                a += 0.25 * math.pi * self.diameter[b, i] ** 2
                m += self.mass[b, i]
            self.area_grains[b] = a
            self.total_mass[b] = m

    @ti.kernel
    def add_affine_profile(self, b: ti.i32, rate: ti.f64):
        """u_x += gamma_dot y (SPEC 4: shear starts from the affine profile)."""
        for i in range(self.N):
            self.u[b, i][0] += rate * self.x[b, i][1]

    @ti.kernel
    def start_clock(self, b: ti.i32):
        self.strain[b] = 0.0
        self.time[b] = 0.0
        self.offset[b] = 0.0
        self.build_strain[b] = 0.0
        self.drift[b] = ti.Vector([0.0, 0.0])

    # ------------------------------------------------------------------ checkpoints
    def fields(self) -> dict:
        """Every Taichi field of the engine by attribute name: together, its whole state."""
        from taichi.lang.field import Field

        return {k: v for k, v in vars(self).items() if isinstance(v, Field)}

    def snapshot(self) -> dict:
        """The whole state as numpy arrays (positions ... lists, histories, partial sums):
        restoring it and stepping gives bit for bit the steps the engine would have taken."""
        return {k: f.to_numpy() for k, f in self.fields().items()}

    def restore(self, state: dict):
        """Load a :meth:`snapshot` of an engine of the same shape (same configs and batch)."""
        fields = self.fields()
        missing = sorted(set(fields) - set(state))
        if missing:
            raise ValueError(f"the checkpoint lacks engine field(s) {', '.join(missing)}")
        from taichi.lang.matrix import MatrixField

        for k, f in fields.items():
            a = np.asarray(state[k])
            shape = tuple(f.shape)
            if isinstance(f, MatrixField):   # what to_numpy gives: (..., n) or (..., n, m)
                shape += (f.n,) if f.ndim == 1 else (f.n, f.m)
            if a.shape != shape:
                raise ValueError(f"checkpoint field {k} has shape {a.shape}, the engine "
                                 f"{shape}: not a checkpoint of this batch")
            f.from_numpy(a)

    def elastic_energy(self) -> np.ndarray:
        return self.obs_partial.to_numpy()[:, :, 0].sum(axis=1)

    def largest_overlap(self) -> np.ndarray:
        """Largest overlap delta [d] seen so far, per system."""
        return self.max_overlap.to_numpy()
