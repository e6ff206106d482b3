"""The normal-stress difference ``delta_sigma(A) = c (A - A_t)`` (docs/model.md section 7).

Pure numpy: no Taichi here.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from activegran.analysis.fitting import _NAN, FitResult, _clean, _linear_lsq, line_root
from activegran.analysis.plotting import axes_or_new, error_bars, format_pm, legend, note_on_axes


class NormalStressDifference:
    """``delta_sigma(A) = c (A - A_t)`` above ``A_t``, quasi-static values (docs/model.md 7).

    ``c`` is fitted with ``A_t`` fixed at the rigidity-transition value; its error adds
    in quadrature the fit error and the propagated ``A_t`` error (``dc/dA_t``). As a
    cross-check, a free line through the same points gives its own zero ``A_t'``.
    """

    READINGS = {"contact": ("k", "C3", r"\Delta\sigma"),
                "ck": ("C0", "C0", r"\Delta\sigma_{ck}")}   # marker colour, fit colour, symbol

    def __init__(self, min_points: int = 1, reading: str = "contact"):
        """``reading``: which stress the points are of, for the plot's labels (``contact``:
        ``sigma_xx / P - 1``; ``ck``: contact + kinetic, ``(sigma_xx - sigma_yy) / P``)."""
        self.min_points = min_points
        self.reading = reading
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
        dots, line, name = self.READINGS[self.reading]
        ax.errorbar(a, y, yerr=error_bars(e), fmt="o", color=dots, ms=4, capsize=2,
                    label=rf"quasi-static ${name}$")
        if self._fit.ok:
            x = np.linspace(self._a_t, a.max(), 50)
            ax.plot(x, self.c * (x - self._a_t), "-", color=line,
                    label=rf"$c(A-A_t)$, $c = {format_pm(self.c, self.c_err)}$")
            if self.reading == "contact":
                ax.axvline(self._a_t, color=line, ls="--", lw=0.8, label=r"$A_t$")
        elif self.reading == "contact":
            note_on_axes(ax, f"c not fitted: {self._fit.reason}")
        ax.axhline(0, color="0.8", lw=0.8)
        ax.set_xlabel(r"activity $A$")
        ax.set_ylabel(r"$\Delta\sigma = \sigma_{xx}/P - 1$")
        legend(ax, 8)
        return ax
