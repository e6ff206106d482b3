"""Rheology fits of the steady-state summaries (SPEC section 7).

The input is the sweep index: a mapping of column name to a 1-D numpy array, one
row per simulated ``(I, A)`` point (see :func:`activegran.analysis.report.load_index`).

Fitting convention, used by every fit here: weighted least squares with 1-sigma
errors taken from the covariance (``absolute_sigma=True``) when every point of a
series has a finite, positive error bar, and then a reduced chi^2 is reported.
When any error bar of a series is missing (NaN or <= 0) the fit is unweighted, its
covariance is scaled by the residual variance and ``chi2_red`` is NaN. Rows with a
non-finite value are dropped. A fit that cannot be made returns a
:class:`FitResult` whose values are NaN and whose ``reason`` says why.

Pure numpy/scipy: no Taichi here (STYLE: analysis works on plain numpy tables).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import OptimizeWarning, curve_fit, nnls
from scipy.special import expit

Table = Mapping[str, np.ndarray]

_NAN = float("nan")


# --------------------------------------------------------------------------- results


@dataclass(frozen=True, eq=False)
class FitResult:
    """One least-squares fit: parameter values, 1-sigma errors and fit quality.

    ``params``/``errors`` hold the fitted parameters followed by derived ones (for
    example ``a = Delta_mu / I_0``), whose errors are propagated with the full
    covariance. ``cov`` is the covariance of the fitted parametrisation, in the order
    of ``fit_names``. ``reason`` is None for a fit that was made, else why not.
    """

    params: dict[str, float]
    errors: dict[str, float]
    n_points: int
    chi2_red: float = _NAN
    weighted: bool = False
    reason: str | None = None
    note: str | None = None
    fit_names: tuple[str, ...] = ()
    cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @classmethod
    def failed(cls, names: Sequence[str], reason: str, n_points: int = 0) -> FitResult:
        nan = {name: _NAN for name in names}
        return cls(params=dict(nan), errors=dict(nan), n_points=n_points, reason=reason)

    @property
    def ok(self) -> bool:
        return self.reason is None

    def value(self, name: str) -> float:
        return self.params[name]

    def error(self, name: str) -> float:
        return self.errors[name]

    def derive(self, name: str, value: float, gradient: Sequence[float]) -> FitResult:
        """A copy with one more parameter, its error from ``gradient^T cov gradient``."""
        g = np.asarray(gradient, float)
        var = float(g @ self.cov @ g) if self.cov.size else _NAN
        err = np.sqrt(var) if np.isfinite(var) and var >= 0 else _NAN
        return replace(
            self,
            params={**self.params, name: float(value)},
            errors={**self.errors, name: float(err)},
        )

    def as_dict(self) -> dict:
        """JSON-ready: every number finite or None, plus the reason when not fitted."""
        return {
            **{
                name: {"value": json_number(self.params[name]),
                       "error": json_number(self.errors[name])}
                for name in self.params
            },
            "chi2_red": json_number(self.chi2_red),
            "n_points": int(self.n_points),
            "weighted": bool(self.weighted),
            "reason": self.reason,
            "note": self.note,
        }


def json_number(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


# --------------------------------------------------------------------------- table helpers


def _keys(values: np.ndarray, decimals: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Group float values that differ only by round-off (CSV round trips)."""
    return np.unique(np.round(np.asarray(values, float), decimals), return_inverse=True)


def by_activity(index: Table) -> list[tuple[float, dict[str, np.ndarray]]]:
    """One series per activity ``A`` (ascending), each sorted by inertial number.

    Rows with a non-finite ``A`` or a non-positive / non-finite ``I`` are left out.
    """
    activity = np.asarray(index["activity"], float)
    inertial = np.asarray(index["inertial_number"], float)
    good = np.isfinite(activity) & np.isfinite(inertial) & (inertial > 0)
    rows_all = np.flatnonzero(good)
    if rows_all.size == 0:
        return []
    uniq, inverse = _keys(activity[rows_all])
    out = []
    for k, value in enumerate(uniq):
        rows = rows_all[inverse == k]
        rows = rows[np.argsort(inertial[rows], kind="stable")]
        out.append((float(value), {name: np.asarray(col)[rows] for name, col in index.items()}))
    return out


