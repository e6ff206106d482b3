"""``activegran bench``: particle-steps per second of the full step, JSON lines out.

Each case builds a Simulation, compresses a loose lattice quickly to a dense
packing (short, stiff preparation, the same for every case: the timing is of
the sheared state at I = 0.1 just after the onset, not of the preparation),
starts shear, runs a warm-up and then times ``Engine.advance`` alone.  First-call
compile time is reported separately (``compile_s``: the first call of the step
kernel, JIT or offline-cache load; ``setup_s``: building the initial packings in
numpy, the fields and the first force evaluation).  ``--workers`` cases run
several single-threaded processes at once over one timed window (a sweep).
"""

from __future__ import annotations

import json
import sys
import time

from .config import PARALLEL

# the short, stiff preparation of every bench case (and of scripts/profile_step.py,
# scripts/compare_lammps.py): a loose lattice compressed quickly to a dense packing
PREPARATION = {"preparation.area_fraction": 0.5, "preparation.duration": 1.0,
               "preparation.relaxation_time": 0.1}


def bench_simulation(n, b, arch="cpu", threads=0, parallel="auto", precision=None):
    """The Simulation of a bench case: B systems of N grains (seeds 1..B), I = 0.1, the bench
    preparation, initial packings on jittered lattices (fast to set up; random sequential
    addition where there are too few grains for a lattice at this area fraction);
    ``parallel``: engine.parallel; ``precision``: engine.precision (None: the one Taichi runs
    in)."""
    from . import backend, preparation
    from .config import load
    from .simulation import Simulation

    cfg = load(overrides={
        "system.particles": n, "engine.arch": arch, "engine.threads": threads,
        "engine.parallel": parallel,
        "engine.precision": precision or backend.current_precision(),
        "flow.inertial_number": 0.1, **PREPARATION,
    })
    configs = [cfg.replace(system__seed=k + 1) for k in range(b)]
    limit, preparation.RSA_LIMIT = preparation.RSA_LIMIT, 0
    try:
        return Simulation(configs)
    except RuntimeError:   # too few grains for a lattice at this area fraction
        preparation.RSA_LIMIT = limit
        return Simulation(configs)
    finally:
        preparation.RSA_LIMIT = limit


def launched(engine) -> dict:
    """The steps an engine has launched in each form: its watch's count where ``auto`` times
    the two CPU forms (:class:`activegran.gates.FormWatch`), else all its steps in its mode."""
    if engine.watch is not None:
        return dict(engine.watch.steps)
    return {engine.parallel: int(engine.steps.to_numpy().max())}


def _case(n, b, steps, arch, threads, parallel="auto", barrier=None):
    t0 = time.perf_counter()
    sim = bench_simulation(n, b, arch, threads, parallel)
    setup_s = time.perf_counter() - t0  # initial packings (numpy) + fields + refresh JIT
    e = sim.engine
    t0 = time.perf_counter()
    e.advance(1)
    e.steps.to_numpy()
    compile_s = time.perf_counter() - t0  # first call of the step kernel: JIT (or cache load)
    sim.prepare()
    sim.start_shear()
    e.advance(50)
    e.steps.to_numpy()
    if steps <= 0:  # aim at about 3 s of timing
        t = time.perf_counter()
        e.advance(20)
        e.steps.to_numpy()
        per = (time.perf_counter() - t) / 20
        steps = max(20, int(3.0 / max(per, 1e-7)))
    if barrier is not None:   # concurrent workers: time the same window
        barrier.wait()
    r0 = e.neighbours.rebuilds.to_numpy().sum()
    forms0 = launched(e)
    t = time.perf_counter()
    e.advance(steps)   # as Simulation.run advances between two observations
    e.steps.to_numpy()
    wall = time.perf_counter() - t
    forms = {f: n - forms0[f] for f, n in launched(e).items()}
    from .engine import Q

    inst = e.instant()
    return dict(
        particles=n, systems=b, arch=arch, threads=threads or "all", parallel=e.parallel,
        forms=forms,
        precision=sim.configs[0].engine.precision,
        steps=steps, seconds=round(wall, 4),
        particle_steps_per_s=round(n * b * steps / wall, 1),
        rebuilds_per_step=round(float(e.neighbours.rebuilds.to_numpy().sum() - r0) / (b * steps), 4),
        compile_s=round(compile_s, 3), setup_s=round(setup_s, 3),
        # the state timed (the same preparation for every case): contacts cost most
        coordination=round(float(inst[:, Q.coordination].mean()), 4),
        area_fraction=round(float(inst[:, Q.area_fraction].mean()), 4),
    )


