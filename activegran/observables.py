"""From the engine's raw per-step means to the measured quantities (docs/model.md 6).  No Taichi here.

The engine accumulates, every step, the instantaneous numbers named in :data:`INSTANT`
(one column each); a sample is the mean of those over the steps since the last sample.
:func:`from_means` turns such a mean into ``mu, phi, Z, zeta, delta_Z, delta_sigma, ...``
(the one copy of each formula: the simulation, the live demo and the tests use it), and
:func:`orientation_sample` / :func:`orientation_summary` read the orientation histograms.
"""

from __future__ import annotations

import math

import numpy as np

from . import stats

# Instantaneous per-system observables the engine computes every step (its totals phase).
INSTANT = (
    "sigma_xx",
    "sigma_xy",
    "sigma_yx",
    "sigma_yy",
    "kinetic_xx",
    "kinetic_xy",
    "kinetic_yy",
    "coordination",
    "sliding_per_grain",
    "velocity_cm_x",
    "velocity_cm_y",
    "kinetic_energy",
    "rotational_energy",
    "area_fraction",
    "box_lx",
    "box_ly",
    "active_xx",
    "active_xy",
    "active_yx",
    "active_yy",
    "swim_xx",
    "swim_xy",
    "swim_yx",
    "swim_yy",
)

DZ_BINS = np.linspace(-3.0, 3.0, 25)   # per-grain delta_Z histogram (docs/model.md 6)
DZ_NEAR_TWO = 0.25                      # |delta_Z_i - 2| below this counts as "near 2"

# orientation statistics: (key, amplitude key, histogram, harmonic order, label, symmetry)
# -- e vs x is axial, e vs v polar
ORIENTATION = (("axis_ex", "amp_ex", "x", 2, "axis e-x  ", "axial, mod 180"),
               ("angle_ev", "amp_ev", "v", 1, "angle e-v ", "polar"))


def interval_mean(acc_then, steps_then: int, acc_now, steps_now: int):
    """The mean of the per-step observables over the steps between two readings of the
    engine's running sums (``Engine.acc``, ``acc_steps``); None when no step was taken."""
    if steps_now == steps_then:
        return None
    return (np.asarray(acc_now) - np.asarray(acc_then)) / (steps_now - steps_then)


def from_means(mean, pressure: float) -> dict:
    """Measured quantities from one row of means over :data:`INSTANT` (docs/model.md 6).

    ``mu = tau/P`` with the shear stress ``tau = -sigma_xy`` (positive when the packing
    resists the shear, see docs/model.md), ``mu_kinetic`` the same with the kinetic stress
    added, ``zeta`` = sliding contacts / contacts, ``delta_Z = 3 + zeta - Z``,
    ``delta_sigma = sigma_xx / P - 1`` (the study's), ``delta_sigma_diff = (sigma_xx -
    sigma_yy) / P``, and the stress :func:`readings`.
    """
    v = dict(zip(INSTANT, (float(x) for x in np.asarray(mean, dtype=float))))
    z = v["coordination"]
    zeta = v["sliding_per_grain"] / z if z > 0 else 0.0
    return dict(
        mu=-v["sigma_xy"] / pressure,
        mu_kinetic=-(v["sigma_xy"] + v["kinetic_xy"]) / pressure,
        phi=v["area_fraction"],
        sigma_xx=v["sigma_xx"], sigma_xy=v["sigma_xy"], sigma_yx=v["sigma_yx"],
        sigma_yy=v["sigma_yy"], kinetic_xx=v["kinetic_xx"], kinetic_xy=v["kinetic_xy"],
        kinetic_yy=v["kinetic_yy"], coordination=z, sliding_fraction=zeta,
        delta_z=3.0 + zeta - z, delta_sigma=v["sigma_xx"] / pressure - 1.0,
        delta_sigma_diff=(v["sigma_xx"] - v["sigma_yy"]) / pressure,
        kinetic_energy=v["kinetic_energy"], rotational_energy=v["rotational_energy"],
        box_lx=v["box_lx"], box_ly=v["box_ly"],
        **readings(v, pressure),
    )


