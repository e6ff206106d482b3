"""Checkpoint files: the whole state of a Simulation, written atomically.

A checkpoint (HDF5, ``<run>.ckpt`` next to the run file by default) holds

* ``/engine/<field>``: every Taichi field of the engine (positions, velocities,
  angles, spins, forces, Verlet lists with their images and tangential
  histories, cell bins, box, clocks, barostat and locostat state, partial sums,
  running averages) -- restoring them gives the same steps bit for bit;
* ``/host``: where the run loop stands (phase, step, preparation progress), the
  preparation results, and per system the samples and histograms taken so far,
  the sample/frame schedule, whether it is done or failed, and how many rows
  each series of its run file had (the resumed run cuts the file back to them);
* attributes: the config TOML of every system, the output paths, versions.

There is no random-number state to save: the dynamics are deterministic and the
seed only makes the initial packing, which the checkpoint replaces.
Writing goes to ``<path>.tmp``, is fsync'ed and renamed over ``<path>``: a
checkpoint is either the old one or the new one, never half of one.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

import numpy as np

from . import __version__, capacity, steadiness
from .io import RunFileError, _h5py, as_str

CHECKPOINT_SCHEMA = 1   # the format written; every format up to it is read
KIND = "activegran checkpoint"

# The engine's fields a checkpoint holds (``Engine.fields()``: tests/test_checkpoint.py checks
# the two agree), each with the format that first held it and, for a field added after format 1,
# the value that resumes a run from an older checkpoint without it (None: it cannot be resumed
# without, and the error says so).  A field added later goes in with CHECKPOINT_SCHEMA + 1 and
# its default, and CHECKPOINT_SCHEMA is raised to that.
ENGINE_FIELDS: dict[str, tuple[int, float | None]] = {name: (1, None) for name in (
    "acc", "acc_steps", "area_grains", "axis", "baro_coef", "baro_total", "build_lx", "build_ly",
    "build_strain", "cell_n", "cell_p", "contacts", "delta_z", "diameter", "disp", "drift",
    "flags", "force", "force_now", "force_target", "hist_v", "hist_x", "image", "inertia", "inst",
    "law_constants", "loco_time", "loco_v", "loco_x", "lx", "ly", "mass", "max_disp2",
    "max_overlap", "mode", "nb", "nb_k", "nb_k_new", "nb_m", "nb_m_new", "nb_n", "nb_new", "ncx",
    "ncy", "need_rebuild", "obs_partial", "offset", "offset_wraps", "omega", "omegah", "partial",
    "partial_overlap", "ramp_strain", "rebuilds", "running", "scale", "shear_rate", "sliding",
    "steps", "strain", "theta", "time", "time_step", "torque", "total_mass", "u", "uh", "up",
    "x", "x_start", "xi", "xi_new")}


def default_path(run_file) -> Path:
    """``run.h5`` -> ``run.h5.ckpt``."""
    p = Path(run_file)
    return p.with_name(p.name + ".ckpt")


def write(path, state: dict):
    """Write ``state`` (see :func:`read`) to ``path`` atomically."""
    h5py = _h5py()
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["kind"] = KIND
            f.attrs["schema"] = CHECKPOINT_SCHEMA
            f.attrs["version"] = __version__
            f.attrs["host"] = json.dumps(state["host"])
            f.attrs["configs"] = json.dumps(state["configs"])
            f.attrs["outputs"] = json.dumps(state["outputs"])
            f.attrs["engine_fields"] = json.dumps(   # the schema of /engine, explicit
                {k: [list(np.shape(v)), np.asarray(v).dtype.str] for k, v in state["engine"].items()})
            g = f.create_group("engine")
            for k, v in state["engine"].items():
                g.create_dataset(k, data=v)
            for b, arrays in enumerate(state["tracks"]):
                t = f.create_group(f"tracks/{b}")
                for k, v in arrays.items():
                    t.create_dataset(k, data=v)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except (OSError, RuntimeError) as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        why = getattr(exc, "strerror", None) or str(exc).splitlines()[0]
        raise RunFileError(f"cannot write the checkpoint {path}: {why}; "
                           f"the previous checkpoint (if any) is kept") from None


def read(path) -> dict:
    """The state written by :func:`write`: ``host`` (JSON-able dict), ``configs`` (TOML
    texts), ``outputs`` (run-file paths or None), ``engine`` and ``tracks`` (arrays)."""
    h5py = _h5py()
    path = Path(path)
    if not path.exists():
        raise RunFileError(f"no checkpoint {path}: the run cannot be resumed (rerun it)")
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("kind") != KIND:
                raise RunFileError(f"{path} is not an activegran checkpoint")
            schema = int(f.attrs.get("schema", -1))
            if not 1 <= schema <= CHECKPOINT_SCHEMA:
                raise RunFileError(f"{path} is a checkpoint of schema {schema}; this "
                                   f"activegran resumes schemas 1 to {CHECKPOINT_SCHEMA}"
                                   + ("" if schema < 1 else ": resume it with the activegran "
                                      f"{as_str(f.attrs.get('version', '?'))} that wrote it"))
            state = dict(
                schema=schema,
                host=json.loads(f.attrs["host"]),
                configs=json.loads(f.attrs["configs"]),
                outputs=json.loads(f.attrs["outputs"]),
                engine={k: ds[()] for k, ds in f["engine"].items()},
            )
            tracks = f.get("tracks", {})
            state["tracks"] = [{k: ds[()] for k, ds in tracks[str(b)].items()}
                               for b in range(len(state["configs"]))]
    except RunFileError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise RunFileError(f"{path} is not a readable checkpoint ({type(exc).__name__}: "
                           f"{str(exc).splitlines()[0] if str(exc) else 'damaged'})") from None
    return state


def engine_state(state: dict, fields: dict) -> dict:
    """The ``/engine`` arrays of a checkpoint read by :func:`read`, completed for an engine
    whose Taichi fields are ``fields``: a field that came after the checkpoint's format and has
    a default (:data:`ENGINE_FIELDS`) is filled with it; any other missing field stays missing
    (``Engine.restore`` names it)."""
    from taichi.lang.util import to_numpy_type

    from .engine import array_shape

    arrays = dict(state["engine"])
    for name, f in fields.items():
        since, default = ENGINE_FIELDS.get(name, (1, None))
        if name in arrays or default is None or since <= state.get("schema", 1):
            continue
        arrays[name] = np.full(array_shape(f), default, dtype=to_numpy_type(f.dtype))
    return arrays


def peek(path) -> dict | None:
    """The ``host`` record of a checkpoint (cheap: no arrays), or None if it is unreadable."""
    h5py = _h5py()
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("kind") != KIND or not 1 <= int(f.attrs.get("schema", -1)) <= \
                    CHECKPOINT_SCHEMA:
                return None
            return json.loads(f.attrs["host"])
    except (OSError, KeyError, ValueError, TypeError):
        return None


def stored_configs(path) -> list[str] | None:
    """The config TOML texts a checkpoint holds (cheap: no arrays, no check of its kind or
    schema: whatever activegran version wrote it), or None if it has none readable."""
    h5py = _h5py()
    try:
        with h5py.File(path, "r") as f:
            return list(json.loads(f.attrs["configs"]))
    except (OSError, KeyError, ValueError, TypeError):
        return None


def describe(run_file) -> str:
    """One line on a run file's state: complete, resumable, truncated or failed."""
    from .io import open_run

    run_file = Path(run_file)
    ckpt = default_path(run_file)
    with open_run(run_file) as f:
        status = str(f.attrs.get("status", "unknown"))
        failure = str(f.attrs.get("failure", ""))
        g, obs = f["particles/grains"], f["observables"]   # open_run checked both exist
        frames = g["position/value"].shape[0] if "position" in g else 0
        n = g["diameter"].shape[0]
        samples = obs["mu/value"].shape[0] if "mu" in obs else 0
        strain = float(obs["strain/value"][-1]) if samples and "strain" in obs else 0.0
        summary = f["summary"] if "summary" in f else None
        verdicts = steadiness.verdict_text(
            {k: summary[k][()] for k in steadiness.VERDICT_KEYS if k in summary}
            if summary is not None else {})
    host = peek(ckpt) if ckpt.exists() else None
    where = f"N={n}, {frames} frames, {samples} samples, strain {strain:.3g}"
    if host is not None:
        at = (f"strain {max(host['strain']):.3g}" if host["started"]
              else f"preparation step {host['prep_done']}")
        resume = f"checkpoint at {at}: activegran run --resume {run_file}"
    if status == "complete":
        return f"{run_file}: complete; {where}{'; ' + verdicts if verdicts else ''}"
    if status == "failed":
        kept = f"; last good {resume}" if host is not None else ""
        return f"{run_file}: failed ({failure or 'no reason recorded'}); {where}{kept}"
    if status in ("running", "interrupted"):
        how = "interrupted" if status == "interrupted" else "killed or still running"
        if host is not None:
            return f"{run_file}: resumable ({how}); {where}; {resume}"
        return (f"{run_file}: truncated ({how}, no checkpoint: rerun it); {where} "
                f"(every frame written before the end is readable)")
    return f"{run_file}: status {status!r}; {where}"


