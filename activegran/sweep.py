"""Sweeps over ``(I, A)``: one run file per point, resumable, batched, local or on Slurm.

``activegran sweep SWEEP.toml DIR`` (or ``python -m activegran.sweep SWEEP.toml DIR``)
runs every point of the sweep file that ``DIR`` does not hold yet and keeps
``DIR/index.csv`` (one row per finished point) up to date; ``activegran analyze DIR``
turns that index into the SPEC 7 report.

Sweep file (TOML)::

    [sweep]                       # how to run (every key optional; CLI flags override)
    executor = "local"            # "local" (worker processes here) or "slurm" (job array)
    workers = 0                   # local worker processes (0: one per core)
    threads = 0                   # Taichi CPU threads per group (0: cores / workers locally,
                                  #   cpus_per_task on Slurm)
    batch = 8                     # most points advanced together as ONE Simulation
    [sweep.slurm]                 # sbatch resources of each array task (submitit)
    partition = ""                # "" = the cluster default
    time_min = 60                 # wall-clock limit per task [minutes]
    cpus_per_task = 1
    array_parallelism = 256       # most tasks running at once
    mem_gb = 0                    # 0 = cluster default
    gpus_per_node = 0             # with base engine.arch = "cuda"
    account = ""
    qos = ""
    setup = []                    # shell lines run before each task ("module load ...")

    [base]                        # config of every point: "section.key" = value, or
    "system.particles" = 500      #   sub-tables such as [base.run]
    [base.run]
    strain = 20.0

    [grid]                        # cartesian product of value lists ("section.key" = [...]);
    "flow.inertial_number" = [0.01, 0.1]
    "flow.activity" = [0.0, 0.5]  # any key may be swept, e.g. "system.seed" = [1, 2, 3]

    [[points]]                    # extra single points (overrides on top of [base])
    "flow.inertial_number" = 0.3
    "flow.activity" = 1.0

``[[grid]]`` (an array of tables) gives a union of products, each with its own
keys (e.g. a longer ``run.strain`` at larger ``I``).  Every point's config is
``config.from_dict`` of ``[base]`` plus its own values, so every problem is a
one-line :class:`~activegran.config.ConfigError`.  Identical points count once.
Seeds come from the config (``system.seed``, default 1, the same packing for
every point unless the sweep varies it).

A point's id is ``I<I>_A<A>_<hash>``, the hash being the first 12 hex digits of
the sha256 of its full effective config TOML (``Config.to_toml``): changing any
value (or a new config key in a later activegran) makes a new point; nothing is
ever overwritten.  Its run file is ``DIR/points/<id>.h5``, written as
``<id>.h5.part`` and renamed when the run finished and checked out.  A point is
done when its file opens, has status ``complete``, holds the config its name
says and a summary with every index column finite.  Anything else found under
that name (truncated, garbage, killed mid-write) is reported by name, moved aside
to ``<id>.h5.corrupt-<n>`` and redone; a run that fails is kept as
``<id>.h5.failed-<n>``.  Re-running the command resumes: finished points are
never redone.

One sweep at a time: ``DIR/.sweep.lock`` is held (an exclusive ``flock``) by the
sweep process (with Slurm, the submitting one) and says who holds it
(``pid=<pid> host=<host> since=<UTC time>``); a second sweep on ``DIR`` stops with
one line naming the holder.  The flock goes with its process however it ends, so a
lock file found free but not empty is a killed sweep's: taken over, with a note.
Every running group holds ``points/group-<hash>.lock`` the same way (its pid, host
and points): a point that a live process's group holds (the worker of a killed
sweep that has not ended yet, a Slurm task of one) is reported "in use", is not
run, and its files are left alone (no ``.failed-<n>`` copy); so is one whose run
file another process has open for writing (HDF5 cannot lock it).  Local workers
end with the sweep process (see :mod:`activegran.executors`) within seconds: a
sweep first waits up to ``IN_USE_WAIT_S`` for groups held by processes of its host.

Batching (the default): points that agree on ``config.SHARED_KEYS`` /
``SHARED_SECTIONS`` and have the same number of shear steps (same ``I`` and
strain) are grouped, at most ``batch`` per group, into one batched Simulation
per task; groups are split further when one would hold more than its share of
the work, and the largest are started first.  ``DIR/index.csv`` has the columns
``point_id, seed``, ``activegran.analysis.REQUIRED_COLUMNS``, the other summary
scalars, ``dz_hist`` (a JSON list) and ``file``; it is rewritten atomically after
every finished group.  No Taichi in this process: the workers start it.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import errno
import hashlib
import io as _stdio
import itertools
import json
import math
import os
import socket
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import config as cfgmod
from .config import SHARED_KEYS, SHARED_SECTIONS, Config, ConfigError
from .executors import LocalExecutor, SlurmExecutor, SlurmOptions, cpu_count, one_line

EXECUTORS = ("local", "slurm")
DEFAULT_BATCH = 8
DEFAULT_RATE = 4e6   # particle-steps/s of this project's 2-core machine (batched), for estimates
COMPILE_S = 15.0     # Taichi compile + start-up per group [s], for estimates
HISTOGRAM = "dz_hist"
CHECKPOINT_EVERY = 300.0  # wall-clock seconds between checkpoints of a running group
MAX_POINTS = 100_000  # points of one sweep file, counted before any is made
MAX_WORKERS = 4096    # workers, threads (as engine.threads)
SLURM_INT_MAX = 2**31 - 1


class SweepError(ConfigError):
    """A sweep file, directory or option is not acceptable (one-line message)."""


# --------------------------------------------------------------------------- definition
@dataclass(frozen=True)
class SweepOptions:
    """``[sweep]``: how the points are run."""

    executor: str = "local"
    workers: int = 0
    threads: int = 0
    batch: int = DEFAULT_BATCH
    slurm: SlurmOptions = field(default_factory=SlurmOptions)


@dataclass(frozen=True)
class Point:
    """One ``(I, A, ...)`` point: its id, effective config and the values the sweep set."""

    id: str
    config: Config
    values: tuple  # ((dotted key, value), ...) set by [grid] / [[points]]

    @property
    def toml(self) -> str:
        return self.config.to_toml()

    @property
    def file_name(self) -> str:
        return f"{self.id}.h5"


@dataclass(frozen=True)
class Sweep:
    points: tuple[Point, ...]
    options: SweepOptions
    source: str = "sweep"


def point_id(cfg: Config) -> str:
    """``I<I>_A<A>_<first 12 hex of sha256(config TOML)>``: stable, readable, unique."""
    digest = hashlib.sha256(cfg.to_toml().encode()).hexdigest()[:12]
    return f"I{cfg.flow.inertial_number:g}_A{cfg.flow.activity:g}_{digest}"


def _flatten(table: dict, where: str) -> dict:
    """``{"run": {"strain": 1}, "flow.activity": 0}`` -> ``{"run.strain": 1, "flow.activity": 0}``."""
    out = {}
    for key, value in table.items():
        if isinstance(value, dict):
            if "." in key:
                raise SweepError(f"{where}: {key!r} is both a dotted key and a table")
            for sub, v in value.items():
                if isinstance(v, dict):
                    raise SweepError(f"{where}: {key}.{sub} is nested too deep (use section.key)")
                out[f"{key}.{sub}"] = v
        elif "." not in key:
            raise SweepError(f"{where}: key {key!r} must be section.key (or a [section] table)")
        else:
            out[key] = value
    return out


def _int_option(body: dict, key: str, where: str, lo: int, default: int, hi: int = MAX_WORKERS) -> int:
    v = body.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise SweepError(f"{where}.{key} must be an integer in [{lo}, {hi}], got {cfgmod.show(v)}")
    return v


def _options(body: dict) -> SweepOptions:
    if not isinstance(body, dict):
        raise SweepError("[sweep] must be a table")
    known = {"executor", "workers", "threads", "batch", "slurm"}
    for key in body:
        if key not in known:
            raise SweepError(f"unknown option sweep.{key}: allowed {', '.join(sorted(known))}")
    executor = body.get("executor", "local")
    if executor not in EXECUTORS:
        raise SweepError(f"sweep.executor must be one of {', '.join(EXECUTORS)}; got {executor!r}")
    slurm_body = body.get("slurm", {})
    if not isinstance(slurm_body, dict):
        raise SweepError("[sweep.slurm] must be a table")
    fields = {f.name: f for f in dataclasses.fields(SlurmOptions)}
    slurm = {}
    for key, v in slurm_body.items():
        if key not in fields:
            raise SweepError(f"unknown option sweep.slurm.{key}: allowed {', '.join(sorted(fields))}")
        default = fields[key].default
        if isinstance(default, str):  # one printable line (it goes into an sbatch header)
            ok = isinstance(v, str) and v.isprintable()
        elif isinstance(default, tuple):
            ok = isinstance(v, list) and all(isinstance(x, str) and x.isprintable() for x in v)
            v = tuple(v) if ok else v
        elif isinstance(default, int):
            ok = isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= SLURM_INT_MAX
        else:
            ok = (isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v < math.inf
                  and (not isinstance(v, int) or v <= SLURM_INT_MAX))
        if not ok:
            kind = "list of strings" if isinstance(default, tuple) else type(default).__name__
            raise SweepError(f"sweep.slurm.{key} = {cfgmod.show(v)} is not a valid {kind}")
        slurm[key] = v
    opts = SweepOptions(
        executor=executor,
        workers=_int_option(body, "workers", "sweep", 0, 0),
        threads=_int_option(body, "threads", "sweep", 0, 0),
        batch=_int_option(body, "batch", "sweep", 1, DEFAULT_BATCH, MAX_POINTS),
        slurm=SlurmOptions(**slurm),
    )
    if opts.slurm.time_min < 1 or opts.slurm.cpus_per_task < 1 or opts.slurm.array_parallelism < 1:
        raise SweepError("sweep.slurm.time_min, cpus_per_task and array_parallelism must be >= 1")
    return opts


def _grid_points(grid: dict, where: str, already: int = 0) -> list[dict]:
    """The points of one [grid] table, counted (with ``already`` others) before any is made."""
    flat = _flatten(grid, where)
    for key, values in flat.items():
        if not isinstance(values, list) or not values:
            raise SweepError(f"{where}: {key!r} must be a non-empty list of values, got "
                             f"{cfgmod.show(values)}")
    keys = list(flat)
    size = math.prod(len(flat[k]) for k in keys)
    if size + already > MAX_POINTS:
        raise SweepError(f"{where}: {size:.3g} points bring the sweep above {MAX_POINTS} points: "
                         "split it into several sweep files")
    return [dict(zip(keys, combo)) for combo in itertools.product(*(flat[k] for k in keys))]


def _check_samples(cfg: Config, label: str):
    r = cfg.run
    samples = (r.strain - r.transient_strain) / r.observable_interval
    if samples < r.error_blocks:
        raise SweepError(
            f"point {label}: (run.strain - run.transient_strain) / run.observable_interval = "
            f"{samples:.3g} samples is below run.error_blocks = {r.error_blocks}: the error bars "
            f"would be NaN and the point would never count as done")


def from_dict(data: dict, overrides: dict | list | None = None, source: str = "sweep") -> Sweep:
    """A :class:`Sweep` from the parsed TOML; ``overrides`` (dotted dict or ``k=v`` list) go on [base]."""
    if not isinstance(data, dict):
        raise SweepError(f"{source}: a sweep file is a TOML table")
    known = {"sweep", "base", "grid", "points"}
    for key in data:
        if key not in known:
            raise SweepError(f"{source}: unknown table [{key}]: allowed {', '.join(sorted(known))}")
    options = _options(data.get("sweep", {}))
    base_table = data.get("base", {})
    if not isinstance(base_table, dict):
        raise SweepError(f"{source}: [base] must be a table")
    base = _flatten(base_table, "[base]")
    if isinstance(overrides, (list, tuple)):
        overrides = dict(cfgmod.parse_override(o) for o in overrides)
    base.update(overrides or {})
    cfgmod.from_dict({}, base)  # one clear error for a bad [base] before any point
    grids = data.get("grid", [])
    grids = [grids] if isinstance(grids, dict) else grids
    if not isinstance(grids, list) or not all(isinstance(g, dict) for g in grids):
        raise SweepError(f"{source}: [grid] must be a table or an array of tables [[grid]]")
    extra = data.get("points", [])
    if not isinstance(extra, list) or not all(isinstance(p, dict) for p in extra):
        raise SweepError(f"{source}: points must be an array of tables [[points]]")
    if len(extra) > MAX_POINTS:
        raise SweepError(f"{source}: {len(extra)} [[points]], more than the {MAX_POINTS} one sweep "
                         "file may hold: split it into several sweeps")
    combos: list[dict] = []
    for n, grid in enumerate(grids):
        combos += _grid_points(grid, f"[grid] #{n + 1}" if len(grids) > 1 else "[grid]",
                               len(extra) + len(combos))
    combos += [_flatten(p, f"[[points]] #{n + 1}") for n, p in enumerate(extra)]
    if not combos:
        raise SweepError(f"{source}: no points: add a [grid] or [[points]]")
    points: dict[str, Point] = {}
    for values in combos:
        label = ", ".join(f"{k}={cfgmod.show(v)}" for k, v in values.items())
        try:
            cfg = cfgmod.from_dict({}, {**base, **values})
        except ConfigError as exc:
            raise SweepError(f"point ({label}): {exc}") from None
        _check_samples(cfg, f"({label})")
        pid = point_id(cfg)
        points.setdefault(pid, Point(pid, cfg, tuple(values.items())))
    ordered = sorted(points.values(), key=lambda p: (p.config.flow.inertial_number,
                                                     p.config.flow.activity,
                                                     p.config.system.seed, p.id))
    return Sweep(tuple(ordered), options, source)


def load(path, overrides: dict | list | None = None) -> Sweep:
    """Read a sweep file (format in the module docstring)."""
    data = cfgmod.read_toml(path, "sweep file", SweepError)
    return from_dict(data, overrides, source=str(path))


# --------------------------------------------------------------------------- cost and groups
def shear_steps(cfg: Config) -> int:
    """Steps of the shear phase: run.strain / (gamma_dot dt) (what Simulation runs)."""
    from .units import derive

    d = derive(cfg)
    return int(math.ceil(cfg.run.strain / (d.shear_rate * d.time_step)))


def preparation_steps(cfg: Config) -> int:
    from .units import derive

    return int(math.ceil(cfg.preparation.duration / derive(cfg).time_step))


def particle_steps(cfg: Config) -> int:
    """The work of one point: N * (preparation + shear steps)."""
    return cfg.system.particles * (preparation_steps(cfg) + shear_steps(cfg))


def _shared(cfg: Config) -> tuple:
    flat = {f"{s}.{k}": v for s, body in cfgmod.to_dict(cfg).items() for k, v in body.items()}
    return tuple((k, v) for k, v in flat.items()
                 if k in SHARED_KEYS or k.split(".")[0] in SHARED_SECTIONS)


def plan_groups(points, batch: int = DEFAULT_BATCH, workers: int = 1) -> list[list[Point]]:
    """Groups of points to advance together, largest work first.

    Points may share a group when they agree on the shared keys; only points with
    the same number of shear steps (same I and strain) are put together, so that
    they finish together.  A bucket of ``n`` points becomes ``ceil(n / batch)``
    near-equal groups; then the costliest group is halved while it holds more
    than ``1 / workers`` of the total work (so that every worker has some).
    """
    buckets: dict[tuple, list[Point]] = {}
    for p in points:
        buckets.setdefault((_shared(p.config), shear_steps(p.config)), []).append(p)
    groups: list[list[Point]] = []
    for members in buckets.values():
        members.sort(key=lambda p: (p.config.flow.activity, p.config.system.seed, p.id))
        n = int(math.ceil(len(members) / batch))
        size = int(math.ceil(len(members) / n))
        groups += [members[k:k + size] for k in range(0, len(members), size)]

    def cost(g):
        return sum(particle_steps(p.config) for p in g)

    total = sum(cost(g) for g in groups)
    share = total / max(1, workers)
    while groups:
        groups.sort(key=cost, reverse=True)
        g = groups[0]
        if len(g) < 2 or cost(g) <= share * 1.0001:
            break
        half = (len(g) + 1) // 2
        groups[0:1] = [g[:half], g[half:]]
    groups.sort(key=lambda g: (-cost(g), g[0].id))
    return groups


# --------------------------------------------------------------------------- run files
def _required_columns() -> tuple[str, ...]:
    from .analysis.report import REQUIRED_COLUMNS

    return tuple(REQUIRED_COLUMNS)


def inspect_run_file(path, expected_toml: str | None = None) -> tuple[dict | None, str | None]:
    """``(summary, None)`` when ``path`` is a finished point, else ``(None, why not)``."""
    from .io import RunFileError, open_run

    try:
        with open_run(path) as f:
            status = f.attrs.get("status", "unknown")
            status = status.decode() if isinstance(status, bytes) else str(status)
            if status != "complete":
                return None, f"has status {status!r}, not 'complete' (killed or failed run)"
            if expected_toml is not None:
                text = f["parameters/config"][()]
                text = text.decode() if isinstance(text, bytes) else str(text)
                if text != expected_toml:
                    return None, "holds another config than its name says"
            if "summary" not in f:
                return None, "has no summary"
            summary = {k: f["summary"][k][()] for k in f["summary"]}
    except RunFileError as exc:
        return None, one_line(str(exc)).replace(f"{path} ", "", 1)
    except Exception as exc:  # noqa: BLE001 - h5py raises many kinds on damaged files
        return None, f"is unreadable ({one_line(exc)})"
    wanted = (*_required_columns(), HISTOGRAM)
    missing = [k for k in wanted if k not in summary]
    if missing:
        return None, f"has a summary without {', '.join(missing)}"
    from .analysis.report import MAY_BE_UNDETERMINED

    bad = []
    for k in (k for k in wanted if k not in MAY_BE_UNDETERMINED):
        try:
            if not np.all(np.isfinite(np.asarray(summary[k], dtype=float))):
                bad.append(k)
        except (TypeError, ValueError):
            bad.append(k)
    if bad:
        return None, f"has non-finite {', '.join(bad)} in its summary"
    return summary, None


def _set_aside(path: Path, tag: str, name: str | None = None) -> Path:
    """Rename ``path`` to ``<name>.<tag>-<n>`` (name: path's own) with the first free n."""
    name = name or path.name
    for n in itertools.count(1):
        target = path.with_name(f"{name}.{tag}-{n}")
        if not target.exists():
            os.replace(path, target)
            return target
    raise AssertionError  # pragma: no cover


def group_checkpoint(points_dir, point_ids) -> Path:
    """The checkpoint file of the group made of exactly these points."""
    digest = hashlib.sha256("\n".join(sorted(point_ids)).encode()).hexdigest()[:12]
    return Path(points_dir) / f"group-{digest}.ckpt"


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
    from .simulation import Simulation, SimulationError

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


# --------------------------------------------------------------------------- index
def index_row(point: Point, summary: dict) -> dict:
    """One index.csv row: ids, seed, every scalar of the summary, dz_hist as JSON."""
    row = {"point_id": point.id, "seed": point.config.system.seed}
    for k in sorted(summary):
        v = np.asarray(summary[k])
        if k == HISTOGRAM:
            continue
        if v.ndim == 0 and v.dtype.kind in "fiub":
            row[k] = v.item()
    hist = np.asarray(summary[HISTOGRAM]).ravel()
    row[HISTOGRAM] = json.dumps(hist.astype(int).tolist() if hist.dtype.kind in "iub"
                                else hist.astype(float).tolist())
    row["file"] = f"points/{point.file_name}"
    return row


def _cell(v) -> str:
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_index(path, rows: list[dict]):
    """Write rows atomically (``index.csv.tmp`` then rename), fixed column order."""
    path = Path(path)
    required = _required_columns()
    rest = sorted({k for r in rows for k in r} - set(required)
                  - {"point_id", "seed", HISTOGRAM, "file"})
    columns = ["point_id", "seed", *required, *rest, HISTOGRAM, "file"]
    rows = sorted(rows, key=lambda r: (r["inertial_number"], r["activity"], r["seed"],
                                       r["point_id"]))
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            w.writerow([_cell(r.get(c, "")) for c in columns])
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


# --------------------------------------------------------------------------- running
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


# --------------------------------------------------------------------------- locks
LOCK_NAME = ".sweep.lock"
CLAIM_WAIT_S = 2.0   # a group lock is retried this long (another process may be probing it)
IN_USE_WAIT_S = 15.0  # a sweep waits this long for groups other processes here still run


def _holder_line() -> str:
    """Who holds a lock: ``pid=<pid> host=<host> since=<UTC time>``."""
    since = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return f"pid={os.getpid()} host={socket.gethostname()} since={since}"


def _parse_holder(text: str) -> dict:
    holder = {}
    for token in text.split():
        key, sep, value = token.partition("=")
        if sep:
            holder[key] = value
        elif token.isdigit() and "pid" not in holder:   # an older lock file: its pid alone
            holder["pid"] = token
    return holder


def _describe(holder: dict) -> str:
    if not holder.get("pid"):
        return "a process that has not written its pid yet"
    text = f"pid {holder['pid']}"
    if holder.get("host"):
        text += f" on {holder['host']}"
    if holder.get("since"):
        text += f" since {holder['since']}"
    return text


def _busy(exc: OSError) -> bool:
    return exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES)


