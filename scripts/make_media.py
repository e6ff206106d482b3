"""Make the example pictures in media/ (docs/model.md section 8): below and above the rigidity transition.

    python scripts/make_media.py [-o media] [-N 400] [-I 0.05] [--activities 0 0.6]
                                 [--strain 4] [--width 1024] [--video-width 720] [--video-quality 4]
                                 [--video-frames 50] [--arrows] [--keep-runs DIR [--reuse-runs]]

Runs one system per activity (one batched Simulation; the systems share the seed,
so they start from the same prepared packing) into run files in a temporary
directory (or ``--keep-runs DIR``), then draws from each run file, through the
code of ``activegran render``:

- ``snapshot_I<I>_A<A>.png``: the last frame, delta_Z_i colours, caption band (with
  ``--arrows``: the body axis e_i of every disk);
- ``kymograph_I<I>_A<A>.png``: delta_Z_i along y = 0 against time;
- ``delta_z_histogram_I<I>.png``: the per-grain delta_Z_i distribution of every run, from
  the sampled histograms after the transient (a quarter of the strain);
- ``shear_I<I>_A<A>.mp4``: every saved frame of the most active run (<= 60 frames).

For each file it prints the equivalent command line (``activegran run`` for the
run file, ``activegran render`` for the picture) and the file size.  The systems
of a batch share kernel launches, not state, so each is a run of the printed
command (its trajectory can differ by rounding, as the neighbour grid is sized for
the batch; the statistics do not).  ``--reuse-runs`` only draws, from the run files already in
``--keep-runs DIR`` (to change a picture without simulating again).  Default cost:
N = 400, strain 4 at I = 0.05 is about 2.5e5 steps per system after 6e4 steps of
preparation (about 3 minutes, both systems together, on 2 loaded CPU cores).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import tempfile
from pathlib import Path

from activegran import config, io
from activegran.render.commands import render_run

MAX_VIDEO_FRAMES = 60


def run_settings(particles, inertial_number, activity, strain, video_frames) -> dict:
    """The config overrides of one example run (as ``--set`` and flags of ``activegran run``)."""
    return {
        "system.particles": int(particles),
        "flow.inertial_number": float(inertial_number),
        "flow.activity": float(activity),
        "run.strain": float(strain),
        "run.transient_strain": 0.25 * float(strain),  # the averages are not what media show
        "run.frame_interval": float(strain) / int(video_frames),
        "run.kymograph_interval": float(strain) / 400.0,
    }


def run_command(settings: dict, output: Path) -> str:
    flags = {"system.particles": "-N", "flow.inertial_number": "-I", "flow.activity": "-A",
             "run.strain": "--strain", "run.transient_strain": "--transient"}
    words = ["activegran", "run"]
    for key, value in settings.items():
        if key in flags:
            words += [flags[key], f"{value:g}"]
        else:
            words += ["--set", f"{key}={value:g}"]
    return shlex.join(words + ["-o", str(output)])


def tag(inertial_number: float, activity: float) -> str:
    return f"I{inertial_number:g}_A{activity:g}"


def steady_histogram(path) -> tuple:
    """(bin edges, probability density) of the per-grain delta_Z_i over the samples after
    the run's transient (``observables/delta_z_histogram``, one histogram per sample)."""
    import tomllib

    import numpy as np

    from activegran.operations import DZ_BINS

    transient = tomllib.loads(io.read_config_text(path))["run"]["transient_strain"]
    with io.open_run(path) as f:
        shear_rate = float(f["parameters"].attrs["shear_rate"])
        g = f["observables/delta_z_histogram"]
        counts, time = g["value"][:], g["time"][:]
    keep = shear_rate * time >= transient
    total = counts[keep].sum(axis=0).astype(float)
    return DZ_BINS, total / (total.sum() * np.diff(DZ_BINS))