def by_inertial_number(index: Table) -> list[tuple[float, dict[str, np.ndarray]]]:
    """One series per inertial number ``I`` (ascending), each sorted by activity."""
    activity = np.asarray(index["activity"], float)
    inertial = np.asarray(index["inertial_number"], float)
    rows_all = np.flatnonzero(np.isfinite(activity) & np.isfinite(inertial) & (inertial > 0))
    if rows_all.size == 0:
        return []
    uniq, inverse = _keys(np.log(inertial[rows_all]), decimals=8)
    out = []
    for k in range(uniq.size):
        rows = rows_all[inverse == k]
        rows = rows[np.argsort(activity[rows], kind="stable")]
        out.append((float(np.exp(uniq[k])),
                    {name: np.asarray(col)[rows] for name, col in index.items()}))
    return out


def quasi_static(index: Table) -> dict[str, np.ndarray]:
    """The quasi-static limit: for each activity the row with the smallest ``I`` (SPEC 7)."""
    series = by_activity(index)
    if not series:
        return {name: np.asarray(col)[:0] for name, col in index.items()}
    return {name: np.stack([s[name][0] for _, s in series]) for name in index}


def column(table: Table, name: str) -> np.ndarray:
    """A float column, or NaNs of the right length when the table lacks it."""
    n = len(next(iter(table.values()))) if table else 0
    return np.asarray(table[name], float) if name in table else np.full(n, np.nan)


def _clean(x, y, err):
    """Drop non-finite points; return ``err=None`` unless every error is finite and > 0."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    keep = np.isfinite(x) & np.isfinite(y)
    if err is not None:
        err = np.asarray(err, float)[keep]
    x, y = x[keep], y[keep]
    if err is not None and not (err.size and np.all(np.isfinite(err) & (err > 0))):
        err = None
    return x, y, err


# --------------------------------------------------------------------------- linear fits


def _linear_lsq(design: np.ndarray, y: np.ndarray, err: np.ndarray | None, names, n_min):
    """Weighted linear least squares ``y = design @ p`` under the module's convention."""
    n, p = design.shape
    if n < n_min:
        return FitResult.failed(names, f"needs >= {n_min} points, got {n}", n)
    w = 1.0 / err if err is not None else np.ones(n)
    a = design * w[:, None]
    b = y * w
    coef, _, rank, _ = np.linalg.lstsq(a, b, rcond=None)
    if rank < p:
        return FitResult.failed(names, "degenerate data (all abscissae equal)", n)
    chi2 = float(np.sum((b - a @ coef) ** 2))
    dof = n - p
    cov = np.linalg.inv(a.T @ a)
    if err is None:
        cov = cov * (chi2 / dof) if dof > 0 else np.full((p, p), np.nan)
    chi2_red = chi2 / dof if (err is not None and dof > 0) else _NAN
    errors = np.sqrt(np.where(np.diag(cov) >= 0, np.diag(cov), np.nan))
    return FitResult(
        params=dict(zip(names, map(float, coef), strict=True)),
        errors=dict(zip(names, map(float, errors), strict=True)),
        n_points=n, chi2_red=float(chi2_red), weighted=err is not None,
        fit_names=tuple(names), cov=cov,
    )


def fit_line(x, y, err=None, names=("intercept", "slope")) -> FitResult:
    """Weighted straight line ``y = intercept + slope x`` (at least 2 points)."""
    x, y, err = _clean(x, y, err)
    return _linear_lsq(np.column_stack([np.ones_like(x), x]), y, err, names, 2)


def line_root(x, y, err=None) -> FitResult:
    """Straight-line fit and where it crosses zero: ``root = -intercept / slope``.

    The root's error propagates the intercept/slope covariance (SPEC 7: ``A_t``, ``phi_t``).
    """
    names = ("intercept", "slope", "root")
    fit = fit_line(x, y, err)
    if not fit.ok:
        return FitResult.failed(names, fit.reason, fit.n_points)
    p0, p1 = fit.params["intercept"], fit.params["slope"]
    if p1 == 0:
        return FitResult.failed(names, "the fitted line is flat: no zero crossing", fit.n_points)
    return fit.derive("root", -p0 / p1, [-1.0 / p1, p0 / p1**2])


