"""The numerical core: B independent sheared systems advanced in the same launches.

Fields all carry a leading system axis ``b``.  :meth:`Engine.advance` makes
velocity-Verlet steps of every running system, each step in this order, in one of two ways
(same numbers, bit for bit): with ``parallel = "systems"`` one parallel loop hands each thread
whole systems, which it takes through the phases for many steps in one launch; with
``"grains"`` the threads take every phase together, each its share of the grains of every
system, on the CPU in one launch of many steps with a gate between phases
(:meth:`Engine._advance_together`), on CUDA one launch a step, each numbered phase one
top-level loop:

1. per system (:meth:`Engine._box`, rules in :mod:`activegran.control`): locostat
   correction from the last step's centre-of-mass velocity; barostat box rate from the
   last step's stress; new box lengths, Lees-Edwards offset (rate ``gamma_dot * L_y(t)``),
   strain and time; active-force amplitude (abrupt or ramped onset)
2. per grain (:meth:`Engine._drift`): half kick, drift, affine rescale of positions with
   the box; non-affine displacement since the last neighbour build
3. per system (:meth:`NeighbourList.decide`): rebuild decision from the skin criterion
4. per grain, systems that rebuild (:meth:`NeighbourList.bin`): Lees-Edwards wrap
   (position shift and velocity jump), then the cell grid
5. and 6. per block of grains (:meth:`Engine._forces`, the law in :mod:`activegran.contact`):
   in systems that rebuild, the Verlet lists with their stored images, tangential history
   carried over (:meth:`NeighbourList.build`); then contact forces (each pair as its lower
   grain sees it: once, by one thread, in ``systems``; from both sides in ``grains``, each
   grain writing only its own force, torque and history: no float atomics), active force,
   second half kick, per-block partial sums of stress, contacts, momentum and kinetic stress
7. per system (:meth:`Engine._totals`): totals of the partial sums in a fixed order
   (deterministic for any thread count), instantaneous observables and their running sums.

Nothing here knows about files, pictures or configs: the Simulation passes plain numbers
in (:class:`EngineParameters`).  Taichi is started on first use (an Engine), not at import.
"""

import math
import warnings
from dataclasses import dataclass

import numpy as np
import taichi as ti

from . import backend, cell
from .config import PARALLEL
from .contact import elastic_energy_half, law_from
from .gates import SYNC_ARRIVED, SYNC_RELEASED, FormWatch, gate_tasks
from .neighbours import FLAG_CELL_OVERFLOW, FLAG_NEIGHBOUR_OVERFLOW  # noqa: F401 (API)
from .observables import INSTANT  # noqa: F401 (API)
from .phases import MODE_COMPRESS, MODE_SHEAR, NQ, NRAW, Phases, Q, R, loop_chunk, time_step_in  # noqa: F401

# Engine.advance: at most this many steps, and grain-steps a thread, a launch
STEPS_PER_LAUNCH = 256
GRAINS_PER_LAUNCH = 2_000_000


@dataclass(frozen=True)
class EngineParameters:
    """What an Engine needs to know, shared by its systems (per-system numbers, such as the
    shear rate or the active force, are set with :meth:`Engine.set_system`).

    time_step [tau]; normal_stiffness, tangential_stiffness [P]; friction (Coulomb mu_p);
    damping_ratio (b = beta/w0); pressure [P]; skin [d]; max_diameter, min_diameter [d];
    max_box (largest L_x, L_y [d], sizes the cell grid); neighbour_capacity (slots a grain);
    histogram_bins (orientation histograms); block_size (grains a force block, None: by
    batch); lever_arm ("contact_point" or "radius"); parallel ("auto", "systems", "grains").
    """

    time_step: float
    normal_stiffness: float
    tangential_stiffness: float
    friction: float
    damping_ratio: float
    pressure: float
    skin: float
    max_diameter: float
    min_diameter: float
    max_box: tuple
    neighbour_capacity: int = 32
    histogram_bins: int = 36
    block_size: int | None = None
    lever_arm: str = "contact_point"
    parallel: str = "auto"


