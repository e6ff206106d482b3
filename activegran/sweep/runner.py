"""The driver: :func:`run` runs every point of a sweep not yet done in a directory."""

from __future__ import annotations

import contextlib
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .executors import LocalExecutor, SlurmExecutor, cpu_count
from .groups import plan_groups
from .index import _set_aside, index_row, inspect_run_file, write_index
from .locks import _drop, _held_after_wait, _in_use, _lock, _take, group_checkpoint
from .spec import Point, Sweep, SweepError, SweepOptions, config_digest, id_digest
from .worker import run_group


@dataclass
class SweepReport:
    """What :func:`run` found and did."""

    directory: Path
    points: int
    already_done: int = 0
    completed: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    in_use: dict[str, str] = field(default_factory=dict)   # another process is running them
    set_aside: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)         # e.g. a stale lock taken over
    seconds: float = 0.0

    @property
    def done(self) -> int:
        return self.already_done + len(self.completed)

    @property
    def ok(self) -> bool:
        return self.done == self.points

    def line(self) -> str:
        s = (f"sweep {self.directory}: {self.done}/{self.points} points done "
             f"({len(self.completed)} new, {self.already_done} already there")
        if self.failed:
            s += f", {len(self.failed)} failed"
        if self.in_use:
            s += (f", {len(self.in_use)} in use by another process (not run here: run again "
                  "once it has ended)")
        if self.set_aside:
            s += f", {len(self.set_aside)} damaged file(s) set aside and redone"
        return s + f") in {self.seconds:.1f} s; index {self.directory / 'index.csv'}"


def _summary_text(s: dict) -> str:
    return (f"mu={float(s['mu']):.4f} phi={float(s['phi']):.4f} "
            f"dZ={float(s['delta_z']):+.3f}")