def phi_of_i(inertial_number, phi_c, b):
    """SPEC 7: ``phi(I) = phi_c - b I``."""
    return phi_c - b * np.asarray(inertial_number, float)


def fit_phi_of_i(inertial_number, phi, phi_err=None, min_points: int = 2) -> FitResult:
    """Fit ``phi(I) = phi_c - b I`` at fixed activity (SPEC 7)."""
    i, y, err = _clean(inertial_number, phi, phi_err)
    names = ("phi_c", "b")
    if np.unique(i).size < max(min_points, 2):
        return FitResult.failed(
            names, f"needs >= {max(min_points, 2)} distinct I, got {np.unique(i).size}", i.size)
    return _linear_lsq(np.column_stack([np.ones_like(i), -i]), y, err, names, 2)


def sign_changes(x, y, err=None) -> list[tuple[float, float]]:
    """Where ``y(x)`` changes sign, by linear interpolation between bracketing points.

    Points are sorted by ``x`` (taken exact); a zero ``y`` counts as positive. For a
    bracket ``(x1, y1), (x2, y2)`` the crossing is ``x1 - y1 h / D`` with ``h = x2 - x1``,
    ``D = y2 - y1``, and its error ``h sqrt(y2^2 s1^2 + y1^2 s2^2) / D^2``.
    Returns ``[(x_0, error), ...]`` in ascending ``x``; errors are NaN without ``err``.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    s = np.full_like(y, np.nan) if err is None else np.asarray(err, float)
    keep = np.isfinite(x) & np.isfinite(y)
    order = np.argsort(x[keep], kind="stable")
    x, y, s = x[keep][order], y[keep][order], s[keep][order]
    out = []
    for k in range(x.size - 1):
        y1, y2 = y[k], y[k + 1]
        if (y1 >= 0) == (y2 >= 0):
            continue
        h, d = x[k + 1] - x[k], y2 - y1
        x0 = x[k] - y1 * h / d
        e = abs(h) * np.sqrt(y2**2 * s[k] ** 2 + y1**2 * s[k + 1] ** 2) / d**2
        out.append((float(x0), float(e)))
    return out


# --------------------------------------------------------------------------- mu(I)


MU_NAMES = ("mu_c", "delta_mu", "i_0", "a")


def mu_of_i(inertial_number, mu_c, delta_mu, i_0):
    """SPEC 7: ``mu(I) = mu_c + Delta_mu / (1 + I_0 / I)``."""
    return mu_c + delta_mu / (1.0 + i_0 / np.asarray(inertial_number, float))


def _mu_model(ln_i, mu_c, delta_mu, ln_i0):
    # 1 / (1 + I_0 / I) = expit(ln I - ln I_0): the fit works in ln I_0.
    return mu_c + delta_mu * expit(ln_i - ln_i0)


def fit_mu_of_i(inertial_number, mu, mu_err=None, min_points: int = 3,
                log_i0_margin: float = 7.0) -> FitResult:
    """Fit ``mu(I) = mu_c + Delta_mu / (1 + I_0 / I)`` at fixed activity (SPEC 7).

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


# --------------------------------------------------------------------------- analysis objects


def axes_or_new(ax):
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots()
    return ax


def colour_scale(ax, values, label: str, log: bool = False, colorbar: bool = True):
    """Map values to viridis colours and (optionally) add a colour bar to ``ax``."""
    import matplotlib as mpl

    v = np.asarray(values, float)
    v = v[np.isfinite(v) & ((v > 0) if log else True)]
    lo, hi = (float(v.min()), float(v.max())) if v.size else (0.0, 1.0)
    if hi <= lo:
        lo, hi = (lo / 2, lo * 2) if log else (lo - 0.5, hi + 0.5)
    norm = mpl.colors.LogNorm(lo, hi) if log else mpl.colors.Normalize(lo, hi)
    cmap = mpl.colormaps["viridis"]
    if colorbar:
        ax.figure.colorbar(mpl.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label=label)
    return lambda x: cmap(norm(x))


def note_on_axes(ax, text: str) -> None:
    """Write why a panel has nothing to show (graceful degradation, SPEC 7)."""
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", wrap=True,
            fontsize=9, color="0.3")