def choose_parallel(parallel: str, systems: int, particles: int, arch=None, threads=None) -> str:
    """How the threads share the work (see :meth:`Engine.advance`).

    ``"auto"``: ``"grains"`` on CUDA.  On the CPU ``"systems"`` when there are at least as
    many systems as threads (each thread steps whole systems, no gates); with fewer systems,
    ``"grains"`` where it keeps more threads busy than the systems would (its tasks,
    :func:`~activegran.gates.gate_tasks`, each take at least ``GATE_SHARE`` grains), else
    ``"systems"``.
    """
    if parallel not in PARALLEL:
        raise ValueError(f"engine.parallel = {parallel!r}: choose one of {', '.join(PARALLEL)}")
    if parallel != "auto":
        return parallel
    if (arch or backend.current_arch()) != "cpu":
        return "grains"
    threads = threads or backend.cpu_threads()
    if systems >= threads:
        return "systems"
    return "grains" if gate_tasks(systems, particles, threads) > systems else "systems"


def load(field, array):
    """Copy a numpy array into a Taichi field, converted to the field's type first (a float32
    field would otherwise be filled by a kernel compiled for float64 input, which Taichi warns
    about at each copy)."""
    from taichi.lang.util import to_numpy_type

    field.from_numpy(np.asarray(array, dtype=to_numpy_type(field.dtype), order="C"))


def array_shape(field) -> tuple:
    """The shape of ``field.to_numpy()``: the field's, then (n,) or (n, m) for a vector or
    matrix field."""
    from taichi.lang.matrix import MatrixField

    shape = tuple(field.shape)
    if isinstance(field, MatrixField):
        shape += (field.n,) if field.ndim == 1 else (field.n, field.m)
    return shape


