"""The cost of a point and the groups of points advanced together as one batched Simulation."""

from __future__ import annotations

import math

from .. import config as cfgmod
from ..config import SHARED_KEYS, SHARED_SECTIONS, Config
from .executors import cpu_count
from .spec import DEFAULT_BATCH, Point, Sweep

DEFAULT_RATE = 1.5e7  # particle-steps/s of a sweep group of N = 1000 on 2 cores (docs/performance.md)
COMPILE_S = 15.0     # Taichi compile + start-up per group [s], for estimates


def shear_steps(cfg: Config) -> int:
    """Steps of the shear phase: run.strain / (gamma_dot dt) (what Simulation runs)."""
    from ..units import derive

    d = derive(cfg)
    return int(math.ceil(cfg.run.strain / (d.shear_rate * d.time_step)))


def preparation_steps(cfg: Config) -> int:
    from ..units import derive

    return int(math.ceil(cfg.preparation.duration / derive(cfg).time_step))


def particle_steps(cfg: Config) -> int:
    """The work of one point: N * (preparation + shear steps)."""
    return cfg.system.particles * (preparation_steps(cfg) + shear_steps(cfg))


def _shared(cfg: Config) -> tuple:
    flat = {f"{s}.{k}": v for s, body in cfgmod.to_dict(cfg).items() for k, v in body.items()}
    return tuple((k, v) for k, v in flat.items()
                 if k in SHARED_KEYS or k.split(".")[0] in SHARED_SECTIONS)


def plan_groups(points, batch: int = DEFAULT_BATCH, workers: int = 1,
                order: str = "costliest") -> list[list[Point]]:
    """Groups of points to advance together, largest work first (``order = "cheapest"``:
    smallest first).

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
    sign = 1 if order == "cheapest" else -1
    groups.sort(key=lambda g: (sign * cost(g), g[0].id))
    return groups


def workers_and_threads(opts) -> tuple[int, int]:
    """How many groups run at once and the Taichi threads of each, from the sweep options: a
    Slurm array's parallelism and ``cpus_per_task``; locally ``workers`` (0: one a core) and
    the cores shared among them (``threads`` overrides either)."""
    if opts.executor == "slurm":
        return max(1, opts.slurm.array_parallelism), opts.threads or opts.slurm.cpus_per_task
    cores = cpu_count()
    workers = opts.workers or cores
    return workers, opts.threads or max(1, cores // workers)


def uneven_note(groups, threads: int) -> str | None:
    """A note on the groups whose systems the threads cannot share evenly, or None.  A group of
    at least as many systems as threads runs ``engine.parallel = "systems"`` on the CPU (each
    thread steps whole systems), so ``n`` systems on ``t`` threads take the time of
    ``ceil(n / t)`` systems a thread: a group with ``n % t`` left over has room for
    ``t - n % t`` more points at no cost in wall time."""
    odd = [g for g in groups if threads > 1 and len(g) > threads and len(g) % threads]
    if not odd:
        return None
    sizes = ", ".join(str(n) for n in sorted({len(g) for g in odd}))
    room = sorted({threads - len(g) % threads for g in odd})
    return (f"{len(odd)} group(s) of {sizes} point(s) on {threads} threads: each thread steps "
            f"whole systems, so such a group takes as long as if it held "
            f"{' or '.join(str(r) for r in room)} more point(s) (a batch that is a multiple of "
            f"{threads}, or more points, uses the threads fully)")


def done_fraction(cfg: Config, strain: float | None, prep_done: int = 0) -> float:
    """The fraction of a point's work (:func:`particle_steps`) behind it: ``prep_done``
    preparation steps, or with ``strain`` (the shear begun) the whole preparation and that
    strain of ``run.strain``."""
    prep, shear = preparation_steps(cfg), shear_steps(cfg)
    steps = (prep + shear * min(max(strain, 0.0) / cfg.run.strain, 1.0) if strain is not None
             else min(prep_done, prep))
    return steps / (prep + shear)


def estimate(sweep: Sweep, rate: float = DEFAULT_RATE, workers: int | None = None,
             done=None, fixed=()) -> dict:
    """Work and a wall-clock guess: particle-steps / rate + compile time per group / workers.
    ``done``: ``{point id: fraction of its work already done}`` (a checkpoint's), left out;
    ``fixed``: groups that run as they are (checkpointed ones resume whole), the other
    points planned into groups as a run would."""
    done = done or {}
    work = sum(particle_steps(p.config) * (1.0 - done.get(p.id, 0.0)) for p in sweep.points)
    w = workers or sweep.options.workers or cpu_count()
    taken = {p.id for g in fixed for p in g}
    groups = [list(g) for g in fixed] + plan_groups(
        [p for p in sweep.points if p.id not in taken], sweep.options.batch, w)
    seconds = work / rate + COMPILE_S * len(groups) / w
    return dict(points=len(sweep.points), groups=len(groups), particle_steps=work,
                seconds=seconds, plan=groups)
