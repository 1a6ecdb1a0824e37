"""Exact Euclidean distances on the map grid: from every pixel to the nearest source pixel.

The obstacle envelope, the corridor a receipt looks into and the ground risk's reach are all
"within so many metres of" some pixels, measured between pixel centres. :func:`distance_px`
computes those distances exactly: the squared distance is an integer, found with the lower
envelope of parabolas (Felzenszwalb & Huttenlocher, 2012) in integer arithmetic, and its square
root is the correctly rounded float64. So a distance never depends on how much of the map it
was computed over: on a :func:`window` that holds every source and the pixels asked about, it
is the same number, bit for bit, as on the whole map -- which is what lets a receipt look at
the route's surroundings only.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import numpy.typing as npt

Window = tuple[slice, slice]
"""Rows and columns of a rectangle of the map (``array[window]``)."""


@nb.njit(cache=True, inline="always")
def _add_parabola(
    v: npt.NDArray[np.int64],
    f: npt.NDArray[np.int64],
    num: npt.NDArray[np.int64],
    den: npt.NDArray[np.int64],
    k: int,
    q: int,
    fq: int | np.int64,
) -> int:
    """Add the parabola of column ``q`` (value ``fq`` at ``q``) to a row's lower envelope of
    ``k + 1`` parabolas (columns ``v``, values ``f``, breakpoints ``num / den``, compared
    exactly); the index of its last parabola, the new one."""
    while k > 0:
        n = fq - f[k]
        d = 2 * (q - v[k])
        if n * den[k] > num[k] * d:
            break
        k -= 1  # parabola v[k] is nowhere the lowest
    if k >= 0:
        n = fq - f[k]
        d = 2 * (q - v[k])
    else:
        n, d = 0, 1
    k += 1
    v[k], f[k], num[k], den[k] = q, fq, n, d
    return k


@nb.njit(cache=True, nogil=True)
def _distance(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.float64]:
    """:func:`distance_px` (the square root of an exact integer: correctly rounded)."""
    h, w = mask.shape
    none = h + w  # farther than any source can be
    # along the columns: the distance to the nearest source in the pixel's own column
    col = np.empty((h, w), dtype=np.int32)
    run = np.full(w, none, dtype=np.int32)
    for r in range(h):
        for c in range(w):
            run[c] = 0 if mask[r, c] else min(run[c] + 1, none)
            col[r, c] = run[c]
    run[:] = none
    for r in range(h - 1, -1, -1):
        for c in range(w):
            run[c] = 0 if mask[r, c] else min(run[c] + 1, none)
            col[r, c] = min(col[r, c], run[c])
    # along the rows: the lower envelope of the parabolas (c - p)^2 + col[r, p]^2 over the
    # columns p with a source; the breakpoint between parabolas p < q is the fraction
    # num / den, compared exactly
    out = np.empty((h, w), dtype=np.float64)
    v = np.empty(w, dtype=np.int64)
    f = np.empty(w, dtype=np.int64)
    num = np.empty(w, dtype=np.int64)
    den = np.empty(w, dtype=np.int64)
    for r in range(h):
        k = -1
        for q in range(w):
            g = np.int64(col[r, q])
            if g >= none:
                continue
            k = _add_parabola(v, f, num, den, k, q, g * g + q * q)
        if k < 0:
            out[r, :] = np.inf
            continue
        j = 0
        for q in range(w):
            while j < k and num[j + 1] < q * den[j + 1]:
                j += 1
            p = v[j]
            out[r, q] = math.sqrt(f[j] - 2 * q * p + q * q)
    return out


@nb.njit(cache=True, nogil=True)
def _near(
    mask: npt.NDArray[np.bool_], limit: float, dense: bool
) -> tuple[
    npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.float64]
]:
    """:func:`near_pixels` (``dense``: :func:`distance_within`, the distances on the whole
    mask, ``inf`` elsewhere): :func:`_distance`'s two passes, on the pixels near a source.

    A pixel within ``limit`` of a source is within ``reach = floor(limit)`` rows and columns
    of it, so its row needs only the columns within ``reach`` of the sources in the rows
    within ``reach`` of it, and each such column only its sources within ``reach`` rows: the
    same lower envelope over the parabolas that can be the lowest there, the same integers.
    """
    h, w = mask.shape
    reach = int(math.floor(limit))
    # the sources by column, each column's rows in order (compressed, two passes)
    count = np.zeros(w + 1, dtype=np.int64)
    first = np.full(h, w, dtype=np.int64)  # the first and last source column of each row
    last = np.full(h, -1, dtype=np.int64)
    for r in range(h):
        for c in range(w):
            if mask[r, c]:
                count[c + 1] += 1
                if first[r] == w:
                    first[r] = c
                last[r] = c
    for c in range(w):
        count[c + 1] += count[c]
    rows = np.empty(count[w], dtype=np.int64)
    fill = count[:w].copy()
    for r in range(h):
        for c in range(first[r], last[r] + 1):
            if mask[r, c]:
                rows[fill[c]] = r
                fill[c] += 1
    # the columns each row needs: within reach of a source within reach rows of it
    lo = np.empty(h, dtype=np.int64)
    hi = np.empty(h, dtype=np.int64)
    size = 0
    for r in range(h):
        a, b = w, -1
        for s in range(max(r - reach, 0), min(r + reach + 1, h)):
            a = min(a, first[s])
            b = max(b, last[s])
        lo[r], hi[r] = (max(a - reach, 0), min(b + reach, w - 1)) if b >= 0 else (1, 0)
        size += max(hi[r] - lo[r] + 1, 0)
    if dense:
        size = 0
    grid = np.full((h, w) if dense else (0, 0), np.inf, dtype=np.float64)
    out_r = np.empty(size, dtype=np.int64)
    out_c = np.empty(size, dtype=np.int64)
    out_d = np.empty(size, dtype=np.float64)
    n_out = 0
    nxt = count[:w].copy()  # per column: its first source at or below the current row
    v = np.empty(w, dtype=np.int64)
    f = np.empty(w, dtype=np.int64)
    num = np.empty(w, dtype=np.int64)
    den = np.empty(w, dtype=np.int64)
    for r in range(h):
        k = -1
        for q in range(lo[r], hi[r] + 1):
            while nxt[q] < count[q + 1] and rows[nxt[q]] < r:
                nxt[q] += 1
            g = np.int64(reach + 1)
            if nxt[q] < count[q + 1]:
                g = min(g, rows[nxt[q]] - r)
            if nxt[q] > count[q]:
                g = min(g, r - rows[nxt[q] - 1])
            if g > reach:
                continue
            k = _add_parabola(v, f, num, den, k, q, g * g + q * q)
        if k < 0:
            continue
        j = 0
        for q in range(lo[r], hi[r] + 1):
            while j < k and num[j + 1] < q * den[j + 1]:
                j += 1
            p = v[j]
            dist = math.sqrt(f[j] - 2 * q * p + q * q)
            if dist > limit:
                continue
            if dense:
                grid[r, q] = dist
            else:
                out_r[n_out], out_c[n_out], out_d[n_out] = r, q, dist
                n_out += 1
    return out_r[:n_out], out_c[:n_out], out_d[:n_out], grid


Near = tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float64]]
"""Rows, columns (row-major order) and distances [px] of the pixels near some pixels."""


def near_pixels(mask: npt.NDArray[np.bool_], limit_px: float) -> Near:
    """The pixels of ``mask``'s shape within ``limit_px`` of a ``True`` pixel, row-major, and
    their distances: :func:`distance_px`'s numbers, bit for bit, computed only near the
    ``True`` pixels (a receipt's corridor around a route across the whole map is a band)."""
    rows, cols, dist, _ = _near(*_limited(mask, limit_px), False)
    return rows, cols, dist


def _limited(mask: npt.NDArray[np.bool_], limit_px: float) -> tuple[npt.NDArray[np.bool_], float]:
    if math.isnan(limit_px):
        raise ValueError("the distance limit is a number of pixels, got NaN")
    m = np.ascontiguousarray(mask, dtype=np.bool_)
    limit = min(float(limit_px), float(m.shape[0] + m.shape[1]))  # no distance is farther
    return m, max(limit, -1.0)


def distance_within(mask: npt.NDArray[np.bool_], limit_px: float) -> npt.NDArray[np.float64]:
    """:func:`distance_px` where it is at most ``limit_px``, ``inf`` elsewhere (see
    :func:`near_pixels`)."""
    out: npt.NDArray[np.float64] = _near(*_limited(mask, limit_px), True)[3]
    return out


def distance_px(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.float64]:
    """Euclidean distance [px] between the centre of every pixel and that of the nearest
    ``True`` pixel of ``mask`` (``inf`` everywhere when there is none); exact (see the module
    docstring)."""
    out: npt.NDArray[np.float64] = _distance(np.ascontiguousarray(mask, dtype=np.bool_))
    return out


def window(
    rows: tuple[int, int],
    cols: tuple[int, int],
    pad_px: float,
    shape: tuple[int, int],
    align: int = 1,
) -> Window:
    """The pixels of ``shape`` within ``pad_px`` (Chebyshev: every pixel outside is farther
    than ``pad_px`` from each pixel of the box) of the box of pixel rows ``rows`` and columns
    ``cols`` (first and last, inclusive), grown to multiples of ``align`` (the cells of an
    assessment grid stay whole)."""
    pad = math.floor(pad_px) if math.isfinite(pad_px) else max(shape)
    r0, r1 = max(rows[0] - pad, 0), min(rows[1] + pad + 1, shape[0])
    c0, c1 = max(cols[0] - pad, 0), min(cols[1] + pad + 1, shape[1])
    r0, c0 = r0 // align * align, c0 // align * align
    r1, c1 = min(-(-r1 // align) * align, shape[0]), min(-(-c1 // align) * align, shape[1])
    return slice(r0, r1), slice(c0, c1)


def covers(win: Window, shape: tuple[int, int]) -> bool:
    """Whether ``win`` (from :func:`window`) is the whole of ``shape``."""
    return (win[0].start, win[0].stop, win[1].start, win[1].stop) == (0, shape[0], 0, shape[1])