@contextlib.contextmanager
def _terminate_as_interrupt():
    """SIGTERM (kill, scancel of a driver job) ends the sweep like Ctrl-C: workers stopped."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run(sweep: Sweep, directory, *, options: SweepOptions | None = None, progress: bool = True,
        log=None) -> SweepReport:
    """Run every point of ``sweep`` not yet done in ``directory``; see :mod:`activegran.sweep`.

    options: the sweep's own when None.  progress: a tqdm bar over the points.
    log(msg): where the one-line messages go (default: stderr, above the bar).
    """
    opts = options or sweep.options
    directory = Path(directory)
    points_dir = directory / "points"
    try:
        points_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"cannot create {points_dir}: {exc.strerror}") from None
    t0 = time.perf_counter()
    report = SweepReport(directory, len(sweep.points))
    out = _Output(log)
    with _lock(directory) as note:
        if note:
            report.notes.append(note)
            out.say(note)
        held = _held_after_wait(points_dir, out)   # a killed sweep's groups still running
        busy = {pid: h for h in held.values() for pid in h.get("points", "").split(",") if pid}
        rows: dict[str, dict] = {}
        todo: list[Point] = []
        for p in sweep.points:
            final = points_dir / p.file_name
            if not final.exists():
                if p.id in busy:
                    r = _in_use(p.id, busy[p.id])
                    report.in_use[p.id] = r["message"]
                    out.say(f"IN USE {p.id}: {r['message']}; not run here")
                else:
                    todo.append(p)
                continue
            summary, why = inspect_run_file(final, p.toml)
            if why is None:
                rows[p.id] = index_row(p, summary)
                continue
            moved = _set_aside(final, "corrupt")
            report.set_aside.append(str(final))
            out.say(f"point {p.id}: {final} {why}; moved aside to {moved.name}, redoing it")
            todo.append(p)
        report.already_done = len(rows)
        index = directory / "index.csv"
        write_index(index, list(rows.values()))
        if todo:
            with _terminate_as_interrupt():
                _run_points(todo, points_dir, opts, rows, report, index, progress, out,
                            held)
    report.seconds = time.perf_counter() - t0
    return report


class _Output:
    """One-line messages: to ``log`` if given, else above the progress bar, else stderr."""

    def __init__(self, log=None):
        self.log = log
        self.bar = None

    def say(self, msg: str):
        if self.log is not None:
            self.log(msg)
        elif self.bar is not None:
            self.bar.write(msg, file=sys.stderr)
        else:
            print(msg, file=sys.stderr, flush=True)


def _clear_stale(points_dir: Path, groups, held=None, ours=()) -> list[str]:
    """A killed sweep's leftovers: partial files and checkpoints of groups planned again
    with the same points are kept (the group continues from its checkpoint), those of this
    sweep's other points removed (their points are redone).  The files of groups another
    process holds (``held``: :func:`held_groups`) are left alone; free group locks are
    removed.  Partial files and checkpoints of points that are not this sweep's (``ours``:
    the ids of all its points) are kept: another sweep file's, or an activegran version's
    whose configs had other keys (a point's id hashes its whole config).  Returns their
    names."""
    keep = set()
    for g in groups:
        ckpt = group_checkpoint(points_dir, [p.id for p in g])
        if ckpt.exists():
            keep.add(ckpt.name)
            keep.update(f"{p.file_name}.part" for p in g)
    for lock, holder in (held or {}).items():
        keep.update({lock.name, lock.with_suffix(".ckpt").name})
        keep.update(f"{pid}.h5{ext}" for pid in holder.get("points", "").split(",") if pid
                    for ext in (".part", ".part.new"))
    digests = {id_digest(pid) for pid in ours}
    foreign = []
    for stale in sorted([*points_dir.glob("*.h5.part"), *points_dir.glob("group-*.ckpt"),
                         *points_dir.glob("*.tmp"), *points_dir.glob("*.new")]):
        if stale.name in keep:
            continue
        theirs = _point_digests(stale)
        if theirs and not theirs & digests:
            foreign.append(stale.name)
        else:
            stale.unlink(missing_ok=True)
    for lock in sorted(points_dir.glob("group-*.lock")):
        if lock.name not in keep:
            fd = _take(lock, "", 0.0)    # free: its holder is gone (held now: not stale)
            if fd is not None:
                _drop(lock, fd)
    return foreign


def _point_digests(path: Path) -> set[str]:
    """The config digests of the points a leftover file belongs to: from the name of a
    partial run file (``<id>.h5.part``), from the configs of a readable group checkpoint;
    empty for anything else (temporary files, damaged checkpoints)."""
    from ..checkpoint import stored_configs

    if path.name.endswith((".h5.part", ".h5.part.new")):
        return {id_digest(path.name.split(".h5.part")[0])}
    if path.suffix != ".ckpt":
        return set()
    return {config_digest(text) for text in stored_configs(path) or ()}


def _make_executor(opts: SweepOptions, directory: Path, workers: int):
    if opts.executor == "slurm":
        return SlurmExecutor(directory / "slurm", opts.slurm, job_name=f"ag-{directory.name}")
    return LocalExecutor(workers)


def _run_points(todo, points_dir, opts, rows, report, index, progress, out: _Output,
                held=None):
    directory = points_dir.parent
    if opts.executor == "slurm":
        workers = max(1, opts.slurm.array_parallelism)
        threads = opts.threads or opts.slurm.cpus_per_task
    else:
        cores = cpu_count()
        workers = opts.workers or cores
        threads = opts.threads or max(1, cores // workers)
    groups = plan_groups(todo, opts.batch, workers, opts.order)
    foreign = _clear_stale(points_dir, groups, held, {*rows, *(p.id for p in todo)})
    if foreign:
        note = (f"kept {len(foreign)} partial file(s) or checkpoint(s) of points not in this "
                f"sweep ({', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''}): "
                "another sweep file's, or written by an activegran whose configs had other "
                "keys (a point's id hashes its whole config); resume them with that file or "
                "version, or delete them")
        report.notes.append(note)
        out.say(note)
    by_id = {p.id: p for p in todo}
    tasks = [(str(points_dir), [(p.id, p.toml) for p in g], threads) for g in groups]
    executor = _make_executor(opts, directory, workers)
    left = len(todo)
    if progress:
        from tqdm import tqdm

        out.bar = tqdm(total=report.points, initial=report.already_done, unit="point",
                       desc=f"sweep ({opts.executor})", dynamic_ncols=True, file=sys.stderr)

    def postfix():
        if out.bar is not None:
            out.bar.set_postfix(todo=left, failed=len(report.failed), in_use=len(report.in_use))

    postfix()
    out.say(f"sweep {directory}: {len(todo)} point(s) to run in {len(groups)} group(s) "
            f"on {opts.executor} ({min(workers, len(groups))} at a time, {threads} thread(s) each)")
    try:
        for k, results, error in executor.run(run_group, tasks):
            if error is not None:
                results = [dict(id=p.id, ok=False, message=error, seconds=0.0) for p in groups[k]]
            for r in results:
                p = by_id[r["id"]]
                left -= 1
                summary = None
                if r["ok"]:
                    summary, why = inspect_run_file(points_dir / p.file_name, p.toml)
                    if why is not None:
                        r = dict(r, ok=False, message=f"its run file {why}")
                if r["ok"]:
                    rows[p.id] = index_row(p, summary)
                    report.completed.append(p.id)
                    out.say(f"done   {p.id}  {_summary_text(summary)}  ({r['seconds']:.0f} s)")
                    if out.bar is not None:
                        out.bar.update(1)
                elif r.get("in_use"):
                    report.in_use[p.id] = r["message"]
                    out.say(f"IN USE {p.id}: {r['message']}; not run here")
                else:
                    report.failed[p.id] = r["message"]
                    out.say(f"FAILED {p.id}: {r['message']}")
            write_index(index, list(rows.values()))
            postfix()
    finally:
        if out.bar is not None:
            out.bar.close()
            out.bar = None
