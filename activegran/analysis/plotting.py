"""Plot helpers shared by the analysis objects: axes, colour scales, notes, ``value +- error``.

matplotlib is imported lazily (only when something is drawn): no Taichi here.
"""

from __future__ import annotations

import numpy as np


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
    """Write why a panel has nothing to show (graceful degradation, docs/model.md 7)."""
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", wrap=True,
            fontsize=9, color="0.3")


def legend(ax, fontsize: int = 8) -> None:
    """A legend when something on ``ax`` has a label."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=fontsize)


def error_bars(err):
    e = np.asarray(err, float)
    return e if np.any(np.isfinite(e)) else None


def format_pm(value: float, error: float) -> str:
    """``value \\pm error`` with the error to 2 significant figures (TeX)."""
    if not np.isfinite(value):
        return "n/a"
    if not np.isfinite(error) or error <= 0:
        return f"{value:.4g}"
    digits = max(0, 1 - int(np.floor(np.log10(error))))
    return f"{value:.{digits}f} \\pm {error:.{digits}f}"