def _read_fd(fd: int) -> str:
    return os.pread(fd, max(os.fstat(fd).st_size, 1), 0).decode(errors="replace")


@contextlib.contextmanager
def _lock(directory: Path):
    """Hold ``DIR/.sweep.lock`` (an exclusive flock) for one sweep; yields a note or None.

    The file says who holds it (``pid=... host=... since=...``) and is emptied when
    the sweep ends; the flock goes with the holder's process however it ends, so a
    lock found free but not empty is a killed sweep's: taken over, with a note.
    """
    import fcntl

    path = directory / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise SweepError(f"cannot open the sweep lock {path}: {exc.strerror}") from None
    held = False
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if not _busy(exc):
                raise SweepError(f"cannot lock {path}: {exc.strerror} (a file system without "
                                 "flock?): put the sweep directory on one that has it") from None
            holder = _describe(_parse_holder(_read_fd(fd)))
            raise SweepError(f"{directory} is held by another sweep ({holder}; lock {path}): "
                             "wait for it to end, or stop it") from None
        held = True
        previous = _read_fd(fd).strip()
        note = None
        if previous:
            note = (f"note: took over {path} from a sweep that is gone "
                    f"({_describe(_parse_holder(previous))})")
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{_holder_line()}\n".encode(), 0)
        yield note
    finally:
        if held:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
        os.close(fd)


