"""The fitted numbers of the rheology report: ``fit_parameters.json`` (a dict),
``fit_parameters.csv`` (long format) and the tables of ``report.md``.

A quantity that cannot be fitted is ``null`` with a reason (json), an empty cell with
the reason (csv, markdown). Pure numpy: no Taichi here.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from activegran.analysis.fitting import json_number
from activegran.analysis.plotting import format_pm
from activegran.analysis.sweep_index import MIN_STRAIN, ORIENTATION_COLUMNS
from activegran.analysis.tables import column


def _estimate(value, error, reason: str | None = None) -> dict:
    value, error = float(value), float(error)
    ok = math.isfinite(value)
    return {"value": value if ok else None,
            "error": error if (ok and math.isfinite(error)) else None,
            "reason": None if ok else (reason or "not determined")}


def _normal_stress(nsd) -> dict:
    return {"c": _estimate(nsd.c, nsd.c_err, nsd.fit.reason), "fit": nsd.fit.as_dict(),
            "free_fit": nsd.free_fit.as_dict()}


def _parameters(table, rheo, rig, newt, qs, nsd, iso, cv, lim, nsd_ck) -> dict:
    """Everything fitted, as one JSON-able dict; ``nsd_ck`` is the normal stress difference
    fit of the contact + kinetic reading (``delta_sigma_ck``)."""
    warnings = []
    a_ref, _, note = rig.threshold()   # where the fits above the transition start
    strain = column(table, "strain_averaged")
    short = int(np.sum(strain < MIN_STRAIN))
    if short:
        warnings.append(f"{short} point(s) averaged over a strain < {MIN_STRAIN:g} (docs/model.md 6)")
    n = len(strain)
    kept = column(table, "strain_kept") if "strain_kept" in table else np.full(n, np.nan)
    if np.isfinite(kept).any():
        k = kept[np.isfinite(kept)]
        warnings.append(f"{k.size} of the {n} fitted point(s) averaged over their homogeneous "
                        "samples only "
                        f"(--homogeneous-only; {k.min():.3g} to {k.max():.3g} of strain kept), "
                        "the others as their index has them (no run file read)")
    since = column(table, "averaged_since") if "averaged_since" in table else np.full(n, np.nan)
    if np.isfinite(since).any():
        warnings.append(f"{int(np.isfinite(since).sum())} of the {n} fitted point(s) averaged "
                        "from strain "
                        f"{np.nanmax(since):g} on (--since), the others over their own windows "
                        "(no run file read)")
    newt_by_a = {float(a): (f, g) for a, f, g in
                 zip(newt.activity, newt.fixed_slope_fits, newt.free_slope_fits, strict=True)}
    if not all(c in table for c in ORIENTATION_COLUMNS):
        warnings.append("the index has no e-x axis / e-v angle columns (its points were run "
                        "before these statistics): rerun them for the orientation figure")
    qs_names = ("delta_z", "delta_sigma", "delta_sigma_ck", "coordination", "sliding_fraction",
                "frac_dz2")
    per_activity = []
    fits = zip(rheo.activity, rheo.mu_fits, rheo.phi_fits, strict=True)
    for k, (a, mu_fit, phi_fit) in enumerate(fits):
        entry = {"activity": float(a), "mu_of_i": mu_fit.as_dict(),
                 "phi_of_i": phi_fit.as_dict()}
        if float(a) in newt_by_a:
            fixed, free = newt_by_a[float(a)]
            entry["newtonian"] = {"fixed_slope": fixed.as_dict(), "free_slope": free.as_dict()}
        entry["quasi_static"] = {
            "inertial_number": float(qs["inertial_number"][k]),
            **{n: _estimate(column(qs, n)[k], column(qs, n + "_err")[k],
                            "not in the index") for n in qs_names},
            **_orientation_estimates(qs, k),
        }
        per_activity.append(entry)
    gamma_max, g_max, interior = cv.max_fluidity
    g_c, g_c_err = lim.g_c
    return {
        "schema": "activegran.analysis.fit_parameters/1",
        "n_points": len(table["activity"]),
        "warnings": warnings,
        "per_activity": per_activity,
        "rigidity_transition": {
            "A_t": _estimate(rig.a_t, rig.a_t_err, rig.reason),
            "plateau": _estimate(rig.plateau, np.nan, "too few mu_c(A) values"),
            "activities_used": [float(x) for x in rig.activity[rig.used]],
            "selection": {"plateau_points": rig.plateau_points,
                          "plateau_drop": rig.plateau_drop,
                          "zero_tolerance": rig.zero_tolerance,
                          "min_points": rig.min_points, "bootstrap": rig.bootstrap},
            "fit": rig.fit.as_dict(),
            "line_through_falling_part": rig.line.as_dict(),
            "bracket": [json_number(x) for x in rig.bracket],
            "fits_above": {"activity": json_number(a_ref), "note": note},
        },
        "newtonian": {"reason": newt.reason, "i_max": newt.i_max,
                      "i_max_over_i0": newt.i_max_over_i0,
                      "activities": [float(x) for x in newt.activity],
                      "i_cut": [json_number(x) for x in newt.i_cut]},
        "normal_stress_difference": _normal_stress(nsd),
        "normal_stress_difference_ck": _normal_stress(nsd_ck),
        "isostaticity": {
            "A_iso": _estimate(iso.a_iso, iso.a_iso_err, iso.reason),
            "crossings": [_estimate(x, e) for x, e in iso.crossings],
        },
        "constant_volume": {
            "reason": cv.reason,
            "phi": [float(x) for x in cv.phi],
            "G_c": [{"phi": float(p), **_estimate(v, e, f.reason)}
                    for p, v, e, f in zip(cv.phi, g_c, g_c_err, lim.fits, strict=True)],
            "phi_t": _estimate(lim.phi_t, lim.phi_t_err, cv.reason or lim.root_fit.reason),
            "phi_t_fit": lim.root_fit.as_dict(),
            "max_fluidity": [{"phi": float(p), "gamma": _estimate(gm, np.nan)["value"],
                              "G": _estimate(g, np.nan)["value"], "interior": bool(inn)}
                             for p, gm, g, inn in zip(cv.phi, gamma_max, g_max, interior,
                                                      strict=True)],
        },
    }


def _orientation_estimates(qs: dict, k: int) -> dict:
    """The quasi-static orientation numbers of row k: each angle (null with the reason when
    undetermined), its amplitude and noise floor."""
    out = {}
    for angle, amp in (("axis_ex", "amp_ex"), ("angle_ev", "amp_ev")):
        a, f = (float(column(qs, n)[k]) for n in (amp, amp + "_floor"))
        why = (f"undetermined: amplitude {a:.3g} is not above the noise floor {f:.3g}"
               if np.isfinite(a) else "not in the index")
        out[angle] = _estimate(column(qs, angle)[k], column(qs, angle + "_err")[k], why)
        out[amp] = _estimate(a, np.nan)
        out[amp + "_floor"] = _estimate(f, np.nan)
    return out


CSV_FIELDS = ("group", "activity", "phi", "parameter", "value", "error", "chi2_red",
              "n_points", "reason")


def _csv_rows(parameters: dict):
    """Every fitted number with its error, one per row (long format)."""

    def fit_rows(group, fit: dict, activity=None, phi=None):
        for name, est in fit.items():
            if isinstance(est, dict):
                yield {"group": group, "activity": activity, "phi": phi, "parameter": name,
                       "value": est["value"], "error": est["error"],
                       "chi2_red": fit["chi2_red"], "n_points": fit["n_points"],
                       "reason": fit["reason"]}

    for entry in parameters["per_activity"]:
        a = entry["activity"]
        yield from fit_rows("mu_of_i", entry["mu_of_i"], a)
        yield from fit_rows("phi_of_i", entry["phi_of_i"], a)
        if "newtonian" in entry:
            yield from fit_rows("newtonian_fixed_slope", entry["newtonian"]["fixed_slope"], a)
            yield from fit_rows("newtonian_free_slope", entry["newtonian"]["free_slope"], a)
        for name, est in entry["quasi_static"].items():
            if isinstance(est, dict):
                yield {"group": "quasi_static", "activity": a, "parameter": name, **est}
    simple = [("rigidity_transition", "A_t"), ("normal_stress_difference", "c"),
              ("normal_stress_difference_ck", "c"), ("isostaticity", "A_iso"),
              ("constant_volume", "phi_t")]
    for group, name in simple:
        yield {"group": group, "parameter": name, **parameters[group][name]}
    for est in parameters["constant_volume"]["G_c"]:
        yield {"group": "constant_volume", "parameter": "G_c", **est}


def _write_csv(path: Path, parameters: dict) -> None:
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        for row in _csv_rows(parameters):
            writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in CSV_FIELDS})


def _md(est: dict) -> str:
    """A markdown cell: ``value ± error`` or ``n/a``."""
    if est is None or est.get("value") is None:
        return "n/a"
    v, e = est["value"], est.get("error")
    return format_pm(v, np.nan if e is None else e).replace(" \\pm ", " ± ")


def _markdown(p: dict, figures, extra=()) -> str:
    """report.md: the fits, the transition estimates, orientation, ``extra`` lines (sections
    of other analyses), the figures."""
    lines = ["# activegran rheology report", "",
             (f"{p['n_points']} simulation points, {len(p['per_activity'])} activities. "
              "Fits and choices: docs/model.md section 7; errors are 1-sigma from the fit covariance."),
             ""]
    if p["warnings"]:
        lines += ["**Warnings**", ""] + [f"- {w}" for w in p["warnings"]] + [""]
    lines += ["## Per-activity fits", "",
              "| A | mu_c | Delta_mu | I_0 | a | chi2_red (mu) | phi_c | b | chi2_red (phi) |",
              "|---|---|---|---|---|---|---|---|---|"]
    not_fitted = []
    for e in p["per_activity"]:
        m, f = e["mu_of_i"], e["phi_of_i"]
        chi = [("n/a" if x["chi2_red"] is None else f"{x['chi2_red']:.3g}") for x in (m, f)]
        lines.append(f"| {e['activity']:.4g} | {_md(m['mu_c'])} | {_md(m['delta_mu'])} | "
                     f"{_md(m['i_0'])} | {_md(m['a'])} | {chi[0]} | {_md(f['phi_c'])} | "
                     f"{_md(f['b'])} | {chi[1]} |")
        for label, fit in (("mu(I)", m), ("phi(I)", f)):
            if fit["reason"]:
                not_fitted.append(f"- A = {e['activity']:.4g}, {label}: {fit['reason']}")
            elif fit.get("note"):
                not_fitted.append(f"- A = {e['activity']:.4g}, {label}: note: {fit['note']}")
    lines.append("")
    if not_fitted:
        lines += ["Not fitted / notes:", ""] + not_fitted + [""]
    globals_ = [
        ("A_t (mu_c(A) -> 0)", p["rigidity_transition"]["A_t"]),
        ("c in delta_sigma = c (A - A_t)", p["normal_stress_difference"]["c"]),
        ("c in delta_sigma_ck = c (A - A_t) (contact + kinetic)",
         p["normal_stress_difference_ck"]["c"]),
        ("A where quasi-static delta_Z changes sign", p["isostaticity"]["A_iso"]),
        ("phi_t (G_c(phi) -> 0)", p["constant_volume"]["phi_t"]),
    ]
    lines += ["## Transition estimates", "", "| quantity | value | note |", "|---|---|---|"]
    for label, est in globals_:
        lines.append(f"| {label} | {_md(est)} | {est.get('reason') or ''} |")
    rt = p["rigidity_transition"]
    line = rt["line_through_falling_part"]
    cross = (f"{_md(line['root'])}" if line["reason"] is None else f"not made: {line['reason']}")
    lines += ["", (f"A_t is the root of a hinge fitted to mu_c(A) (a plateau, a straight fall, "
                   f"zero above; error: half the central 68 % of {rt['selection']['bootstrap']} "
                   f"bootstrap resamples of the activities); on the fall: A = "
                   f"{rt['activities_used']}. The line through the falling part "
                   f"(selection {rt['selection']}), as a cross-check: {cross}."), ""]
    low = rt.get("at_smallest_i")
    if low is not None and low["inertial_number"] is not None:
        got = (_md(low["A_t"]) if low["A_t"]["value"] is not None
               else f"not determined ({low['A_t']['reason']})")
        lines += [(f"The same hinge fitted to `mu` at the smallest inertial number, I = "
                   f"{low['inertial_number']:.3g} (one steady homogeneous point per activity "
                   f"instead of a mu(I) fit over several; A = {low['activities']}): A_t = "
                   f"{got}. It reads `mu` at a finite I for `mu_c`, so above the transition "
                   "its zero is `a I` rather than 0, and below it `mu_c` plus the fit's rise "
                   "at that I."), ""]
    if rt.get("fits_above", {}).get("note"):
        lines += [rt["fits_above"]["note"] + ".", ""]
    lines += ["## Orientation at the smallest I of each activity", "",
              "Axis of e_i vs x (second harmonic, degrees mod 180) and angle from e_i to the "
              "non-affine velocity v_i (first harmonic, degrees), block errors; amplitude / "
              "noise floor (the amplitude an isotropic sample as noisy as this one exceeds "
              "with probability 5 %).", "",
              "| A | I | axis e-x [deg] | amplitude / floor | angle e-v [deg] | "
              "amplitude / floor |", "|---|---|---|---|---|---|"]
    for e in p["per_activity"]:
        q = e["quasi_static"]
        cells = []
        for angle, amp in (("axis_ex", "amp_ex"), ("angle_ev", "amp_ev")):
            est = q[angle]
            cells.append(_md(est) if est["value"] is not None else
                         ("undetermined" if est["reason"].startswith("undetermined") else "n/a"))
            a, f = q[amp]["value"], q[amp + "_floor"]["value"]
            cells.append("n/a" if a is None or f is None else f"{a:.3g} / {f:.3g}")
        lines.append(f"| {e['activity']:.4g} | {q['inertial_number']:.3g} | " + " | ".join(cells)
                     + " |")
    lines += [""] + list(extra) + ["## Figures", ""]
    for name, caption in figures:
        lines += [f"![{caption}]({name})", "", f"*{caption}*", ""]
    lines += [("All numbers: `fit_parameters.csv`, `fit_parameters.json` "
               "(null value = not determined, with the reason)."), ""]
    return "\n".join(lines)
