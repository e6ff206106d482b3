"""The constant-volume campaign (``barostat.enabled = false`` at chosen area fractions,
docs/model.md 4 and 7): the fluidity ``G(Gamma)`` at each ``phi``, its limit ``G_c(phi)`` as
``Gamma -> 0`` and ``phi_t``, where ``G_c`` vanishes.

At constant volume ``P`` is the unit of stress only, and ``Gamma = I / sqrt(A)`` and
``G = sqrt(A) I / mu`` (``mu = tau / P``) are those of the run whatever pressure it builds:
``G = gamma_dot sqrt(F rho d) / tau``.  A fluid has ``tau ~ gamma_dot`` as ``gamma_dot -> 0``
and a finite ``G_c``; a solid a yield stress, so ``G ~ Gamma -> 0``.  Pure numpy: no Taichi
here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from activegran.analysis.fitting import FitResult, fit_line
from activegran.analysis.tables import Table, column

PHI_DECIMALS = 4        # area fractions that round alike are one volume
LOW_GAMMA_POINTS = 3    # the smallest Gamma of a volume that G_c is fitted through
# a G_c this small counts as zero, and no G_c weighs in the hinge as if known better than half
# of it: the line through 2-3 points a volume gives G_c errors of 1e-4 where the model's
# (a solid's G = Gamma / mu_y has G_c = 0 only as the line's limit) is of 1e-3 (as
# RigidityTransition's zero_tolerance for mu_c)
ZERO_TOLERANCE = 0.01


@dataclass(frozen=True)
class Fluidity:
    """Per volume (``phi``, ascending) the points of ``G(Gamma)``: ``gamma``, ``g``,
    ``g_err`` (seeds averaged, their errors combined), ``seeds`` per point."""

    phi: np.ndarray
    gamma: list[np.ndarray]
    g: list[np.ndarray]
    g_err: list[np.ndarray]
    seeds: list[np.ndarray]


def fluidity(table: Table) -> Fluidity:
    """``G = sqrt(A) I / mu`` and ``Gamma = I / sqrt(A)`` of every row (the area fraction
    from ``phi``: at constant volume the configured one), grouped by volume and ``Gamma``:
    the seeds' mean, its error ``sqrt(sum e^2) / n`` with ``e = G mu_err / mu``.  A row whose
    ``mu`` is not positive has no finite ``G`` and is left out."""
    phi, gamma, g, g_err = _rows(table)
    ok = np.isfinite(g) & np.isfinite(phi)
    gamma = np.where(ok, gamma, np.nan)
    volumes = np.unique(phi[ok])
    out = Fluidity(phi=volumes, gamma=[], g=[], g_err=[], seeds=[])
    for v in volumes:
        here = ok & (phi == v)
        keys = np.unique(np.round(gamma[here], 10))
        rows = [here & (np.round(gamma, 10) == k) for k in keys]
        out.gamma.append(keys)
        out.g.append(np.array([g[r].mean() for r in rows]))
        out.g_err.append(np.array([np.sqrt(np.sum(g_err[r] ** 2)) / r.sum() for r in rows]))
        out.seeds.append(np.array([int(r.sum()) for r in rows]))
    return out


def _rows(table: Table):
    """Per row the volume ``phi`` (rounded), ``Gamma = I / sqrt(A)`` (NaN where ``A <= 0``),
    ``G = sqrt(A) I / mu`` and its error ``G mu_err / mu`` (NaN where ``mu <= 0``)."""
    inertial, activity = column(table, "inertial_number"), column(table, "activity")
    mu, mu_err = column(table, "mu"), column(table, "mu_err")
    phi = np.round(column(table, "phi"), PHI_DECIMALS)
    root = np.sqrt(np.where(activity > 0, activity, np.nan))
    safe = np.where(mu > 0, mu, 1.0)
    g = np.where(mu > 0, root * inertial / safe, np.nan)
    return phi, inertial / root, g, np.abs(g) * mu_err / safe


def left_out_points(kept: Table, left: Table) -> list[dict]:
    """The points the fits left out (not steady or not homogeneous) as the figure draws them
    (hollow): per row ``phi``, ``gamma``, ``g``, ``g_err`` (:func:`fluidity`'s, one seed
    each), ``mu``, ``mu_err``, ``delta_z``, ``strain``.  Of the runs of one (volume, Gamma,
    seed) only the longest, and none where a kept run has them; a row whose ``mu`` is not
    positive has no finite ``G`` (``g`` NaN)."""
    kept_phi, kept_gamma = _rows(kept)[:2]
    taken = {(p, round(g, 10), s)
             for p, g, s in zip(kept_phi, kept_gamma, column(kept, "seed"))}
    phi, gamma, g, g_err = _rows(left)
    seed, mu, mu_err = column(left, "seed"), column(left, "mu"), column(left, "mu_err")
    strain, dz = column(left, "strain_averaged"), column(left, "delta_z")
    best: dict = {}
    for k in range(len(mu)):
        key = (phi[k], round(gamma[k], 10), seed[k])
        if key in taken or not np.isfinite(gamma[k]):
            continue
        if key not in best or strain[best[key]] < strain[k]:
            best[key] = k
    return [dict(phi=float(phi[k]), gamma=float(gamma[k]), seed=float(seed[k]),
                 g=float(g[k]), g_err=float(g_err[k]), mu=float(mu[k]),
                 mu_err=float(mu_err[k]), delta_z=float(dz[k]), strain=float(strain[k]))
            for k in sorted(best.values(), key=lambda k: (phi[k], gamma[k], seed[k]))]


def critical_fluidity(gamma, g, g_err, points: int = LOW_GAMMA_POINTS) -> FitResult:
    """``G_c``: the intercept of the weighted line ``G = G_c + s Gamma`` through the
    ``points`` smallest ``Gamma`` (at least 2)."""
    order = np.argsort(gamma)[:points]
    fit = fit_line(np.asarray(gamma)[order], np.asarray(g)[order],
                   np.asarray(g_err)[order], names=("g_c", "slope"))
    return fit


def transition(phi, g_c, g_c_err, resamples: int = 400, seed: int = 0,
               zero_tolerance: float = ZERO_TOLERANCE) -> FitResult:
    """``phi_t``: the hinge ``G_c = s (phi_t - phi)`` below ``phi_t`` and 0 above, fitted to
    every volume by weighted least squares (``s`` in closed form for each ``phi_t`` of a fine
    scan; each ``G_c``'s error at least ``zero_tolerance / 2``), its error half the central
    68 % of a bootstrap over the volumes.  Not determined when no ``G_c`` is above its error,
    or when no volume at or above the best hinge's root has reached zero (``G_c <=
    max(zero_tolerance, 2 err)``: fluid at every one, ``phi_t`` denser than the campaign)."""
    phi, g_c, g_c_err = (np.asarray(a, dtype=float) for a in (phi, g_c, g_c_err))
    keep = np.isfinite(phi) & np.isfinite(g_c) & np.isfinite(g_c_err) & (g_c_err > 0)
    phi, g_c, err = phi[keep], g_c[keep], g_c_err[keep]
    w = 1.0 / np.maximum(err, 0.5 * zero_tolerance) ** 2
    names = ("slope", "root")
    if not np.any(g_c > err):
        return FitResult.failed(names, "no G_c above its error: solid at every area "
                                "fraction", int(keep.sum()))
    if phi.size < 3:
        return FitResult.failed(names, f"G_c at {phi.size} area fraction(s): the hinge "
                                "needs three", int(phi.size))
    best = _hinge(phi, g_c, w)
    if not np.any((phi >= best[1] - 1e-9) & (g_c <= np.maximum(zero_tolerance, 2 * err))):
        return FitResult.failed(names, f"G_c stays above zero up to phi = {phi.max():.4g}: "
                                "phi_t is denser than the campaign", int(phi.size))
    rng = np.random.default_rng(seed)
    roots = []
    for _ in range(resamples):
        k = rng.integers(0, phi.size, phi.size)
        if np.unique(phi[k]).size >= 3:
            roots.append(_hinge(phi[k], g_c[k], w[k])[1])
    lo, hi = np.percentile(roots, [16, 84]) if roots else (np.nan, np.nan)
    slope, root, chi2 = best
    return FitResult(params={"slope": slope, "root": root},
                     errors={"slope": float("nan"), "root": float(0.5 * (hi - lo))},
                     n_points=int(phi.size), chi2_red=chi2 / max(1, phi.size - 2),
                     weighted=True)


def _hinge(phi, g, w) -> tuple[float, float, float]:
    """(s, phi_t, chi2) of the best hinge ``s max(phi_t - phi, 0)`` on a scan of ``phi_t``
    from the sparsest volume to one range beyond the densest."""
    lo, hi = phi.min(), phi.max()
    scan = np.linspace(lo, hi + (hi - lo), 2001)
    h = np.maximum(scan[:, None] - phi[None, :], 0.0)            # (scan, points)
    den = (w * h * h).sum(axis=1)
    s = np.where(den > 0, (w * h * g).sum(axis=1) / np.where(den > 0, den, 1.0), 0.0)
    chi2 = (w * (g - s[:, None] * h) ** 2).sum(axis=1)
    k = int(np.argmin(chi2))
    return float(s[k]), float(scan[k]), float(chi2[k])


def analyse(table: Table) -> dict:
    """The campaign's numbers: per volume ``G_c`` (value, error, reason), the maximum of
    ``G(Gamma)`` (its ``Gamma`` and value) and ``phi_t``."""
    f = fluidity(table)
    rows = []
    for k, v in enumerate(f.phi):
        fit = critical_fluidity(f.gamma[k], f.g[k], f.g_err[k])
        j = int(np.nanargmax(f.g[k])) if np.isfinite(f.g[k]).any() else 0
        rows.append(dict(phi=float(v), points=len(f.gamma[k]),
                         g_c=fit.params["g_c"], g_c_err=fit.errors["g_c"], reason=fit.reason,
                         gamma_max=float(f.gamma[k][j]), g_max=float(f.g[k][j]),
                         interior=bool(0 < j < len(f.gamma[k]) - 1)))
    phi_t = transition([r["phi"] for r in rows], [r["g_c"] for r in rows],
                       [r["g_c_err"] for r in rows])
    return dict(fluidity=f, volumes=rows, phi_t=phi_t)


def pressure_view(table: Table, a_t: float, reference: Table | None = None) -> dict:
    """The fixed-volume points in the variables of the pressure-controlled runs, against the
    rigidity transition ``a_t`` found there.  A volume at ``phi`` builds its own pressure
    ``P' = sigma_yy`` (the stress the barostat would hold at ``P``); measured in it, the point
    is at ``A' = A P / P'``, ``I' = I sqrt(P / P')``, ``mu' = mu P / P'``.  If the two ensembles
    describe one material (the study's ``phi_t = phi_c(A_t)``), a volume with ``A' < a_t`` in
    the quasi-static limit has a yield stress (``G_c = 0``) and one with ``A' > a_t`` flows.
    Per ``Gamma``, ``phi_t_p`` is the area fraction where ``A'`` falls through ``a_t``
    (linear in ``phi`` between the two volumes on either side; NaN where ``A'`` does not cross
    it): the volume whose own pressure is that of the transition at that shear rate.
    ``reference``: an index of pressure-controlled points; each point then has ``phi_p``, the
    area fraction those runs have at its ``(I', A')`` (linear in ``(log I, A)`` between
    them; NaN outside their range): one material in both ensembles has ``phi_p = phi``."""
    inertial, activity = column(table, "inertial_number"), column(table, "activity")
    mu, p_own = column(table, "mu"), column(table, "sigma_yy")
    phi = np.round(column(table, "phi"), PHI_DECIMALS)
    ok = (activity > 0) & (p_own > 0) & np.isfinite(phi)
    ratio = np.where(ok, p_own, np.nan)
    gamma = np.round(inertial / np.sqrt(np.where(activity > 0, activity, 1.0)), 10)
    points = [dict(phi=float(phi[k]), gamma=float(gamma[k]), pressure=float(ratio[k]),
                   activity=float(activity[k] / ratio[k]),
                   inertial_number=float(inertial[k] / np.sqrt(ratio[k])),
                   mu=float(mu[k] / ratio[k])) for k in np.flatnonzero(ok)]
    if reference is not None:
        from scipy.interpolate import LinearNDInterpolator
        from scipy.spatial import QhullError

        ri, ra, rp = (column(reference, c) for c in ("inertial_number", "activity", "phi"))
        good = (ri > 0) & np.isfinite(ra) & np.isfinite(rp)
        try:
            at = LinearNDInterpolator(np.column_stack([np.log10(ri[good]), ra[good]]), rp[good])
        except (QhullError, ValueError):   # fewer than three points, or all on one line
            at = None
        for p in points:
            p["phi_p"] = (float(at(np.log10(p["inertial_number"]), p["activity"]))
                          if at is not None else float("nan"))
    crossings = []
    for g in np.unique(gamma[ok]):
        here = sorted((p for p in points if p["gamma"] == g), key=lambda p: p["phi"])
        vol = np.unique([p["phi"] for p in here])
        a = np.array([np.mean([p["activity"] for p in here if p["phi"] == v]) for v in vol])
        cross = float("nan")
        for k in range(len(vol) - 1):
            if (a[k] - a_t) * (a[k + 1] - a_t) <= 0 and a[k] != a[k + 1]:
                cross = float(vol[k] + (a_t - a[k]) * (vol[k + 1] - vol[k]) / (a[k + 1] - a[k]))
                break
        crossings.append(dict(gamma=float(g), phi_t_p=cross, volumes=int(vol.size)))
    return dict(a_t=float(a_t), points=points, crossings=crossings)


def pressure_markdown(view: dict, result: dict | None = None) -> str:
    """The table of :func:`pressure_view` at each volume's smallest ``Gamma`` (with its
    ``G_c`` from ``result``) and the crossing ``phi_t_p`` per ``Gamma``."""
    a_t = view["a_t"]
    g_c = {r["phi"]: r for r in (result or {}).get("volumes", [])}
    with_p = any("phi_p" in p for p in view["points"])
    lines = [f"Each volume in the variables of the pressure-controlled runs (its own pressure "
             f"P' = sigma_yy; A' = A P/P', I' = I sqrt(P/P'), mu' = mu P/P'), at its smallest "
             f"Gamma, against A_t = {a_t:.4g} of those runs:", "",
             "| phi | Gamma | P'/P | A' | I' | mu' | side of A_t | G_c |"
             + (" phi of the pressure-controlled runs at (I', A') |" if with_p else ""),
             "|---|---|---|---|---|---|---|---|" + ("---|" if with_p else "")]
    for v in sorted({p["phi"] for p in view["points"]}):
        here = [p for p in view["points"] if p["phi"] == v]
        g0 = min(p["gamma"] for p in here)
        rows = [p for p in here if p["gamma"] == g0]
        mean = {k: float(np.mean([p[k] for p in rows]))
                for k in ("pressure", "activity", "inertial_number", "mu")
                + (("phi_p",) if with_p else ())}
        side = "solid (A' < A_t)" if mean["activity"] < a_t else "fluid (A' > A_t)"
        r = g_c.get(v)
        gc = ("-" if r is None or r["reason"] is not None
              else f"{r['g_c']:.4f} ± {r['g_c_err']:.4f}")
        lines.append(f"| {v:.4g} | {g0:.3g} | {mean['pressure']:.3f} | {mean['activity']:.3f} "
                     f"| {mean['inertial_number']:.3g} | {mean['mu']:.4f} | {side} | {gc} |"
                     + (" - |" if with_p and not np.isfinite(mean["phi_p"]) else
                        f" {mean['phi_p']:.4f} |" if with_p else ""))
    lines += ["", "Where A' falls through A_t, per Gamma (phi_t_p; linear between volumes):", ""]
    lines += [f"* Gamma = {c['gamma']:.3g}: " + (f"phi_t_p = {c['phi_t_p']:.4f}"
                                                 if np.isfinite(c["phi_t_p"]) else
                                                 f"A' does not cross A_t over its "
                                                 f"{c['volumes']} volumes")
              for c in view["crossings"]]
    return "\n".join(lines) + "\n"


def markdown(result: dict) -> str:
    """The volumes' table and ``phi_t``."""
    lines = ["| phi | points | G_c | Gamma of the largest G | largest G |", "|---|---|---|---|---|"]
    for r in result["volumes"]:
        g_c = (f"{r['g_c']:.4f} ± {r['g_c_err']:.4f}" if r["reason"] is None
               else f"- ({r['reason']})")
        edge = "" if r["interior"] else " (at the end of the range)"
        lines.append(f"| {r['phi']:.4g} | {r['points']} | {g_c} | {r['gamma_max']:.3g}{edge} "
                     f"| {r['g_max']:.4f} |")
    t = result["phi_t"]
    lines.append("")
    lines.append(f"phi_t = {t.params['root']:.4f} ± {t.errors['root']:.4f} (fitted to "
                 f"{t.n_points} volumes: the hinge s (phi_t - phi) below phi_t, 0 above; "
                 "bootstrap error)" if t.ok else
                 f"phi_t not determined: {t.reason}")
    return "\n".join(lines) + "\n"


