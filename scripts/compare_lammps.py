"""activegran against LAMMPS (GRANULAR, BROWNIAN): the same model, run side by side (docs/performance.md).

    python scripts/compare_lammps.py                          # throughput, N = 1000, 1 and 2 cores
    python scripts/compare_lammps.py --physics --strain 4     # + the steady state of both at I = 0.1
    python scripts/compare_lammps.py --physics --no-throughput --set flow.activity=0.6 --json r.json
    python scripts/compare_lammps.py --table r.json           # that comparison again, as markdown
    python scripts/compare_lammps.py --ranks 1 --threads 1 --steps 2000 --keep

LAMMPS is an optional benchmark / validation dependency, never a runtime one:
``pip install 'lammps[mpi]==2025.7.22.4.0'`` (the wheel brings ``lmp``, the Python module ``lammps``
with its ``liblammps``, and ``mpirun`` from the ``mpich`` wheel).  The script

1. prepares a packing with activegran (random gas compressed isotropically to P, docs/model.md 4b) in a
   subprocess and writes it, with the affine profile ``u_x = gamma_dot y``, as a LAMMPS data file
   (so both codes start shearing from the same grains, positions, spins and box; the cell is
   centred on 0 in both, so the unwrapped positions of the active virial share their origin);
2. writes the LAMMPS input of the same model and parameters (``in.shear``, see
   :func:`lammps_input` for the mapping, and ``docs/performance.md`` "Against LAMMPS");
3. throughput: times a fixed number of sheared steps in both codes, one after the other on the same
   machine -- activegran in a fresh subprocess per thread count (Taichi fixes its thread pool once
   per process), LAMMPS (``lmp``) on each MPI rank count -- and prints particle-steps/s and the ratio;
4. ``--physics``: shears both from the same packing over ``--strain`` and prints the steady-state
   averages of both (same transient, ``run.error_blocks`` block errors, samples every
   ``run.observable_interval``), and the difference in units of the combined error:
   ``mu, phi, Z``, the sliding fraction ``zeta``, ``delta_Z = 3 + zeta - Z``, ``delta_sigma =
   sigma_xx/P - 1``, ``sigma_yy/P``; in an active run also the orientation statistics (``axis_ex``,
   ``angle_ev``, their amplitudes and noise floors, activegran's own functions on the same
   histograms) and the stress readings ``pressure_R, mu_R, delta_sigma_R`` (R in ck, ca, cka, cs,
   cks: contact, kinetic, active virial with unwrapped positions, swim) with the active and swim
   virial components.  The LAMMPS physics run goes through the ``lammps`` Python module
   (:func:`lammps_driver`, one process): a ``fix external`` callback at the post-force stage of
   every sample step (:class:`LammpsSampler`) reads ``compute pair/local`` (normal and tangential
   force of each contact, at the half-step velocities the step's forces used: the Coulomb test of
   zeta) and the grains (dipoles, velocities, image flags) for the histograms and the virials.

Active runs (``--set flow.activity=A``): stock LAMMPS runs the same active model with
``atom_style hybrid sphere dipole`` (the dipole is the body axis e_i, unit length, exported from
activegran's orientations), ``fix nve/sphere update dipole disc`` (the axis turns with the spin)
and ``fix propel/self dipole F`` (BROWNIAN package: f = F e_i, F = A P d).  Its virial (unwrapped
positions) stays on but out of the pressure the barostat holds: the barostat and ``mu`` read
``compute pressure NULL pair`` (contact stress only, as activegran's), the active virial is read
apart with ``compute pressure NULL fix``.
"""

import argparse
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

from activegran.lammps import INSTALL_HINT, CompareError, seed_table
from activegran.lammps.compare import (
    base_overrides,
    check_args,
    median_rows,
    physics,
    print_tables,
    print_throughput,
    saved,
    throughput,
)
from activegran.lammps.install import check_lammps, find_lammps, find_mpirun