def legend(ax, fontsize: int = 8) -> None:
    """A legend when something on ``ax`` has a label."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=fontsize)


def error_bars(err):
    e = np.asarray(err, float)
    return e if np.any(np.isfinite(e)) else None


class RheologyFits:
    """Per-activity fits of ``mu(I)`` and ``phi(I)`` (SPEC 7, first item).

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


class RigidityTransition:
    """``A_t``: linear extrapolation of ``mu_c(A)`` to zero over its falling part (SPEC 7).

    Point selection (documented choice): the plateau level is the mean ``mu_c`` of the
    ``plateau_points`` smallest activities; a point belongs to the falling part when its
    activity is above those, ``mu_c < plateau - plateau_drop``, and it comes before the
    first point that has reached zero, ``mu_c <= max(zero_tolerance, 2 mu_c_err)`` (so a
    noisy non-zero value deep in the Newtonian branch is not used). At least 2 points;
    ``A_t = -p_0 / p_1`` of the weighted line ``mu_c = p_0 + p_1 A``, error from its
    covariance.
    """

    def __init__(self, plateau_points: int = 2, plateau_drop: float = 0.02,
                 zero_tolerance: float = 0.01):
        self.plateau_points = plateau_points
        self.plateau_drop = plateau_drop
        self.zero_tolerance = zero_tolerance
        self._activity = np.zeros(0)
        self._mu_c = np.zeros(0)
        self._mu_c_err = np.zeros(0)
        self._used = np.zeros(0, bool)
        self._plateau = _NAN
        self._fit = FitResult.failed(("intercept", "slope", "root"), "not computed")

    def compute(self, activity, mu_c, mu_c_err=None) -> RigidityTransition:
        a = np.asarray(activity, float)
        m = np.asarray(mu_c, float)
        e = np.full_like(m, np.nan) if mu_c_err is None else np.asarray(mu_c_err, float)
        good = np.isfinite(a) & np.isfinite(m)
        order = np.argsort(a[good], kind="stable")
        self._activity, self._mu_c, self._mu_c_err = a[good][order], m[good][order], e[good][order]
        self._used = np.zeros(self._activity.size, bool)
        names = ("intercept", "slope", "root")
        n = self._activity.size
        if n <= self.plateau_points:
            self._plateau = _NAN
            self._fit = FitResult.failed(
                names, f"needs > {self.plateau_points} fitted mu_c(A) values, got {n}", n)
            return self
        self._plateau = float(np.mean(self._mu_c[: self.plateau_points]))
        floor = np.maximum(self.zero_tolerance, 2 * np.nan_to_num(self._mu_c_err, nan=0.0))
        below = (np.arange(n) >= self.plateau_points) & (
            self._mu_c < self._plateau - self.plateau_drop)
        at_zero = below & (self._mu_c <= floor)
        # the falling part ends at the first point that has reached zero
        end = int(np.argmax(at_zero)) if at_zero.any() else n
        used = below & ~at_zero & (np.arange(n) < end)
        self._used = used
        if used.sum() < 2:
            self._fit = FitResult.failed(
                names, f"mu_c(A) has {int(used.sum())} point(s) on its falling part "
                f"(plateau {self._plateau:.3g} - {self.plateau_drop}, above zero); needs 2", n)
            return self
        self._fit = line_root(self._activity[used], self._mu_c[used], self._mu_c_err[used])
        return self

    @property
    def a_t(self) -> float:
        return self._fit.params["root"]

    @property
    def a_t_err(self) -> float:
        return self._fit.errors["root"]

    @property
    def plateau(self) -> float:
        return self._plateau

    @property
    def used(self) -> np.ndarray:
        """Mask over ``activity`` of the points in the falling-part fit."""
        return self._used.copy()

    @property
    def activity(self) -> np.ndarray:
        return self._activity.copy()

    @property
    def fit(self) -> FitResult:
        return self._fit

    @property
    def reason(self) -> str | None:
        return self._fit.reason

    def plot(self, ax=None):
        ax = axes_or_new(ax)
        if self._activity.size == 0:
            note_on_axes(ax, "mu_c(A) not available: no mu(I) fit succeeded")
        else:
            e = error_bars(self._mu_c_err)
            ax.errorbar(self._activity, self._mu_c, yerr=e, fmt="o", color="k", ms=4, capsize=2,
                        label=r"$\mu_c(A)$ from $\mu(I)$ fits")
            if self._used.any():
                ax.plot(self._activity[self._used], self._mu_c[self._used], "o", mfc="none",
                        mec="C3", ms=9, label="falling part (fitted)")
        if np.isfinite(self._plateau):
            ax.axhline(self._plateau, color="0.6", ls=":", label="plateau")
        if self._fit.ok:
            p = self._fit.params
            x = np.linspace(self._activity[self._used].min(), p["root"], 50)
            ax.plot(x, p["intercept"] + p["slope"] * x, "-", color="C3")
            label = rf"$A_t = {format_pm(self.a_t, self.a_t_err)}$"
            ax.axvline(self.a_t, color="C3", ls="--", label=label)
            if np.isfinite(self.a_t_err):
                ax.axvspan(self.a_t - self.a_t_err, self.a_t + self.a_t_err, color="C3",
                           alpha=0.15)
        elif self._activity.size:
            note_on_axes(ax, f"A_t not determined: {self._fit.reason}")
        ax.axhline(0, color="0.8", lw=0.8)
        ax.set_xlabel(r"activity $A = F/(Pd)$")
        ax.set_ylabel(r"quasi-static friction $\mu_c$")
        legend(ax, 8)
        return ax


