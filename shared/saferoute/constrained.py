"""Closing the duality gap of the detour budget one way: label setting inside the Lagrangian
corridor. The default is now the bidirectional search of :mod:`saferoute.bidirectional`
(labels from both ends to the halfway point: far fewer labels on the hard pairs); this one
stays as ``within_length(..., closing="corridor")``, the reference it is tested and measured
against.

:func:`saferoute.tradeoff.within_length` finds, by Lagrangian relaxation, a path within the
length limit (cost ``UB``) and a lower bound ``LB`` on the budgeted optimum, proved by a
multiplier ``lam``. A path that beats ``UB`` must have ``C + lam L < UB + lam x limit``: its
Lagrangian cost exceeds the Lagrangian optimum by less than the gap ``UB - LB``. Only such
paths are candidates, and :func:`close_gap` enumerates them exactly (after Carlyle, Royset and
Wood's Lagrangian relaxation and enumeration for constrained shortest paths):

1. *corridor*: a reverse A* from the goal on ``w + lam`` settles every pixel ``v`` with
   ``d(v) + h(v) <= UB + lam x limit`` (``d`` its exact Lagrangian cost to the goal, ``h`` a
   consistent lower bound to the start: the landmarks plus ``lam`` x the octile distance).
   No candidate passes a pixel outside it.
2. *labels*: a best-first label-setting search from the start, a label being a partial path
   ``(pixel, risk c, length l)``. Its key ``c + d(v) - lam (limit - l)`` is a lower bound on
   the risk of every budgeted completion; labels whose key reaches ``UB``, whose length plus
   the octile distance to the goal exceeds the limit, or that another label at the same pixel
   dominates (no riskier and no longer) are dropped. Each label reaching the goal within the
   limit lowers ``UB``.

When the queue's smallest key reaches ``UB`` the incumbent is optimal (gap 0); with a target
gap ``g``, labels within ``g`` of ``UB`` are dropped as well, and the smallest key dropped is
the bound proved (a much smaller search for a gap of at most ``g``). When the label budget
runs out first, the smallest key is a proved lower bound (no unexplored path costs less), so
the gap reported stays honest. Lengths are counted as (orthogonal, diagonal) steps,
so equal lengths compare equal; risks compare with a relative tolerance of 1e-12.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
import numpy.typing as npt

from saferoute.planner import _DC, _DR, _LEN, SQRT2, Landmarks, _h, _sift_down, _sift_up

FloatArray = npt.NDArray[np.float64]
Pixel = tuple[int, int]

MAX_LABELS = 2_000_000
"""Labels one gap-closing search may create (~40 B each)."""


@nb.njit(cache=True, nogil=True)
def _corridor(  # noqa: PLR0913
    w: FloatArray,
    lam: float,
    sr: int,
    sc: int,
    gr: int,
    gc: int,
    gsd: float,
    h_scale: float,
    lm: npt.NDArray[np.float32],
    lm_eps: float,
    lm_scale: float,
    cutoff: float,
    pot: FloatArray,
) -> FloatArray:
    """Exact Lagrangian costs to ``(gr, gc)`` on ``w + lam`` of every pixel whose cost plus the
    lower bound to ``(sr, sc)`` is at most ``cutoff``; ``inf`` elsewhere."""
    H, W = w.shape
    n = H * W
    d = np.full(n, np.inf)
    closed = np.zeros(n, dtype=np.bool_)
    pos = np.full(n, -1, dtype=np.int32)
    hn = np.empty(n, dtype=np.int32)
    hk = np.empty(n, dtype=np.float64)
    lm_s = np.empty(lm.shape[1])
    for i in range(lm_s.shape[0]):
        lm_s[i] = lm[sr * W + sc, i]
    lam_step = lam * gsd
    g0 = gr * W + gc
    d[g0] = 0.0
    hn[0] = g0
    hk[0] = 0.0
    pos[g0] = 0
    size = 1
    while size > 0:
        u = hn[0]
        fu = hk[0]
        size -= 1
        if size > 0:
            hn[0] = hn[size]
            hk[0] = hk[size]
            _sift_down(hn, hk, pos, 0, size)
        pos[u] = -1
        if fu > cutoff:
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
            nd = d[u] + _LEN[k] * gsd * (0.5 * (wu + wv) + lam)
            if not nd < d[v]:
                continue
            d[v] = nd
            f = nd + _h(vr, vc, sr, sc, h_scale, lm, lm_s, v, lm_eps, lm_scale, lam_step, pot)
            if f > cutoff:
                continue
            if pos[v] >= 0:
                hk[pos[v]] = f
                _sift_up(hn, hk, pos, pos[v])
            else:
                hn[size] = v
                hk[size] = f
                _sift_up(hn, hk, pos, size)
                size += 1
    for i in range(n):
        if not closed[i]:
            d[i] = np.inf
    return d


@nb.njit(cache=True, inline="always")
def _push(hk: FloatArray, hl: npt.NDArray[np.int32], size: int, key: float, lab: int) -> None:
    i = size
    while i > 0:
        p = (i - 1) >> 1
        if hk[p] <= key:
            break
        hk[i] = hk[p]
        hl[i] = hl[p]
        i = p
    hk[i] = key
    hl[i] = lab


@nb.njit(cache=True, inline="always")
def _pop(hk: FloatArray, hl: npt.NDArray[np.int32], size: int) -> None:
    """Remove the root of a heap of ``size`` entries (the caller reads it first)."""
    size -= 1
    key = hk[size]
    lab = hl[size]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= size:
            break
        if c + 1 < size and hk[c + 1] < hk[c]:
            c += 1
        if hk[c] >= key:
            break
        hk[i] = hk[c]
        hl[i] = hl[c]
        i = c
    hk[i] = key
    hl[i] = lab


@nb.njit(cache=True, nogil=True)
def _labels(  # noqa: PLR0913, PLR0915
    w: FloatArray,
    d: FloatArray,
    lam: float,
    sr: int,
    sc: int,
    gr: int,
    gc: int,
    gsd: float,
    limit: float,
    ub: float,
    max_labels: int,
    rel_gap: float,
) -> tuple[float, float, int, npt.NDArray[np.int64], int]:
    """Best-first label setting; returns (best risk, proved bound, labels created, the best
    path, its label) with label -1 when nothing beat ``ub``. Labels whose bound is within
    ``rel_gap`` of the incumbent are dropped too (0: exact); the smallest bound dropped
    stays part of the bound proved."""
    H, W = w.shape
    n = H * W
    head = np.full(n, -1, dtype=np.int32)
    node = np.empty(max_labels, dtype=np.int32)
    cost = np.empty(max_labels, dtype=np.float64)
    orth = np.empty(max_labels, dtype=np.int32)
    diag = np.empty(max_labels, dtype=np.int32)
    par = np.empty(max_labels, dtype=np.int32)
    nxt = np.empty(max_labels, dtype=np.int32)
    dead = np.zeros(max_labels, dtype=np.bool_)
    hk = np.empty(max_labels, dtype=np.float64)
    hl = np.empty(max_labels, dtype=np.int32)
    goal = gr * W + gc
    tol = 1e-12
    s = sr * W + sc
    node[0] = s
    cost[0] = 0.0
    orth[0] = 0
    diag[0] = 0
    par[0] = -1
    nxt[0] = -1
    head[s] = 0
    count = 1
    _push(hk, hl, 0, d[s] - lam * limit, 0)
    size = 1
    best = -1
    capped = False
    bound = 0.0
    dropped = np.inf  # the smallest bound of a label dropped for being close to the incumbent
    keep = 1.0 - max(rel_gap, tol)
    while size > 0:
        key = hk[0]
        a = hl[0]
        _pop(hk, hl, size)
        size -= 1
        if dead[a]:
            continue
        if key >= ub * keep:
            dropped = min(dropped, key)
            break
        if count + 8 > max_labels:
            capped = True
            bound = min(key, dropped)  # every path not yet completed costs at least this
            break
        u = node[a]
        ur = u // W
        uc = u - ur * W
        wu = w[ur, uc]
        for k in range(8):
            vr = ur + _DR[k]
            vc = uc + _DC[k]
            if vr < 0 or vr >= H or vc < 0 or vc >= W:
                continue
            v = vr * W + vc
            dv = d[v]
            if not dv < np.inf:
                continue
            wv = w[vr, vc]
            no = orth[a] + (1 - (k & 1))
            nd = diag[a] + (k & 1)
            ln = (no + SQRT2 * nd) * gsd
            dy = abs(vr - gr)
            dx = abs(vc - gc)
            if ln + (max(dx, dy) + (SQRT2 - 1.0) * min(dx, dy)) * gsd > limit * (1.0 + tol):
                continue
            nc = cost[a] + _LEN[k] * gsd * 0.5 * (wu + wv)
            nk = nc + dv - lam * (limit - ln)
            if nk >= ub * keep:
                dropped = min(dropped, nk)
                continue
            if v == goal:
                if not nc < ub * (1.0 - tol):
                    continue
                ub = nc
                best = count
            else:
                # dominance against the labels at v (and drop those the new one dominates)
                dominated = False
                prev = -1
                b = head[v]
                while b != -1:
                    bl = (orth[b] + SQRT2 * diag[b]) * gsd
                    if cost[b] <= nc * (1.0 + tol) and bl <= ln:
                        dominated = True
                        break
                    if nc <= cost[b] * (1.0 + tol) and ln <= bl:
                        dead[b] = True
                        nb_ = nxt[b]
                        if prev == -1:
                            head[v] = nb_
                        else:
                            nxt[prev] = nb_
                        b = nb_
                        continue
                    prev = b
                    b = nxt[b]
                if dominated:
                    continue
            i = count
            node[i] = v
            cost[i] = nc
            orth[i] = no
            diag[i] = nd
            par[i] = a
            count += 1
            if v != goal:
                nxt[i] = head[v]
                head[v] = i
                _push(hk, hl, size, nk, i)
                size += 1
    if not capped:
        bound = min(ub, dropped)
    steps = 0
    b = best
    while b != -1:
        steps += 1
        b = par[b]
    path = np.empty((steps, 2), dtype=np.int64)
    b = best
    i = steps - 1
    while b != -1:
        path[i, 0] = node[b] // W
        path[i, 1] = node[b] - (node[b] // W) * W
        i -= 1
        b = par[b]
    return ub, min(bound, ub), count, path, best


@dataclass(frozen=True)
class Closed:
    """What the gap-closing search found."""

    path: npt.NDArray[np.int64] | None
    """A path within the limit cheaper than the incumbent, or None."""
    cost: float
    """Its risk (the incumbent's when ``path`` is None)."""
    lower_bound: float
    """Proved: no path within the limit costs less."""
    labels: int
    corridor: int
    """Pixels in the corridor."""


def close_gap(
    w: FloatArray,
    start: Pixel,
    goal: Pixel,
    gsd_m: float,
    limit_m: float,
    lam: float,
    incumbent: float,
    landmarks: Landmarks | None = None,
    max_labels: int = MAX_LABELS,
    potential: FloatArray | None = None,
    rel_gap: float = 0.0,
) -> Closed:
    """Search the paths within ``limit_m`` cheaper than ``incumbent`` (module docstring).

    ``lam`` is the multiplier of the best Lagrangian bound; ``w`` the risk weights (``inf``
    impassable), ``landmarks`` built for ``w`` or a lighter map, ``potential`` consistent lower
    bounds of the cost on ``w`` from ``start`` (:attr:`saferoute.planner.PlanResult.potential`).
    ``rel_gap``: paths less than this fraction cheaper than the best found are not looked for
    (the search is then much smaller; the bound proved says what was left).
    """
    w = np.ascontiguousarray(w, dtype=np.float64)
    finite = w[np.isfinite(w)]
    h_scale = gsd_m * (float(finite.min()) + lam)
    lm = np.zeros((1, 0), dtype=np.float32)
    lm_eps, lm_scale = 0.0, 1.0
    if landmarks is not None:
        lm, lm_eps, lm_scale = landmarks.dist, landmarks.eps, landmarks.scale
    cutoff = incumbent + lam * limit_m
    pot = np.zeros(0) if potential is None else potential
    d = _corridor(
        w,
        lam,
        start[0],
        start[1],
        goal[0],
        goal[1],
        gsd_m,
        h_scale,
        lm,
        lm_eps,
        lm_scale,
        cutoff,
        pot,
    )
    cost, bound, count, path, best = _labels(
        w,
        d,
        lam,
        start[0],
        start[1],
        goal[0],
        goal[1],
        gsd_m,
        limit_m,
        incumbent,
        max_labels,
        rel_gap,
    )
    corridor = int(np.isfinite(d).sum())
    if best < 0:
        return Closed(None, incumbent, bound, int(count), corridor)
    return Closed(path, cost, bound, int(count), corridor)
