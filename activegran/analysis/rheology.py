"""The rheology of each activity: ``mu(I)`` and ``phi(I)`` fits (docs/model.md section 7, first item).

Pure numpy/scipy: no Taichi here.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.optimize import OptimizeWarning, curve_fit, nnls
from scipy.special import expit

from activegran.analysis.fitting import _NAN, FitResult, _clean, _linear_lsq
from activegran.analysis.plotting import axes_or_new, colour_scale, error_bars, note_on_axes
from activegran.analysis.tables import Table, by_activity, column


def phi_of_i(inertial_number, phi_c, b):
    """docs/model.md 7: ``phi(I) = phi_c - b I``."""
    return phi_c - b * np.asarray(inertial_number, float)


def fit_phi_of_i(inertial_number, phi, phi_err=None, min_points: int = 2) -> FitResult:
    """Fit ``phi(I) = phi_c - b I`` at fixed activity (docs/model.md 7)."""
    i, y, err = _clean(inertial_number, phi, phi_err)
    names = ("phi_c", "b")
    if np.unique(i).size < max(min_points, 2):
        return FitResult.failed(
            names, f"needs >= {max(min_points, 2)} distinct I, got {np.unique(i).size}", i.size)
    return _linear_lsq(np.column_stack([np.ones_like(i), -i]), y, err, names, 2)


# --------------------------------------------------------------------------- mu(I)


MU_NAMES = ("mu_c", "delta_mu", "i_0", "a")


def mu_of_i(inertial_number, mu_c, delta_mu, i_0):
    """docs/model.md 7: ``mu(I) = mu_c + Delta_mu / (1 + I_0 / I)``."""
    return mu_c + delta_mu / (1.0 + i_0 / np.asarray(inertial_number, float))


def _mu_model(ln_i, mu_c, delta_mu, ln_i0):
    # 1 / (1 + I_0 / I) = expit(ln I - ln I_0): the fit works in ln I_0.
    return mu_c + delta_mu * expit(ln_i - ln_i0)


def fit_mu_of_i(inertial_number, mu, mu_err=None, min_points: int = 3,
                log_i0_margin: float = 7.0) -> FitResult:
    """Fit ``mu(I) = mu_c + Delta_mu / (1 + I_0 / I)`` at fixed activity (docs/model.md 7).

    Parametrised by ``(mu_c, Delta_mu, ln I_0)`` with ``mu_c, Delta_mu >= 0`` and
    ``ln I_0`` within ``log_i0_margin`` e-folds of the sampled ``ln I`` range. The
    initial guess is robust: the model is linear in ``(mu_c, Delta_mu)`` at fixed
    ``I_0``, so a grid over ``ln I_0`` is scanned with non-negative least squares and
    the best point seeds ``curve_fit``. Reports ``I_0 = exp(ln I_0)`` and
    ``a = Delta_mu / I_0`` with errors propagated through the covariance.
    """
    i, y, err = _clean(inertial_number, mu, mu_err)
    positive = i > 0
    i, y = i[positive], y[positive]
    err = err[positive] if err is not None else None
    n_distinct = np.unique(i).size
    need = max(min_points, 3)
    if n_distinct < need:
        return FitResult.failed(MU_NAMES, f"needs >= {need} distinct I, got {n_distinct}", i.size)
    ln_i = np.log(i)
    sigma = err if err is not None else np.ones_like(y)
    best = None
    for ln_i0 in np.linspace(ln_i.min() - 2.0, ln_i.max() + 2.0, 41):
        basis = np.column_stack([np.ones_like(y), expit(ln_i - ln_i0)]) / sigma[:, None]
        coef, rnorm = nnls(basis, y / sigma)
        if best is None or rnorm < best[0]:
            best = (rnorm, coef, ln_i0)
    _, coef, ln_i0 = best
    lower = [0.0, 0.0, ln_i.min() - log_i0_margin]
    upper = [np.inf, np.inf, ln_i.max() + log_i0_margin]
    tiny = 1e-9 * max(np.max(np.abs(y)), 1e-12)
    p0 = [max(coef[0], tiny), max(coef[1], tiny), ln_i0]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", OptimizeWarning)
            popt, pcov = curve_fit(_mu_model, ln_i, y, p0=p0, sigma=err,
                                   absolute_sigma=err is not None, bounds=(lower, upper),
                                   max_nfev=20000)
    except (RuntimeError, ValueError) as exc:
        return FitResult.failed(MU_NAMES, f"mu(I) fit did not converge: {exc}", i.size)
    resid = (y - _mu_model(ln_i, *popt)) / sigma
    dof = i.size - 3
    chi2_red = float(resid @ resid / dof) if (err is not None and dof > 0) else _NAN
    pcov = np.where(np.isfinite(pcov), pcov, np.nan)
    errs = np.sqrt(np.where(np.diag(pcov) >= 0, np.diag(pcov), np.nan))
    labels = ("mu_c", "Delta_mu", "ln I_0")
    at_bound = [name for name, v, lo, hi in zip(labels, popt, lower, upper, strict=True)
                if np.isclose(v, lo, atol=1e-9) or np.isclose(v, hi, atol=1e-9)]
    note = (f"{', '.join(at_bound)} at a bound: its error is the local curvature estimate"
            if at_bound else None)
    fit = FitResult(
        params={"mu_c": float(popt[0]), "delta_mu": float(popt[1])},
        errors={"mu_c": float(errs[0]), "delta_mu": float(errs[1])},
        n_points=i.size, chi2_red=chi2_red, weighted=err is not None, note=note,
        fit_names=("mu_c", "delta_mu", "ln_i_0"), cov=pcov,
    )
    i_0 = float(np.exp(popt[2]))
    a = popt[1] / i_0
    return fit.derive("i_0", i_0, [0.0, 0.0, i_0]).derive("a", a, [0.0, 1.0 / i_0, -a])


class RheologyFits:
    """Per-activity fits of ``mu(I)`` and ``phi(I)`` (docs/model.md 7, first item).

    Parameters
    ----------
    min_points_mu : distinct ``I`` needed for the 3-parameter ``mu(I)`` fit (>= 3).
    min_points_phi : distinct ``I`` needed for the ``phi(I)`` line (>= 2).
    phi_i_max : fit ``phi(I)`` only on points with ``I <= phi_i_max`` (None: all);
        the linear law is a small-``I`` expansion.
    """

    def __init__(self, min_points_mu: int = 3, min_points_phi: int = 2,
                 phi_i_max: float | None = None):
        self.min_points_mu = min_points_mu
        self.min_points_phi = min_points_phi
        self.phi_i_max = phi_i_max
        self._series: list = []
        self._mu: list[FitResult] = []
        self._phi: list[FitResult] = []

    def compute(self, index: Table) -> RheologyFits:
        self._series = by_activity(index)
        self._mu, self._phi = [], []
        for _, s in self._series:
            i = s["inertial_number"].astype(float)
            self._mu.append(fit_mu_of_i(i, column(s, "mu"), column(s, "mu_err"),
                                        self.min_points_mu))
            sel = i <= self.phi_i_max if self.phi_i_max is not None else np.ones(i.size, bool)
            self._phi.append(fit_phi_of_i(i[sel], column(s, "phi")[sel],
                                          column(s, "phi_err")[sel], self.min_points_phi))
        return self

    @property
    def activity(self) -> np.ndarray:
        return np.array([a for a, _ in self._series])

    @property
    def mu_fits(self) -> list[FitResult]:
        return list(self._mu)

    @property
    def phi_fits(self) -> list[FitResult]:
        return list(self._phi)

    def values(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Values and errors of one parameter over activity (NaN where not fitted).

        ``name`` is one of ``mu_c, delta_mu, i_0, a`` (mu fits) or ``phi_c, b``.
        """
        fits = self._mu if name in MU_NAMES else self._phi
        return (np.array([f.params[name] for f in fits]),
                np.array([f.errors[name] for f in fits]))

    def plot(self, ax=None, quantity: str = "mu", colorbar: bool = True):
        """``mu(I)`` or ``phi(I)`` per activity, data with error bars and fitted curves."""
        ax = axes_or_new(ax)
        colour = colour_scale(ax, self.activity, r"activity $A$", colorbar=colorbar)
        fits = self._mu if quantity == "mu" else self._phi
        for (a, s), fit in zip(self._series, fits, strict=True):
            i = s["inertial_number"].astype(float)
            ax.errorbar(i, column(s, quantity), yerr=error_bars(column(s, quantity + "_err")),
                        fmt="o", ms=3, color=colour(a), capsize=2)
            if fit.ok:
                grid = np.geomspace(i.min(), i.max(), 200)
                p = fit.params
                curve = (mu_of_i(grid, p["mu_c"], p["delta_mu"], p["i_0"]) if quantity == "mu"
                         else phi_of_i(grid, p["phi_c"], p["b"]))
                ax.plot(grid, curve, "-", color=colour(a), lw=1)
        ax.set_xscale("log")
        ax.set_xlabel(r"inertial number $I$")
        ax.set_ylabel(r"friction $\mu = \tau_{xy}/P$" if quantity == "mu"
                      else r"packing fraction $\phi$")
        if not self._series:
            note_on_axes(ax, "no data")
        return ax