class NewtonianRegime:
    """Above ``A_t`` the flow is Newtonian, ``mu ~ a I``: fit ``a`` in log-log (SPEC 7).

    For each activity ``A > A_t``, ``ln mu = ln a + s ln I`` is fitted with the slope
    fixed to ``s = 1`` (the primary ``a``) and, with at least 3 points, also free (``s``
    reported as a check); errors on ``ln mu`` are ``mu_err / mu``. Only the small-``I``
    end is Newtonian (``mu`` saturates for ``I >~ I_0``), so points with ``I > I_cut`` are
    left out: ``I_cut = i_max`` when given, else ``i_max_over_i0 * I_0`` with ``I_0`` from
    that activity's ``mu(I)`` fit (passed to ``compute``), else no cut.
    """

    def __init__(self, i_max: float | None = None, i_max_over_i0: float = 0.2,
                 min_points: int = 2):
        self.i_max = i_max
        self.i_max_over_i0 = i_max_over_i0
        self.min_points = min_points
        self._activity = np.zeros(0)
        self._i_cut = np.zeros(0)
        self._fixed: list[FitResult] = []
        self._free: list[FitResult] = []
        self._series: list = []
        self._reason: str | None = "not computed"

    def compute(self, index: Table, a_t: float,
                i_0: Mapping[float, float] | None = None) -> NewtonianRegime:
        """``i_0``: optional ``{activity: I_0}`` from the ``mu(I)`` fits, for the cut."""
        self._fixed, self._free, self._series, cuts = [], [], [], []
        if not np.isfinite(a_t):
            self._activity = self._i_cut = np.zeros(0)
            self._reason = "A_t not determined, so the Newtonian branch A > A_t is unknown"
            return self
        i_0 = {round(float(k), 10): float(v) for k, v in (i_0 or {}).items()}
        for a, s in by_activity(index):
            if a <= a_t:
                continue
            i = s["inertial_number"].astype(float)
            mu, err = column(s, "mu"), column(s, "mu_err")
            cut = self.i_max
            if cut is None and np.isfinite(i_0.get(round(a, 10), np.nan)):
                cut = self.i_max_over_i0 * i_0[round(a, 10)]
            cut = np.inf if cut is None else cut
            sel = (mu > 0) & (i <= cut)
            x, y, ey = _clean(np.log(i[sel]), np.log(mu[sel]), err[sel] / mu[sel])
            self._series.append((a, s))
            cuts.append(cut)
            if x.size < self.min_points:
                reason = (f"needs >= {self.min_points} points with mu > 0 and I <= {cut:.3g}, "
                          f"got {x.size}")
                self._fixed.append(FitResult.failed(("ln_a", "a"), reason, x.size))
            else:
                f = _linear_lsq(np.ones((x.size, 1)), y - x, ey, ("ln_a",), 1)
                self._fixed.append(f.derive("a", np.exp(f.params["ln_a"]),
                                            [np.exp(f.params["ln_a"])]))
            free = fit_line(x, y, ey, names=("ln_a", "slope")) if x.size >= 3 else \
                FitResult.failed(("ln_a", "slope"), f"needs >= 3 points, got {x.size}", x.size)
            self._free.append(free)
        self._activity = np.array([a for a, _ in self._series])
        self._i_cut = np.array(cuts, float)
        self._reason = None if self._series else f"no activity above A_t = {a_t:.3g}"
        return self

    @property
    def i_cut(self) -> np.ndarray:
        """The largest ``I`` used per activity (inf: no cut)."""
        return self._i_cut.copy()

    @property
    def activity(self) -> np.ndarray:
        return self._activity.copy()

    @property
    def a(self) -> tuple[np.ndarray, np.ndarray]:
        """``a`` (slope fixed to 1) and its error, per activity above ``A_t``."""
        return (np.array([f.params["a"] for f in self._fixed]),
                np.array([f.errors["a"] for f in self._fixed]))

    @property
    def slope(self) -> tuple[np.ndarray, np.ndarray]:
        """Free log-log slope and its error (a check of ``mu ~ I``)."""
        return (np.array([f.params["slope"] for f in self._free]),
                np.array([f.errors["slope"] for f in self._free]))

    @property
    def fixed_slope_fits(self) -> list[FitResult]:
        return list(self._fixed)

    @property
    def free_slope_fits(self) -> list[FitResult]:
        return list(self._free)

    @property
    def reason(self) -> str | None:
        return self._reason

    def plot(self, ax=None, colorbar: bool = True):
        """``mu / I`` against ``I`` above ``A_t``: flat lines at ``a`` where Newtonian."""
        ax = axes_or_new(ax)
        if not self._series:
            note_on_axes(ax, f"Newtonian fit not available: {self._reason}")
            return ax
        colour = colour_scale(ax, self._activity, r"activity $A$", colorbar=colorbar)
        for (a, s), f, cut in zip(self._series, self._fixed, self._i_cut, strict=True):
            i = s["inertial_number"].astype(float)
            ax.errorbar(i, column(s, "mu") / i, yerr=error_bars(column(s, "mu_err") / i),
                        fmt="o", ms=3, color=colour(a), capsize=2)
            if f.ok:
                ax.hlines(f.params["a"], i.min(), min(i.max(), cut), color=colour(a), lw=1.5)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(r"inertial number $I$")
        ax.set_ylabel(r"$\mu / I$  (Newtonian: $= a$)")
        return ax


