"""Rheology report: load the sweep index, run every SPEC 7 analysis, write files.

``analyze(DIR, REPORT_DIR)`` (the entry point of ``activegran analyze DIR -o REPORT_DIR``)
reads ``DIR/index.csv`` and writes into ``REPORT_DIR``: ``fit_parameters.csv``,
``fit_parameters.json``, one PNG per figure and ``report.md``. A quantity that cannot
be fitted is reported as ``null`` with a reason (json), an empty cell with the reason
(csv, markdown) and a panel saying why (PNG), never as a crash.

Figures use ``matplotlib.figure.Figure`` directly (Agg canvas, no pyplot state, no
display needed). Pure numpy/scipy/matplotlib: no Taichi here.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from activegran.analysis.constant_volume import ConstantVolume, FluidityLimit
from activegran.analysis.fits import (
    IsostaticityCrossing,
    NewtonianRegime,
    NormalStressDifference,
    RheologyFits,
    RigidityTransition,
    Table,
    by_inertial_number,
    colour_scale,
    column,
    error_bars,
    format_pm,
    json_number,
    legend,
    note_on_axes,
    quasi_static,
    sign_changes,
)

# Columns of the sweep index (SPEC 6); each of ERROR_COLUMNS has a ``NAME_err`` companion.
ERROR_COLUMNS = ("mu", "phi", "coordination", "sliding_fraction", "delta_z", "delta_sigma",
                 "frac_dz2")
# orientation statistics (SPEC 6): e-x axis and e-v angle [deg], NaN when undetermined
# (amplitude not above the noise floor), their raw values, amplitudes and floors
ORIENTATION_COLUMNS = ("axis_ex", "axis_ex_err", "axis_ex_raw", "amp_ex", "amp_ex_floor",
                       "angle_ev", "angle_ev_err", "angle_ev_raw", "amp_ev", "amp_ev_floor")
MAY_BE_UNDETERMINED = ("axis_ex", "axis_ex_err", "angle_ev", "angle_ev_err")
REQUIRED_COLUMNS = (("inertial_number", "activity") + ERROR_COLUMNS
                    + tuple(f"{c}_err" for c in ERROR_COLUMNS)
                    + ORIENTATION_COLUMNS + ("strain_averaged",))
HISTOGRAM_COLUMN = "dz_hist"  # per-grain delta_Z counts over bin edges -3..3 (JSON list in CSV)
HISTOGRAM_RANGE = (-3.0, 3.0)
MIN_STRAIN = 100.0  # SPEC 6: average over a strain of at least 100


# --------------------------------------------------------------------------- loading


def load_index(path_or_dict) -> dict[str, np.ndarray]:
    """The sweep index as a dict of numpy arrays, validated.

    Accepts a mapping of columns, a CSV file with a header, or a directory holding
    ``index.csv`` (what the sweep runner writes). Every column of ``REQUIRED_COLUMNS``
    must be present and numeric (empty cells read as NaN); ``dz_hist``, when present,
    becomes an ``(n_rows, n_bins)`` float array (NaN rows where empty). Other columns
    are kept, as floats when they all parse, else as strings.
    Raises ValueError with a one-line message naming the offending column.
    """
    if isinstance(path_or_dict, Mapping):
        source = "index"
        raw = {str(k): v for k, v in path_or_dict.items()}
    else:
        path = Path(path_or_dict)
        if path.is_dir():
            path = path / "index.csv"
        source = str(path)
        try:
            with open(path, newline="") as fh:
                reader = csv.DictReader(fh)
                if reader.fieldnames is None:
                    raise ValueError(f"{source}: empty file, no header")
                rows = list(reader)
        except (UnicodeDecodeError, csv.Error) as exc:
            detail = " ".join(str(exc).split())
            raise ValueError(f"{source} is not a CSV index written by activegran sweep ({detail}): "
                             "re-run the sweep to rewrite it") from None
        except OSError as exc:
            raise ValueError(f"{source} cannot be read: {exc.strerror or exc}") from None
        raw = {name.strip(): [r[name] for r in rows] for name in reader.fieldnames}
    for name in REQUIRED_COLUMNS:
        if name not in raw and name not in ORIENTATION_COLUMNS:
            raise ValueError(f"{source}: missing column '{name}'")
    n = len(raw["inertial_number"])
    table: dict[str, np.ndarray] = {}
    for name, values in raw.items():
        if name == HISTOGRAM_COLUMN:
            table[name] = _histograms(values, source)
        elif name in REQUIRED_COLUMNS:
            table[name] = _floats(values, name, source)
        else:
            try:
                table[name] = _floats(values, name, source)
            except ValueError:
                table[name] = np.asarray(values, dtype=str)
        if len(table[name]) != n:
            raise ValueError(f"{source}: column '{name}' has {len(table[name])} rows, "
                             f"expected {n}")
    return table


def _floats(values, name: str, source: str) -> np.ndarray:
    if isinstance(values, np.ndarray) and values.dtype.kind in "fiub":
        return values.astype(float)
    out = np.empty(len(values))
    for k, v in enumerate(values):
        if isinstance(v, str) and v.strip() == "":
            out[k] = np.nan
            continue
        try:
            out[k] = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{source}: column '{name}' row {k}: non-numeric value {v!r}") \
                from None
    return out


def _histograms(values, source: str) -> np.ndarray:
    if isinstance(values, np.ndarray) and values.ndim == 2:
        return values.astype(float)
    rows = []
    for k, v in enumerate(values):
        if isinstance(v, str):
            v = v.strip()
            try:
                v = json.loads(v) if v else None
            except json.JSONDecodeError:
                raise ValueError(f"{source}: column '{HISTOGRAM_COLUMN}' row {k}: "
                                 "not a JSON list") from None
        try:
            rows.append(None if v is None else np.asarray(v, float).ravel())
        except (TypeError, ValueError):
            raise ValueError(f"{source}: column '{HISTOGRAM_COLUMN}' row {k}: "
                             "not a list of numbers") from None
    lengths = {r.size for r in rows if r is not None}
    if len(lengths) > 1:
        raise ValueError(f"{source}: column '{HISTOGRAM_COLUMN}' has rows of different "
                         f"lengths {sorted(lengths)}")
    n_bins = lengths.pop() if lengths else 0
    return np.array([np.full(n_bins, np.nan) if r is None else r for r in rows]).reshape(
        len(rows), n_bins)


# --------------------------------------------------------------------------- figures


def plot_versus_activity(ax, index: Table, name: str, scale: float = 1.0,
                         ylabel: str = "", colorbar: bool = True):
    """One column against ``A``, a line per inertial number coloured by ``I``."""
    groups = by_inertial_number(index)
    if not groups:
        note_on_axes(ax, "no data")
        return ax
    colour = colour_scale(ax, [i for i, _ in groups], r"inertial number $I$", log=True,
                          colorbar=colorbar)
    for i, s in groups:
        err = column(s, name + "_err") * scale if name + "_err" in s else None
        ax.errorbar(s["activity"], column(s, name) * scale,
                    yerr=None if err is None else error_bars(err),
                    fmt="o-", ms=3, lw=1, capsize=2, color=colour(i))
    ax.set_xlabel(r"activity $A$")
    ax.set_ylabel(ylabel or name)
    return ax


def plot_orientation(ax_angle, ax_amp, index: Table, angle: str, amp: str,
                     colorbar: bool = True):
    """An orientation angle and its amplitude against ``A``, a line per ``I``: determined
    angles filled with their errors, undetermined ones hollow at their raw value; the
    amplitude's noise floor dashed."""
    groups = by_inertial_number(index)
    if not groups or amp not in index:
        for ax in (ax_angle, ax_amp):
            note_on_axes(ax, "no data" if not groups else
                         f"the index has no {angle} (written before this statistic)")
        return
    colour = colour_scale(ax_angle, [i for i, _ in groups], r"inertial number $I$", log=True,
                          colorbar=colorbar)
    for i, s in groups:
        a = s["activity"]
        value, raw, err = column(s, angle), column(s, angle + "_raw"), column(s, angle + "_err")
        known = np.isfinite(value)
        ax_angle.plot(a, raw, "-", lw=0.8, color=colour(i))
        ax_angle.errorbar(a[known], value[known], yerr=error_bars(err[known]), fmt="o", ms=4,
                          capsize=2, color=colour(i))
        ax_angle.plot(a[~known], raw[~known], "o", ms=4, mfc="none", color=colour(i))
        ax_amp.plot(a, column(s, amp), "o-", ms=3, lw=1, color=colour(i))
        ax_amp.plot(a, column(s, amp + "_floor"), "--", lw=0.8, color=colour(i))
    for ax in (ax_angle, ax_amp):
        ax.set_xlabel(r"activity $A$")


