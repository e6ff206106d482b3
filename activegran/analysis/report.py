"""Rheology report: load the sweep index, run every docs/model.md 7 analysis, write files.

``analyze(DIR, REPORT_DIR)`` (the entry point of ``activegran analyze DIR -o REPORT_DIR``)
reads ``DIR/index.csv`` and writes into ``REPORT_DIR``: ``fit_parameters.csv``,
``fit_parameters.json``, one PNG per figure and ``report.md``. A quantity that cannot
be fitted is reported as ``null`` with a reason (json), an empty cell with the reason
(csv, markdown) and a panel saying why (PNG), never as a crash.

Figures use ``matplotlib.figure.Figure`` directly (Agg canvas, no pyplot state, no
display needed). Pure numpy/scipy/matplotlib: no Taichi here.

The pieces live beside this module, and their names are re-exported here:
:mod:`~activegran.analysis.sweep_index` (columns, :func:`load_index`),
:mod:`~activegran.analysis.figures` (the report's own figures),
:mod:`~activegran.analysis.fit_parameters` (json, csv and markdown outputs).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from activegran.analysis import correlation
from activegran.analysis.constant_volume import ConstantVolume, FluidityLimit
from activegran.analysis.figures import (
    _plot_parameter,
    plot_dz_histograms,
    plot_orientation,
    plot_phase_diagram_ai,
    plot_phase_diagram_phi_gamma,
    plot_stress_readings,
    plot_versus_activity,
)
from activegran.analysis.fit_parameters import (
    CSV_FIELDS,
    _estimate,
    _markdown,
    _normal_stress,
    _parameters,
    _write_csv,
)
from activegran.analysis.fitting import json_number
from activegran.analysis.isostaticity import IsostaticityCrossing
from activegran.analysis.newtonian import NewtonianRegime
from activegran.analysis.normal_stress import NormalStressDifference
from activegran.analysis.plotting import legend, note_on_axes
from activegran.analysis.rheology import RheologyFits
from activegran.analysis.rigidity import RigidityTransition
from activegran.analysis.selection import run_summary, steady_homogeneous
from activegran.analysis.sweep_index import (
    ERROR_COLUMNS,
    HISTOGRAM_COLUMN,
    HISTOGRAM_RANGE,
    MAY_BE_UNDETERMINED,
    MIN_STRAIN,
    ORIENTATION_COLUMNS,
    REQUIRED_COLUMNS,
    index_csv,
    join_indexes,
    load_index,
)
from activegran.analysis.tables import at_smallest_inertial_number, column, quasi_static

__all__ = [
    "CSV_FIELDS",
    "ERROR_COLUMNS",
    "HISTOGRAM_COLUMN",
    "HISTOGRAM_RANGE",
    "MAY_BE_UNDETERMINED",
    "MIN_STRAIN",
    "ORIENTATION_COLUMNS",
    "REQUIRED_COLUMNS",
    "Report",
    "analyze",
    "load_index",
    "make_report",
    "plot_dz_histograms",
    "plot_orientation",
    "plot_phase_diagram_ai",
    "plot_phase_diagram_phi_gamma",
    "plot_versus_activity",
]


# --------------------------------------------------------------------------- the report


@dataclass(frozen=True)
class Report:
    """What :func:`make_report` wrote: the folder, the files, and the fitted numbers."""

    out_dir: Path
    files: tuple[Path, ...]
    parameters: dict


def make_report(index, out_dir, *, rheology: RheologyFits | None = None,
                rigidity: RigidityTransition | None = None,
                newtonian: NewtonianRegime | None = None,
                normal_stress: NormalStressDifference | None = None,
                constant_volume: ConstantVolume | None = None,
                fluidity_limit: FluidityLimit | None = None,
                correlations: tuple[list, str | None] | None = None,
                keep_short_windows: bool = False) -> Report:
    """Run the docs/model.md 7 analyses on ``index`` and write the report into ``out_dir``.

    ``index`` is anything :func:`load_index` accepts. The keyword arguments are
    analysis objects configured through their ``__init__`` (defaults when None), the
    velocity correlations of the run files (:func:`correlation.sweep_correlations`; none
    when None: an index alone does not reach its run files), and ``keep_short_windows``
    (:func:`~activegran.analysis.selection.steady_homogeneous`).
    """
    from matplotlib.figure import Figure

    everything = load_index(index)
    selection = steady_homogeneous(everything, keep_short_windows)
    table = selection.rows(everything)           # the fits use steady homogeneous points
    left = selection.rows(everything, keep=False)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    rheo = (rheology or RheologyFits()).compute(table)
    rig = (rigidity or RigidityTransition()).compute(rheo.activity, *rheo.values("mu_c"))
    # the cross-check: the same hinge on mu at the smallest I, one steady homogeneous point
    # per activity where the mu(I) fit needs three
    i_low, low = at_smallest_inertial_number(table)
    rig_low = rig.like().compute(low["activity"], column(low, "mu"), column(low, "mu_err"))
    i_0 = dict(zip(rheo.activity, rheo.values("i_0")[0], strict=True))
    # A_t, or where it is only bracketed the first zero of mu_c (rig.threshold says so)
    a_ref, a_ref_err, _ = rig.threshold()
    newt = (newtonian or NewtonianRegime()).compute(table, a_ref, i_0)
    qs = quasi_static(table)
    nsd = (normal_stress or NormalStressDifference()).compute(
        qs["activity"], qs["delta_sigma"], qs["delta_sigma_err"], a_ref, a_ref_err)
    nsd_ck = NormalStressDifference(reading="ck").compute(
        qs["activity"], column(qs, "delta_sigma_ck"), column(qs, "delta_sigma_ck_err"),
        a_ref, a_ref_err)
    nsd_readings = {name: NormalStressDifference().compute(
        qs["activity"], column(qs, name), column(qs, name + "_err"), a_ref, a_ref_err)
        for name in NORMAL_STRESS_READINGS}
    iso = IsostaticityCrossing().compute_from_index(table)
    cv = (constant_volume or ConstantVolume()).compute(table)
    lim = (fluidity_limit or FluidityLimit()).compute(cv.phi, cv.gamma, cv.fluidity,
                                                       cv.fluidity_err)

    parameters = _parameters(table, rheo, rig, newt, qs, nsd, iso, cv, lim, nsd_ck)
    parameters["normal_stress_readings"] = {
        name: {**_normal_stress(f), "quasi_static": [
            {"activity": float(a), **_estimate(v, e, "not in the index")} for a, v, e in
            zip(qs["activity"], column(qs, name), column(qs, name + "_err"), strict=True)]}
        for name, f in nsd_readings.items()}
    parameters["rigidity_transition"]["at_smallest_i"] = {
        "inertial_number": json_number(i_low),
        "activities": [float(x) for x in rig_low.activity],
        "A_t": _estimate(rig_low.a_t, rig_low.a_t_err, rig_low.reason),
        "fit": rig_low.fit.as_dict(),
        "bracket": [json_number(x) for x in rig_low.bracket],
    }
    parameters["n_points_all"] = len(everything["activity"])
    for key, rows, what in (
            ("left_out", selection.left_out(everything),
             f"of {parameters['n_points_all']} points left out of the fits (not stationary or "
             "not homogeneous; hollow in the mu(I) and phi(I) figures): see 'Points left out'"),
            ("kept_short_windows", selection.kept_short(everything),
             "point(s) not stationary only for a window too short to test, no drift found, "
             "kept in the fits (--keep-short-windows): see 'Points kept with a short window'")):
        parameters[key] = rows
        if rows:
            parameters["warnings"].append(f"{len(rows)} {what}")
    if selection.unchecked:
        parameters["warnings"].append(
            f"{selection.unchecked} point(s) carry no stationarity or homogeneity verdict (run "
            "before activegran recorded them): kept in the fits, unchecked")
    corr_rows, corr_warning = correlations or ([], None)
    if corr_warning:
        parameters["warnings"].append(corr_warning)
    has_hist = (HISTOGRAM_COLUMN in qs and qs[HISTOGRAM_COLUMN].ndim == 2
                and qs[HISTOGRAM_COLUMN].shape[1] > 0 and np.isfinite(qs[HISTOGRAM_COLUMN]).any())

    def params_vs_a(fig, names, labels):
        axes = fig.subplots(1, len(names))
        for ax, name, label in zip(np.atleast_1d(axes), names, labels, strict=True):
            if not _plot_parameter(ax, rheo.activity, *rheo.values(name), label=label,
                                   color="k"):
                note_on_axes(ax, f"{name} not fitted for any activity")
            ax.set_xlabel(r"activity $A$")
            ax.set_ylabel(label)
        return np.atleast_1d(axes)

    def mu_parameters(fig):
        axes = params_vs_a(fig, ("delta_mu", "i_0", "a"),
                           (r"$\Delta\mu$", r"$I_0$", r"$a = \Delta\mu / I_0$"))
        if newt.activity.size and _plot_parameter(axes[2], newt.activity, *newt.a,
                                                  label=r"$a$ from $\mu = aI$ (log-log)",
                                                  color="C3"):
            legend(axes[2], 7)
        for ax in axes[1:]:
            if any(line.get_xydata().size for line in ax.get_lines()):
                ax.set_yscale("log")

    def angles(fig):
        axes = fig.subplots(2, 2)
        specs = [("axis_ex", "amp_ex", r"axis of $e_i$ vs $x$ [deg] (mod 180)",
                  r"second-harmonic amplitude ($e_i$ vs $x$)"),
                 ("angle_ev", "amp_ev", r"most probable angle $e_i$ to $v_i$ [deg]",
                  r"first-harmonic amplitude ($e_i$ to $v_i$)")]
        for k, (angle, amp, angle_label, amp_label) in enumerate(specs):
            plot_orientation(axes[0, k], axes[1, k], table, angle, amp, colorbar=k == 1)
            axes[0, k].set_ylabel(angle_label)
            axes[1, k].set_ylabel(amp_label)

    figures = []  # (file name, figure size [in], caption, draw(figure))

    def add(name, size, caption, draw):
        figures.append((name, size, caption, draw))

    def with_left_out(fig, quantity):
        ax = rheo.plot(fig.add_subplot(), quantity)
        if len(left["activity"]):
            ax.scatter(left["inertial_number"], column(left, quantity), s=30,
                       facecolors="none", edgecolors="0.3", zorder=3,
                       label="left out: not steady or not homogeneous")
            legend(ax, 7)

    add("mu_of_i.png", (6, 4.5),
        "Friction mu(I) per activity A with fits mu_c + Delta_mu / (1 + I_0/I) (docs/model.md 7); "
        "hollow: points left out of the fits (not stationary or not homogeneous).",
        lambda f: with_left_out(f, "mu"))
    add("phi_of_i.png", (6, 4.5),
        "Packing fraction phi(I) per activity with fits phi_c - b I; hollow: left out.",
        lambda f: with_left_out(f, "phi"))
    add("mu_c_of_a.png", (6, 4.5),
        "Quasi-static friction mu_c(A) and the hinge fitted to it (a plateau, a straight "
        "fall, zero above): its root is A_t; squares: mu at the smallest I of each activity "
        "and the same hinge on them (the cross-check of the report's 'Transition estimates').",
        lambda f: rig.plot(f.add_subplot(), rig_low, rf"$\mu$ at $I = {i_low:.3g}$"))
    add("mu_parameters_of_a.png", (13, 4),
        "mu(I) fit parameters Delta_mu, I_0 and a = Delta_mu / I_0 against A; "
        "a from the Newtonian log-log fit above A_t.",
        mu_parameters)
    add("newtonian.png", (6, 4.5),
        "mu/I against I above A_t: flat at a where mu = a I (Newtonian).",
        lambda f: newt.plot(f.add_subplot()))
    add("phi_c_of_a.png", (10, 4),
        "phi(I) fit parameters phi_c(A) and b(A).",
        lambda f: params_vs_a(f, ("phi_c", "b"), (r"$\phi_c$", r"$b$")))
    def normal_stress(fig):
        ax = fig.add_subplot()
        nsd.plot(ax)
        if np.isfinite(column(qs, "delta_sigma_ck")).any():
            nsd_ck.plot(ax)

    add("delta_sigma_of_a.png", (6, 4.5),
        "Normal stress difference at the smallest I per A, with the fit c (A - A_t): of the "
        "contact stress (black), and of contact + kinetic stress (the ck reading, blue).",
        normal_stress)
    add("delta_z_of_a.png", (6, 4.5),
        "Distance to isostaticity delta_Z per A extrapolated to I -> 0 (line in sqrt(I) through "
        "the 3 smallest I; grey: the smallest I), and where it changes sign.",
        lambda f: iso.plot(f.add_subplot()))
    add("angles_of_a.png", (11, 8),
        "Orientation against A, one line per I: the axis of e_i vs x (second harmonic, "
        "mod 180 deg) and the angle from e_i to the non-affine velocity v_i (first "
        "harmonic), with block errors; hollow: undetermined (amplitude not above the "
        "noise floor, dashed in the lower panels).",
        angles)
    add("stress_readings_of_a.png", (11, 4.5),
        "At the smallest I of each A, the friction and the normal stress difference that each "
        "reading of the stress gives, relative to its own normal stress (docs/model.md 6): "
        "the contact stress alone (black, what the barostat holds), with the kinetic stress, "
        "with the active forces' virial on unwrapped positions (LAMMPS's fix virial) or on "
        "the displacements since the shear began (the swim stress).",
        lambda f: plot_stress_readings(*f.subplots(1, 2), qs))
    add("frac_dz2_of_a.png", (6, 4.5),
        "Fraction of grains with delta_Z_i near 2 against A, one line per I.",
        lambda f: plot_versus_activity(f.add_subplot(), table, "frac_dz2",
                                       ylabel=r"fraction with $\delta Z_i \approx 2$"))
    if has_hist:
        add("dz_histograms.png", (6, 4.5),
            "Per-grain delta_Z distributions at the smallest I, coloured by A.",
            lambda f: plot_dz_histograms(f.add_subplot(), qs))
    add("g_of_gamma.png", (6, 4.5),
        "Fluidity G = sqrt(A) I / mu against Gamma = I / sqrt(A) at fixed phi "
        "(constant-volume view); stars: maximal fluidity.",
        lambda f: cv.plot(f.add_subplot()))
    add("g_c_of_phi.png", (6, 4.5),
        "G_c(phi), the Gamma -> 0 limit of G, and phi_t where it vanishes.",
        lambda f: lim.plot(f.add_subplot()))
    add("phase_diagram_a_i.png", (6.5, 4.5),
        "Phase diagram in (A, I): hyperstatic points (delta_Z < 0), the delta_Z = 0 line "
        "and the mu_c = 0 line A = A_t.",
        lambda f: plot_phase_diagram_ai(f.add_subplot(), table, rig))
    add("phase_diagram_phi_gamma.png", (6.5, 4.5),
        "Phase diagram in (phi, Gamma): hyperstatic points, the G_c = 0 line phi = phi_t "
        "and the line of maximal fluidity.",
        lambda f: plot_phase_diagram_phi_gamma(f.add_subplot(), table, cv, lim))

    if corr_rows:
        add("velocity_correlation.png", (11, 4.5),
            "Spatial correlation C(r) of the non-affine velocities at the smallest I (left) and "
            "its first zero xi_0 against A per I (right; dotted: half the cell side, the bound).",
            lambda f: correlation.plot(*f.subplots(1, 2), corr_rows))

    written = []
    for name, size, _, draw in figures:
        fig = Figure(figsize=size, layout="constrained")
        draw(fig)
        fig.savefig(out / name, dpi=110)
        written.append(out / name)
    parameters["figures"] = [name for name, *_ in figures]
    if not has_hist:
        parameters["warnings"].append("no per-grain delta_Z histograms (column dz_hist) in "
                                      "the index: histogram figure skipped")

    json_path = out / "fit_parameters.json"
    json_path.write_text(json.dumps(parameters, indent=2, allow_nan=False) + "\n")
    csv_path = out / "fit_parameters.csv"
    _write_csv(csv_path, parameters)
    md_path = out / "report.md"
    md_path.write_text(_markdown(parameters, [(n, c) for n, _, c, _ in figures],
                                 correlation.markdown(corr_rows) + _left_out_markdown(parameters)
                                 + _readings_markdown(parameters)))
    written += [csv_path, json_path, md_path]
    if corr_rows:
        correlation.write_csv(out / "velocity_correlation.csv", corr_rows)
        written.append(out / "velocity_correlation.csv")
    return Report(out_dir=out, files=tuple(written), parameters=parameters)


# the normal stress difference of every stress reading (docs/model.md 6): the study's
# sigma_xx / P - 1 and (sigma_xx - sigma_yy) / P, of the contact stress and of each reading
NORMAL_STRESS_READINGS = ("delta_sigma", "delta_sigma_diff",
                          *(f"delta_sigma_p_{r}" for r in ("ck", "ca", "cka", "cs", "cks")),
                          *(f"delta_sigma_{r}" for r in ("ck", "ca", "cka", "cs", "cks")))


def _left_out_markdown(p: dict) -> list[str]:
    lines = []
    for key, title, text in (
            ("left_out", "Points left out",
             "Not stationary or not homogeneous (docs/model.md 6, \"Steady and homogeneous\"): "
             "their averages may mix states, so the fits above do not use them."),
            ("kept_short_windows", "Points kept with a short window",
             "Homogeneous and not stationary only because their window holds too few "
             "autocorrelation times to test, with no drift found (--keep-short-windows): the "
             "fits above use them; their errors are the block errors of a short window.")):
        rows = p.get(key) or []
        if not rows:
            continue
        lines += [f"## {title}", "", text, "",
                  "| point | I | A | seed | reason |", "|---|---|---|---|---|"]
        for r in rows:
            seed = "" if r["seed"] is None else f"{r['seed']:g}"
            lines.append(f"| {r['point_id']} | {r['inertial_number']:g} | {r['activity']:g} | "
                         f"{seed} | {r['reason']} |")
        lines.append("")
    return lines


def _readings_markdown(p: dict) -> list[str]:
    from activegran.analysis.fit_parameters import _md

    lines = ["## Normal stress difference of every reading", "",
             "c in c (A - A_t) fitted to the quasi-static values above A_t, for the study's "
             "sigma_xx / P - 1 (P the imposed pressure) and for (sigma_xx - sigma_yy) / P, of the "
             "contact stress and of each reading (docs/model.md 6).", "",
             "| quantity | c | note |", "|---|---|---|"]
    readings = p["normal_stress_readings"]
    for name, fit in readings.items():
        lines.append(f"| {name} | {_md(fit['c'])} | {fit['c'].get('reason') or ''} |")
    pairs = [("contact", "delta_sigma", "delta_sigma_diff")] + [
        (r, f"delta_sigma_p_{r}", f"delta_sigma_{r}") for r in ("ck", "ca", "cka", "cs", "cks")]
    lines += ["", "Quasi-static values (the smallest I of each A): sigma_xx / P - 1 over "
              "(sigma_xx - sigma_yy) / P, per reading.", "",
              "| A | " + " | ".join(r for r, _, _ in pairs) + " |",
              "|---|" + "---|" * len(pairs)]
    rows = readings["delta_sigma"]["quasi_static"]
    for k, row in enumerate(rows):
        cells = [f"{_md(readings[a]['quasi_static'][k])} / {_md(readings[b]['quasi_static'][k])}"
                 for _, a, b in pairs]
        lines.append(f"| {row['activity']:.4g} | " + " | ".join(cells) + " |")
    return lines + [""]


def reread(table: dict, base: Path, homogeneous: bool = False,
           since: float | None = None) -> dict:
    """The index with each point re-averaged from its run file (column ``file``, relative to
    ``base``; :func:`run_summary`): over its homogeneous samples only (``homogeneous``; adds
    ``strain_kept``, and the point counts as homogeneous when any strain is kept) and/or from
    the strain ``since`` on (a longer transient; adds ``averaged_since``).  Rows whose file
    cannot be read keep their values (``strain_kept``, ``averaged_since`` NaN)."""
    from activegran.io import RunFileError

    table = {k: np.array(v, copy=True) for k, v in table.items()}
    n = len(table["activity"])
    added = (["strain_kept"] if homogeneous else []) + (["averaged_since"] if since is not None
                                                        else [])
    for key in added:
        table[key] = np.full(n, np.nan)
    if homogeneous:
        table.setdefault("homogeneous", np.full(n, np.nan))
    for k, name in enumerate(table.get("file", [])):
        try:
            s = run_summary(base / str(name), homogeneous_only=homogeneous, since=since)
        except (RunFileError, OSError, KeyError, ValueError):
            continue
        for key, v in s.items():
            if key in table and np.ndim(v) == 0:
                _set_cell(table, key, k, v)
        if homogeneous:
            table["strain_kept"][k] = s.get("strain_kept", np.nan)
            table["homogeneous"][k] = float(s.get("strain_kept", 0.0) > 0)
        if since is not None:
            table["averaged_since"][k] = float(since)
    return table


def _set_cell(table: dict, key: str, k: int, v):
    """``table[key][k] = v``: a number into a numeric column (a whole one into an integer
    column); a text (a note) into a text column, widened for it, or into a column read as
    numbers because all its cells were empty (all NaN), which becomes text ("" where empty)."""
    col = table[key]
    if not isinstance(v, str):
        if col.dtype.kind == "f":
            col[k] = float(v)
        elif col.dtype.kind in "iu" and float(v).is_integer():
            col[k] = int(v)
        return
    if col.dtype.kind == "f" and not np.isnan(col).all():
        return
    cells = ["" if isinstance(x, float) and np.isnan(x) else str(x) for x in col.tolist()]
    cells[k] = v
    table[key] = np.array(cells, dtype=str)


def leave_out(table: dict, ids, reason: str = "left out on request (--leave-out)") -> dict:
    """The index with the points ``ids`` (``point_id``) marked to be left out of the fits
    (``left_out_note``: listed with ``reason`` in the report); an id the index does not hold is
    an error."""
    ids = [str(i) for i in ids]
    have = [str(v) for v in table.get("point_id", [])]
    missing = [i for i in ids if i not in have]
    if missing:
        raise ValueError(f"--leave-out {missing[0]}: no such point_id in the index")
    before = table.get("left_out_note", [""] * len(table["activity"]))
    notes = [reason if pid in ids else ("" if str(v) == "nan" else str(v))
             for pid, v in zip(have, before)]
    return {**table, "left_out_note": np.array(notes, dtype=str)}


def analyze(index_path, out_dir, homogeneous: bool = False, leave: tuple = (),
            since: float | None = None, keep_short_windows: bool = False,
            **analyses) -> Report:
    """CLI entry point: ``activegran analyze DIR [DIR ...] -o REPORT_DIR``.

    ``index_path`` is the sweep directory (holding ``index.csv``), the CSV itself, or a list of
    them read as one index (:func:`join_indexes`); ``leave``: point ids left out of the fits
    (:func:`leave_out`); ``homogeneous``, ``since``: each point re-averaged from its run file
    over its homogeneous samples, from that strain on (:func:`reread`); ``keep_short_windows``
    and ``analyses`` go to :func:`make_report`. The run files the index names (column ``file``,
    relative to the index's folder) give the velocity correlations.
    """
    analyses["keep_short_windows"] = keep_short_windows
    if isinstance(index_path, Mapping):
        return make_report(load_index(index_path), out_dir, **analyses)
    if isinstance(index_path, (list, tuple)):
        table, base = join_indexes(index_path)
    else:
        table, base = load_index(index_path), index_csv(index_path).parent
    if leave:
        table = leave_out(table, leave)
    if homogeneous or since is not None:
        table = reread(table, base, homogeneous, since)
    if "correlations" not in analyses:
        analyses["correlations"] = correlation.sweep_correlations(table, base)
    return make_report(table, out_dir, **analyses)
