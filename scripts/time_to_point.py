"""Wall time of a sheared point, measured on a short run and extrapolated (plan a campaign).

    python scripts/time_to_point.py -I 1e-3 --strain 20                 # one system, N = 1000
    python scripts/time_to_point.py -I 1e-3 --strain 20 --batch 8       # a batch of 8 (A = 0..1)
    python scripts/time_to_point.py -I 1e-3 --strain 20 --batch 8 --threads 1

Prepares the packing(s) as a run would (``preparation.duration`` of the config), then shears
``--measure`` of strain with everything a run does (observations every
``run.observable_interval``, no files), times that part, and extrapolates linearly to
``--strain``: the shear costs the same per step throughout, so the estimate is the measured
rate times the steps.  It prints the preparation time, the measured shear rate and the
estimate, saying that it is one.  ``--activity`` is the one system's activity; a batch takes
its activities evenly from 0 to 1.
"""

from __future__ import annotations

import argparse
import sys
import time


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-I", "--inertial-number", type=float, default=1e-3)
    p.add_argument("-A", "--activity", type=float, default=0.6, help="one system's activity")
    p.add_argument("-N", "--particles", type=int, default=1000)
    p.add_argument("--batch", type=int, default=1, help="systems advanced together")
    p.add_argument("--strain", type=float, default=20.0, help="strain to estimate for")
    p.add_argument("--measure", type=float, default=0.03, help="strain actually sheared")
    p.add_argument("--threads", type=int, default=0, help="Taichi CPU threads (0: all cores)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    args = p.parse_args(argv)
    from activegran import config
    from activegran.simulation import Simulation
    from activegran.sweep.groups import shear_steps
    from activegran.units import derive

    over = dict(config.parse_override(s) for s in args.set)
    over.update({"system.particles": args.particles, "flow.inertial_number": args.inertial_number,
                 "run.strain": args.measure, "run.transient_strain": 0.0, "run.error_blocks": 2})
    base = config.load(overrides=over)
    acts = ([args.activity] if args.batch == 1 else
            [k / (args.batch - 1) for k in range(args.batch)])
    configs = [base.replace(flow__activity=a, system__seed=base.system.seed + k)
               for k, a in enumerate(acts)]
    t0 = time.perf_counter()
    sim = Simulation(configs, threads=args.threads or None)
    sim.prepare()
    prepare_s = time.perf_counter() - t0
    sim.run()
    shear_s = sim.wall_time
    d = derive(base)
    measured_steps = shear_steps(base)
    steps = shear_steps(base.replace(run__strain=args.strain))
    rate = args.particles * args.batch * measured_steps / shear_s
    estimate = shear_s * steps / measured_steps
    print(f"I = {args.inertial_number:g}, N = {args.particles}, B = {args.batch} "
          f"({sim.engine.parallel} mode, {sim.engine.threads or 'GPU'} thread(s)), dt = "
          f"t_c/{1 / base.run.time_step_fraction:.0f} = {d.time_step:.3g}")
    print(f"preparation ({base.preparation.duration:g} tau, with compiles): {prepare_s:.1f} s")
    print(f"measured: strain {args.measure:g} = {measured_steps} steps in {shear_s:.1f} s "
          f"({rate:.3g} particle-steps/s with observations)")
    print(f"estimate (extrapolated, not run): strain {args.strain:g} = {steps} steps: "
          f"{estimate / 3600:.2f} h for the batch of {args.batch}, "
          f"{estimate / 3600 / args.batch:.2f} h per point")
    return 0


if __name__ == "__main__":
    sys.exit(main())