def _fsync_dir(directory: Path):
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def pack_samples(samples: list[dict]) -> tuple[list[str], np.ndarray]:
    """Samples as (keys, table); a key some samples lack (a run resumed from a checkpoint of an
    activegran that recorded fewer) is NaN there."""
    keys = list(dict.fromkeys(k for s in samples for k in s))
    return keys, np.array([[s.get(k, np.nan) for k in keys] for s in samples],
                          dtype=float).reshape(len(samples), len(keys))


def unpack_samples(keys, table) -> list[dict]:
    return [{k: float(v) for k, v in zip(keys, row)} for row in np.asarray(table)]


def simulation_state(sim) -> dict:
    """What :func:`write` keeps of a Simulation: its configs and outputs, the whole engine,
    the loop position and, per system, the track (samples, histograms, running sums)."""
    from .operations import DZ_BINS

    tracks, arrays = [], []
    nb = sim.engine.nbins
    for t in sim.tracks:
        keys, table = pack_samples(t.samples)
        tracks.append(dict(total_steps=t.total_steps, obs_every=t.obs_every,
                           frame_every=t.frame_every, kymo_every=t.kymo_every,
                           last_acc_steps=t.last_acc_steps, done=t.done, failed=t.failed,
                           profile_bins=t.profile_bins,
                           has_last_acc=t.last_acc is not None, sample_keys=keys))
        arrays.append(dict(
            samples=table,
            hist_x=np.array(t.hist_x, dtype=np.int64).reshape(-1, nb),
            hist_v=np.array(t.hist_v, dtype=np.int64).reshape(-1, nb),
            dz_hist=np.array(t.dz_hist, dtype=np.int64).reshape(-1, len(DZ_BINS) - 1),
            last_acc=np.zeros(0) if t.last_acc is None else t.last_acc,
            **({f"swim_{k}": v for k, v in t.swim.state().items()} if t.swim else {})))
    prep = getattr(sim, "preparation_result", None)
    host = dict(
        prepared=sim.prepared, started=sim.started, step_count=sim.step_count,
        prep_done=sim.preparation_steps_done, failures={str(b): m for b, m in sim.failures.items()},
        strain=sim.engine.strain.to_numpy().tolist() if sim.started else [0.0] * sim.systems,
        preparation_result=None if prep is None else {k: v.tolist() for k, v in prep.items()},
        tracks=tracks,
        rows=[None if w is None or w.f is None else w.rows() for w in sim.writers],
    )
    return dict(host=host, configs=[c.to_toml() for c in sim.configs], outputs=sim.outputs,
                engine=sim.engine.snapshot(), tracks=arrays if sim.tracks else [{}] * sim.systems)


