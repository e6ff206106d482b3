"""The simulation loop: configs in, run files and steady-state summaries out.

``Simulation(config)`` or ``Simulation([cfg_a, cfg_b, ...])`` advances B systems
in the same kernel launches (they must agree on ``config.SHARED_KEYS``).
``run()`` does, in order:

1. preparation (docs/model.md 4b): the random gas is compressed isotropically to ``P``
   for ``preparation.duration`` time units (no shear, no activity);
2. onset: the affine profile ``u_x = gamma_dot y`` is added, the clocks start,
   the barostat switches to ``L_y`` only and the activity turns on;
3. shear: ``Engine.advance`` until every system has reached ``run.strain``; a
   system that is done stops (its fields freeze) while the others go on.
   Observables are averaged over every step between samples
   (``run.observable_interval``), frames are saved every ``run.frame_interval``
   and the kymograph line every ``run.kymograph_interval`` (all in strain);
4. summary (docs/model.md 6): samples after ``run.transient_strain`` are averaged, with
   block-average errors over ``run.error_blocks`` blocks.

Nothing lost (see :mod:`activegran.checkpoint`): with ``checkpoint=PATH`` the whole
state is saved atomically every ``checkpoint_every`` wall-clock seconds, at the end
of the preparation and on SIGINT/SIGTERM (then :class:`Interrupted` is raised and
the run files say ``interrupted``); :meth:`Simulation.from_checkpoint` continues
bit for bit.  Every sample step checks each system (non-finite state, overlaps,
list or cell overflow, barostat runaway): a failing system is stopped and its run
file marked ``failed`` with a one-line reason while the others go on; when every
system has failed, :class:`SimulationError` is raised.
"""

from __future__ import annotations

import contextlib
import math
import signal
import time as _time
from pathlib import Path

import numpy as np

from . import backend, capacity, checkpoint, geometry, health, observables, operations, pool, units
from .checkpoint import signals_noted
from .config import Config, check_batch
from .engine import MODE_COMPRESS, MODE_SHEAR, EngineParameters, load
from .errors import Interrupted, SimulationError, one_line  # noqa: F401 (API)
from .frame import Box, Frame
from .observables import INSTANT
from .operations import DZ_BINS, Track, default_operations  # noqa: F401 (DZ_BINS: API)
from .preparation import initial_state, to_area_fractions
from .runfile import RunFileError

SUMMARY_KEYS = (
    "inertial_number", "activity", "mu", "phi", "coordination", "sliding_fraction",
    "delta_z", "delta_sigma", "axis_ex", "amp_ex", "amp_ex_floor", "angle_ev", "amp_ev",
    "amp_ev_floor", "frac_dz2", "sigma_yy", "kinetic_yy", "mu_kinetic", "strain_averaged",
    "stationary", "homogeneous", "banded_share", "gas_fraction", "mu_tau", "delta_sigma_diff",
)