def _ints(text: str) -> list[int]:
    try:
        vals = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers") from None
    if not vals or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: give positive integers, e.g. 1,2")
    return vals


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--particles", "-N", type=int, default=1000, help="number of disks (default 1000)")
    p.add_argument("--inertial-number", "-I", type=float, default=0.1, help="inertial number I (default 0.1)")
    p.add_argument("--steps", type=int, default=0,
                   help="timed steps per throughput case (default: 5e6/N, 5000 at N = 1000)")
    p.add_argument("--warmup", type=int, default=1000, help="sheared steps before timing (default 1000)")
    p.add_argument("--ranks", type=_ints, default=[1, 2], help="LAMMPS MPI rank counts (default 1,2)")
    p.add_argument("--threads", type=_ints, default=[1, 2], help="activegran thread counts (default 1,2)")
    p.add_argument("--batches", type=_ints, default=[1],
                   help="activegran systems per launch B (extra rows; LAMMPS runs one system)")
    p.add_argument("--workers", type=_ints, default=[],
                   help="also run each --batches case as this many concurrent single-threaded "
                        "activegran processes (a sweep's local executor), e.g. 2")
    p.add_argument("--repeat", type=int, default=1,
                   help="rounds of the throughput cases; the table gives each rate's median")
    p.add_argument("--physics", action="store_true",
                   help="also compare the steady state (mu, phi, Z, zeta, ...; active: orientation, "
                        "stress readings)")
    p.add_argument("--no-throughput", action="store_true", help="skip the timing (with --physics)")
    p.add_argument("--strain", type=float, default=4.0, help="sheared strain of --physics (default 4)")
    p.add_argument("--transient", type=float, default=1.0, help="strain discarded before averaging")
    p.add_argument("--seed", type=int, default=1, help="seed of the initial packing")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="activegran config override applied to both codes (repeatable), e.g. "
                        "contact.damping_calibration=standard")
    p.add_argument("--type-bins", type=int, default=20,
                   help="diameter bins (atom types) for the exact damping in LAMMPS (default 20)")
    p.add_argument("--lmp", help="LAMMPS executable (default: lmp next to this Python, then PATH)")
    p.add_argument("--mpirun", help="MPI launcher for --ranks > 1 (default: the mpich wheel's mpirun)")
    p.add_argument("--workdir", help="LAMMPS work directory (default: a temporary one)")
    p.add_argument("--keep", action="store_true", help="keep the LAMMPS work directory (inputs, logs)")
    p.add_argument("--json", help="also write all results to this JSON file")
    p.add_argument("--table", nargs="+", metavar="JSON",
                   help="print the --physics comparison of saved --json files as markdown, and stop")
    p.add_argument("--seeds", nargs="+", metavar="JSON",
                   help="print the run-to-run comparison of saved --json files of one case "
                        "(several --seed): each code's mean over the runs with its standard "
                        "error, as markdown, and stop")
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    if args.table:
        print_tables(args.table)
        return 0
    if args.seeds:
        print(seed_table([saved(path, "--seeds") for path in args.seeds]))
        return 0
    from activegran import config, units

    over = base_overrides(args)
    cfg = config.load(overrides=over)
    check_args(args, cfg)
    lmp = find_lammps(args.lmp)
    version = check_lammps(lmp, active=cfg.flow.activity > 0)
    mpirun = find_mpirun(lmp, args.mpirun)
    if max(args.ranks) > 1 and not mpirun:
        raise CompareError(f"--ranks {max(args.ranks)} needs mpirun, which was not found: {INSTALL_HINT}")
    d = units.derive(cfg)
    n = cfg.system.particles
    steps = args.steps or max(200, 5_000_000 // n)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    cores = os.cpu_count() or 1
    print(f"LAMMPS {version} ({lmp}; mpirun: {mpirun or 'none'})")
    print(f"N = {n}, I = {cfg.flow.inertial_number:g} (gamma_dot = {d.shear_rate:.4g}), "
          f"dt = {d.time_step:.4g} tau, k_n = {cfg.contact.stiffness:g}, k_t = {d.tangential_stiffness:g}, "
          f"mu_p = {cfg.contact.friction:g}, e = {cfg.contact.restitution:g} "
          f"({cfg.contact.damping_calibration}, b = {d.damping_ratio:.4f}), "
          f"load average {load:.2f} on {cores} cores")
    if load > 0.5:
        print(f"WARNING: the machine is busy (load {load:.2f}): throughput figures mean little; "
              "compare on an idle machine")
    workdir = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="compare_lammps_"))
    workdir.mkdir(parents=True, exist_ok=True)
    results: dict = dict(lammps=version, particles=n, inertial_number=cfg.flow.inertial_number,
                         time_step=d.time_step, load_average=load, throughput=[], physics=None)
    ok = False
    with open(workdir / "activegran.log", "a") as log:
        try:
            if not args.no_throughput:
                runs = []
                for k in range(args.repeat):
                    if args.repeat > 1:
                        print(f"\nround {k + 1} of {args.repeat}", flush=True)
                    runs.append(throughput(args, cfg, d, over, steps, lmp, mpirun, workdir, log))
                results["throughput"] = median_rows(runs)
                results["rounds"] = runs
                if args.repeat > 1:
                    print(f"\nmedian of {args.repeat} rounds (each code in fresh processes, "
                          "one after the other):")
                print_throughput(results["throughput"])
            if args.physics:
                results["physics"] = physics(args, cfg, d, over, workdir, log)
            ok = True
        finally:
            if args.json:
                Path(args.json).write_text(json.dumps(results, indent=1, default=float) + "\n")
            if args.keep or not ok:
                print(f"\nLAMMPS work directory kept: {workdir}")
            elif not args.workdir:
                shutil.rmtree(workdir, ignore_errors=True)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except CompareError as exc:
        print(f"compare_lammps: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("compare_lammps: interrupted", file=sys.stderr)
        sys.exit(130)