def _worker(n, b, steps, arch, parallel, precision, barrier, queue):
    """One of ``--workers`` concurrent single-threaded processes (what a sweep runs)."""
    from . import backend

    try:
        backend.init(arch=arch, threads=1, precision=precision)
        queue.put(_case(n, b, steps, arch, 1, parallel, barrier))
    except BaseException as exc:   # noqa: BLE001 - reported by the parent
        barrier.abort()
        queue.put(f"{type(exc).__name__}: {exc}")


def _concurrent(n, b, steps, arch, workers, parallel="auto", precision="float64") -> dict:
    """``workers`` processes of one thread, each with B systems, timed over the same window:
    the throughput of a sweep's local executor (one single-threaded worker per core)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(workers), ctx.Queue()
    procs = [ctx.Process(target=_worker,
                         args=(n, b, steps, arch, parallel, precision, barrier, queue))
             for _ in range(workers)]
    for p in procs:
        p.start()
    import queue as queue_module

    results = []
    while len(results) < workers:
        try:
            results.append(queue.get(timeout=2.0))
        except queue_module.Empty:
            dead = [p for p in procs if p.exitcode not in (None, 0)]
            if dead:   # killed (out of memory, a signal) before it could report
                for p in procs:
                    p.kill()
                raise RuntimeError(f"a bench worker died (exit code {dead[0].exitcode})") from None
    for p in procs:
        p.join()
    failed = [r for r in results if isinstance(r, str)]
    if failed:
        raise RuntimeError(f"a bench worker failed: {failed[0]}")
    row = dict(results[0])
    row.update(threads=1, workers=workers,
               particle_steps_per_s=round(sum(r["particle_steps_per_s"] for r in results), 1),
               per_worker=[r["particle_steps_per_s"] for r in results],
               seconds=max(r["seconds"] for r in results))
    return row


def main(args) -> int:
    from . import backend

    try:
        thread_counts = [int(t) for t in str(args.threads).split(",") if t.strip()]
        sizes = [int(n) for n in args.sizes.split(",") if n.strip()]
        batches = [int(b) for b in args.batches.split(",") if b.strip()]
        worker_counts = [int(w) for w in str(args.workers).split(",") if w.strip()]
    except ValueError:
        raise ValueError("--threads, --sizes, --batches and --workers are comma-separated "
                         "integers, e.g. --threads 1,2 --sizes 1000,10000 --batches 8,32") from None
    modes = [m.strip() for m in str(args.parallel).split(",") if m.strip()]
    if not modes or any(m not in PARALLEL for m in modes):
        raise ValueError(f"--parallel is a comma-separated list of {', '.join(PARALLEL)}, "
                         f"e.g. --parallel systems,grains")
    if (any(t < 0 for t in thread_counts) or any(n < 2 for n in sizes)
            or any(b < 1 for b in batches) or any(w < 2 for w in worker_counts)
            or not (sizes or batches)):
        raise ValueError("--threads must be >= 0 (0: all cores), --sizes >= 2, --batches >= 1, "
                         "--workers >= 2, and at least one case")
    if args.arch != "cpu":
        thread_counts, worker_counts = [0], []
    cases = [(n, 1) for n in sizes] + [(args.batch_n, b) for b in batches]
    rows = []
    for k, threads in enumerate(thread_counts or [0]):
        # one process: Taichi is restarted with the next thread count (fields are rebuilt)
        if k == 0:
            backend.init(arch=args.arch, threads=threads or None, precision=args.precision)
        else:
            backend.restart(threads=threads or None)
        for n, b in cases:
            for mode in modes:
                row = _case(n, b, args.steps, args.arch, threads, mode)
                row["workers"] = 1
                rows.append(row)
                print(json.dumps(row), flush=True)
    for workers in worker_counts:
        for b in batches:
            row = _concurrent(args.batch_n, b, args.steps, args.arch, workers, modes[0],
                              args.precision)
            rows.append(row)
            print(json.dumps(row), flush=True)
    print("\n  workers x threads   N x B          parallel   particle-steps/s   compile [s]",
          file=sys.stderr)
    for r in rows:
        print(f"  {r['workers']:>7} x {str(r['threads']):<7}   {r['particles']:>7} x {r['systems']:<4} "
              f"{r['parallel']:<8} {r['particle_steps_per_s']:>16.3g}   {r['compile_s']:>8.2f}",
              file=sys.stderr)
    return 0
