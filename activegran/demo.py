"""``activegran demo``: the running simulation as a live teaching view (docs/model.md section 8).

    activegran demo [-N 300] [-I 0.05] [-A 0.0] [--offscreen OUT.mp4] [--frames K]
                    [--steps-per-frame S] [--width 800] [--fps 20] [--seed 1] [--arch cpu]

A small packing is prepared briefly (``preparation.duration`` = 5 tau) and sheared
(:meth:`Simulation.start_shear`); every picture then advances ``S`` steps of
:meth:`Engine.advance` and is drawn by the offscreen
:class:`~activegran.render.raster.SnapshotRenderer`, with a caption band holding
I, A, the strain and the mean over the frame's steps of
``mu = -sigma_xy / P``, ``phi`` and ``delta_Z = 3 + zeta - Z`` (docs/model.md section 6).

:class:`DemoLoop` is that loop (``step_frame``, ``picture``, ``set_activity``,
``set_inertial_number``); the window and ``--offscreen`` both drive it, so they
show the same pictures.

Window (``ti.GUI``): sliders for the activity A (0 .. 1) and log10 I; keys
Up/Down multiply I by 10^(1/4), Left/Right change A by 0.05, space pauses,
q or Esc quits.  Without a display it prints one line (no display found: use
``--offscreen OUT.mp4``) and exits with code 2.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

ACTIVITY_RANGE = (0.0, 1.0)              # the activity slider (docs/model.md section 1 sweeps)
LOG_INERTIAL_RANGE = (-3.0, math.log10(0.32))   # the log10 I slider
INERTIAL_KEY_FACTOR = 10.0**0.25
ACTIVITY_KEY_STEP = 0.05
SIDE_PANEL = 200                         # ti.GUI draws its 200 px wide widgets at the right edge
SIDE_COLOUR = (245, 245, 245)
NO_DISPLAY = "no display found: use --offscreen OUT.mp4 to write the demo as a video instead"


class NoDisplayError(RuntimeError):
    """No window can be opened (no DISPLAY, or the GUI failed to start)."""


class DemoLoop:
    """One sheared system, advanced and drawn picture by picture.

    particles, inertial_number, activity, seed: the run (docs/model.md sections 1-2);
    steps_per_frame: engine steps between pictures; width: picture width [px];
    preparation: compression time [tau] before the shear starts; overrides:
    further ``{"section.key": value}`` config entries.
    """

    def __init__(
        self,
        particles: int = 300,
        inertial_number: float = 0.05,
        activity: float = 0.0,
        *,
        steps_per_frame: int = 400,
        width: int = 800,
        seed: int = 1,
        preparation: float = 5.0,
        arch: str = "cpu",
        arrows: bool = False,
        overrides: dict | None = None,
    ):
        from activegran import config

        if int(steps_per_frame) < 1:
            raise ValueError(f"--steps-per-frame {steps_per_frame} must be at least 1")
        settings = {
            "system.particles": int(particles),
            "system.seed": int(seed),
            "flow.inertial_number": float(inertial_number),
            "flow.activity": float(activity),
            "preparation.duration": float(preparation),
            "engine.arch": arch,
        }
        settings.update(overrides or {})
        self.config = config.load(None, settings)
        self.steps_per_frame = int(steps_per_frame)
        self.paused = False
        # Taichi starts here, on the asked arch, before the renderer or the engine need it.
        from activegran import backend
        from activegran.render.raster import SnapshotRenderer

        backend.init(self.config.engine.arch, threads=self.config.engine.threads or None,
                     precision=self.config.engine.precision)
        self.renderer = SnapshotRenderer(int(width), arrows=arrows)
        self._sim = None
        self._readout = None

    # ------------------------------------------------------------------ set-up
    def start(self, progress: bool = False) -> DemoLoop:
        """Build the simulation, prepare it and start the shear (a few seconds); returns self."""
        if self._sim is None:
            from activegran.simulation import Simulation

            sim = Simulation(self.config)
            sim.prepare(progress=progress)
            sim.start_shear()
            self._sim = sim
            self._readout = self._readout_from(sim.engine.instant()[0])
        return self

    @property
    def sim(self):
        """The :class:`~activegran.simulation.Simulation` (built and prepared on first use)."""
        return self.start()._sim

    @property
    def picture_shape(self) -> tuple[int, int, int]:
        """(height, width, 3) of every :meth:`picture` (known before :meth:`start`)."""
        from activegran.render.commands import caption_band

        height, width, _ = self.renderer.shape
        band = caption_band(np.zeros((height, width, 3), np.uint8), "x\nx").shape[0] - height
        return (height + band, width, 3)

    # ------------------------------------------------------------------ the loop
    @property
    def inertial_number(self) -> float:
        return self.sim.configs[0].flow.inertial_number

    @property
    def activity(self) -> float:
        return self.sim.configs[0].flow.activity

    def set_activity(self, activity: float) -> None:
        """A = F/(P d) from now on (the force changes at the next step)."""
        activity = float(activity)
        if abs(activity - self.activity) > 1e-12:
            self.sim.set_flow(0, activity=activity)

    def set_inertial_number(self, inertial_number: float) -> None:
        """I = gamma_dot d sqrt(rho/P) from now on (shear rate and barostat time follow)."""
        inertial_number = float(inertial_number)
        if abs(inertial_number - self.inertial_number) > 1e-12 * inertial_number:
            self.sim.set_flow(0, inertial_number=inertial_number)

    def step_frame(self) -> dict:
        """Advance ``steps_per_frame`` steps (unless paused); returns :meth:`readout`."""
        from activegran.observables import interval_mean

        engine = self.sim.engine
        if not self.paused:
            before, steps_before = engine.running_sums()
            engine.advance(self.steps_per_frame)
            self.sim.check_health(stage="demo")   # (may move it to wider rows: same sums)
            after, steps_after = self.sim.engine.running_sums()
            mean = interval_mean(before[0], steps_before[0], after[0], steps_after[0])
            if mean is not None:
                self._readout = self._readout_from(mean)
        return self.readout()

    def readout(self) -> dict:
        """mu, phi, Z, zeta, delta_Z (means over the last frame's steps), strain, time, I, A."""
        self.start()
        engine = self.sim.engine
        values = dict(self._readout)
        values.update(
            strain=float(engine.strain[0]),
            time=float(engine.time[0]),
            inertial_number=self.inertial_number,
            activity=self.activity,
        )
        return values

    def caption(self) -> str:
        r = self.readout()
        head = (
            f"I = {r['inertial_number']:.3g}   A = {r['activity']:.2f}   "
            f"\u03b3 = {r['strain']:.3f}   t = {r['time']:.1f} \u03c4"
        )
        if self.paused:
            head += "   (paused)"
        values = (
            f"\u03bc = {r['mu']:.3f}   \u03c6 = {r['phi']:.3f}   "
            f"\u03b4Z = {r['delta_z']:+.2f}   "
            f"(Z = {r['coordination']:.2f}, \u03b6 = {r['sliding_fraction']:.2f})"
        )
        return head + "\n" + values

    def picture(self) -> np.ndarray:
        """The present state with its caption band: (H, W, 3) uint8."""
        from activegran.render.commands import caption_band

        return caption_band(self.renderer.render(self.sim.frame(0)), self.caption())

    # ------------------------------------------------------------------ helpers
    def _readout_from(self, row) -> dict:
        from activegran.observables import from_means

        v = from_means(row, self.config.flow.pressure)
        return {k: float(v[k]) for k in ("mu", "phi", "coordination", "sliding_fraction",
                                         "delta_z")}


# ---------------------------------------------------------------------- offscreen
def run_offscreen(loop: DemoLoop, path, frames: int = 120, fps: float = 20.0, progress: bool = True):
    """``frames`` pictures of the loop, streamed into an MP4/GIF at ``path``; returns the path."""
    from tqdm import tqdm

    from activegran.render.video import write_video

    if int(frames) < 1:
        raise ValueError(f"--frames {frames} must be at least 1")
    bar = tqdm(range(int(frames)), desc="demo", unit="frame", disable=not progress, file=sys.stderr,
               leave=False)

    def pictures():
        for _ in bar:
            loop.step_frame()
            yield loop.picture()

    try:
        return write_video(pictures(), path, fps=fps)
    finally:
        bar.close()


# ---------------------------------------------------------------------- window
def open_window(width: int, height: int, show: bool = True):
    """A ``ti.GUI`` of the picture size plus the widget panel; NoDisplayError if none can open."""
    if show and not has_display():
        raise NoDisplayError(NO_DISPLAY)
    from activegran import backend

    ti = backend.init(backend.current_arch() or "cpu")
    ti.set_logging_level("critical")  # Taichi logs its own error when no window opens
    try:
        return ti.GUI("activegran demo", res=(int(width) + SIDE_PANEL, int(height)),
                      background_color=0xF5F5F5, show_gui=show)
    except Exception as exc:  # Taichi raises RuntimeError (X11) and others per platform
        raise NoDisplayError(NO_DISPLAY) from exc
    finally:
        ti.set_logging_level(os.environ.get("TI_LOG_LEVEL", "warn"))


def has_display() -> bool:
    """Whether a window could open: always on Windows/macOS, with DISPLAY (X11) elsewhere."""
    if sys.platform.startswith(("win", "darwin")):
        return True
    return bool(os.environ.get("DISPLAY"))


class WindowView:
    """The ``ti.GUI`` side of the demo: sliders, keys, and the loop's pictures."""

    def __init__(self, loop: DemoLoop, gui):
        self.loop = loop
        self.gui = gui
        self.activity_slider = gui.slider("activity A", *ACTIVITY_RANGE, 0.01)
        self.inertial_slider = gui.slider("log10 I", *LOG_INERTIAL_RANGE, 0.05)
        self.inertial_label = gui.label("I")
        gui.fps_limit = 30  # no busy loop while paused
        self._sync_sliders()

    def _sync_sliders(self) -> None:
        self.activity_slider.value = self.loop.activity
        self.inertial_slider.value = math.log10(self.loop.inertial_number)
        self.inertial_label.value = self.loop.inertial_number
        self._shown = (self.activity_slider.value, self.inertial_slider.value)

    def handle_input(self) -> bool:
        """Keys and sliders -> the loop; False when the user asked to quit."""
        gui, loop = self.gui, self.loop
        for event in gui.get_events(gui.PRESS):
            if event.key in (gui.ESCAPE, "q", gui.EXIT):
                return False
            if event.key == gui.SPACE:
                loop.paused = not loop.paused
            elif event.key in (gui.UP, gui.DOWN):
                factor = INERTIAL_KEY_FACTOR if event.key == gui.UP else 1.0 / INERTIAL_KEY_FACTOR
                low, high = (10.0**v for v in LOG_INERTIAL_RANGE)
                loop.set_inertial_number(min(high, max(low, loop.inertial_number * factor)))
                self._sync_sliders()
            elif event.key in (gui.LEFT, gui.RIGHT):
                step = ACTIVITY_KEY_STEP if event.key == gui.RIGHT else -ACTIVITY_KEY_STEP
                loop.set_activity(min(ACTIVITY_RANGE[1], max(ACTIVITY_RANGE[0], loop.activity + step)))
                self._sync_sliders()
        activity, log_inertial = self.activity_slider.value, self.inertial_slider.value
        if (activity, log_inertial) != self._shown:  # the user moved a slider
            if activity != self._shown[0]:
                loop.set_activity(round(activity, 4))
            if log_inertial != self._shown[1]:
                loop.set_inertial_number(10.0 ** round(log_inertial, 4))
            self._sync_sliders()
        return gui.running

    def show(self, picture: np.ndarray) -> None:
        """Put the picture (with the side panel for the widgets) in the window."""
        height, width = picture.shape[:2]
        canvas = np.empty((height, width + SIDE_PANEL, 3), np.uint8)
        canvas[:, :width] = picture
        canvas[:, width:] = SIDE_COLOUR
        gui = self.gui
        gui.set_image(np.ascontiguousarray(canvas[::-1].transpose(1, 0, 2)))  # GUI: x right, y up
        left = (width + 8) / (width + SIDE_PANEL)
        help_lines = ("space: pause", "Up/Down: I * or / 1.78", "Right/Left: A + or - 0.05",
                      "q / Esc: quit")  # ASCII: the GUI's own font
        for k, line in enumerate(help_lines):  # bottom of the side panel, 20 px apart
            row = (10 + 20 * (len(help_lines) - k)) / height
            gui.text(line, (left, row), font_size=15, color=0x202020)
        gui.show()

    def run(self, max_frames: int | None = None) -> int:
        """Until the user quits (or ``max_frames`` pictures); returns the number shown."""
        shown = 0
        while max_frames is None or shown < max_frames:
            if not self.handle_input():
                break
            self.loop.step_frame()
            self.show(self.loop.picture())
            shown += 1
        return shown


# ---------------------------------------------------------------------- command line
def add_demo_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``demo`` to an argparse sub-parser set; returns the new parser."""
    p = subparsers.add_parser(
        "demo",
        help="live teaching view: a small sheared packing, A and I changeable while it runs",
        description="Live view of a small sheared packing (docs/model.md section 8); "
        "--offscreen writes the same pictures to a video.",
    )
    p.add_argument("-N", "--particles", type=int, default=300, help="number of disks (default 300)")
    p.add_argument("-I", "--inertial-number", type=float, default=0.05, help="inertial number (default 0.05)")
    p.add_argument("-A", "--activity", type=float, default=0.0, help="activity A = F/(P d) (default 0)")
    p.add_argument("--offscreen", metavar="OUT.mp4", help="no window: write --frames pictures to MP4/GIF")
    p.add_argument("--frames", type=int, default=120, help="pictures written with --offscreen (default 120)")
    p.add_argument("--steps-per-frame", type=int, default=400, help="engine steps per picture (default 400)")
    p.add_argument("--width", type=int, default=800, help="picture width in pixels (default 800)")
    p.add_argument("--fps", type=float, default=20.0, help="video frames per second (default 20)")
    p.add_argument("--seed", type=int, default=1, help="seed of the initial state")
    p.add_argument("--preparation", type=float, default=5.0, help="compression time [tau] (default 5)")
    p.add_argument("--arrows", action="store_true", help="draw the orientation e_i of every disk")
    p.add_argument("--arch", choices=("cpu", "cuda"), default="cpu", help="Taichi backend")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.set_defaults(handler=demo_main)
    return p


def demo_main(args) -> int:
    """Run ``activegran demo`` from parsed arguments; exit code (2: no display)."""
    quiet = getattr(args, "quiet", False)
    if args.offscreen is not None:
        from activegran.render.video import VIDEO_SUFFIXES, ffmpeg_available

        path = args.offscreen
        suffix = os.path.splitext(str(path))[1].lower()
        if suffix not in VIDEO_SUFFIXES:
            raise ValueError(f"--offscreen {path}: unsupported file type {suffix or '(none)'!r}: "
                             "use a .mp4 or .gif name")
        if suffix == ".mp4" and not ffmpeg_available():
            raise ValueError(f"--offscreen {path}: ffmpeg not found: pip install imageio-ffmpeg, "
                             "or write a .gif")
        if int(args.frames) < 1:
            raise ValueError(f"--frames {args.frames} must be at least 1")
    elif not has_display():  # before Taichi starts: fail fast
        print(f"activegran demo: {NO_DISPLAY}", file=sys.stderr)
        return 2
    loop = DemoLoop(
        args.particles, args.inertial_number, args.activity, steps_per_frame=args.steps_per_frame,
        width=args.width, seed=args.seed, preparation=args.preparation, arch=args.arch,
        arrows=args.arrows,
    )
    if args.offscreen is None:
        height, width, _ = loop.picture_shape
        try:
            gui = open_window(width, height)
        except NoDisplayError as exc:
            print(f"activegran demo: {exc}", file=sys.stderr)
            return 2
    if not quiet:
        print(f"activegran demo: preparing {args.particles} grains ...", file=sys.stderr)
    loop.start(progress=not quiet)
    if args.offscreen is not None:
        written = run_offscreen(loop, args.offscreen, frames=args.frames, fps=args.fps, progress=not quiet)
        if not quiet:
            print(f"wrote demo video: {written} ({args.frames} frames)")
        return 0
    WindowView(loop, gui).run()
    return 0


__all__ = ["DemoLoop", "NoDisplayError", "WindowView", "add_demo_parser", "demo_main", "has_display",
           "open_window", "run_offscreen"]
