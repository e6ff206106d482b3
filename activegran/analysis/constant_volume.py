"""Constant-volume view of the pressure-controlled data set (docs/model.md sections 1 and 7).

At fixed packing fraction ``phi`` the relevant numbers are the fluidity
``G = sqrt(A) I / mu`` and ``Gamma = I / sqrt(A)`` (docs/model.md 1). For each activity
``A > 0`` the measured ``phi(I)`` is monotone (dilatancy), so the series can be
parametrised by ``phi``: ``ln I``, ``mu`` and ``delta_Z`` are interpolated linearly in
``phi`` at the requested ``phi`` values (no extrapolation outside a series' range).
Each ``A`` thus gives at most one point ``(Gamma, G)`` per ``phi``.

Pure numpy: no Taichi here.
"""

from __future__ import annotations

import numpy as np

from activegran.analysis.fitting import FitResult, fit_line, line_root
from activegran.analysis.plotting import (
    axes_or_new,
    colour_scale,
    error_bars,
    format_pm,
    legend,
    note_on_axes,
)
from activegran.analysis.tables import Table, by_activity, column

_NAN = float("nan")


def pool_monotone(phi: np.ndarray, columns: dict[str, np.ndarray], decreasing: bool):
    """Make ``phi`` strictly monotone by pooling adjacent violators (isotonic regression).

    Points are taken in the given order (ascending ``I``); a block that breaks the
    monotonicity is merged with its neighbour, every column averaged over the block.
    Returns the pooled ``phi`` and columns. Noise-free monotone data pass unchanged.
    """
    sign = -1.0 if decreasing else 1.0
    blocks: list[list] = []  # [count, sum of phi, {name: sum}]
    for k in range(phi.size):
        blocks.append([1, phi[k], {n: c[k] for n, c in columns.items()}])
        while len(blocks) > 1 and sign * (blocks[-1][1] / blocks[-1][0]
                                          - blocks[-2][1] / blocks[-2][0]) <= 0:
            n2, p2, c2 = blocks.pop()
            blocks[-1][0] += n2
            blocks[-1][1] += p2
            for n in c2:
                blocks[-1][2][n] = blocks[-1][2][n] + c2[n]
    counts = np.array([b[0] for b in blocks], float)
    pooled_phi = np.array([b[1] for b in blocks]) / counts
    pooled = {n: np.array([b[2][n] for b in blocks]) / counts for n in columns}
    return pooled_phi, pooled