# the stress readings (docs/model.md 6): which parts each sums -- c contact, k kinetic,
# a active virial with unwrapped positions (LAMMPS with the fix virial on), s the same with
# each grain's displacement since the shear began (the swim stress)
READINGS = {"ck": ("sigma", "kinetic"), "ca": ("sigma", "active"),
            "cka": ("sigma", "kinetic", "active"), "cs": ("sigma", "swim"),
            "cks": ("sigma", "kinetic", "swim")}


def readings(v: dict, pressure: float) -> dict:
    """For each of :data:`READINGS` R, that stress in units of the imposed pressure P:
    ``pressure_R = sigma_yy / P`` (the normal stress on the sheared planes), ``mu_R =
    -sigma_xy / P``, ``delta_sigma_R = (sigma_xx - sigma_yy) / P`` and the study's own
    ``delta_sigma_p_R = sigma_xx / P - 1`` (P the imposed pressure).  Linear in the stress,
    so their averages are the averaged stress's and always finite; the friction coefficient as
    that reading's own pressure sees it is ``mu_R / pressure_R``."""
    out = {}
    for name, parts in READINGS.items():
        xx, xy, yy = (sum(v[f"{p}_{c}"] for p in parts) for c in ("xx", "xy", "yy"))
        out[f"pressure_{name}"] = yy / pressure
        out[f"mu_{name}"] = -xy / pressure
        out[f"delta_sigma_{name}"] = (xx - yy) / pressure
        out[f"delta_sigma_p_{name}"] = xx / pressure - 1.0
    return out


def angle_centres(bins: int):
    """Bin centres [rad] of the orientation histograms: e vs x in [0, 2 pi), the angle from e
    to v in [-pi, pi)."""
    centres_x = (np.arange(bins) + 0.5) * 2 * np.pi / bins
    return {"x": centres_x, "v": centres_x - np.pi}


def orientation_sample(hist_x, hist_v) -> dict:
    """The orientation numbers of one sample: e-x axis [deg] and the e-v angle [deg] with
    their amplitudes (undetermined or not: one snapshot's noise floor is
    :func:`stats.single_sample_floor`)."""
    centres = angle_centres(np.shape(hist_x)[-1])
    axis, amp_x = stats.second_harmonic(hist_x, centres["x"])
    angle, amp_v = stats.first_harmonic(hist_v, centres["v"])
    return dict(axis_ex=float(np.degrees(axis)), amp_ex=float(amp_x),
                angle_ev=float(np.degrees(angle)), amp_ev=float(amp_v))


def orientation_summary(hists_x, hists_v, grains: int, blocks: int) -> dict:
    """Steady-state orientation statistics from the kept samples' histograms (docs/model.md 6):
    for ``axis_ex`` (e vs x, axial, degrees in (-90, 90]) and ``angle_ev`` (e vs v, polar,
    degrees in (-180, 180]) the keys ``KEY, KEY_err, KEY_raw, amp_ex | amp_ev,
    amp_.._floor, KEY_note`` (see :func:`stats.orientation`)."""
    out = {}
    bins = np.shape(hists_x)[-1]
    centres = angle_centres(bins)
    hists = {"x": hists_x, "v": hists_v}
    for key, amp, which, order, _, _ in ORIENTATION:
        r = stats.orientation(np.reshape(hists[which], (-1, bins)), centres[which], order,
                              grains, blocks)
        out.update({key: r["angle"], f"{key}_err": r["error"], f"{key}_raw": r["raw"],
                    amp: r["amplitude"], f"{amp}_floor": r["floor"], f"{key}_note": r["note"]})
    return out


