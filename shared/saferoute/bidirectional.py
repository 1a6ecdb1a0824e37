"""Closing the duality gap of the detour budget: bidirectional label setting to the halfway point.

:func:`saferoute.tradeoff.within_length` finds, by Lagrangian relaxation, a path within the
length limit (cost ``UB``) and a lower bound ``LB`` proved by a multiplier ``lam``.
:func:`close_gap` then searches exactly for the least-risk path within the limit, after the
bidirectional label-setting methods for the weight-constrained shortest path (Thomas,
Calogiuri and Hewitt 2019; Ahmadi, Tack, Harabor and Kilby's WC-BA* and WC-EBBA*):

1. *the ellipse*: a path within the limit passes only pixels whose octile distances to the two
   ends sum to at most the limit; everything below runs on the window around that ellipse,
   the rest made impassable.
2. *exact bounds from both ends*: one Dijkstra per end and per measure, on the window: the
   risk, the length and the Lagrangian cost (``w + lam``) to the start and to the goal.
3. *labels from both ends at once*: a label is a partial path ``(pixel, risk c, length l)``
   from the start (forward) or from the goal (backward). Labels leave one queue in the order
   of ``c +`` the exact risk to the other end (a consistent heuristic: labels at one pixel and
   of one side leave it in the order of their risk), so a label is dominated exactly when an
   earlier one of its side at its pixel was no longer: one number per pixel and side (the
   dimensionality reduction of BOA*), no lists to compare. A label is dropped when its length
   plus the exact length to the other end exceeds the limit, or when its bound
   ``c + max(risk to go, Lagrangian cost to go - lam (limit - l))`` reaches ``UB``. Only
   labels at most half the limit long are extended: every path within the limit crosses the
   halfway point on one step ``u -> v``, its forward part to ``v`` is generated from a label at
   most half long, its backward part from ``v`` is shorter than half; so every label
   generated is kept at its pixel, and joined there with the other side's labels whose length
   fits: each join within the limit below ``UB`` lowers ``UB`` (an incumbent long before the
   searches end, which shrinks both).

When the queue's smallest key reaches ``UB`` the incumbent is optimal (gap 0); with a target
gap ``g``, labels within ``g`` of ``UB`` are dropped as well, and the smallest bound dropped is
the bound proved. When the label budget runs out first, the smallest bound left in the queue
is a proved lower bound (every path not found extends a label still queued or dropped), so
the gap reported stays honest. Lengths are counted as (orthogonal, diagonal) steps, so equal
lengths compare equal; risks compare with a relative tolerance of 1e-12.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
import numpy.typing as npt

from saferoute.planner import _DC, _DR, _LEN, SQRT2, _heap_down, _heap_up, _sift_down, _sift_up

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
Pixel = tuple[int, int]

MAX_LABELS = 8_000_000
"""Labels one gap-closing search may create (~50 B each: 400 MB at most)."""

_TOL = 1e-12
_SLACK = 1e-9
"""Relative slack of the prunings on summed bounds (a Dijkstra's sums round in another order
than a label's): pruning a little less keeps the search exact; what a label is, is exact."""


@nb.njit(cache=True, nogil=True)
def _costs_from(  # noqa: PLR0913
    w: FloatArray, sr: int, sc: int, gsd: float, a: float, b: float, cutoff: float
) -> FloatArray:
    """Exact least costs from ``(sr, sc)`` to every pixel, a step costing its length x
    ``(a x`` the mean of its two weights ``+ b)``; ``inf`` where unreachable or above
    ``cutoff``."""
    H, W = w.shape
    n = H * W
    d = np.full(n, np.inf)
    closed = np.zeros(n, dtype=np.bool_)
    pos = np.full(n, -1, dtype=np.int32)
    hn = np.empty(n, dtype=np.int32)
    hk = np.empty(n, dtype=np.float64)
    s0 = sr * W + sc
    d[s0] = 0.0
    hn[0] = s0
    hk[0] = 0.0
    pos[s0] = 0
    size = 1
    while size > 0:
        u = hn[0]
        size -= 1
        if size > 0:
            hn[0] = hn[size]
            hk[0] = hk[size]
            _sift_down(hn, hk, pos, 0, size)
        pos[u] = -1
        if d[u] > cutoff:
            break
        closed[u] = True
        ur = u // W
        uc = u - ur * W
        wu = w[ur, uc]
        for k in range(8):
            vr = ur + _DR[k]
            vc = uc + _DC[k]
            if vr < 0 or vr >= H or vc < 0 or vc >= W:
                continue
            wv = w[vr, vc]
            if not wv < np.inf:
                continue
            v = vr * W + vc
            if closed[v]:
                continue
            nd = d[u] + _LEN[k] * gsd * (a * 0.5 * (wu + wv) + b)
            if not nd < d[v]:
                continue
            d[v] = nd
            if pos[v] >= 0:
                hk[pos[v]] = nd
                _sift_up(hn, hk, pos, pos[v])
            else:
                hn[size] = v
                hk[size] = nd
                _sift_up(hn, hk, pos, size)
                size += 1
    for i in range(n):
        if not closed[i]:
            d[i] = np.inf
    return d


@nb.njit(cache=True, inline="always")
def _push(hk: FloatArray, hl: npt.NDArray[np.int32], size: int, key: float, lab: int) -> None:
    """Add ``(key, lab)`` to a heap of ``size`` entries (the planner's overflow heap)."""
    hk[size] = key
    hl[size] = lab
    _heap_up(hk, hl, size)


@nb.njit(cache=True, inline="always")
def _pop(hk: FloatArray, hl: npt.NDArray[np.int32], size: int) -> None:
    """Remove the root of a heap of ``size`` entries (the caller reads it first)."""
    size -= 1
    hk[0] = hk[size]
    hl[0] = hl[size]
    _heap_down(hk, hl, size)


@nb.njit(cache=True, nogil=True)
def _labels(  # noqa: PLR0913, PLR0912, PLR0915
    w: FloatArray,
    ends: npt.NDArray[np.int64],
    risk_to: FloatArray,
    length_to: FloatArray,
    lagr_to: FloatArray,
    lam: float,
    gsd: float,
    limit: float,
    ub: float,
    max_labels: int,
    rel_gap: float,
) -> tuple[float, float, int, npt.NDArray[np.int64]]:
    """Both label searches in one queue (module docstring). ``ends``: the start and the goal
    pixels (flat); ``*_to[side]``: the exact costs to the other end of side 0 (forward: to the
    goal) and side 1 (backward: to the start). Returns (best risk, proved bound, labels
    created, the best path's flat pixels, empty when nothing beat ``ub``)."""
    H, W = w.shape
    n = H * W
    node = np.empty(max_labels, dtype=np.int32)
    cost = np.empty(max_labels, dtype=np.float64)
    orth = np.empty(max_labels, dtype=np.int32)
    diag = np.empty(max_labels, dtype=np.int32)
    par = np.empty(max_labels, dtype=np.int32)
    nxt = np.empty(max_labels, dtype=np.int32)
    bnd = np.empty(max_labels, dtype=np.float64)
    side = np.empty(max_labels, dtype=np.int8)
    hk = np.empty(max_labels, dtype=np.float64)
    hl = np.empty(max_labels, dtype=np.int32)
    head = np.full((2, n), -1, dtype=np.int32)  # the labels kept at each pixel, per side
    dead = np.zeros(max_labels, dtype=np.bool_)
    half = 0.5 * limit * (1.0 + _TOL)
    keep = 1.0 - max(rel_gap, _TOL)
    size = 0
    for sd in range(2):
        e = ends[sd]
        node[sd] = e
        cost[sd] = 0.0
        orth[sd] = 0
        diag[sd] = 0
        par[sd] = -1
        side[sd] = sd
        nxt[sd] = -1
        head[sd, e] = sd
        bnd[sd] = max(risk_to[sd, e], lagr_to[sd, e] - lam * limit)
        _push(hk, hl, size, bnd[sd], sd)
        size += 1
    count = 2
    best_f = -1
    best_b = -1
    capped = False
    dropped = np.inf  # the smallest bound of a label dropped for reaching the incumbent
    while size > 0:
        key = hk[0]
        a = hl[0]
        if key >= ub * keep:
            dropped = min(dropped, key)
            break
        _pop(hk, hl, size)
        size -= 1
        if bnd[a] >= ub * keep:
            dropped = min(dropped, bnd[a])
            continue
        if dead[a]:
            continue
        sd = side[a]
        u = node[a]
        if count + 8 > max_labels:
            capped = True
            _push(hk, hl, size, key, a)
            size += 1
            break
        other = ends[1 - sd]
        ur = u // W
        uc = u - ur * W
        wu = w[ur, uc]
        for k in range(8):
            vr = ur + _DR[k]
            vc = uc + _DC[k]
            if vr < 0 or vr >= H or vc < 0 or vc >= W:
                continue
            v = vr * W + vc
            lt = length_to[sd, v]
            if not lt < np.inf:
                continue
            no = orth[a] + (1 - (k & 1))
            nd = diag[a] + (k & 1)
            ln = (no + SQRT2 * nd) * gsd
            if ln + lt > limit * (1.0 + _SLACK):
                continue
            nc = cost[a] + _LEN[k] * gsd * 0.5 * (wu + w[vr, vc])
            bv = nc + max(risk_to[sd, v], lagr_to[sd, v] - lam * (limit - ln))
            if bv >= ub * keep:
                dropped = min(dropped, bv)
                continue
            dominated = False
            prev = -1
            b = head[sd, v]
            while b != -1:
                bl = (orth[b] + SQRT2 * diag[b]) * gsd
                if cost[b] <= nc * (1.0 + _TOL) and bl <= ln:
                    dominated = True
                    break
                if nc <= cost[b] * (1.0 + _TOL) and ln <= bl:
                    dead[b] = True
                    b = nxt[b]
                    if prev == -1:
                        head[sd, v] = b
                    else:
                        nxt[prev] = b
                    continue
                prev = b
                b = nxt[b]
            if dominated:
                continue
            i = count
            count += 1
            node[i] = v
            cost[i] = nc
            orth[i] = no
            diag[i] = nd
            par[i] = a
            side[i] = sd
            bnd[i] = bv
            nxt[i] = head[sd, v]
            head[sd, v] = i
            # join with the other side's labels kept here
            b = head[1 - sd, v]
            while b != -1:
                if ln + (orth[b] + SQRT2 * diag[b]) * gsd <= limit * (1.0 + _TOL):
                    total = nc + cost[b]
                    if total < ub * (1.0 - _TOL):
                        ub = total
                        best_f, best_b = (i, b) if sd == 0 else (b, i)
                b = nxt[b]
            if v != other and ln <= half:
                _push(hk, hl, size, bv, i)
                size += 1
    bound = min(ub, dropped)
    if capped:
        for j in range(size):
            bound = min(bound, bnd[hl[j]])
    # the path: the forward label's pixels back to the start, then the backward label's on
    fwd = _trace(node, par, best_f)
    bwd = _trace(node, par, best_b)
    path = np.empty(max(0, fwd.shape[0] + bwd.shape[0] - 1), dtype=np.int64)
    for j in range(fwd.shape[0]):
        path[j] = fwd[fwd.shape[0] - 1 - j]
    for j in range(1, bwd.shape[0]):
        path[fwd.shape[0] - 1 + j] = bwd[j]
    return ub, bound, count, path


@nb.njit(cache=True, inline="always")
def _trace(
    node: npt.NDArray[np.int32], par: npt.NDArray[np.int32], lab: int
) -> npt.NDArray[np.int64]:
    """The pixels of label ``lab`` from its own pixel back to its side's end."""
    steps = 0
    b = lab
    while b != -1:
        steps += 1
        b = par[b]
    out = np.empty(steps, dtype=np.int64)
    b = lab
    for i in range(steps):
        out[i] = node[b]
        b = par[b]
    return out


@dataclass(frozen=True)
class Window:
    """The part of the map a path within the limit can pass: the box around the ellipse of
    pixels whose octile distances to the two ends sum to at most the limit, the pixels
    outside the ellipse made impassable."""

    w: FloatArray
    row0: int
    col0: int

    @classmethod
    def around(cls, w: FloatArray, start: Pixel, goal: Pixel, limit_px: float) -> Window:
        (sr, sc), (gr, gc) = start, goal
        straight = float(np.hypot(gr - sr, gc - sc))
        # every such pixel lies within the ellipse's half minor axis of the segment
        reach = int(np.ceil(np.sqrt(max(limit_px**2 - straight**2, 0.0)) / 2.0)) + 1
        H, W = w.shape
        r0, r1 = max(0, min(sr, gr) - reach), min(H, max(sr, gr) + reach + 1)
        c0, c1 = max(0, min(sc, gc) - reach), min(W, max(sc, gc) + reach + 1)
        rr, cc = np.ogrid[r0:r1, c0:c1]
        inside = _octile(rr - sr, cc - sc) + _octile(rr - gr, cc - gc) <= limit_px * (1 + _SLACK)
        win = np.where(inside, w[r0:r1, c0:c1], np.inf)
        return cls(np.ascontiguousarray(win, dtype=np.float64), r0, c0)

    def flat(self, p: Pixel) -> int:
        return (p[0] - self.row0) * int(self.w.shape[1]) + (p[1] - self.col0)

    def pixels(self, flat: IntArray) -> IntArray:
        """Flat window indices -> map pixels (rows, cols)."""
        W = self.w.shape[1]
        return np.stack([flat // W + self.row0, flat % W + self.col0], axis=1).astype(np.int64)


def _octile(dr: IntArray, dc: IntArray) -> FloatArray:
    a, b = np.abs(dr), np.abs(dc)
    return np.maximum(a, b) + (SQRT2 - 1.0) * np.minimum(a, b)


@dataclass(frozen=True)
class Closed:
    """What the gap-closing search found."""

    path: IntArray | None
    """A path within the limit cheaper than the incumbent, or None."""
    cost: float
    """Its risk (the incumbent's when ``path`` is None)."""
    lower_bound: float
    """Proved: no path within the limit costs less."""
    labels: int
    corridor: int
    """Pixels a candidate can pass (within the limit and below the incumbent, by the bounds)."""


def _without_loops(path: IntArray) -> IntArray:
    """A walk with its loops cut out (a join may meet itself; a loop only adds cost)."""
    out: list[int] = []
    at: dict[int, int] = {}
    for p in path.tolist():
        if p in at:
            for q in out[at[p] + 1 :]:
                del at[q]
            del out[at[p] + 1 :]
        else:
            at[p] = len(out)
            out.append(p)
    return np.array(out, dtype=np.int64)


def close_gap(  # noqa: PLR0913
    w: FloatArray,
    start: Pixel,
    goal: Pixel,
    gsd_m: float,
    limit_m: float,
    lam: float,
    incumbent: float,
    max_labels: int = MAX_LABELS,
    rel_gap: float = 0.0,
) -> Closed:
    """Search the paths within ``limit_m`` cheaper than ``incumbent`` (module docstring).

    ``lam`` is the multiplier of the best Lagrangian bound (any ``lam >= 0`` keeps the search
    exact; the best one prunes most); ``w`` the risk weights (``inf`` impassable).
    ``rel_gap``: paths less than this fraction cheaper than the best found are not looked for
    (the search is then much smaller; the bound proved says what was left).
    """
    win = Window.around(w, start, goal, limit_m / gsd_m)
    ww = win.w
    ends = np.array([win.flat(start), win.flat(goal)], dtype=np.int64)
    length_to, risk_to, lagr_to = _bounds(ww, win, start, goal, gsd_m, limit_m, lam, incumbent)
    corridor = int(np.isfinite(length_to[0]).sum())
    cost, bound, count, flat = _labels(
        ww,
        ends,
        risk_to,
        length_to,
        lagr_to,
        lam,
        gsd_m,
        limit_m,
        incumbent,
        max(int(max_labels), 16),
        rel_gap,
    )
    if len(flat) == 0:
        return Closed(None, incumbent, min(bound, incumbent), int(count), corridor)
    return Closed(win.pixels(_without_loops(flat)), cost, bound, int(count), corridor)


def _bounds(  # noqa: PLR0913
    w: FloatArray,
    win: Window,
    start: Pixel,
    goal: Pixel,
    gsd: float,
    limit: float,
    lam: float,
    ub: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``[side, pixel]``: the exact length, risk and Lagrangian cost to the goal (side 0,
    the forward labels' bounds) and to the start (side 1), each pair of searches on the pixels
    the last pair left: a path within the limit cheaper than ``ub`` passes only pixels whose
    two lengths sum to at most the limit, whose two risks sum below ``ub``, and whose two
    Lagrangian costs sum below ``ub + lam x limit`` (so the bounds are exact on that part of
    the map, which is all the labels need). ``inf``: no such path passes the pixel."""
    to = [np.empty((2, w.size)) for _ in range(3)]
    ends = [(goal[0] - win.row0, goal[1] - win.col0), (start[0] - win.row0, start[1] - win.col0)]
    part = w
    for j, (a, b, cutoff) in enumerate(
        ((0.0, 1.0, limit), (1.0, 0.0, ub), (1.0, lam, ub + lam * limit))
    ):
        cutoff *= 1.0 + _SLACK
        d0 = _costs_from(part, *ends[0], gsd, a, b, cutoff)
        part = np.where(np.isfinite(d0).reshape(w.shape), part, np.inf)
        d1 = _costs_from(part, *ends[1], gsd, a, b, cutoff)
        ok = d0 + d1 <= cutoff
        part = np.where(ok.reshape(w.shape), part, np.inf)
        to[j][0], to[j][1] = d0, d1
    gone = ~np.isfinite(part).ravel()
    for t in to:
        t[:, gone] = np.inf
    return to[0], to[1], to[2]
