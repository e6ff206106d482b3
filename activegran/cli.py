"""Command line: ``activegran run | bench | render | export | demo | sweep | analyze | info | config``.

Every user error ends in one line on stderr and exit code 2.  A run file that another
process has open for writing (an ``activegran run`` or sweep still going) is not damaged:
``info``, ``render``, ``export`` and ``analyze`` say "<file> is in use by another process"
(with the writer's pid when the file names it) and exit with code 3: wait, then try again.
Interrupted (Ctrl-C, SIGTERM): 128 + the signal number.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from . import __version__
from .config import PRECISIONS, ConfigError
from .errors import joined


class UsageError(Exception):
    """A bad argument combination (one-line message, exit code 2)."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``activegran <cmd>: <problem> (see --help)``, exit 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="activegran", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"activegran {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="simulate one system (docs/model.md sections 2-6) and write a run file")
    r.add_argument("config", nargs="?", help="TOML config file (defaults when omitted)")
    r.add_argument("-I", "--inertial-number", type=float, help="inertial number I (0, 1]")
    r.add_argument("-A", "--activity", type=float, help="activity A = F/(P d) >= 0")
    r.add_argument("-N", "--particles", type=int, help="number of disks")
    r.add_argument("--strain", type=float, help="total shear strain")
    r.add_argument("--transient", type=float, metavar="STRAIN",
                   help="strain discarded before averaging (default 5; when only --strain is "
                        "given and it is not above 5: a quarter of it)")
    r.add_argument("--seed", type=int, help="seed of the initial state")
    r.add_argument("--arch", choices=("cpu", "cuda"), help="Taichi backend")
    r.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override any config key (repeatable)")
    r.add_argument("-o", "--output", default="run.h5", help="run file (H5MD) to write")
    r.add_argument("--resume", metavar="RUN.h5",
                   help="continue a killed or interrupted run from its checkpoint RUN.h5.ckpt "
                        "(bit-identical to an uninterrupted run; its own config is used)")
    r.add_argument("--checkpoint-every", type=float, default=300.0, metavar="SECONDS",
                   help="wall-clock seconds between checkpoints RUN.h5.ckpt (also written on "
                        "SIGINT/SIGTERM; 0: at every sample; negative: no checkpoints)")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")

    b = sub.add_parser("bench", help="throughput (particle-steps/s) as JSON lines")
    b.add_argument("--sizes", default="1000,10000,100000,1000000", help="single-system N list")
    b.add_argument("--batches", default="8,32,128", help="batched B list (systems of --batch-n)")
    b.add_argument("--batch-n", type=int, default=1000)
    b.add_argument("--steps", type=int, default=0, help="timed steps (0: about 3 s each)")
    b.add_argument("--arch", choices=("cpu", "cuda"), default="cpu")
    b.add_argument("--precision", choices=PRECISIONS, default="float64",
                   help="engine.precision of every case")
    b.add_argument("--threads", default="1,2",
                   help="CPU thread counts, measured one after the other in this process (0: all)")
    b.add_argument("--workers", default="2",
                   help="also run the --batches cases as this many concurrent single-threaded "
                        "processes, timed over the same window (a sweep's local executor); "
                        "comma-separated counts >= 2, '' for none")
    b.add_argument("--parallel", default="auto",
                   help="engine.parallel of each case: auto, systems, grains, or a comma-separated "
                        "list to time each (the --workers cases use the first)")

    from .analysis.cli import add_analyze_parser
    from .demo import add_demo_parser
    from .export import add_export_parser
    from .render.commands import add_render_parser
    from .sweep import add_sweep_parser

    add_render_parser(sub)
    add_export_parser(sub)
    add_demo_parser(sub)
    add_sweep_parser(sub)
    add_analyze_parser(sub)

    i = sub.add_parser("info", help="one line about a run file (a checkpoint: a line a system, "
                                    "its summary so far)")
    i.add_argument("run_file", nargs="+", help="run file (.h5), or a checkpoint (.ckpt, e.g. "
                                               "a sweep's points/group-*.ckpt); several: each")

    c = sub.add_parser("config", help="print every config key with default and range")
    c.add_argument("config", nargs="?", help="print this file's effective config instead")
    c.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    return p


def _run(args) -> int:
    from . import config as cfgmod
    from .checkpoint import default_path

    if args.resume:
        return _resume(args)
    if not math.isfinite(args.checkpoint_every):
        raise UsageError(f"--checkpoint-every must be a number of seconds, got {args.checkpoint_every}")

    overrides = list(args.set)
    for flag, key in (("inertial_number", "flow.inertial_number"), ("activity", "flow.activity"),
                      ("particles", "system.particles"), ("strain", "run.strain"),
                      ("transient", "run.transient_strain"), ("seed", "system.seed"),
                      ("arch", "engine.arch")):
        v = getattr(args, flag)
        if v is not None:
            overrides.append(f"{key}={v!r}" if isinstance(v, str) else f"{key}={v}")
    cfg, note = cfgmod.load_run(args.config, overrides)
    out = Path(args.output)
    if out.suffix.lower() not in (".h5", ".hdf5", ".h5md"):
        raise UsageError(f"output {out} should end in .h5 (an HDF5/H5MD run file)")
    from .simulation import Simulation

    sim = Simulation(cfg)
    ckpt = default_path(out) if args.checkpoint_every >= 0 else None
    summary = sim.run(outputs=[str(out)], progress=not args.quiet, checkpoint=ckpt,
                      checkpoint_every=max(0.0, args.checkpoint_every))[0]
    print(format_summary(summary, out, sim, note=note))
    return 0


