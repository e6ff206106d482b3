"""The comparison with LAMMPS run side by side (``scripts/compare_lammps.py``): the throughput
rounds and the physics run of both codes from one packing, and their printed tables.
"""

import json
import math
import re
import time
from pathlib import Path

import numpy as np

from activegran.lammps import (
    ANGLE_PERIODS,
    CompareError,
    comparison_rows,
    lammps_input,
    lammps_sample_steps,
    loop_time,
    markdown_table,
    pair_coefficients,
    pm,
    run_lammps,
    write_data,
)
from activegran.lammps.sampler import lammps_physics, run_lammps_driver
from activegran.lammps.worker import run_concurrent, run_worker


def base_overrides(args) -> dict:
    """activegran config overrides shared by both codes (passive unless --set, the asked N, I, seed)."""
    from activegran.config import parse_override

    over = {"system.particles": args.particles, "flow.inertial_number": args.inertial_number,
            "flow.activity": 0.0, "system.seed": args.seed, "engine.arch": "cpu"}   # --set may
    # change the activity: both codes then run the active model
    over.update(dict(parse_override(s) for s in args.set))  # --set wins (and is then checked)
    return over


def check_args(args, cfg):
    """The options against the config: what the comparison can run."""
    if cfg.engine.arch != "cpu":
        raise CompareError("the comparison runs activegran on the CPU (engine.arch = cpu)")
    if cfg.system.body != "disk":
        raise CompareError(f"system.body = {cfg.system.body}: the LAMMPS input is written for "
                           "disks (set density/disc, nve/sphere disc); compare with disks")
    if args.physics and not 0 <= args.transient < args.strain:
        raise CompareError(f"--transient {args.transient} must lie in [0, --strain {args.strain})")
    if args.repeat < 1:
        raise CompareError(f"--repeat {args.repeat}: give at least 1")
    if any(w < 2 for w in args.workers):
        raise CompareError("--workers counts concurrent processes: each must be >= 2")
    if args.no_throughput and not args.physics:
        raise CompareError("--no-throughput leaves nothing to do without --physics")


def throughput(args, cfg, d, over, steps, lmp, mpirun, workdir, log) -> list[dict]:
    n = cfg.system.particles
    rows = []
    packing = workdir / "packing_bench.npz"
    first = True
    for b in args.batches:
        for t in args.threads:
            spec = dict(mode="bench", overrides=over, threads=t, batches=b, steps=steps,
                        warmup=args.warmup, packing=str(packing) if first else "")
            print(f"activegran: {t} thread(s), B = {b}, {steps} steps ...", flush=True)
            res = run_worker(spec, log)
            first = False
            rows.append(dict(code="activegran", count=t, n=n, b=b, rate=res["particle_steps_per_s"],
                             steps=steps, seconds=res["seconds"], parallel=res["parallel"],
                             detail=res))
        for w in args.workers:
            spec = dict(mode="bench", overrides=over, batches=b, steps=steps, warmup=args.warmup)
            print(f"activegran: {w} concurrent single-threaded workers, B = {b} each, {steps} "
                  f"steps ...", flush=True)
            res = run_concurrent(spec, w, workdir, log)
            rows.append(dict(code="activegran", count=w, workers=w, n=n, b=b,
                             rate=sum(r["particle_steps_per_s"] for r in res), steps=steps,
                             seconds=max(r["seconds"] for r in res), parallel=res[0]["parallel"],
                             detail=res))
    pk = dict(np.load(packing))
    centres = write_data(workdir / "packing.data", pk, cfg, d.shear_rate, args.type_bins)
    script = lammps_input(cfg, d, centres, warmup=args.warmup, steps=steps, physics=False)
    for r in args.ranks:
        print(f"LAMMPS: {r} rank(s), {steps} steps ...", flush=True)
        log_text = run_lammps(lmp, mpirun, r, workdir, script, f"bench{r}")
        sec, s, atoms = loop_time(log_text)
        dangerous = re.findall(r"Dangerous builds\s*=\s*(\d+)", log_text)
        if dangerous and int(dangerous[-1]) > 0:
            print(f"  note: LAMMPS reports {dangerous[-1]} dangerous neighbour builds")
        rows.append(dict(code="LAMMPS", count=r, n=atoms, b=1, rate=atoms * s / sec, steps=s, seconds=sec))
    return rows