def maximal_fluidity(gamma, fluidity) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row (one ``phi``): the ``Gamma`` of the largest ``G`` (docs/model.md 7, maximal fluidity).

    ``gamma``, ``fluidity``: shape ``(n_phi, n)``, NaN where missing. When the maximum is
    interior it is refined by a parabola in ``ln Gamma`` through it and its neighbours.
    Returns ``(Gamma_max, G_max, interior)``; NaN where a row has no point.
    """
    gamma = np.atleast_2d(np.asarray(gamma, float))
    fluidity = np.atleast_2d(np.asarray(fluidity, float))
    n = gamma.shape[0]
    gamma_max, g_max, interior = np.full(n, np.nan), np.full(n, np.nan), np.zeros(n, bool)
    for k in range(n):
        keep = np.isfinite(gamma[k]) & (gamma[k] > 0) & np.isfinite(fluidity[k])
        order = np.argsort(gamma[k][keep])
        gm, g = gamma[k][keep][order], fluidity[k][keep][order]
        if g.size == 0:
            continue
        j = int(np.argmax(g))
        gamma_max[k], g_max[k] = gm[j], g[j]
        if 0 < j < g.size - 1:
            interior[k] = True
            x = np.log(gm[j - 1: j + 2])
            c2, c1, c0 = np.polyfit(x, g[j - 1: j + 2], 2)
            if c2 < 0:
                xv = np.clip(-c1 / (2 * c2), x[0], x[-1])
                gamma_max[k], g_max[k] = np.exp(xv), c0 + c1 * xv + c2 * xv * xv
    return gamma_max, g_max, interior


class ConstantVolume:
    """``G`` and ``Gamma`` at fixed ``phi``, interpolated per activity (docs/model.md 7).

    Parameters
    ----------
    phi_values : the packing fractions to interpolate at. None: ``n_phi`` evenly spaced
        values strictly inside the sampled ``phi`` range, keeping those covered by at
        least ``min_series`` activity series.
    n_phi : number of default ``phi`` values.
    min_series : series (activities) needed to cover a default ``phi`` value.

    Errors (first order, neighbouring-point correlations neglected):
    ``sigma_lnI = sigma_phi / |dphi/dlnI|`` and
    ``sigma_lnG^2 = (1 - dln mu/dln I)^2 sigma_lnI^2 + (sigma_mu / mu)^2``.
    The line of maximal fluidity is, for each ``phi``, the ``Gamma`` of the largest
    ``G``, refined by a parabola in ``ln Gamma`` through the maximum and its neighbours
    when the maximum is interior (``max_fluidity_interior``).
    """

    def __init__(self, phi_values=None, n_phi: int = 8, min_series: int = 2):
        self.phi_values = None if phi_values is None else np.asarray(phi_values, float)
        self.n_phi = n_phi
        self.min_series = min_series
        self._phi = np.zeros(0)
        self._activity = np.zeros(0)
        shape = (0, 0)
        self._gamma = self._g = self._g_err = self._gamma_err = self._dz = np.zeros(shape)
        self._reason: str | None = "not computed"

    def compute(self, index: Table) -> ConstantVolume:
        series = []
        for a, s in by_activity(index):
            if a <= 0:
                continue  # G and Gamma need A > 0 (docs/model.md 1)
            i = s["inertial_number"].astype(float)
            cols = {"ln_i": np.log(i), "mu": column(s, "mu"), "mu_err": column(s, "mu_err"),
                    "phi_err": column(s, "phi_err"), "delta_z": column(s, "delta_z")}
            phi = column(s, "phi")
            good = np.isfinite(phi) & np.isfinite(cols["mu"]) & (cols["mu"] > 0)
            if good.sum() < 2:
                continue
            phi = phi[good]
            cols = {n: c[good] for n, c in cols.items()}
            decreasing = np.polyfit(cols["ln_i"], phi, 1)[0] < 0
            phi, cols = pool_monotone(phi, cols, decreasing)
            if phi.size < 2:
                continue
            order = np.argsort(phi)
            phi = phi[order]
            cols = {n: c[order] for n, c in cols.items()}
            # local slopes for the error propagation
            cols["dphi_dlni"] = np.gradient(phi, cols["ln_i"])
            cols["dlnmu_dlni"] = np.gradient(np.log(cols["mu"]), cols["ln_i"])
            series.append((a, phi, cols))
        self._activity = np.array([a for a, _, _ in series])
        if not series:
            self._phi = np.zeros(0)
            self._set_empty()
            self._reason = "needs A > 0 series with >= 2 distinct phi values; none found"
            return self
        self._phi = self._phi_grid(series)
        n_phi, n_a = self._phi.size, len(series)
        out = {n: np.full((n_phi, n_a), np.nan) for n in
               ("ln_i", "mu", "mu_err", "phi_err", "delta_z", "dphi_dlni", "dlnmu_dlni")}
        for k, (_, phi, cols) in enumerate(series):
            for n, values in out.items():
                values[:, k] = np.interp(self._phi, phi, cols[n], left=np.nan, right=np.nan)
        sqrt_a = np.sqrt(self._activity)[None, :]
        i = np.exp(out["ln_i"])
        self._gamma = i / sqrt_a
        self._g = sqrt_a * i / out["mu"]
        with np.errstate(divide="ignore", invalid="ignore"):
            s_lni = out["phi_err"] / np.abs(out["dphi_dlni"])
            s_lng = np.hypot((1.0 - out["dlnmu_dlni"]) * s_lni, out["mu_err"] / out["mu"])
        self._gamma_err = self._gamma * s_lni
        self._g_err = self._g * s_lng
        self._dz = out["delta_z"]
        self._reason = None if np.isfinite(self._g).any() else "no series covers the phi values"
        return self

    def _set_empty(self):
        z = np.zeros((0, self._activity.size))
        self._gamma = self._g = self._g_err = self._gamma_err = self._dz = z

    def _phi_grid(self, series) -> np.ndarray:
        if self.phi_values is not None:
            return np.sort(self.phi_values)
        lo = min(p[0] for _, p, _ in series)
        hi = max(p[-1] for _, p, _ in series)
        grid = np.linspace(lo, hi, self.n_phi + 2)[1:-1]
        covered = np.array([sum(p[0] <= x <= p[-1] for _, p, _ in series) for x in grid])
        return grid[covered >= self.min_series]

    @property
    def phi(self) -> np.ndarray:
        return self._phi.copy()

    @property
    def activity(self) -> np.ndarray:
        """Activities (``A > 0``) of the columns of the ``(n_phi, n_A)`` arrays."""
        return self._activity.copy()

    @property
    def gamma(self) -> np.ndarray:
        """``Gamma = I / sqrt(A)``, shape ``(n_phi, n_A)``, NaN outside a series' range."""
        return self._gamma.copy()

    @property
    def gamma_err(self) -> np.ndarray:
        return self._gamma_err.copy()

    @property
    def fluidity(self) -> np.ndarray:
        """``G = sqrt(A) I / mu``, shape ``(n_phi, n_A)``."""
        return self._g.copy()

    @property
    def fluidity_err(self) -> np.ndarray:
        return self._g_err.copy()

    @property
    def delta_z(self) -> np.ndarray:
        """``delta_Z`` interpolated at the same points."""
        return self._dz.copy()

    @property
    def reason(self) -> str | None:
        return self._reason

    def curve(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Gamma, G, G_err)`` at ``phi[k]``, finite points sorted by ``Gamma``."""
        g, gm, e = self._g[k], self._gamma[k], self._g_err[k]
        keep = np.isfinite(g) & np.isfinite(gm)
        order = np.argsort(gm[keep])
        return gm[keep][order], g[keep][order], e[keep][order]

    @property
    def max_fluidity(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Line of maximal fluidity: per ``phi``, ``(Gamma_max, G_max, interior)``."""
        return maximal_fluidity(self._gamma, self._g)

    def plot(self, ax=None, colorbar: bool = True):
        """``G(Gamma)`` per ``phi`` (log ``Gamma``), with the maximal-fluidity points."""
        ax = axes_or_new(ax)
        if self._reason is not None and not np.isfinite(self._g).any():
            note_on_axes(ax, f"G(Gamma) not available: {self._reason}")
            return ax
        colour = colour_scale(ax, self._phi, r"packing fraction $\phi$", colorbar=colorbar)
        for k, phi in enumerate(self._phi):
            gm, g, e = self.curve(k)
            ax.errorbar(gm, g, yerr=error_bars(e), fmt="o-", ms=3, lw=1, capsize=2,
                        color=colour(phi))
        gamma_max, g_max, interior = self.max_fluidity
        ax.plot(gamma_max[interior], g_max[interior], "k*", ms=9, label="maximal fluidity")
        ax.set_xscale("log")
        ax.set_xlabel(r"$\Gamma = I/\sqrt{A}$")
        ax.set_ylabel(r"fluidity $G = \sqrt{A}\, I/\mu$")
        legend(ax, 8)
        return ax


