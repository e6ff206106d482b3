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

from activegran.lammps import (  # noqa: F401 (the peer's API, used below and by tests)
    ANGLE_PERIODS,
    INSTALL_HINT,
    SEED_QUANTITIES,
    VIRIAL_PARTS,
    CompareError,
    comparison_rows,
    data_text,
    diameter_types,
    lammps_input,
    lammps_sample_steps,
    loop_time,
    markdown_table,
    pair_coefficients,
    pm,
    run_lammps,
    seed_table,
    write_data,
)
from activegran.observables import active_virial_np as active_snapshot
from activegran.observables import amplitude_errors
from activegran.observables import orientation_histograms_np as orientation_histograms

WORKER_TAG = "COMPARE_LAMMPS_RESULT "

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


# ----------------------------------------------------------------------------- shared observables
SLIDING_TOLERANCE = 1e-9   # LAMMPS rescales a sliding contact's |f_t| to mu_p F_n (to rounding)


# keys of activegran's steady-state summary that both codes report
SUMMARY_KEYS = ("mu", "phi", "coordination", "sliding_fraction", "delta_z", "delta_sigma", "sigma_yy",
                "sigma_xx")
ORIENTATION_KEYS = ("axis_ex", "amp_ex", "angle_ev", "amp_ev")


# ----------------------------------------------------------------------------- activegran side
def worker(spec: dict) -> dict:
    """Runs in its own process (one Taichi thread pool): prepare, export the packing, then
    either time ``Engine.advance`` (``bench``) or shear and summarise (``physics``)."""
    from activegran.bench import launched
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
        forms0 = launched(e)
        t0 = time.perf_counter()
        e.advance(steps)
        e.steps.to_numpy()
        wall = time.perf_counter() - t0
        out.update(steps=steps, seconds=round(wall, 4), parallel=e.parallel,
                   forms={f: n - forms0[f] for f, n in launched(e).items()},
                   particle_steps_per_s=cfg.system.particles * b * steps / wall)
        return out
    p = cfg.flow.pressure
    snaps = []   # per sample: the active virial of the configuration (active_snapshot)

    def snapshot(s, _step):
        while len(snaps) < len(s.tracks[0].samples):
            snaps.append(activegran_snapshot(s))

    summary = sim.run(callback=snapshot)[0]
    from activegran import observables, stats

    track = sim.tracks[0]
    keep = [k for k, s in enumerate(track.samples) if s["strain"] >= cfg.run.transient_strain]
    kept = [track.samples[k] for k in keep]
    blocks = cfg.run.error_blocks
    mu_yx, mu_yx_err = stats.block_average([-s["sigma_yx"] / p for s in kept], blocks)
    keys = SUMMARY_KEYS + tuple(f"{q}_{r}" for r in observables.READINGS
                                for q in ("pressure", "mu", "delta_sigma"))
    for key in keys:
        out[key], out[key + "_err"] = float(summary[key]), float(summary[key + "_err"])
    for key in ("sigma_yy", "sigma_xx"):   # in units of P, as the LAMMPS side
        out[key], out[key + "_err"] = out[key] / p, out[key + "_err"] / p
    for key, value in summary.items():
        if key.startswith(ORIENTATION_KEYS):
            out[key] = value if isinstance(value, str) else float(value)
    bins = cfg.engine.histogram_bins
    out.update(amplitude_errors(np.array([track.hist_x[k] for k in keep]).reshape(-1, bins),
                                np.array([track.hist_v[k] for k in keep]).reshape(-1, bins), blocks))
    # the active and swim virial from the readings of the step means (ca - c, cs - c), and what
    # the sample-step snapshots give for the rest (yx, the origin part, the axes, the centre)
    series = {}
    for name, r in (("active", "ca"), ("swim", "cs")):
        series[f"{name}_xy"] = [s["mu"] - s[f"mu_{r}"] for s in kept]
        series[f"{name}_yy"] = [s[f"pressure_{r}"] - s["sigma_yy"] / p for s in kept]
        series[f"{name}_xx"] = [s[f"delta_sigma_{r}"] + s[f"pressure_{r}"] - s["sigma_xx"] / p
                                for s in kept]
    for key in VIRIAL_PARTS:
        if key not in series:
            scale = 1.0 if key.startswith(("sum_", "com_")) else 1.0 / p
            series[key] = [snaps[k][key] * scale for k in keep if k < len(snaps)]
    for key, values in series.items():
        out[key], out[key + "_err"] = stats.block_average(values, blocks)
    out.update(mu_yx=mu_yx, mu_yx_err=mu_yx_err, steps=int(summary["steps"]), samples=len(kept),
               strain_averaged=float(summary["strain_averaged"]), seconds=round(sim.wall_time, 3),
               particle_steps_per_s=cfg.system.particles * summary["steps"] / sim.wall_time)
    return out


