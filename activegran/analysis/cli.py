"""``activegran analyze DIR``: the SPEC 7 report of a sweep directory (its index.csv).

The sweep (:mod:`activegran.sweep`) writes ``DIR/index.csv``; this command reads it
and writes the fits, figures and ``report.md`` (:func:`activegran.analysis.analyze`).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_analyze_parser(subparsers) -> argparse.ArgumentParser:
    """``activegran analyze DIR [-o REPORT_DIR]``."""
    p = subparsers.add_parser("analyze", help="fit the rheology of a sweep (SPEC 7) into a report",
                              description="Read DIR/index.csv and write fits, figures and "
                                          "report.md (SPEC section 7).")
    p.add_argument("directory", help="sweep directory (holding index.csv) or the CSV itself")
    p.add_argument("-o", "--output", help="report directory (default: DIR/report)")
    return p


def analyze_main(args) -> int:
    """Write the report of the sweep the parsed arguments name; a missing index: SweepError."""
    from activegran.sweep import SweepError  # here: the sweep package imports this module lazily

    source = Path(args.directory)
    folder = source.parent if source.suffix.lower() == ".csv" else source
    csv_path = source if source.suffix.lower() == ".csv" else source / "index.csv"
    if csv_path.is_dir():
        raise SweepError(f"{csv_path} is a directory, not the sweep index: give DIR or DIR/index.csv")
    if not csv_path.is_file():
        raise SweepError(f"{csv_path} does not exist (run activegran sweep first)")
    out = Path(args.output) if args.output else folder / "report"
    from activegran.analysis import analyze

    rep = analyze(source, out)
    print(f"activegran analyze: {len(rep.files)} files in {rep.out_dir} "
          f"(see {Path(rep.out_dir) / 'report.md'})")
    return 0


__all__ = ["add_analyze_parser", "analyze_main"]
