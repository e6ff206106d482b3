"""The numerical core: B independent sheared systems advanced in the same launches.

An :class:`Engine` composes its parts over one :class:`~activegran.state.State` (every field
carries a leading system axis ``b``): the controls (:class:`activegran.control.Controls`), the
integrator (:class:`activegran.integrator.Integrator`), the neighbour list
(:class:`activegran.neighbours.NeighbourList`) with the cell's wraps (:mod:`activegran.cell`),
the forces (:class:`activegran.forces.Forces`), the observation
(:class:`activegran.observation.Observation`) and, for the ``grains`` form on the CPU, the
gates (:class:`activegran.gates.Gates`, with :class:`activegran.gates.FormWatch` choosing the
form).  It runs the phases of a step in the one order of :data:`activegran.step.STEP`, in
one of two forms (same numbers, bit for bit): with ``parallel = "systems"`` one parallel loop
hands each thread whole systems, which it takes through the phases for many steps in one
launch; with ``"grains"`` the threads take every phase together, each its share of the
grains of every system, on the CPU in one launch of many steps with a gate between phases
(:meth:`Engine._advance_gated`), on CUDA one launch a step, each phase one top-level loop.

Nothing here knows about files, pictures or configs: the Simulation passes plain numbers
in (:class:`EngineParameters`).  Taichi is started on first use (an Engine), not at import.
"""

import warnings
from dataclasses import dataclass

import numpy as np
import taichi as ti

from . import backend, cell
from .config import PARALLEL
from .control import Controls
from .forces import Forces
from .gates import FormWatch, Gates, gate_tasks
from .integrator import Integrator
from .neighbours import FLAG_CELL_OVERFLOW, FLAG_NEIGHBOUR_OVERFLOW, NeighbourList  # noqa: F401 (API)
from .observables import INSTANT  # noqa: F401 (API)
from .observation import Observation
from .state import MODE_COMPRESS, MODE_SHEAR, NQ, NRAW, Q, R, State, time_step_in  # noqa: F401
from .step import BLOCK, GRAIN, STEP, stages

# Engine.advance: at most this many steps, and grain-steps a thread, a launch
STEPS_PER_LAUNCH = 256
GRAINS_PER_LAUNCH = 2_000_000

HEAD, STAGES, TAIL = stages(STEP)   # the step as the gated form runs it
TOTALS = next(p for p in STEP if p.name == "totals")


