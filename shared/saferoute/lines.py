"""Exact line integrals over a raster: how far a straight segment runs over each pixel.

A pixel ``[r, c]`` covers ``[c - 0.5, c + 0.5] x [r - 0.5, r + 0.5]`` in continuous pixel
coordinates. A path between 8-neighbour pixel centres splits every step half and half between
its two pixels (a diagonal step passes exactly through the shared corner), so the planner's
step cost ``length x mean weight`` *is* the line integral of its polyline. Segments between
arbitrary points are measured the same way, so costs of planned paths, simplified routes and
straight lines all compare exactly.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import numpy.typing as npt


@nb.njit(cache=True)
def _segment(
    r0: float, c0: float, r1: float, c1: float, values: npt.NDArray[np.float64], H: int, W: int
) -> tuple[float, float, bool]:
    """(length [px], integral of values [px x value], stays on the map) for one segment."""
    dr = r1 - r0
    dc = c1 - c0
    length = math.sqrt(dr * dr + dc * dc)
    if length == 0.0:
        return 0.0, 0.0, True
    ts = [0.0, 1.0]
    if dc != 0.0:
        lo, hi = min(c0, c1), max(c0, c1)
        k = math.floor(lo - 0.5) + 1
        while k + 0.5 < hi:
            t = (k + 0.5 - c0) / dc
            if 0.0 < t < 1.0:
                ts.append(t)
            k += 1
    if dr != 0.0:
        lo, hi = min(r0, r1), max(r0, r1)
        k = math.floor(lo - 0.5) + 1
        while k + 0.5 < hi:
            t = (k + 0.5 - r0) / dr
            if 0.0 < t < 1.0:
                ts.append(t)
            k += 1
    ts.sort()
    total = 0.0
    inside = True
    for i in range(len(ts) - 1):
        ta, tb = ts[i], ts[i + 1]
        if tb <= ta:
            continue
        tm = 0.5 * (ta + tb)
        r = int(math.floor(r0 + tm * dr + 0.5))
        c = int(math.floor(c0 + tm * dc + 0.5))
        if r < 0 or r >= H or c < 0 or c >= W:
            inside = False
            continue
        total += (tb - ta) * length * values[r, c]
    return length, total, inside


@nb.njit(cache=True)
def polyline_integral(
    points: npt.NDArray[np.float64], values: npt.NDArray[np.float64]
) -> tuple[float, float]:
    """(length [px], integral [px x value]) along a polyline of ``(row, col)`` points."""
    H, W = values.shape
    length = 0.0
    total = 0.0
    for i in range(points.shape[0] - 1):
        seg_len, seg_total, _ = _segment(
            points[i, 0], points[i, 1], points[i + 1, 0], points[i + 1, 1], values, H, W
        )
        length += seg_len
        total += seg_total
    return length, total


def class_lengths(
    points: npt.NDArray[np.float64], classes: npt.NDArray[np.uint8], codes: list[int]
) -> dict[int, float]:
    """Length [px] of a polyline over each class code."""
    out: dict[int, float] = {}
    pts = np.ascontiguousarray(points, dtype=np.float64)
    for code in codes:
        mask = (classes == code).astype(np.float64)
        out[code] = polyline_integral(pts, mask)[1]
    return out


@nb.njit(cache=True)
def simplify(
    path: npt.NDArray[np.float64], weights: npt.NDArray[np.float64], tolerance: float, patience: int
) -> npt.NDArray[np.int64]:
    """Indices of the path points kept as waypoints.

    Greedy: from the last kept point, a later point can be reached directly when the straight
    segment's integral is at most ``(1 + tolerance)`` x the integral of the path it replaces.
    The scan goes on ``patience`` points past the last success, since detours around a corner
    can fail for a while and succeed again further on.
    """
    H, W = weights.shape
    n = path.shape[0]
    cum = np.zeros(n)
    for i in range(n - 1):
        _, c, _ = _segment(path[i, 0], path[i, 1], path[i + 1, 0], path[i + 1, 1], weights, H, W)
        cum[i + 1] = cum[i] + c
    keep = [0]
    i = 0
    while i < n - 1:
        best = i + 1
        j = i + 2
        while j < n and j - best <= patience:
            _, c, inside = _segment(path[i, 0], path[i, 1], path[j, 0], path[j, 1], weights, H, W)
            if inside and c <= (1.0 + tolerance) * (cum[j] - cum[i]) + 1e-12:
                best = j
            j += 1
        keep.append(best)
        i = best
    return np.array(keep, dtype=np.int64)