class NormalStressDifference:
    """``delta_sigma(A) = c (A - A_t)`` above ``A_t``, quasi-static values (SPEC 7).

    ``c`` is fitted with ``A_t`` fixed at the rigidity-transition value; its error adds
    in quadrature the fit error and the propagated ``A_t`` error (``dc/dA_t``). As a
    cross-check, a free line through the same points gives its own zero ``A_t'``.
    """

    def __init__(self, min_points: int = 1):
        self.min_points = min_points
        self._x = self._y = self._e = np.zeros(0)
        self._all = (np.zeros(0), np.zeros(0), np.zeros(0))
        self._a_t = _NAN
        self._fit = FitResult.failed(("c",), "not computed")
        self._free = FitResult.failed(("intercept", "slope", "root"), "not computed")

    def compute(self, activity, delta_sigma, delta_sigma_err, a_t: float,
                a_t_err: float = _NAN) -> NormalStressDifference:
        a = np.asarray(activity, float)
        y = np.asarray(delta_sigma, float)
        e = np.asarray(delta_sigma_err, float) if delta_sigma_err is not None else None
        self._all = (a, y, np.full_like(y, np.nan) if e is None else e)
        self._a_t = float(a_t)
        if not np.isfinite(a_t):
            reason = "A_t not determined"
            self._fit = FitResult.failed(("c",), reason)
            self._free = FitResult.failed(("intercept", "slope", "root"), reason)
            return self
        sel = a > a_t
        x, y, e = _clean(a[sel], y[sel], None if e is None else e[sel])
        self._x, self._y = x, y
        self._e = np.full_like(y, np.nan) if e is None else e
        fit = _linear_lsq((x - a_t)[:, None], y, e, ("c",), self.min_points)
        if fit.ok and np.isfinite(a_t_err):
            w = np.ones_like(x) if e is None else 1.0 / e**2
            u = x - a_t
            num, den = np.sum(w * u * y), np.sum(w * u * u)
            dc = (-np.sum(w * y) * den + 2.0 * num * np.sum(w * u)) / den**2
            total = np.hypot(fit.errors["c"], dc * a_t_err)
            fit = replace(fit, errors={"c": float(total)},
                          note="error includes the propagated A_t error")
        self._fit = fit
        self._free = line_root(x, y, e)
        return self

    @property
    def c(self) -> float:
        return self._fit.params["c"]

    @property
    def c_err(self) -> float:
        return self._fit.errors["c"]

    @property
    def fit(self) -> FitResult:
        return self._fit

    @property
    def free_fit(self) -> FitResult:
        """Free line through the points above ``A_t``; ``root`` is its own ``A_t'``."""
        return self._free

    def plot(self, ax=None):
        ax = axes_or_new(ax)
        a, y, e = self._all
        if a.size == 0:
            note_on_axes(ax, "no data")
            return ax
        ax.errorbar(a, y, yerr=error_bars(e), fmt="o", color="k", ms=4, capsize=2,
                    label=r"quasi-static $\Delta\sigma$")
        if self._fit.ok:
            x = np.linspace(self._a_t, a.max(), 50)
            ax.plot(x, self.c * (x - self._a_t), "-", color="C3",
                    label=rf"$c(A-A_t)$, $c = {format_pm(self.c, self.c_err)}$")
            ax.axvline(self._a_t, color="C3", ls="--", lw=0.8, label=r"$A_t$")
        else:
            note_on_axes(ax, f"c not fitted: {self._fit.reason}")
        ax.axhline(0, color="0.8", lw=0.8)
        ax.set_xlabel(r"activity $A$")
        ax.set_ylabel(r"$\Delta\sigma = \sigma_{xx}/P - 1$")
        legend(ax, 8)
        return ax