def plot_dz_histograms(ax, table: Table, colorbar: bool = True):
    """Per-grain ``delta_Z`` distributions at the smallest ``I``, coloured by ``A``."""
    hist = np.asarray(table[HISTOGRAM_COLUMN], float)
    activity = np.asarray(table["activity"], float)
    edges = np.linspace(*HISTOGRAM_RANGE, hist.shape[1] + 1)
    centres, width = 0.5 * (edges[1:] + edges[:-1]), edges[1] - edges[0]
    colour = colour_scale(ax, activity, r"activity $A$", colorbar=colorbar)
    for a, counts in zip(activity, hist, strict=True):
        total = np.nansum(counts)
        if total > 0:
            ax.step(centres, counts / (total * width), where="mid", color=colour(a), lw=1)
    ax.axvline(0, color="0.7", lw=0.8)
    ax.axvline(2, color="0.7", lw=0.8, ls=":")
    ax.set_xlabel(r"per-grain $\delta Z_i = 3 + \zeta_i - Z_i$")
    ax.set_ylabel("probability density")
    return ax


def _delta_z_markers(ax, x, y, dz):
    """Points coloured by ``delta_Z``: hyperstatic (< 0) black-edged squares, else circles."""
    import matplotlib as mpl

    lim = max(float(np.nanmax(np.abs(dz))), 1e-6) if np.isfinite(dz).any() else 1.0
    norm = mpl.colors.TwoSlopeNorm(vcenter=0.0, vmin=-lim, vmax=lim)
    cmap = mpl.colormaps["RdBu_r"]
    solid = dz < 0
    ax.scatter(x[solid], y[solid], c=cmap(norm(dz[solid])), marker="s", s=32,
               edgecolors="k", linewidths=0.8, label=r"hyperstatic $\delta Z < 0$")
    ax.scatter(x[~solid], y[~solid], c=cmap(norm(dz[~solid])), marker="o", s=22,
               edgecolors="0.6", linewidths=0.5, label=r"hypostatic $\delta Z \geq 0$")
    ax.figure.colorbar(mpl.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax,
                       label=r"$\delta Z$")


