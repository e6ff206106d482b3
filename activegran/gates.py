"""The gates of a "grains" launch on the CPU (:meth:`activegran.engine.Engine._advance_gated`):
the threads take every phase of a step together, one task a thread, each its even share of the
grains of every system, and wait for each other at a gate between phases, where the last to
arrive runs the per-system phases.  Many steps go in one launch, with no return to Taichi's
thread pool between phases (whose wake-ups cost a step of one launch a step about as much as
20000 grain-steps on a 2-core machine).

The phases update fields with plain stores (``x = x + v``), not ``x += v``: in this kernel
Taichi cannot see that a grain's share is private to its task, and compiles ``+=`` on a field
into an atomic (a compare-and-swap loop for a float).

The gates spin: each task needs a core of its own.  On a machine whose cores are busy with
other work, a task that loses its core holds the others at the next gate for a time slice (a
step of 1000 grains then took 6-7 ms instead of 0.03-0.07).  So where
``engine.parallel = "auto"`` chose this form, a :class:`FormWatch` times its launches against
those of the ``systems`` form (the same numbers bit for bit) and launches the faster.
"""

import collections
import os
import time

import taichi as ti

# the gate counters' slots in Gates.sync: arrivals and releases,
# each in a cache line of its own
SYNC_SPARE, SYNC_ARRIVED, SYNC_RELEASED, SYNC_SLOTS = 0, 16, 32, 48

# the fewest grains a task of a "grains" launch on the CPU takes:
# below it the gates cost more than a thread gains (docs/performance.md, "How the threads
# share the work")
GATE_SHARE = 400


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity, as a batch scheduler sets it)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):   # not on Linux
        return os.cpu_count() or 1