def activegran_snapshot(sim) -> dict:
    """:func:`active_snapshot` of system 0 of a Simulation (its unwrapped positions, axes,
    positions at the shear start, present active force)."""
    e = sim.engine
    th = e.theta.to_numpy()[0]
    area = float(e.lx.to_numpy()[0] * e.ly.to_numpy()[0])
    return active_snapshot(np.column_stack([np.cos(th), np.sin(th)]), e.unwrapped_positions()[0],
                           e.x_start.to_numpy()[0], e.mass.to_numpy()[0],
                           float(e.force_now.to_numpy()[0]), area)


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


class LammpsSampler:
    """The callback of ``fix sample`` (fix external) in the LAMMPS physics run: called at the
    post-force stage of step 0 (the positions at the shear start, by atom ID) and of every sample
    step, after the pair forces and the active force (``fix sample`` is defined after ``propel``).

    At that stage the positions, the contact list and the half-step velocities (ghosts with their
    Lees-Edwards image velocity) are those the step's forces came from, so ``compute contacts``
    (pair/local, through ``single()``) gives each contact's F_n and |f_t| as the step had them:
    a contact slides when |f_t| >= mu_p F_n (1 - SLIDING_TOLERANCE) -- LAMMPS rescales it to the
    Coulomb limit, activegran counts the trial force above it; F_n = 0 counts as sliding in both.
    The full-step velocities are u + (dt/2) f/m (what nve/sphere's final_integrate makes; fix
    momentum then shifts every grain alike, which the non-affine frame removes again).  Per
    sample it keeps the orientation histograms, the kinetic stress, zeta, the active virial
    (:func:`active_snapshot`, unwrapped ``x + ix L_x + iy xy``, ``y + iy L_y``), the share of
    the contacts across the periodic y boundary (:meth:`boundary_contacts`) and checks:
    the contact stress summed over the listed contacts against ``compute pvir``, and the active
    virial against ``compute pact``.  Exceptions are kept and re-raised after the run (ctypes
    would swallow them)."""

    def __init__(self, lmp, spec: dict):
        self.lmp = lmp
        self.mu_p = float(spec["friction"])
        self.force = float(spec["active_force"])
        self.rate = float(spec["shear_rate"])
        self.dt = float(spec["time_step"])
        self.bins = int(spec["bins"])
        self.img = {k: int(lmp.extract_setting(k)) for k in ("IMGMASK", "IMGMAX", "IMGBITS")}
        self.r0 = None
        self.setup: dict = {}   # compute pvir of the setup step
        self.rows: list[dict] = []
        self.error: str | None = None

    def __call__(self, _caller, step, nlocal, tag, _x, fext):
        fext[:] = 0.0   # fix external adds this to the forces: nothing
        if self.error is None:
            try:
                self.sample(int(step), int(nlocal), np.asarray(tag).reshape(-1))
            except Exception as exc:   # noqa: BLE001 -- reported after the run
                import traceback

                self.error = f"{exc!r} at step {step}\n{traceback.format_exc()}"

    def sample(self, step: int, n: int, tag):
        from lammps import LMP_STYLE_GLOBAL, LMP_STYLE_LOCAL, LMP_TYPE_ARRAY, LMP_TYPE_VECTOR

        lmp, img = self.lmp, self.img
        lo, hi, xy, _, _, _, _ = lmp.extract_box()
        lx, ly = hi[0] - lo[0], hi[1] - lo[1]
        area = lx * ly
        order = np.argsort(tag)
        atom = {k: np.array(lmp.numpy.extract_atom(k))[:n][order] for k in ("x", "v", "f", "rmass", "image")}
        x, v, f, m = atom["x"][:, :2], atom["v"][:, :2], atom["f"][:, :2], atom["rmass"]
        im = atom["image"].astype(np.int64)
        ix = (im & img["IMGMASK"]) - img["IMGMAX"]
        iy = ((im >> img["IMGBITS"]) & img["IMGMASK"]) - img["IMGMAX"]
        r = np.column_stack([x[:, 0] + ix * lx + iy * xy, x[:, 1] + iy * ly])
        pvir = np.array(lmp.numpy.extract_compute("pvir", LMP_STYLE_GLOBAL, LMP_TYPE_VECTOR))
        if step == 0:   # the setup step: where the shear starts
            self.r0 = r
            self.setup = dict(pxx=pvir[0], pyy=pvir[1], pxy=pvir[3])
            return
        row = dict(step=step, box_centre_x=0.5 * (lo[0] + hi[0]), box_centre_y=0.5 * (lo[1] + hi[1]))
        # contacts: F_n, f_t (x, y), |f_t|, r_ij (x, y) of the pairs that overlap
        pl = lmp.numpy.extract_compute("contacts", LMP_STYLE_LOCAL, LMP_TYPE_ARRAY)
        pl = np.zeros((0, 6)) if pl is None else np.array(pl).reshape(-1, 6)
        fn, ftx, fty, ft, dx, dy = pl.T
        slides = ft >= self.mu_p * fn * (1.0 - SLIDING_TOLERANCE)
        row.update(contacts=len(fn), sliding=int(slides.sum()), clipped=int(np.sum(fn <= 0.0)),
                   zeta=float(slides.mean()) if len(fn) else 0.0, z_pairs=2.0 * len(fn) / n)
        row["across_y"], row["across_y_homogeneous"] = self.boundary_contacts(n, lo[1], hi[1], dy, ly)
        dist = np.hypot(dx, dy)
        fx = fn * dx / np.where(dist > 0, dist, 1) + ftx
        fy = fn * dy / np.where(dist > 0, dist, 1) + fty
        row.update(sigma_xx=np.sum(fx * dx) / area, sigma_yy=np.sum(fy * dy) / area,
                   sigma_xy=np.sum(fx * dy) / area, sigma_yx=np.sum(fy * dx) / area)
        row["check_contact"] = float(max(abs(row["sigma_xx"] - pvir[0]), abs(row["sigma_yy"] - pvir[1]),
                                         abs(row["sigma_yx"] - pvir[3])))
        # the full-step, non-affine velocities: kinetic stress and the e-v histogram
        u = v + 0.5 * self.dt * f / m[:, None]
        w = u.copy()
        w[:, 0] -= self.rate * x[:, 1]
        mass = m.sum()
        vcm = (m[:, None] * w).sum(axis=0) / mass
        kin = (np.einsum("i,ia,ib->ab", m, w, w) - mass * np.outer(vcm, vcm)) / area
        row.update(kinetic_xx=kin[0, 0], kinetic_xy=kin[0, 1], kinetic_yy=kin[1, 1])
        if self.force > 0:
            e = np.array(lmp.numpy.extract_atom("mu"))[:n][order][:, :2]
            row["hist_x"], row["hist_v"] = orientation_histograms(np.arctan2(e[:, 1], e[:, 0]), e,
                                                                  w - vcm, self.bins)
            row.update(active_snapshot(e, r, self.r0, m, self.force, area))
            pact = np.array(lmp.numpy.extract_compute("pact", LMP_STYLE_GLOBAL, LMP_TYPE_VECTOR))
            row["check_active"] = float(max(abs(row["active_xx"] - pact[0]), abs(row["active_yy"] - pact[1]),
                                            abs(row["active_xy"] - pact[3])))
        self.rows.append(row)

    def boundary_contacts(self, n: int, ylo: float, yhi: float, dy, ly: float) -> tuple[float, float]:
        """The share of the contacts that act across the periodic y boundary (a partner image
        outside [ylo, yhi) in the contact list), and the share a packing homogeneous across that
        line would have, mean |r_ij^y| / L_y."""
        lmp = self.lmp
        nlist = lmp.numpy.get_neighlist(lmp.find_compute_neighlist("contacts"))
        nall = n + int(lmp.extract_global("nghost"))
        x = np.array(lmp.numpy.extract_atom("x", nelem=nall))[:, :2]
        rad = np.array(lmp.numpy.extract_atom("radius", nelem=nall))
        pairs = [(i, np.asarray(js)) for i, js in (nlist.get(k) for k in range(nlist.size))]
        if not pairs or len(dy) == 0:
            return 0.0, 0.0
        ii = np.concatenate([np.full(len(js), i) for i, js in pairs])
        jj = np.concatenate([js for _, js in pairs]) & 0x1FFFFFFF   # NEIGHMASK
        d = x[ii] - x[jj]
        touch = (d * d).sum(axis=1) < (rad[ii] + rad[jj]) ** 2
        yj = x[jj[touch], 1]
        across = np.sum((jj[touch] >= n) & ((yj < ylo) | (yj >= yhi)))
        return float(across / max(touch.sum(), 1)), float(np.mean(np.abs(dy)) / ly)

    def arrays(self) -> dict:
        """The samples as arrays, one row per sample step (for np.savez)."""
        out = {k: np.array([row[k] for row in self.rows]) for k in (self.rows[0] if self.rows else {})}
        out.update({f"setup_{k}": np.array(v) for k, v in self.setup.items()})
        return out