def plot_phase_diagram_ai(ax, index: Table, rigidity: RigidityTransition):
    """Hyperstatic region in ``(A, I)`` with the ``mu_c = 0`` line ``A = A_t`` (SPEC 7)."""
    a, i, dz = (column(index, n) for n in ("activity", "inertial_number", "delta_z"))
    good = np.isfinite(a) & np.isfinite(i) & (i > 0) & np.isfinite(dz)
    if not good.any():
        note_on_axes(ax, "no data")
        return ax
    _delta_z_markers(ax, a[good], i[good], dz[good])
    boundary = [(x0, ii) for ii, s in by_inertial_number(index)
                for x0, _ in sign_changes(s["activity"], column(s, "delta_z"))]
    if boundary:
        bx, by = np.array(boundary).T
        ax.plot(bx, by, "k-", lw=1.2, label=r"$\delta Z = 0$")
    if rigidity.fit.ok:
        ax.axvline(rigidity.a_t, color="C3", ls="--", label=r"$\mu_c = 0$ ($A = A_t$)")
        if np.isfinite(rigidity.a_t_err):
            ax.axvspan(rigidity.a_t - rigidity.a_t_err, rigidity.a_t + rigidity.a_t_err,
                       color="C3", alpha=0.12)
    else:
        ax.set_title(f"mu_c = 0 line not available: {rigidity.reason}", fontsize=7)
    ax.set_yscale("log")
    ax.set_xlabel(r"activity $A$")
    ax.set_ylabel(r"inertial number $I$")
    legend(ax, 7)
    return ax