def active_virial_np(e, r, r0, mass, force: float, area: float) -> dict:
    """The active forces' virial of one configuration in the pressure sign, as the engine
    records it (its numpy twin: tests/test_active_stress.py): ``active_ab`` = (F/S) sum_i
    e_i^a r_i^b with r the unwrapped positions (what LAMMPS's fix propel/self adds),
    ``swim_ab`` the same with r - r0 (the displacement since the shear began), the sum of the
    axes, the centre of mass R of r and ``origin_ab`` = (F/S) sum_i e_i^a R^b, the part of
    active_ab that moves with the origin of r."""
    e, r, r0, mass = (np.asarray(a, dtype=float) for a in (e, r, r0, mass))
    out = {}
    com = (mass[:, None] * r).sum(axis=0) / mass.sum()
    se = e.sum(axis=0)
    for name, t in (("active", np.einsum("ia,ib->ab", e, r)),
                    ("swim", np.einsum("ia,ib->ab", e, r - r0)), ("origin", np.outer(se, com))):
        t = force * t / area
        out.update({f"{name}_{a}{b}": float(t[i, j]) for i, a in enumerate("xy")
                    for j, b in enumerate("xy")})
    out.update(sum_ex=float(se[0]), sum_ey=float(se[1]), com_x=float(com[0]), com_y=float(com[1]))
    return out


def orientation_histograms_np(theta, e, v, bins: int):
    """The two orientation histograms of one configuration, binned as ``Engine.observe`` bins
    them (its numpy twin: tests/test_observables.py): the axis angle theta in [0, 2 pi) and the
    angle from e to the non-affine velocity v (less v_cm) in [-pi, pi), grains at rest left
    out."""
    two_pi = 2.0 * np.pi
    a = np.asarray(theta, dtype=float)
    a = a - two_pi * np.floor(a / two_pi)
    hx = np.bincount(np.minimum((a / two_pi * bins).astype(int), bins - 1), minlength=bins)
    moving = (v * v).sum(axis=1) > 0.0
    ang = np.arctan2(e[:, 0] * v[:, 1] - e[:, 1] * v[:, 0], (e * v).sum(axis=1))[moving]
    hv = np.bincount(np.minimum(((ang + np.pi) / two_pi * bins).astype(int), bins - 1),
                     minlength=bins)
    return hx, hv


