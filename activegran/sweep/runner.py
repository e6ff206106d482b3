"""The driver: :func:`run` runs every point of a sweep not yet done in a directory."""

from __future__ import annotations

import contextlib
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..runfile import IN_USE
from .executors import LocalExecutor, SlurmExecutor
from .groups import plan_groups, uneven_note, workers_and_threads
from .index import _set_aside, index_row, inspect_run_file, write_index
from .locks import _drop, _held_after_wait, _in_use, _lock, _take, group_checkpoint
from .spec import Point, Sweep, SweepError, SweepOptions, id_digest, stored_point_id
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
    adopted: dict[str, str] = field(default_factory=dict)  # earlier names -> this version's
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
        report.adopted, resumable = _adopt(points_dir, sweep.points, busy, held)
        if report.adopted:
            names = [f"{a} -> {b}" for a, b in report.adopted.items()]
            note = (f"adopted {len(names)} file(s) named by earlier point ids ("
                    f"{', '.join(names[:2])}{', ...' if len(names) > 2 else ''}): their configs "
                    "are points of this sweep, kept and resumed under this activegran's ids")
            report.notes.append(note)
            out.say(note)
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
            if why.startswith(IN_USE):   # another process has it open: not ours to move
                report.in_use[p.id] = f"{final} {why}"
                out.say(f"IN USE {p.id}: {final} {why}; not run here")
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
                            held, resumable)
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
    the ids of all its points) are kept: another sweep file's, or another activegran's
    that :func:`_adopt` did not take (:func:`_foreign`).  Returns their names."""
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
        if _foreign(stale, digests):
            foreign.append(stale.name)
        else:
            stale.unlink(missing_ok=True)
    for lock in sorted(points_dir.glob("group-*.lock")):
        if lock.name not in keep:
            fd = _take(lock, "", 0.0)    # free: its holder is gone (held now: not stale)
            if fd is not None:
                _drop(lock, fd)
    return foreign


def _foreign(path: Path, digests: set[str]) -> bool:
    """Whether a leftover is not this sweep's (``digests``: of its point ids), so kept: a
    partial run file whose name is none of its points; a readable group checkpoint none of
    whose configs is one of its points as this activegran writes it (another sweep file's,
    or another activegran's with other keys that :func:`_adopt` did not take).  Temporary
    files and damaged checkpoints are not (removed)."""
    from .. import config as cfgmod
    from ..checkpoint import stored_configs

    if path.name.endswith((".h5.part", ".h5.part.new")):
        return id_digest(path.name.split(".h5.part")[0]) not in digests
    if path.suffix != ".ckpt":
        return False
    texts = stored_configs(path)
    if not texts:
        return False
    for text in texts:
        pid = stored_point_id(text, cfgmod.MODEL_VERSION)
        if pid is not None and id_digest(pid) in digests and _written_here(text):
            return False
    return True


def _written_here(text: str) -> bool:
    """A config TOML text exactly as this activegran writes it (the same keys)."""
    import tomllib

    from .. import config as cfgmod

    try:
        return cfgmod.from_dict(tomllib.loads(text)).to_toml() == text
    except ValueError:
        return False


def _run_file_point(path: Path) -> str | None:
    """The id (this activegran's) of the point a run file or partial one holds: its stored
    config and model version (:func:`~activegran.sweep.index.stored_config`); None when it
    cannot be read (damaged, open for writing) or its config is not readable here."""
    from ..io import open_run
    from .index import stored_config

    try:
        with open_run(path) as f:
            text, version = stored_config(f)
    except Exception:  # noqa: BLE001 - h5py raises many kinds on damaged files
        return None
    return stored_point_id(text, version)


def _adopt(points_dir: Path, points, busy=(), held=None) -> tuple[dict[str, str], list[list[str]]]:
    """Files named by other point ids (an activegran of before the ids named the physics
    alone, module docstring) whose stored configs are points of this sweep: renamed to
    this activegran's names, so that they are never redone nor removed.

    Run files ``<id>.h5``: the point of their config and model version
    (:func:`_run_file_point`).  Group checkpoints: the points of their configs (model
    version 1: they record none, and only those written before the ids named the physics
    need adopting), taken with the partial files ``<id>.h5.part`` of those points (found
    the same way) when every point has one, under an earlier name only, and none is done:
    the group resumes from it.
    Left alone: the files of groups a live process holds (``busy``: their point ids;
    ``held``: their locks), files open for writing, unreadable ones, partial files no
    checkpoint resumes, and any whose new name is taken.  Returns ``{old name: new name}``
    and the point ids of each checkpoint taken (groups to run as they were)."""
    from ..checkpoint import stored_configs

    planned = {p.id for p in points}
    renamed: dict[str, str] = {}
    parts: dict[str, Path] = {}
    for path in sorted(points_dir.iterdir()):
        suffix = next((x for x in (".h5", ".h5.part") if path.name.endswith(x)), None)
        stem = path.name[: -len(suffix)] if suffix else None
        if stem is None or stem in planned or stem in busy:
            continue
        new = _run_file_point(path)
        if new not in planned:
            continue
        if suffix == ".h5.part":
            parts.setdefault(new, path)
        elif not (points_dir / f"{new}.h5").exists():
            os.replace(path, points_dir / f"{new}.h5")
            renamed[path.name] = f"{new}.h5"
    held_ckpts = {lock.with_suffix(".ckpt").name for lock in (held or {})}
    groups = []
    for ckpt in sorted(points_dir.glob("group-*.ckpt")):
        ids = [stored_point_id(text, 1) for text in stored_configs(ckpt) or ()]
        if (ckpt.name in held_ckpts or not ids or not set(ids) <= planned
                or len(set(ids)) < len(ids)):
            continue
        target = group_checkpoint(points_dir, ids)
        part = {pid: points_dir / f"{pid}.h5.part" for pid in ids}
        if (target.exists() or any((points_dir / f"{pid}.h5").exists() for pid in ids)
                or not all(pid in parts and not part[pid].exists() for pid in ids)):
            continue
        for pid in ids:
            os.replace(parts[pid], part[pid])
            renamed[parts[pid].name] = part[pid].name
        os.replace(ckpt, target)
        renamed[ckpt.name] = target.name
        groups.append(ids)
    return renamed, groups


def _checkpointed(points_dir: Path, todo: set[str], held=None) -> list[list[str]]:
    """The point ids of each group checkpoint under its own name, of points still to do,
    with all their partial files, that no live process holds: groups to resume."""
    from .. import config as cfgmod
    from ..checkpoint import stored_configs

    held_ckpts = {lock.with_suffix(".ckpt").name for lock in (held or {})}
    groups = []
    for ckpt in sorted(points_dir.glob("group-*.ckpt")):
        if ckpt.name in held_ckpts:
            continue
        ids = [stored_point_id(text, cfgmod.MODEL_VERSION) for text in stored_configs(ckpt) or ()]
        if (ids and None not in ids and len(set(ids)) == len(ids) and set(ids) <= todo
                and group_checkpoint(points_dir, ids) == ckpt
                and all((points_dir / f"{pid}.h5.part").exists() for pid in ids)):
            groups.append(ids)
    return groups


def checkpoint_progress(points_dir: Path) -> dict[str, dict]:
    """How far each point of the group checkpoints in ``points_dir`` got (a group running, or
    stopped and resumable): ``{point id: {"strain": its strain, None before the shear,
    "prep_done": preparation steps, "saved": the checkpoint's mtime, "checkpoint": its
    name}}``.  Unreadable checkpoints, and configs this activegran cannot read, are skipped."""
    from .. import config as cfgmod
    from ..checkpoint import peek, stored_configs

    progress = {}
    for ckpt in sorted(Path(points_dir).glob("group-*.ckpt")):
        host, texts = peek(ckpt), stored_configs(ckpt)
        if host is None or not texts or len(host.get("strain", ())) != len(texts):
            continue
        saved = ckpt.stat().st_mtime
        for text, strain in zip(texts, host["strain"]):
            pid = stored_point_id(text, cfgmod.MODEL_VERSION)
            if pid is not None:
                progress[pid] = dict(strain=float(strain) if host["started"] else None,
                                     prep_done=int(host["prep_done"]), saved=saved,
                                     checkpoint=ckpt.name)
    return progress


def _make_executor(opts: SweepOptions, directory: Path, workers: int):
    if opts.executor == "slurm":
        return SlurmExecutor(directory / "slurm", opts.slurm, job_name=f"ag-{directory.name}")
    return LocalExecutor(workers)


def _run_points(todo, points_dir, opts, rows, report, index, progress, out: _Output,
                held=None, resumable=()):
    directory = points_dir.parent
    workers, threads = workers_and_threads(opts)
    by_id = {p.id: p for p in todo}
    # checkpointed groups continue as they were: those adopted from earlier names, and those
    # an earlier run of the sweep left, whatever batch and workers plan now (planned anew, a
    # group split or joined would start again and its partial work be removed)
    kept, taken = [], set()
    for ids in [*resumable, *_checkpointed(points_dir, set(by_id), held)]:
        if set(ids) <= set(by_id) and not set(ids) & taken:
            kept.append([by_id[pid] for pid in ids])
            taken |= set(ids)
    groups = kept + plan_groups([p for p in todo if p.id not in taken], opts.batch, workers,
                                opts.order)
    foreign = _clear_stale(points_dir, groups, held, {*rows, *(p.id for p in todo)})
    if foreign:
        note = (f"kept {len(foreign)} partial file(s) or checkpoint(s) of points not in this "
                f"sweep ({', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''}): "
                "another sweep file's, or written by an activegran whose configs had other "
                "keys and that could not be adopted; resume them with that file or version, "
                "or delete them")
        report.notes.append(note)
        out.say(note)
    uneven = uneven_note(groups, threads)
    if uneven:
        report.notes.append(uneven)
        out.say(f"note: {uneven}")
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