def group_lock(points_dir, point_ids) -> Path:
    """The lock file of the group made of exactly these points (held while it runs)."""
    return group_checkpoint(points_dir, point_ids).with_suffix(".lock")


def _take(path: Path, content: str, wait: float) -> int | None:
    """An exclusive flock on ``path`` (created if need be) that now holds ``content``:
    its fd, or None when another process holds it still after ``wait`` seconds."""
    import fcntl

    deadline = time.monotonic() + wait
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if not _busy(exc):
                raise
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.05)
            continue
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if not same:   # removed (as stale) between our open and our flock: again
            os.close(fd)
            continue
        os.ftruncate(fd, 0)
        os.pwrite(fd, content.encode(), 0)
        return fd


def _drop(path: Path, fd: int):
    """Remove a lock file we hold, then let it go (whoever opened it meanwhile sees it gone)."""
    try:
        path.unlink(missing_ok=True)
    finally:
        os.close(fd)


def held_groups(points_dir, skip=()) -> dict[Path, dict]:
    """The group locks in ``points_dir`` that a live process holds: ``{path: holder}``,
    holder being ``{"pid", "host", "since", "points"}`` (points: a comma-separated list)."""
    import fcntl

    held = {}
    for path in sorted(Path(points_dir).glob("group-*.lock")):
        if path in skip:
            continue
        try:
            fd = os.open(path, os.O_RDONLY)
        except FileNotFoundError:
            continue
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except OSError as exc:
                if not _busy(exc):
                    raise
                held[path] = _parse_holder(_read_fd(fd))
        finally:
            os.close(fd)   # and with it our shared lock, if we got one
    return held


