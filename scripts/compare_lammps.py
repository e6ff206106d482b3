"""activegran against LAMMPS (GRANULAR, BROWNIAN): the same model, run side by side (docs/performance.md).

    python scripts/compare_lammps.py                          # throughput, N = 1000, 1 and 2 cores
    python scripts/compare_lammps.py --physics --strain 4     # + mu, phi, Z of both at I = 0.1
    python scripts/compare_lammps.py --ranks 1 --threads 1 --steps 2000 --keep

LAMMPS is an optional benchmark / validation dependency, never a runtime one:
``pip install 'lammps[mpi]==2025.7.22.4.0'`` (the wheel brings ``lmp``, and ``mpirun`` from the
``mpich`` wheel).  The script

1. prepares a packing with activegran (random gas compressed isotropically to P, docs/model.md 4b) in a
   subprocess and writes it, with the affine profile ``u_x = gamma_dot y``, as a LAMMPS data file
   (so both codes start shearing from the same grains, positions, spins and box);
2. writes the LAMMPS input of the same model and parameters (``in.shear``, see
   :func:`lammps_input` for the mapping, and ``docs/performance.md`` "Against LAMMPS");
3. throughput: times a fixed number of sheared steps in both codes, one after the other on the same
   machine -- activegran in a fresh subprocess per thread count (Taichi fixes its thread pool once
   per process), LAMMPS on each MPI rank count -- and prints particle-steps/s and the ratio;
4. ``--physics``: shears both from the same packing over ``--strain`` and prints the steady-state
   ``mu``, ``phi``, ``Z`` (and ``sigma_yy/P``) of both with block-average errors.

Active runs (``--set flow.activity=A``): stock LAMMPS runs the same active model with
``atom_style hybrid sphere dipole`` (the dipole is the body axis e_i, unit length, exported from
activegran's orientations), ``fix nve/sphere update dipole disc`` (the axis turns with the spin)
and ``fix propel/self dipole F`` (BROWNIAN package: f = F e_i, F = A P d) with ``fix_modify ...
virial no``, so that the active force adds nothing to the pressure the barostat holds, as in
activegran.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

import numpy as np

INSTALL_HINT = "pip install 'lammps[mpi]==2025.7.22.4.0'"
WORKER_TAG = "COMPARE_LAMMPS_RESULT "


class CompareError(RuntimeError):
    """A one-line problem (missing LAMMPS, a failed run)."""


# ----------------------------------------------------------------------------- config
def base_overrides(args) -> dict:
    """activegran config overrides shared by both codes (passive unless --set, the asked N, I, seed)."""
    from activegran.config import parse_override

    over = {"system.particles": args.particles, "flow.inertial_number": args.inertial_number,
            "flow.activity": 0.0, "system.seed": args.seed, "engine.arch": "cpu"}   # --set may
    # change the activity: both codes then run the active model
    over.update(dict(parse_override(s) for s in args.set))  # --set wins (and is then checked)
    return over


def load_config(overrides: dict):
    from activegran import config

    return config.load(overrides=overrides)


# ----------------------------------------------------------------------------- activegran side
def worker(spec: dict) -> dict:
    """Runs in its own process (one Taichi thread pool): prepare, export the packing, then
    either time ``Engine.advance`` (``bench``) or shear and summarise (``physics``)."""
    from activegran.simulation import Simulation

    over = dict(spec["overrides"])
    if spec["mode"] == "bench":
        from activegran.bench import PREPARATION

        over.update(PREPARATION)   # the quick preparation of activegran bench
    else:
        over.update({"run.strain": spec["strain"], "run.transient_strain": spec["transient"]})
    cfg = load_config(over)
    b = int(spec.get("batches", 1))
    t0 = time.perf_counter()
    sim = Simulation([cfg.replace(system__seed=cfg.system.seed + k) for k in range(b)],
                     threads=spec["threads"] or None)
    setup_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    prep = sim.prepare()
    prepare_s = time.perf_counter() - t0
    e = sim.engine
    if spec.get("packing"):
        fr = sim.frame(0)
        np.savez(spec["packing"], x=fr.position, u=fr.velocity, omega=e.omega.to_numpy()[0],
                 theta=e.theta.to_numpy()[0],
                 diameter=fr.diameter, box=np.array([fr.box.lx, fr.box.ly, fr.box.offset]),
                 phi=float(prep["area_fraction"][0]), z=float(prep["coordination"][0]),
                 p=float(prep["pressure"][0]))
    out = dict(mode=spec["mode"], threads=spec["threads"], batches=b, particles=cfg.system.particles,
               setup_s=round(setup_s, 3), prepare_s=round(prepare_s, 3), time_step=sim.dt,
               preparation=dict(phi=float(prep["area_fraction"][0]), z=float(prep["coordination"][0]),
                                p=float(prep["pressure"][0])))
    if spec["mode"] == "bench":
        sim.start_shear()
        e.advance(spec["warmup"])
        e.steps.to_numpy()  # sync
        steps = spec["steps"]
        if spec.get("go"):   # concurrent workers: say ready, then start together
            Path(spec["go"] + f".ready{spec['worker']}").touch()
            while not Path(spec["go"]).exists():
                time.sleep(0.001)
        t0 = time.perf_counter()
        e.advance(steps)
        e.steps.to_numpy()
        wall = time.perf_counter() - t0
        out.update(steps=steps, seconds=round(wall, 4), parallel=e.parallel,
                   particle_steps_per_s=cfg.system.particles * b * steps / wall)
        return out
    summary = sim.run()[0]
    from activegran import stats

    track = sim.tracks[0]
    kept = [s for s in track.samples if s["strain"] >= cfg.run.transient_strain]
    p = cfg.flow.pressure
    mu_yx, mu_yx_err = stats.block_average([-s["sigma_yx"] / p for s in kept], cfg.run.error_blocks)
    out.update({k: float(summary[k]) for k in (
        "mu", "mu_err", "phi", "phi_err", "coordination", "coordination_err", "sigma_yy",
        "sigma_yy_err", "sliding_fraction", "strain_averaged")})
    out.update(mu_yx=mu_yx, mu_yx_err=mu_yx_err, steps=int(summary["steps"]), samples=len(kept),
               seconds=round(sim.wall_time, 3),
               particle_steps_per_s=cfg.system.particles * summary["steps"] / sim.wall_time)
    return out


def _start_worker(spec: dict) -> subprocess.Popen:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(spec)]
    env = dict(os.environ)
    env.pop("ACTIVEGRAN_THREADS", None)  # the thread count is passed explicitly
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _worker_result(proc: subprocess.Popen, spec: dict, log, t0: float) -> dict:
    out, err = proc.communicate()
    log.write(out + err)
    for line in out.splitlines()[::-1]:
        if line.startswith(WORKER_TAG):
            res = json.loads(line[len(WORKER_TAG):])
            res["wall_process_s"] = round(time.perf_counter() - t0, 2)
            return res
    tail = (err or out).strip().splitlines()[-1:] or ["no output"]
    raise CompareError(f"activegran worker ({spec['mode']}, {spec['threads']} threads) failed: {tail[0]}")


def run_worker(spec: dict, log) -> dict:
    """This script again, as a subprocess running :func:`worker`; returns its JSON result."""
    t0 = time.perf_counter()
    return _worker_result(_start_worker(spec), spec, log, t0)


def run_concurrent(spec: dict, workers: int, workdir: Path, log) -> list[dict]:
    """``workers`` single-threaded subprocesses at once (what a sweep's local executor runs),
    their timed windows started together (each waits for the file ``go``)."""
    go = workdir / f"go-{os.getpid()}-{time.monotonic_ns()}"
    t0 = time.perf_counter()
    specs = [dict(spec, threads=1, go=str(go), worker=k, packing="") for k in range(workers)]
    procs = [_start_worker(s) for s in specs]
    try:
        while not all(Path(f"{go}.ready{k}").exists() for k in range(workers)):
            if any(p.poll() is not None for p in procs):
                break   # one failed before its timing: reported below
            time.sleep(0.01)
        go.touch()
        return [_worker_result(p, s, log, t0) for p, s in zip(procs, specs)]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        for f in [go] + [Path(f"{go}.ready{k}") for k in range(workers)]:
            f.unlink(missing_ok=True)


# ----------------------------------------------------------------------------- LAMMPS side
def find_lammps(explicit: str | None) -> str:
    """The ``lmp`` executable: --lmp, else next to this Python, else on PATH."""
    if explicit:
        path = shutil.which(explicit) or (explicit if Path(explicit).exists() else None)
        if not path:
            raise CompareError(f"--lmp {explicit}: no such executable")
        return path
    scripts = Path(sysconfig.get_path("scripts"))
    for cand in (scripts / "lmp", shutil.which("lmp")):
        if cand and Path(cand).exists():
            return str(cand)
    raise CompareError(f"LAMMPS is not installed (no lmp executable): {INSTALL_HINT}")


def find_mpirun(lmp: str, explicit: str | None) -> str | None:
    """``mpirun`` of the mpich wheel (next to Python or lmp), else on PATH; None if absent."""
    if explicit:
        return shutil.which(explicit) or explicit
    for d in (Path(sysconfig.get_path("scripts")), Path(lmp).resolve().parent):
        for name in ("mpirun", "mpiexec"):
            if (d / name).exists():
                return str(d / name)
    return shutil.which("mpirun") or shutil.which("mpiexec")


def check_lammps(lmp: str, active: bool = False) -> str:
    """Version line; raises if GRANULAR or fix deform/pressure (EXTRA-FIX) is missing, or (an
    active run) fix propel/self (BROWNIAN) or the dipole atom style."""
    try:
        proc = subprocess.run([lmp, "-h"], capture_output=True, text=True, timeout=120)
    except OSError as exc:
        raise CompareError(f"cannot run {lmp}: {exc}; {INSTALL_HINT}") from None
    text = proc.stdout
    if "Large-scale Atomic/Molecular" not in text:
        raise CompareError(f"{lmp} -h did not answer like LAMMPS: {INSTALL_HINT}")
    styles = ("granular", "deform/pressure", "contact/atom", "enforce2d")
    if active:
        styles += ("propel/self", "dipole", "hybrid")
    for style in styles:
        if not re.search(rf"(^|\s){re.escape(style)}(\s|$)", text, re.M):
            raise CompareError(f"{lmp} lacks the style {style!r} (GRANULAR / EXTRA-FIX / "
                               f"BROWNIAN / DIPOLE packages): "
                               f"{INSTALL_HINT}")
    m = re.search(r"Large-scale Atomic/Molecular Massively Parallel Simulator - (.+)", text)
    return m.group(1).strip() if m else "unknown version"


def diameter_types(diam, d_min, d_max, bins):
    """Atom type (1..T) of each grain from its diameter bin, and the bin-centre diameters."""
    if d_max <= d_min or bins <= 1:
        return np.ones(len(diam), dtype=int), np.array([0.5 * (d_min + d_max)])
    w = (d_max - d_min) / bins
    t = np.clip(np.floor((np.asarray(diam) - d_min) / w).astype(int), 0, bins - 1) + 1
    return t, d_min + (np.arange(bins) + 0.5) * w


def write_data(path: Path, packing: dict, cfg, rate: float, bins: int):
    """LAMMPS data file (atom_style sphere, or hybrid sphere dipole with the body axes as unit
    dipoles in an active run; triclinic with xy = Lees-Edwards offset) of the activegran
    packing, velocities plus the affine profile u_x = gamma_dot y."""
    x, u, omega, diam = packing["x"], packing["u"], packing["omega"], packing["diameter"]
    lx, ly, offset = (float(v) for v in packing["box"])
    types, centres = diameter_types(diam, cfg.system.diameter_min, cfg.system.diameter_max, bins)
    rho = cfg.system.density
    lines = [f"activegran packing for scripts/compare_lammps.py (N = {len(diam)}, I = "
             f"{cfg.flow.inertial_number:g}); density column is per volume and reset by set density/disc",
             "", f"{len(diam)} atoms", f"{len(centres)} atom types", "",
             f"{-lx / 2:.16g} {lx / 2:.16g} xlo xhi", f"{-ly / 2:.16g} {ly / 2:.16g} ylo yhi",
             "-0.5 0.5 zlo zhi", f"{offset:.16g} 0 0 xy xz yz", ""]
    if cfg.flow.activity > 0:
        # id type x y z diameter density q mux muy muz (hybrid sphere dipole)
        th = packing["theta"]
        lines += ["Atoms # hybrid sphere dipole", ""]
        lines += [f"{i + 1} {types[i]} {x[i, 0]:.16g} {x[i, 1]:.16g} 0 {diam[i]:.16g} {rho:.16g} 0 "
                  f"{math.cos(th[i]):.16g} {math.sin(th[i]):.16g} 0" for i in range(len(diam))]
    else:
        # id type diameter density x y z  (LAMMPS wraps periodic coordinates on reading)
        lines += ["Atoms # sphere", ""]
        lines += [f"{i + 1} {types[i]} {diam[i]:.16g} {rho:.16g} {x[i, 0]:.16g} {x[i, 1]:.16g} 0"
                  for i in range(len(diam))]
    lines += ["", "Velocities", ""]
    lines += [f"{i + 1} {u[i, 0] + rate * x[i, 1]:.16g} {u[i, 1]:.16g} 0 0 0 {omega[i]:.16g}"
              for i in range(len(diam))]
    path.write_text("\n".join(lines) + "\n")
    return centres


def pair_coefficients(cfg, derived, centres) -> tuple[list[str], str]:
    """``pair_coeff`` lines of the contact law (docs/model.md 3) and a note on the damping mapping.

    hooke k_n; tangential linear_history k_t 0 mu_p (no tangential dashpot); limit_damping
    (never attractive).  Normal dashpot gamma_n = 2 b sqrt(k_n m_eff):
    * calibration ``standard`` (b < 1): LAMMPS ``damping coeff_restitution e`` is exactly that
      (it sets 2 b = -2 ln e / sqrt(pi^2 + ln^2 e) and multiplies by sqrt(m_eff k_n));
    * calibration ``exact`` (b = 1.243 at e = 0.1, over-damped, outside what coeff_restitution can
      express): ``damping mass_velocity`` (gamma_n = eta m_eff, true m_eff of the pair) with
      eta = 2 b sqrt(k_n / m_eff) taken at the bin-centre diameters of the two atom types.
    """
    c = cfg.contact
    kn, kt, mu = c.stiffness, derived.tangential_stiffness, c.friction
    tail = f"tangential linear_history {kt:.16g} 0.0 {mu:.16g} limit_damping"
    if c.damping_calibration == "standard":
        return ([f"pair_coeff * * hooke {kn:.16g} {c.restitution:.16g} damping coeff_restitution "
                 f"{tail}"], f"coeff_restitution e = {c.restitution:g} (b = {derived.damping_ratio:.4f})")
    mass = cfg.system.density * math.pi * np.asarray(centres) ** 2 / 4
    lines = []
    for i in range(len(centres)):
        for j in range(i, len(centres)):
            m_eff = mass[i] * mass[j] / (mass[i] + mass[j])
            eta = 2 * derived.damping_ratio * math.sqrt(kn / m_eff)
            lines.append(f"pair_coeff {i + 1} {j + 1} hooke {kn:.16g} {eta:.16g} "
                         f"damping mass_velocity {tail}")
    w = (cfg.system.diameter_max - cfg.system.diameter_min) / max(len(centres), 1)
    return lines, (f"mass_velocity, eta = 2 b sqrt(k_n/m_eff) on {len(centres)} diameter bins of "
                   f"width {w:.3g} d (b = {derived.damping_ratio:.4f}; gamma_n within ~"
                   f"{100 * w / (2 * cfg.system.diameter_min):.1f} % of the exact pair value)")


def lammps_input(cfg, derived, centres, *, warmup: int, steps: int, physics: bool,
                 sample_steps: int = 0, area: float = 0.0) -> str:
    """The LAMMPS input of the model of docs/model.md 2-5 with activegran's parameters.

    Lees-Edwards: triclinic box, ``fix deform/pressure ... xy erate/rescale gamma_dot`` (the tilt
    grows at gamma_dot * L_y(t), the current height, as activegran's offset) with ``remap v``
    (an atom crossing y changes u_x by gamma_dot L_y; ghosts carry the image velocity through
    ``comm_modify vel yes``).  Barostat: ``y pressure P gain`` with gain = 1/(K T_b), i.e.
    dL_y/dt = L_y (P_yy - P)/(K T_b), on the virial (contact) stress (``fix_modify press``), or
    contact + kinetic (temp/deform) with ``barostat.stress = total``.  Locostat: ``fix momentum``
    every step (activegran relaxes v_cm over 8e-4 tau, near pinning).  Activity: unit dipoles
    as body axes turned by ``nve/sphere update dipole``, ``propel/self dipole F`` with its virial
    off (the barostat holds the contact stress, as activegran's).
    """
    active = cfg.flow.activity > 0
    rate = derived.shear_rate
    gain = 1.0 / (cfg.barostat.modulus * cfg.flow.pressure * derived.barostat_time)
    coeffs, _ = pair_coefficients(cfg, derived, centres)
    L = [
        "# generated by scripts/compare_lammps.py: activegran's model (docs/model.md 2-5) in LAMMPS",
        f"# N = {cfg.system.particles}, I = {cfg.flow.inertial_number:g}, gamma_dot = {rate:.6g}, "
        f"P = {cfg.flow.pressure:g}, k_n = {cfg.contact.stiffness:g}, "
        f"k_t = {derived.tangential_stiffness:g}, "
        f"mu_p = {cfg.contact.friction:g}, e = {cfg.contact.restitution:g} "
        f"({cfg.contact.damping_calibration}), dt = {derived.time_step:.6g}, "
        f"A = {cfg.flow.activity:g} (F = {derived.active_force:.6g})",
        "units           lj",
        "dimension       2",
        "atom_style      hybrid sphere dipole" if active else "atom_style      sphere",
        "boundary        p p p",
        "comm_modify     vel yes",
        "read_data       packing.data",
        f"set             group all density/disc {cfg.system.density:.16g}   # m = rho pi d^2/4",
        f"timestep        {derived.time_step:.16g}",
        f"neighbor        {cfg.engine.skin:g} bin",
        "neigh_modify    delay 0 every 1 check yes",
        "pair_style      granular",
        *coeffs,
        "fix             integrate all nve/sphere update dipole disc   # M = m d^2/8" if active
        else "fix             integrate all nve/sphere disc   # M = m d^2/8",
        "fix             plane all enforce2d",
    ]
    if active:
        L += [f"fix             propel all propel/self dipole {derived.active_force:.16g}",
              "fix_modify      propel virial no   # the active force is not in the pressure"]
    if cfg.locostat.enabled:
        L.append("fix             locostat all momentum 1 linear 1 1 0")
    L.append("compute         pvir all pressure NULL virial   # contact stress, compression > 0")
    press = "pvir"
    if cfg.barostat.stress == "total":
        L += ["compute         tdef all temp/deform",
              "compute         ptot all pressure tdef   # contact + kinetic (non-affine)"]
        press = "ptot"
    shear = f"xy erate/rescale {rate:.16g}"
    if cfg.barostat.enabled:
        shear += f" y pressure {cfg.flow.pressure:.16g} {gain:.16g}"
    L += [f"fix             shear all deform/pressure 1 {shear} remap v",
          f"fix_modify      shear press {press}" if cfg.barostat.enabled else "",
          "thermo_style    custom step time c_pvir[2] c_pvir[4] ly xy",
          "thermo_modify   flush yes"]
    if physics:
        every_z = 10 if sample_steps >= 20 else 1
        sample_steps = max(every_z, (sample_steps // every_z) * every_z)
        L += ["compute         cn all contact/atom",
              "compute         zmean all reduce ave c_cn",
              f"variable        phi equal {area:.16g}/(lx*ly)",
              f"fix             obs all ave/time 1 {sample_steps} {sample_steps} c_pvir[1] c_pvir[2] "
              "c_pvir[4] v_phi file obs_stress.txt",
              f"fix             obsz all ave/time {every_z} {sample_steps // every_z} {sample_steps} "
              "c_zmean file obs_z.txt",
              f"thermo          {max(sample_steps, steps // 20)}",
              f"run             {steps}"]
    else:
        L += [f"thermo          {max(1, warmup + steps)}",
              f"run             {warmup}",
              f"run             {steps}"]
    return "\n".join(line for line in L if line) + "\n"


def run_lammps(lmp: str, mpirun: str | None, ranks: int, workdir: Path, script: str, tag: str) -> str:
    """Run ``in.<tag>`` in workdir on ``ranks`` MPI ranks; returns the log text."""
    (workdir / f"in.{tag}").write_text(script)
    cmd = [lmp, "-in", f"in.{tag}", "-log", f"log.{tag}", "-screen", "none", "-nocite"]
    if ranks > 1:
        if not mpirun:
            raise CompareError(f"{ranks} ranks need mpirun (not found; the mpich wheel brings one: "
                               f"{INSTALL_HINT})")
        cmd = [mpirun, "-np", str(ranks), *cmd]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True, env=env)
    log_path = workdir / f"log.{tag}"
    log = log_path.read_text() if log_path.exists() else ""
    if proc.returncode != 0 or "ERROR" in log:
        err = [ln for ln in (log + proc.stdout + proc.stderr).splitlines() if "ERROR" in ln]
        msg = err[0] if err else (proc.stderr.strip().splitlines() or [f"exit code {proc.returncode}"])[-1]
        raise CompareError(f"LAMMPS ({tag}, {ranks} ranks) failed: {msg.strip()} (see {log_path})")
    return log


def loop_time(log: str) -> tuple[float, int, int]:
    """(seconds, steps, atoms) of the last ``run`` from its 'Loop time' line."""
    hits = re.findall(r"Loop time of ([\d.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", log)
    if not hits:
        raise CompareError("no 'Loop time' line in the LAMMPS log")
    t, _, s, n = hits[-1]
    return float(t), int(s), int(n)


def lammps_physics(workdir: Path, cfg, derived, transient: float) -> dict:
    """Steady-state averages from the ave/time files (same samples and blocks as activegran)."""
    from activegran import stats

    st = np.loadtxt(workdir / "obs_stress.txt", comments="#", ndmin=2)
    zz = np.loadtxt(workdir / "obs_z.txt", comments="#", ndmin=2)
    strain = st[:, 0] * derived.time_step * derived.shear_rate
    keep = strain >= transient
    zmap = dict(zip(zz[:, 0].astype(int), zz[:, 1]))
    p = cfg.flow.pressure
    blocks = cfg.run.error_blocks
    out = {}
    for key, values in (("mu", -st[keep, 3] / p), ("phi", st[keep, 4]), ("sigma_yy", st[keep, 2] / p),
                        ("coordination", [zmap.get(int(s), np.nan) for s in st[keep, 0]])):
        out[key], out[key + "_err"] = stats.block_average(values, blocks)
    out["samples"] = int(keep.sum())
    out["strain_averaged"] = float(strain[keep][-1] - transient) if keep.any() else 0.0
    return out


# ----------------------------------------------------------------------------- report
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
    print(f"\nsteady state (A = {cfg.flow.activity:g}): I = {cfg.flow.inertial_number:g}, "
          f"N = {cfg.system.particles}, strain {strain:g} (averaged after {transient:g}), "
          "same initial packing")
    print(f"{'':<12} {'activegran':>20} {'LAMMPS':>20} {'difference':>12}")

    def pm(d, k):
        v, e = d[k], d.get(k + "_err", float("nan"))
        return f"{v:.4f} ± {e:.4f}" if np.isfinite(e) else f"{v:.4f}"

    for label, key in (("mu", "mu"), ("phi", "phi"), ("Z", "coordination"), ("sigma_yy/P", "sigma_yy")):
        diff = lm[key] - ag[key]
        print(f"{label:<12} {pm(ag, key):>20} {pm(lm, key):>20} {diff:>+12.4f}")
    print(f"{'samples':<12} {ag['samples']:>20} {lm['samples']:>20}")
    print("  mu = -sigma_xy/P from the contact stress alone in both (LAMMPS: compute pressure NULL "
          "virial,\n  whose xy is sum r^x f^y, activegran's sigma_yx: its mu from that is "
          f"{ag['mu_yx']:.4f}); Z from compute contact/atom.")


# ----------------------------------------------------------------------------- main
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
    p.add_argument("--physics", action="store_true", help="also compare mu, phi, Z in steady state")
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
    p.add_argument("--worker", help=argparse.SUPPRESS)
    return p


def check_args(args, cfg):
    if cfg.engine.arch != "cpu":
        raise CompareError("the comparison runs activegran on the CPU (engine.arch = cpu)")
    if args.physics and not 0 <= args.transient < args.strain:
        raise CompareError(f"--transient {args.transient} must lie in [0, --strain {args.strain})")
    if args.repeat < 1:
        raise CompareError(f"--repeat {args.repeat}: give at least 1")
    if any(w < 2 for w in args.workers):
        raise CompareError("--workers counts concurrent processes: each must be >= 2")
    if args.no_throughput and not args.physics:
        raise CompareError("--no-throughput leaves nothing to do without --physics")


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    if args.worker:
        res = worker(json.loads(args.worker))
        print(WORKER_TAG + json.dumps(res), flush=True)
        return 0
    from activegran import units

    over = base_overrides(args)
    cfg = load_config(over)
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
                results["physics"] = physics(args, cfg, d, over, lmp, mpirun, workdir, log)
            ok = True
        finally:
            if args.json:
                Path(args.json).write_text(json.dumps(results, indent=1, default=float) + "\n")
            if args.keep or not ok:
                print(f"\nLAMMPS work directory kept: {workdir}")
            elif not args.workdir:
                shutil.rmtree(workdir, ignore_errors=True)
    return 0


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


def physics(args, cfg, d, over, lmp, mpirun, workdir, log) -> dict:
    packing = workdir / "packing_physics.npz"
    t = args.threads[0]
    total_steps = math.ceil(args.strain / (d.shear_rate * d.time_step))
    print(f"\nphysics: activegran ({t} thread(s)): preparation + strain {args.strain:g} "
          f"({total_steps} steps) ...", flush=True)
    spec = dict(mode="physics", overrides=over, threads=t, strain=args.strain,
                transient=args.transient, packing=str(packing))
    ag = run_worker(spec, log)
    pk = dict(np.load(packing))
    print(f"  packing: phi = {float(pk['phi']):.4f}, Z = {float(pk['z']):.3f}, p = {float(pk['p']):.4f}; "
          f"activegran shear {ag['seconds']:.1f} s", flush=True)
    centres = write_data(workdir / "packing.data", pk, cfg, d.shear_rate, args.type_bins)
    _, note = pair_coefficients(cfg, d, centres)
    area = float(np.sum(np.pi * pk["diameter"] ** 2 / 4))
    sample = max(1, round(cfg.run.observable_interval / (d.shear_rate * d.time_step)))
    script = lammps_input(cfg, d, centres, warmup=0, steps=total_steps, physics=True,
                          sample_steps=sample, area=area)
    r = args.ranks[0]
    print(f"physics: LAMMPS ({r} rank(s)), {total_steps} steps; damping: {note} ...", flush=True)
    t0 = time.perf_counter()
    run_lammps(lmp, mpirun, r, workdir, script, "physics")
    lam_s = time.perf_counter() - t0
    lm = lammps_physics(workdir, cfg, d, args.transient)
    print_physics(ag, lm, cfg, args.strain, args.transient)
    print(f"  wall: activegran {ag['seconds']:.1f} s ({t} thread(s)), LAMMPS {lam_s:.1f} s ({r} rank(s))")
    return dict(activegran=ag, lammps=lm, lammps_seconds=lam_s, damping=note)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except CompareError as exc:
        print(f"compare_lammps: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("compare_lammps: interrupted", file=sys.stderr)
        sys.exit(130)
