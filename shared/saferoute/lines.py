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


@nb.njit(cache=True, inline="always")
def _start_cell(x0: float, dx: float) -> int:
    """The cell a segment starts in along one axis (a start on a boundary goes the way it heads)."""
    k = math.floor(x0 + 0.5)
    if dx < 0.0 and x0 + 0.5 == k:
        k -= 1
    return int(k)


_NO_HIST = np.zeros(0)


@nb.njit(cache=True)
def _segment(
    r0: float,
    c0: float,
    r1: float,
    c1: float,
    values: npt.NDArray[np.float64] | npt.NDArray[np.uint8],
    H: int,
    W: int,
    hist: npt.NDArray[np.float64] = _NO_HIST,
) -> tuple[float, float, bool]:
    """(length [px], integral of values [px x value], stays on the map) for one segment.

    A grid walk (Amanatides & Woo): from cell to cell, at the parameter ``t`` where the segment
    crosses the next row or column boundary; a crossing through a corner steps both at once.
    With ``hist`` (integer ``values``, e.g. class codes), the length over each value is added
    to ``hist[value]`` as well.
    """
    dr = r1 - r0
    dc = c1 - c0
    length = math.sqrt(dr * dr + dc * dc)
    if length == 0.0:
        return 0.0, 0.0, True
    r = _start_cell(r0, dr)
    c = _start_cell(c0, dc)
    inf = np.inf
    step_r = 1 if dr > 0 else -1
    step_c = 1 if dc > 0 else -1
    t_max_r = ((r + 0.5 * step_r) - r0) / dr if dr != 0.0 else inf
    t_max_c = ((c + 0.5 * step_c) - c0) / dc if dc != 0.0 else inf
    t_dr = 1.0 / abs(dr) if dr != 0.0 else inf
    t_dc = 1.0 / abs(dc) if dc != 0.0 else inf
    t = 0.0
    total = 0.0
    inside = True
    while t < 1.0:
        t_next = min(t_max_r, t_max_c, 1.0)
        if t_next > t:
            if 0 <= r < H and 0 <= c < W:
                total += (t_next - t) * length * values[r, c]
                if hist.size:
                    hist[int(values[r, c])] += (t_next - t) * length
            else:
                inside = False
        t = t_next
        if t >= 1.0:
            break
        if t_max_r <= t_max_c:
            if t_max_c == t_max_r:
                c += step_c
                t_max_c += t_dc
            r += step_r
            t_max_r += t_dr
        else:
            c += step_c
            t_max_c += t_dc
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
    """Length [px] of a polyline over each class code (one walk, no per-class masks)."""
    hist = np.zeros(256)
    _class_walk(np.ascontiguousarray(points, dtype=np.float64), classes, hist)
    return {code: float(hist[code]) for code in codes}


@nb.njit(cache=True)
def _class_walk(
    points: npt.NDArray[np.float64], classes: npt.NDArray[np.uint8], hist: npt.NDArray[np.float64]
) -> None:
    H, W = classes.shape
    for i in range(points.shape[0] - 1):
        _segment(
            points[i, 0], points[i, 1], points[i + 1, 0], points[i + 1, 1], classes, H, W, hist
        )


def simplify(
    path: npt.NDArray[np.float64], weights: npt.NDArray[np.float64], tolerance: float, patience: int
) -> npt.NDArray[np.int64]:
    """Indices of the path points kept as waypoints.

    Greedy: from the last kept point, a later point can be reached directly when the straight
    segment's integral is at most ``(1 + tolerance)`` x the integral of the path it replaces.
    The scan goes on ``patience`` points past the last success, since detours around a corner
    can fail for a while and succeed again further on.
    """
    return _simplify(
        np.ascontiguousarray(path, dtype=np.float64),
        np.ascontiguousarray(weights, dtype=np.float64),
        tolerance,
        patience,
    )


@nb.njit(cache=True)
def _simplify(
    path: npt.NDArray[np.float64], weights: npt.NDArray[np.float64], tolerance: float, patience: int
) -> npt.NDArray[np.int64]:
    # compiled whole: replanning simplifies every local path, and a Python loop calling the
    # compiled segment walk thousands of times took a third of a replan
    H, W = weights.shape
    n = path.shape[0]
    cum = np.zeros(n)
    for i in range(n - 1):
        _, c, _ = _segment(path[i, 0], path[i, 1], path[i + 1, 0], path[i + 1, 1], weights, H, W)
        cum[i + 1] = cum[i] + c
    keep = np.empty(max(n, 1), dtype=np.int64)
    keep[0] = 0
    k = 1
    i = 0
    while i < n - 1:
        best = i + 1
        j = i + 2
        while j < n and j - best <= patience:
            _, c, inside = _segment(path[i, 0], path[i, 1], path[j, 0], path[j, 1], weights, H, W)
            # a leg over impassable ground (inf) is never taken, even where the path's own
            # integral is inf by rounding at a pixel corner (inf <= inf would accept it)
            if inside and c < math.inf and c <= (1.0 + tolerance) * (cum[j] - cum[i]) + 1e-12:
                best = j
            j += 1
        keep[k] = best
        k += 1
        i = best
    return keep[:k].copy()


def polyline_length(path: npt.NDArray[np.float64]) -> float:
    """Length of a polyline, in its own units (pixels for a path of ``(row, col)`` points)."""
    return float(np.hypot(*np.diff(path, axis=0).T).sum()) if len(path) > 1 else 0.0


def densify(path: npt.NDArray[np.float64], step: float = 1.0) -> npt.NDArray[np.float64]:
    """Points every ``step`` pixels along a polyline (its vertices kept)."""
    seg = np.diff(path, axis=0)
    n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / step).astype(np.int64))
    which = np.repeat(np.arange(len(seg)), n)
    k = np.arange(1, int(n.sum()) + 1) - np.repeat(np.cumsum(n) - n, n)  # 1..n per segment
    t = (k / np.repeat(n, n))[:, None]
    return np.vstack([path[:1], path[:-1][which] + t * seg[which]])