def points_in_use(points_dir, skip=()) -> dict[str, dict]:
    """``{point_id: holder}`` of the points that another process's group is running."""
    return {pid: holder for holder in held_groups(points_dir, skip).values()
            for pid in holder.get("points", "").split(",") if pid}


def _held_after_wait(points_dir: Path, out) -> dict[Path, dict]:
    """:func:`held_groups`, after waiting up to ``IN_USE_WAIT_S`` for those held by
    processes of this host (the workers of a sweep killed just now end within seconds)."""
    held = held_groups(points_dir)
    here = socket.gethostname()
    local = [h for h in held.values() if h.get("host") == here]
    if local:
        pids = ", ".join(sorted({h.get("pid", "?") for h in local}))
        out.say(f"waiting up to {IN_USE_WAIT_S:.0f} s for {len(local)} group(s) that other "
                f"processes of this host still run (pid {pids}; a killed sweep's workers end)")
        deadline = time.monotonic() + IN_USE_WAIT_S
        while time.monotonic() < deadline:
            time.sleep(0.25)
            held = held_groups(points_dir)
            if not any(h.get("host") == here for h in held.values()):
                break
    return held


def _in_use(pid: str, holder: dict) -> dict:
    return dict(id=pid, ok=False, in_use=True, seconds=0.0,
                message=f"in use: another process is writing it ({_describe(holder)})")


