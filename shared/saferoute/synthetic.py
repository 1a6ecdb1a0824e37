"""Synthetic city-like class rasters, for tests and benchmarks.

A street grid of varying block sizes (danger), buildings inside the blocks (safe), yards and
parks between them (neutral), a few ponds (safe) and diagonal avenues (danger).
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from saferoute.classes import DANGER, NEUTRAL, SAFE


def city_classes(
    height: int, width: int, seed: int = 0, block_px: int = 120
) -> npt.NDArray[np.uint8]:
    """A ``height x width`` uint8 class raster that looks like a city at about 0.5 m/px."""
    rng = np.random.default_rng(seed)
    out = np.full((height, width), NEUTRAL, dtype=np.uint8)
    ys = _cuts(rng, height, block_px)
    xs = _cuts(rng, width, block_px)
    for y0, y1 in zip(ys[:-1], ys[1:], strict=True):
        for x0, x1 in zip(xs[:-1], xs[1:], strict=True):
            _fill_block(rng, out, y0, y1, x0, x1)
    for y in ys:
        cv2.line(out, (0, int(y)), (width - 1, int(y)), int(DANGER), int(rng.integers(8, 30)))
    for x in xs:
        cv2.line(out, (int(x), 0), (int(x), height - 1), int(DANGER), int(rng.integers(8, 30)))
    for _ in range(max(1, (height * width) // 4_000_000)):
        p0 = (int(rng.integers(0, width)), 0)
        p1 = (int(rng.integers(0, width)), height - 1)
        cv2.line(out, p0, p1, int(DANGER), int(rng.integers(12, 40)))
    return out


def _cuts(rng: np.random.Generator, n: int, block_px: int) -> npt.NDArray[np.int64]:
    steps = rng.integers(block_px // 2, block_px * 2, size=n // (block_px // 2) + 2)
    cuts = np.concatenate([[0], np.cumsum(steps)])
    return cuts[cuts < n]


def _fill_block(
    rng: np.random.Generator, out: npt.NDArray[np.uint8], y0: int, y1: int, x0: int, x1: int
) -> None:
    kind = rng.random()
    if kind < 0.08:  # park with paths
        cv2.line(out, (x0, y0), (x1, y1), int(DANGER), 3)
        return
    if kind < 0.11:  # pond
        cy, cx = (y0 + y1) // 2, (x0 + x1) // 2
        axes = (max(2, (x1 - x0) // 3), max(2, (y1 - y0) // 3))
        cv2.ellipse(out, (cx, cy), axes, float(rng.integers(0, 180)), 0, 360, int(SAFE), -1)
        return
    margin = int(rng.integers(8, 20))
    for _ in range(int(rng.integers(1, 5))):
        by0 = int(rng.integers(y0 + margin, max(y0 + margin + 1, y1 - margin)))
        bx0 = int(rng.integers(x0 + margin, max(x0 + margin + 1, x1 - margin)))
        by1 = min(y1 - margin, by0 + int(rng.integers(15, 80)))
        bx1 = min(x1 - margin, bx0 + int(rng.integers(15, 80)))
        if by1 > by0 and bx1 > bx0:
            out[by0:by1, bx0:bx1] = SAFE
