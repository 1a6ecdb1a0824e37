"""A small PNG of a class map, for ``GET /v1/maps/{id}/preview.png``."""

from __future__ import annotations

import io
import math

import numpy as np
import numpy.typing as npt
from PIL import Image

from saferoute.classes import DANGER, NEUTRAL, NODATA, SAFE

PALETTE: dict[int, tuple[int, int, int]] = {
    NODATA: (190, 190, 190),
    SAFE: (76, 163, 92),
    NEUTRAL: (236, 226, 196),
    DANGER: (214, 69, 58),
}
MAX_SIDE_PX = 1024


def preview_png(classes: npt.NDArray[np.uint8], max_side: int = MAX_SIDE_PX) -> bytes:
    """Classes in their colours, north up, subsampled to at most ``max_side`` pixels."""
    step = max(1, math.ceil(max(classes.shape) / max_side))
    small = classes[::step, ::step]
    lut = np.zeros((256, 3), dtype=np.uint8)
    for code, rgb in PALETTE.items():
        lut[code] = rgb
    buf = io.BytesIO()
    Image.fromarray(lut[small]).save(buf, format="PNG", optimize=True)
    return buf.getvalue()
