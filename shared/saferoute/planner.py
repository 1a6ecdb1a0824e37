"""Optimal least-risk paths on the 8-connected pixel grid.

Step cost between 8-neighbours ``a`` and ``b``::

    cost(a, b) = step_length_m(a, b) * (w[a] + w[b]) / 2

with ``step_length_m`` = gsd or sqrt(2) x gsd. This is the definition of
``skimage.graph.MCP_Geometric`` (mean of the two pixels' weights), so the two compare exactly,
and it is symmetric: the path from A to B costs what the path from B to A costs. Pixels of
infinite weight are impassable.

The search is A* with the octile distance x the smallest weight as heuristic (admissible and
consistent), optionally tightened by landmarks (ALT, :class:`Landmarks`). Its queue is Dial's
bucket queue on the key ``f = g + h`` with buckets as wide as the cheapest step, first in first
out within a bucket, and the search is label correcting (a node improved after its expansion is
expanded again), which keeps it exact without ordering nodes within a bucket: no heap, no
decrease-key (a small heap holds only keys beyond the ring of buckets), 9 B per node (see
:func:`_search`). On maps from :data:`BOTH_WAYS_NODES` pixels two such searches run at once
on two threads, one from each end, pruned by what the other has done (:func:`_both_ways`;
9 B per node each). Where several paths share the optimal cost, which one the two-way search
returns depends on the threads' timing: the cost is exact and the same on every run, the path
(and so the waypoints and the receipt's other figures) may be another optimum next time. The
same loop without a goal or heuristic is the Dijkstra that builds the landmark tables.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np
import numpy.typing as npt

from saferoute._relaxed import load_relaxed, store_relaxed
from saferoute.errors import InputError, NoRouteError

SQRT2 = math.sqrt(2.0)
# (d_row, d_col) of the 8 neighbours and their step lengths in pixels; diagonals are odd
# indices (numba freezes these module globals into the compiled code as constants)
_DR = np.array([-1, -1, 0, 1, 1, 1, 0, -1], dtype=np.int64)
_DC = np.array([0, 1, 1, 1, 0, -1, -1, -1], dtype=np.int64)
_LEN = np.array([1.0, SQRT2, 1.0, SQRT2, 1.0, SQRT2, 1.0, SQRT2])
_MAX_BUCKETS = 1 << 16
_NO_POTENTIAL = np.zeros(0)
_NO_STEPS = np.zeros(0, dtype=np.int8)
_DONE = 8
"""Flag in ``parent`` (above the step's 3 bits): the node was expanded at its current cost."""


@dataclass(frozen=True)
class PlanResult:
    """An optimal path and what finding it took."""

    path: npt.NDArray[np.int64]
    """(N, 2) pixels ``(row, col)`` from start to goal."""
    cost: float
    """Sum of step costs [m x weight]."""
    expanded: int
    """Nodes taken off the queue and expanded (re-expansions counted)."""
    seconds: float
    cut: float = math.inf
    """With ``plan(..., reach_m=)``, searched one way: the least key (cost from the start +
    heuristic) of a pixel the reach left out, ``inf`` if none. A path cheaper than this would
    have passed such a pixel first, so with ``cut >= cost`` no path at all is cheaper: the
    path is optimal without the reach too. ``-inf``: searched from both ends, not known."""
    potential: npt.NDArray[np.float64] | None = None
    """With ``plan(..., keep_potential=True)``: per pixel (row-major), a lower bound of the cost
    between the start and it, exact where the search settled it, elsewhere ``cost - h`` (a
    pixel the search left had ``g + h >= cost``); consistent, so it is a heuristic towards the
    start for later searches on these weights or heavier ones, within the same reach or a
    smaller one (within a reach it bounds the costs of paths in reach only)."""


@nb.njit(cache=True, inline="always")
def _h(
    r: int,
    c: int,
    gr: int,
    gc: int,
    h_scale: float,
    lm: npt.NDArray[np.float32],
    lm_goal: npt.NDArray[np.float64],
    node: int,
    lm_eps: float,
    lm_scale: float,
    lam_step: float = 0.0,
    pot: npt.NDArray[np.float64] = _NO_POTENTIAL,
) -> float:
    """The heuristic at pixel ``(r, c)``: the largest of its lower bounds.

    ``lam_step`` is the length price per pixel (``lam x gsd``) the search adds to the weights:
    the landmark bound and the potential ``pot`` (both on the weights without it) are raised
    by ``lam_step x`` the octile distance, each sum a consistent bound on ``w + lam``."""
    octile = _octile(r, c, gr, gc)
    h = h_scale * octile
    extra = lam_step * octile
    if pot.shape[0] > 0:
        a = pot[node] + extra
        if a > h:
            h = a
    for i in range(lm_goal.shape[0]):
        dn = np.float64(lm[node, i])
        dg = lm_goal[i]
        if dn == np.inf or dg == np.inf:
            if dn != dg:
                return np.inf  # different components: the goal cannot be reached from here
            continue
        a = lm_scale * abs(dg - dn) - lm_eps + extra
        if a > h:
            h = a
    return h


@nb.njit(cache=True)
def _key(  # noqa: PLR0913
    r: int,
    c: int,
    gr: int,
    gc: int,
    h_scale: float,
    lm: npt.NDArray[np.float32],
    lm_goal: npt.NDArray[np.float64],
    node: int,
    lm_eps: float,
    lm_scale: float,
    lam_step: float,
    pot: npt.NDArray[np.float64],
) -> float:
    """:func:`_h`, called rather than inlined (on the rare path of a pixel out of reach)."""
    return _h(r, c, gr, gc, h_scale, lm, lm_goal, node, lm_eps, lm_scale, lam_step, pot)


@nb.njit(cache=True, inline="always")
def _beyond(r: int, c: int, ar: int, ac: int, br: int, bc: int, reach: float) -> bool:
    """Whether pixel ``(r, c)`` is out of ``reach`` [px] of the ends ``a`` and ``b``: no
    8-connected path between them that long passes it (the octile distances to both ends add
    up to more; the pixels within reach make an ellipse round the two)."""
    return _octile(r, c, ar, ac) + _octile(r, c, br, bc) > reach


@nb.njit(cache=True, inline="always")
def _octile(r: int, c: int, gr: int, gc: int) -> float:
    """The length [px] of the shortest 8-connected path between two pixels, obstacles aside."""
    dy = abs(r - gr)
    dx = abs(c - gc)
    return max(dx, dy) + 0.41421356237309515 * min(dx, dy)


@nb.njit(cache=True, inline="always")
def _grown(a: npt.NDArray[Any]) -> npt.NDArray[Any]:
    """``a`` in an array twice as long (queues start small and grow as the frontier does)."""
    b = np.empty(2 * a.shape[0], dtype=a.dtype)
    b[: a.shape[0]] = a
    return b


# an indexed binary heap (positions in ``pos``, for decrease-key): saferoute.bidirectional's queue
@nb.njit(cache=True, inline="always")
def _sift_up(
    hn: npt.NDArray[np.int32], hk: npt.NDArray[np.float64], pos: npt.NDArray[np.int32], i: int
) -> None:
    v = hn[i]
    k = hk[i]
    while i > 0:
        p = (i - 1) >> 1
        if hk[p] <= k:
            break
        hn[i] = hn[p]
        hk[i] = hk[p]
        pos[hn[i]] = i
        i = p
    hn[i] = v
    hk[i] = k
    pos[v] = i


@nb.njit(cache=True, inline="always")
def _sift_down(
    hn: npt.NDArray[np.int32],
    hk: npt.NDArray[np.float64],
    pos: npt.NDArray[np.int32],
    i: int,
    size: int,
) -> None:
    v = hn[i]
    k = hk[i]
    while True:
        c = 2 * i + 1
        if c >= size:
            break
        if c + 1 < size and hk[c + 1] < hk[c]:
            c += 1
        if hk[c] >= k:
            break
        hn[i] = hn[c]
        hk[i] = hk[c]
        pos[hn[i]] = i
        i = c
    hn[i] = v
    hk[i] = k
    pos[v] = i


# the overflow heap of :func:`_search`: lazy, no positions
@nb.njit(cache=True, inline="always")
def _heap_up(hk: npt.NDArray[np.float64], hn: npt.NDArray[np.int32], i: int) -> None:
    k = hk[i]
    v = hn[i]
    while i > 0:
        p = (i - 1) >> 1
        if hk[p] <= k:
            break
        hk[i] = hk[p]
        hn[i] = hn[p]
        i = p
    hk[i] = k
    hn[i] = v


@nb.njit(cache=True, inline="always")
def _heap_down(hk: npt.NDArray[np.float64], hn: npt.NDArray[np.int32], size: int) -> None:
    k = hk[0]
    v = hn[0]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= size:
            break
        if c + 1 < size and hk[c + 1] < hk[c]:
            c += 1
        if hk[c] >= k:
            break
        hk[i] = hk[c]
        hn[i] = hn[c]
        i = c
    hk[i] = k
    hn[i] = v


@nb.njit(cache=True, nogil=True)
def _search(  # noqa: PLR0913, PLR0912, PLR0915
    w: npt.NDArray[np.float64],
    sr: int,
    sc: int,
    gr: int,
    gc: int,
    gsd: float,
    h_scale: float,
    delta: float,
    n_buckets: int,
    lm: npt.NDArray[np.float32],
    lm_eps: float,
    lm_scale: float,
    g: npt.NDArray[np.float64],
    parent: npt.NDArray[np.int8],
    lam_step: float,
    pot: npt.NDArray[np.float64],
    other_g: npt.NDArray[np.float64],
    other_parent: npt.NDArray[np.int8],
    share: npt.NDArray[np.float64],
    side: int,
    reach: float,
) -> tuple[int, float]:
    """A* from ``(sr, sc)`` to ``(gr, gc)`` on a bucket queue (Dial's), label correcting.

    Fills ``g`` (costs from the start) and ``parent`` (the step that reached each node, plus
    :data:`_DONE` once the node is expanded at that cost) and returns the number of
    expansions and the least key of a pixel ``reach`` left out (:attr:`PlanResult.cut`).
    ``g`` and ``parent`` come from a :class:`_Workspace` (at least ``H x W``
    long; ``g`` is initialised here): 9 B per node, nothing else is per node. A goal off the
    map (``gr = -1``) with ``h_scale = 0`` and no landmarks makes it Dijkstra to every pixel.
    ``lam_step`` adds a length price to every step (``lam_step`` per pixel of its length) and
    raises the heuristic with it (:func:`_h`), ``pot`` raises it with a potential;
    ``reach`` [px] confines the search to the pixels a path that long can pass (:func:`_beyond`;
    ``inf``: all).
    ``other_g``, ``other_parent`` and ``share`` (empty: one way) make it side ``side`` of the
    search from both ends (:func:`_both_ways`: ``g`` is then set by the caller, and the
    search prunes and stops on what the other side shares).

    Keys ``f = g + h`` are filed in a ring of ``n_buckets`` buckets of width ``delta`` (the
    cheapest step's cost), first-in first-out lists of entries from a small pool that is
    recycled as buckets empty, so the queue holds only the frontier and stays in cache. A
    bitmap of the non-empty buckets finds the next one in a sparse ring; keys beyond the ring
    (steps over very heavy pixels: objects' factors multiply to weight ranges of 1e9-1e15 in
    replanning windows) wait in an overflow heap until the ring reaches them. Nothing is
    removed from the middle of the queue: a node whose cost improves is filed again (its
    ``_DONE`` flag cleared), and the entry left behind is dropped when it comes up.

    Nodes leave a bucket in any order, so a node may be expanded at a cost up to ``delta``
    above its best one; it is expanded again when the better way turns up (label correcting).
    That is exact for any admissible heuristic: while the goal's cost ``best`` is above the
    optimum, the optimal path has a node filed at its optimal cost with a key at most the
    optimum, and the search stops only when no key below ``best`` is left. With the
    consistent heuristics used here re-expansions are rare (0.1-2 % on city maps and
    replanning windows) and the queue costs far less than a heap's exact order (2.5x less
    CPU than a heap over the benchmark's replanning windows).
    """
    H, W = w.shape
    bidir = other_g.shape[0] > 0
    if bidir and pot.shape[0] > 0:
        raise ValueError("a potential bounds the cost to the goal only: one side, not both")
    if not bidir:  # both sides' costs are set before either side starts (:func:`_both_ways`)
        for i in range(H * W):
            g[i] = np.inf
    wf = w.reshape(H * W)  # a view (w is C-contiguous): neighbours by offset
    off = np.empty(8, dtype=np.int64)
    step = np.empty(8)
    for d in range(8):
        off[d] = _DR[d] * W + _DC[d]
        step[d] = _LEN[d] * gsd * 0.5  # the same product as ln[d] * gsd * 0.5 * (wu + wv)
    lam2 = 2.0 * lam_step / gsd  # the length price on both ends of a step (0: exactly wu + wv)
    confined = reach < np.inf
    head = np.full(n_buckets, -1, dtype=np.int32)
    tail = np.full(n_buckets, -1, dtype=np.int32)
    en = np.empty(1 << 12, dtype=np.int32)  # entries: node, next entry
    ex = np.empty(1 << 12, dtype=np.int32)
    dr, dc = _DR, _DC
    goal = gr * W + gc if gr >= 0 else -1
    lm_goal = np.empty(lm.shape[1])
    for i in range(lm_goal.shape[0]):
        lm_goal[i] = lm[goal, i]

    s = sr * W + sc
    lm_start = np.empty(lm.shape[1])  # the bound towards the start, for the other side's
    for i in range(lm_start.shape[0]):
        lm_start[i] = lm[s, i]
    mine = 8 * side  # this side's slots in ``share`` (cache lines apart), then the other's
    theirs = 8 - mine
    f_other = 0.0  # the other side's queue bound and best meeting, as last read
    l_other = np.inf
    f0 = _h(sr, sc, gr, gc, h_scale, lm, lm_goal, s, lm_eps, lm_scale, lam_step, pot)
    best = 0.0 if s == goal else np.inf
    lim = best  # the best path known to either side
    g[s] = 0.0
    parent[s] = 0
    en[0] = s
    ex[0] = -1
    head[0] = tail[0] = 0
    used = 1
    free = -1
    listed = 1  # entries in the ring, including those left behind
    cur = 0
    expanded = 0
    cut = np.inf
    n_words = n_buckets >> 6
    occ = np.zeros(n_words, dtype=np.uint64)
    occ[0] = np.uint64(1)
    ok = np.empty(16)
    on = np.empty(16, dtype=np.int32)
    o_size = 0
    one = np.uint64(1)
    allbits = ~np.uint64(0)
    while True:
        b = cur % n_buckets
        e = head[b]
        if e == -1:
            # the next non-empty bucket of the ring, from the bitmap
            nxt = -1
            if listed > 0:
                wi = b >> 6
                word = occ[wi] & (allbits << np.uint64(b & 63))
                k = 0
                while word == 0 and k <= n_words:
                    wi += 1
                    if wi == n_words:
                        wi = 0
                    word = occ[wi]
                    k += 1
                low = word & (~word + one)
                bit = wi * 64 + int(math.log2(float(low)))
                nxt = cur + (bit - b) % n_buckets
            if o_size > 0:
                ko = max(int((ok[0] - f0) / delta), cur)
                if nxt == -1 or ko < nxt:
                    nxt = ko
            if nxt == -1:
                break
            cur = max(nxt, cur + 1) if nxt == cur else nxt
            bound = f0 + (cur - 1) * delta  # at most every key left in the queue
            if bidir:
                store_relaxed(share, mine, bound)
                f_other = load_relaxed(share, theirs)
                l_other = load_relaxed(share, theirs + 1)
                lim = min(best, l_other)
            if max(bound, f_other) >= lim:
                break
            while o_size > 0 and (ok[0] - f0) / delta < cur + n_buckets - 1:
                v = on[0]
                kb = max(int((ok[0] - f0) / delta), cur)
                o_size -= 1
                if o_size > 0:
                    ok[0] = ok[o_size]
                    on[0] = on[o_size]
                    _heap_down(ok, on, o_size)
                if parent[v] >= _DONE:
                    continue
                if free != -1:
                    e = free
                    free = ex[e]
                else:
                    if used == en.shape[0]:
                        en = _grown(en)
                        ex = _grown(ex)
                    e = used
                    used += 1
                bb = kb % n_buckets
                en[e] = v
                ex[e] = -1
                if head[bb] == -1:
                    head[bb] = e
                    occ[bb >> 6] |= one << np.uint64(bb & 63)
                else:
                    ex[tail[bb]] = e
                tail[bb] = e
                listed += 1
            continue
        u = en[e]
        head[b] = ex[e]
        if head[b] == -1:
            occ[b >> 6] &= ~(one << np.uint64(b & 63))
        ex[e] = free
        free = e
        listed -= 1
        pu = parent[u]
        if pu >= _DONE:
            continue
        gu = g[u]
        ur = u // W
        uc = u - ur * W
        if bidir:
            # a meeting, checked as nodes are expanded (once each, not at every step: late
            # is safe, :func:`_both_ways`): the other side's step first (1 B a pixel, mostly
            # in cache), its cost only where it has one
            if load_relaxed(other_parent, u) >= 0:
                m = gu + load_relaxed(other_g, u)
                if m < best:
                    best = m
                    lim = min(lim, m)
                    store_relaxed(share, mine + 1, m)
            # no path through u beats lim: it reaches the other side's frontier, whose keys
            # are >= f_other, and h towards our start is consistent (:func:`_both_ways`)
            if (
                gu + f_other >= lim
                and gu
                + f_other
                - _h(ur, uc, sr, sc, h_scale, lm, lm_start, u, lm_eps, lm_scale, lam_step, pot)
                >= lim
            ):
                continue
        parent[u] = pu | _DONE
        expanded += 1
        wu = wf[u]
        inner = ur > 0 and ur < H - 1 and uc > 0 and uc < W - 1
        for d in range(8):
            vr = ur + dr[d]
            vc = uc + dc[d]
            if not inner and (vr < 0 or vr >= H or vc < 0 or vc >= W):
                continue
            v = u + off[d]
            wv = wf[v]
            if not wv < np.inf:
                continue
            ng = gu + step[d] * (wu + wv + lam2)
            if not ng < g[v]:
                continue
            if confined and _beyond(vr, vc, sr, sc, gr, gc, reach):
                # never labelled (neither side meets the other there); its key, for ``cut``
                # (a call, not inlined: the loop stays as small as without a reach)
                cut = min(
                    cut,
                    ng
                    + _key(
                        vr, vc, gr, gc, h_scale, lm, lm_goal, v, lm_eps, lm_scale, lam_step, pot
                    ),
                )
                continue
            g[v] = ng
            parent[v] = d
            if v == goal:
                best = min(best, ng)
                lim = min(lim, ng)
                continue
            f = ng + _h(vr, vc, gr, gc, h_scale, lm, lm_goal, v, lm_eps, lm_scale, lam_step, pot)
            if not f < lim:
                continue
            if (f - f0) / delta >= cur + n_buckets - 1:
                if o_size == ok.shape[0]:
                    ok = _grown(ok)
                    on = _grown(on)
                ok[o_size] = f
                on[o_size] = v
                _heap_up(ok, on, o_size)
                o_size += 1
                continue
            if free != -1:
                e = free
                free = ex[e]
            else:
                if used == en.shape[0]:
                    en = _grown(en)
                    ex = _grown(ex)
                e = used
                used += 1
            # the key's bucket in the ring: cur's plus the distance (< n_buckets - 1), wrapped
            bb = b + (max(int((f - f0) / delta), cur) - cur)
            if bb >= n_buckets:
                bb -= n_buckets
            en[e] = v
            ex[e] = -1
            if head[bb] == -1:
                head[bb] = e
                occ[bb >> 6] |= one << np.uint64(bb & 63)
            else:
                ex[tail[bb]] = e
            tail[bb] = e
            listed += 1
    if bidir:
        store_relaxed(share, mine, np.inf)  # done: the other side prunes all it has left
    return expanded, cut


@nb.njit(cache=True)
def _trace(
    parent: npt.NDArray[np.int8], W: int, sr: int, sc: int, gr: int, gc: int
) -> npt.NDArray[np.int64]:
    dr, dc = _DR, _DC
    out = []
    r, c = gr, gc
    out.append((r, c))
    while r != sr or c != sc:
        d = parent[r * W + c] & 7
        r -= dr[d]
        c -= dc[d]
        out.append((r, c))
    res = np.empty((len(out), 2), dtype=np.int64)
    for i in range(len(out)):
        res[len(out) - 1 - i, 0] = out[i][0]
        res[len(out) - 1 - i, 1] = out[i][1]
    return res


@nb.njit(cache=True, nogil=True)
def _clear(g: npt.NDArray[np.float64], parent: npt.NDArray[np.int8]) -> None:
    """Costs ``inf`` and steps -1: no pixel reached yet (what the other side reads)."""
    for i in range(g.shape[0]):
        g[i] = np.inf
        parent[i] = -1


@nb.njit(cache=True, nogil=True)
def _meeting(
    ga: npt.NDArray[np.float64],
    pa: npt.NDArray[np.int8],
    gb: npt.NDArray[np.float64],
    pb: npt.NDArray[np.int8],
    n: int,
) -> tuple[float, int]:
    """The pixel with the least ``ga + gb`` and that sum (``inf, -1`` if none is finite),
    among the pixels both sides reached (steps ``pa``, ``pb`` set: 1 B a pixel to read)."""
    best, at = np.inf, -1
    for i in range(n):
        if pa[i] >= 0 and pb[i] >= 0:
            x = ga[i] + gb[i]
            if x < best:
                best, at = x, i
    return best, at


@nb.njit(cache=True, nogil=True)
def _weight_range(w: npt.NDArray[np.float64]) -> tuple[float, float, bool]:
    """Smallest and largest finite weight, and whether every weight is positive or +inf.

    One pass (replanning checks a fresh window every time; numpy took ~4 passes).
    """
    lo, hi, ok = np.inf, 0.0, True
    for x in w.flat:
        if x == np.inf:
            continue
        if not x > 0.0:  # zero, negative, -inf or NaN
            ok = False
        elif x < lo:
            lo = x
        if x > hi:
            hi = x
    return lo, hi, ok


@nb.njit(cache=True, nogil=True)
def _store_rounded_down(
    g: npt.NDArray[np.float64], dist: npt.NDArray[np.float32], col: int
) -> float:
    """``dist[:, col]`` = costs ``g`` as float32 rounded down (a lower bound still); returns the
    largest finite cost. One pass, in the thread (numpy took several and ~10 B per pixel)."""
    top = 0.0
    for i in range(dist.shape[0]):
        x = g[i]
        d = np.float32(x)
        if np.float64(d) > x:
            d = np.nextafter(d, np.float32(0.0))
        dist[i, col] = d
        if x < np.inf and x > top:
            top = x
    return top


def _check_pixel(weights: npt.NDArray[np.float64], p: tuple[int, int], what: str) -> None:
    H, W = weights.shape
    r, c = p
    if not (0 <= r < H and 0 <= c < W):
        raise InputError(f"{what} pixel (row {r}, col {c}) is off the {H}x{W} map")
    if not np.isfinite(weights[r, c]):
        raise InputError(f"{what} pixel (row {r}, col {c}) is on impassable ground")


def _prepare(
    weights: npt.NDArray[np.float64],
    gsd_m: float,
    lam: float = 0.0,
    known_range: tuple[float, float] | None = None,
) -> tuple[npt.NDArray[np.float64], float, float, int]:
    """Checked weights, their smallest (plus the length price ``lam`` the search adds to
    every weight), and the queue's bucket width and ring size. ``known_range``: the weights'
    :func:`weight_range`, already checked.

    Buckets are exactly as wide as the cheapest step, never wider: widened to fit a huge
    weight range into the ring, first in, first out re-expanded 20-500x as many nodes in
    replanning windows. The ring covers the largest rise of a key from one node to the next
    (one step plus the heuristic's change), or :data:`_MAX_BUCKETS`; keys beyond it wait in
    the overflow heap (:func:`_search`). A multiple of 64, for the bitmap.
    """
    w = np.ascontiguousarray(weights, dtype=np.float64)
    if w.ndim != 2 or w.size == 0:
        raise InputError(f"weights must be a non-empty 2-D array, got shape {w.shape}")
    if not (math.isfinite(gsd_m) and gsd_m > 0):
        raise InputError(f"gsd must be a positive number of metres, got {gsd_m!r}")
    w_min, w_max = weight_range(w) if known_range is None else known_range
    w_min, w_max = w_min + lam, w_max + lam
    delta = gsd_m * w_min
    rise = 2.0 * SQRT2 * gsd_m * w_max
    n_buckets = int(min(rise / delta + 3.0, _MAX_BUCKETS))
    return w, w_min, delta, (n_buckets + 63) // 64 * 64


def weight_range(weights: npt.NDArray[np.float64]) -> tuple[float, float]:
    """The smallest and largest finite weight, checked: every weight positive or ``inf``,
    not all ``inf`` (else :class:`InputError`)."""
    w_min, w_max, ok = _weight_range(np.ascontiguousarray(weights, dtype=np.float64))
    if not ok or not w_min < np.inf:
        raise InputError(
            "weights must be positive numbers or inf (impassable); found zero, negative or NaN"
            if not ok
            else "weights must not be all inf (impassable): no pixel can be flown over"
        )
    return w_min, w_max


_NO_LANDMARKS = np.zeros((1, 0), dtype=np.float32)
_NO_ALT = (_NO_LANDMARKS, 0.0, 1.0)
LANDMARK_COUNT = 4
"""Landmarks per table (the map's corners; fewer when corners share a nearest passable pixel)."""
_KEEP_NODES = 1 << 22
"""Workspaces up to this many nodes (4 Mpx: replanning windows, small maps) are kept per
thread and reused; larger ones are allocated per search, so a worker does not hold 9 B per
pixel of a big map between missions."""
_kept = threading.local()


class _Workspace:
    """The per-node arrays of one search (9 B per node: cost and step; the queue is apart)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.g = np.empty(n, dtype=np.float64)
        self.parent = np.empty(n, dtype=np.int8)

    @classmethod
    def get(cls, n: int, slot: int = 0) -> _Workspace:
        """A workspace of at least ``n`` nodes: this thread's kept one when it is big enough
        (``slot`` 1: the second one, for the search from the goal)."""
        if n > _KEEP_NODES:
            return cls(n)
        name = f"ws{slot}"
        ws: _Workspace | None = getattr(_kept, name, None)
        if ws is None or ws.n < n:
            ws = cls(n)
            setattr(_kept, name, ws)
        return ws


@dataclass(frozen=True)
class Landmarks:
    """Exact costs from a few landmark pixels to every pixel, for a tighter A* heuristic (ALT).

    By the triangle inequality ``|d(L, goal) - d(L, n)|`` is a lower bound of ``d(n, goal)``
    for every landmark ``L`` (costs are symmetric). Built once per map (one full Dijkstra per
    landmark) and valid for any start and goal, and also for any weight map that is pointwise
    at least as heavy (replanning only multiplies weights by factors >= 1). Distances are
    stored as float32 rounded down; the bound used is ``scale x |...| - eps``, which stays
    admissible and consistent despite the rounding.
    """

    pixels: npt.NDArray[np.int64]
    dist: npt.NDArray[np.float32]
    """(H x W, L) costs, row-major pixels; one row holds all landmarks of a pixel."""
    eps: float
    scale: float
    shape: tuple[int, int]
    gsd_m: float

    @classmethod
    def build(
        cls,
        weights: npt.NDArray[np.float64],
        gsd_m: float = 1.0,
        progress: Callable[[float, str], None] | None = None,
    ) -> Landmarks:
        """Landmarks at the 4 corners (nearest passable pixel; :data:`LANDMARK_COUNT`).

        Four, not more: the edge midpoints as well doubled the build time and the table, for
        the same expansions corner to corner and 20-40 % fewer mid-range (city maps 1500^2
        and 4000^2, benchmarks/planner.py).
        """
        w, w_min, delta, n_buckets = _prepare(weights, gsd_m)
        H, W = w.shape
        wanted = [(0, 0), (0, W - 1), (H - 1, W - 1), (H - 1, 0)]
        passable = np.argwhere(np.isfinite(w))
        picked: list[tuple[int, int]] = []
        for r, c in wanted:
            i = int(np.argmin((passable[:, 0] - r) ** 2 + (passable[:, 1] - c) ** 2))
            p = (int(passable[i, 0]), int(passable[i, 1]))
            if p not in picked:
                picked.append(p)
        dist = np.empty((H * W, len(picked)), dtype=np.float32)

        def one(i: int) -> float:
            ws = _Workspace.get(H * W)
            r, c = picked[i]
            # Dijkstra to every pixel: no goal, no heuristic
            _search(
                w,
                r,
                c,
                -1,
                -1,
                gsd_m,
                0.0,
                delta,
                n_buckets,
                *_NO_ALT,
                ws.g,
                ws.parent,
                0.0,
                _NO_POTENTIAL,
                _NO_POTENTIAL,
                _NO_STEPS,
                _NO_POTENTIAL,
                0,
                np.inf,
            )
            return float(_store_rounded_down(ws.g, dist, i))

        # the Dijkstras are independent and release the GIL: one per core at a time
        if progress:
            progress(0.0, "landmarks")
        with ThreadPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
            tops = []
            for done, top_i in enumerate(pool.map(one, range(len(picked)))):
                tops.append(top_i)
                if progress:
                    progress((done + 1) / len(picked), "landmarks")
        top = max(tops)
        # Rounding down by up to one float32 ulp u makes |d(L,goal) - d(L,n)| admissible up to
        # u but inconsistent by up to u per step, and inconsistency re-opens nodes in cascades
        # (measured: 10x the expansions in some windows). Scaling by 1 - 2u/c_min, with c_min
        # the cheapest step, restores consistency for every step (c >= c_min), and
        # subtracting u restores admissibility.
        u = float(np.spacing(np.float32(top)))
        c_min = gsd_m * w_min
        scale = max(0.0, 1.0 - 2.0 * u / c_min)
        return cls(np.array(picked, dtype=np.int64), dist, u, scale, (H, W), gsd_m)


@nb.njit(cache=True, nogil=True)
def _potential(  # noqa: PLR0913
    g: npt.NDArray[np.float64],
    cost: float,
    H: int,
    W: int,
    gr: int,
    gc: int,
    h_scale: float,
    lm: npt.NDArray[np.float32],
    lm_eps: float,
    lm_scale: float,
    lam_step: float,
    pot: npt.NDArray[np.float64],
    reach: float,
    sr: int,
    sc: int,
) -> npt.NDArray[np.float64]:
    """:attr:`PlanResult.potential` from a finished search's costs ``g`` (``cost``: the goal's).

    A pixel with ``g + h < cost`` was expanded, so its ``g`` is exact; any other has a true
    cost of at least ``cost - h`` (else A* would have expanded it). Both kinds are consistent
    with each other across a step (``h`` is consistent), so the result is too. Out of
    ``reach`` (of the search from ``(sr, sc)``) it is 0: no search within it goes there.
    """
    out = np.empty(H * W)
    lm_goal = np.empty(lm.shape[1])
    for i in range(lm_goal.shape[0]):
        lm_goal[i] = lm[gr * W + gc, i]
    for r in range(H):
        for c in range(W):
            v = r * W + c
            if reach < np.inf and _beyond(r, c, sr, sc, gr, gc, reach):
                out[v] = 0.0
                continue
            h = _h(r, c, gr, gc, h_scale, lm, lm_goal, v, lm_eps, lm_scale, lam_step, pot)
            gv = g[v]
            out[v] = gv if gv + h < cost else max(0.0, cost - h)
    return out


BOTH_WAYS_NODES = 1 << 20
"""Maps from this many pixels (1 Mpx) are searched from both ends at once (:func:`_both_ways`);
on smaller ones (replanning windows) a second thread costs more than it saves."""


def _both_ways(  # noqa: PLR0913
    w: npt.NDArray[np.float64],
    start: tuple[int, int],
    goal: tuple[int, int],
    gsd: float,
    h_scale: float,
    delta: float,
    n_buckets: int,
    lm: npt.NDArray[np.float32],
    lm_eps: float,
    lm_scale: float,
    lam_step: float,
    reach: float,
) -> tuple[float, npt.NDArray[np.int64] | None, int]:
    """The least cost from ``start`` to ``goal``, its path (None if there is none) and the
    expansions: two :func:`_search` at once, one from each end, on two threads.

    **The search from the goal is the same search.** A step costs ``len x (w[a] + w[b]) / 2``
    both ways, so the cost from ``goal`` to a pixel is the cost from that pixel to ``goal``,
    and the side from the goal is :func:`_search` from ``goal`` with the heuristic towards
    ``start``: the octile bound is symmetric, a landmark's ``|d(L, start) - d(L, n)|`` bounds
    ``d(n, start)`` as it bounds ``d(start, n)``; both stay consistent.

    **What the two share** (NBA*: Pijls and Post, 2009, on a bucket queue): each side ``X``
    publishes ``F_X``, a lower bound of every key in its queue (its bucket's lower edge less a
    bucket, ``inf`` once it stops), and ``L_X``, the least ``g_X(v) + g_Y(v)`` over the nodes
    ``v`` it expanded (and the goal), reading the other side's costs ``g_Y`` as they are
    (:mod:`saferoute._relaxed`: never a value kept in a register, never a torn one). With
    ``L = min(L_A, L_B)``, side ``A`` (from ``s``; ``h_A`` towards ``t``, ``h_B`` towards ``s``)

    - files no node whose key ``g_A + h_A`` is not below ``L``,
    - expands no node ``x`` with ``g_A(x) + F_B - h_B(x) >= L``: a path on from ``x`` meets
      B's frontier at some ``y``, so it costs at least ``g_A(x) + d(x, y) + g_B(y) >=
      g_A(x) + f_B(y) - h_B(x)`` (``h_B`` consistent), and ``f_B(y) >= F_B``,
    - stops when ``max(F_A, F_B) >= L`` (with ``F_B >= L`` the second rule drops every node
      left, as ``h_B(x) <= d(s, x) <= g_A(x)``) or its queue is empty.

    **Why it is exact, with no lock.** Every value either side reads late is on the safe side:
    ``F`` only rises, ``L`` and the costs only fall, and each ``L`` is the cost of a real
    path, so a late read prunes less and stops later, never wrongly. Take an optimal path
    ``P`` of cost ``C``. If some pixel of ``P`` ends with both costs exact, the final scan for
    the least ``g_A + g_B`` over the pixels both reached (after both sides are done, so no
    read is late) finds ``C``, also where neither side saw the meeting in time.
    Otherwise each side's first pixel of ``P`` not expanded at its exact cost (``a`` from
    ``s``, ``b`` from ``t``; ``a`` before ``b`` on ``P``) has its exact cost and a key at most
    ``C``. Suppose ``L > C`` throughout. Neither rule above can drop ``a`` or ``b``: the first
    rule needs a key ``>= L``; for the second, at the first time either side dropped its pixel
    the other's was still queued with a key ``>= F`` (as read), so ``g_A(a) + F_B - h_B(a) <=
    d(s, a) + d(b, t) + h_B(b) - h_B(a) <= C < L``. A side with such a pixel queued neither
    stops nor runs dry, yet both end (label correcting terminates): so ``L`` reaches ``C``,
    and the scan finds it. Unreachable goals end fast: the side in the smaller component runs
    dry, publishes ``F = inf``, and the other stops.

    The two threads share only the cost arrays (read, never written, across) and one small
    array of bounds; with one core free they take turns and stay exact.
    """
    n = w.size
    ws_a, ws_b = _Workspace.get(n), _Workspace.get(n, slot=1)
    # F_A, L_A at 0, 1; F_B, L_B at 8, 9 (each side's slots on a cache line of their own)
    share = np.zeros(16)
    share[1] = share[9] = np.inf
    ready = threading.Barrier(2, timeout=60.0)

    def side(i: int) -> int:
        me, other = (ws_a, ws_b) if i == 0 else (ws_b, ws_a)
        (r, c), (gr, gc) = (start, goal) if i == 0 else (goal, start)
        _clear(me.g, me.parent)
        ready.wait()  # neither side reads the other's costs before they are set
        return int(
            _search(
                w,
                r,
                c,
                gr,
                gc,
                gsd,
                h_scale,
                delta,
                n_buckets,
                lm,
                lm_eps,
                lm_scale,
                me.g,
                me.parent,
                lam_step,
                _NO_POTENTIAL,
                other.g,
                other.parent,
                share,
                i,
                reach,
            )[0]
        )

    with ThreadPoolExecutor(max_workers=1) as pool:
        back = pool.submit(side, 1)
        try:
            expanded = side(0)
        except BaseException:
            ready.abort()
            raise
        expanded += back.result()
    cost, v = _meeting(ws_a.g, ws_a.parent, ws_b.g, ws_b.parent, n)
    if v < 0:
        return np.inf, None, expanded
    W = w.shape[1]
    vr, vc = divmod(int(v), W)
    to_v = _trace(ws_a.parent, W, start[0], start[1], vr, vc)
    to_goal = _trace(ws_b.parent, W, goal[0], goal[1], vr, vc)[::-1]
    return float(cost), np.concatenate([to_v, to_goal[1:]]), expanded


def plan(  # noqa: PLR0913
    weights: npt.NDArray[np.float64],
    start: tuple[int, int],
    goal: tuple[int, int],
    gsd_m: float = 1.0,
    landmarks: Landmarks | None = None,
    *,
    length_price: float = 0.0,
    potential: npt.NDArray[np.float64] | None = None,
    keep_potential: bool = False,
    reach_m: float | None = None,
    known_range: tuple[float, float] | None = None,
) -> PlanResult:
    """The least-cost 8-connected path from ``start`` to ``goal`` (pixels ``(row, col)``).

    ``weights`` are positive per-pixel weights (``inf`` = impassable); ``gsd_m`` the pixel size,
    so costs are in metres x weight. ``landmarks`` built for this map (or for a map whose weights
    are nowhere heavier) make the search expand far fewer nodes; the result is the same.

    ``length_price`` ``lam``: the search is on ``weights + lam`` (every step costs ``lam`` x
    its length more; the costs returned include it); ``landmarks`` and ``potential`` are
    bounds on ``weights``, each raised by ``lam`` x the octile distance (a tighter, still
    consistent heuristic). ``potential``: per pixel, a consistent lower bound
    of the cost on ``w`` to ``goal`` (an earlier search's :attr:`PlanResult.potential` from
    ``goal``). ``keep_potential``: return the potential of this search from ``start``.
    ``reach_m``: only paths of at most this length count; the search is confined to the pixels
    they can pass (an ellipse round the two ends, :func:`_beyond`). ``known_range``: the
    weights' :func:`weight_range`, when the caller has it (the same map searched at many
    prices): the weights are not scanned again.

    Raises
    ------
    NoRouteError
        No passable path joins the two pixels (within ``reach_m``).
    """
    if not (math.isfinite(length_price) and length_price >= 0):
        raise InputError(f"the length price must be >= 0, got {length_price!r}")
    w, w_min, delta, n_buckets = _prepare(weights, gsd_m, length_price, known_range)
    _check_pixel(w, start, "start")
    _check_pixel(w, goal, "goal")
    lm, lm_eps, lm_scale = _NO_LANDMARKS, 0.0, 1.0
    if landmarks is not None:
        if landmarks.shape != w.shape or landmarks.gsd_m != gsd_m:
            raise InputError(
                f"landmarks were built for a {landmarks.shape} map at {landmarks.gsd_m} m/px,"
                f" not this {w.shape} map at {gsd_m} m/px"
            )
        lm, lm_eps, lm_scale = landmarks.dist, landmarks.eps, landmarks.scale
    pot = _NO_POTENTIAL
    if potential is not None:
        pot = np.ascontiguousarray(potential, dtype=np.float64)
        if pot.shape != (w.size,):
            raise InputError(f"the potential has {pot.size} values, the map {w.size} pixels")
    reach = np.inf
    if reach_m is not None:
        if not reach_m > 0:
            raise InputError(f"the reach must be a positive number of metres, got {reach_m!r}")
        reach = reach_m / gsd_m * (1 + 1e-9)  # (rounding: a path exactly that long counts)
        shortest = _octile(*start, *goal)
        if shortest > reach:
            raise NoRouteError(
                f"no path of at most {reach_m:.1f} m joins pixels {start} and {goal}: the"
                f" shortest possible is {shortest * gsd_m:.1f} m"
            )
    within = "" if reach_m is None else f" within reach of {reach_m:.1f} m"
    t0 = time.perf_counter()
    lam_step = length_price * gsd_m
    h_scale = gsd_m * w_min
    if potential is None and not keep_potential and w.size >= BOTH_WAYS_NODES:
        cost, both, expanded = _both_ways(
            w, start, goal, gsd_m, h_scale, delta, n_buckets, lm, lm_eps, lm_scale, lam_step, reach
        )
        if both is None:
            raise NoRouteError(f"no passable path from pixel {start} to pixel {goal}{within}")
        cut = -np.inf if reach < np.inf else np.inf
        return PlanResult(both, cost, expanded, time.perf_counter() - t0, cut)
    ws = _Workspace.get(w.size)
    expanded, cut = _search(
        w,
        *start,
        *goal,
        gsd_m,
        h_scale,
        delta,
        n_buckets,
        lm,
        lm_eps,
        lm_scale,
        ws.g,
        ws.parent,
        lam_step,
        pot,
        _NO_POTENTIAL,
        _NO_STEPS,
        _NO_POTENTIAL,
        0,
        reach,
    )
    H, W = w.shape
    cost = float(ws.g[goal[0] * W + goal[1]])
    if not math.isfinite(cost):
        raise NoRouteError(f"no passable path from pixel {start} to pixel {goal}{within}")
    path = _trace(ws.parent, W, start[0], start[1], goal[0], goal[1])
    kept = None
    if keep_potential:
        kept = _potential(
            ws.g,
            cost,
            H,
            W,
            goal[0],
            goal[1],
            h_scale,
            lm,
            lm_eps,
            lm_scale,
            lam_step,
            pot,
            reach,
            start[0],
            start[1],
        )
    return PlanResult(path, cost, int(expanded), time.perf_counter() - t0, float(cut), kept)


def path_cost(
    weights: npt.NDArray[np.float64], path: npt.NDArray[np.int64], gsd_m: float = 1.0
) -> float:
    """Cost of a pixel path under the planner's step cost (for checks and receipts)."""
    p = np.asarray(path)
    if len(p) < 2:
        return 0.0
    d = np.abs(np.diff(p, axis=0))
    if np.any(d.max(axis=1) != 1):
        raise ValueError("path steps must be between 8-neighbours")
    steps = np.where(d.sum(axis=1) == 2, SQRT2, 1.0) * gsd_m
    w = weights[p[:, 0], p[:, 1]]
    return float(np.sum(steps * 0.5 * (w[:-1] + w[1:])))