def load_simulation(cls, path, threads=None):
    """A ``cls`` (:class:`~activegran.simulation.Simulation`) made from the checkpoint
    ``path``: its configs, the engine restored, the host state and the default operations."""
    import tomllib

    from .config import from_dict
    from .operations import default_operations

    state = read(path)
    try:
        configs = [from_dict(tomllib.loads(t)) for t in state["configs"]]
    except ValueError as exc:  # TOMLDecodeError or ConfigError
        raise RunFileError(f"{path}: its config is not valid here ({exc})") from None
    sim = cls(configs, threads=threads)
    width = np.asarray(state["engine"].get("nb", np.zeros((0, 0, 0)))).shape[-1]
    if width > sim.engine.neighbours.C:   # the run's rows had grown (activegran.capacity)
        capacity.regrow(sim, width)
    try:
        sim.engine.restore(engine_state(state, sim.engine.fields()))
    except ValueError as exc:
        raise RunFileError(f"{path}: {exc}") from None
    restore_simulation(sim, state)
    sim.operations = [default_operations(t) for t in sim.tracks]
    return sim


def stored_tracks(state: dict, configs) -> list:
    """The :class:`~activegran.operations.Track` of each system of a checkpoint's ``state``
    (:func:`read`): its schedule, samples, histograms and swim windows so far."""
    from .operations import Track
    from .swim import SwimWindows, for_run

    tracks = []
    for cfg, meta, arr in zip(configs, state["host"]["tracks"], state["tracks"]):
        t = Track(total_steps=meta["total_steps"], obs_every=meta["obs_every"],
                  frame_every=meta["frame_every"], kymo_every=meta["kymo_every"],
                  last_acc_steps=meta["last_acc_steps"], done=meta["done"],
                  failed=meta["failed"], profile_bins=int(meta.get("profile_bins", 0)))
        t.samples = unpack_samples(meta["sample_keys"], arr["samples"])
        t.hist_x, t.hist_v = list(arr["hist_x"]), list(arr["hist_v"])
        t.dz_hist = list(arr["dz_hist"])
        t.last_acc = np.array(arr["last_acc"]) if meta["has_last_acc"] else None
        kept = {k[5:]: v for k, v in arr.items() if k.startswith("swim_")}
        # a checkpoint from before the windows: they start afresh at the resume
        t.swim = SwimWindows.from_state(kept) if kept else for_run(cfg.run)
        tracks.append(t)
    return tracks