def plot_phase_diagram_phi_gamma(ax, index: Table, cv: ConstantVolume, limit: FluidityLimit):
    """The same in ``(phi, Gamma)`` with ``G_c = 0`` (``phi = phi_t``) and maximal fluidity."""
    a, i, phi, dz = (column(index, n) for n in ("activity", "inertial_number", "phi", "delta_z"))
    good = (a > 0) & (i > 0) & np.isfinite(phi) & np.isfinite(dz)
    if not good.any():
        note_on_axes(ax, "no data with A > 0 (Gamma = I / sqrt(A) needs A > 0)")
        return ax
    _delta_z_markers(ax, phi[good], i[good] / np.sqrt(a[good]), dz[good])
    boundary = []
    for k, p in enumerate(cv.phi):
        gm, dzk = cv.gamma[k], cv.delta_z[k]
        keep = np.isfinite(gm) & (gm > 0) & np.isfinite(dzk)
        boundary += [(p, np.exp(x0)) for x0, _ in sign_changes(np.log(gm[keep]), dzk[keep])]
    if boundary:
        bx, by = np.array(boundary).T
        ax.plot(bx, by, "k-", lw=1.2, label=r"$\delta Z = 0$")
    if cv.phi.size:
        gamma_max, _, interior = cv.max_fluidity
        if interior.any():
            ax.plot(cv.phi[interior], gamma_max[interior], "*-", color="C2", ms=8,
                    label="maximal fluidity")
    if limit.root_fit.ok:
        ax.axvline(limit.phi_t, color="C3", ls="--", label=r"$G_c = 0$ ($\phi = \phi_t$)")
    else:
        reason = cv.reason or limit.root_fit.reason
        ax.set_title(f"G_c = 0 line not available: {reason}", fontsize=7)
    ax.set_yscale("log")
    ax.set_xlabel(r"packing fraction $\phi$")
    ax.set_ylabel(r"$\Gamma = I/\sqrt{A}$")
    legend(ax, 7)
    return ax


def _plot_parameter(ax, activity, value, error, label, **kw):
    finite = np.isfinite(value)
    if finite.any():
        ax.errorbar(activity[finite], value[finite], yerr=error_bars(error[finite]), fmt="o-",
                    ms=4, capsize=2, label=label, **kw)
    return finite.any()


# --------------------------------------------------------------------------- the report


@dataclass(frozen=True)
class Report:
    """What :func:`make_report` wrote: the folder, the files, and the fitted numbers."""

    out_dir: Path
    files: tuple[Path, ...]
    parameters: dict


def _estimate(value, error, reason: str | None = None) -> dict:
    value, error = float(value), float(error)
    ok = math.isfinite(value)
    return {"value": value if ok else None,
            "error": error if (ok and math.isfinite(error)) else None,
            "reason": None if ok else (reason or "not determined")}


def make_report(index, out_dir, *, rheology: RheologyFits | None = None,
                rigidity: RigidityTransition | None = None,
                newtonian: NewtonianRegime | None = None,
                normal_stress: NormalStressDifference | None = None,
                constant_volume: ConstantVolume | None = None,
                fluidity_limit: FluidityLimit | None = None) -> Report:
    """Run the SPEC 7 analyses on ``index`` and write the report into ``out_dir``.

    ``index`` is anything :func:`load_index` accepts. The keyword arguments are
    analysis objects configured through their ``__init__`` (defaults when None).
    """
    from matplotlib.figure import Figure

    table = load_index(index)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    rheo = (rheology or RheologyFits()).compute(table)
    rig = (rigidity or RigidityTransition()).compute(rheo.activity, *rheo.values("mu_c"))
    i_0 = dict(zip(rheo.activity, rheo.values("i_0")[0], strict=True))
    newt = (newtonian or NewtonianRegime()).compute(table, rig.a_t, i_0)
    qs = quasi_static(table)
    nsd = (normal_stress or NormalStressDifference()).compute(
        qs["activity"], qs["delta_sigma"], qs["delta_sigma_err"], rig.a_t, rig.a_t_err)
    iso = IsostaticityCrossing().compute_from_index(table)
    cv = (constant_volume or ConstantVolume()).compute(table)
    lim = (fluidity_limit or FluidityLimit()).compute(cv.phi, cv.gamma, cv.fluidity,
                                                       cv.fluidity_err)

    parameters = _parameters(table, rheo, rig, newt, qs, nsd, iso, cv, lim)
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

    add("mu_of_i.png", (6, 4.5),
        "Friction mu(I) per activity A with fits mu_c + Delta_mu / (1 + I_0/I) (SPEC 7).",
        lambda f: rheo.plot(f.add_subplot(), "mu"))
    add("phi_of_i.png", (6, 4.5),
        "Packing fraction phi(I) per activity with fits phi_c - b I.",
        lambda f: rheo.plot(f.add_subplot(), "phi"))
    add("mu_c_of_a.png", (6, 4.5),
        "Quasi-static friction mu_c(A) and its linear extrapolation to zero, A_t.",
        lambda f: rig.plot(f.add_subplot()))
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
    add("delta_sigma_of_a.png", (6, 4.5),
        "Normal stress difference at the smallest I per A, with the fit c (A - A_t).",
        lambda f: nsd.plot(f.add_subplot()))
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
    md_path.write_text(_markdown(parameters, [(n, c) for n, _, c, _ in figures]))
    return Report(out_dir=out, files=(csv_path, json_path, *written, md_path),
                  parameters=parameters)