class Simulation:
    """B independent systems (``len(configs)``) in one set of Taichi fields."""

    def __init__(self, config: Config | list[Config], threads: int | None = None):
        configs = [config] if isinstance(config, Config) else list(config)
        if not configs:
            raise ValueError("Simulation needs at least one config")
        check_batch(configs)
        self.configs = configs
        cfg = configs[0]
        backend.init(arch=cfg.engine.arch, threads=threads or cfg.engine.threads or None,
                     precision=cfg.engine.precision)
        self.derived = [units.derive(c) for c in configs]
        self.states = [initial_state(c) for c in configs]
        max_box = (
            max(s["box"][0] for s in self.states),
            max(s["box"][1] for s in self.states),
        )
        d0 = self.derived[0]
        # an Engine of this shape that an earlier Simulation left, else a new one (pool)
        self.engine = pool.lend_to(self, len(configs), cfg.system.particles,
                                   EngineParameters(**units.engine_settings(cfg, d0, max_box)))
        e = self.engine
        self.dt = e.dt   # d0.time_step, as a number of the engine's precision
        for b, (st, c) in enumerate(zip(self.states, configs)):
            e.set_box(b, *st["box"])
            p = c.preparation
            e.set_system(
                b, mode=MODE_COMPRESS, running=1, shear_rate=0.0, force_target=0.0,
                baro_coef=1.0 / (p.modulus * p.relaxation_time) / c.flow.pressure,
                baro_total=int(c.barostat.stress == "total"), loco_time=0.0, ramp_strain=0.0,
            )
        self._load_all()
        e.init_system_sums()
        self.prepared = False
        self.started = False
        self.step_count = 0
        self.tracks: list[Track] = []
        self.operations: list[list] = []     # per system, see activegran.operations
        self.failures: dict[int, str] = {}   # system -> one-line reason it was stopped
        self.writers = [None] * len(configs)
        self.outputs: list[str | None] = [None] * len(configs)
        self.checkpoint_path: Path | None = None
        self.preparation_steps_done = 0      # preparation steps taken
        self.resume_rows = None              # per system: run-file rows at the checkpoint
        self._view = None                    # the engine's fields at one step
        self._signal = None
        capacity.refresh(self)   # the lists (wider where the rows overflow) and the forces

    def _load_all(self):
        e = self.engine
        for name in ("x", "u", "theta", "omega", "diameter", "mass", "inertia"):
            arr = np.stack([st[name] for st in self.states])
            load(getattr(e, name), arr)

    @property
    def systems(self) -> int:
        return len(self.configs)

    # ------------------------------------------------------------------ phases
    def prepare(self, progress: bool = False) -> dict:
        """Compress the gas isotropically to P (docs/model.md 4b); returns phi, Z, p per system."""
        duration = self.configs[0].preparation.duration
        steps = int(math.ceil(duration / self.dt))
        bar = _bar(progress, steps, "compress")
        if bar is not None:
            bar.update(self.preparation_steps_done)
        chunk = 256
        while self.preparation_steps_done < steps:
            n = min(chunk, steps - self.preparation_steps_done)
            self.engine.advance(n)
            self.preparation_steps_done += n
            if bar is not None:
                bar.update(n)
            self.check_health(stage="preparation")
            if self.preparation_steps_done < steps:
                self._checkpoint_due()
        if bar is not None:
            bar.close()
        inst = self.engine.instant()
        q = {k: i for i, k in enumerate(INSTANT)}
        self.preparation_result = dict(
            area_fraction=inst[:, q["area_fraction"]].copy(),
            coordination=inst[:, q["coordination"]].copy(),
            pressure=0.5 * (inst[:, q["sigma_xx"]] + inst[:, q["sigma_yy"]]),
            kinetic_energy=inst[:, q["kinetic_energy"]].copy(),
        )
        self.prepared = True
        self._checkpoint_due(force=True)
        return self.preparation_result

    def start_shear(self):
        """Onset (docs/model.md 4, 4b): affine profile, clocks at zero, barostat on L_y, activity on."""
        to_area_fractions(self)
        e = self.engine
        for b, (cfg, d) in enumerate(zip(self.configs, self.derived)):
            e.add_affine_profile(b, d.shear_rate)
            e.start_clock(b)
            coef = _barostat_coefficient(cfg, d)
            ramp = cfg.flow.activity_ramp_strain if cfg.flow.activity_onset == "ramp" else 0.0
            e.set_system(
                b, mode=MODE_SHEAR, shear_rate=d.shear_rate, force_target=d.active_force,
                force_now=0.0 if ramp else d.active_force, ramp_strain=ramp, baro_coef=coef,
                loco_time=d.locostat_time if cfg.locostat.enabled else 0.0,
            )
        capacity.refresh(self)
        self.engine.reset_accumulators()
        self.started = True
        self.step_count = 0
        self._view = None

    def set_flow(self, system: int, inertial_number: float | None = None,
                 activity: float | None = None):
        """Change I and/or A of a running system (live demo); keeps the barostat consistent."""
        cfg = self.configs[system]
        changes = {}
        if inertial_number is not None:
            changes["flow.inertial_number"] = float(inertial_number)
        if activity is not None:
            changes["flow.activity"] = float(activity)
        cfg = cfg.replace(**changes)
        self.configs[system] = cfg
        d = units.derive(cfg)
        self.derived[system] = d
        self.engine.set_system(system, shear_rate=d.shear_rate, force_target=d.active_force,
                               baro_coef=_barostat_coefficient(cfg, d))

    # ------------------------------------------------------------------ running
    def make_tracks(self, strain=None) -> list[Track]:
        """Each system's :class:`~activegran.operations.Track` for a shear of ``strain``
        (default ``run.strain``)."""
        return [operations.track_for(cfg, d.shear_rate * self.dt, strain)
                for cfg, d in zip(self.configs, self.derived)]

    def run(self, strain: float | None = None, outputs=None, progress: bool = False,
            callback=None, checkpoint=None, checkpoint_every: float = 300.0) -> list[dict | None]:
        """Prepare (if needed), shear to ``strain`` (default ``run.strain``) and summarise.

        outputs: one path per system (or None): H5MD run files.
        callback(sim, step): called after every sample step (live views, tests).
        checkpoint: path of the checkpoint file (None: no checkpoints), rewritten every
        ``checkpoint_every`` seconds of wall-clock time (0: at every sample step).
        Returns one summary dict per system (keys: ``SUMMARY_KEYS`` and ``*_err``); None
        for a system that failed (its reason in ``self.failures``).  Raises
        :class:`SimulationError` when every system failed, :class:`Interrupted` on
        SIGINT/SIGTERM.
        """
        if outputs is not None and len(outputs) != self.systems:
            raise ValueError(f"{len(outputs)} output paths for {self.systems} systems")
        if outputs is not None:
            self.outputs = [None if o is None else str(o) for o in outputs]
        self.checkpoint_path = Path(checkpoint) if checkpoint is not None else None
        self.checkpoint_every = float(checkpoint_every)
        self._last_checkpoint = _time.perf_counter()
        with signals_noted(self):   # (the argument "checkpoint" hides the module here)
            try:
                operations.open_writers(self)
                if not self.prepared:
                    self.prepare(progress=progress)
                for b, w in enumerate(self.writers):
                    if w is not None:
                        w.set_parameters(
                            preparation_area_fraction=float(self.preparation_result["area_fraction"][b]),
                            preparation_coordination=float(self.preparation_result["coordination"][b]))
                if not self.started:
                    self.start_shear()
                if not self.tracks:    # (a resumed shear has its tracks)
                    self.tracks = self.make_tracks(strain)
                    self.operations = [default_operations(t) for t in self.tracks]
                    for b, why in self.failures.items():   # failed in the preparation
                        self.tracks[b].done, self.tracks[b].failed = True, why
                self._loop(progress, callback)
                summaries = [None if self.tracks[b].failed else self.summary(b)
                             for b in range(self.systems)]
                for w, s in zip(self.writers, summaries):
                    if w is not None and s is not None:
                        w.write_summary(s)
            except Interrupted:
                self._mark_files("interrupted")
                raise
            except BaseException as exc:
                self._mark_files("failed", one_line(exc))
                raise
            finally:
                for w in self.writers:
                    if w is not None:   # (a RunFileError here would hide the one raised)
                        with contextlib.suppress(OSError, RuntimeError, RunFileError):
                            w.close()
                self.writers = [None] * self.systems
        if self.failures and len(self.failures) == self.systems:
            raise SimulationError(self.failures[min(self.failures)])
        if self.checkpoint_path is not None and not self.failures:
            self.checkpoint_path.unlink(missing_ok=True)   # finished: nothing to resume
        return summaries

    def _mark_files(self, status: str, why: str | None = None):
        """Best effort (the disk may be full): the open run files' status, failed ones kept."""
        for b, w in enumerate(self.writers):
            if w is not None and w.f is not None and b not in self.failures:
                with contextlib.suppress(OSError, RuntimeError, ValueError):
                    w.set_status(status, why)

    # ------------------------------------------------------------------ checkpoints
    def _checkpoint_due(self, force: bool = False):
        """Write the checkpoint when its interval is up, when forced, or on a signal."""
        signum, self._signal = self._signal, None
        path = self.checkpoint_path
        if path is not None and (signum is not None or force or _time.perf_counter()
                                 - self._last_checkpoint >= self.checkpoint_every):
            self.save_checkpoint(path)
            self._last_checkpoint = _time.perf_counter()
        if signum is not None:
            name = signal.Signals(signum).name
            where = (f"step {self.step_count} of the shear" if self.started
                     else f"step {self.preparation_steps_done} of the preparation")
            if path is None:
                raise Interrupted(f"{name}: stopped at {where} (no checkpoint was asked for)",
                                  signum)
            first = next((o for o in self.outputs if o), None)
            how = f"activegran run --resume {first}" if first else f"Simulation.from_checkpoint({path})"
            raise Interrupted(f"{name}: stopped at {where}; checkpoint {path}; continue with {how}",
                              signum)

    def save_checkpoint(self, path):
        """The whole state (engine fields, loop position, samples, run-file rows) to ``path``."""
        checkpoint.write(path, checkpoint.simulation_state(self))

    @classmethod
    def from_checkpoint(cls, path, threads: int | None = None) -> Simulation:
        """The Simulation saved in ``path``; ``run(checkpoint=path)`` continues it bit for bit
        (into the run files it was writing, cut back to the checkpoint)."""
        return checkpoint.load_simulation(cls, path, threads)

    def _loop(self, progress, callback):
        tracks = self.tracks
        longest = max(t.total_steps for t in tracks)
        bar = _bar(progress, longest, "shear")
        t0 = _time.perf_counter()
        n = n0 = self.step_count
        last_bar = t0
        last_count = n
        if bar is not None:
            bar.update(n)
        if n == 0:
            for b in range(self.systems):
                if not tracks[b].failed:
                    for op in self.operations[b]:
                        if hasattr(op, "begin"):
                            op.begin(self, b)
        while n < longest and not all(t.done for t in tracks):
            nxt = longest
            for t, ops in zip(tracks, self.operations):
                if not t.done:
                    nxt = min(nxt, t.total_steps, *(op.trigger.next(n) for op in ops))
            self.engine.advance(nxt - n)   # (the engine may change at a check: capacity.fit)
            n = nxt
            self.step_count = n
            for b, (t, ops) in enumerate(zip(tracks, self.operations)):
                if t.done:
                    continue
                for op in ops:
                    if op.trigger(n) or (op.at_end and n == t.total_steps):
                        op.act(self, b)
                if n >= t.total_steps:
                    t.done = True
                    self.engine.set_system(b, running=0)
            self.check_health(stage="shear")
            if callback is not None:
                callback(self, n)
            self._checkpoint_due()
            now = _time.perf_counter()
            if bar is not None and (now - last_bar > 0.5 or n == longest):
                bar.update(n - last_count)
                last_count = n
                s0 = tracks[0].samples[-1] if tracks[0].samples else None
                if s0 is not None:
                    bar.set_postfix(strain=f"{s0['strain']:.2f}", mu=f"{s0['mu']:.3f}",
                                    phi=f"{s0['phi']:.3f}",
                                    steps_s=f"{(n - n0) / max(now - t0, 1e-9):.0f}")
                last_bar = now
        if bar is not None:
            bar.close()
        self.wall_time = _time.perf_counter() - t0

    def invalidate_view(self):
        """The engine's fields changed outside a step (a new engine: capacity.regrow)."""
        self._view = None

    def view(self) -> dict:
        """The engine's fields at the present step (:func:`activegran.operations.engine_view`),
        copied once a step however many operations read them."""
        if self._view is None or self._view["at"] != self.step_count:
            self._view = dict(operations.engine_view(self.engine), at=self.step_count)
        return self._view

    def frame(self, b: int = 0, fields: dict | None = None) -> Frame:
        """The present state of system b as a plain-numpy :class:`Frame`; ``fields``: the
        engine's ``x, u, theta, delta_z`` of every system already copied this step
        (:func:`activegran.operations.observe`), else they are copied here."""
        e = self.engine
        if fields is not None:
            sl = lambda name: fields[name][b]  # noqa: E731
        else:
            sl = lambda name: getattr(e, name).to_numpy()[b]  # noqa: E731
        lx, ly, off = float(e.lx[b]), float(e.ly[b]), float(e.offset[b])
        box = Box(lx, ly, geometry.wrap_offset(off, lx))  # offset in [-lx/2, lx/2)
        # the engine wraps at neighbour builds only: wrap here (with the velocity jump)
        position, velocity = geometry.wrap(sl("x"), sl("u"), box.lx, box.ly, box.offset,
                                           float(e.shear_rate[b]) * box.ly)
        return Frame(
            position=position, diameter=self._diameters()[b], box=box,
            delta_z=sl("delta_z"), theta=sl("theta"), velocity=velocity,
            time=float(e.time[b]), strain=float(e.strain[b]), step=int(e.steps[b]),
        )

    def _diameters(self) -> np.ndarray:
        """The engine's grain diameters of every system (fixed once the systems are made)."""
        if getattr(self, "_diameter_copy", None) is None:
            self._diameter_copy = self.engine.diameter.to_numpy()
        return self._diameter_copy

    def check_health(self, stage: str):
        """Rows near their capacity made wider (:func:`activegran.capacity.fit`); stop every
        system in trouble (:func:`activegran.health.check`, :meth:`_fail`); raise
        :class:`SimulationError` when none is left."""
        capacity.fit(self)
        for b, why in health.check(self.engine, skip=self.failures).items():
            self._fail(b, stage, why)
        if len(self.failures) == self.systems:
            raise SimulationError(self.failures[min(self.failures)])

    def _fail(self, b: int, stage: str, why: str):
        """Stop system b (its fields freeze), mark its run file failed; the others go on."""
        cfg = self.configs[b]
        step = int(self.engine.steps.to_numpy()[b])
        where = f"step {step} of the {stage}"
        if stage == "shear":
            where += f", strain {float(self.engine.strain.to_numpy()[b]):.4g}"
        msg = (f"system {b} (I = {cfg.flow.inertial_number:g}, A = {cfg.flow.activity:g}) "
               f"failed at {where}: {why}")
        self.failures[b] = msg
        self.engine.set_system(b, running=0)
        if b < len(self.tracks):
            self.tracks[b].done, self.tracks[b].failed = True, msg
        w = self.writers[b]
        if w is not None and w.f is not None:
            w.set_status("failed", msg)

    # ------------------------------------------------------------------ summary
    def summary(self, b: int = 0) -> dict:
        """Steady-state averages of system b after ``run.transient_strain``
        (:func:`activegran.observables.steady_state`)."""
        out = observables.steady_state(self.configs[b], self.tracks[b])
        out.update(time_step=self.dt, shear_rate=self.derived[b].shear_rate)
        return out


def _barostat_coefficient(cfg, derived) -> float:
    """1/(K P T_b) of dL_y/dt = L_y (sigma_yy - P)/(K T_b) (docs/model.md 4); 0: off."""
    if not cfg.barostat.enabled:
        return 0.0
    return 1.0 / (cfg.barostat.modulus * cfg.flow.pressure * derived.barostat_time)


def _bar(progress, total, desc):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", dynamic_ncols=True, leave=True)
