"""Figures of the rheology report drawn from the sweep index (docs/model.md 7): quantities against
``A``, orientation, per-grain ``delta_Z`` histograms, the two phase diagrams.

Each function draws on a given matplotlib ``Axes``. Pure numpy/matplotlib: no Taichi here.
"""

from __future__ import annotations

import numpy as np

from activegran.analysis.constant_volume import ConstantVolume, FluidityLimit
from activegran.analysis.fitting import sign_changes
from activegran.analysis.plotting import colour_scale, error_bars, legend, note_on_axes
from activegran.analysis.rigidity import RigidityTransition
from activegran.analysis.sweep_index import HISTOGRAM_COLUMN, HISTOGRAM_RANGE
from activegran.analysis.tables import Table, by_inertial_number, column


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
    """Hyperstatic region in ``(A, I)`` with the ``mu_c = 0`` line ``A = A_t`` (docs/model.md 7)."""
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


# the stress readings of docs/model.md 6 (columns pressure_R, mu_R, delta_sigma_R)
STRESS_READINGS = (("ck", "contact + kinetic"), ("ca", "contact + active"),
                   ("cka", "contact + kinetic + active (LAMMPS, fix virial on)"),
                   ("cs", "contact + swim"), ("cks", "contact + kinetic + swim"))


def plot_stress_readings(ax_mu, ax_ds, qs: Table):
    """At the smallest I of each A: the friction ``mu_R / pressure_R`` and the normal stress
    difference ``delta_sigma_R / pressure_R`` that each stress reading gives (what a run whose
    barostat held that reading at P would report), with the contact stress's own ``mu`` and
    ``delta_sigma`` for reference.  Errors combine the two parts' as if independent."""
    if "mu_cka" not in qs:
        for ax in (ax_mu, ax_ds):
            note_on_axes(ax, "the index has no stress readings (written before them)")
        return
    a = np.asarray(qs["activity"], float)
    for ax, name in ((ax_mu, "mu"), (ax_ds, "delta_sigma")):
        ax.errorbar(a, column(qs, name), yerr=error_bars(column(qs, name + "_err")), fmt="o-",
                    ms=4, lw=1.2, capsize=2, color="k", label="contact (mu, delta_sigma)")
        for k, (reading, label) in enumerate(STRESS_READINGS):
            p, ep = column(qs, f"pressure_{reading}"), column(qs, f"pressure_{reading}_err")
            v, ev = column(qs, f"{name}_{reading}"), column(qs, f"{name}_{reading}_err")
            with np.errstate(divide="ignore", invalid="ignore"):
                r = v / p
                er = np.abs(r) * np.hypot(ev / v, ep / p)
            ax.errorbar(a, r, yerr=error_bars(er), fmt="s--", ms=3, lw=0.9, capsize=2,
                        color=f"C{k}", label=label)
        ax.axhline(0.0, color="0.6", lw=0.8)
        ax.set_xlabel(r"activity $A$")
    ax_mu.set_ylabel(r"friction $\mu_R / p_R$")
    ax_ds.set_ylabel(r"$(\sigma_{xx} - \sigma_{yy}) / p_R$")
    legend(ax_mu, fontsize=7)
