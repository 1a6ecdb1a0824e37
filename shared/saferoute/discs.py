"""Pixels within a distance of a set of pixels (a mask grown by a disc), in time proportional
to the set rather than to the map.

An obstacle envelope is a few thousand too-tall pixels grown by the lateral margin on a map of
tens of millions: a distance transform of the whole map (0.6-0.9 s at 27 Mpx) does far more
work than stamping a disc at each pixel on the set's border (milliseconds). The disc is given
as the largest squared pixel distance it holds, so that a caller can take it from the very
distance transform it replaces (:func:`disc_from_distance`) and get the same pixels.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numba as nb
import numpy as np
import numpy.typing as npt


def disc_from_distance(
    radius_px: float,
    inside: Callable[[npt.NDArray[np.bool_]], npt.NDArray[np.bool_]],
) -> int:
    """The largest squared distance [px^2] of a disc that a distance rule defines.

    ``inside(point)`` applies the rule to an image holding one ``True`` pixel in its centre
    (e.g. ``distance_transform(point) * gsd <= margin``); ``radius_px`` bounds the disc's
    radius from above (a pixel or more of slack is fine). Returns -1 when the rule holds
    nowhere, not even at the point.

    Raises
    ------
    ValueError
        The rule's pixels are not a disc, ``{offset : |offset|^2 <= s}``, for any ``s`` (then
        growing by it would not reproduce the rule).
    """
    r = math.ceil(radius_px) + 2
    point = np.zeros((2 * r + 1, 2 * r + 1), dtype=bool)
    point[r, r] = True
    held = np.asarray(inside(point), dtype=bool)
    if held[0, :].any() or held[-1, :].any() or held[:, 0].any() or held[:, -1].any():
        raise ValueError(f"the rule holds beyond the radius bound {radius_px} px")
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    sq = dy * dy + dx * dx
    if not held.any():
        return -1
    s = int(sq[held].max())
    if not np.array_equal(held, sq <= s):
        raise ValueError("the rule's pixels around a point are not a disc")
    return s


_MAX_RADIUS_PX = 256
"""Beyond this radius a disc costs more to stamp than a distance transform of the map."""


@nb.njit(cache=True, nogil=True, inline="always")
def _inside(mask: npt.NDArray[np.bool_], r: int, c: int) -> bool:
    """Whether pixel (r, c) and its 4 neighbours are all in ``mask`` (none off the map)."""
    H, W = mask.shape
    return bool(
        0 < r < H - 1
        and 0 < c < W - 1
        and mask[r, c]
        and mask[r - 1, c]
        and mask[r + 1, c]
        and mask[r, c - 1]
        and mask[r, c + 1]
    )


@nb.njit(cache=True, nogil=True)
def _border(mask: npt.NDArray[np.bool_]) -> int:
    """Pixels of ``mask`` with a 4-neighbour outside it (or off the map): those that stamp."""
    H, W = mask.shape
    n = 0
    for r in range(H):
        for c in range(W):
            if mask[r, c] and not _inside(mask, r, c):
                n += 1
    return n


def stamping_pays(mask: npt.NDArray[np.bool_], radius_px: float) -> bool:
    """Whether :func:`grow` by a disc of ``radius_px`` is cheaper than a distance transform of
    the whole ``mask``: a small disc, and at most a few rows of it per map pixel in all (both
    give the same pixels; this is only about time and memory)."""
    r = math.ceil(radius_px)
    if r > _MAX_RADIUS_PX:
        return False
    border = _border(np.ascontiguousarray(mask, dtype=bool))
    return bool(border * (2 * r + 1) <= 4 * mask.size)


@nb.njit(cache=True, nogil=True)
def _grow(mask: npt.NDArray[np.bool_], half: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
    H, W = mask.shape
    R = (half.shape[0] - 1) // 2
    out = np.zeros((H, W), dtype=np.bool_)
    for r in range(H):
        for c in range(W):
            if not mask[r, c]:
                continue
            out[r, c] = True
            # inside the set (its 4 neighbours in it): every pixel of this disc but the centre
            # is nearer to one of them, and so on down to a border pixel, whose disc holds it
            if _inside(mask, r, c):
                continue
            for i in range(half.shape[0]):
                rr = r + i - R
                if rr < 0 or rr >= H:
                    continue
                lo = max(c - half[i], 0)
                hi = min(c + half[i] + 1, W)
                for cc in range(lo, hi):
                    out[rr, cc] = True
    return out


def grow(mask: npt.NDArray[np.bool_], disc_sq_px: int) -> npt.NDArray[np.bool_]:
    """Every pixel within a disc of a ``mask`` pixel: at a squared distance of at most
    ``disc_sq_px`` [px^2] from it (-1: nothing, an all-False result).

    The same as thresholding an exact Euclidean distance transform of ``mask`` where the
    threshold admits exactly the squared distances up to ``disc_sq_px``.
    """
    if disc_sq_px < 0:
        return np.zeros(mask.shape, dtype=bool)
    r = math.isqrt(disc_sq_px)
    dy = np.arange(-r, r + 1)
    half = np.array([math.isqrt(disc_sq_px - int(d * d)) for d in dy], dtype=np.int64)
    return np.asarray(_grow(np.ascontiguousarray(mask, dtype=bool), half))
