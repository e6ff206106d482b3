"""The swim stress over a window of time (docs/model.md 6, "Swim stress over a window").

The active force F e_i on grain i does work on the grain's own path; its stress is bounded only
when each grain's displacement is taken over a window ``w`` rather than since the shear began:

    sigma^w_ab(t) = (F / S) sum_i e_i^a(t) [r_i^b(t) - r_i^b(t - w)]

(S the cell's area; the sign of the contact stress, positive when compressive), with three
displacements:

``lab``        r_i the unwrapped position on the image lattice that moves with the flow;
``nonaffine``  the same less the shear's affine displacement, gamma_dot e_x int_{t-w}^t y_i ds;
``corr``       int_{t-w}^t v_i ds from the lattice velocities of the samples (trapezoid rule):
               the time integral of the orientation-velocity correlation, a check on ``lab``
               (it misses the box's dilation and the locostat's frame correction, which are
               not in the grains' velocities).

:class:`SwimWindows` holds, for one system, the running integrals (updated at every sample)
and a ring buffer of them with the unwrapped positions and axes at every ``every``-th sample;
at each such sample it evaluates the windows ``w_k = k * every`` samples, k = 1 .. K, and the
orientation correlation ``C_e(w_k) = <e_i(t) . e_i(t - w_k)>`` over the grains.  No Taichi
here: the engine's fields at the sample step come in as numpy arrays.
"""

from __future__ import annotations

import math

import numpy as np

COMPONENTS = ("xx", "xy", "yx", "yy")
ESTIMATORS = ("lab", "nonaffine", "corr")
READINGS = {"ckw": "lab", "ckwn": "nonaffine"}   # contact + kinetic + that swim stress
TAUS = 5.0    # the summary's scalars: the first window of at least this many tau_e


def lattice_velocities(u, image_y, shear_rate: float, ly: float) -> np.ndarray:
    """The velocities on the image lattice that moves with the flow (those of the unwrapped
    positions): a grain that has crossed the sheared edge n_y times moves with its image,
    ``u + n_y gamma_dot L_y e_x``."""
    v = np.array(u, dtype=float)
    v[..., 0] += np.asarray(image_y, dtype=float) * shear_rate * ly
    return v


def tensor(force: float, area: float, axes, displacement) -> np.ndarray:
    """(..., 4) components xx, xy, yx, yy of (F / S) sum_i e_i^a d_i^b for displacements
    ``(..., N, 2)``."""
    t = np.einsum("ia,...ib->...ab", axes, displacement) * (force / area)
    return t.reshape(t.shape[:-2] + (4,))


