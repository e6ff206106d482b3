"""``activegran analyze DIR``: the rheology report (docs/model.md 7) of a sweep directory.

The sweep (:mod:`activegran.sweep`) writes ``DIR/index.csv``; this command reads it
and writes the fits, figures and ``report.md`` (:func:`activegran.analysis.analyze`).
"""

from __future__ import annotations

import argparse
from pathlib import Path


class AnalyzeError(ValueError):
    """The sweep directory or index to analyse is not there (one-line message)."""


def add_analyze_parser(subparsers) -> argparse.ArgumentParser:
    """``activegran analyze DIR [-o REPORT_DIR]``."""
    p = subparsers.add_parser("analyze", help="fit the rheology of a sweep into a report",
                              description="Read DIR/index.csv and write fits, figures and "
                                          "report.md (docs/model.md section 7).")
    p.add_argument("directory", help="sweep directory (holding index.csv) or the CSV itself")
    p.add_argument("-o", "--output", help="report directory (default: DIR/report)")
    p.add_argument("--homogeneous-only", action="store_true",
                   help="average each point over its homogeneous samples only (its run file: "
                        "the banded episodes left out), with the strain kept (strain_kept)")
    return p


def analyze_main(args) -> int:
    """Write the report of the sweep the parsed arguments name; a missing index:
    :class:`AnalyzeError` (a ValueError: the CLI prints it in one line)."""
    source = Path(args.directory)
    folder = source.parent if source.suffix.lower() == ".csv" else source
    csv_path = source if source.suffix.lower() == ".csv" else source / "index.csv"
    if csv_path.is_dir():
        raise AnalyzeError(f"{csv_path} is a directory, not the sweep index: give DIR or DIR/index.csv")
    if not csv_path.is_file():
        raise AnalyzeError(f"{csv_path} does not exist (run activegran sweep first)")
    out = Path(args.output) if args.output else folder / "report"
    _files_not_in_use(csv_path, folder)
    from activegran.analysis import analyze

    rep = analyze(source, out, homogeneous=getattr(args, "homogeneous_only", False))
    print(f"activegran analyze: {len(rep.files)} files in {rep.out_dir} "
          f"(see {Path(rep.out_dir) / 'report.md'})")
    return 0


def _files_not_in_use(csv_path: Path, folder: Path):
    """Raise :class:`~activegran.runfile.RunFileInUse` (exit code 3) for the first run file of
    the index that another process has open for writing; the report would read it half
    written.  Files that are missing or damaged are the report's to name."""
    import csv

    from activegran.io import RunFileError, RunFileInUse, open_run

    try:
        with open(csv_path, newline="") as fh:
            names = [row.get("file") for row in csv.DictReader(fh)]
    except (OSError, UnicodeDecodeError, csv.Error):
        return   # the report names what is wrong with the index
    for name in names:
        path = folder / name if name else None
        if path is None or not path.is_file():
            continue
        try:
            open_run(path).close()
        except RunFileInUse:
            raise
        except RunFileError:
            continue


__all__ = ["AnalyzeError", "add_analyze_parser", "analyze_main"]
