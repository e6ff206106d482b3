"""Colours of the drawn lines (disk edges, arrows, outline, text) and the font of captions.

Pillow (and matplotlib's DejaVu Sans, when installed) are imported only when a font is
asked for. No Taichi here.
"""

from functools import lru_cache
from pathlib import Path

EDGE_COLOUR = (60, 60, 60)
ARROW_COLOUR = (15, 15, 15)
OUTLINE_COLOUR = (40, 40, 40)
TEXT_COLOUR = (20, 20, 20)


def font(size: int):
    """A TrueType font of ``size`` px: matplotlib's DejaVu Sans (has "δ"), else Pillow's."""
    try:
        from PIL import ImageFont
    except ImportError as exc:
        raise RuntimeError("Pillow is needed to draw text: pip install pillow") from exc
    return _font_cached(int(size), ImageFont)


@lru_cache(maxsize=32)
def _font_cached(size, image_font):
    try:
        import matplotlib

        return image_font.truetype(
            str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"), size
        )
    except (ImportError, OSError):
        return image_font.load_default(size=size)
