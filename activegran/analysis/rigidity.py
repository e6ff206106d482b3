"""The rigidity transition ``A_t``, where ``mu_c(A)`` falls to zero (docs/model.md section 7).

Pure numpy: no Taichi here.
"""

from __future__ import annotations

import numpy as np

from activegran.analysis.fitting import _NAN, FitResult, line_root
from activegran.analysis.plotting import axes_or_new, error_bars, format_pm, legend, note_on_axes


class RigidityTransition:
    """``A_t``: linear extrapolation of ``mu_c(A)`` to zero over its falling part (docs/model.md 7).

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
