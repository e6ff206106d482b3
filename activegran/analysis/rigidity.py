"""The rigidity transition ``A_t``, where ``mu_c(A)`` falls to zero (docs/model.md section 7).

Pure numpy: no Taichi here.
"""

from __future__ import annotations

import numpy as np

from activegran.analysis.fitting import _NAN, FitResult, line_root
from activegran.analysis.plotting import axes_or_new, error_bars, format_pm, legend, note_on_axes

HINGE_NAMES = ("plateau", "fall_start", "root")


def _hinge_grid(a, m, w, a1s, ats):
    """The least-squares hinge over a grid of (fall start, root) pairs: for each pair the
    best plateau level is linear least squares; returns (chi2, level, fall start, root) of
    the best pair."""
    a1, at = np.meshgrid(a1s, ats, indexing="ij")
    ok = at > a1 + 1e-12
    g = np.clip((at[..., None] - a) / np.where(ok, at - a1, 1.0)[..., None], 0.0, 1.0)
    sgg = (w * g * g).sum(-1)
    level = (w * m * g).sum(-1) / np.where(sgg > 0, sgg, 1.0)
    chi2 = np.where(ok, (w * (m - level[..., None] * g) ** 2).sum(-1), np.inf)
    k = np.unravel_index(int(np.argmin(chi2)), chi2.shape)
    return float(chi2[k]), float(level[k]), float(a1[k]), float(at[k])


def hinge(a, m, w) -> tuple[float, float, float, float]:
    """(chi2, plateau level, fall start, root) of the weighted least-squares hinge
    ``mu_c(A) = level`` up to the fall start, a straight fall to zero at the root, zero above
    (docs/model.md 7): a grid of fall starts over the activities and roots up to half their
    range beyond the largest, then two grids, each 10x finer, around the best pair."""
    lo, hi = float(a.min()), float(a.max())
    span = hi - lo
    a1s, ats = np.linspace(lo, hi, 41), np.linspace(lo, hi + 0.5 * span, 61)
    d1, dt = a1s[1] - a1s[0], ats[1] - ats[0]
    best = _hinge_grid(a, m, w, a1s, ats)
    for points in (21, 21):
        best = _hinge_grid(a, m, w, np.linspace(best[2] - d1, best[2] + d1, points),
                           np.linspace(best[3] - dt, best[3] + dt, points))
        d1, dt = d1 / 10, dt / 10
    return best


def hinge_polished(a, m, w) -> tuple[float, float, float, float]:
    """:func:`hinge`, then its (fall start, root) polished by Nelder-Mead (the grid's last
    spacing is 1e-4 of the range: the bootstrap needs no more, the estimate itself does)."""
    from scipy.optimize import minimize

    best = hinge(a, m, w)

    def chi2(x):
        return _hinge_grid(a, m, w, x[:1], x[1:])[0]

    res = minimize(chi2, [best[2], best[3]], method="Nelder-Mead",
                   options=dict(xatol=1e-12, fatol=1e-15, maxiter=2000))
    polished = _hinge_grid(a, m, w, res.x[:1], res.x[1:])
    return polished if polished[0] <= best[0] else best