def amplitude_errors(hists_x, hists_v, blocks: int) -> dict:
    """Block errors of the orientation amplitudes ``amp_ex``, ``amp_ev`` (the summary gives their
    noise floors only): the spread of 2 |c_k| over ``blocks`` contiguous blocks of samples."""
    out = {}
    hists = {"x": np.asarray(hists_x, dtype=float), "v": np.asarray(hists_v, dtype=float)}
    for _, amp, which, order, _, _ in ORIENTATION:
        h = hists[which]
        out[amp + "_err"] = float("nan")
        if h.ndim != 2 or h.shape[0] < blocks or blocks < 2:
            continue
        centres = angle_centres(h.shape[1])[which]
        usable = (h.shape[0] // blocks) * blocks
        hb = h[h.shape[0] - usable:].reshape(blocks, -1, h.shape[1]).sum(axis=1)
        amps = 2.0 * np.abs(stats.harmonic(hb, centres, order))
        out[amp + "_err"] = float(np.std(amps, ddof=1) / math.sqrt(blocks))
    return out


def orientation_text(summary: dict) -> list[str]:
    """Lines for a run's closing summary: each angle with error, amplitude and floor, or
    why it is undetermined."""
    lines = []
    for key, amp, _, _, label, what in ORIENTATION:
        a, e = summary.get(key, np.nan), summary.get(f"{key}_err", np.nan)
        tail = (f"amplitude {summary.get(amp, np.nan):.3g}, noise floor "
                f"{summary.get(amp + '_floor', np.nan):.3g}")
        note = summary.get(f"{key}_note") or ""
        note = note.decode() if isinstance(note, bytes) else str(note)
        if np.isfinite(a):
            lines.append(f"  {label}  = {a:.1f} ± {e:.1f} deg ({what}; {tail})")
        else:
            lines.append(f"  {label}  = {note or 'undetermined'} ({what})")
    return lines


# the per-sample quantities averaged with block errors in the steady state
AVERAGED = ("mu", "phi", "coordination", "sliding_fraction", "delta_z", "delta_sigma",
            "delta_sigma_diff", "frac_dz2", "sigma_yy", "kinetic_yy", "mu_kinetic", "sigma_xx",
            *(f"{q}_{r}" for r in READINGS for q in ("pressure", "mu", "delta_sigma",
                                                      "delta_sigma_p")))


def steady_state(cfg, track, homogeneous_only: bool = False) -> dict:
    """The summary of one system (docs/model.md 6): the samples of ``track``
    (:class:`activegran.operations.Track`) after ``run.transient_strain``, averaged with
    errors from blocks of a few autocorrelation times (:func:`stats.correlated_average`;
    ``KEY``, ``KEY_err`` for each of :data:`AVERAGED`), the verdicts ``stationary`` and
    ``homogeneous`` with their figures (:mod:`activegran.steadiness`), the orientation
    statistics of the samples' histograms (``run.error_blocks`` blocks), the per-grain delta_Z
    histogram (``dz_hist``), the strain averaged over, samples and steps.

    ``homogeneous_only``: the averages and the stationarity verdict leave out the banded
    episodes (the homogeneity verdict is still that of the whole window) and ``strain_kept``
    says how much strain that kept.
    """
    from . import steadiness

    t = track
    keep = [k for k, s in enumerate(t.samples) if s["strain"] >= cfg.run.transient_strain]
    names = set(AVERAGED).union(*(t.samples[k] for k in keep))   # old checkpoints: fewer
    series = {key: np.array([t.samples[k].get(key, np.nan) for k in keep], dtype=float)
              for key in names} if keep else {}
    strains = series.get("strain", np.zeros(0))
    spacing = float(np.mean(np.diff(strains))) if len(strains) > 1 else float("nan")
    out = dict(inertial_number=cfg.flow.inertial_number, activity=cfg.flow.activity)
    has_bands = "banded" in series and np.isfinite(series["banded"]).any()
    if has_bands:
        verdict = steadiness.homogeneity(strains, series)
    else:
        verdict = dict(homogeneous=False, homogeneous_note="no homogeneity observables in the "
                       "samples (written before they were recorded)")
    out.update(verdict)
    used = np.ones(len(keep), dtype=bool)
    if homogeneous_only and has_bands:
        used = steadiness.homogeneous_samples(strains, series["banded"])
        out["strain_kept"] = float(used.sum() * spacing) if len(keep) > 1 else 0.0
    out.update(steadiness.stationarity({k: series.get(k, np.full(len(keep), np.nan))[used]
                                        for k in steadiness.TESTED}, spacing))
    for key in AVERAGED:
        r = stats.correlated_average(series[key][used] if keep else [])
        out[key], out[key + "_err"] = r["mean"], r["error"]
    for key in ("gas_fraction", "void_area", "phi_local_spread", "velocity_deviation",
                "polarisation", "polarisation_dense"):
        values = series.get(key, np.full(len(keep), np.nan))[used]
        out[key] = float(np.nanmean(values)) if np.isfinite(values).any() else float("nan")
    kept = [k for k, u in zip(keep, used) if u]
    blocks = cfg.run.error_blocks
    bins = cfg.engine.histogram_bins
    hists = {w: np.array([h[i] for i in kept]).reshape(-1, bins) for w, h in
             (("x", t.hist_x), ("v", t.hist_v))}
    out.update(orientation_summary(hists["x"], hists["v"], cfg.system.particles, blocks))
    dz = np.array([t.dz_hist[k] for k in kept]).reshape(len(kept), -1)
    out["dz_hist"] = dz.sum(axis=0) if kept else np.zeros(len(DZ_BINS) - 1, dtype=np.int64)
    out.update(swim_summary(t.swim, cfg, set(strains[used].tolist()) if keep else set()))
    out["strain_averaged"] = float(strains[-1] - cfg.run.transient_strain) if keep else 0.0
    out["samples"] = len(kept)
    out["steps"] = int(t.total_steps)
    return out


def swim_summary(windows, cfg, kept_strains: set) -> dict:
    """:func:`activegran.swim.summary` of the records made at the kept samples' strains
    (after the transient, and in the homogeneous episodes when only those are averaged)."""
    from . import swim

    if windows is None or len(windows.records) < 2:
        return {}
    recs = windows.records
    times = np.array([r["time"] for r in recs])
    strains = np.array([r["strain"] for r in recs])
    return swim.summary(recs, float(np.mean(np.diff(strains))), float(np.mean(np.diff(times))),
                        cfg.flow.pressure, keep=[s in kept_strains for s in strains])