def physics(args, cfg, d, over, workdir, log) -> dict:
    packing = workdir / "packing_physics.npz"
    t = args.threads[0]
    total_steps = math.ceil(args.strain / (d.shear_rate * d.time_step))
    print(f"\nphysics: activegran ({t} thread(s)): preparation + strain {args.strain:g} "
          f"({total_steps} steps) ...", flush=True)
    spec = dict(mode="physics", overrides=over, threads=t, strain=args.strain,
                transient=args.transient, packing=str(packing))
    t0 = time.perf_counter()
    ag = run_worker(spec, log)
    ag_s = time.perf_counter() - t0
    pk = dict(np.load(packing))
    print(f"  packing: phi = {float(pk['phi']):.4f}, Z = {float(pk['z']):.3f}, p = {float(pk['p']):.4f}; "
          f"activegran shear {ag['seconds']:.1f} s", flush=True)
    centres = write_data(workdir / "packing.data", pk, cfg, d.shear_rate, args.type_bins)
    _, note = pair_coefficients(cfg, d, centres)
    area = float(np.sum(np.pi * pk["diameter"] ** 2 / 4))
    sample, _ = lammps_sample_steps(cfg, d)
    script = lammps_input(cfg, d, centres, warmup=0, steps=total_steps, physics=True,
                          sample_steps=sample, area=area)
    (workdir / "in.physics").write_text(script)
    if args.ranks[0] != 1:
        print(f"  note: the physics run uses one LAMMPS process (the Python module with its "
              f"per-sample callback), not --ranks {args.ranks[0]}")
    print(f"physics: LAMMPS (1 process, lammps Python module), {total_steps} steps, a sample every "
          f"{sample}; damping: {note} ...", flush=True)
    drv = dict(workdir=str(workdir), steps=total_steps, sample_steps=sample,
               friction=cfg.contact.friction,
               active_force=d.active_force if cfg.flow.activity > 0 else 0.0,
               shear_rate=d.shear_rate, time_step=d.time_step, bins=cfg.engine.histogram_bins)
    t0 = time.perf_counter()
    res = run_lammps_driver(drv, log)
    lam_s = time.perf_counter() - t0
    lm = lammps_physics(workdir, cfg, d, args.transient)
    print_physics(ag, lm, cfg, args.strain, args.transient)
    print(f"  wall: activegran {ag['seconds']:.1f} s shear ({ag_s:.1f} s with the preparation, "
          f"{t} thread(s)), LAMMPS {res['seconds']:.1f} s run ({lam_s:.1f} s with the start, 1 process)")
    return dict(activegran=ag, lammps=lm, activegran_process_seconds=ag_s, lammps_seconds=lam_s,
                lammps_run_seconds=res["seconds"], damping=note, sample_steps=sample,
                strain=args.strain, transient=args.transient, activity=cfg.flow.activity,
                inertial_number=cfg.flow.inertial_number, particles=cfg.system.particles)


def saved(path: str, option: str) -> dict:
    """A saved ``--json`` file with ``--physics`` results."""
    try:
        res = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise CompareError(f"{option} {path}: {exc}") from None
    if not (res.get("physics") or {}).get("activegran"):
        raise CompareError(f"{option} {path}: no --physics results in it")
    return res


def print_tables(paths: list[str]):
    """``--table``: the comparison of saved ``--json`` files again, as markdown."""
    for path in paths:
        res = saved(path, "--table")
        ph = res["physics"]
        print(f"\n{path}: I = {res.get('inertial_number')}, A = {ph.get('activity')}, "
              f"N = {res.get('particles')}, strain {ph.get('strain')} (after {ph.get('transient')}), "
              f"samples {ph['activegran']['samples']} / {ph['lammps']['samples']}\n")
        print(markdown_table(ph["activegran"], ph["lammps"], (ph.get("activity") or 0) > 0))


def median_rows(runs: list[list[dict]]) -> list[dict]:
    """The rows of the first round with each rate the median over the rounds (and all rates)."""
    out = []
    for k, row in enumerate(runs[0]):
        rates = [r[k]["rate"] for r in runs]
        out.append(dict(row, rate=float(np.median(rates)), rates=rates))
    return out


