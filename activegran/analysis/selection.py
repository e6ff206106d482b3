"""Which points of a sweep index the fits may use: the steady, homogeneous ones
(docs/model.md 6 and 7, "Steady and homogeneous"), and a run file re-averaged over its
homogeneous samples only.  Pure numpy: no Taichi here.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass

import numpy as np

from activegran.analysis.tables import Table, column


@dataclass(frozen=True)
class Selection:
    """``keep``: rows the fits use; ``reasons``: per row "" or why it was left out (a row kept
    with a short window: "kept: " and its note);
    ``unchecked``: rows without verdicts (an index written before them), kept;
    ``short_windows``: rows kept although not stationary, their window too short to test and
    no drift found (:func:`short_window_only`), with ``keep_short_windows``."""

    keep: np.ndarray
    reasons: tuple[str, ...]
    unchecked: int
    short_windows: tuple[int, ...] = ()

    def rows(self, table: Table, keep: bool = True) -> Table:
        mask = self.keep if keep else ~self.keep
        return {name: np.asarray(col)[mask] for name, col in table.items()}

    def left_out(self, table: Table) -> list[dict]:
        """The rows left out: point id, I, A, seed, phi and the reason."""
        return self._listed(table, np.flatnonzero(~self.keep))

    def kept_short(self, table: Table) -> list[dict]:
        """The rows kept with a window too short to test, as :meth:`left_out` lists them."""
        return self._listed(table, self.short_windows)

    def _listed(self, table: Table, rows) -> list[dict]:
        ids = table.get("point_id", np.array([""] * len(self.keep)))
        out = []
        seeds, phi = column(table, "seed"), column(table, "phi")
        for k in rows:
            out.append({"point_id": str(ids[k]),
                        "inertial_number": float(table["inertial_number"][k]),
                        "activity": float(table["activity"][k]),
                        "seed": float(seeds[k]) if np.isfinite(seeds[k]) else None,
                        "phi": float(phi[k]), "reason": self.reasons[k]})
        return out


def _text(table: Table, name: str, k: int) -> str:
    if name not in table:
        return ""
    v = np.asarray(table[name])[k]
    return "" if isinstance(v, float) and not np.isfinite(v) else str(v)


def short_window_only(stationary: float, stationary_p: float) -> bool:
    """Whether a verdict fails stationarity only for a window too short to test: no drift
    found, its smallest drift-test p-value at least :data:`~activegran.stats.DRIFT_ALPHA`
    (docs/model.md 6)."""
    from activegran.stats import DRIFT_ALPHA

    return bool(np.isfinite(stationary) and stationary < 0.5 and np.isfinite(stationary_p)
                and stationary_p >= DRIFT_ALPHA)


def steady_homogeneous(table: Table, keep_short_windows: bool = False) -> Selection:
    """The rows whose verdicts say stationary and homogeneous; rows without verdicts are kept
    and counted as unchecked; a row with a ``left_out_note`` (set on request, e.g. a point run
    again elsewhere) is left out with it.  ``keep_short_windows``: a homogeneous row that is
    not stationary only because its window was too short to test (:func:`short_window_only`)
    is kept too, and listed in ``short_windows``."""
    n = len(table["activity"])
    stationary, homogeneous = column(table, "stationary"), column(table, "homogeneous")
    p = column(table, "stationary_p")
    keep = np.ones(n, dtype=bool)
    reasons = [""] * n
    unchecked = 0
    short = []
    for k in range(n):
        asked = _text(table, "left_out_note", k)
        if asked:
            keep[k], reasons[k] = False, asked
            continue
        if not (np.isfinite(stationary[k]) and np.isfinite(homogeneous[k])):
            unchecked += 1
            continue
        why = []
        if homogeneous[k] < 0.5:
            note = _text(table, "homogeneous_note", k)
            why.append("not homogeneous" + (f" ({note})" if note else
                                            f" (banded {100 * column(table, 'banded_share')[k]:.0f} % "
                                            "of the samples)"))
        if stationary[k] < 0.5:
            note = _text(table, "stationary_note", k)
            if keep_short_windows and not why and short_window_only(stationary[k], p[k]):
                short.append(k)
                reasons[k] = "kept: " + (note or "window too short to test")
                continue
            why.append("not stationary" + (f" ({note})" if note else ""))
        if why:
            keep[k] = False
            reasons[k] = "; ".join(why)
    return Selection(keep=keep, reasons=tuple(reasons), unchecked=unchecked,
                     short_windows=tuple(short))


def run_summary(path, homogeneous_only: bool = False, upto: float | None = None,
                since: float | None = None) -> dict:
    """The summary of a run file recomputed from its samples (the observables it stored) by
    :func:`activegran.observables.steady_state`; ``homogeneous_only``: averaged over the samples
    outside its banded episodes, with ``strain_kept``; ``upto``: of its samples up to that
    strain only, which is the summary a run of that strain would have written (the same
    trajectory up to there), without ``steps``; ``since``: the averaging window from that
    strain on (``run.transient_strain`` read as ``since``: what a run with that longer
    transient would have written)."""
    from activegran import config, io
    from activegran.observables import steady_state
    from activegran.operations import Track

    obs = io.read_observables(path)
    cfg = config.from_dict(tomllib.loads(io.read_config_text(path)))
    if since is not None:
        cfg = cfg.replace(run__transient_strain=float(since))
    strain = obs["strain"][1]
    rows = len(strain)
    scalars = [k for k, (_, v) in obs.items() if np.ndim(v) == 1 and len(v) == rows]
    if upto is not None:
        rows = int(np.sum(strain <= upto * (1 + 1e-9)))
    track = Track(total_steps=0, obs_every=1, frame_every=1, kymo_every=1)
    track.samples = [{k: float(obs[k][1][i]) for k in scalars} for i in range(rows)]
    track.hist_x = list(obs["orientation_histogram_x"][1][:rows])
    track.hist_v = list(obs["orientation_histogram_v"][1][:rows])
    track.dz_hist = list(obs["delta_z_histogram"][1][:rows])
    track.swim = swim_records(obs, upto)
    summary = steady_state(cfg, track, homogeneous_only=homogeneous_only)
    summary.pop("steps")
    if upto is None:
        try:
            summary["steps"] = int(io.read_summary(path)["steps"])
        except (io.RunFileError, KeyError):
            pass
    return summary


def swim_records(obs: dict, upto: float | None = None):
    """The swim-stress windows' records of a run file's observables (None without them), each
    at the strain of the sample it was made at (up to the strain ``upto``)."""
    from activegran.swim import SwimWindows

    if "swim_window_stress" not in obs:
        return None
    times, stress = obs["swim_window_stress"]
    strain_at = dict(zip(obs["strain"][0].tolist(), obs["strain"][1].tolist()))
    rows = [k for k, t in enumerate(times.tolist()) if t in strain_at
            and (upto is None or strain_at[t] <= upto * (1 + 1e-9))]
    windows = SwimWindows(stress.shape[2], 1)
    windows.records = [dict(strain=strain_at[float(times[k])], time=float(times[k]),
                            swim=stress[k], corr_e=obs["orientation_correlation"][1][k],
                            ck=obs["swim_contact_kinetic"][1][k]) for k in rows]
    return windows
