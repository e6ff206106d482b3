"""The delta_Z colour map (docs/model.md section 8): one 256-entry lookup table, sampled once.

Per-grain ``delta_Z_i = 3 + zeta_i - Z_i`` (docs/model.md section 6) runs from -3
(hyperstatic, six non-sliding contacts) to +3 (hypostatic, no contact).  It is
shown on a diverging map centred on 0, by default matplotlib's ``RdBu_r``:
negative (hyperstatic, "solid") is blue, positive (hypostatic, "liquid") is red,
0 is near-white.

Lookup rule (the exact one the pictures and the tests use): entry ``k`` of the
table is the colour map sampled at ``k/255``, i.e. at the value
``vmin + k*(vmax - vmin)/255``; a value ``v`` takes the nearest entry,

    k = clip(rint((v - vmin) / (vmax - vmin) * 255), 0, 255),

and NaN takes ``NAN_COLOUR``.  matplotlib is imported only inside the functions.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

DEFAULT_COLORMAP = "RdBu_r"
DELTA_Z_RANGE = (-3.0, 3.0)
LUT_SIZE = 256
BACKGROUND = (235, 235, 235)
NAN_COLOUR = (150, 150, 150)


def _matplotlib_colormap(name: str):
    try:
        import matplotlib
    except ImportError as exc:
        raise RuntimeError("matplotlib is needed to sample the colour map: pip install matplotlib") from exc
    try:
        return matplotlib.colormaps[name]
    except KeyError as exc:
        raise ValueError(
            f"unknown colour map {name!r}: use a matplotlib name such as 'RdBu_r' or 'coolwarm'"
        ) from exc


@lru_cache(maxsize=8)
def _lut_cached(name: str) -> np.ndarray:
    colormap = _matplotlib_colormap(name)
    rgba = colormap(np.linspace(0.0, 1.0, LUT_SIZE))
    table = np.rint(np.asarray(rgba)[:, :3] * 255.0).astype(np.uint8)
    table.setflags(write=False)
    return table


def lut(name: str = DEFAULT_COLORMAP) -> np.ndarray:
    """The (256, 3) uint8 lookup table of colour map ``name`` (read-only, cached)."""
    return _lut_cached(str(name))


def lut_index(values, vmin: float = DELTA_Z_RANGE[0], vmax: float = DELTA_Z_RANGE[1]):
    """Nearest LUT entry of each value (int32, same shape); NaN gives -1."""
    if not vmax > vmin:
        raise ValueError(f"colour range must have vmax > vmin, got ({vmin}, {vmax})")
    values = np.asarray(values, dtype=np.float64)
    missing = np.isnan(values)
    scaled = (np.where(missing, vmin, values) - vmin) / (vmax - vmin) * (LUT_SIZE - 1)
    index = np.clip(np.rint(scaled), 0, LUT_SIZE - 1)
    return np.where(missing, -1, index).astype(np.int32)


def colours(
    values,
    name: str = DEFAULT_COLORMAP,
    vmin: float = DELTA_Z_RANGE[0],
    vmax: float = DELTA_Z_RANGE[1],
    nan_colour=NAN_COLOUR,
) -> np.ndarray:
    """RGB uint8 colours, shape ``values.shape + (3,)``, by the lookup rule above."""
    index = lut_index(values, vmin, vmax)
    table = np.concatenate([lut(name), np.asarray([nan_colour], dtype=np.uint8)])
    return table[np.where(index < 0, LUT_SIZE, index)]


def as_rgb(colour, what: str = "colour") -> tuple[int, int, int]:
    """Check an RGB triple of 0..255 integers (one-line error otherwise)."""
    try:
        triple = tuple(int(c) for c in colour)
    except TypeError as exc:
        raise ValueError(f"{what} must be an (r, g, b) triple of 0..255 integers") from exc
    if len(triple) != 3 or not all(0 <= c <= 255 for c in triple):
        raise ValueError(f"{what} must be an (r, g, b) triple of 0..255 integers, got {colour!r}")
    return triple
