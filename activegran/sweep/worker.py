"""The worker: one group of points advanced as one batched Simulation, in its own process.

Runs in a spawned local process or a Slurm task; Taichi starts here, not in the
sweep's own process.
"""

from __future__ import annotations

import contextlib
import io as _stdio
import os
import time
import tomllib
from pathlib import Path

from .. import config as cfgmod
from ..errors import one_line
from .index import _set_aside, inspect_run_file
from .locks import (
    _drop,
    _holder_line,
    _in_use,
    _parse_holder,
    _take,
    group_checkpoint,
    group_lock,
    points_in_use,
)

CHECKPOINT_EVERY = 300.0  # wall-clock seconds between checkpoints of a running group
CLAIM_WAIT_S = 2.0   # a group lock is retried this long (another process may be probing it)


def run_group(points_dir: str, specs: list[tuple[str, str]], threads: int = 0) -> list[dict]:
    """Worker: advance ``specs`` (``[(point_id, config TOML), ...]``) as one batched Simulation.

    Runs in its own process (spawned locally, or a Slurm task) and starts Taichi there.
    Each file is written as ``<id>.h5.part`` and renamed to ``<id>.h5`` once checked.
    The group holds ``group-<hash>.lock`` (a flock naming its process and points) while
    it runs; a point that another live process's group holds is not touched and comes
    back ``in_use`` (as does one whose file another process has open for writing).
    The group checkpoints itself (``group-<hash>.ckpt``, every ``CHECKPOINT_EVERY`` s):
    a group killed and started again with the same points continues where it was.
    A point that fails numerically is stopped and reported while the others go on;
    if the whole batch fails otherwise, its points are retried one by one so that one
    bad point does not sink the others.
    Returns ``[{"id", "ok", "message", "seconds"}, ...]`` (``"in_use": True`` for those).
    """
    folder = Path(points_dir)
    folder.mkdir(parents=True, exist_ok=True)
    ids = [pid for pid, _ in specs]
    path = group_lock(folder, ids)
    fd = _take(path, f"{_holder_line()} points={','.join(ids)}\n", CLAIM_WAIT_S)
    if fd is None:   # the very same group is running elsewhere
        try:
            holder = _parse_holder(path.read_text(errors="replace"))
        except OSError:
            holder = {}
        return [_in_use(pid, holder) for pid in ids]
    try:
        # after taking ours (so that of two groups claiming a point, one sees the other)
        busy = {pid: h for pid, h in points_in_use(folder, skip={path}).items() if pid in ids}
        if not busy:
            return _run_held(folder, specs, threads)
    finally:
        _drop(path, fd)
    free = [spec for spec in specs if spec[0] not in busy]
    return ([_in_use(pid, busy[pid]) for pid in ids if pid in busy]
            + (run_group(points_dir, free, threads) if free else []))


def _locked_by_other(exc: BaseException) -> bool:
    """HDF5 could not lock a file: another process has it open for writing."""
    return "unable to lock file" in str(exc).lower()


def _run_held(folder: Path, specs: list[tuple[str, str]], threads: int) -> list[dict]:
    """:func:`run_group`'s work, its group lock held."""
    from ..simulation import Simulation, SimulationError

    finals = [folder / f"{pid}.h5" for pid, _ in specs]
    parts = [f.with_name(f.name + ".part") for f in finals]
    ckpt = group_checkpoint(folder, [pid for pid, _ in specs])
    t0 = time.perf_counter()
    sim = None
    try:
        with contextlib.redirect_stdout(_stdio.StringIO()):  # keep Taichi's banner out of logs
            if ckpt.exists() and all(p.exists() for p in parts):
                try:   # a damaged or stale checkpoint raises ValueError: start afresh
                    sim = Simulation.from_checkpoint(ckpt, threads=threads or None)
                    if [c.to_toml() for c in sim.configs] != [text for _, text in specs]:
                        sim = None
                except ValueError as exc:
                    if _locked_by_other(exc):
                        raise
                    sim = None
            if sim is None:
                ckpt.unlink(missing_ok=True)
                cfgs = [cfgmod.from_dict(tomllib.loads(text)) for _, text in specs]
                sim = Simulation(cfgs, threads=threads or None)
            summaries = sim.run(outputs=[str(p) for p in parts], checkpoint=ckpt,
                                checkpoint_every=CHECKPOINT_EVERY)
    except SimulationError:
        summaries = [None] * len(specs)      # every point failed: each says why below
    except Exception as exc:  # noqa: BLE001 - reported per point, never raised to the pool
        if _locked_by_other(exc):   # not ours to move or remove: the points are in use
            why = f"in use: another process has its run file open for writing ({one_line(exc)})"
            return [dict(id=pid, ok=False, in_use=True, seconds=0.0, message=why)
                    for pid, _ in specs]
        ckpt.unlink(missing_ok=True)
        if len(specs) > 1:
            return [r for spec in specs for r in _run_held(folder, [spec], threads)]
        for part, final in zip(parts, finals):
            if part.exists():
                _set_aside(part, "failed", final.name)
        return [dict(id=specs[0][0], ok=False, message=one_line(exc),
                     seconds=time.perf_counter() - t0)]
    ckpt.unlink(missing_ok=True)
    seconds = time.perf_counter() - t0
    results = []
    for b, ((pid, text), part, final) in enumerate(zip(specs, parts, finals)):
        why = None if summaries[b] is not None else (
            (sim.failures.get(b) if sim is not None else None) or "it failed without a reason")
        if why is None:
            _, why = inspect_run_file(part, text)
            why = None if why is None else f"its run file {why}"
        if why is None:
            os.replace(part, final)
            results.append(dict(id=pid, ok=True, message="", seconds=seconds))
        else:
            kept = _set_aside(part, "failed", final.name) if part.exists() else None
            where = f" (kept as {kept.name})" if kept else ""
            results.append(dict(id=pid, ok=False, message=f"{why}{where}", seconds=seconds))
    return results