def figures(result: dict, folder, left_out: list[dict] | None = None):
    """``g_of_gamma.png`` (G against Gamma, one curve per volume; the points of
    ``left_out`` (:func:`left_out_points`) hollow in their volume's colour) and
    ``g_c_of_phi.png`` (G_c against phi with the line of phi_t) in ``folder``."""
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    f = result["fluidity"]
    fig, ax = plt.subplots(figsize=(5, 3.8))
    colours = plt.cm.viridis(np.linspace(0, 1, max(1, len(f.phi))))
    for k, v in enumerate(f.phi):
        ax.errorbar(f.gamma[k], f.g[k], f.g_err[k], marker="o", ms=3, capsize=2,
                    color=colours[k], label=f"phi = {v:.3g}")
    hollow = [p for p in left_out or () if np.isfinite(p["g"])]
    for p in hollow:
        k = np.flatnonzero(np.isclose(f.phi, p["phi"]))
        colour = colours[k[0]] if k.size else "grey"
        ax.errorbar([p["gamma"]], [p["g"]], [p["g_err"]], marker="o", ms=4, mfc="none",
                    ls="none", capsize=2, color=colour)
    if hollow:
        ax.plot([], [], "o", mfc="none", color="grey", label="not steady or homogeneous")
    ax.set_xscale("log")
    ax.set_xlabel("Gamma = I / sqrt(A)")
    ax.set_ylabel("G = sqrt(A) I / mu")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(folder / "g_of_gamma.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.8))
    rows = [r for r in result["volumes"] if r["reason"] is None]
    ax.errorbar([r["phi"] for r in rows], [r["g_c"] for r in rows],
                [r["g_c_err"] for r in rows], marker="o", ls="none", capsize=2)
    t = result["phi_t"]
    if t.ok:
        x = np.linspace(min(r["phi"] for r in rows), max(r["phi"] for r in rows), 50)
        ax.plot(x, t.params["slope"] * np.maximum(t.params["root"] - x, 0), "k--", lw=1,
                label=f"phi_t = {t.params['root']:.4f} ± {t.errors['root']:.4f}")
        ax.legend(fontsize=8)
    ax.axhline(0, color="grey", lw=0.8)
    ax.set_xlabel("phi")
    ax.set_ylabel("G_c (Gamma -> 0)")
    fig.tight_layout()
    fig.savefig(folder / "g_c_of_phi.png", dpi=110)
    plt.close(fig)