def gate_tasks(systems: int, particles: int, threads: int) -> int:
    """The tasks (threads) of a "grains" launch on the CPU: all ``threads``, as long as each
    takes at least :data:`GATE_SHARE` grains and has a core of its own (a spinning task
    waiting for one that has no core would wait a time slice at every gate)."""
    return max(1, min(int(threads), usable_cores(), systems * particles // GATE_SHARE))


@ti.data_oriented
class Gates:
    """The tasks, shares and gate counts of a "grains" launch on the CPU over B systems of N
    grains (NB blocks each) with ``threads`` threads.  The engine runs the phases; a gate here
    is :meth:`arrive`, then :meth:`release` by the last task to arrive (after it ran the
    per-system phases) or :meth:`wait` by the others."""

    def __init__(self, B, N, NB, threads):
        # one task a thread (at least GATE_SHARE grains each), each an even share of every
        # per-grain phase
        self.tasks = gate_tasks(B, N, threads)
        self.share_grains = -(-B * N // self.tasks)
        self.share_blocks = -(-B * NB // self.tasks)
        # for the tests of the gates: task t spins t * stagger times before each share, so that
        # a missing gate shows as a task reading what another has not written yet
        self.stagger = int(os.environ.get("ACTIVEGRAN_STAGGER", "0"))
        # the gate counts (not state: reset by each launch)
        self.sync = ti.field(ti.i32, shape=SYNC_SLOTS)
        if self.tasks > 1:   # one task a thread, or the first task spins for ever at a gate
            cfg = ti.lang.impl.current_cfg()
            if cfg.make_cpu_multithreading_loop or self.tasks > cfg.cpu_max_num_threads:
                raise RuntimeError("engine.parallel = grains needs one task a thread, but "
                                   "Taichi was not started by activegran.backend.init: start "
                                   "it there, or use engine.parallel = systems")

    @ti.func
    def reset(self):
        self.sync[SYNC_ARRIVED] = 0
        self.sync[SYNC_RELEASED] = 0

    @ti.func
    def stall(self, t):
        """Task t held back before its share (``ACTIVEGRAN_STAGGER``; nothing otherwise)."""
        if ti.static(self.stagger > 0):
            for _ in range(t * self.stagger):
                ti.atomic_add(self.sync[SYNC_SPARE], 0)

    @ti.func
    def arrive(self, passed):
        """A task arrives at its gate number ``passed`` of the launch (the same for every
        task): whether it is the last to."""
        return ti.atomic_add(self.sync[SYNC_ARRIVED], 1) == (passed + 1) * self.tasks - 1

    @ti.func
    def release(self):
        ti.atomic_add(self.sync[SYNC_RELEASED], 1)

    @ti.func
    def wait(self, passed):
        """Spin until the last task has released gate ``passed``.  Each task runs on a thread
        of its own (one task a thread, and Taichi's pool hands a thread a new task only when
        its task has ended, which none does before the last gate), so the spin cannot wait for
        a task that has not started.  The atomics are sequentially consistent: what a task
        wrote before arriving, and what the last one ran, are seen by every task after
        leaving.  Arrivals and releases are counted in two cache lines, the waiting tasks
        reading only the second."""
        while ti.atomic_or(self.sync[SYNC_RELEASED], 0) <= passed:
            pass


class FormWatch:
    """Which form an ``auto`` engine on the CPU launches: its ``grains`` launches (the gates)
    or ``systems`` launches (one thread a system, no gates).  The forms give the same numbers
    bit for bit, so switching between launches changes no result; it only follows the machine
    (the gates are fast with a core a task, and slow by a time slice a gate when other work
    takes the cores).

    It begins with the gates (auto's choice for this size), leaves them when they take
    :data:`LEAVE` times as long a step as one thread a system, and comes back as soon as they
    are faster again; each time a step is the least of the form's last :data:`KEEP` timed
    launches.  A stall only ever adds time: on a VM a launch of the gates after the second
    core has idled can wait ~16 ms for it to wake, and the least of a few launches does not
    count that; other work on the cores slows every launch, and switches the form after KEEP
    of them.  On an idle machine the forms are within LEAVE of each other (the gates 1.5-1.8x
    faster at N >= 1000, and the one thread faster for a while where a fresh shear rebuilds
    the lists often), so the noise of the machine does not flip the choice.

    The first :data:`FIRST` + 1 launches of each form (the first compiles) are probes of at
    most :data:`PROBE_STEPS` steps.  Then, after at least :data:`PROBE_EVERY` launches of the
    chosen form, and once these took at least 1/:data:`PROBE_SHARE` times what a probe of the
    other form should cost (so probes take at most that share of the time, however slow the
    other form is now), a probe times the other form again: the choice comes back when the
    machine does.  Before any switch, the form switched to is timed afresh (:data:`FIRST`
    probes): a step costs more as a shear develops, and a form's timings from the onset would
    make the other look slow.  :meth:`restart` forgets every timing (the engine calls it when
    a system's controls change).  ``steps``: the steps each form has run."""

    PROBE_EVERY = 50
    PROBE_STEPS = 32
    PROBE_SHARE = 0.02
    KEEP = 5
    FIRST = 3
    LEAVE = 2.0
    FORMS = ("grains", "systems")

    def __init__(self, clock=time.perf_counter):
        self.clock = clock
        self.compiled = set()
        self.steps = dict.fromkeys(self.FORMS, 0)
        self.restart()

    def restart(self):
        """Forget the timings: the step is a new one (a system's controls changed, as at the
        onset of shear, after a preparation whose timings say little about the shear), so both
        forms are probed again, the gates first."""
        self.timed = {f: collections.deque(maxlen=self.KEEP) for f in self.FORMS}
        self.current = self.FORMS[0]
        self.confirming = None   # the form a switch to waits for fresh timings of
        self.launches = 0    # of the chosen form since the last probe, and their seconds
        self.elapsed = 0.0

    def plan(self):
        """``(form, most)``: the form of the next launch and the most steps it should take
        (``None``: a launch as long as the form's own)."""
        for form in self.FORMS:   # first timed FIRST times (after a launch that compiles)
            if len(self.timed[form]) < self.FIRST:
                return form, self.PROBE_STEPS
        best = self.choice()
        if best != self.current and self.confirming != best:
            # before a switch, the form switched to is timed afresh: its timings may be from
            # another moment of the run (the onset, when a step was cheaper), the current
            # form's are from now
            self.confirming = best
            self.timed[best].clear()
            return best, self.PROBE_STEPS
        self.confirming = None
        if best != self.current:
            self.current, self.launches, self.elapsed = best, 0, 0.0
        other = next(f for f in self.FORMS if f != best)
        if (self.launches >= self.PROBE_EVERY
                and self.elapsed * self.PROBE_SHARE >= self.cost[other] * self.PROBE_STEPS):
            self.launches, self.elapsed = 0, 0.0
            return other, self.PROBE_STEPS
        return best, None

    @property
    def cost(self) -> dict:
        """Each form's seconds a step: the least of its last KEEP timed launches (None: none)."""
        return {f: min(t) if t else None for f, t in self.timed.items()}

    def choice(self) -> str:
        """The form to launch: the gates, unless they took :data:`LEAVE` times as long a step
        as one thread a system, or have not been faster since."""
        cost = self.cost
        gates, one = cost["grains"], cost["systems"]
        if self.current == "grains":
            return "systems" if gates > self.LEAVE * one else "grains"
        return "grains" if gates < one else "systems"

    def time(self, form, launch, steps):
        """Run ``launch(steps)`` as a launch of ``form``, timed (ti.sync, then the clock)."""
        t0 = self.clock()
        launch(steps)
        ti.sync()
        seconds = self.clock() - t0
        self.steps[form] += steps
        if form not in self.compiled:   # its compile: time the next one
            self.compiled.add(form)
            return
        if all(self.timed.values()) and form == self.current:
            self.launches += 1
            self.elapsed += seconds
        self.timed[form].append(seconds / steps)