class SwimWindows:
    """The windowed swim stress of one system (module docstring): ``windows`` windows spaced
    ``every`` samples apart.  Feed it every sample with :meth:`push`; each ``every``-th push
    (after the first) adds a record to :attr:`records`."""

    def __init__(self, windows: int, every: int):
        if windows < 1 or every < 1:
            raise ValueError(f"swim windows need windows >= 1 and every >= 1, not {windows}, "
                             f"{every}")
        self.windows, self.every = int(windows), int(every)
        self.count = 0           # samples pushed
        self.pushes = 0          # entries written into the ring
        self.prev = None         # (time, v, affine velocity) of the last sample
        self.vint = None         # int v dt since the first sample, (N, 2)
        self.aint = None         # int gamma_dot y dt since the first sample, (N,)
        self.ring = None         # (K + 1, N, 7): r (2), int v (2), int affine (1), e (2)
        self.ck_sum = np.zeros(4)
        self.ck_n = 0
        self.records = []        # dicts: strain, time, swim (3, K, 4), corr_e (K,), ck (4,)

    def push(self, time: float, strain: float, r, e, v, shear_rate: float, force: float,
             area: float, ck=None) -> dict | None:
        """One sample: unwrapped positions ``r``, axes ``e`` and lattice velocities ``v``
        (N, 2), the shear rate, active force and area at the sample, ``ck`` the contact +
        kinetic stress (xx, xy, yx, yy) of the sample's interval, or None at the shear's
        start.  Returns the new record, if this push made one."""
        r, e, v = (np.asarray(a, dtype=float) for a in (r, e, v))
        affine = shear_rate * r[:, 1]
        if self.prev is None:
            self.vint = np.zeros_like(v)
            self.aint = np.zeros_like(affine)
        else:
            dt = time - self.prev[0]
            self.vint = self.vint + 0.5 * dt * (v + self.prev[1])
            self.aint = self.aint + 0.5 * dt * (affine + self.prev[2])
        self.prev = (float(time), v, affine)
        if ck is not None:
            self.ck_sum = self.ck_sum + np.asarray(ck, dtype=float)
            self.ck_n += 1
        due = self.count % self.every == 0
        self.count += 1
        if not due:
            return None
        if self.ring is None:
            self.ring = np.full((self.windows + 1, len(r), 7), np.nan)
        entry = np.concatenate([r, self.vint, self.aint[:, None], e], axis=1)
        self.ring[self.pushes % (self.windows + 1)] = entry
        self.pushes += 1
        if self.pushes == 1 or self.ck_n == 0:
            return None
        back = (self.pushes - 1 - np.arange(1, self.windows + 1)) % (self.windows + 1)
        past = self.ring[back]                       # (K, N, 7); NaN before the first entry
        past[np.arange(1, self.windows + 1) >= self.pushes] = np.nan
        dr = r - past[..., 0:2]
        dr_na = dr.copy()
        dr_na[..., 0] -= self.aint - past[..., 4]
        dv = self.vint - past[..., 2:4]
        swim = np.stack([tensor(force, area, e, d) for d in (dr, dr_na, dv)])
        corr_e = np.einsum("ia,kia->k", e, past[..., 5:7]) / len(r)
        rec = dict(strain=float(strain), time=float(time), swim=swim, corr_e=corr_e,
                   ck=self.ck_sum / self.ck_n)
        self.ck_sum, self.ck_n = np.zeros(4), 0
        self.records.append(rec)
        return rec

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict:
        """Everything needed to go on bit for bit, as numpy arrays."""
        n = 0 if self.ring is None else self.ring.shape[1]
        recs = self.records
        k = self.windows
        prev = self.prev
        return dict(
            counters=np.array([self.windows, self.every, self.count, self.pushes, self.ck_n,
                               n], dtype=np.int64),
            prev_time=np.array([np.nan if prev is None else prev[0]]),
            prev_v=np.zeros((0, 2)) if prev is None else prev[1],
            prev_affine=np.zeros(0) if prev is None else prev[2],
            vint=np.zeros((0, 2)) if self.vint is None else self.vint,
            aint=np.zeros(0) if self.aint is None else self.aint,
            ring=np.zeros((0, n, 7)) if self.ring is None else self.ring,
            ck_sum=self.ck_sum,
            rec_strain=np.array([r["strain"] for r in recs], dtype=float),
            rec_time=np.array([r["time"] for r in recs], dtype=float),
            rec_swim=np.array([r["swim"] for r in recs], dtype=float).reshape(-1, 3, k, 4),
            rec_corr_e=np.array([r["corr_e"] for r in recs], dtype=float).reshape(-1, k),
            rec_ck=np.array([r["ck"] for r in recs], dtype=float).reshape(-1, 4))

    @classmethod
    def from_state(cls, s: dict) -> SwimWindows:
        windows, every, count, pushes, ck_n, _ = (int(x) for x in np.asarray(s["counters"]))
        w = cls(windows, every)
        w.count, w.pushes, w.ck_n = count, pushes, ck_n
        if np.isfinite(np.asarray(s["prev_time"])[0]):
            w.prev = (float(np.asarray(s["prev_time"])[0]), np.array(s["prev_v"]),
                      np.array(s["prev_affine"]))
            w.vint, w.aint = np.array(s["vint"]), np.array(s["aint"])
        if np.asarray(s["ring"]).shape[0]:
            w.ring = np.array(s["ring"])
        w.ck_sum = np.array(s["ck_sum"])
        w.records = [dict(strain=float(a), time=float(b), swim=np.array(c), corr_e=np.array(d),
                          ck=np.array(f))
                     for a, b, c, d, f in zip(s["rec_strain"], s["rec_time"], s["rec_swim"],
                                              s["rec_corr_e"], s["rec_ck"])]
        return w


def for_run(run) -> SwimWindows | None:
    """The windows of a config's ``run`` section (None when ``swim_windows = 0``), spaced
    ``swim_window_spacing`` apart, rounded to whole samples."""
    if run.swim_windows == 0:
        return None
    return SwimWindows(run.swim_windows,
                       max(1, round(run.swim_window_spacing / run.observable_interval)))


# ---------------------------------------------------------------------- summary
def correlation_time(windows, corr_e) -> float:
    """The first window at which the orientation correlation ``C_e`` falls below 1/e
    (linear between windows, ``C_e(0) = 1``); NaN when it stays above within the windows."""
    w = np.concatenate([[0.0], np.asarray(windows, dtype=float)])
    c = np.concatenate([[1.0], np.asarray(corr_e, dtype=float)])
    level = math.exp(-1.0)
    below = np.nonzero(np.isfinite(c) & (c < level))[0]
    if not below.size:
        return float("nan")
    k = below[0]
    return float(w[k - 1] + (c[k - 1] - level) / (c[k - 1] - c[k]) * (w[k] - w[k - 1]))