def extrapolate_delta_z(index: Table, points: int = 3) -> dict[str, np.ndarray]:
    """Quasi-static ``delta_Z(A)``: per activity, ``delta_Z`` extrapolated to ``I -> 0``.

    Documented choice (SPEC 7 asks for the quasi-static limit; sweeps reach a smallest I
    that is not zero): a weighted straight line ``delta_Z = delta_Z_0 + c sqrt(I)`` through
    the ``points`` smallest inertial numbers of each activity (at least 2), whose intercept
    and its error are returned.  ``delta_Z`` is close to linear in ``sqrt(I)`` in our data
    (distance to jamming ~ sqrt(I)).  An activity with a single I keeps its value there
    (``extrapolated`` False).  Returns ``activity``, ``delta_z``, ``delta_z_err``,
    ``smallest_i`` (the smallest I used) and ``extrapolated``.
    """
    rows = {"activity": [], "delta_z": [], "delta_z_err": [], "smallest_i": [],
            "extrapolated": []}
    for activity, series in by_activity(index):
        i = column(series, "inertial_number")
        dz = column(series, "delta_z")
        err = column(series, "delta_z_err")
        good = np.flatnonzero(np.isfinite(i) & np.isfinite(dz) & (i > 0))
        use = good[np.argsort(i[good], kind="stable")][:points]
        value = error = _NAN
        done = False
        if use.size >= 2 and np.unique(i[use]).size >= 2:
            fit = fit_line(np.sqrt(i[use]), dz[use], err[use])
            if fit.ok:
                value, error, done = fit.params["intercept"], fit.errors["intercept"], True
        elif use.size:
            value, error = dz[use[0]], err[use[0]]
        rows["extrapolated"].append(done)
        rows["activity"].append(activity)
        rows["delta_z"].append(value)
        rows["delta_z_err"].append(error)
        rows["smallest_i"].append(float(i[use].min()) if use.size else _NAN)
    return {k: np.asarray(v, float) for k, v in rows.items()}