class RigidityTransition:
    """``A_t``, where ``mu_c(A)`` reaches zero (docs/model.md 7): the root of a hinge fitted
    to every ``mu_c(A)`` (a plateau, a straight fall, zero above), its error from a bootstrap
    over the activities (``bootstrap`` resamples, fixed seed; the error is half the width of
    the central 68 % of their roots).  It needs ``min_points`` activities and one at least
    where ``mu_c`` has reached zero (``mu_c <= max(zero_tolerance, 2 mu_c_err)``) at or above
    the root: otherwise the fall's end is an extrapolation and ``A_t`` is not determined (the
    reason says so).

    Also, as a cross-check (:attr:`line`): the straight line through the falling part,
    extrapolated to zero, as before the hinge.  The plateau level is the mean ``mu_c`` of the
    ``plateau_points`` smallest activities; a point belongs to the falling part when its
    activity is above those, ``mu_c < plateau - plateau_drop``, and it comes before the first
    point that has reached zero.  At least 2 points; ``-p_0 / p_1`` of the weighted line
    ``mu_c = p_0 + p_1 A``, error from its covariance.
    """

    def __init__(self, plateau_points: int = 2, plateau_drop: float = 0.02,
                 zero_tolerance: float = 0.01, min_points: int = 4, bootstrap: int = 400,
                 seed: int = 0):
        self.plateau_points = plateau_points
        self.plateau_drop = plateau_drop
        self.zero_tolerance = zero_tolerance
        self.min_points = min_points
        self.bootstrap = bootstrap
        self.seed = seed
        self._line = FitResult.failed(("intercept", "slope", "root"), "not computed")
        self._boot = np.zeros(0)
        self._activity = np.zeros(0)
        self._mu_c = np.zeros(0)
        self._mu_c_err = np.zeros(0)
        self._used = np.zeros(0, bool)
        self._plateau = _NAN
        self._fit = FitResult.failed(HINGE_NAMES, "not computed")

    def like(self) -> RigidityTransition:
        """A new, unfitted transition with this one's settings (for a cross-check on other
        ``mu_c`` estimates)."""
        return RigidityTransition(self.plateau_points, self.plateau_drop, self.zero_tolerance,
                                  self.min_points, self.bootstrap, self.seed)

    def compute(self, activity, mu_c, mu_c_err=None) -> RigidityTransition:
        a = np.asarray(activity, float)
        m = np.asarray(mu_c, float)
        e = np.full_like(m, np.nan) if mu_c_err is None else np.asarray(mu_c_err, float)
        good = np.isfinite(a) & np.isfinite(m)
        order = np.argsort(a[good], kind="stable")
        self._activity, self._mu_c, self._mu_c_err = a[good][order], m[good][order], e[good][order]
        self._used = np.zeros(self._activity.size, bool)
        self._line = self._line_fit()
        self._fit = self._hinge_fit()
        return self

    def _zero_floor(self) -> np.ndarray:
        return np.maximum(self.zero_tolerance, 2 * np.nan_to_num(self._mu_c_err, nan=0.0))

    def _weights(self, e) -> tuple[np.ndarray, bool]:
        weighted = bool(np.all(np.isfinite(e) & (e > 0)))
        return (1.0 / e**2 if weighted else np.ones_like(e)), weighted

    def _hinge_fit(self) -> FitResult:
        a, m, e = self._activity, self._mu_c, self._mu_c_err
        n = a.size
        if np.unique(a).size < self.min_points:
            return FitResult.failed(HINGE_NAMES, f"needs {self.min_points} activities with a "
                                    f"fitted mu_c, got {np.unique(a).size}", n)
        w, weighted = self._weights(e)
        chi2, level, start, root = hinge_polished(a, m, w)
        if not np.any((a >= root - 1e-9) & (m <= self._zero_floor())):
            return FitResult.failed(
                HINGE_NAMES, f"mu_c(A) has not reached zero at the largest activity "
                f"({a.max():.3g}): the hinge's root {root:.3g} would be an extrapolation", n)
        top = float(np.mean(m[a == a[0]]))      # mu_c at the smallest activity
        on_fall = (a > a[0]) & (m > self._zero_floor()) & (m < top - self.plateau_drop)
        if not on_fall.any():
            return FitResult.failed(
                HINGE_NAMES, f"mu_c(A) has no point on its fall (below its value {top:.3g} "
                f"at A = {a[0]:.3g} by more than {self.plateau_drop:g} and above zero): the "
                "root could be anywhere between the plateau and the first zero", n)
        self._used = (a > start) & (a < root)
        rng = np.random.default_rng(self.seed)
        boot = []
        for _ in range(self.bootstrap):
            k = rng.integers(0, n, n)
            if np.unique(a[k]).size >= self.min_points:
                boot.append(hinge(a[k], m[k], w[k])[1:])
        self._boot = np.array(boot).reshape(-1, 3)
        # half the central 68 % of the resamples: a resample that lost the plateau or the
        # zeros gives a wild hinge, which a standard deviation would let dominate
        err = (np.diff(np.percentile(self._boot, [15.87, 84.13], axis=0), axis=0)[0] / 2
               if len(boot) >= 20 else np.full(3, np.nan))
        return FitResult(params=dict(zip(HINGE_NAMES, (level, start, root))),
                         errors=dict(zip(HINGE_NAMES, map(float, err))), n_points=n,
                         chi2_red=chi2 / (n - 3) if weighted and n > 3 else _NAN)

    def _line_fit(self) -> FitResult:
        names = ("intercept", "slope", "root")
        n = self._activity.size
        if n <= self.plateau_points:
            self._plateau = _NAN
            return FitResult.failed(
                names, f"needs > {self.plateau_points} fitted mu_c(A) values, got {n}", n)
        self._plateau = float(np.mean(self._mu_c[: self.plateau_points]))
        below = (np.arange(n) >= self.plateau_points) & (
            self._mu_c < self._plateau - self.plateau_drop)
        at_zero = below & (self._mu_c <= self._zero_floor())
        # the falling part ends at the first point that has reached zero
        end = int(np.argmax(at_zero)) if at_zero.any() else n
        used = below & ~at_zero & (np.arange(n) < end)
        if used.sum() < 2:
            return FitResult.failed(
                names, f"mu_c(A) has {int(used.sum())} point(s) on its falling part "
                f"(plateau {self._plateau:.3g} - {self.plateau_drop}, above zero); needs 2", n)
        return line_root(self._activity[used], self._mu_c[used], self._mu_c_err[used])

    @property
    def a_t(self) -> float:
        return self._fit.params["root"]

    @property
    def a_t_err(self) -> float:
        return self._fit.errors["root"]

    @property
    def bracket(self) -> tuple[float, float]:
        """``(lo, hi)``: the first activity above the smallest where ``mu_c`` has reached zero
        and the one before it (``A_t`` lies in ``(lo, hi]``); NaN where ``mu_c`` never reaches
        zero above the smallest activity."""
        a, m = self._activity, self._mu_c
        k = np.flatnonzero((m <= self._zero_floor()) & (np.arange(a.size) >= 1))
        if k.size == 0:
            return _NAN, _NAN
        return float(a[k[0] - 1]), float(a[k[0]])

    def threshold(self) -> tuple[float, float, str | None]:
        """``(A, error, note)``: the activity the fits above the transition start from (the
        Newtonian ``mu ~ a I`` and ``delta_sigma = c (A - A)`` take the activities above it):
        ``A_t`` where it is determined; else the first zero of ``mu_c`` (the upper end of
        :attr:`bracket`, no error), with a note that says so; else NaN."""
        if np.isfinite(self.a_t):
            return self.a_t, self.a_t_err, None
        lo, hi = self.bracket
        if not np.isfinite(hi):
            return _NAN, _NAN, None
        return hi, _NAN, (f"A_t only bracketed, in ({lo:.3g}, {hi:.3g}] ({self.reason}): the "
                          f"fits above the transition take the activities above the first "
                          f"zero of mu_c, A > {hi:.3g}")

    @property
    def plateau(self) -> float:
        """The mean mu_c of the ``plateau_points`` smallest activities (the line's)."""
        return self._plateau

    @property
    def line(self) -> FitResult:
        """The cross-check: the line through the falling part, extrapolated to zero."""
        return self._line

    @property
    def bootstrap_roots(self) -> np.ndarray:
        """The hinge roots of the bootstrap resamples."""
        return self._boot[:, 2].copy() if self._boot.size else np.zeros(0)

    @property
    def used(self) -> np.ndarray:
        """Mask over ``activity`` of the points on the hinge's fall (start < A < root)."""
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

    def _hinge_line(self) -> tuple[np.ndarray, list]:
        """The fitted hinge as a polyline over the activities' range."""
        p = self._fit.params
        x = np.array([self._activity.min(), p["fall_start"], p["root"], self._activity.max()])
        return x, [p["plateau"], p["plateau"], 0.0, 0.0]

    def plot(self, ax=None, cross_check: RigidityTransition | None = None,
             cross_label: str = "cross-check"):
        """``mu_c(A)``, the points on the fall and the hinge with ``A_t``; ``cross_check``: a
        second transition fitted to other estimates of ``mu_c`` (hollow squares, its hinge
        dotted)."""
        ax = axes_or_new(ax)
        if cross_check is not None and cross_check.activity.size:
            c = cross_check
            ax.errorbar(c._activity, c._mu_c, yerr=error_bars(c._mu_c_err), fmt="s", mfc="none",
                        color="C0", ms=5, capsize=2, label=cross_label)
            if c.fit.ok:
                ax.plot(*c._hinge_line(), ":", color="C0",
                        label=rf"its hinge: $A_t = {format_pm(c.a_t, c.a_t_err)}$")
        if self._activity.size == 0:
            note_on_axes(ax, "mu_c(A) not available: no mu(I) fit succeeded")
        else:
            e = error_bars(self._mu_c_err)
            ax.errorbar(self._activity, self._mu_c, yerr=e, fmt="o", color="k", ms=4, capsize=2,
                        label=r"$\mu_c(A)$ from $\mu(I)$ fits")
            if self._used.any():
                ax.plot(self._activity[self._used], self._mu_c[self._used], "o", mfc="none",
                        mec="C3", ms=9, label="on the fall")
        if self._fit.ok:
            ax.plot(*self._hinge_line(), "-", color="C3", label="hinge fit")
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