def delta_z_histograms(paths, activities, inertial_number, out: Path):
    """One figure: the per-grain delta_Z_i distributions of the runs, side by side as steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for path, activity in zip(paths, activities):
        edges, density = steady_histogram(path)
        ax.stairs(density, edges, label=f"A = {activity:g}", linewidth=1.8)
    ax.axvline(0.0, color="0.5", linewidth=0.8)
    ax.axvspan(1.75, 2.25, color="0.9", zorder=0, label="near 2")
    ax.set_xlabel(r"per-grain $\delta Z_i = 3 + \zeta_i - Z_i$")
    ax.set_ylabel("probability density")
    ax.set_title(f"I = {inertial_number:g}: hyperstatic < 0 < hypostatic")
    ax.legend(frameon=False)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("-o", "--output", default="media", help="folder of the pictures (default media)")
    p.add_argument("-N", "--particles", type=int, default=400)
    p.add_argument("-I", "--inertial-number", type=float, default=0.05)
    p.add_argument("--activities", type=float, nargs="+", default=[0.0, 0.6])
    p.add_argument("--strain", type=float, default=4.0)
    p.add_argument("--width", type=int, default=1024, help="snapshot and kymograph width [px]")
    p.add_argument("--video-width", type=int, default=720, help="video width [px] (keeps the MP4 small)")
    p.add_argument("--video-quality", type=float, default=4.0,
                   help="MP4 quality 0..10 (default 4: under 2 MB for 50 frames at 720 px)")
    p.add_argument("--video-frames", type=int, default=50, help=f"frames of the MP4 (<= {MAX_VIDEO_FRAMES})")
    p.add_argument("--arrows", action="store_true", help="draw the orientation e_i on the snapshots")
    p.add_argument("--keep-runs", metavar="DIR", help="write the run files here instead of a temp dir")
    p.add_argument("--reuse-runs", action="store_true", help="draw from the run files in --keep-runs DIR")
    a = p.parse_args(argv)
    if a.reuse_runs and not a.keep_runs:
        p.error("--reuse-runs needs --keep-runs DIR (where the run files are)")
    if not 1 <= a.video_frames < MAX_VIDEO_FRAMES:
        p.error(f"--video-frames must be 1 .. {MAX_VIDEO_FRAMES - 1} (frame 0 is saved too)")
    out = Path(a.output)
    out.mkdir(parents=True, exist_ok=True)

    from activegran.simulation import Simulation

    with tempfile.TemporaryDirectory(prefix="activegran_media_") as scratch:
        runs = Path(a.keep_runs) if a.keep_runs else Path(scratch)
        runs.mkdir(parents=True, exist_ok=True)
        settings = [run_settings(a.particles, a.inertial_number, activity, a.strain, a.video_frames)
                    for activity in a.activities]
        paths = [runs / f"run_{tag(a.inertial_number, activity)}.h5" for activity in a.activities]
        for s, path in zip(settings, paths):
            print(f"run file {path}:\n  {run_command(s, Path(path.name))}", flush=True)
        if a.reuse_runs:
            missing = [str(path) for path in paths if not path.exists()]
            if missing:
                p.error(f"--reuse-runs: missing {', '.join(missing)}: run once without --reuse-runs")
            summaries = [io.read_summary(path) for path in paths]
        else:
            sim = Simulation([config.load(None, s) for s in settings])
            summaries = sim.run(outputs=[str(path) for path in paths], progress=True)
        for activity, summary in zip(a.activities, summaries):
            print(f"A = {activity:g}: mu = {float(summary['mu']):.3f}, phi = {float(summary['phi']):.3f}, "
                  f"delta_Z = {float(summary['delta_z']):.3f} (strain {a.strain * 0.25:g} .. {a.strain:g})")

        made = []
        for activity, path in zip(a.activities, paths):
            name = tag(a.inertial_number, activity)
            snapshot, kymograph = out / f"snapshot_{name}.png", out / f"kymograph_{name}.png"
            render_run(path, snapshot=snapshot, kymograph=kymograph, width=a.width, arrows=a.arrows,
                       progress=False)
            command = ["activegran", "render", path.name, "--snapshot", str(snapshot),
                       "--kymograph", str(kymograph), "--width", str(a.width)]
            made.append(((snapshot, kymograph), shlex.join(command + ["--arrows"] * a.arrows)))
        histogram = out / f"delta_z_histogram_I{a.inertial_number:g}.png"
        delta_z_histograms(paths, a.activities, a.inertial_number, histogram)
        made.append(((histogram,), "scripts/make_media.py (observables/delta_z_histogram of the run files)"))
        most_active = max(range(len(paths)), key=lambda k: a.activities[k])
        name = tag(a.inertial_number, a.activities[most_active])
        movie = out / f"shear_{name}.mp4"
        render_run(paths[most_active], video=movie, width=a.video_width, fps=12.0, quality=a.video_quality,
                   progress=True)
        command = ["activegran", "render", paths[most_active].name, "--video", str(movie),
                   "--width", str(a.video_width), "--fps", "12", "--quality", f"{a.video_quality:g}"]
        made.append(((movie,), shlex.join(command)))

        print("\nmade:")
        for files, command in made:
            for f in files:
                print(f"  {f}  ({f.stat().st_size / 1024:.0f} KiB)")
            print(f"    {command}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
