"""Sweeps over ``(I, A)``: one run file per point, resumable, batched, local or on Slurm.

``activegran sweep SWEEP.toml DIR`` (or ``python -m activegran.sweep SWEEP.toml DIR``)
runs every point of the sweep file that ``DIR`` does not hold yet and keeps
``DIR/index.csv`` (one row per finished point) up to date; ``activegran analyze DIR``
turns that index into the docs/model.md 7 report.

Sweep file (TOML)::

    [sweep]                       # how to run (every key optional; CLI flags override)
    executor = "local"            # "local" (worker processes here) or "slurm" (job array)
    workers = 0                   # local worker processes (0: one per core)
    threads = 0                   # Taichi CPU threads per group (0: cores / workers locally,
                                  #   cpus_per_task on Slurm)
    batch = 8                     # most points advanced together as ONE Simulation
    order = "costliest"           # groups started costliest first (load balance) or
                                  # "cheapest" first (results early in a long campaign)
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
the sha256 of its physics text (:func:`~activegran.sweep.spec.physics_text`):
``model_version = <config.MODEL_VERSION>`` and, sorted, one ``section.key = value``
line per key whose value differs from its default.  Changing a value makes a new
point (nothing is ever overwritten); a key that a later activegran adds at its
default changes no id, and a developer who changes the physics of some config (a
default, an equation of docs/model.md) bumps ``MODEL_VERSION``, which changes them
all.  Run files record the model version (``/parameters@model_version``; none: 1).
A directory written under other ids (an activegran of before this rule) is
adopted: a run file, partial file or group checkpoint whose name is no point of the
sweep but whose stored config and model version are one of its points is renamed
to that point's name (a checkpoint with its partial files, its group resumed as
it was), never redone nor removed; the index lists it under its new id.

A point's run file is ``DIR/points/<id>.h5``, written as ``<id>.h5.part`` and
renamed when the run finished and checked out.  A point is done when its file
opens, has status ``complete``, holds the config its name says (the same physics
text, under this activegran's defaults, and model version) and a summary with
every index column finite.  Anything else found under that name (truncated,
garbage, killed mid-write) is reported by name, moved aside to
``<id>.h5.corrupt-<n>`` and redone; a run that fails is kept as
``<id>.h5.failed-<n>``.  Re-running the command resumes: finished points are
never redone.  A killed sweep's group checkpoints (with their partial files) are
resumed, each group whole, whatever ``batch`` and ``workers`` plan for the other points;
its partial files without a checkpoint are removed; those of points that are not
the sweep's (another sweep file's, or an activegran version's with other keys
that could not be adopted) are kept and named in a note.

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
end with the sweep process (see :mod:`activegran.sweep.executors`) within seconds: a
sweep first waits up to ``IN_USE_WAIT_S`` for groups held by processes of its host.

Batching (the default): points that agree on ``config.SHARED_KEYS`` /
``SHARED_SECTIONS`` and have the same number of shear steps (same ``I`` and
strain) are grouped, at most ``batch`` per group, into one batched Simulation
per task; groups are split further when one would hold more than its share of
the work, and the largest are started first (``order = "cheapest"``: the
smallest).  ``DIR/index.csv`` has the columns ``point_id, seed``,
``activegran.analysis.REQUIRED_COLUMNS``, the other summary scalars, ``dz_hist``
(a JSON list) and ``file``; it is rewritten atomically after every finished group.
No Taichi in this process: the workers start it.

Modules: :mod:`~activegran.sweep.spec` (the sweep file, its points and options),
:mod:`~activegran.sweep.groups` (costs and batched groups), :mod:`~activegran.sweep.index`
(run-file checks and ``index.csv``), :mod:`~activegran.sweep.locks` (the directory and
group locks), :mod:`~activegran.sweep.worker` (one group in its own process),
:mod:`~activegran.sweep.executors` (local processes, Slurm), :mod:`~activegran.sweep.runner`
(the driver :func:`run`) and :mod:`~activegran.sweep.cli`.  Every name below imports from
``activegran.sweep`` itself.
"""

from .cli import _dry_run as _dry_run  # private, used by the tests
from .cli import add_sweep_parser, main, sweep_main
from .executors import LocalExecutor, SlurmExecutor, SlurmOptions, cpu_count
from .groups import (
    COMPILE_S,
    DEFAULT_RATE,
    estimate,
    particle_steps,
    plan_groups,
    preparation_steps,
    shear_steps,
)
from .index import HISTOGRAM, index_row, inspect_run_file, write_index
from .locks import (
    IN_USE_WAIT_S,
    LOCK_NAME,
    group_checkpoint,
    group_lock,
    held_groups,
    points_in_use,
)
from .locks import _lock as _lock  # private, used by the tests
from .locks import _take as _take  # private, used by the tests
from .runner import SweepReport, run
from .spec import (
    DEFAULT_BATCH,
    EXECUTORS,
    MAX_POINTS,
    MAX_WORKERS,
    SLURM_INT_MAX,
    Point,
    Sweep,
    SweepError,
    SweepOptions,
    from_dict,
    load,
    physics_text,
    point_id,
    resolve_options,
    stored_point_id,
)
from .worker import CHECKPOINT_EVERY, CLAIM_WAIT_S, run_group

__all__ = [
    "CHECKPOINT_EVERY", "CLAIM_WAIT_S", "COMPILE_S", "DEFAULT_BATCH", "DEFAULT_RATE", "EXECUTORS",
    "HISTOGRAM", "IN_USE_WAIT_S", "LOCK_NAME", "MAX_POINTS", "MAX_WORKERS", "SLURM_INT_MAX",
    "LocalExecutor", "Point", "SlurmExecutor", "SlurmOptions", "Sweep", "SweepError",
    "SweepOptions", "SweepReport", "add_sweep_parser",
    "cpu_count", "estimate", "from_dict", "group_checkpoint", "group_lock", "held_groups",
    "index_row", "inspect_run_file", "load", "main", "particle_steps", "plan_groups",
    "physics_text", "point_id", "points_in_use", "preparation_steps", "resolve_options", "run", "run_group",
    "shear_steps", "stored_point_id", "sweep_main", "write_index",
]
