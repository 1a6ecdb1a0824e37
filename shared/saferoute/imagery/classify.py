"""Styled map layers -> ground classes, by colour.

Every pixel of a styled layer takes the nearest colour of the layer's palette (the colours its
style asked for). JPEG noise moves colours by a few levels, far less than the distance between
palette colours; an anti-aliased edge pixel is a blend and goes to the colour it is nearest,
i.e. to the shape that covers most of it -- the pixel-centre rule of the OSM path. A light
blur first evens out JPEG's 8 x 8 block ringing. Pixels far from every palette colour (a style
the provider ignored, labels) are counted and left neutral.

As in the OSM path, roads win over buildings (bridges, passages): a pixel is danger when the
roads layer says road, else safe when the buildings layer says building or water, else
neutral; pixels no image covers are nodata.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from saferoute.classes import DANGER, NEUTRAL, NODATA, SAFE
from saferoute.imagery.providers import Layer

MAX_COLOUR_DISTANCE = 60.0
"""RGB distance from every palette colour and every blend of two beyond which a pixel
matches nothing (JPEG noise is a few levels; a label or an unasked colour is far more)."""
BLUR_SIGMA_PX = 0.6


@dataclass(frozen=True)
class LayerClasses:
    codes: npt.NDArray[np.uint8]
    """Class code of the nearest palette colour per pixel."""
    unmatched_share: float
    """Share of pixels far from every palette colour."""


def nearest_palette(rgb: npt.NDArray[np.uint8], layer: Layer) -> LayerClasses:
    """Each pixel's class by the nearest colour of ``layer.palette``."""
    smooth = cv2.GaussianBlur(rgb, (0, 0), BLUR_SIGMA_PX).astype(np.float32)
    colours = np.array([c for _, c, _ in layer.palette], dtype=np.float32)
    codes = np.array([code for _, _, code in layer.palette], dtype=np.uint8)
    dist = np.stack([np.linalg.norm(smooth - c, axis=2) for c in colours])
    nearest = np.argmin(dist, axis=0)
    unmatched = _blend_distance(smooth, colours) > MAX_COLOUR_DISTANCE
    out = codes[nearest]
    out[unmatched] = NEUTRAL
    return LayerClasses(out, float(unmatched.mean()) if unmatched.size else 0.0)


def _blend_distance(
    rgb: npt.NDArray[np.float32], colours: npt.NDArray[np.float32]
) -> npt.NDArray[np.float32]:
    """Each pixel's RGB distance to the nearest blend ``(1 - t) a + t b`` of two palette
    colours (an anti-aliased edge), ``0 <= t <= 1``."""
    best = np.full(rgb.shape[:2], np.inf, dtype=np.float32)
    for i, a in enumerate(colours):
        for b in colours[i + 1 :]:
            d = b - a
            t = np.clip(((rgb - a) @ d) / float(d @ d), 0.0, 1.0)
            best = np.minimum(best, np.linalg.norm(rgb - a - t[..., None] * d, axis=2))
    return best


def combine(
    roads: npt.NDArray[np.uint8],
    buildings: npt.NDArray[np.uint8],
    covered: npt.NDArray[np.bool_],
) -> npt.NDArray[np.uint8]:
    """The class raster from the per-layer codes: danger over safe over neutral."""
    classes = np.full(roads.shape, NEUTRAL, dtype=np.uint8)
    classes[buildings == SAFE] = SAFE
    classes[roads == DANGER] = DANGER
    classes[~covered] = NODATA
    return classes