def lammps_driver(spec: dict) -> dict:
    """Runs in its own process (``--lammps-driver``): the physics input ``in.physics`` of the
    work directory through the ``lammps`` Python module on one process, with
    :class:`LammpsSampler` as the callback of ``fix sample``; writes ``samples_lammps.npz``."""
    try:
        from lammps import lammps
    except (ImportError, OSError) as exc:
        raise CompareError(f"the lammps Python module does not load ({exc}): {INSTALL_HINT}") from None
    os.chdir(spec["workdir"])
    lmp = lammps(cmdargs=["-log", "log.physics", "-screen", "none", "-nocite"])
    try:
        lmp.file("in.physics")
        sampler = LammpsSampler(lmp, spec)
        lmp.set_fix_external_callback("sample", sampler)
        lmp.fix_external_set_virial_global("sample", [0.0] * 6)
        t0 = time.perf_counter()
        lmp.command(f"run {int(spec['steps'])}")
        seconds = time.perf_counter() - t0
        if sampler.error:
            raise CompareError(f"the LAMMPS sampler failed: {sampler.error}")
        np.savez("samples_lammps.npz", **sampler.arrays())
    finally:
        lmp.close()
    return dict(seconds=round(seconds, 3), samples=len(sampler.rows))


def lammps_library_env() -> dict:
    """The environment of a process that loads liblammps: the mpich wheel's libmpi on
    LD_LIBRARY_PATH (what the wheel's ``lmp`` launcher adds too), one OpenMP thread."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    try:
        from importlib import metadata

        libs = [p.locate() for p in metadata.files("mpich") or [] if "libmpi.so" in str(p)]
    except Exception:   # noqa: BLE001 -- no mpich wheel: the system's MPI, if any
        libs = []
    if libs:
        d = str(Path(libs[0]).resolve().parent)
        env["LD_LIBRARY_PATH"] = ":".join(v for v in (env.get("LD_LIBRARY_PATH"), d) if v)
    return env


def run_lammps_driver(spec: dict, log) -> dict:
    """This script again, as a subprocess running :func:`lammps_driver`; its JSON result."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--lammps-driver", json.dumps(spec)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=lammps_library_env())
    log.write(proc.stdout + proc.stderr)
    for line in proc.stdout.splitlines()[::-1]:
        if line.startswith(WORKER_TAG):
            return json.loads(line[len(WORKER_TAG):])
    lam_log = Path(spec["workdir"]) / "log.physics"
    err = [ln for ln in (lam_log.read_text() if lam_log.exists() else "").splitlines() if "ERROR" in ln]
    tail = err[:1] or (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
    raise CompareError(f"LAMMPS physics run failed: {tail[0].strip()} (see {lam_log})")


def lammps_physics(workdir: Path, cfg, derived, transient: float) -> dict:
    """Steady-state averages of the LAMMPS run (same transient and blocks as activegran): the
    stresses from the ave/time files (every step), Z from compute contact/atom (every 10 steps),
    the rest from the sampler's snapshots of the sample steps (``samples_lammps.npz``)."""
    from activegran import observables, stats

    st = np.loadtxt(workdir / "obs_stress.txt", comments="#", ndmin=2)
    zz = np.loadtxt(workdir / "obs_z.txt", comments="#", ndmin=2)
    smp = dict(np.load(workdir / "samples_lammps.npz"))
    steps = st[:, 0].astype(int)
    strain = steps * derived.time_step * derived.shear_rate
    keep = strain >= transient
    zmap = dict(zip(zz[:, 0].astype(int), zz[:, 1]))
    where = {int(s): k for k, s in enumerate(smp.get("step", []))}
    missing = [int(s) for s in steps[keep] if int(s) not in where]
    if missing:
        raise CompareError(f"the LAMMPS sampler has no sample at step {missing[0]}")
    rows = [where[int(s)] for s in steps[keep]]

    def snap(key):
        return smp[key][rows]

    p = cfg.flow.pressure
    blocks = cfg.run.error_blocks
    active = cfg.flow.activity > 0
    s = st[keep]
    z = np.array([zmap.get(int(k), np.nan) for k in s[:, 0]])
    series = dict(mu=-s[:, 3] / p, phi=s[:, 4], coordination=z, sigma_yy=s[:, 2] / p,
                  sigma_xx=s[:, 1] / p, sliding_fraction=snap("zeta"), delta_sigma=s[:, 1] / p - 1.0,
                  delta_z=3.0 + snap("zeta") - z, z_pairs=snap("z_pairs"),
                  mu_xy=-snap("sigma_xy") / p,
                  clipped_share=snap("clipped") / np.maximum(snap("contacts"), 1))
    if "across_y" in smp:   # runs of this script before it counted them lack it
        series["across_y"] = snap("across_y")
        series["across_y_homogeneous"] = snap("across_y_homogeneous")
    zero = np.zeros(len(s))
    v = dict(sigma_xx=s[:, 1], sigma_xy=s[:, 3], sigma_yy=s[:, 2],
             kinetic_xx=snap("kinetic_xx"), kinetic_xy=snap("kinetic_xy"), kinetic_yy=snap("kinetic_yy"),
             active_xx=s[:, 5] if active else zero, active_yy=s[:, 6] if active else zero,
             active_xy=s[:, 7] if active else zero)
    for ab in ("xx", "xy", "yy"):
        v[f"swim_{ab}"] = snap(f"swim_{ab}") if active else zero
    series.update(observables.readings(v, p))
    for key in VIRIAL_PARTS:
        if key in ("active_xx", "active_xy", "active_yy"):   # LAMMPS's fix virial, every step
            series[key] = v[key] / p
        elif active:
            series[key] = snap(key) * (1.0 if key.startswith(("sum_", "com_")) else 1.0 / p)
    out = {}
    for key, values in series.items():
        out[key], out[key + "_err"] = stats.block_average(values, blocks)
    if active:
        hx, hv = snap("hist_x"), snap("hist_v")
        out.update(observables.orientation_summary(hx, hv, cfg.system.particles, blocks))
        out.update(amplitude_errors(hx, hv, blocks))
        out["check_active"] = float(np.max(smp["check_active"]) / p)
    out.update(samples=int(keep.sum()), check_contact=float(np.max(smp["check_contact"]) / p),
               box_centre=float(np.max(np.abs(np.r_[smp["box_centre_x"], smp["box_centre_y"]]))),
               setup_pressure=float(smp.get("setup_pyy", np.nan)) / p,
               strain_averaged=float(strain[keep][-1] - transient) if keep.any() else 0.0)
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
    p.add_argument("--worker", help=argparse.SUPPRESS)
    p.add_argument("--lammps-driver", help=argparse.SUPPRESS)
    return p


def check_args(args, cfg):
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


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    if args.worker:
        res = worker(json.loads(args.worker))
        print(WORKER_TAG + json.dumps(res), flush=True)
        return 0
    if args.lammps_driver:
        res = lammps_driver(json.loads(args.lammps_driver))
        print(WORKER_TAG + json.dumps(res), flush=True)
        return 0
    if args.table:
        print_tables(args.table)
        return 0
    if args.seeds:
        print(seed_table([_saved(path, "--seeds") for path in args.seeds]))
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


def _saved(path: str, option: str) -> dict:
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
        res = _saved(path, "--table")
        ph = res["physics"]
        print(f"\n{path}: I = {res.get('inertial_number')}, A = {ph.get('activity')}, "
              f"N = {res.get('particles')}, strain {ph.get('strain')} (after {ph.get('transient')}), "
              f"samples {ph['activegran']['samples']} / {ph['lammps']['samples']}\n")
        print(markdown_table(ph["activegran"], ph["lammps"], (ph.get("activity") or 0) > 0))


if __name__ == "__main__":
    try:
        sys.exit(main())
    except CompareError as exc:
        print(f"compare_lammps: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("compare_lammps: interrupted", file=sys.stderr)
        sys.exit(130)