class FluidityLimit:
    """``G_c(phi)`` as ``Gamma -> 0`` and ``phi_t`` where it vanishes (docs/model.md 7).

    ``G_c``: intercept of a weighted straight line ``G = G_c + s Gamma`` through the
    ``n_low`` smallest-``Gamma`` points at that ``phi`` (at least 2).
    ``phi_t``: a ``G_c`` value counts as vanished when ``G_c < max(zero_fraction *
    max G_c, 2 G_c_err)``. The ``n_fit`` non-vanished values nearest the vanishing end
    (the downhill end of a line through all of them) are fitted with a straight line in
    ``phi`` and extrapolated to zero; error from the line's covariance.
    """

    def __init__(self, n_low: int = 3, n_fit: int = 3, zero_fraction: float = 0.05):
        self.n_low = n_low
        self.n_fit = n_fit
        self.zero_fraction = zero_fraction
        self._phi = np.zeros(0)
        self._fits: list[FitResult] = []
        self._used = np.zeros(0, bool)
        self._root = FitResult.failed(("intercept", "slope", "root"), "not computed")

    def compute(self, phi, gamma, fluidity, fluidity_err=None) -> FluidityLimit:
        """``phi`` of shape ``(n_phi,)``; ``gamma``, ``fluidity`` of shape ``(n_phi, n)``."""
        self._phi = np.asarray(phi, float)
        gamma = np.atleast_2d(np.asarray(gamma, float))
        g = np.atleast_2d(np.asarray(fluidity, float))
        e = np.full_like(g, np.nan) if fluidity_err is None else np.atleast_2d(fluidity_err)
        names = ("g_c", "slope")
        self._fits = []
        for k in range(self._phi.size):
            keep = np.isfinite(gamma[k]) & np.isfinite(g[k])
            order = np.argsort(gamma[k][keep])[: self.n_low]
            x, y, s = gamma[k][keep][order], g[k][keep][order], e[k][keep][order]
            self._fits.append(fit_line(x, y, s, names=names) if x.size >= 2 else
                              FitResult.failed(names, f"needs >= 2 Gamma points, got {x.size}",
                                               x.size))
        g_c, g_c_err = self.g_c
        self._used = np.zeros(self._phi.size, bool)
        root_names = ("intercept", "slope", "root")
        ok = np.isfinite(g_c)
        if ok.sum() < 2:
            self._root = FitResult.failed(root_names, f"needs >= 2 G_c values, got {ok.sum()}")
            return self
        floor = np.maximum(self.zero_fraction * np.nanmax(g_c),
                           2 * np.nan_to_num(g_c_err, nan=0.0))
        alive = np.flatnonzero(ok & (g_c > floor))
        if alive.size < 2:
            self._root = FitResult.failed(
                root_names, f"{alive.size} G_c value(s) clearly above zero; needs 2")
            return self
        trend = np.polyfit(self._phi[alive], g_c[alive], 1)[0]
        # downhill end: largest phi if G_c falls with phi, smallest otherwise
        chosen = alive[-self.n_fit:] if trend < 0 else alive[: self.n_fit]
        self._used[chosen] = True
        self._root = line_root(self._phi[chosen], g_c[chosen], g_c_err[chosen])
        return self

    @property
    def phi(self) -> np.ndarray:
        return self._phi.copy()

    @property
    def g_c(self) -> tuple[np.ndarray, np.ndarray]:
        """``G_c`` and its error per ``phi`` (NaN where not extrapolated)."""
        return (np.array([f.params["g_c"] for f in self._fits]),
                np.array([f.errors["g_c"] for f in self._fits]))

    @property
    def fits(self) -> list[FitResult]:
        return list(self._fits)

    @property
    def used(self) -> np.ndarray:
        return self._used.copy()

    @property
    def phi_t(self) -> float:
        return self._root.params["root"]

    @property
    def phi_t_err(self) -> float:
        return self._root.errors["root"]

    @property
    def root_fit(self) -> FitResult:
        return self._root

    def plot(self, ax=None):
        ax = axes_or_new(ax)
        g_c, g_c_err = self.g_c
        if not np.isfinite(g_c).any():
            reason = self._fits[0].reason if self._fits else "no phi values"
            note_on_axes(ax, f"G_c(phi) not available: {reason}")
            return ax
        ax.errorbar(self._phi, g_c, yerr=error_bars(g_c_err), fmt="o", color="k", ms=4,
                    capsize=2, label=r"$G_c$ ($\Gamma \to 0$)")
        if self._used.any():
            ax.plot(self._phi[self._used], g_c[self._used], "o", mfc="none", mec="C3", ms=9,
                    label="fitted for $\\phi_t$")
        if self._root.ok:
            p = self._root.params
            x = np.linspace(self._phi[self._used].min(), self._phi[self._used].max(), 2)
            x = np.append(x, p["root"])
            x.sort()
            ax.plot(x, p["intercept"] + p["slope"] * x, "-", color="C3")
            ax.axvline(p["root"], color="C3", ls="--",
                       label=rf"$\phi_t = {format_pm(self.phi_t, self.phi_t_err)}$")
        else:
            note_on_axes(ax, f"phi_t not determined: {self._root.reason}")
        ax.axhline(0, color="0.7", lw=0.8)
        ax.set_xlabel(r"packing fraction $\phi$")
        ax.set_ylabel(r"$G_c = \lim_{\Gamma\to 0} G$")
        legend(ax, 8)
        return ax