def loop_chunk(iterations: int, threads: int, grains: int = 1) -> int:
    """Iterations (of ``grains`` grains each) a thread takes of a parallel loop: one contiguous
    chunk each, at least 512 grains (Taichi's own CPU loop splitting, which backend.init
    switches off, did the same)."""
    return max(-(-512 // grains), -(-iterations // max(1, threads)))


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
class Engine:
    """``systems`` x ``particles`` grains: the state (:attr:`state`; its fields, sizes and
    host-side methods read as the engine's too: ``engine.x`` is ``engine.state.x``,
    ``engine.instant()`` is :meth:`State.instant`), the parts that act on it, the kernels that
    run a step's phases (:meth:`advance`, :meth:`refresh`) and the whole-state
    :meth:`snapshot` / :meth:`restore` of checkpoints."""

    def __init__(self, systems: int, particles: int, params: EngineParameters):
        backend.ensure()   # Taichi on first use (on the arch and threads asked for before)
        B, N = int(systems), int(particles)
        self.B, self.N = B, N
        self.params = params
        self.parallel = choose_parallel(params.parallel, B, N)
        self.state = s = State(B, N, time_step=params.time_step,
                               histogram_bins=params.histogram_bins, block_size=params.block_size)
        self.neighbours = NeighbourList(
            s, capacity=params.neighbour_capacity, skin=params.skin,
            max_diameter=params.max_diameter, min_diameter=params.min_diameter,
            max_box=params.max_box)
        s.place_record()
        self.controls = Controls(s, params.pressure)
        self.integrator = Integrator(s, self.neighbours)
        self.forces = Forces(s, self.neighbours, self.integrator)
        self.observation = Observation(s, self.neighbours)
        # the "grains" loops on the CPU: one chunk of grains (blocks) a thread (backend.init)
        self.threads = backend.cpu_threads() if backend.current_arch() == "cpu" else 0
        self.chunk = {GRAIN: loop_chunk(B * N, self.threads),
                      BLOCK: loop_chunk(B * s.NB, self.threads, s.BS)}
        self.gates = Gates(B, N, s.NB, self.threads)
        s.set_law(params.normal_stiffness, params.tangential_stiffness, params.friction,
                  params.damping_ratio, params.lever_arm)
        # auto chose the gates on the CPU: launch them or one thread a system, whichever is
        # faster on the machine now (FormWatch; the same numbers either way)
        self.watch = (FormWatch() if params.parallel == "auto" and self.parallel == "grains"
                      and self.threads > 0 else None)

    def __getattr__(self, name):
        # only for names the engine itself lacks: the state's fields, sizes and methods
        state = self.__dict__.get("state")
        if state is None or name.startswith("__"):
            raise AttributeError(name)
        return getattr(state, name)

    @property
    def tasks(self) -> int:
        """The tasks (threads) of a gated ``grains`` launch."""
        return self.gates.tasks

    def advance(self, steps: int = 1):
        """``steps`` velocity-Verlet steps of every running system.

        ``parallel == "systems"``: launches of up to :data:`STEPS_PER_LAUNCH` steps, whose
        one parallel loop hands each thread whole systems to step on their own (every phase of
        one system, serially, for every step): no thread hand-off between phases and one
        launch for many steps.  ``"grains"``: on the CPU launches of as many steps, the
        threads taking each phase together (:meth:`_advance_gated`); on CUDA one launch a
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
                      "grains": self.gates.share_grains}
        most = {f: max(1, min(STEPS_PER_LAUNCH, GRAINS_PER_LAUNCH // p))
                for f, p in per_thread.items()}
        launches = {"systems": self._advance_systems, "grains": self._advance_gated}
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
        """Per-system numbers: shear_rate, force_target, ramp_strain, baro_coef,
        baro_total, loco_time, mode, running. A passive system's axes are not turned (its
        angles are): switching its activity on sets them from the angles.  A watch times both
        forms afresh (the step changed)."""
        switched_on = kw.get("force_target", 0.0) != 0.0 and self.state.force_target[b] == 0.0
        for key, value in kw.items():
            getattr(self.state, key)[b] = value
        if switched_on:
            self.set_axes(b)
        if self.watch is not None:
            self.watch.restart()

    def observe(self):
        """Orientation histograms and elastic energy halves (:meth:`Observation.observe`)."""
        self.observation.observe()

    # ------------------------------------------------------------------ the step's phases
    @ti.func
    def _system_phase(self, p: ti.template(), b, rebuild: ti.template()):
        """Per-system phase ``p`` of system b (``rebuild``: the lists rebuilt whatever the
        skin)."""
        if ti.static(p.name == "controls"):
            self.controls.controls(b)
        elif ti.static(p.name == "rebuild_decision"):
            cell.decide(self.state, self.neighbours, b, rebuild)
        elif ti.static(p.name == "totals"):
            self.observation.totals(b)
        else:
            ti.static_assert(False, f"no per-system phase {p.name}")

    @ti.func
    def _item_phase(self, p: ti.template(), b, k, advance: ti.template()):
        """Per-grain phase ``p`` of grain k of system b, or per-block phase of its block k
        (``advance``: a real step, not the forces at the present state)."""
        if ti.static(p.name == "kick_drift"):
            self.integrator.kick_drift(b, k)
        elif ti.static(p.name == "wrap_and_bin"):
            cell.bin_grain(self.state, self.neighbours, b, k)
        elif ti.static(p.name == "lists_forces_kick"):
            self.forces.block(b, k, advance)
        else:
            ti.static_assert(False, f"no per-grain phase {p.name}")

    @ti.func
    def _in_system(self, p: ti.template(), b):
        """Phase ``p`` of a real step on the whole of system b, by one thread (the forces
        each pair once: :meth:`Forces.system`)."""
        if ti.static(p.serial):
            self._system_phase(p, b, False)
        elif ti.static(p.name == "lists_forces_kick"):
            self.forces.system(b)
        elif ti.static(p.over == GRAIN):
            if ti.static(not p.rebuild_only) or self.neighbours.need_rebuild[b]:
                for i in range(self.N):
                    self._item_phase(p, b, i, True)
        else:
            for blk in range(self.state.NB):
                self._item_phase(p, b, blk, True)

    @ti.func
    def _chunk(self, p: ti.template(), advance: ti.template(), t, size: ti.template()):
        """Items ``t * size`` on (``size`` of them, cut at the end) of per-grain (per-block)
        phase ``p`` over every system."""
        per = ti.static(self.N if p.over == GRAIN else self.state.NB)
        items = ti.static(self.B * per)
        lo = ti.min(t * size, items)
        for k in range(lo, ti.min(lo + size, items)):
            self._item_phase(p, k // per, k % per, advance)

    @ti.func
    def _each(self, p: ti.template(), rebuild: ti.template(), advance: ti.template()):
        """Phase ``p`` over every system as one top-level loop: a per-system phase serially
        (B numbers), a per-grain one in parallel (on the CPU one contiguous chunk a thread:
        backend.init)."""
        if ti.static(p.serial):
            ti.loop_config(serialize=True)
            for b in range(self.B):
                self._system_phase(p, b, rebuild)
        elif ti.static(self.threads > 0):
            ti.loop_config(block_dim=1)
            for t in range(self.threads):
                self._chunk(p, advance, t, self.chunk[p.over])
        else:
            per = ti.static(self.N if p.over == GRAIN else self.state.NB)
            for k in range(self.B * per):
                self._item_phase(p, k // per, k % per, advance)

    @ti.func
    def _gate(self, passed, serial: ti.template()):
        """Wait until every task of the launch has arrived here; the last to arrive first runs
        the per-system phases ``serial`` on every system (each phase on every system before
        the next, so that each reads the last one's results from memory), then lets them all
        go.  ``passed``: the gates this task has passed in the launch (the same for every
        task), returned plus one."""
        if self.gates.arrive(passed):
            for p in ti.static(serial):
                for b in range(self.B):
                    self._system_phase(p, b, False)
            self.gates.release()
        else:
            self.gates.wait(passed)
        return passed + 1

    @ti.kernel
    def _advance_systems(self, steps: ti.i32):
        """``steps`` steps, each thread stepping whole systems through every phase."""
        ti.loop_config(block_dim=1)   # one system a task: the threads share out the systems
        for b in range(self.B):
            for _ in range(steps):
                for p in ti.static(STEP):
                    self._in_system(p, b)

    @ti.kernel
    def _advance_gated(self, steps: ti.i32):
        """``steps`` steps of every system in one launch on the CPU, the threads together on
        every phase: one task a thread, each taking its share of the grains of a per-grain
        phase, and a gate between per-grain phases, where the last task to arrive runs the
        per-system phases between them (:func:`activegran.step.stages`; the end of a step and
        the beginning of the next at one gate).  A phase that works only where lists are
        rebuilt, and its gate, are skipped in a step where no system rebuilds.  No return to
        Taichi's thread pool between phases (its hand-offs cost a step of one launch a step
        about as much as 20000 grain-steps)."""
        self.gates.reset()
        for p in ti.static(HEAD):
            self._each(p, False, True)
        ti.loop_config(block_dim=1)
        for t in range(self.gates.tasks):
            passed = 0
            for s in range(steps):
                for stage in ti.static(STAGES):
                    size = ti.static(self.gates.share_grains if stage.phase.over == GRAIN
                                     else self.gates.share_blocks)
                    if ti.static(stage.phase.rebuild_only):
                        if self.neighbours.any_rebuild():   # the same answer on every task
                            self.gates.stall(t)
                            self._chunk(stage.phase, True, t, size)
                            passed = self._gate(passed, stage.after)
                    else:
                        self.gates.stall(t)
                        self._chunk(stage.phase, True, t, size)
                        if ti.static(not stage.last):
                            passed = self._gate(passed, stage.after)
                        elif s < steps - 1:
                            passed = self._gate(passed, TAIL + HEAD)
        for p in ti.static(TAIL):
            self._each(p, False, True)

    @ti.kernel
    def _step_grains(self):
        """One step, each phase one loop over every system (the ``grains`` form on CUDA)."""
        for p in ti.static(STEP):
            self._each(p, False, True)

    @ti.kernel
    def refresh(self):
        """Rebuild the lists and re-evaluate forces at the present state: the step's phases
        that do not move anything, the lists rebuilt whatever the skin; the body axes from the
        angles first (call it after setting theta from outside)."""
        for b, i in ti.ndrange(self.B, self.N):
            self.state.set_axis(b, i)
        for p in ti.static(STEP):
            if ti.static(not p.moves):
                self._each(p, True, False)

    @ti.kernel
    def compute_totals(self):
        self._each(TOTALS, False, False)

    @ti.kernel
    def set_axes(self, b: ti.i32):
        """The body axes of system b from its angles."""
        for i in range(self.N):
            self.state.set_axis(b, i)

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
    def fields(self) -> dict:
        """The fields of the state and of the neighbour list by attribute name: together, the
        engine's whole state (what a checkpoint holds: :data:`activegran.checkpoint.ENGINE_FIELDS`).
        The parts' scratch (the gate counts, the once traversal's stress sums) is rewritten
        before it is read."""
        return {**self.state.fields(), **self.neighbours.fields()}

    def renew(self, params: EngineParameters):
        """Back to the state of a new Engine of this shape (:func:`activegran.pool.shape`)
        made with ``params``: every field zero, as Taichi makes them, the contact law and time
        step of ``params`` (they live in fields), the mirrors and the watch afresh."""
        with warnings.catch_warnings():   # Taichi warns of unrolling many fields' loops
            warnings.filterwarnings("ignore", "You are unrolling", SyntaxWarning)
            self._zero_state(tuple(self.fields().values()))   # one kernel, not one a field
        self.neighbours.forget_mirrors()
        self.params = params
        self.state.set_law(params.normal_stiffness, params.tangential_stiffness, params.friction,
                           params.damping_ratio, params.lever_arm)
        self.state.set_time_step(params.time_step)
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
