"""``activegran render``: pictures and videos of a run file (docs/model.md section 8).

    activegran render RUN.h5 [--snapshot OUT.png] [--frame INDEX] [--kymograph OUT.png]
                             [--profile-kymograph OUT.png]
                             [--video OUT.mp4|OUT.gif] [--kymograph-video OUT.mp4|OUT.gif]
                             [--width 1024] [--arrows] [--fps 20] [--quality 8] [--no-caption] [--quiet]

- ``--snapshot``: frame ``--frame`` (default: the last saved one) drawn by
  :class:`~activegran.render.raster.SnapshotRenderer`, captioned with the run's
  ``N, I, A`` and the frame's time, strain, ``mu`` and ``phi``.
- ``--kymograph``: the labelled spatio-temporal diagram of the file's
  ``observables/kymograph`` lines (delta_Z_i along ``y = 0``, time down).
- ``--video``: every saved frame, streamed (one frame in memory at a time), with
  the same caption; a progress bar on stderr.
- ``--kymograph-video``: the kymograph growing line by line.
- ``--profile-kymograph``: the space-time diagram of the profiles along y
  (:mod:`~activegran.render.profiles`): ``phi(y, t)``, ``u_x(y, t)``, the banded samples.

Caption values: the strain is ``gamma_dot * t`` (the run's shear rate, stored in
``/parameters``); ``mu`` and ``phi`` are the sampled observables interpolated
linearly at the frame time (each sample is an average over the interval that
ends at its time).  Before the first sample they take its value, for at most
one sampling interval; further out they are left off (``phi`` then comes from
the frame's own box and diameters).

Every problem (missing or foreign file, no frames or no kymograph, frame out of
range, unknown extension, MP4 without ffmpeg) raises :class:`ValueError` with a
one-line message naming the problem and its fix, before any picture is made.
"""

from __future__ import annotations

import argparse
import math
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from activegran import io
from activegran.frame import Frame

PICTURE_SUFFIXES = (".png",)
VIDEO_SUFFIXES = (".mp4", ".gif")
KYMOGRAPH_FIGURE_INCHES = (8.0, 6.0)
MIN_WIDTH, MAX_WIDTH = 64, 8192  # pixels of a picture (8192^2 RGB: 200 MB)


