"""Least-squares fits and their result (docs/model.md section 7): the convention every fit follows.

Fitting convention, used by every fit here: weighted least squares with 1-sigma
errors taken from the covariance (``absolute_sigma=True``) when every point of a
series has a finite, positive error bar, and then a reduced chi^2 is reported.
When any error bar of a series is missing (NaN or <= 0) the fit is unweighted, its
covariance is scaled by the residual variance and ``chi2_red`` is NaN. Rows with a
non-finite value are dropped. A fit that cannot be made returns a
:class:`FitResult` whose values are NaN and whose ``reason`` says why.

Pure numpy: no Taichi here (analysis works on plain numpy tables).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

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

    The root's error propagates the intercept/slope covariance (docs/model.md 7: ``A_t``, ``phi_t``).
    """
    names = ("intercept", "slope", "root")
    fit = fit_line(x, y, err)
    if not fit.ok:
        return FitResult.failed(names, fit.reason, fit.n_points)
    p0, p1 = fit.params["intercept"], fit.params["slope"]
    if p1 == 0:
        return FitResult.failed(names, "the fitted line is flat: no zero crossing", fit.n_points)
    return fit.derive("root", -p0 / p1, [-1.0 / p1, p0 / p1**2])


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
