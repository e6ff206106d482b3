"""Where a step's time goes: each phase of an engine step timed as a kernel of its own.

    python scripts/profile_step.py                   # B = 8 systems of N = 1000, 2 threads
    python scripts/profile_step.py -N 100000 -B 1 --threads 1
    python scripts/profile_step.py --wake            # the thread pool's hand-off, alone

The sheared state is that of ``activegran bench`` (I = 0.1, short stiff preparation, 300
sheared steps).  ``step_grains`` is one step as engine.parallel = "grains" runs it (one
launch, each phase a parallel loop over every grain), ``step_systems`` one step of a 16-step
launch as "systems" runs it (each thread steps whole systems).  Each phase (of "grains") runs
repeatedly from a snapshot of that state, as its own kernel launch; ``empty (parallel)`` and
``empty (serial)`` are kernels with one trivial loop, the launch cost to subtract.  The
phases "rebuild_decision" and "wrap_and_bin", and the list part of "lists_forces_kick", run
every step but only do work in a system that rebuilds its lists (about every 250 steps here).

``--wake`` times one parallel loop of adjustable work with 1 and 2 threads (separate processes):
on a machine whose idle cores wake slowly, the second thread joins late and short loops gain
little from it.
"""

import argparse
import json
import os
import subprocess
import sys
import time


def phases(n: int, b: int, threads: int, repeats: int) -> list[tuple[str, float]]:
    from activegran import backend

    ti = backend.init(threads=threads)
    import activegran.engine as engine_module
    from activegran.bench import bench_simulation
    from activegran.step import STEP

    @ti.data_oriented
    class Profiled(engine_module.Engine):
        @ti.kernel
        def p_empty_parallel(self):
            ti.loop_config(block_dim=1)   # one task a thread, as the grain loops
            for t in range(self.threads):
                self.flags[t % self.B] |= 0

        @ti.kernel
        def p_empty_serial(self):
            ti.loop_config(serialize=True)
            for s in range(self.B):
                self.flags[s] |= 0

        @ti.kernel
        def p_phase(self, name: ti.template()):
            for p in ti.static(STEP):
                if ti.static(p.name == name):
                    self._each(p, False, True)

    engine_module.Engine = Profiled
    sim = bench_simulation(n, b)   # the state activegran bench times
    sim.prepare()
    sim.start_shear()
    e = sim.engine
    e.advance(300)
    snap = e.snapshot()

    def timed(name):
        per = 1
        if name == "step_grains":
            f = e._step_grains
        elif name == "step_systems":   # 16 steps a launch, as Simulation.run does (or more)
            per = 16
            def f():
                e._advance_systems(per)
        elif name.startswith("empty"):
            f = getattr(e, "p_" + name)
        else:
            def f():
                e.p_phase(name)
        e.restore(snap)
        f()
        e.steps.to_numpy()
        t = time.perf_counter()
        for _ in range(max(1, repeats // per)):
            f()
        e.steps.to_numpy()
        return (time.perf_counter() - t) / (max(1, repeats // per) * per) * 1e6

    names = ["step_grains", "step_systems", "empty_parallel", "empty_serial",
             *(p.name for p in STEP)]
    return [(name, timed(name)) for name in names]


WAKE = """
import json, sys, time, taichi as ti
ti.init(arch=ti.cpu, cpu_max_num_threads=int(sys.argv[1]), offline_cache=False, log_level="error")
x = ti.field(ti.f64, shape=8000)
@ti.kernel
def k(work: ti.i32):
    for i in range(8000):
        s = x[i]
        for r in range(work):
            s = ti.sqrt(s + 1.0)
        x[i] = s
out = {}
for work in (0, 4, 16, 64):
    k(work); x.to_numpy()
    t = time.perf_counter()
    for _ in range(300):
        k(work)
    x.to_numpy()
    out[work] = (time.perf_counter() - t) / 300 * 1e6
print(json.dumps(out))
"""


def wake():
    import tempfile

    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        script = os.path.join(tmp, "wake.py")   # Taichi reads a kernel's source from its file
        with open(script, "w") as f:
            f.write(WAKE)
        for threads in (1, 2):
            res = subprocess.run([sys.executable, script, str(threads)], capture_output=True,
                                 text=True, check=True)
            rows[threads] = json.loads(res.stdout.strip().splitlines()[-1])
    print("one parallel loop of 8000 iterations, each `work` dependent square roots [us]")
    print(f"{'work':>6} {'1 thread':>10} {'2 threads':>10} {'speed-up':>9}")
    for work in rows[1]:
        print(f"{work:>6} {rows[1][work]:>10.1f} {rows[2][work]:>10.1f} "
              f"{rows[1][work] / rows[2][work]:>9.2f}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("-N", "--particles", type=int, default=1000)
    p.add_argument("-B", "--systems", type=int, default=8)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=0, help="launches per phase (0: ~1e7 grains)")
    p.add_argument("--wake", action="store_true", help="only the thread hand-off experiment")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON line")
    args = p.parse_args(argv)
    if args.wake:
        wake()
        return 0
    os.environ.pop("ACTIVEGRAN_THREADS", None)
    grains = args.particles * args.systems
    repeats = args.repeats or max(20, int(1e7 // grains))
    rows = phases(args.particles, args.systems, args.threads, repeats)
    if args.json:
        print(json.dumps(dict(particles=args.particles, systems=args.systems,
                              threads=args.threads, us=dict(rows))))
        return 0
    print(f"N = {args.particles}, B = {args.systems}, {args.threads} thread(s), {repeats} launches "
          "each; per step or launch [us]")
    for name, us in rows:
        print(f"  {name:<18} {us:>10.1f}   {us * 1e3 / grains:>7.1f} ns/grain")
    return 0


if __name__ == "__main__":
    sys.exit(main())