def add_render_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``render`` to an argparse sub-parser set; returns the new parser."""
    p = subparsers.add_parser(
        "render",
        help="pictures and videos of a run file (snapshot, kymograph, MP4/GIF)",
        description="Pictures of a run file (docs/model.md section 8). Give at least one output.",
    )
    p.add_argument("run_file", help="run file (H5MD) written by `activegran run`")
    p.add_argument("--snapshot", metavar="OUT.png", help="picture of one saved frame")
    p.add_argument("--frame", type=int, default=-1, metavar="INDEX",
                   help="frame of the snapshot, negative counts from the end (default -1: last)")
    p.add_argument("--kymograph", metavar="OUT.png", help="labelled kymograph of delta_Z_i along y = 0")
    p.add_argument("--profile-kymograph", metavar="OUT.png",
                   help="space-time diagram of the profiles phi(y, t) and u_x(y, t) along y, "
                        "with the banded samples and the gas fraction")
    p.add_argument("--video", metavar="OUT.mp4|OUT.gif", help="video of every saved frame")
    p.add_argument("--kymograph-video", metavar="OUT.mp4|OUT.gif", help="video of the growing kymograph")
    p.add_argument("--width", type=int, default=1024, help="picture width in pixels (default 1024)")
    p.add_argument("--arrows", action="store_true", help="draw the orientation e_i of every disk")
    p.add_argument("--fps", type=float, default=20.0, help="video frames per second (default 20)")
    p.add_argument("--quality", type=float, default=8.0,
                   help="MP4 quality, 0 (smallest file) .. 10 (best), imageio-ffmpeg's scale (default 8)")
    p.add_argument("--no-caption", action="store_true",
                   help="no caption band (N, I, A, t, strain, mu, phi) above snapshots and video frames")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no 'wrote' lines")
    p.set_defaults(handler=render_main)
    return p


def render_main(args) -> int:
    """Run ``activegran render`` from parsed arguments; prints one line per file written."""
    written = render_run(
        args.run_file,
        snapshot=args.snapshot,
        frame=args.frame,
        kymograph=args.kymograph,
        profile_kymograph=getattr(args, "profile_kymograph", None),
        video=args.video,
        kymograph_video=args.kymograph_video,
        width=args.width,
        arrows=args.arrows,
        fps=args.fps,
        quality=getattr(args, "quality", 8.0),
        caption=not getattr(args, "no_caption", False),
        progress=not getattr(args, "quiet", False),
    )
    if not getattr(args, "quiet", False):
        for what, path in written.items():
            print(f"wrote {what.replace('_', ' ')}: {path}")
    return 0


# --------------------------------------------------------------------------- the run file
@dataclass
class RunPictureData:
    """What the pictures need from a run file, read once (frames are read one at a time)."""

    path: Path
    frames: int
    shear_rate: float | None
    particles: int
    inertial_number: float | None
    activity: float | None
    series: dict  # name -> (time, value) for mu, phi
    lx: float | None

    @classmethod
    def read(cls, path) -> RunPictureData:
        path = Path(path)
        if not path.exists():
            raise ValueError(f"run file {path} does not exist: give a .h5 file written by `activegran run`")
        if path.is_dir():
            raise ValueError(f"{path} is a directory: give a .h5 run file written by `activegran run`")
        with io.open_run(path) as f:
            grains = f["particles/grains"]
            frames = int(grains["position/value"].shape[0]) if "position" in grains else 0
            particles = int(grains["diameter"].shape[0])
            rate = f["parameters"].attrs.get("shear_rate")
            shear_rate = float(rate) if rate is not None and float(rate) > 0 else None
            lx = None
            if "box/edges/value" in grains and grains["box/edges/value"].shape[0]:
                lx = float(grains["box/edges/value"][-1][0, 0])
            observables = f["observables"]
            series = {
                name: (observables[name]["time"][:], observables[name]["value"][:])
                for name in ("mu", "phi")
                if name in observables
            }
            if lx is None and "box_lx" in observables and observables["box_lx/value"].shape[0]:
                lx = float(observables["box_lx/value"][-1])
            config_text = f["parameters/config"][()] if "parameters/config" in f else b""
        flow = _flow_section(config_text)
        return cls(
            path=path,
            frames=frames,
            shear_rate=shear_rate,
            particles=particles,
            inertial_number=flow.get("inertial_number"),
            activity=flow.get("activity"),
            series=series,
            lx=lx,
        )

    def require_frames(self) -> None:
        if self.frames == 0:
            raise ValueError(
                f"{self.path} holds no saved frames: re-run with frames on "
                "(e.g. --set run.frame_interval=0.5) to draw snapshots or videos"
            )

    def frame_index(self, index: int) -> int:
        """``index`` (negative from the end) checked against the saved frames."""
        self.require_frames()
        if not -self.frames <= index < self.frames:
            raise ValueError(
                f"--frame {index} is out of range: {self.path} holds {self.frames} frames "
                f"(use 0 .. {self.frames - 1}, or -1 for the last)"
            )
        return index % self.frames

    def frame(self, index: int) -> Frame:
        return io.read_frame(self.path, index)

    def strain(self, frame: Frame) -> float:
        """The frame's strain: gamma_dot * t (exact at constant I), else what the reader gives."""
        if self.shear_rate is not None:
            return self.shear_rate * frame.time
        return frame.strain

    def value_at(self, name: str, time: float) -> float | None:
        """Observable ``name`` interpolated at ``time`` (None outside the sampled range)."""
        if name not in self.series:
            return None
        times, values = self.series[name]
        if times.size == 0:
            return None
        interval = float(np.max(np.diff(times))) if times.size > 1 else float(times[0])
        slack = 1e-6 * max(interval, abs(float(times[-1])))  # rounding of the stored times
        if time < times[0] - interval - slack or time > times[-1] + slack:
            return None
        return float(np.interp(time, times, values))

    def caption(self, frame: Frame) -> str:
        """Two lines: the run (N, I, A), then t, strain, mu, phi at the frame."""
        head = [f"N = {self.particles}"]
        if self.inertial_number is not None:
            head.append(f"I = {self.inertial_number:g}")
        if self.activity is not None:
            head.append(f"A = {self.activity:g}")
        mu = self.value_at("mu", frame.time)
        phi = self.value_at("phi", frame.time)
        if phi is None:
            phi = float(np.sum(np.pi * np.asarray(frame.diameter) ** 2 / 4.0) / frame.box.area)
        values = [f"t = {frame.time:.2f} \u03c4", f"\u03b3 = {self.strain(frame):.3f}"]
        if mu is not None:
            values.append(f"\u03bc = {mu:.3f}")
        values.append(f"\u03c6 = {phi:.3f}")
        return "   ".join(head) + "\n" + "   ".join(values)

    def title(self) -> str:
        parts = [f"N = {self.particles}"]
        if self.inertial_number is not None:
            parts.append(f"I = {self.inertial_number:g}")
        if self.activity is not None:
            parts.append(f"A = {self.activity:g}")
        return r"$\delta Z_i$ along $y = 0$:  " + ",  ".join(parts)

    def kymograph(self):
        """(lines (T, W), times (T,), lx) of the file's kymograph observable."""
        with io.open_run(self.path) as f:
            observables = f["observables"]
            if "kymograph" not in observables or observables["kymograph/value"].shape[0] == 0:
                raise ValueError(
                    f"{self.path} holds no kymograph lines (observables/kymograph): the run was "
                    "shorter than run.kymograph_interval; run longer or lower it "
                    "(e.g. --set run.kymograph_interval=0.02)"
                )
            lines = observables["kymograph/value"][:]
            times = observables["kymograph/time"][:]
        if self.lx is None:
            raise ValueError(f"{self.path} has neither box edges nor box_lx: cannot scale the x axis")
        return lines, times, self.lx


