"""The LAMMPS peer of activegran: the same model written as LAMMPS input, and the comparison of
the two codes' steady states (docs/performance.md, "Against LAMMPS"; scripts/compare_lammps.py
drives both).

LAMMPS is an optional benchmark / validation dependency, never a runtime one (:data:`INSTALL_HINT`).
Here is what needs no LAMMPS: the data file of an activegran packing (:func:`data_text`), the
input of the model with activegran's parameters (:func:`lammps_input`, with the contact law's
mapping in :func:`pair_coefficients`), running ``lmp`` and reading its log (:func:`run_lammps`,
:func:`loop_time`), and the comparison tables (:func:`comparison_rows`, :func:`markdown_table`,
:func:`seed_table`).  tests/test_lammps.py holds the files written to golden copies and reads a
recorded log.  The runs themselves: :mod:`activegran.lammps.install` (finding ``lmp`` and
``mpirun``), :mod:`activegran.lammps.worker` (activegran's side, in processes of its own),
:mod:`activegran.lammps.sampler` (LAMMPS's physics run through its Python module) and
:mod:`activegran.lammps.compare` (both codes' rounds and the printed tables).
"""

from __future__ import annotations

import math
import os
import re
import subprocess
from pathlib import Path

import numpy as np

INSTALL_HINT = "pip install 'lammps[mpi]==2025.7.22.4.0'"
# the active and swim virials and the origin term a comparison reads (components xx ... yy),
# and the axes' and centre of mass's sums it checks them by
VIRIAL_PARTS = tuple(f"{name}_{ab}" for name in ("active", "swim", "origin")
                     for ab in ("xx", "xy", "yx", "yy")) + ("sum_ex", "sum_ey", "com_x", "com_y")


class CompareError(RuntimeError):
    """A one-line problem (missing LAMMPS, a failed run, runs of different cases)."""


def diameter_types(diam, d_min, d_max, bins):
    """Atom type (1..T) of each grain from its diameter bin, and the bin-centre diameters."""
    if d_max <= d_min or bins <= 1:
        return np.ones(len(diam), dtype=int), np.array([0.5 * (d_min + d_max)])
    w = (d_max - d_min) / bins
    t = np.clip(np.floor((np.asarray(diam) - d_min) / w).astype(int), 0, bins - 1) + 1
    return t, d_min + (np.arange(bins) + 0.5) * w


def data_text(packing: dict, cfg, rate: float, bins: int) -> tuple[str, np.ndarray]:
    """LAMMPS data file (atom_style sphere, or hybrid sphere dipole with the body axes as unit
    dipoles in an active run; triclinic with xy = Lees-Edwards offset) of the activegran
    packing, velocities plus the affine profile u_x = gamma_dot y; and the diameter bins'
    centres (:func:`diameter_types`).  ``packing``: ``x, u, omega, diameter, theta, box``."""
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
    return "\n".join(lines) + "\n", centres


def write_data(path: Path, packing: dict, cfg, rate: float, bins: int) -> np.ndarray:
    """:func:`data_text` written to ``path``; returns the bins' centre diameters."""
    text, centres = data_text(packing, cfg, rate, bins)
    path.write_text(text)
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


