"""The windowed swim stress's convergence in the window (docs/model.md 6, "Swim stress over a
window"): per activity, the seeds' summaries combined window by window, as a markdown table
and a figure.  Pure numpy/matplotlib: no Taichi here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

# (column title, summary key, component index or None, sign) -- the swim stress in units of P
COLUMNS = (("-sigma^w_xy/P lab", "swim_lab", 1, -1.0),
           ("-sigma^w_xy/P corr", "swim_corr", 1, -1.0),
           ("sigma^w_yy/P", "swim_lab", 3, 1.0),
           ("sigma^w_xx/P lab", "swim_lab", 0, 1.0),
           ("sigma^w_xx/P non-affine", "swim_nonaffine", 0, 1.0),
           ("antisym/P lab", "antisym_ckw_w", None, 1.0),
           ("antisym/P non-affine", "antisym_ckwn_w", None, 1.0),
           ("mu_ckw", "mu_ckw_w", None, 1.0),
           ("sigma_yy/P ckw", "pressure_ckw_w", None, 1.0),
           ("sigma_xx/P - 1 ckwn", "delta_sigma_p_ckwn_w", None, 1.0))


def combined(summaries: list[dict], key: str, component=None, sign: float = 1.0):
    """The mean over runs (seeds) of a per-window summary array and its error, the runs' errors
    combined as independent: ``sqrt(sum e^2) / n``."""
    means, errs = [], []
    for s in summaries:
        m, e = np.asarray(s[key], dtype=float), np.asarray(s[f"{key}_err"], dtype=float)
        if component is not None:
            m, e = m[:, component], e[:, component]
        means.append(sign * m)
        errs.append(e)
    n = len(means)
    return np.mean(means, axis=0), np.sqrt(np.sum(np.square(errs), axis=0)) / n


def by_activity(summaries: list[dict]) -> dict[float, list[dict]]:
    """Summaries with windows, grouped by activity (the groups must share their windows)."""
    groups: dict[float, list[dict]] = {}
    for s in summaries:
        if "swim_windows" in s:
            groups.setdefault(round(float(s["activity"]), 6), []).append(s)
    for a, group in groups.items():
        w = [np.asarray(s["swim_windows"]) for s in group]
        if any(x.shape != w[0].shape or not np.allclose(x, w[0], rtol=1e-2) for x in w):
            raise ValueError(f"the runs at A = {a:g} have different swim windows: sweep them "
                             "with one run.swim_windows and run.swim_window_spacing")
    return dict(sorted(groups.items()))


def markdown(summaries: list[dict], every: int = 2) -> str:
    """One table per activity: every ``every``-th window (and the last) with the orientation
    correlation and :data:`COLUMNS`, seeds combined; ``tau_e`` in the heading."""
    out = []
    for a, group in by_activity(summaries).items():
        w = np.asarray(group[0]["swim_windows"], dtype=float)
        tau = [float(s["tau_e_strain"]) for s in group]
        seeds = ", ".join(str(int(s.get("seed", -1))) for s in group)
        out.append(f"A = {a:g}, I = {float(group[0]['inertial_number']):g}, seeds {seeds}: "
                   f"gamma_dot tau_e = {', '.join(f'{t:.3g}' for t in tau)}; "
                   f"mu_ck = {_pm(*combined(group, 'mu_ck'))}, "
                   f"sigma_yy/P ck = {_pm(*combined(group, 'pressure_ck'))}")
        out.append("")
        out.append("| w (strain) | C_e | " + " | ".join(c[0] for c in COLUMNS) + " |")
        out.append("|" + "---|" * (len(COLUMNS) + 2))
        cols = [combined(group, key, comp, sign) for _, key, comp, sign in COLUMNS]
        corr = np.mean([np.asarray(s["orientation_correlation"]) for s in group], axis=0)
        rows = sorted(set(range(every - 1, len(w), every)) | {len(w) - 1})
        for k in rows:
            cells = [f"{w[k]:.3g}", f"{corr[k]:.3f}"] + [_pm(m[k], e[k]) for m, e in cols]
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def _pm(mean, err) -> str:
    return f"{float(mean):.4f} ± {float(err):.4f}"


def figure(summaries: list[dict], path: Path):
    """mu of contact + kinetic + windowed swim stress and the orientation correlation against
    the window, one curve per activity (seeds combined)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.6))
    for a, group in by_activity(summaries).items():
        w = np.asarray(group[0]["swim_windows"], dtype=float)
        m, e = combined(group, "mu_ckw_w")
        line = ax1.errorbar(w, m, e, marker="o", ms=3, capsize=2, label=f"A = {a:g} (ckw)")
        ck, _ = combined(group, "mu_ck")
        ax1.axhline(float(ck), color=line[0].get_color(), ls=":", lw=1)
        corr = np.mean([np.asarray(s["orientation_correlation"]) for s in group], axis=0)
        ax2.plot(np.concatenate([[0], w]), np.concatenate([[1], corr]), marker="o", ms=3,
                 label=f"A = {a:g}")
    ax1.set_xlabel("window w (strain)")
    ax1.set_ylabel("mu: contact + kinetic + swim over w (dotted: without swim)")
    ax1.legend(fontsize=8)
    ax2.axhline(np.exp(-1), color="grey", lw=0.8, ls="--")
    ax2.set_xlabel("window w (strain)")
    ax2.set_ylabel("C_e(w) = <e(t) . e(t - w)>")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sweep_summaries(directory, every_run: bool = False) -> tuple[list[dict], list[str]]:
    """The summaries (with ``seed`` from the config) of every finished run file
    ``DIR/points/*.h5`` that has swim windows and whose verdicts say steady and homogeneous
    (any verdict with ``every_run``); and the files skipped, with why."""
    import tomllib

    from activegran import io

    found, skipped = [], []
    for path in sorted(Path(directory, "points").glob("*.h5")):
        try:
            s = io.read_summary(path)
            if "swim_windows" not in s:
                skipped.append(f"{path.name}: no swim windows (run.swim_windows = 0, or an "
                               "earlier activegran)")
                continue
            s["seed"] = tomllib.loads(io.read_config_text(path))["system"]["seed"]
            failed = [v for v in ("stationary", "homogeneous") if not bool(s.get(v, True))]
            if failed and not every_run:
                notes = "; ".join(str(s.get(f"{v}_note", "")) for v in failed)
                skipped.append(f"{path.name}: not {' and not '.join(failed)} ({notes})")
                continue
            found.append(s)
        except (io.RunFileError, KeyError, ValueError, OSError) as exc:
            skipped.append(f"{path.name}: {' '.join(str(exc).split())}")
    found.sort(key=lambda s: (float(s["activity"]), int(s["seed"])))
    return found, skipped
