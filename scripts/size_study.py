"""System size: the transition activity A_t and mu at A = 0.5, 0.6, 0.7 against N, at I = 3e-3.

    activegran sweep scripts/sweeps/size.toml runs/size                 # N = 250, 500, 2000
    activegran sweep scripts/sweeps/quasistatic.toml runs/quasistatic   # N = 1000 (its I = 3e-3)
    python scripts/size_study.py runs/size runs/quasistatic -o media/size_study

For each N, ``A_t`` is where ``mu(A)`` at I = 3e-3 extrapolates to zero over its falling part
(:class:`activegran.analysis.rigidity.RigidityTransition`, the rule of ``activegran analyze``,
applied to mu at this one I rather than to the quasi-static mu_c), with the error of that line
fit.  That line depends on which points count as falling; ``A_half``, where mu first falls to
half its passive value (linear between the two activities around it, errors propagated from
the three mu), places the fall without a fit.  Points whose verdicts say not stationary or not
homogeneous are left out and listed (points without verdicts are kept).  With
``--keep-short-windows`` a point that is homogeneous and not stationary only because its window
is too short to test (no drift found: ``stationary_p`` at least the drift test's alpha) is kept
and listed as such.  Writes ``table.md``, ``a_t_vs_n.png`` and the points (``points.csv``) with
-o.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import tomllib
from pathlib import Path

import numpy as np

from activegran.analysis import selection
from activegran.analysis.readings import passes

INERTIAL_NUMBER = 0.003
SHOWN = (0.5, 0.6, 0.7)


def short_window_only(row: dict) -> bool:
    """Whether an index row fails stationarity only for a window too short to test
    (:func:`activegran.analysis.selection.short_window_only`)."""
    try:
        p = float(row.get("stationary_p") or "nan")
    except ValueError:
        return False
    return selection.short_window_only(float(passes(row.get("stationary", ""))), p)


def read(directory: Path, keep_short: bool = False) -> list[dict]:
    """The done points of a sweep directory at I = 3e-3, each with its N (from its run file's
    config: point ids hash the whole config, so they differ between code versions);
    ``keep_short``: a point not stationary only for a window too short to test is kept
    (:func:`short_window_only`; ``short_window`` says so)."""
    from activegran.io import read_config_text

    index = directory / "index.csv"
    if not index.is_file():
        print(f"size_study: {index} not found (no points there yet)", file=sys.stderr)
        return []
    out = []
    with index.open() as fh:
        for row in csv.DictReader(fh):
            if not math.isclose(float(row["inertial_number"]), INERTIAL_NUMBER):
                continue
            config = tomllib.loads(read_config_text(directory / row["file"]))
            short = keep_short and short_window_only(row)
            why = [f"not {v} ({row.get(f'{v}_note', '')})" for v in ("stationary", "homogeneous")
                   if not passes(row.get(v, "")) and not (v == "stationary" and short)]
            out.append(dict(particles=int(config["system"]["particles"]),
                            activity=float(row["activity"]),
                            mu=float(row["mu"]), mu_err=float(row["mu_err"]),
                            delta_z=float(row["delta_z"]), delta_z_err=float(row["delta_z_err"]),
                            strain=float(row["strain_averaged"]),
                            checked="stationary" in row and row["stationary"] != "",
                            short_window=short and not why,
                            left_out="; ".join(why)))
    return out


def transition(rows: list[dict]) -> dict:
    """{N: (RigidityTransition, rows sorted by A)}."""
    from activegran.analysis.rigidity import RigidityTransition

    out = {}
    for n in sorted({r["particles"] for r in rows}):
        mine = sorted((r for r in rows if r["particles"] == n), key=lambda r: r["activity"])
        rt = RigidityTransition().compute([r["activity"] for r in mine],
                                          [r["mu"] for r in mine], [r["mu_err"] for r in mine])
        out[n] = (rt, mine)
    return out


def half_point(mine: list[dict]) -> tuple[float, float]:
    """(A_half, error): the activity where mu, rows sorted by A, first falls below half its
    value at A = 0, linear between the two points around it; NaN where it does not."""
    passive = next((r for r in mine if r["activity"] == 0.0), None)
    if passive is None:
        return math.nan, math.nan
    half = 0.5 * passive["mu"]
    for r1, r2 in zip(mine, mine[1:]):
        if r1["mu"] >= half > r2["mu"]:
            da, dmu = r2["activity"] - r1["activity"], r1["mu"] - r2["mu"]
            a = r1["activity"] + (r1["mu"] - half) / dmu * da
            # dA/dmu1, dA/dmu2, dA/dmu(0) (half = mu(0)/2)
            grads = (da * (half - r2["mu"]) / dmu**2, da * (r1["mu"] - half) / dmu**2,
                     -0.5 * da / dmu)
            errs = (r1["mu_err"], r2["mu_err"], passive["mu_err"])
            return a, math.sqrt(sum((g * e) ** 2 for g, e in zip(grads, errs)))
    return math.nan, math.nan


def markdown(result: dict) -> str:
    lines = ["| N | A values (strain averaged) | A_t | A_half | "
             + " | ".join(f"mu at A = {a:g}" for a in SHOWN) + " |",
             "|---|---|---|---|" + "---|" * len(SHOWN)]
    for n, (rt, mine) in result.items():
        at = (f"{rt.a_t:.3f} ± {rt.a_t_err:.3f}" if np.isfinite(rt.a_t)
              else f"undetermined ({rt.reason})")
        a_half, a_half_err = half_point(mine)
        at += f" | {a_half:.3f} ± {a_half_err:.3f}" if np.isfinite(a_half) else " | not reached"
        mus = []
        for a in SHOWN:
            r = next((r for r in mine if math.isclose(r["activity"], a)), None)
            mus.append(f"{r['mu']:.4f} ± {r['mu_err']:.4f}" if r else "not run")
        acts = ", ".join(f"{r['activity']:g}" for r in mine)
        strain = min(r["strain"] for r in mine)
        lines.append(f"| {n} | {acts} ({strain:g}) | {at} | " + " | ".join(mus) + " |")
    return "\n".join(lines)


def figure(result: dict, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_mu, ax_at) = plt.subplots(1, 2, figsize=(9, 3.6))
    for k, (n, (rt, mine)) in enumerate(result.items()):
        a = [r["activity"] for r in mine]
        ax_mu.errorbar(a, [r["mu"] for r in mine], [r["mu_err"] for r in mine], marker="o",
                       ms=4, capsize=2, color=f"C{k}", label=f"N = {n}")
        first = k == 0
        if np.isfinite(rt.a_t):
            ax_at.errorbar([n], [rt.a_t], [rt.a_t_err], marker="s", capsize=3, color=f"C{k}",
                           label="A_t (mu extrapolated to 0)" if first else None)
        a_half, a_half_err = half_point(mine)
        if np.isfinite(a_half):
            ax_at.errorbar([n], [a_half], [a_half_err], marker="o", mfc="white", capsize=3,
                           color=f"C{k}", label="A_half (mu = mu(A = 0)/2)" if first else None)
    ax_mu.axhline(0, color="0.6", lw=0.8)
    ax_mu.set_xlabel("A")
    ax_mu.set_ylabel(f"mu at I = {INERTIAL_NUMBER:g}")
    ax_mu.legend(fontsize=8)
    ax_at.set_xscale("log")
    ax_at.set_xticks(list(result), [str(n) for n in result])
    ax_at.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    ax_at.set_xlim(min(result) / 1.5, max(result) * 1.5)
    ax_at.set_xlabel("N")
    ax_at.set_ylabel("activity of the transition")
    ax_at.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("size", type=Path, help="directory of scripts/sweeps/size.toml")
    p.add_argument("campaign", type=Path, nargs="?",
                   help="directory of scripts/sweeps/quasistatic.toml (its N = 1000)")
    p.add_argument("-o", "--output", type=Path, help="write table.md, a_t_vs_n.png, points.csv")
    p.add_argument("--keep-short-windows", action="store_true",
                   help="keep the homogeneous points that are not stationary only because the "
                        "window is too short to test (no drift found), and list them")
    args = p.parse_args(argv)
    rows = read(args.size, args.keep_short_windows)
    if args.campaign:
        rows += read(args.campaign, args.keep_short_windows)
    if not rows:
        raise SystemExit("size_study: no done points at I = 3e-3 yet")
    kept = [r for r in rows if not r["left_out"]]
    result = transition(kept)
    text = markdown(result)
    unchecked = sum(not r["checked"] for r in rows)
    notes = [f"{len(rows) - len(kept)} of {len(rows)} points left out (not steady and "
             f"homogeneous); {unchecked} without verdicts (run before them), kept"]
    notes += [f"* N = {r['particles']}, A = {r['activity']:g}: {r['left_out']}"
              for r in rows if r["left_out"]]
    short = [r for r in rows if r["short_window"]]
    if short:
        notes += [f"{len(short)} kept whose window is too short to test stationarity (no drift "
                  "found): " + ", ".join(f"N = {r['particles']}, A = {r['activity']:g}"
                                         for r in short)]
    text += "\n\n" + "\n".join(notes)
    print(text)
    if args.output:
        args.output.mkdir(parents=True, exist_ok=True)
        (args.output / "table.md").write_text(text + "\n")
        figure(result, args.output / "a_t_vs_n.png")
        with (args.output / "points.csv").open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(sorted(rows, key=lambda r: (r["particles"], r["activity"])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