@ti.data_oriented
class Engine(Phases):
    """``systems`` x ``particles`` grains: the state and phases of :class:`Phases`, the
    kernels that run them (:meth:`advance`, :meth:`refresh`, :meth:`observe`) and the
    whole-state :meth:`snapshot` / :meth:`restore` of checkpoints."""

    def __init__(self, systems: int, particles: int, params: EngineParameters):
        backend.ensure()   # Taichi on first use (on the arch and threads asked for before)
        self.parallel = choose_parallel(params.parallel, int(systems), int(particles))
        super().__init__(systems, particles, params)
        # auto chose the gates on the CPU: launch them or one thread a system, whichever is
        # faster on the machine now (FormWatch; the same numbers either way)
        self.watch = (FormWatch() if params.parallel == "auto" and self.parallel == "grains"
                      and self.threads > 0 else None)

    def advance(self, steps: int = 1):
        """``steps`` velocity-Verlet steps of every running system.

        ``parallel == "systems"``: launches of up to :data:`STEPS_PER_LAUNCH` steps, whose
        one parallel loop hands each thread whole systems to step on their own (every phase of
        one system, serially, for every step): no thread hand-off between phases and one
        launch for many steps.  ``"grains"``: on the CPU launches of as many steps, the
        threads taking each phase together (:meth:`_advance_together`); on CUDA one launch a
        step, each phase a loop over every grain of every system.  All give the same numbers
        bit for bit, so where ``auto`` chose ``grains`` on the CPU, :attr:`watch` launches
        whichever of the two CPU forms is faster on the machine now.
        """
        steps = int(steps)
        if self.parallel == "grains" and self.threads == 0:   # CUDA: a launch a step
            for _ in range(steps):
                self._step_grains()
            return
        # launches of at most ~0.3 s (one thread steps ~7e6 grains/s): a launch cannot be
        # interrupted, and Ctrl-C waits for it
        per_thread = {"systems": -(-self.B // max(1, self.threads)) * self.N,
                      "grains": self.share_grains}
        most = {f: max(1, min(STEPS_PER_LAUNCH, GRAINS_PER_LAUNCH // p))
                for f, p in per_thread.items()}
        launches = {"systems": self._advance_systems, "grains": self._advance_together}
        while steps > 0:
            form, cap = (self.watch.plan() if self.watch is not None
                         else (self.parallel, None))
            n = min(steps, most[form], cap or most[form])
            if self.watch is not None:
                self.watch.time(form, launches[form], n)
            else:
                launches[form](n)
            steps -= n

    def step(self):
        """One velocity-Verlet step of every running system."""
        self.advance(1)

    def set_system(self, b: int, **kw):
        """:meth:`Phases.set_system`; a watch times both forms afresh (the step changed)."""
        super().set_system(b, **kw)
        if self.watch is not None:
            self.watch.restart()

    @ti.kernel
    def _advance_systems(self, steps: ti.i32):
        ti.loop_config(block_dim=1)   # one system a task: the threads share out the systems
        for b in range(self.B):
            for _ in range(steps):
                self._box(b)
                for i in range(self.N):
                    self._drift(b, i)
                cell.decide(self, b, False)
                if self.neighbours.need_rebuild[b]:
                    for i in range(self.N):
                        cell.bin_grain(self, b, i)
                self._forces_once(b)
                self._totals(b)

    @ti.kernel
    def _advance_together(self, steps: ti.i32):
        """``steps`` steps of every system in one launch on the CPU, the threads together on
        every phase: one task a thread, each taking its share of the grains of a per-grain
        phase, and a gate between phases (:meth:`~activegran.gates.Gates._gate`), where the
        last task to arrive runs the per-system phases.  Two gates a step (three in a
        rebuild), and no return to Taichi's thread pool between phases (its hand-offs cost a
        step of one launch a step about as much as 20000 grain-steps).  The phases' order is that of
        :meth:`_advance_systems`: box, [drift, decide, bin, forces, totals, box] per step, the
        totals and box of consecutive steps run together."""
        self.sync[SYNC_ARRIVED] = 0
        self.sync[SYNC_RELEASED] = 0
        self._phase_box()
        ti.loop_config(block_dim=1)
        for t in range(self.tasks):
            passed = 0
            for s in range(steps):
                self._share("drift", True, t)
                passed = self._gate(passed, "decide")
                if self._any_rebuild():   # the same answer on every task
                    self._share("bin", False, t)
                    passed = self._gate(passed, "")
                self._share("forces", True, t)
                if s < steps - 1:
                    passed = self._gate(passed, "box")
        self._phase_totals()

    @ti.kernel
    def _step_grains(self):
        self._phase_box()
        self._phase_drift()
        self._phase_decide(False)
        self._phase_bin()
        self._phase_forces(True)
        self._phase_totals()

    @ti.kernel
    def refresh(self):
        """Rebuild the lists and re-evaluate forces at the present state (no motion); the
        body axes from the angles (call it after setting theta from outside)."""
        self._set_axes()
        self._phase_decide(True)
        self._phase_bin()
        self._phase_forces(False)
        self._phase_totals()

    @ti.kernel
    def compute_totals(self):
        self._phase_totals()

    @ti.kernel
    def reset_accumulators(self):
        for b, q in ti.ndrange(self.B, self.nq):
            self.acc[b, q] = 0.0
        for b in range(self.B):
            self.acc_steps[b] = 0

    @ti.kernel
    def observe(self):
        """Orientation histograms (e vs x, e vs v) and elastic energy halves."""
        bins = self.nbins
        for b, k in ti.ndrange(self.B, bins):
            self.hist_x[b, k] = 0
            self.hist_v[b, k] = 0
        for b, blk in ti.ndrange(self.B, self.NB):
            energy = ti.cast(0.0, ti.f64)   # sums in f64 whatever the precision
            rate = self.shear_rate[b]
            law = law_from(self.law_constants)
            box = self.neighbours.box(b)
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
                for k in range(self.neighbours.nb_n[b, i]):
                    j, dr, _ = self.neighbours.pair(b, i, k, self.x[b, i], box)
                    ov = 0.5 * (self.diameter[b, i] + self.diameter[b, j]) - dr.norm()
                    if ov > 0.0:
                        energy += elastic_energy_half(law, ov, self.neighbours.xi[b, i, k])
            self.obs_partial[b, blk, 0] = energy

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

    @ti.kernel
    def start_clock(self, b: ti.i32):
        self.strain[b] = 0.0
        self.time[b] = 0.0
        self.offset[b] = 0.0
        self.offset_wraps[b] = 0
        self.neighbours.build_strain[b] = 0.0
        self.drift[b] = ti.Vector([0.0, 0.0])
        for i in range(self.N):   # unwrapped positions from here (the active virial)
            self.image[b, i] = ti.Vector([0, 0])
            self.x_start[b, i] = self.x[b, i]

    # ------------------------------------------------------------------ checkpoints
    SCRATCH = ("sync", "pair_stress")   # not state: rewritten before they are read

    def fields(self) -> dict:
        """Every Taichi field of the engine and its neighbour list by attribute name:
        together, its whole state (names as before the neighbour list had its own class, so
        older checkpoints restore)."""
        from taichi.lang.field import Field

        own = {k: v for k, v in vars(self).items()
               if isinstance(v, Field) and k not in self.SCRATCH}
        return {**own, **self.neighbours.fields()}

    def renew(self, params: EngineParameters):
        """Back to the state of a new Engine of this shape (:func:`activegran.pool.shape`)
        made with ``params``: every field zero, as Taichi makes them, the contact law and time
        step of ``params`` (they live in fields), the mirrors and the watch afresh."""
        with warnings.catch_warnings():   # Taichi warns of unrolling many fields' loops
            warnings.filterwarnings("ignore", "You are unrolling", SyntaxWarning)
            self._zero_state(tuple(self.fields().values()))   # one kernel, not one a field
        self.neighbours.forget_mirrors()
        self.params = params
        self.set_law(params.normal_stiffness, params.tangential_stiffness, params.friction,
                     params.damping_ratio, params.lever_arm)
        self.dt = time_step_in(params.time_step, self.real)
        self.time_step[None] = self.dt
        if self.watch is not None:
            self.watch.restart()

    @ti.kernel
    def _zero_state(self, fields: ti.template()):
        for f in ti.static(fields):
            for i in ti.grouped(f):
                f[i] = ti.cast(ti.zero(f[i]), f.dtype)   # (zero of an i8 field is an i32)

    def snapshot(self) -> dict:
        """The whole state as numpy arrays (positions ... lists, histories, partial sums):
        restoring it and stepping gives bit for bit the steps the engine would have taken."""
        return {k: f.to_numpy() for k, f in self.fields().items()}

    def restore(self, state: dict):
        """Load a :meth:`snapshot` of an engine of the same shape (same configs and batch)."""
        fields = self.fields()
        missing = sorted(set(fields) - set(state))
        if missing:
            raise ValueError(f"the checkpoint lacks engine field(s) {', '.join(missing)}: "
                             "it was written by an earlier activegran, before they were "
                             "added; resume it with that version, or rerun the run")
        for k, f in fields.items():
            a = np.asarray(state[k])
            shape = array_shape(f)
            if a.shape != shape:
                raise ValueError(f"checkpoint field {k} has shape {a.shape}, the engine "
                                 f"{shape}: not a checkpoint of this batch")
            load(f, a)
        self.neighbours.forget_mirrors()

    def elastic_energy(self) -> np.ndarray:
        return self.obs_partial.to_numpy()[:, :, 0].sum(axis=1)

    def running_sums(self) -> tuple[np.ndarray, np.ndarray]:
        """The per-step observables (:data:`activegran.observables.INSTANT`) summed since the
        last reset, (B, columns), and the steps summed, (B,):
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