def lammps_sample_steps(cfg, derived) -> tuple[int, int]:
    """LAMMPS steps between two samples (``run.observable_interval``, a multiple of the
    coordination's stride) and that stride."""
    sample = max(1, round(cfg.run.observable_interval / (derived.shear_rate * derived.time_step)))
    every_z = 10 if sample >= 20 else 1
    return max(every_z, (sample // every_z) * every_z), every_z


def lammps_input(cfg, derived, centres, *, warmup: int, steps: int, physics: bool,
                 sample_steps: int = 0, area: float = 0.0) -> str:
    """The LAMMPS input of the model of docs/model.md 2-5 with activegran's parameters.

    Lees-Edwards: triclinic box, ``fix deform/pressure ... xy erate/rescale gamma_dot`` (the tilt
    grows at gamma_dot * L_y(t), the current height, as activegran's offset) with ``remap v``
    (an atom crossing y changes u_x by gamma_dot L_y; ghosts carry the image velocity through
    ``comm_modify vel yes``).  Barostat: ``y pressure P gain`` with gain = 1/(K T_b), i.e.
    dL_y/dt = L_y (P_yy - P)/(K T_b), on the contact stress (``fix_modify press`` =
    ``compute pressure NULL pair``), or contact + kinetic (temp/deform) with ``barostat.stress =
    total``.  With ``remap v`` (which the tilt needs: one fix deform per run) the y dilation
    moves the periodic images only, so all of it happens across the y boundary, whose ghosts
    also carry dL_y/dt: fewer contacts act across that boundary than across any other line
    (activegran rescales the positions affinely; the physics run counts them, see README in
    media/lammps_active).  Locostat: ``fix momentum`` every step (activegran relaxes v_cm over
    8e-4 tau, near pinning).  Activity: unit dipoles as body axes turned by ``nve/sphere update dipole``,
    ``propel/self dipole F`` with its virial on (sum F e^a r^b, r unwrapped), which only
    ``compute pact`` (``pressure NULL fix``) reads; fix deform/pressure, momentum, enforce2d and
    the sampler's fix external (``fix_modify ... virial no``) add none.

    physics: samples every ``sample_steps`` (:func:`lammps_sample_steps`): ``fix ave/time`` of the
    contact stress (and the active virial) every step and of ``compute contact/atom`` every 10
    steps; ``compute pair/local force p1 p2 p4 p10 p11 cutoff radius`` (pairs that overlap: total
    normal force F_n with its dashpot, clipped at 0; tangential force f_t (x, y) and |f_t|;
    r_ij = x_i - x_j) and ``fix external pf/callback`` for :class:`LammpsSampler`.  The input
    then stops before ``run``: :func:`lammps_driver` sets the callback and runs.
    """
    active = cfg.flow.activity > 0
    rate = derived.shear_rate
    gain = 1.0 / (cfg.barostat.modulus * cfg.flow.pressure * derived.barostat_time)
    coeffs, _ = pair_coefficients(cfg, derived, centres)
    L = [
        "# generated by activegran.lammps (scripts/compare_lammps.py): activegran's model "
        "(docs/model.md 2-5) in LAMMPS",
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
              "fix_modify      propel virial yes   # sum F e^a r^b (r unwrapped): read by pact only"]
    if cfg.locostat.enabled:
        L.append("fix             locostat all momentum 1 linear 1 1 0")
    L.append("compute         pvir all pressure NULL pair   # contact stress, compression > 0")
    if active:
        L.append("compute         pact all pressure NULL fix    # the active virial (propel/self)")
    press = "pvir"
    if cfg.barostat.stress == "total":
        L += ["compute         tdef all temp/deform",
              "compute         ptot all pressure tdef ke pair   # contact + kinetic (non-affine)"]
        press = "ptot"
    shear = f"xy erate/rescale {rate:.16g}"
    if cfg.barostat.enabled:
        shear += f" y pressure {cfg.flow.pressure:.16g} {gain:.16g}"
    L += [f"fix             shear all deform/pressure 1 {shear} remap v",
          f"fix_modify      shear press {press}" if cfg.barostat.enabled else "",
          "thermo_style    custom step time c_pvir[2] c_pvir[4] ly xy",
          "thermo_modify   flush yes"]
    if physics:
        _, every_z = lammps_sample_steps(cfg, derived)
        pact = " c_pact[1] c_pact[2] c_pact[4]" if active else ""
        L += ["compute         cn all contact/atom",
              "compute         zmean all reduce ave c_cn",
              f"variable        phi equal {area:.16g}/(lx*ly)",
              f"fix             obs all ave/time 1 {sample_steps} {sample_steps} c_pvir[1] c_pvir[2] "
              f"c_pvir[4] v_phi{pact} file obs_stress.txt",
              f"fix             obsz all ave/time {every_z} {sample_steps // every_z} {sample_steps} "
              "c_zmean file obs_z.txt",
              "compute         contacts all pair/local force p1 p2 p4 p10 p11 cutoff radius",
              f"fix             sample all external pf/callback {sample_steps} {sample_steps}"
              "   # LammpsSampler, after propel: sees the step's whole force",
              "fix_modify      sample energy no virial no",
              f"thermo          {max(sample_steps, steps // 20)}",
              f"# run {steps}: issued by scripts/compare_lammps.py (lammps_driver) once the "
              "callback of fix sample is set"]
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


ANGLE_PERIODS = {"axis_ex": 180.0, "angle_ev": 360.0}   # differences of angles are wrapped


def comparison_rows(ag: dict, lm: dict, active: bool) -> list[tuple]:
    """(label, key, activegran value, error, LAMMPS value, error, difference, difference in
    units of the combined error) of each compared quantity.  An undetermined angle (amplitude
    not above its noise floor) is given by its raw value, without error, and marked ``raw``."""
    from activegran import observables

    spec = [("mu", "mu"), ("phi", "phi"), ("Z", "coordination"), ("zeta", "sliding_fraction"),
            ("delta_Z", "delta_z"), ("delta_sigma", "delta_sigma"), ("sigma_yy/P", "sigma_yy")]
    if active:
        spec += [("axis_ex [deg]", "axis_ex"), ("amp_ex", "amp_ex"), ("amp_ex noise floor", "amp_ex_floor"),
                 ("angle_ev [deg]", "angle_ev"), ("amp_ev", "amp_ev"),
                 ("amp_ev noise floor", "amp_ev_floor")]
        spec += [(f"{q}_{r}", f"{q}_{r}") for r in observables.READINGS
                 for q in ("pressure", "mu", "delta_sigma")]
        spec += [(f"{k}/P", k) for k in VIRIAL_PARTS if not k.startswith(("sum_", "com_"))]
        spec += [(k, k) for k in VIRIAL_PARTS if k.startswith(("sum_", "com_"))]
    rows = []
    for label, key in spec:
        vals = []
        for d in (ag, lm):
            v, e = d.get(key, np.nan), d.get(key + "_err", np.nan)
            if key in ANGLE_PERIODS and not np.isfinite(v):    # undetermined: the raw angle
                v, e = d.get(key + "_raw", np.nan), "raw"
            vals += [v, e]
        a, ea, b, eb = vals
        diff = b - a
        if key in ANGLE_PERIODS:
            per = ANGLE_PERIODS[key]
            diff = (diff + per / 2) % per - per / 2
        comb = math.hypot(*(x if isinstance(x, float) else np.nan for x in (ea, eb)))
        resolved = comb > 1e-9 * max(1.0, abs(a), abs(b))   # not a constant (phi at fixed volume)
        rows.append((label, key, a, ea, b, eb, diff, diff / comb if resolved else np.nan))
    return rows


def pm(v, e, digits=4) -> str:
    """``v +- e`` (``v (raw)`` for an undetermined angle's raw value; ``n/a`` for NaN)."""
    if not np.isfinite(v):
        return "n/a"
    if isinstance(e, str):
        return f"{v:.{digits}f} ({e})"
    return f"{v:.{digits}f} ± {e:.{digits}f}" if np.isfinite(e) else f"{v:.{digits}f}"


def markdown_table(ag: dict, lm: dict, active: bool) -> str:
    """The comparison of :func:`comparison_rows` as a markdown table."""
    lines = ["| quantity | activegran | LAMMPS | LAMMPS - activegran | / combined error |",
             "|---|---|---|---|---|"]
    for label, key, a, ea, b, eb, diff, sig in comparison_rows(ag, lm, active):
        digits = 2 if key in ANGLE_PERIODS or key.startswith(("sum_", "com_")) else 4
        lines.append(f"| {label} | {pm(a, ea, digits)} | {pm(b, eb, digits)} | {diff:+.{digits}f} | "
                     f"{sig:+.2f} |")
    return "\n".join(lines)


# --seeds: the quantities compared across runs (angles left out: their means are circular)
SEED_QUANTITIES = (("mu", "mu"), ("phi", "phi"), ("Z", "coordination"),
                   ("zeta", "sliding_fraction"), ("delta_Z", "delta_z"),
                   ("delta_sigma", "delta_sigma"), ("sigma_yy/P", "sigma_yy"),
                   ("amp_ex", "amp_ex"), ("amp_ev", "amp_ev"))


def seed_table(results: list[dict]) -> str:
    """``--seeds``: several runs of one case (I, A, N, strain; different packings) per code:
    each run's value, each code's mean with its standard error (the runs' standard deviation
    over sqrt(n): the spread the runs show, whatever the block errors of one run say), the
    difference of the means and that in units of the combined standard error."""
    if len(results) < 2:
        raise CompareError("--seeds needs at least two saved runs of the same case")
    case = {(r.get("inertial_number"), r["physics"].get("activity"), r.get("particles"),
             r["physics"].get("strain")) for r in results}
    if len(case) > 1:
        raise CompareError(f"--seeds: the runs are not of one case (I, A, N, strain): {sorted(case)}")
    n = len(results)
    lines = [f"{n} runs of I = {results[0].get('inertial_number')}, A = "
             f"{results[0]['physics'].get('activity')}, N = {results[0].get('particles')}",
             "",
             "| quantity | activegran runs | mean ± s.e. | LAMMPS runs | mean ± s.e. | "
             "LAMMPS - activegran | / combined s.e. |",
             "|---|---|---|---|---|---|---|"]
    for label, key in SEED_QUANTITIES:
        cells, stats_ = [], []
        for code in ("activegran", "lammps"):
            v = np.array([r["physics"][code].get(key, np.nan) for r in results], dtype=float)
            mean, se = float(v.mean()), float(v.std(ddof=1) / math.sqrt(n))
            cells += [", ".join(f"{x:.4f}" for x in v), f"{mean:.4f} ± {se:.4f}"]
            stats_.append((mean, se))
        (a, ea), (b, eb) = stats_
        comb = math.hypot(ea, eb)
        sig = (b - a) / comb if comb > 0 else np.nan
        lines.append(f"| {label} | {' | '.join(cells)} | {b - a:+.4f} | {sig:+.2f} |")
    return "\n".join(lines)
