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
            fq = g * g + q * q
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
