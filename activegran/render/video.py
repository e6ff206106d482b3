"""Videos of snapshots and of growing kymographs (docs/model.md section 8): MP4, GIF as fallback.

Frames are streamed: each picture is encoded as soon as it arrives and then
dropped, so memory does not grow with the number of frames (MP4 through
imageio-ffmpeg, GIF through a small frame-by-frame writer on Pillow's GIF
encoder).  MP4 is H.264 (yuv420p), which needs even sizes: pictures are padded
by one repeated row/column where needed.  A ``.mp4`` path falls back to GIF
(same name, ``.gif``) with a one-line warning when ffmpeg is unavailable.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import numpy as np

from activegran.frame import Frame
from activegran.render import colormap
from activegran.render.kymograph import GrowingKymograph
from activegran.render.raster import TEXT_COLOUR, SnapshotRenderer, font

VIDEO_SUFFIXES = (".mp4", ".gif")


def ffmpeg_available() -> bool:
    """Whether imageio-ffmpeg can find an ffmpeg executable."""
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return False
    return True


def frame_caption(frame: Frame, mu: float | None = None) -> str:
    """``t``, strain ``gamma``, area fraction ``phi`` (docs/model.md section 6) and, if given, ``mu``."""
    diameter = np.asarray(frame.diameter, dtype=float)
    phi = np.sum(np.pi * diameter**2 / 4.0) / frame.box.area
    text = f"t = {frame.time:.2f} \u03c4   \u03b3 = {frame.strain:.3f}   \u03c6 = {phi:.3f}"
    if mu is not None:
        text += f"   \u03bc = {mu:.3f}"
    return text


def draw_overlay(picture: np.ndarray, text: str) -> np.ndarray:
    """``picture`` with ``text`` in its top-left corner on a translucent box (a new array)."""
    from PIL import Image, ImageDraw

    height = picture.shape[0]
    size = max(10, round(height / 40))
    text_font = font(size)
    image = Image.fromarray(np.ascontiguousarray(picture[..., :3])).convert("RGBA")
    layer = Image.new("RGBA", image.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(layer)
    margin = max(4, size // 2)
    box = draw.multiline_textbbox((margin, margin), text, font=text_font)
    pad = max(2, size // 4)
    draw.rectangle([box[0] - pad, box[1] - pad, box[2] + pad, box[3] + pad], fill=(255, 255, 255, 200))
    draw.multiline_text((margin, margin), text, font=text_font, fill=TEXT_COLOUR + (255,))
    return np.asarray(Image.alpha_composite(image, layer).convert("RGB"))


def pad_even(picture: np.ndarray) -> np.ndarray:
    """Repeat the last row/column where the height/width is odd (H.264, yuv420p)."""
    pad_rows, pad_columns = picture.shape[0] % 2, picture.shape[1] % 2
    if not (pad_rows or pad_columns):
        return picture
    return np.pad(picture, ((0, pad_rows), (0, pad_columns), (0, 0)), mode="edge")


def _as_picture(picture) -> np.ndarray:
    picture = np.asarray(picture)
    if picture.ndim != 3 or picture.shape[2] not in (3, 4) or picture.dtype != np.uint8:
        raise ValueError(
            f"video frames must be (H, W, 3) uint8 RGB arrays, got {picture.dtype} {picture.shape}"
        )
    return np.ascontiguousarray(picture[..., :3])


class _GifStream:
    """Frame-by-frame GIF writer: a global header, then per frame its own palette and delay.

    Same ``append_data``/``close`` interface as an imageio writer.
    """

    def __init__(self, path: Path, fps: float):
        self.path = path
        self.duration_ms = 1000.0 / fps
        self._file = None

    def append_data(self, picture: np.ndarray) -> None:
        from PIL import GifImagePlugin, Image

        indexed = Image.fromarray(picture).quantize(
            256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE
        )
        if self._file is None:
            self._file = open(self.path, "wb")
            header, _ = GifImagePlugin.getheader(indexed, info={"loop": 0})
            self._file.write(b"".join(header))
        for chunk in GifImagePlugin.getdata(indexed, duration=self.duration_ms, include_color_table=True):
            self._file.write(chunk)

    def close(self) -> None:
        if self._file is not None:
            self._file.write(b";")  # GIF trailer
            self._file.close()


def _open_writer(path: Path, fps: float, quality: float):
    if path.suffix.lower() == ".gif":
        return _GifStream(path, fps)
    import imageio.v2 as imageio

    return imageio.get_writer(
        str(path),
        format="FFMPEG",
        mode="I",
        fps=fps,
        codec="libx264",
        quality=quality,
        pixelformat="yuv420p",
        macro_block_size=2,
    )


def write_video(
    frames: Iterable[np.ndarray],
    path,
    fps: float = 20.0,
    overlay: Iterable[str] | Callable[[int], str] | None = None,
    quality: float = 8.0,
) -> Path:
    """Stream RGB pictures (H, W, 3) uint8 into an MP4 or GIF at ``path``.

    overlay: texts, one per frame (an iterable read alongside ``frames``), or a
    function of the frame index; drawn top-left.  quality: imageio-ffmpeg's
    0..10 scale (MP4 only).  All frames must have the size of the first.
    Returns the path written (``.gif`` instead of ``.mp4`` if ffmpeg is missing).
    """
    path = Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"unsupported video file {path.name!r}: use a .mp4 or .gif name")
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if path.suffix.lower() == ".mp4" and not ffmpeg_available():
        path = path.with_suffix(".gif")
        warnings.warn(
            f"ffmpeg not found (pip install imageio-ffmpeg): writing GIF {path} instead of MP4",
            RuntimeWarning,
            stacklevel=2,
        )
    texts = None
    if overlay is not None and not callable(overlay):
        texts = iter(overlay)
    writer = None
    size = None
    try:
        for index, picture in enumerate(frames):
            picture = _as_picture(picture)
            if overlay is not None:
                text = overlay(index) if texts is None else next(texts, None)
                if text:
                    picture = draw_overlay(picture, text)
            picture = pad_even(picture)
            if size is None:
                size = picture.shape
                writer = _open_writer(path, fps, quality)
            elif picture.shape != size:
                raise ValueError(
                    f"video frame {index} has size {picture.shape[:2]}, the first had {size[:2]}:"
                    " render all frames with one renderer"
                )
            writer.append_data(picture)
    finally:
        if writer is not None:
            writer.close()
    if size is None:
        raise ValueError("no frames to write: the frame iterable was empty")
    return path


def write_snapshot_video(
    frames: Iterable[Frame],
    path,
    renderer: SnapshotRenderer | None = None,
    fps: float = 20.0,
    overlay: bool | Callable[[Frame], str] = True,
    mu: Iterable[float] | None = None,
    width: int = 1024,
    arrows: bool | None = None,
) -> Path:
    """A video of snapshots (docs/model.md section 8), one per frame, streamed.

    renderer: reused if given, else one of ``width`` px is made.  overlay: True
    writes :func:`frame_caption` (time, strain, phi, and ``mu`` when an iterable
    of values is given alongside the frames), a function of the frame gives
    custom text, False none.
    """
    renderer = SnapshotRenderer(width) if renderer is None else renderer
    mu_values = iter(mu) if mu is not None else None

    def pictures() -> Iterator[np.ndarray]:
        for frame in frames:
            picture = renderer.render(frame, arrows)
            mu_value = next(mu_values, None) if mu_values is not None else None
            if callable(overlay):
                picture = draw_overlay(picture, overlay(frame))
            elif overlay:
                picture = draw_overlay(picture, frame_caption(frame, mu_value))
            yield picture

    return write_video(pictures(), path, fps=fps)


def write_kymograph_video(
    lines,
    times,
    lx: float,
    path,
    fps: float = 20.0,
    frame_count: int | None = None,
    *,
    colormap_name: str = colormap.DEFAULT_COLORMAP,
    background=colormap.BACKGROUND,
    title: str | None = None,
    figure_size: tuple[float, float] = (8.0, 6.0),
    dpi: int = 120,
) -> Path:
    """A growing kymograph (docs/model.md section 8): video frame k shows the lines up to its time.

    frame_count: number of video frames (default: one per line, at most 300),
    spread evenly over the lines; the last frame shows them all.
    """
    figure = GrowingKymograph(
        lines,
        times,
        lx,
        colormap_name=colormap_name,
        background=background,
        title=title,
        figure_size=figure_size,
        dpi=dpi,
    )
    if frame_count is None:
        frame_count = min(figure.rows, 300)
    if int(frame_count) < 1:
        raise ValueError(f"frame_count must be at least 1, got {frame_count}")
    shown = np.unique(np.rint(np.linspace(1, figure.rows, int(frame_count))).astype(int))
    return write_video((figure.picture(rows) for rows in shown), path, fps=fps)