def summary(records, strain_spacing: float, time_spacing: float, pressure: float,
            keep=None) -> dict:
    """The windowed swim stress averaged over ``records`` (those with ``keep`` True), each
    mean with its block error (:func:`activegran.stats.correlated_average`):

    * ``swim_windows`` (K,) the windows' strains, ``swim_windows_time`` their times;
    * ``swim_ESTIMATOR``, ``_err`` (K, 4): sigma^w / P, components xx, xy, yx, yy;
    * ``orientation_correlation`` (K,) and ``tau_e`` [time] with ``tau_e_strain``;
    * for each reading R of :data:`READINGS` (contact + kinetic + the swim stress of its
      estimator) and window: ``mu_R_w``, ``pressure_R_w``, ``delta_sigma_R_w`` (sigma_xx -
      sigma_yy over P), ``delta_sigma_p_R_w`` (sigma_xx / P - 1) and ``antisym_R_w`` ((xy -
      yx) / 2P, the swim stress's antisymmetric part), each with ``_err``; the same without
      ``_w`` (scalars: the sweep index's columns) at ``swim_window_used``: the first window
      of at least :data:`TAUS` ``tau_e`` (where the windowed stress has converged and its noise,
      which grows with the window, is least), else the longest the records reach
      (``swim_window_longest``).
    """
    from . import stats

    recs = [r for r, k in zip(records, keep if keep is not None else [True] * len(records))
            if k]
    if not recs:
        return {}
    k = recs[0]["swim"].shape[1]
    out = dict(swim_windows=np.arange(1, k + 1) * strain_spacing,
               swim_windows_time=np.arange(1, k + 1) * time_spacing, swim_records=len(recs))

    def average(series):          # (R, ...) -> mean, error over the records
        flat = series.reshape(len(recs), -1)
        res = [stats.correlated_average(flat[:, j]) for j in range(flat.shape[1])]
        shape = series.shape[1:]
        return (np.array([r["mean"] for r in res]).reshape(shape),
                np.array([r["error"] for r in res]).reshape(shape))

    swim = np.array([r["swim"] for r in recs]) / pressure     # (R, 3, K, 4)
    ck = np.array([r["ck"] for r in recs]) / pressure          # (R, 4)
    for j, name in enumerate(ESTIMATORS):
        out[f"swim_{name}"], out[f"swim_{name}_err"] = average(swim[:, j])
    corr, _ = average(np.array([r["corr_e"] for r in recs]))
    reached = np.flatnonzero(np.isfinite(corr))
    last = int(reached[-1]) if reached.size else k - 1
    out["swim_window_longest"] = float(out["swim_windows"][last])
    out["orientation_correlation"] = corr
    out["tau_e"] = correlation_time(out["swim_windows_time"], corr)
    out["tau_e_strain"] = correlation_time(out["swim_windows"], corr)
    enough = np.flatnonzero(out["swim_windows"][: last + 1] >= TAUS * out["tau_e_strain"])
    used = int(enough[0]) if enough.size else last
    out["swim_window_used"] = float(out["swim_windows"][used])
    for reading, est in READINGS.items():
        s = swim[:, ESTIMATORS.index(est)]                    # (R, K, 4)
        total = s + ck[:, None, :]
        xx, xy, yx, yy = (total[..., c] for c in range(4))
        parts = {f"mu_{reading}": -xy, f"pressure_{reading}": yy,
                 f"delta_sigma_{reading}": xx - yy, f"delta_sigma_p_{reading}": xx - 1.0,
                 f"antisym_{reading}": 0.5 * (s[..., 1] - s[..., 2])}
        for key, series in parts.items():
            mean, err = average(series)
            out[f"{key}_w"], out[f"{key}_w_err"] = mean, err
            out[key], out[f"{key}_err"] = float(mean[used]), float(err[used])
    return out


def text(s: dict) -> list[str]:
    """Lines for a run's closing summary: the contact + kinetic + swim reading at the window
    the summary uses (``swim_window_used``; an active run only: a passive one has no swim
    stress) and the orientation correlation time (nothing when the run had no windows)."""
    if "mu_ckw" not in s:
        return []

    def pm(key):
        return f"{s[key]:.4f} ± {s[key + '_err']:.4f}"

    w = s.get("swim_window_used", s["swim_windows"][-1])
    tau = s["tau_e_strain"]
    tau_text = (f"{tau:.3g}" if math.isfinite(tau) else
                f"beyond the longest window ({s['swim_windows'][-1]:.3g}); raise "
                "run.swim_windows")
    swim = [f"  swim stress over a strain of {w:.3g} (contact + kinetic + swim, "
            f"{s['swim_records']} records): mu = {pm('mu_ckw')}, sigma_yy/P = "
            f"{pm('pressure_ckw')}, sigma_xx/P - 1 = {pm('delta_sigma_p_ckw')}, "
            f"antisymmetric {pm('antisym_ckw')}"] if s.get("activity", 1.0) > 0 else []
    return swim + [f"  orientation correlation strain gamma_dot tau_e = {tau_text}"]
