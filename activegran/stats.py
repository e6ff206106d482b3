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


# ----------------------------------------------------------------------------- correlated series
# Error bars that see long excursions (docs/model.md 6): blocks of BLOCK_TAUS integrated
# autocorrelation times, at least MIN_BLOCKS of them; the drift test compares DRIFT_PARTS
# consecutive parts of the window at the level DRIFT_ALPHA per quantity, on a window of at
# least DRIFT_MIN_TAUS autocorrelation times.
BLOCK_TAUS = 5.0
MIN_BLOCKS = 4
DRIFT_PARTS = 4
DRIFT_ALPHA = 0.01
DRIFT_MIN_TAUS = 20.0


CONSTANT_SPREAD = 1e-9    # a series whose spread is below this share of its size is constant
# (the area fraction at constant volume: its sample means differ by the rounding of the sums
# of their own intervals, about 1e-15; in run files written while the sums ran over the whole
# run, eps times the steps so far: 2.4e-9 after 2e7 steps, read as a drift there)


def autocorrelation_time(values, window: float = 5.0) -> float:
    """Integrated autocorrelation time [samples] ``tau = 1 + 2 sum_{t >= 1} rho(t)`` (the
    variance of a mean of n samples is ``tau sigma^2 / n``), with Sokal's automatic window:
    the sum stops at the first lag ``M >= window * tau(M)``.  1 for uncorrelated samples;
    NaN with fewer than 2 samples; a series constant to rounding (:data:`CONSTANT_SPREAD`)
    gives 1."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    n = v.size
    if n < 2:
        return float("nan")
    x = v - v.mean()
    var = float(np.dot(x, x))
    if var <= 0.0 or np.ptp(v) <= CONSTANT_SPREAD * max(1.0, float(np.max(np.abs(v)))):
        return 1.0
    size = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(x, size)
    rho = np.fft.irfft(f * np.conj(f), size)[:n] / var
    taus = 2.0 * np.cumsum(rho) - 1.0
    lags = np.arange(n)
    stop = np.flatnonzero(lags >= window * taus)
    m = int(stop[0]) if stop.size else n - 1
    return float(max(taus[m], 1.0))


def correlated_average(values) -> dict:
    """Mean and standard error of a correlated series (docs/model.md 6): the error from the
    means of contiguous blocks of ``BLOCK_TAUS`` autocorrelation times (at least
    ``MIN_BLOCKS`` blocks; fewer than that fit in the series: the error is underestimated and
    ``short`` is True).  Returns ``mean, error, tau`` [samples], ``blocks``, ``short``."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    tau = autocorrelation_time(v)
    out = dict(mean=float(v.mean()) if v.size else float("nan"), error=float("nan"),
               tau=tau, blocks=0, short=True)
    if v.size < MIN_BLOCKS:
        return out
    length = max(1, math.ceil(BLOCK_TAUS * tau))
    blocks = max(MIN_BLOCKS, v.size // length)
    out["error"] = block_average(v, blocks)[1]
    out.update(blocks=int(blocks), short=bool(v.size // length < MIN_BLOCKS))
    return out


def drift_test(values, parts: int = DRIFT_PARTS) -> dict:
    """Is a series stationary?  The chi-square test of its ``parts`` consecutive parts' means
    against their errors (each from :func:`correlated_average` of that part alone), Student
    corrected: each part's deviation from the error-weighted mean ``m`` (weights ``1/e_k^2``),
    ``t_k = (m_k - m) / e_k``, is read as a t variable on (its blocks - 1) degrees of freedom
    and turned into the normal deviate ``z_k`` of the same tail probability (the errors come
    from a few blocks each); ``chi2 = sum_k z_k^2`` on ``parts - 1`` degrees of freedom.
    A series constant to rounding passes (``p`` = 1).  Returns ``chi2``, ``p`` (its p-value;
    NaN when a part is too short to have an error) and the part means ``means``."""
    from scipy.stats import chi2 as chi2_dist
    from scipy.stats import norm
    from scipy.stats import t as t_dist

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    nan = float("nan")
    out = dict(chi2=nan, p=nan, means=[])
    if v.size < parts * MIN_BLOCKS:
        return out
    if np.ptp(v) <= CONSTANT_SPREAD * max(1.0, float(np.max(np.abs(v)))):
        # constant to rounding (the area fraction at constant volume): nothing drifts
        out.update(chi2=0.0, p=1.0, means=[float(v.mean())] * parts)
        return out
    pieces = np.array_split(v, parts)
    stats_ = [correlated_average(p) for p in pieces]
    m = np.array([s["mean"] for s in stats_])
    e = np.array([s["error"] for s in stats_])
    dof = np.array([s["blocks"] - 1 for s in stats_], dtype=float)
    out["means"] = m.tolist()
    if not np.all(np.isfinite(e)):
        return out
    if np.all(e == 0):
        same = bool(np.all(m == m[0]))
        out.update(chi2=0.0 if same else math.inf, p=1.0 if same else 0.0)
        return out
    e = np.maximum(e, np.max(e) * 1e-12)
    w = 1.0 / e**2
    mean = float(np.sum(w * m) / np.sum(w))
    t = np.abs(m - mean) / e
    z = norm.isf(np.clip(t_dist.sf(t, dof), 1e-300, None))
    chi2 = float(np.sum(z**2))
    out.update(chi2=chi2, p=float(chi2_dist.sf(chi2, parts - 1)))
    return out