def analyze(index_path, out_dir, **analyses) -> Report:
    """CLI entry point: ``activegran analyze DIR -o REPORT_DIR``.

    ``index_path`` is the sweep directory (holding ``index.csv``) or the CSV itself;
    ``analyses`` are passed on to :func:`make_report`.
    """
    return make_report(load_index(index_path), out_dir, **analyses)


# --------------------------------------------------------------------------- outputs


def _parameters(table, rheo, rig, newt, qs, nsd, iso, cv, lim) -> dict:
    warnings = []
    strain = column(table, "strain_averaged")
    short = int(np.sum(strain < MIN_STRAIN))
    if short:
        warnings.append(f"{short} point(s) averaged over a strain < {MIN_STRAIN:g} (SPEC 6)")
    newt_by_a = {float(a): (f, g) for a, f, g in
                 zip(newt.activity, newt.fixed_slope_fits, newt.free_slope_fits, strict=True)}
    if not all(c in table for c in ORIENTATION_COLUMNS):
        warnings.append("the index has no e-x axis / e-v angle columns (its points were run "
                        "before these statistics): rerun them for the orientation figure")
    qs_names = ("delta_z", "delta_sigma", "coordination", "sliding_fraction", "frac_dz2")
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
            **{n: _estimate(qs[n][k], qs[n + "_err"][k]) for n in qs_names},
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
                          "zero_tolerance": rig.zero_tolerance},
            "fit": rig.fit.as_dict(),
        },
        "newtonian": {"reason": newt.reason, "i_max": newt.i_max,
                      "i_max_over_i0": newt.i_max_over_i0,
                      "activities": [float(x) for x in newt.activity],
                      "i_cut": [json_number(x) for x in newt.i_cut]},
        "normal_stress_difference": {
            "c": _estimate(nsd.c, nsd.c_err, nsd.fit.reason),
            "fit": nsd.fit.as_dict(),
            "free_fit": nsd.free_fit.as_dict(),
        },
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
              ("isostaticity", "A_iso"), ("constant_volume", "phi_t")]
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


def _markdown(p: dict, figures) -> str:
    lines = ["# activegran rheology report", "",
             (f"{p['n_points']} simulation points, {len(p['per_activity'])} activities. "
              "Fits and choices: SPEC section 7; errors are 1-sigma from the fit covariance."),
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
        ("A where quasi-static delta_Z changes sign", p["isostaticity"]["A_iso"]),
        ("phi_t (G_c(phi) -> 0)", p["constant_volume"]["phi_t"]),
    ]
    lines += ["## Transition estimates", "", "| quantity | value | note |", "|---|---|---|"]
    for label, est in globals_:
        lines.append(f"| {label} | {_md(est)} | {est.get('reason') or ''} |")
    used = p["rigidity_transition"]["activities_used"]
    lines += ["", (f"A_t from the falling part of mu_c(A) at A = {used} "
                   f"(selection {p['rigidity_transition']['selection']})."), ""]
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
    lines += ["", "## Figures", ""]
    for name, caption in figures:
        lines += [f"![{caption}]({name})", "", f"*{caption}*", ""]
    lines += [("All numbers: `fit_parameters.csv`, `fit_parameters.json` "
               "(null value = not determined, with the reason)."), ""]
    return "\n".join(lines)
