"""The Newtonian regime above ``A_t``: ``mu ~ a I`` (docs/model.md section 7).

Pure numpy: no Taichi here.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from activegran.analysis.fitting import FitResult, _clean, _linear_lsq, fit_line
from activegran.analysis.plotting import axes_or_new, colour_scale, error_bars, note_on_axes
from activegran.analysis.tables import Table, by_activity, column


class NewtonianRegime:
    """Above ``A_t`` the flow is Newtonian, ``mu ~ a I``: fit ``a`` in log-log (docs/model.md 7).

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
