"""What a run does between steps: samplers and writers fired by triggers (after HOOMD's
``trigger.Periodic`` and its writers).

Each system of a :class:`~activegran.simulation.Simulation` has a list of operations
(``sim.operations[b]``); after the steps that reach a step number its trigger fires at, the
Simulation calls ``operation.act(sim, b)`` in list order, and operations with ``at_end`` also
act at the system's last step; an operation with a ``begin(sim, b)`` method has it called
once, at the shear's first step.  The default list, made from the run's intervals
(``run.observable_interval``, ``run.frame_interval``, ``run.kymograph_interval`` in strain):

1. :class:`Sampler`: the average of every step since the last sample (docs/model.md 6),
   kept for the summary and appended to the run file;
2. :class:`FrameWriter`: a frame (positions, velocities, angles, per-grain delta_Z, ...);
3. :class:`KymographWriter`: the colour line along y = 0 (not at the end).

An operation of one's own is an object with ``trigger``, ``at_end`` and ``act(sim, b)``
appended to ``sim.operations[b]`` once the shear has started (from ``run``'s callback, which
first fires after the first sample).  A checkpoint keeps data, not code: it stores the default
operations' state (the tracks), and :meth:`Simulation.from_checkpoint` makes the default list
again; an operation of one's own may hold anything (open files, closures, other objects) and
is not stored, so append it again to the resumed Simulation's ``operations[b]`` before
``run``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import homogeneity, observables, swim, units
from .observables import DZ_BINS, DZ_NEAR_TWO  # noqa: F401 (DZ_BINS: API)


@dataclass
class Track:
    """Per-system bookkeeping on the host: the run's length and intervals [steps], the
    samples and histograms so far, where the running sums stood at the last sample."""

    total_steps: int
    obs_every: int
    frame_every: int
    kymo_every: int
    samples: list = field(default_factory=list)
    hist_x: list = field(default_factory=list)
    hist_v: list = field(default_factory=list)
    dz_hist: list = field(default_factory=list)
    last_acc: np.ndarray | None = None
    last_acc_steps: int = 0
    profile_bins: int = 0    # layers of the y profiles, fixed at the first sample
    swim: swim.SwimWindows | None = None   # the windowed swim stress (run.swim_windows > 0)
    done: bool = False
    failed: str | None = None


@dataclass(frozen=True)
class Periodic:
    """Fires at every multiple of ``every`` steps."""

    every: int

    def __call__(self, step: int) -> bool:
        return step % self.every == 0

    def next(self, step: int) -> int:
        """The first step after ``step`` it fires at."""
        return (step // self.every + 1) * self.every


@dataclass
class Sampler:
    """Interval averages of the engine's per-step observables, the orientation histograms,
    the per-grain delta_Z histogram and the homogeneity observables of the sample step
    (docs/model.md 6; :mod:`activegran.homogeneity`: its scalars join the sample, its
    profiles go to the run file)."""

    trigger: Periodic
    at_end: bool = True

    def begin(self, sim, b: int):
        """At the shear's start: the running sums restarted, the windows' first entry."""
        view = sim.view()
        self._restart(sim, b)
        self._swim(sim, view, b, None)

    @staticmethod
    def _restart(sim, b: int):
        """System b's running sums from zero (:meth:`State.restart_sums`): each sample
        sums its own interval only.  (A track restored from a checkpoint written before
        this holds the sums since the shear's start: its next mean is their difference.)"""
        sim.engine.restart_sums(b)
        view = sim.view()              # this step's copy of the engine's fields, kept true
        view["acc"][b], view["acc_steps"][b] = 0.0, 0
        t = sim.tracks[b]
        t.last_acc, t.last_acc_steps = np.zeros_like(view["acc"][b]), 0

    def act(self, sim, b: int):
        view = sim.view()
        t = sim.tracks[b]
        if t.last_acc is None:
            self.begin(sim, b)
            return
        acc, steps = view["acc"][b], int(view["acc_steps"][b])
        mean = observables.interval_mean(t.last_acc, t.last_acc_steps, acc, steps)
        if mean is None:
            return
        self._restart(sim, b)
        strain, time_, step = (c[b] for c in view["clock"])
        hist_x, hist_v, dz = view["hist_x"][b], view["hist_v"][b], view["delta_z"][b]
        dz_hist = np.histogram(dz, bins=DZ_BINS)[0]
        fr = sim.frame(b, fields=view)
        if not t.profile_bins:
            t.profile_bins = homogeneity.profile_bins(fr.box)
        grains = sim.configs[b].system
        hom = homogeneity.measure(fr.position, fr.diameter, fr.box, fr.velocity, fr.theta,
                                  fr.delta_z, float(sim.engine.shear_rate[b]), t.profile_bins,
                                  mass=units.grain_mass_inertia(fr.diameter, grains.density,
                                                                grains.body)[0])
        sample = dict(strain=float(strain), time=float(time_),
                      **observables.from_means(mean, sim.configs[b].flow.pressure),
                      **observables.orientation_sample(hist_x, hist_v),
                      frac_dz2=float(np.mean(np.abs(dz - 2.0) < DZ_NEAR_TWO)),
                      **{k: hom[k] for k in homogeneity.SCALARS})
        t.samples.append(sample)
        t.hist_x.append(hist_x.copy())
        t.hist_v.append(hist_v.copy())
        t.dz_hist.append(dz_hist)
        rec = self._swim(sim, view, b, [sample[f"sigma_{c}"] + sample[f"kinetic_{k}"]
                                        for c, k in zip(swim.COMPONENTS, SYMMETRIC)])
        w = sim.writers[b]
        if w is not None:
            obs = dict(sample)
            obs.pop("time")
            obs["orientation_histogram_x"] = hist_x
            obs["orientation_histogram_v"] = hist_v
            obs["delta_z_histogram"] = dz_hist
            obs.update({k: hom[k] for k in homogeneity.PROFILES})
            w.append_observables(int(step), float(time_), obs)
            if rec is not None:
                w.append_observables(int(step), float(time_), dict(
                    swim_window_stress=rec["swim"], orientation_correlation=rec["corr_e"],
                    swim_contact_kinetic=rec["ck"]))

    @staticmethod
    def _swim(sim, view, b: int, ck):
        """Push system b's sample into its swim-stress windows (:mod:`activegran.swim`)."""
        sw = sim.tracks[b].swim
        return None if sw is None else push_swim(sw, view, b, ck)


def push_swim(windows, view, b: int, ck):
    """System b of an :func:`engine_view` pushed into its :class:`swim.SwimWindows`: the
    unwrapped positions, the axes of its angles, the lattice velocities, the shear rate,
    active force and area of the step; ``ck`` as :meth:`swim.SwimWindows.push` takes it."""
    rate, ly = float(view["shear_rate"][b]), float(view["ly"][b])
    theta = view["theta"][b]
    axes = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    v = swim.lattice_velocities(view["u"][b], view["image"][b][:, 1], rate, ly)
    return windows.push(float(view["clock"][1][b]), float(view["clock"][0][b]), view["r"][b],
                        axes, v, rate, float(view["force_now"][b]),
                        float(view["lx"][b]) * ly, ck)


@dataclass
class FrameWriter:
    """A frame of system b into its run file (the first at the shear's start)."""

    trigger: Periodic
    at_end: bool = True

    def begin(self, sim, b: int):
        self.act(sim, b)

    def act(self, sim, b: int):
        w = sim.writers[b]
        if w is None:
            return
        fr = sim.frame(b)
        e = sim.engine
        w.append_frame(fr.step, fr.time, fr.box, dict(
            position=fr.position, velocity=fr.velocity, theta=fr.theta,
            omega=e.omega.to_numpy()[b], delta_z=fr.delta_z,
            contact_count=e.contacts.to_numpy()[b], sliding_count=e.sliding.to_numpy()[b]))


@dataclass
class KymographWriter:
    """The colour line y = 0 of system b (``run.kymograph_width`` samples) into its file."""

    trigger: Periodic
    at_end: bool = False

    def act(self, sim, b: int):
        w = sim.writers[b]
        if w is None:
            return
        from .render.kymograph import kymograph_line

        fr = sim.frame(b)
        line = kymograph_line(fr, sim.configs[b].run.kymograph_width)
        w.append_observables(fr.step, fr.time, {"kymograph": line.astype(np.float32)})


def track_for(cfg, strain_per_step: float, strain=None) -> Track:
    """The track of a system sheared by ``strain_per_step`` a step for ``strain`` (default
    ``run.strain``), its intervals rounded to whole steps."""
    per_strain = 1.0 / strain_per_step    # steps per unit strain
    r = cfg.run
    return Track(
        total_steps=int(math.ceil((strain or r.strain) * per_strain)),
        obs_every=max(1, round(r.observable_interval * per_strain)),
        frame_every=max(1, round(r.frame_interval * per_strain)),
        kymo_every=max(1, round(r.kymograph_interval * per_strain)),
        swim=swim.for_run(r),
    )


def default_operations(track) -> list:
    """Sampler, frame writer, kymograph writer at a system's intervals [steps]."""
    return [Sampler(Periodic(track.obs_every)), FrameWriter(Periodic(track.frame_every)),
            KymographWriter(Periodic(track.kymo_every))]


# the kinetic stress is symmetric: its yx is its xy
SYMMETRIC = ("xx", "xy", "xy", "yy")


def engine_view(e) -> dict:
    """What the operations read from the engine at a step, for every system: one observe
    launch and one copy of each field."""
    e.observe()
    acc, acc_steps = e.running_sums()
    return dict(
        hist_x=e.hist_x.to_numpy(), hist_v=e.hist_v.to_numpy(),
        delta_z=e.delta_z.to_numpy(), acc=acc, acc_steps=acc_steps,
        x=e.x.to_numpy(), u=e.u.to_numpy(), theta=e.theta.to_numpy(),
        r=e.unwrapped_positions(), image=e.image.to_numpy(), lx=e.lx.to_numpy(),
        ly=e.ly.to_numpy(), shear_rate=e.shear_rate.to_numpy(),
        force_now=e.force_now.to_numpy(),
        clock=(e.strain.to_numpy(), e.time.to_numpy(), e.steps.to_numpy()))




def open_writers(sim):
    """The run files of a Simulation's systems that have an output path: new ones, or
    (resuming from a checkpoint) the old ones cut back to the checkpoint's rows."""
    from .io import RunWriter

    for b, path in enumerate(sim.outputs):
        if path is None or sim.writers[b] is not None:
            continue
        if sim.resume_rows is not None:
            if b in sim.failures:
                continue   # stays marked failed, with its reason
            sim.writers[b] = RunWriter.reopen(path, sim.resume_rows[b])
            continue
        cfg = sim.configs[b]
        sim.writers[b] = RunWriter(
            path, cfg.to_toml(), cfg.system.seed, sim.states[b]["diameter"],
            sim.states[b]["mass"],
            attrs=dict(time_step=sim.dt, shear_rate=sim.derived[b].shear_rate))
    sim.resume_rows = None