def _resume(args) -> int:
    from .checkpoint import default_path
    from .io import RunFileError, open_run
    from .simulation import Simulation

    given = [f for f in ("config", "inertial_number", "activity", "particles", "strain",
                         "transient", "seed", "arch") if getattr(args, f) is not None]
    if given or args.set:
        flags = ", ".join(f"--{f.replace('_', '-')}" for f in given) or "--set"
        raise UsageError(f"--resume continues the run with its own config: drop {flags}")
    run_file = Path(args.resume)
    ckpt = default_path(run_file)
    if not ckpt.exists():
        with open_run(run_file) as f:
            status = str(f.attrs.get("status", "unknown"))
        if status == "complete":
            raise UsageError(f"{run_file} is complete: nothing to resume")
        raise RunFileError(f"{run_file} has no checkpoint {ckpt} (status {status}): "
                           f"it cannot be resumed; rerun it")
    sim = Simulation.from_checkpoint(ckpt)   # a damaged or foreign checkpoint: one-line error
    if sim.systems != 1:
        raise UsageError(f"{ckpt} holds a batch of {sim.systems} systems: resume it with "
                         f"activegran sweep (or Simulation.from_checkpoint)")
    sim.outputs = [str(run_file)]
    summary = sim.run(progress=not args.quiet, checkpoint=ckpt,
                      checkpoint_every=max(0.0, args.checkpoint_every))[0]
    print(format_summary(summary, run_file, sim))
    return 0


def format_summary(s: dict, path, sim=None, note: str | None = None) -> str:
    """The closing one-screen summary of a run (``note``: how the transient was chosen)."""
    from .observables import orientation_text
    from .steadiness import verdict_text
    from .swim import text as swim_text

    def pm(key, fmt=".4f"):
        v, e = s[key], s.get(key + "_err", float("nan"))
        return f"{v:{fmt}} ± {e:{fmt}}"

    lines = [
        f"activegran run -> {path}",
        f"  I = {s['inertial_number']:g}   A = {s['activity']:g}   "
        f"shear rate = {s['shear_rate']:.4g}/tau   dt = {s['time_step']:.3g} tau",
        f"  averaged over strain {s['strain_averaged']:.2f} ({s['samples']} samples)",
        *([f"  note: {note}"] if note else []),
        *([f"  warning: not homogeneous: {s['homogeneous_note']}"]
          if not s.get("homogeneous", True) and s.get("homogeneous_note") else []),
        *([f"  warning: not stationary: {s['stationary_note']}"]
          if not s.get("stationary", True) and s.get("stationary_note") else []),
        f"  verdicts: {verdict_text({k: s[k] for k in ('stationary', 'homogeneous') if k in s})}"
        f" (banded {100 * s.get('banded_share', float('nan')):.0f} % of the samples; "
        f"autocorrelation strain of mu {s.get('mu_tau', float('nan')):.2g})",
        f"  mu          = {pm('mu')}",
        f"  phi         = {pm('phi')}",
        f"  sigma_yy/P  = {pm('sigma_yy')}",
        f"  Z           = {pm('coordination', '.3f')}",
        f"  zeta        = {pm('sliding_fraction', '.3f')}",
        f"  delta_Z     = {pm('delta_z', '.3f')}",
        f"  delta_sigma = {pm('delta_sigma')}   (sigma_xx/P - 1; (sigma_xx - sigma_yy)/P = "
        f"{pm('delta_sigma_diff')})",
        *orientation_text(s),
        *swim_text(s),
    ]
    if sim is not None and getattr(sim, "wall_time", None):
        n = sim.configs[0].system.particles
        rate = s["steps"] * n / sim.wall_time
        lines.append(f"  {s['steps']} steps in {sim.wall_time:.1f} s: {rate:.3g} particle-steps/s")
    return "\n".join(lines)


def _info(args) -> int:
    from .checkpoint import describe, describe_checkpoint, peek

    for path in args.run_file:
        if peek(path) is not None:   # a checkpoint (of a run or of a sweep's group)
            print(describe_checkpoint(path))
        else:
            print(describe(path))
    return 0


def _config(args) -> int:
    from . import config as cfgmod

    if args.config or args.set:
        print(cfgmod.load(args.config, args.set).to_toml())
    else:
        print(cfgmod.describe())
    return 0


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    from .backend import BackendError
    from .errors import Interrupted, SimulationError
    from .io import RunFileError, RunFileInUse

    try:
        if args.command == "run":
            return _run(args)
        if args.command == "bench":
            from .bench import main as bench_main

            return bench_main(args)
        if args.command == "info":
            return _info(args)
        if args.command == "config":
            return _config(args)
        if args.command == "sweep":
            from .sweep import sweep_main

            return sweep_main(args)
        if args.command == "analyze":
            from .analysis.cli import analyze_main

            return analyze_main(args)
        if getattr(args, "handler", None) is not None:  # render, export, demo
            return args.handler(args)
    except RunFileInUse as exc:   # not damaged: another process is writing it
        print(f"activegran: {joined(exc)}", file=sys.stderr)
        return 3
    except (ConfigError, UsageError, RunFileError, BackendError, SimulationError,
            ValueError, OSError) as exc:
        text = joined(exc) or type(exc).__name__   # always one line
        print(f"activegran: {text}", file=sys.stderr)
        return 2
    except Interrupted as exc:
        print(f"activegran: {exc}", file=sys.stderr)
        return 128 + int(exc.signum)
    except KeyboardInterrupt:
        print("activegran: interrupted", file=sys.stderr)
        return 130
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())


__all__ = ["main", "format_summary"]
