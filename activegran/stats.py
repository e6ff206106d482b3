"""Steady-state averages with block-average error bars (SPEC 6).  Plain numpy."""

from __future__ import annotations

import numpy as np


def block_average(values, blocks: int = 10):
    """Mean of a time series and the standard error from ``blocks`` contiguous block means.

    Returns (mean, error); error is NaN with fewer samples than blocks.
    """
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    mean = float(v.mean())
    if v.size < blocks or blocks < 2:
        return mean, float("nan")
    usable = (v.size // blocks) * blocks
    means = v[v.size - usable:].reshape(blocks, -1).mean(axis=1)
    return mean, float(means.std(ddof=1) / np.sqrt(blocks))


def first_harmonic(hist, centres):
    """Most probable angle and amplitude of ``p(a) ~ 1 + amp cos(a - a0)`` (SPEC 6).

    hist: counts per bin (..., bins); centres: bin centres [rad].
    """
    h = np.asarray(hist, dtype=float)
    total = h.sum(axis=-1)
    c1 = (h * np.exp(1j * np.asarray(centres))).sum(axis=-1) / np.where(total > 0, total, 1)
    return np.angle(c1), 2 * np.abs(c1)


def circular_block_error(hists, centres, blocks: int = 10):
    """Error of the most probable angle from block sums of per-sample histograms."""
    h = np.asarray(hists, dtype=float)
    if h.shape[0] < blocks:
        return float("nan")
    usable = (h.shape[0] // blocks) * blocks
    block_h = h[h.shape[0] - usable:].reshape(blocks, -1, h.shape[-1]).sum(axis=1)
    a_all, _ = first_harmonic(h.sum(axis=0), centres)
    a_blk, _ = first_harmonic(block_h, centres)
    d = np.angle(np.exp(1j * (a_blk - a_all)))
    return float(d.std(ddof=1) / np.sqrt(blocks))
