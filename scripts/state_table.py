"""The states of long runs: banded share, first band, and the averages of each state apart.

    activegran sweep scripts/sweeps/steady_homogeneous.toml runs/steady
    python scripts/state_table.py runs/steady -o media/steady_homogeneous [--keep-earlier]
    python scripts/state_table.py runs/steady --upto 42     # each run's first strain of 42
    python scripts/state_table.py runs/transition --since 12   # each run from strain 12 on
    python scripts/state_table.py runs/steady runs/transition   # several sweeps, one table
    python scripts/state_table.py runs/quasistatic2 --earlier media/quasistatic_report/index.csv
                             # beside each run the values an earlier sweep's index has for it

Reads every finished run file ``DIR/points/*.h5`` (:func:`activegran.analysis.states.
sweep_states`) and writes ``points.csv``, ``table.md`` and ``states.png`` (the states over
(A, N) at I = 1e-2) into the -o folder; prints the table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from activegran.analysis import states


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("directory", nargs="+",
                   help="sweep directory (its points/*.h5 are read); several: one table")
    p.add_argument("-o", "--output", help="folder for points.csv, table.md, states.png")
    p.add_argument("-I", "--inertial-number", type=float, default=0.01,
                   help="inertial number of the figure (default 0.01)")
    p.add_argument("--keep-earlier", action="store_true",
                   help="keep the rows of the -o folder's points.csv whose run files DIR does "
                        "not hold (runs of an earlier session whose files are gone); a run in "
                        "DIR replaces its earlier row")
    p.add_argument("--upto", type=float, metavar="STRAIN",
                   help="read each run up to this strain only: the states a run that long "
                        "would have had (the same trajectory), e.g. a campaign's shorter window")
    p.add_argument("--since", type=float, metavar="STRAIN",
                   help="read each run from this strain on (a longer transient)")
    p.add_argument("--earlier", metavar="INDEX.csv",
                   help="an earlier sweep's index of the same settings (and N): its mu, phi, "
                        "delta_Z at each run's I, A and seed in a column of their own")
    args = p.parse_args(argv)
    if args.earlier and not Path(args.earlier).is_file():
        print(f"state_table: --earlier {args.earlier} not found: give an index.csv",
              file=sys.stderr)
        return 2
    if args.since is not None and not args.since >= 0:
        print(f"state_table: --since must be a strain >= 0, got {args.since}", file=sys.stderr)
        return 2
    rows, skipped = [], []
    for directory in args.directory:
        if not Path(directory, "points").is_dir():
            print(f"state_table: {directory} has no points/ folder: give a sweep directory",
                  file=sys.stderr)
            return 1
        found, missed = states.sweep_states(directory, args.upto, args.since)
        rows, skipped = rows + found, skipped + missed
    rows.sort(key=states.row_order)
    earlier = Path(args.output or "", "points.csv")
    if args.keep_earlier and args.output and earlier.is_file():
        have = {r["file"] for r in rows}
        kept = [r for r in states.read_csv(earlier) if r["file"] not in have]
        print(f"state_table: kept {len(kept)} earlier row(s) of {earlier}", file=sys.stderr)
        rows = sorted(rows + kept, key=states.row_order)
    if args.earlier:
        found, has_n = states.attach_earlier(rows, args.earlier)
        print(f"state_table: {found} of {len(rows)} run(s) found in {args.earlier}"
              + ("" if has_n else " (matched on I, A and seed: it has no N column)"),
              file=sys.stderr)
    table = states.markdown(rows)
    print(table, end="")
    for s in skipped:
        print(f"state_table: skipped {s}", file=sys.stderr)
    if args.output:
        out = Path(args.output)
        out.mkdir(parents=True, exist_ok=True)
        states.write_csv(rows, out / "points.csv")
        (out / "table.md").write_text(table)
        if rows:
            states.plot_states(rows, out / "states.png", args.inertial_number)
    return 0


if __name__ == "__main__":
    sys.exit(main())
