"""Same seed, 1 and 2 CPU threads, threads sharing out whole systems or the grains of every
system, or switching between the two from launch to launch: bit-identical trajectories (no
order-dependent float sums)."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = """
import os, sys, numpy as np
from activegran import config, gates
from activegran.simulation import Simulation
for mode in sys.argv[2:]:   # the modes of one thread count share a process (one Taichi start)
    # "step": the grains mode as CUDA runs it, one launch a step; "watch": grains and systems
    # launches in turn, as auto's FormWatch may switch between them
    cfg = config.load(overrides={"system.particles": 400, "preparation.duration": 2.0,
                                 "run.strain": 0.2, "run.transient_strain": 0.05,
                                 "flow.activity": 0.5,
                                 "engine.precision": os.environ["ACTIVEGRAN_TEST_PRECISION"],
                                 "engine.parallel": mode if mode in config.PARALLEL else "grains"})
    sim = Simulation([cfg, cfg.replace(system__seed=2),
                      cfg.replace(system__seed=3, flow__activity=1.0, flow__activity_onset="ramp",
                                  barostat__stress="total", locostat__reading="rate")])
    e = sim.engine
    if mode == "step":
        e.advance = lambda steps: [e._step_grains() for _ in range(int(steps))]
    if mode == "watch":   # the two CPU forms of auto's FormWatch taking turns, 7 steps a launch
        class Turns(gates.FormWatch):
            turn = 0

            def plan(self):
                self.turn += 1
                return self.FORMS[self.turn % 2], 7
        e.watch = Turns()
    sim.run()
    if mode == "watch":
        assert min(e.watch.steps.values()) > 1000, e.watch.steps
    assert e.parallel == ("grains" if mode in ("step", "watch") else mode)
    # every thread a gated task (one task on a machine with one core)
    assert mode == "systems" or e.tasks == min(e.threads, gates.usable_cores())
    np.savez(f"{sys.argv[1]}{mode}.npz", x=e.x.to_numpy(), u=e.u.to_numpy(), w=e.omega.to_numpy(),
             xi=e.neighbours.xi.to_numpy(), inst=e.inst.to_numpy())
