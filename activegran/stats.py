"""Steady-state averages with block-average error bars, and orientation statistics (docs/model.md 6).

Plain numpy.
"""

from __future__ import annotations

import math

import numpy as np

# An isotropic sample of n independent angles has n |<exp(i k a)>|^2 ~ Exp(1) (Rayleigh):
# |<exp(i k a)>| exceeds sqrt(ln(1/p) / n) with probability p.  Noise floors below are the
# p = 5 % level.
FLOOR_LEVEL = 0.05
_RAYLEIGH = math.sqrt(math.log(1.0 / FLOOR_LEVEL))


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


def harmonic(hist, centres, order: int = 1):
    """``c_k = <exp(i k a)>`` of binned angles, corrected for the binning.

    hist: counts per bin (..., bins), bins of equal width over one turn; centres: bin centres
    [rad].  For a density ``p(a) ~ 1 + amp cos(k (a - a0))`` the result is
    ``(amp / 2) exp(i k a0)``; binning multiplies it by ``sinc(k w / 2)`` (w: bin width),
    which is divided out.  NaN where a histogram is empty.
    """
    h = np.asarray(hist, dtype=float)
    centres = np.asarray(centres, dtype=float)
    total = h.sum(axis=-1)
    c = (h * np.exp(1j * order * centres)).sum(axis=-1) / np.where(total > 0, total, 1)
    half = 0.5 * order * 2 * np.pi / h.shape[-1]
    c = c * (half / np.sin(half))
    return np.where(total > 0, c, np.nan + 0j)


def first_harmonic(hist, centres):
    """Most probable angle [rad] and amplitude of ``p(a) ~ 1 + amp cos(a - a0)`` (polar angles)."""
    c = harmonic(hist, centres, 1)
    return np.angle(c), 2 * np.abs(c)


def second_harmonic(hist, centres):
    """Axis [rad, in (-pi/2, pi/2]] and amplitude of ``p(a) ~ 1 + amp cos(2 (a - a0))``
    (axial angles: a and a + pi are the same axis)."""
    c = harmonic(hist, centres, 2)
    return np.angle(c) / 2, 2 * np.abs(c)


def single_sample_floor(grains: int) -> float:
    """Noise floor of the amplitude ``2 |c_k|`` of one snapshot of ``grains`` isotropic angles."""
    return 2.0 * _RAYLEIGH / math.sqrt(max(1, grains))


def orientation(hists, centres, order: int, grains: int, blocks: int = 10) -> dict:
    """Preferred angle of a time series of angle histograms (docs/model.md 6), with its error and
    noise floor.

    hists: (samples, bins) counts; order 1: a polar angle in degrees, in (-180, 180];
    order 2: an axis in degrees, in (-90, 90].  Returns a dict with

    * ``angle`` [deg]: ``arg(c_k) / k`` of the summed histograms, NaN when undetermined;
    * ``raw`` [deg]: the same whatever the amplitude (for plots that show undetermined
      points as such);
    * ``error`` [deg]: its standard error from ``blocks`` contiguous blocks of samples;
    * ``amplitude``: ``2 |c_k|`` (``p(a) ~ 1 + amplitude cos(k (a - angle))``);
    * ``floor``: the amplitude that isotropic angles exceed with probability 5 %, the larger
      of two: that of one snapshot of ``grains`` angles, ``2 sqrt(ln 20 / grains)`` (the
      samples of a run are not independent: a passive packing keeps the chance anisotropy of
      its initial orientations, turning with the flow, for a long strain), and
      ``2 sqrt(ln 20) s`` with ``s`` the standard error of ``c_k`` from the blocks;
    * ``note``: "" or why the angle is undetermined (amplitude not above the floor, no data).
    """
    h = np.asarray(hists, dtype=float).reshape(-1, np.shape(centres)[-1])
    nan = float("nan")
    out = dict(angle=nan, raw=nan, error=nan, amplitude=nan, floor=nan,
               note="undetermined: no samples after the transient")
    if h.shape[0] == 0 or h.sum() <= 0:
        return out
    c = complex(harmonic(h.sum(axis=0), centres, order))
    angle = math.degrees(np.angle(c)) / order
    amplitude = 2.0 * abs(c)
    floor = single_sample_floor(grains)
    error = nan
    if blocks >= 2 and h.shape[0] >= blocks:
        usable = (h.shape[0] // blocks) * blocks
        cb = harmonic(h[h.shape[0] - usable:].reshape(blocks, -1, h.shape[1]).sum(axis=1),
                      centres, order)
        spread = np.sum(np.abs(cb - cb.mean()) ** 2) / (blocks - 1)
        floor = max(floor, 2.0 * _RAYLEIGH * math.sqrt(spread / blocks))
        turn = np.angle(cb * np.conj(c))      # k (angle_block - angle), wrapped
        error = math.degrees(float(turn.std(ddof=1)) / math.sqrt(blocks)) / order
    out.update(raw=angle, amplitude=amplitude, floor=floor, error=error, note="")
    if amplitude > floor:
        out["angle"] = angle
    else:
        out.update(error=nan, note=f"undetermined: amplitude {amplitude:.3g} is not above the "
                                   f"noise floor {floor:.3g}")
    return out