def _flow_section(config_text) -> dict:
    if isinstance(config_text, bytes):
        config_text = config_text.decode(errors="replace")
    try:
        flow = tomllib.loads(str(config_text)).get("flow", {})
    except ValueError:  # not TOML: the caption goes without I and A
        return {}
    if not isinstance(flow, dict):
        return {}
    return {k: float(v) for k, v in flow.items() if k in ("inertial_number", "activity")
            and isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)}


# --------------------------------------------------------------------------- outputs
def _check_output(path, suffixes, flag: str) -> Path:
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        names = " or ".join(suffixes)
        raise ValueError(
            f"{flag} {path}: unsupported file type {path.suffix or '(none)'!r}: use a {names} name"
        )
    if path.is_dir():
        raise ValueError(f"{flag} {path} is a directory: give a file name ending in {' or '.join(suffixes)}")
    return path


def _check_video_tool(path: Path, flag: str) -> None:
    from activegran.render.video import ffmpeg_available

    if path.suffix.lower() == ".mp4" and not ffmpeg_available():
        raise ValueError(
            f"{flag} {path}: ffmpeg not found: pip install imageio-ffmpeg, "
            f"or ask for a GIF ({path.with_suffix('.gif').name})"
        )


def render_run(
    run_file,
    *,
    snapshot=None,
    frame: int = -1,
    kymograph=None,
    profile_kymograph=None,
    video=None,
    kymograph_video=None,
    width: int = 1024,
    arrows: bool = False,
    fps: float = 20.0,
    quality: float = 8.0,
    caption: bool = True,
    progress: bool = True,
) -> dict:
    """Write the asked pictures of ``run_file``; returns {what: path written}.

    Everything is checked before anything is drawn (one-line ``ValueError``s).
    """
    outputs = dict(snapshot=snapshot, kymograph=kymograph, profile_kymograph=profile_kymograph,
                   video=video, kymograph_video=kymograph_video)
    if all(v is None for v in outputs.values()):
        raise ValueError(
            "nothing to render: give --snapshot OUT.png, --kymograph OUT.png, "
            "--profile-kymograph OUT.png, --video OUT.mp4 or --kymograph-video OUT.mp4"
        )
    if int(width) < MIN_WIDTH:
        raise ValueError(f"--width {width} is too small: use at least {MIN_WIDTH} pixels")
    if int(width) > MAX_WIDTH:
        raise ValueError(f"--width {width} is too large: use at most {MAX_WIDTH} pixels")
    if not 0 < fps < math.inf:
        raise ValueError(f"--fps {fps} must be a positive number (e.g. --fps 20)")
    if not 0 <= quality <= 10:
        raise ValueError(f"--quality {quality} is outside 0 .. 10 (imageio-ffmpeg's scale; default 8)")
    checks = (("snapshot", "--snapshot", PICTURE_SUFFIXES), ("kymograph", "--kymograph", PICTURE_SUFFIXES),
              ("profile_kymograph", "--profile-kymograph", PICTURE_SUFFIXES),
              ("video", "--video", VIDEO_SUFFIXES), ("kymograph_video", "--kymograph-video", VIDEO_SUFFIXES))
    paths = {}
    for key, flag, suffixes in checks:
        if outputs[key] is not None:
            paths[key] = _check_output(outputs[key], suffixes, flag)
            if "video" in key:
                _check_video_tool(paths[key], flag)
    data = RunPictureData.read(run_file)
    if "snapshot" in paths:
        frame = data.frame_index(int(frame))
    if "video" in paths:
        data.require_frames()
    kymo = data.kymograph() if ("kymograph" in paths or "kymograph_video" in paths) else None
    if "profile_kymograph" in paths:
        from activegran.render.profiles import read_profiles

        read_profiles(data.path)   # the file holds profiles: checked before drawing anything
    for path in paths.values():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"cannot write {path}: its folder {path.parent} cannot be made "
                             f"({exc.strerror or exc})") from None

    written = {}
    renderer = None
    if "snapshot" in paths or "video" in paths:
        from activegran.render.raster import SnapshotRenderer

        renderer = SnapshotRenderer(int(width), arrows=arrows)
    if "snapshot" in paths:
        written["snapshot"] = write_snapshot(data, frame, paths["snapshot"], renderer, caption)
    if "kymograph" in paths:
        written["kymograph"] = write_kymograph(data, kymo, paths["kymograph"], width)
    if "profile_kymograph" in paths:
        from activegran.render.profiles import render_profile_kymograph

        title = data.title().split(":", 1)[-1].strip()
        written["profile_kymograph"] = render_profile_kymograph(
            data.path, paths["profile_kymograph"], title=f"profiles along y:  {title}", width=width)
    if "video" in paths:
        written["video"] = write_run_video(data, paths["video"], renderer, fps, quality, caption, progress)
    if "kymograph_video" in paths:
        written["kymograph_video"] = write_growing_kymograph(
            data, kymo, paths["kymograph_video"], width, fps, quality
        )
    return written