def _summary_text(s: dict) -> str:
    return (f"mu={float(s['mu']):.4f} phi={float(s['phi']):.4f} "
            f"dZ={float(s['delta_z']):+.3f}")


def resolve_options(options: SweepOptions, executor=None, workers=None, threads=None, batch=None,
                    **slurm) -> SweepOptions:
    """Options of the file with CLI values (not None) on top."""
    changes = {k: v for k, v in dict(executor=executor, workers=workers, threads=threads,
                                     batch=batch).items() if v is not None}
    if "executor" in changes and changes["executor"] not in EXECUTORS:
        raise SweepError(f"executor must be one of {', '.join(EXECUTORS)}; got {executor!r}")
    for key in ("workers", "threads"):
        if key in changes and changes[key] < 0:
            raise SweepError(f"--{key} must be >= 0, got {changes[key]}")
    if "batch" in changes and changes["batch"] < 1:
        raise SweepError(f"--batch must be >= 1, got {changes['batch']}")
    slurm = {k: v for k, v in slurm.items() if v is not None}
    if slurm:
        changes["slurm"] = dataclasses.replace(options.slurm, **slurm)
    return dataclasses.replace(options, **changes)


def run(sweep: Sweep, directory, *, options: SweepOptions | None = None, progress: bool = True,
        log=None) -> SweepReport:
    """Run every point of ``sweep`` not yet done in ``directory``; see the module docstring.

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


def _clear_stale(points_dir: Path, groups, held=None):
    """A killed sweep's leftovers: partial files and checkpoints of groups planned again
    with the same points are kept (the group continues from its checkpoint), the rest
    removed (their points are redone).  The files of groups another process holds
    (``held``: :func:`held_groups`) are left alone; free group locks are removed."""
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
    for stale in sorted([*points_dir.glob("*.h5.part"), *points_dir.glob("group-*.ckpt"),
                         *points_dir.glob("*.tmp"), *points_dir.glob("*.new")]):
        if stale.name not in keep:
            stale.unlink(missing_ok=True)
    for lock in sorted(points_dir.glob("group-*.lock")):
        if lock.name not in keep:
            fd = _take(lock, "", 0.0)    # free: its holder is gone (held now: not stale)
            if fd is not None:
                _drop(lock, fd)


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
    groups = plan_groups(todo, opts.batch, workers)
    _clear_stale(points_dir, groups, held)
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


def estimate(sweep: Sweep, rate: float = DEFAULT_RATE, workers: int | None = None) -> dict:
    """Work and a wall-clock guess: particle-steps / rate + compile time per group / workers."""
    work = sum(particle_steps(p.config) for p in sweep.points)
    w = workers or sweep.options.workers or cpu_count()
    groups = plan_groups(sweep.points, sweep.options.batch, w)
    seconds = work / rate + COMPILE_S * len(groups) / w
    return dict(points=len(sweep.points), groups=len(groups), particle_steps=work,
                seconds=seconds)


# --------------------------------------------------------------------------- CLI
def _add_sweep_arguments(p: argparse.ArgumentParser):
    p.add_argument("sweep_file", help="sweep definition (TOML: [sweep], [base], [grid], [[points]])")
    p.add_argument("directory", help="sweep directory: points/<id>.h5 and index.csv")
    p.add_argument("--executor", choices=EXECUTORS, help="where groups run (default: the file's)")
    p.add_argument("--workers", type=int, help="local worker processes (0: one per core)")
    p.add_argument("--threads", type=int, help="Taichi CPU threads per group (0: automatic)")
    p.add_argument("--batch", type=int, help="most points per batched Simulation")
    p.add_argument("--partition", help="slurm partition")
    p.add_argument("--time-min", type=int, help="slurm time limit per task [minutes]")
    p.add_argument("--cpus-per-task", type=int, help="slurm CPUs (= threads) per task")
    p.add_argument("--array-parallelism", type=int, help="slurm array tasks running at once")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a [base] config key of every point (repeatable)")
    p.add_argument("--dry-run", action="store_true",
                   help="list the points, which are done, and the estimated cost; run nothing")
    p.add_argument("--rate", type=float, default=DEFAULT_RATE,
                   help="particle-steps/s assumed by --dry-run's estimate")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no per-point lines")


def add_sweep_parser(subparsers) -> argparse.ArgumentParser:
    """``activegran sweep SWEEP_FILE DIR [options]``."""
    p = subparsers.add_parser("sweep", help="run a resumable (I, A) sweep into a directory",
                              description="Run every point of a sweep file not yet done in DIR "
                                          "(resumable; local processes or a Slurm job array).")
    _add_sweep_arguments(p)
    return p


def _dry_run(sweep: Sweep, directory: Path, opts: SweepOptions, rate: float) -> int:
    points_dir = directory / "points"
    busy = points_in_use(points_dir) if points_dir.is_dir() else {}
    done = 0
    for p in sweep.points:
        final = points_dir / p.file_name
        state = "todo"
        if final.exists():
            _, why = inspect_run_file(final, p.toml)
            state = "done" if why is None else f"damaged ({why})"
        elif p.id in busy:
            state = f"in use ({_describe(busy[p.id])})"
        done += state == "done"
        cfg = p.config
        print(f"{p.id}  I={cfg.flow.inertial_number:g} A={cfg.flow.activity:g} "
              f"seed={cfg.system.seed} N={cfg.system.particles} strain={cfg.run.strain:g} "
              f"steps={shear_steps(cfg)}  {state}")
    workers = (opts.slurm.array_parallelism if opts.executor == "slurm"
               else opts.workers or cpu_count())
    est = estimate(dataclasses.replace(sweep, options=opts), rate, workers)
    print(f"{len(sweep.points)} points ({done} done) in {est['groups']} group(s); "
          f"{est['particle_steps']:.3g} particle-steps, about {est['seconds'] / 3600:.2f} h "
          f"at {rate:.3g} particle-steps/s")
    return 0


def _check_arguments(args):
    """The numeric flags of ``activegran sweep`` in range (one-line SweepError otherwise)."""
    for flag, v, lo, hi in (("--workers", args.workers, 0, MAX_WORKERS),
                            ("--threads", args.threads, 0, MAX_WORKERS),
                            ("--batch", args.batch, 1, MAX_POINTS),
                            ("--time-min", args.time_min, 1, SLURM_INT_MAX),
                            ("--cpus-per-task", args.cpus_per_task, 1, SLURM_INT_MAX),
                            ("--array-parallelism", args.array_parallelism, 1, SLURM_INT_MAX)):
        if v is not None and not lo <= v <= hi:
            raise SweepError(f"{flag} must be an integer in [{lo}, {hi}], got {v}")
    if args.partition is not None and not args.partition.isprintable():
        raise SweepError(f"--partition {args.partition!r} must be one printable line")
    if not 0 < args.rate < math.inf:
        raise SweepError(f"--rate must be a positive number of particle-steps/s, got {args.rate}")


def sweep_main(args) -> int:
    """Run the sweep the parsed arguments describe; 0 when every point is done, 1 if some failed."""
    _check_arguments(args)
    sweep = load(args.sweep_file, args.set)
    opts = resolve_options(sweep.options, executor=args.executor, workers=args.workers,
                           threads=args.threads, batch=args.batch, partition=args.partition,
                           time_min=args.time_min, cpus_per_task=args.cpus_per_task,
                           array_parallelism=args.array_parallelism)
    directory = Path(args.directory)
    if directory.exists() and not directory.is_dir():
        raise SweepError(f"{directory} exists and is not a directory")
    if args.dry_run:
        return _dry_run(sweep, directory, opts, args.rate)
    quiet = args.quiet
    report = run(sweep, directory, options=opts, progress=not quiet,
                 log=(lambda msg: None) if quiet else None)
    if quiet:
        for name in report.set_aside:
            print(f"activegran: damaged point file {name} set aside and redone", file=sys.stderr)
        for note in report.notes:
            print(f"activegran: {note}", file=sys.stderr)
        for pid, msg in report.failed.items():
            print(f"activegran: point {pid} failed: {msg}", file=sys.stderr)
        for pid, msg in report.in_use.items():
            print(f"activegran: point {pid} not run: {msg}", file=sys.stderr)
    print(report.line())
    return 0 if report.ok else 1


def main(argv=None) -> int:
    """``python -m activegran.sweep SWEEP_FILE DIR [options]`` (the same as ``activegran sweep``)."""
    p = argparse.ArgumentParser(prog="python -m activegran.sweep",
                                description="Run a resumable (I, A) sweep into a directory.")
    _add_sweep_arguments(p)
    args = p.parse_args(argv)
    try:
        return sweep_main(args)
    except ValueError as exc:
        print(f"activegran: {one_line(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("activegran: interrupted; run the same command again to resume", file=sys.stderr)
        return 130


def __getattr__(name):
    """``add_analyze_parser`` and ``analyze_main`` live in :mod:`activegran.analysis.cli`
    (imported on first use: it imports the analysis, with scipy)."""
    if name in ("add_analyze_parser", "analyze_main"):
        from .analysis import cli

        return getattr(cli, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
