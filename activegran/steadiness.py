"""Is a run's average that of one steady, homogeneous state?  The two verdicts of a run's
summary (docs/model.md 6, "Steady and homogeneous").  Plain numpy: no Taichi here.

* **stationary**: for each of :data:`TESTED` (``mu``, ``phi``, ``delta_z``) the drift test
  :func:`activegran.stats.drift_test` does not reject the averaging window at the level
  ``stats.DRIFT_ALPHA``, and the window is long enough to test (at least
  ``stats.DRIFT_MIN_TAUS`` of its autocorrelation times).
* **homogeneous**: at most ``1 - HOMOGENEOUS_SHARE`` of the window's samples are banded (a
  gas void spans the whole width of the cell, :mod:`activegran.homogeneity`).

:func:`episodes` groups banded samples into episodes (banded samples less than
``EPISODE_GAP`` of strain apart belong to one), which name the warning line and which
:func:`activegran.observables.steady_state` leaves out when asked for the homogeneous
samples only.
"""

from __future__ import annotations

import math

import numpy as np

from . import stats

TESTED = ("mu", "phi", "delta_z")
HOMOGENEOUS_SHARE = 0.95
EPISODE_GAP = 1.0   # [strain] banded samples closer than this are one episode


def stationarity(series: dict, spacing: float = 1.0) -> dict:
    """The stationarity verdict of the window's ``series`` ({name: values}, :data:`TESTED`),
    samples ``spacing`` apart (in strain; 1: counted in samples).

    Returns ``stationary`` (bool), ``stationary_p`` (the smallest drift-test p-value),
    ``stationary_note`` ("" or why not) and per name ``NAME_tau``, the autocorrelation time
    in units of ``spacing``.
    """
    out, notes, short, ps = {}, [], [], []
    need = stats.DRIFT_MIN_TAUS
    for name in TESTED:
        v = np.asarray(series[name], dtype=float)
        v = v[np.isfinite(v)]
        tau = stats.autocorrelation_time(v)
        out[f"{name}_tau"] = tau * spacing
        test = stats.drift_test(v)
        if math.isfinite(test["p"]):
            ps.append(test["p"])
        if test["p"] < stats.DRIFT_ALPHA:
            means = ", ".join(f"{m:.4g}" for m in test["means"])
            notes.append(f"{name} drifts (p = {test['p']:.2g}; the means of its "
                         f"{stats.DRIFT_PARTS} parts {means})")
        elif not math.isfinite(test["p"]) or not v.size >= need * tau:
            have = v.size / tau if v.size and math.isfinite(tau) else 0.0
            # floor, so that a window just short of the need never reads as the need itself
            short.append(f"{name} ({math.floor(have * 10) / 10:g})")
    if short:
        notes.append(f"the window is too short to test {', '.join(short)}: it holds that "
                     f"many autocorrelation times, {need:.0f} needed")
    out.update(stationary=not notes, stationary_p=min(ps) if ps else float("nan"),
               stationary_note="; ".join(notes))
    return out


def episodes(strain, banded, gap: float = EPISODE_GAP) -> list[tuple[int, int]]:
    """Banded episodes as (first, last) sample indices: banded samples less than ``gap`` of
    strain apart are one episode."""
    strain = np.asarray(strain, dtype=float)
    idx = np.flatnonzero(np.asarray(banded, dtype=float) > 0.5)
    out: list[tuple[int, int]] = []
    for k in idx:
        if out and strain[k] - strain[out[-1][1]] < gap:
            out[-1] = (out[-1][0], int(k))
        else:
            out.append((int(k), int(k)))
    return out


def homogeneity(strain, samples: dict) -> dict:
    """The homogeneity verdict of the window (``strain`` of each sample, ``samples`` the
    sample series {name: values} with ``banded`` and ``gas_fraction``).

    Returns ``homogeneous`` (bool), ``banded_share`` (the share of banded samples),
    ``banded_episodes``, the longest episode's ``band_start``, ``band_end`` [strain] and
    ``band_gas_fraction`` (the largest gas fraction in it), ``first_band_strain`` (where the
    first episode begins), ``last_band_strain`` (where the last one ends), ``gas_fraction_max``
    and ``homogeneous_note`` ("" or the warning line).
    """
    strain = np.asarray(strain, dtype=float)
    banded = np.asarray(samples["banded"], dtype=float)
    gas = np.asarray(samples["gas_fraction"], dtype=float)
    nan = float("nan")
    seen = np.isfinite(banded)   # samples without the observables (an older checkpoint's)
    share = float(np.mean(banded[seen] > 0.5)) if seen.any() else nan
    eps = episodes(strain, banded)
    out = dict(banded_share=share, banded_episodes=len(eps), band_start=nan, band_end=nan,
               band_gas_fraction=nan, first_band_strain=float(strain[eps[0][0]]) if eps else nan,
               last_band_strain=nan,
               gas_fraction_max=float(np.nanmax(gas)) if gas.size else nan)
    out["homogeneous"] = bool(seen.any()) and share <= 1.0 - HOMOGENEOUS_SHARE
    note = ""
    if eps:
        first, last = max(eps, key=lambda e: strain[e[1]] - strain[e[0]])
        out.update(band_start=float(strain[first]), band_end=float(strain[last]),
                   band_gas_fraction=float(np.nanmax(gas[first:last + 1])))
        out["last_band_strain"] = float(strain[eps[-1][1]])
        span = f"from strain {strain[first]:.1f} to {strain[last]:.1f}"
        if len(eps) > 1:
            span = (f"in {len(eps)} episodes from strain {strain[eps[0][0]]:.1f} to "
                    f"{strain[eps[-1][1]]:.1f} (the longest {span})")
        note = (f"banded {span}, gas fraction up to {out['band_gas_fraction']:.2f}; "
                f"{100 * share:.0f} % of the samples banded")
    elif not seen.any():
        note = "no samples with homogeneity observables"
    if seen.any() and not seen.all():
        note += ("; " if note else "") + (f"{int((~seen).sum())} of {seen.size} samples without "
                                          "homogeneity observables, not counted")
    out["homogeneous_note"] = note
    return out


def homogeneous_samples(strain, banded) -> np.ndarray:
    """Mask of the samples outside every banded episode (and with the observables)."""
    keep = np.isfinite(np.asarray(banded, dtype=float))
    for first, last in episodes(strain, banded):
        keep[first:last + 1] = False
    return keep


VERDICT_KEYS = ("stationary", "stationary_note", "homogeneous", "homogeneous_note")


def verdict_text(summary: dict) -> str:
    """``stationary = true, homogeneous = false (banded from ...)``: a summary's verdicts in
    one phrase, each failed one with its note ("" when there are none: a summary written
    before they existed)."""
    from .runfile import as_str

    parts = []
    for key in ("stationary", "homogeneous"):
        if key not in summary:
            continue
        why = str(as_str(summary.get(f"{key}_note", "")) or "")
        ok = bool(np.asarray(summary[key]))
        parts.append(f"{key} = {str(ok).lower()}" + (f" ({why})" if why and not ok else ""))
    return ", ".join(parts)
