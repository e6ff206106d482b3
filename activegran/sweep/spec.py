"""The sweep file: its ``[sweep]`` options, ``[base]``, ``[grid]`` and ``[[points]]``.

:func:`load` / :func:`from_dict` turn a sweep file (format in :mod:`activegran.sweep`)
into a :class:`Sweep` of :class:`Point` (each with its id and effective config);
:func:`resolve_options` puts the command line's values on top of ``[sweep]``.
Every problem is a one-line :class:`SweepError`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import math
import tomllib
from dataclasses import dataclass, field

from .. import config as cfgmod
from ..config import Config, ConfigError
from .executors import SlurmOptions

EXECUTORS = ("local", "slurm")
ORDERS = ("costliest", "cheapest")   # [sweep] order: which groups start first
DEFAULT_BATCH = 8
MAX_POINTS = 100_000  # points of one sweep file, counted before any is made
MAX_WORKERS = 4096    # workers, threads (as engine.threads)
SLURM_INT_MAX = 2**31 - 1


class SweepError(ConfigError):
    """A sweep file, directory or option is not acceptable (one-line message)."""


@dataclass(frozen=True)
class SweepOptions:
    """``[sweep]``: how the points are run."""

    executor: str = "local"
    workers: int = 0
    threads: int = 0
    batch: int = DEFAULT_BATCH
    order: str = "costliest"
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


def physics_text(cfg: Config, model_version: int | None = None) -> str:
    """What a point's id names: ``model_version = <V>`` (``config.MODEL_VERSION`` unless
    given) then, sorted, one ``section.key = value`` line per key whose value differs from
    its default.  A key at its default adds nothing, so a key that a later activegran adds
    at its default leaves the text (and the id) as it was."""
    version = cfgmod.MODEL_VERSION if model_version is None else int(model_version)
    lines = []
    for sec in cfgmod.SECTIONS:
        body = getattr(cfg, sec)
        for f in dataclasses.fields(body):
            value = getattr(body, f.name)
            if value != f.default:
                lines.append(f"{sec}.{f.name} = {cfgmod._toml_value(value)}")
    return "\n".join([f"model_version = {version}", *sorted(lines)]) + "\n"


def config_digest(cfg: Config, model_version: int | None = None) -> str:
    """The first 12 hex digits of the sha256 of :func:`physics_text`: the end of a point's id."""
    return hashlib.sha256(physics_text(cfg, model_version).encode()).hexdigest()[:12]


def point_id(cfg: Config, model_version: int | None = None) -> str:
    """``I<I>_A<A>_<config_digest>``: stable, readable, unique (module docstring of
    :mod:`activegran.sweep`)."""
    digest = config_digest(cfg, model_version)
    return f"I{cfg.flow.inertial_number:g}_A{cfg.flow.activity:g}_{digest}"


def stored_point_id(toml: str, model_version: int) -> str | None:
    """The id of the point a stored config TOML text (a run file's ``/parameters/config``, a
    checkpoint's configs) describes under this activegran's defaults, for the model version
    that wrote it; None when this activegran cannot read it."""
    try:
        cfg = cfgmod.from_dict(tomllib.loads(toml))
    except (ValueError, TypeError):   # TOMLDecodeError, ConfigError (a key since removed)
        return None
    return point_id(cfg, model_version)


def id_digest(pid: str) -> str:
    """The :func:`config_digest` a point id ends with."""
    return pid.rsplit("_", 1)[-1]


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
    known = {"executor", "workers", "threads", "batch", "order", "slurm"}
    for key in body:
        if key not in known:
            raise SweepError(f"unknown option sweep.{key}: allowed {', '.join(sorted(known))}")
    executor = body.get("executor", "local")
    if executor not in EXECUTORS:
        raise SweepError(f"sweep.executor must be one of {', '.join(EXECUTORS)}; got {executor!r}")
    order = body.get("order", "costliest")
    if order not in ORDERS:
        raise SweepError(f"sweep.order must be one of {', '.join(ORDERS)}; got {cfgmod.show(order)}")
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
        order=order,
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
    """Read a sweep file (format in the docstring of :mod:`activegran.sweep`)."""
    data = cfgmod.read_toml(path, "sweep file", SweepError)
    return from_dict(data, overrides, source=str(path))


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
