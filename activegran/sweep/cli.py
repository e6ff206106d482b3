"""``activegran sweep SWEEP_FILE DIR`` and ``python -m activegran.sweep SWEEP_FILE DIR``."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

from ..errors import one_line
from .groups import (
    DEFAULT_RATE,
    done_fraction,
    estimate,
    shear_steps,
    uneven_note,
    workers_and_threads,
)
from .index import inspect_run_file
from .locks import _describe, points_in_use
from .runner import checkpoint_progress, run
from .spec import (
    EXECUTORS,
    MAX_POINTS,
    MAX_WORKERS,
    SLURM_INT_MAX,
    Sweep,
    SweepError,
    SweepOptions,
    load,
    resolve_options,
)


def _add_sweep_arguments(p: argparse.ArgumentParser):
    p.add_argument("sweep_file", help="sweep definition (TOML: [sweep], [base], [grid], [[points]])")
    p.add_argument("directory", help="sweep directory: points/<id>.h5 and index.csv")
    p.add_argument("--executor", choices=EXECUTORS, help="where groups run (default: the file's)")
    p.add_argument("--workers", type=int, help="local worker processes (0: one per core)")
    p.add_argument("--threads", type=int, help="Taichi CPU threads per group (0: automatic)")
    p.add_argument("--batch", type=int, help="most points per batched Simulation")
    p.add_argument("--partition", help="slurm partition")
    p.add_argument("--time-min", type=int, help="slurm time limit per task [minutes]")
    p.add_argument("--cpus-per-task", type=int, help="slurm CPUs (= threads) per task")
    p.add_argument("--array-parallelism", type=int, help="slurm array tasks running at once")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a [base] config key of every point (repeatable)")
    p.add_argument("--dry-run", action="store_true",
                   help="list the points, which are done, and the estimated cost; run nothing")
    p.add_argument("--rate", type=float, default=DEFAULT_RATE,
                   help="particle-steps/s assumed by --dry-run's estimate")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no per-point lines")


def add_sweep_parser(subparsers) -> argparse.ArgumentParser:
    """``activegran sweep SWEEP_FILE DIR [options]``."""
    p = subparsers.add_parser("sweep", help="run a resumable (I, A) sweep into a directory",
                              description="Run every point of a sweep file not yet done in DIR "
                                          "(resumable; local processes or a Slurm job array).")
    _add_sweep_arguments(p)
    return p


def _dry_run(sweep: Sweep, directory: Path, opts: SweepOptions, rate: float) -> int:
    points_dir = directory / "points"
    busy = points_in_use(points_dir) if points_dir.is_dir() else {}
    saved = checkpoint_progress(points_dir) if points_dir.is_dir() else {}
    done, todo, behind = 0, [], {}
    for p in sweep.points:
        final = points_dir / p.file_name
        state = "todo"
        if final.exists():
            _, why = inspect_run_file(final, p.toml)
            state = "done" if why is None else f"damaged ({why})"
        elif p.id in busy:
            state = f"in use ({_describe(busy[p.id])})"
        cfg = p.config
        if state == "done":
            done += 1
        else:
            todo.append(p)
            if p.id in saved:
                c = saved[p.id]
                behind[p.id] = done_fraction(cfg, c["strain"], c["prep_done"])
                at = (f"strain {c['strain']:.3g} of {cfg.run.strain:g}" if c["strain"] is not None
                      else f"preparation step {c['prep_done']}")
                state += (f", checkpointed at {at} "
                          f"({time.strftime('%Y-%m-%d %H:%M', time.localtime(c['saved']))})")
        print(f"{p.id}  I={cfg.flow.inertial_number:g} A={cfg.flow.activity:g} "
              f"seed={cfg.system.seed} N={cfg.system.particles} strain={cfg.run.strain:g} "
              f"steps={shear_steps(cfg)}  {state}")
    workers, threads = workers_and_threads(opts)
    fixed = {}
    for p in todo:
        if p.id in behind:
            fixed.setdefault(saved[p.id]["checkpoint"], []).append(p)
    est = estimate(dataclasses.replace(sweep, points=tuple(todo), options=opts), rate, workers,
                   done=behind, fixed=list(fixed.values()))
    resumed = f", {len(behind)} resume from checkpoints" if behind else ""
    print(f"{len(sweep.points)} points ({done} done{resumed}); {len(todo)} to run in "
          f"{est['groups']} group(s): {est['particle_steps']:.3g} particle-steps left, about "
          f"{est['seconds'] / 3600:.2f} h at {rate:.3g} particle-steps/s")
    note = uneven_note(est["plan"], threads)
    if note:
        print(f"note: {note}")
    return 0


def _check_arguments(args):
    """The numeric flags of ``activegran sweep`` in range (one-line SweepError otherwise)."""
    for flag, v, lo, hi in (("--workers", args.workers, 0, MAX_WORKERS),
                            ("--threads", args.threads, 0, MAX_WORKERS),
                            ("--batch", args.batch, 1, MAX_POINTS),
                            ("--time-min", args.time_min, 1, SLURM_INT_MAX),
                            ("--cpus-per-task", args.cpus_per_task, 1, SLURM_INT_MAX),
                            ("--array-parallelism", args.array_parallelism, 1, SLURM_INT_MAX)):
        if v is not None and not lo <= v <= hi:
            raise SweepError(f"{flag} must be an integer in [{lo}, {hi}], got {v}")
    if args.partition is not None and not args.partition.isprintable():
        raise SweepError(f"--partition {args.partition!r} must be one printable line")
    if not 0 < args.rate < math.inf:
        raise SweepError(f"--rate must be a positive number of particle-steps/s, got {args.rate}")


def sweep_main(args) -> int:
    """Run the sweep the parsed arguments describe; 0 when every point is done, 1 if some failed."""
    _check_arguments(args)
    sweep = load(args.sweep_file, args.set)
    opts = resolve_options(sweep.options, executor=args.executor, workers=args.workers,
                           threads=args.threads, batch=args.batch, partition=args.partition,
                           time_min=args.time_min, cpus_per_task=args.cpus_per_task,
                           array_parallelism=args.array_parallelism)
    directory = Path(args.directory)
    if directory.exists() and not directory.is_dir():
        raise SweepError(f"{directory} exists and is not a directory")
    if args.dry_run:
        return _dry_run(sweep, directory, opts, args.rate)
    quiet = args.quiet
    report = run(sweep, directory, options=opts, progress=not quiet,
                 log=(lambda msg: None) if quiet else None)
    if quiet:
        for name in report.set_aside:
            print(f"activegran: damaged point file {name} set aside and redone", file=sys.stderr)
        for note in report.notes:
            print(f"activegran: {note}", file=sys.stderr)
        for pid, msg in report.failed.items():
            print(f"activegran: point {pid} failed: {msg}", file=sys.stderr)
        for pid, msg in report.in_use.items():
            print(f"activegran: point {pid} not run: {msg}", file=sys.stderr)
    print(report.line())
    return 0 if report.ok else 1


def main(argv=None) -> int:
    """``python -m activegran.sweep SWEEP_FILE DIR [options]`` (the same as ``activegran sweep``)."""
    p = argparse.ArgumentParser(prog="python -m activegran.sweep",
                                description="Run a resumable (I, A) sweep into a directory.")
    _add_sweep_arguments(p)
    args = p.parse_args(argv)
    try:
        return sweep_main(args)
    except ValueError as exc:
        print(f"activegran: {one_line(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("activegran: interrupted; run the same command again to resume", file=sys.stderr)
        return 130
