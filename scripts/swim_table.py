"""The windowed swim stress against the window: the convergence table and figure.

    activegran sweep scripts/sweeps/swim_windows.toml runs/swim
    python scripts/swim_table.py runs/swim -o media/swim_windows

Reads every finished run file ``DIR/points/*.h5`` with swim windows
(:func:`activegran.analysis.swim_windows.sweep_summaries`; those not steady and homogeneous
are left out, with the reason, unless --every-run), combines the seeds of each activity
window by window and writes ``table.md`` and ``swim_windows.png`` into the -o folder; prints the
table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from activegran.analysis import swim_windows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("directory", help="sweep directory (its points/*.h5 are read)")
    p.add_argument("-o", "--output", help="folder for table.md and swim_windows.png")
    p.add_argument("--every", type=int, default=2, help="table every EVERY-th window (2)")
    p.add_argument("--every-run", action="store_true",
                   help="also the runs whose verdicts say not stationary or not homogeneous "
                        "(left out by default, with the reason)")
    args = p.parse_args(argv)
    if not Path(args.directory, "points").is_dir():
        print(f"swim_table: {args.directory} has no points/ folder: give a sweep directory",
              file=sys.stderr)
        return 1
    summaries, skipped = swim_windows.sweep_summaries(args.directory, args.every_run)
    for line in skipped:
        print(f"swim_table: skipped {line}", file=sys.stderr)
    if not summaries:
        print(f"swim_table: no finished run with swim windows in {args.directory}",
              file=sys.stderr)
        return 1
    text = swim_windows.markdown(summaries, every=args.every)
    print(text)
    if args.output:
        out = Path(args.output)
        out.mkdir(parents=True, exist_ok=True)
        (out / "table.md").write_text(text)
        swim_windows.figure(summaries, out / "swim_windows.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