"""


REFERENCE = Path(__file__).parent / "data" / "trajectory_reference.npz"
KEYS = ("x", "u", "w", "xi", "inst")


# (threads, modes, stagger): the last, the second task of each "grains" phase held back
# (ACTIVEGRAN_STAGGER), so that a phase begun before the one before has ended everywhere (a
# missing gate) changes bits
CASES = ((1, ("systems",), 0), (2, ("systems", "grains", "step", "watch"), 0),
         (2, ("grains",), 20000))


def trajectories(tmp_path, precision="float64", cases=CASES, quick="1") -> dict:
    """{(threads, mode, stagger): arrays} of the script's batch after preparation and shear,
    in the given engine.precision, compiled quick or as runs compile (ACTIVEGRAN_QUICK_COMPILE
    "1" or "0")."""
    out = {}
    for threads, modes, stagger in cases:
        stem = tmp_path / f"t{threads}s{stagger}"
        env = dict(os.environ, ACTIVEGRAN_THREADS=str(threads), ACTIVEGRAN_STAGGER=str(stagger),
                   ACTIVEGRAN_TEST_PRECISION=precision, ACTIVEGRAN_QUICK_COMPILE=quick)
        subprocess.run([sys.executable, "-c", SCRIPT, str(stem), *modes], check=True, env=env,
                       capture_output=True, timeout=600)
        for mode in modes:
            out[threads, mode, stagger] = np.load(f"{stem}{mode}.npz")
    return out


def test_one_thread_reproduces_the_stored_reference(tmp_path):
    """The stored reference of the test below, from one thread stepping whole systems: the
    part of it the fast tests run (a refactoring that changes a bit fails here first), with the
    kernels compiled as the test suite compiles them (ACTIVEGRAN_QUICK_COMPILE)."""
    arrays = trajectories(tmp_path, cases=CASES[:1])[1, "systems", 0]
    ref = np.load(REFERENCE)
    for key in KEYS:
        np.testing.assert_array_equal(ref[key], arrays[key], err_msg=key)


@pytest.mark.slow
def test_one_and_two_threads_and_both_parallel_modes_agree_bitwise(tmp_path):
    """... and agree bitwise with the stored reference: a change of the code that is meant to
    keep the physics (a refactoring, a faster kernel) keeps every bit of a batch of three
    active systems (abrupt and ramped onset, both barostat stresses, both locostat readings)
    through a preparation and ~6000 sheared steps, compiled as runs compile them (the fast
    test above compiles them quick: the same bits).  A change of the physics rewrites it:
    ``python tests/test_determinism.py`` (and says so in its commit)."""
    out = trajectories(tmp_path, quick="0")
    ref = np.load(REFERENCE)
    for case, arrays in out.items():
        for key in KEYS:
            np.testing.assert_array_equal(ref[key], arrays[key], err_msg=f"{key} {case}")


@pytest.mark.slow
def test_float32_threads_and_parallel_modes_agree_bitwise(tmp_path):
    """engine.precision = float32: the same bits for one and two threads and both parallel
    modes (against each other: float32 has no stored reference), and not those of float64."""
    out = trajectories(tmp_path, "float32", ((1, ("systems",), 0),
                                             (2, ("systems", "grains", "watch"), 0)))
    one = out[1, "systems", 0]
    for case, arrays in out.items():
        for key in KEYS:
            np.testing.assert_array_equal(one[key], arrays[key], err_msg=f"{key} {case}")
    assert one["u"].dtype == np.float32 and one["x"].dtype == np.float64
    assert not np.array_equal(np.load(REFERENCE)["x"], one["x"])


if __name__ == "__main__":   # rewrite the reference (the physics changed on purpose)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        arrays = trajectories(Path(tmp), quick="0")[1, "systems", 0]
        REFERENCE.parent.mkdir(exist_ok=True)
        np.savez_compressed(REFERENCE, **{k: arrays[k] for k in KEYS})
    print(f"wrote {REFERENCE}")


def test_auto_parallel_mode_follows_the_cost_model(monkeypatch):
    from activegran import gates
    from activegran.engine import choose_parallel

    monkeypatch.setattr(gates, "usable_cores", lambda: 16)   # whatever machine runs the test

    cpu = dict(arch="cpu", threads=2)
    assert choose_parallel("auto", 8, 1000, **cpu) == "systems"      # a batch: whole systems
    assert choose_parallel("auto", 3, 1000, **cpu) == "systems"      # every thread a system
    assert choose_parallel("auto", 1, 1000, **cpu) == "grains"       # two tasks of 500 grains
    assert choose_parallel("auto", 1, 300, **cpu) == "systems"       # 150 a task: gates cost more
    assert choose_parallel("auto", 1, 100_000, **cpu) == "grains"    # big system: both threads
    assert choose_parallel("auto", 1, 100_000, arch="cpu", threads=1) == "systems"
    assert choose_parallel("auto", 3, 1000, arch="cpu", threads=16) == "grains"  # 7 tasks > 3
    assert choose_parallel("auto", 128, 1000, arch="cuda") == "grains"
    assert choose_parallel("grains", 8, 1000, **cpu) == "grains"     # asked for: as asked
    with pytest.raises(ValueError, match="engine.parallel"):
        choose_parallel("threads", 8, 1000, **cpu)


def test_a_grains_launch_gives_each_task_enough_grains():
    from activegran.gates import GATE_SHARE, gate_tasks, usable_cores

    cores = usable_cores()
    assert gate_tasks(1, 1000, 16) == min(cores, 1000 // GATE_SHARE)  # not 16 tasks of 62
    assert gate_tasks(1, 100_000, 16) == min(cores, 16)
    assert gate_tasks(1, 100_000, cores + 4) == cores      # never more tasks than cores
    assert gate_tasks(1, 100, 2) == 1                      # never none


class _Machine:
    """A clock and two launches whose cost a step the test sets: the watch's view of a machine."""

    def __init__(self, grains, systems):
        self.now, self.cost = 0.0, {"grains": grains, "systems": systems}

    def launch(self, form):
        def run(steps):
            self.now += steps * self.cost[form]
        return run