class IsostaticityCrossing:
    """Where the quasi-static ``delta_Z(A)`` changes sign (SPEC 6 and 7).

    The quasi-static values are those of :func:`extrapolate_delta_z` (``I -> 0``) when
    :meth:`compute_from_index` is used; the values at the smallest I are drawn beside them.
    Linear interpolation between the bracketing activities (see :func:`sign_changes`);
    all crossings are in ``crossings``; ``a_iso`` is the one where ``delta_Z`` turns from
    negative (hyperstatic) to positive with growing A -- the loss of rigidity that SPEC 7
    places near ``A_t`` -- the largest such if there are several (else the first crossing).
    """

    def __init__(self, points: int = 3):
        self.points = points
        self._a = self._y = self._e = np.zeros(0)
        self._smallest: tuple[np.ndarray, np.ndarray] | None = None
        self._crossings: list[tuple[float, float]] = []
        self._rising: list[tuple[float, float]] = []

    def compute(self, activity, delta_z, delta_z_err=None) -> IsostaticityCrossing:
        self._a = np.asarray(activity, float)
        self._y = np.asarray(delta_z, float)
        self._e = (np.full_like(self._y, np.nan) if delta_z_err is None
                   else np.asarray(delta_z_err, float))
        self._crossings = sign_changes(self._a, self._y, self._e)
        keep = np.isfinite(self._a) & np.isfinite(self._y)
        order = np.argsort(self._a[keep], kind="stable")
        ys = self._y[keep][order]
        xs = self._a[keep][order]
        self._rising = [c for c in self._crossings
                        if np.any((xs < c[0]) & (ys < 0)) and ys[np.searchsorted(xs, c[0])] >= 0]
        return self

    def compute_from_index(self, index: Table) -> IsostaticityCrossing:
        """Extrapolate each activity's ``delta_Z`` to ``I -> 0``, then find the crossings."""
        q = extrapolate_delta_z(index, self.points)
        self.compute(q["activity"], q["delta_z"], q["delta_z_err"])
        low = quasi_static(index)
        self._smallest = (column(low, "activity"), column(low, "delta_z"))
        return self

    @property
    def activity(self) -> np.ndarray:
        return self._a.copy()

    @property
    def delta_z(self) -> np.ndarray:
        return self._y.copy()

    @property
    def delta_z_err(self) -> np.ndarray:
        return self._e.copy()

    @property
    def crossings(self) -> list[tuple[float, float]]:
        return list(self._crossings)

    def _iso(self) -> tuple[float, float]:
        """(A, error) of the crossing reported as a_iso: the last rising one, else the first."""
        if self._rising:
            return self._rising[-1]
        return self._crossings[0] if self._crossings else (_NAN, _NAN)

    @property
    def a_iso(self) -> float:
        return self._iso()[0]

    @property
    def a_iso_err(self) -> float:
        return self._iso()[1]

    @property
    def reason(self) -> str | None:
        if self._crossings:
            return None
        n = int(np.sum(np.isfinite(self._a) & np.isfinite(self._y)))
        if n < 2:
            return f"needs >= 2 activities, got {n}"
        return "delta_Z does not change sign over the sampled activities"

    def plot(self, ax=None):
        ax = axes_or_new(ax)
        if self._a.size == 0:
            note_on_axes(ax, "no data")
            return ax
        label = (r"$\delta Z$ extrapolated to $I \to 0$" if self._smallest is not None
                 else r"$\delta Z$ at the smallest $I$")
        ax.errorbar(self._a, self._y, yerr=error_bars(self._e), fmt="o-", color="k", ms=4,
                    capsize=2, label=label)
        if self._smallest is not None:
            ax.plot(*self._smallest, "s--", color="0.55", ms=4, mfc="none",
                    label=r"$\delta Z$ at the smallest $I$")
        for x0, e0 in self._crossings:
            main = x0 == self.a_iso
            ax.axvline(x0, color="C3" if main else "C0", ls="--",
                       label=(rf"$\delta Z = 0$ at $A = {format_pm(x0, e0)}$"
                              + (" (turns positive)" if main else "")))
        if not self._crossings:
            note_on_axes(ax, self.reason)
        ax.axhline(0, color="0.6", lw=0.8)
        ax.set_xlabel(r"activity $A$")
        ax.set_ylabel(r"$\delta Z = 3 + \zeta - Z$")
        legend(ax, 8)
        return ax


def format_pm(value: float, error: float) -> str:
    """``value \\pm error`` with the error to 2 significant figures (TeX)."""
    if not np.isfinite(value):
        return "n/a"
    if not np.isfinite(error) or error <= 0:
        return f"{value:.4g}"
    digits = max(0, 1 - int(np.floor(np.log10(error))))
    return f"{value:.{digits}f} \\pm {error:.{digits}f}"