def print_throughput(rows: list[dict]):
    lam = {r["count"]: r["rate"] for r in rows if r["code"] == "LAMMPS"}
    print(f"\n{'code':<11} {'cores':>5} {'how':<32} {'N':>7} {'B':>4} {'particle-steps/s':>17} "
          f"{'activegran/LAMMPS':>18}")
    for r in rows:
        ratio = ""
        if r["code"] == "activegran" and r["count"] in lam:
            ratio = f"{r['rate'] / lam[r['count']]:.3f}"
        if r["code"] == "LAMMPS":
            how = f"{r['count']} MPI rank(s)"
        elif r.get("workers"):
            how = f"{r['workers']} processes x 1 thread"
        else:
            how = f"1 process x {r['count']} thread(s)"
        if r.get("parallel"):
            how += f", {r['parallel']}"
        print(f"{r['code']:<11} {r['count']:>5} {how:<32} {r['n']:>7} {r['b']:>4} {r['rate']:>17.4g} "
              f"{ratio:>18}")


def print_physics(ag: dict, lm: dict, cfg, strain: float, transient: float):
    active = cfg.flow.activity > 0
    print(f"\nsteady state (A = {cfg.flow.activity:g}): I = {cfg.flow.inertial_number:g}, "
          f"N = {cfg.system.particles}, strain {strain:g} (averaged after {transient:g}), "
          "same initial packing")
    print(f"{'':<20} {'activegran':>20} {'LAMMPS':>20} {'difference':>12} {'/ error':>8}")
    for label, key, a, ea, b, eb, diff, sig in comparison_rows(ag, lm, active):
        digits = 2 if key in ANGLE_PERIODS or key.startswith(("sum_", "com_")) else 4
        print(f"{label:<20} {pm(a, ea, digits):>20} {pm(b, eb, digits):>20} {diff:>+12.{digits}f} "
              f"{sig:>+8.2f}")
    print(f"{'samples':<20} {ag['samples']:>20} {lm['samples']:>20}")
    if active:
        for code, d in (("activegran", ag), ("LAMMPS", lm)):
            notes = [f"{k}: {d[k + '_note']}" for k in ("axis_ex", "angle_ev") if d.get(k + "_note")]
            floors = ", ".join(f"{k} {d.get(k + '_floor', np.nan):.3g}" for k in ("amp_ex", "amp_ev"))
            print(f"  {code}: noise floors {floors}" + ("; " + "; ".join(notes) if notes else ""))
    print("  mu = -sigma_xy/P from the contact stress alone in both (LAMMPS: compute pressure NULL "
          "pair,\n  whose xy is sum r^x f^y, activegran's sigma_yx: its mu from that is "
          f"{ag['mu_yx']:.4f}; LAMMPS's sigma_xy from its contact list gives {lm['mu_xy']:.4f}); "
          "Z from compute contact/atom\n  (from the contact list: "
          f"{lm['z_pairs']:.4f}); zeta: |f_t| >= mu_p F_n at the step's half-step velocities.")
    checks = (f"  checks: contact stress from the listed contacts vs compute pvir, largest "
              f"deviation {lm['check_contact']:.1e} P")
    if active:
        checks += f"; active virial (sum F e^a r^b) vs compute pact {lm['check_active']:.1e} P"
    print(checks + f"; LAMMPS box centre within {lm['box_centre']:.1e} of 0; contacts with "
          f"F_n = 0 (dashpot-limited) {lm['clipped_share']:.3f} of all")
    if "across_y" in lm:
        print(f"  LAMMPS contacts across the periodic y boundary: {lm['across_y']:.4f} of all, "
              f"against {lm['across_y_homogeneous']:.4f} for a packing homogeneous across it\n  "
              "(fix deform/pressure with remap v dilates the box at that boundary alone, and its "
              "ghosts carry dL_y/dt)")
    print(f"  LAMMPS setup-step sigma_yy/P {lm['setup_pressure']:.3f} (steps 0 and 1 run before "
          "fix deform/pressure has set its rates:\n  ghosts across y then lack the image velocity "
          "gamma_dot L_y, and the dashpots of those contacts inflate the stress)")
