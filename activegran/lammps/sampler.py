"""The LAMMPS side of the physics comparison (``scripts/compare_lammps.py --physics``): the
physics input run through the ``lammps`` Python module with a sampler at every sample step,
and the steady-state averages of that run in the quantities activegran reports.

    python -m activegran.lammps.sampler SPEC_JSON   # prints WORKER_TAG + the JSON result
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from activegran.lammps import INSTALL_HINT, VIRIAL_PARTS, CompareError
from activegran.lammps.install import lammps_library_env
from activegran.lammps.worker import WORKER_TAG, result_line
from activegran.observables import active_virial_np as active_snapshot
from activegran.observables import amplitude_errors
from activegran.observables import orientation_histograms_np as orientation_histograms

SLIDING_TOLERANCE = 1e-9   # LAMMPS rescales a sliding contact's |f_t| to mu_p F_n (to rounding)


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
    """Runs in its own process (``python -m activegran.lammps.sampler SPEC``): the physics
    input ``in.physics`` of the work directory through the ``lammps`` Python module on one
    process, with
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


def run_lammps_driver(spec: dict, log) -> dict:
    """A subprocess running :func:`lammps_driver`; its JSON result."""
    cmd = [sys.executable, "-m", "activegran.lammps.sampler", json.dumps(spec)]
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


if __name__ == "__main__":
    print(result_line(lammps_driver(json.loads(sys.argv[1]))), flush=True)
