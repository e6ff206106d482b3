"""The isostaticity crossing: where the quasi-static ``delta_Z(A)`` changes sign (docs/model.md 6, 7).

Pure numpy: no Taichi here.
"""

from __future__ import annotations

import numpy as np

from activegran.analysis.fitting import _NAN, fit_line, sign_changes
from activegran.analysis.plotting import axes_or_new, error_bars, format_pm, legend, note_on_axes
from activegran.analysis.tables import Table, by_activity, column, quasi_static


def extrapolate_delta_z(index: Table, points: int = 3) -> dict[str, np.ndarray]:
    """Quasi-static ``delta_Z(A)``: per activity, ``delta_Z`` extrapolated to ``I -> 0``.

    Documented choice (docs/model.md 7 asks for the quasi-static limit; sweeps reach a smallest I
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
    """Where the quasi-static ``delta_Z(A)`` changes sign (docs/model.md 6 and 7).

    The quasi-static values are those of :func:`extrapolate_delta_z` (``I -> 0``) when
    :meth:`compute_from_index` is used; the values at the smallest I are drawn beside them.
    Linear interpolation between the bracketing activities (see :func:`sign_changes`);
    all crossings are in ``crossings``; ``a_iso`` is the one where ``delta_Z`` turns from
    negative (hyperstatic) to positive with growing A -- the loss of rigidity that docs/model.md 7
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