def describe_checkpoint(path) -> str:
    """A checkpoint's systems so far, a line each: where each stands and, from its samples
    after the transient, the summary a run stopped there would have (``mu``, ``phi``,
    ``delta_Z`` and the verdicts; docs/model.md 6)."""
    import tomllib

    from .config import from_dict

    state = read(path)
    try:
        configs = [from_dict(tomllib.loads(t)) for t in state["configs"]]
    except ValueError as exc:  # TOMLDecodeError or ConfigError
        raise RunFileError(f"{path}: its config is not valid here ({exc})") from None
    try:
        return _describe_systems(path, state, configs)
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise RunFileError(f"{path}: its samples are not readable ({type(exc).__name__}: "
                           f"{exc}); resume it to go on") from None


def _point_label(cfg) -> str:
    """``I=.. A=..`` of a pressure-controlled system; a constant-volume one (barostat off) is
    named by its area fraction and ``Gamma = I / sqrt(A)`` as well."""
    label = f"I={cfg.flow.inertial_number:g} A={cfg.flow.activity:g}"
    if cfg.barostat.enabled:
        return label
    from .units import gamma_number

    phi = cfg.barostat.area_fraction
    return (f"{f'phi={phi:g}' if phi > 0 else 'phi as prepared'} "
            f"Gamma={gamma_number(cfg.flow.inertial_number, cfg.flow.activity):g}, {label}")


def _describe_systems(path, state: dict, configs) -> str:
    """The lines of :func:`describe_checkpoint` from a checkpoint's state and configs."""
    from .observables import steady_state

    host = state["host"]
    lines = [f"{path}: checkpoint of {len(configs)} system(s), "
             + (f"shear step {host['step_count']}" if host["started"]
                else f"preparation step {host['prep_done']}")]
    for b, (cfg, track) in enumerate(zip(configs, stored_tracks(state, configs))):
        head = f"  system {b} ({_point_label(cfg)} seed={cfg.system.seed} N={cfg.system.particles}): "
        if str(b) in host["failures"]:
            lines.append(head + f"failed ({host['failures'][str(b)]})")
            continue
        if not host["started"]:
            lines.append(head + "preparing")
            continue
        at = f"strain {host['strain'][b]:.3g} of {cfg.run.strain:g}"
        if not any(x["strain"] >= cfg.run.transient_strain for x in track.samples):
            lines.append(head + f"{at}, still in its transient")
            continue
        s = steady_state(cfg, track)
        lines.append(head + f"{at}; so far mu = {s['mu']:.4g} ± {s['mu_err']:.2g}, phi = "
                     f"{s['phi']:.4g} ± {s['phi_err']:.2g}, delta_Z = {s['delta_z']:.3g}; "
                     + steadiness.verdict_text(s))
    return "\n".join(lines)


def restore_simulation(sim, state: dict):
    """Put the host side of :func:`simulation_state` back into ``sim`` (whose engine has
    been restored already)."""
    h = state["host"]
    sim.prepared, sim.started = bool(h["prepared"]), bool(h["started"])
    sim.step_count, sim.preparation_steps_done = int(h["step_count"]), int(h["prep_done"])
    sim.failures = {int(b): m for b, m in h["failures"].items()}
    if h["preparation_result"] is not None:
        sim.preparation_result = {k: np.array(v) for k, v in h["preparation_result"].items()}
    sim.tracks = stored_tracks(state, sim.configs)
    sim.outputs = list(state["outputs"])
    sim.resume_rows = [r or {} for r in h["rows"]]


@contextlib.contextmanager
def signals_noted(sim):
    """While a Simulation runs: SIGINT/SIGTERM only set ``sim._signal``, so that the present
    step finishes, the checkpoint is written and :class:`Interrupted` raised between steps
    (in the main thread; elsewhere signals are left alone)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        sim._signal = signum

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
