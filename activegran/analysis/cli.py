"""``activegran analyze DIR``: the rheology report (docs/model.md 7) of a sweep directory.

The sweep (:mod:`activegran.sweep`) writes ``DIR/index.csv``; this command reads it
and writes the fits, figures and ``report.md`` (:func:`activegran.analysis.analyze`).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path


class AnalyzeError(ValueError):
    """The sweep directory or index to analyse is not there (one-line message)."""


def add_analyze_parser(subparsers) -> argparse.ArgumentParser:
    """``activegran analyze DIR [DIR ...] [-o REPORT_DIR]``."""
    p = subparsers.add_parser("analyze", help="fit the rheology of a sweep into a report",
                              description="Read DIR/index.csv and write fits, figures and "
                                          "report.md (docs/model.md section 7); several "
                                          "sweeps are read as one index.")
    p.add_argument("directory", nargs="+",
                   help="sweep directory (holding index.csv) or the CSV itself; several: "
                        "their points together (a point in two of them is an error)")
    p.add_argument("-o", "--output", help="report directory (default: DIR/report; with "
                                          "several sweeps, required)")
    p.add_argument("--leave-out", action="append", default=[], metavar="POINT_ID",
                   help="leave this point out of the fits, listed with the reason 'left out on "
                        "request' (e.g. a point run again, with its verdicts, in another sweep); "
                        "repeat for several")
    p.add_argument("--homogeneous-only", action="store_true",
                   help="average each point over its homogeneous samples only (its run file: "
                        "the banded episodes left out), with the strain kept (strain_kept)")
    p.add_argument("--since", type=float, metavar="STRAIN",
                   help="average each point from this strain on (its run file: a longer "
                        "transient, e.g. for a point whose verdict says its first part drifts); "
                        "noted as averaged_since")
    p.add_argument("--keep-short-windows", action="store_true",
                   help="keep in the fits a homogeneous point that is not stationary only "
                        "because its window was too short to test (no drift found), listed "
                        "under 'Points kept with a short window'")
    return p


def analyze_main(args) -> int:
    """Write the report of the sweep(s) the parsed arguments name; a missing index:
    :class:`AnalyzeError` (a ValueError: the CLI prints it in one line)."""
    sources = [args.directory] if isinstance(args.directory, str) else list(args.directory)
    since = getattr(args, "since", None)
    if since is not None and not 0 <= since < math.inf:
        raise AnalyzeError(f"--since must be a strain >= 0, got {since}")
    if len(sources) > 1 and not args.output:
        raise AnalyzeError("several sweeps need the report's directory: add -o REPORT_DIR")
    csv_paths = []
    for source in map(Path, sources):
        folder = source.parent if source.suffix.lower() == ".csv" else source
        csv_path = source if source.suffix.lower() == ".csv" else source / "index.csv"
        if csv_path.is_dir():
            raise AnalyzeError(f"{csv_path} is a directory, not the sweep index: give DIR or "
                               "DIR/index.csv")
        if not csv_path.is_file():
            raise AnalyzeError(f"{csv_path} does not exist (run activegran sweep first)")
        _files_not_in_use(csv_path, folder)
        csv_paths.append(csv_path)
    out = Path(args.output) if args.output else csv_paths[0].parent / "report"
    from activegran.analysis import analyze

    rep = analyze(csv_paths[0] if len(csv_paths) == 1 else csv_paths, out,
                  homogeneous=getattr(args, "homogeneous_only", False),
                  leave=tuple(getattr(args, "leave_out", ())),
                  since=since,
                  keep_short_windows=getattr(args, "keep_short_windows", False))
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