def write_snapshot(data: RunPictureData, index: int, path: Path, renderer, caption: bool = True) -> Path:
    from PIL import Image

    frame = data.frame(index)
    picture = renderer.render(frame)
    if caption:
        picture = caption_band(picture, data.caption(frame))
    Image.fromarray(picture).save(path)
    return path


def caption_band(picture: np.ndarray, text: str) -> np.ndarray:
    """``picture`` with a band above it holding ``text`` (lines left-aligned): a new array.

    Unlike :func:`~activegran.render.video.draw_overlay` it covers no disk.  The band
    height depends only on the picture height and the number of lines, so every frame
    of a video gets the same size.
    """
    from PIL import Image, ImageDraw

    from activegran.render.raster import TEXT_COLOUR, font

    picture = np.ascontiguousarray(picture[..., :3])
    height, width = picture.shape[:2]
    size = max(10, round(max(height, width) / 48))
    text_font = font(size)
    lines = text.split("\n")
    spacing = round(0.3 * size)
    margin = max(4, size // 2)
    band_height = 2 * margin + len(lines) * round(1.2 * size) + (len(lines) - 1) * spacing
    band = Image.new("RGB", (width, band_height), tuple(int(c) for c in picture[0, 0]))
    ImageDraw.Draw(band).multiline_text(
        (margin, margin), "\n".join(lines), font=text_font, fill=TEXT_COLOUR, spacing=spacing
    )
    return np.concatenate([np.asarray(band), picture], axis=0)


def _kymograph_dpi(width: int) -> float:
    return max(40.0, int(width) / KYMOGRAPH_FIGURE_INCHES[0])


def write_kymograph(data: RunPictureData, kymo, path: Path, width: int) -> Path:
    from activegran.render.kymograph import render_kymograph

    lines, times, lx = kymo
    render_kymograph(
        lines, times, lx, path, title=data.title(), figure_size=KYMOGRAPH_FIGURE_INCHES,
        dpi=_kymograph_dpi(width),
    )
    return path


def write_run_video(data: RunPictureData, path: Path, renderer, fps: float, quality: float = 8.0,
                    caption: bool = True, progress: bool = True) -> Path:
    """Every saved frame, read and drawn one at a time (memory does not grow with frames)."""
    from tqdm import tqdm

    from activegran.render.video import write_video

    indices = tqdm(range(data.frames), desc="video", unit="frame", disable=not progress or data.frames < 2,
                   file=sys.stderr, leave=False)

    def pictures():
        for k in indices:
            frame = data.frame(k)
            picture = renderer.render(frame)
            yield caption_band(picture, data.caption(frame)) if caption else picture

    try:
        return write_video(pictures(), path, fps=fps, quality=quality)
    finally:
        indices.close()


def write_growing_kymograph(data: RunPictureData, kymo, path: Path, width: int, fps: float,
                            quality: float = 8.0, max_frames: int = 300) -> Path:
    """The kymograph growing to its full length in at most ``max_frames`` video frames.

    As :func:`~activegran.render.video.write_kymograph_video`, with the MP4 quality passed on.
    """
    from activegran.render.kymograph import GrowingKymograph
    from activegran.render.video import write_video

    lines, times, lx = kymo
    figure = GrowingKymograph(
        lines, times, lx, title=data.title(), figure_size=KYMOGRAPH_FIGURE_INCHES, dpi=_kymograph_dpi(width)
    )
    shown = np.unique(np.rint(np.linspace(1, figure.rows, min(figure.rows, max_frames))).astype(int))
    return write_video((figure.picture(rows) for rows in shown), path, fps=fps, quality=quality)


__all__ = ["RunPictureData", "add_render_parser", "caption_band", "render_main", "render_run"]