def _watch_run(watch, machine, steps):
    """Advance as Engine.advance does with a watch (launches of at most 256 steps)."""
    while steps > 0:
        form, cap = watch.plan()
        n = min(steps, 256, cap or 256)
        watch.time(form, machine.launch(form), n)
        steps -= n


def test_the_form_watch_launches_the_faster_form_and_comes_back(monkeypatch):
    """auto's FormWatch (an engine whose auto chose the gates on the CPU): on a machine whose
    other work holds the gates up (a step 100x dearer) it launches one thread a system, with at
    most PROBE_SHARE of the time in probes of the gates; when the cores are free again it goes
    back to the gates; one stalled launch does not switch it."""
    from activegran import gates

    machine = _Machine(grains=7e-3, systems=70e-6)     # the cores busy: a gate waits a slice
    monkeypatch.setattr(gates.ti, "sync", lambda: None)
    watch = gates.FormWatch(clock=lambda: machine.now)
    _watch_run(watch, machine, 1000)                   # the first launches: compiles, probes
    assert watch.choice() == "systems"
    start = dict(watch.steps), machine.now
    _watch_run(watch, machine, 400_000)
    grains = watch.steps["grains"] - start[0]["grains"]
    assert watch.steps["systems"] - start[0]["systems"] > 390_000
    assert 0 < grains * 7e-3 <= 1.5 * gates.FormWatch.PROBE_SHARE * (machine.now - start[1])
    machine.cost["grains"] = 40e-6                     # free again: the gates are faster
    before = watch.steps["grains"]                     # (seen at the next probe of the gates)
    _watch_run(watch, machine, 1_000_000)
    assert watch.choice() == "grains"
    assert watch.steps["grains"] - before > 400_000
    machine.cost["grains"] = 5e-3                      # one launch stalled: no switch
    _watch_run(watch, machine, 256)
    machine.cost["grains"] = 40e-6
    _watch_run(watch, machine, 256)
    assert watch.choice() == "grains"
    # a new step (the onset of shear after a preparation that favoured one thread): both
    # forms are timed afresh, at once, rather than after PROBE_EVERY launches of the old choice
    machine.cost["grains"] = 7e-3
    _watch_run(watch, machine, 100_000)
    assert watch.choice() == "systems"
    machine.cost["grains"] = 40e-6
    watch.restart()
    before = watch.steps["systems"]
    _watch_run(watch, machine, 10_000)
    assert watch.choice() == "grains" and watch.steps["systems"] - before <= 4 * 32


def test_the_form_watch_times_a_form_afresh_before_it_switches_to_it(monkeypatch):
    """A step gets dearer as a shear develops: one thread timed cheap at the onset must not
    make the gates, timed later, look slow (they are confirmed against a fresh timing)."""
    from activegran import gates

    machine = _Machine(grains=30e-6, systems=20e-6)    # the onset: a cheap step
    monkeypatch.setattr(gates.ti, "sync", lambda: None)
    watch = gates.FormWatch(clock=lambda: machine.now)
    _watch_run(watch, machine, 2000)
    assert watch.choice() == "grains"
    machine.cost.update(grains=50e-6, systems=100e-6)  # developed: both dearer, gates faster
    before = watch.steps["systems"]
    _watch_run(watch, machine, 20_000)
    assert watch.choice() == "grains"
    # the probes that confirm it and one periodic probe, not launches of one thread
    assert watch.steps["systems"] - before <= 4 * gates.FormWatch.PROBE_STEPS
