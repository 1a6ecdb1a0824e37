"""Routes across city-wide tiled maps (100 Mpx and more) in bounded memory.

Same cost model as :mod:`saferoute.planner` (step length x mean of the two pixels' weights,
8-connected, ``inf`` impassable). Two modes:

``metro`` (hierarchical, **not exact**): the weights averaged over ``k x k`` cells make a
coarse grid (``gsd x k`` per cell) that the planner solves; the coarse route's cells widened
by ``margin`` cells are a corridor, and the route is the exact optimum *inside the corridor*.
Its gap to the true optimum is measured, not bounded: ``benchmarks/citywide.py`` compares it
with exact runs on 100 Mpx maps.

``exact``: the metro route's cost is an upper bound ``UB`` of the optimum. Every pixel ``n``
on an optimal path has ``d(s, n) + h(n, goal) <= UB`` for the admissible octile bound
``h = octile x gsd x w_min``, or the landmark bound of the map's precomputed data
(:func:`precompute`) where larger; the search loads only the blocks where ``h(s, .) + h(.,
goal) <= UB`` can hold and never queues a node with ``g + h > UB``. What it drops cannot be
on an optimal path, so the route is the optimum of the whole map (tests compare it with
scipy's Dijkstra). When the corridor holds no route (a wall thinner than a cell), ``UB`` is
infinite and the search covers every block.

Both run one search over a *block-sparse grid*: the loaded ``B x B`` blocks of class codes
and a table of block ids (-1: not loaded, impassable). Per loaded pixel it keeps the class
code (1 B, weights come from a 256-entry table), the cost ``g`` (float64, 8 B), the parent
step (1 B) and a closed flag (1 B): 11 B per pixel plus the queue's frontier, against the
planner's ~41 B per pixel of the whole map. The queue is Dial's: buckets of width ``delta``
= the cheapest step's cost, so a node taken from the current bucket cannot be improved by
another of that bucket and is expanded once (a node improved after its expansion anyway, by
rounding, is queued again, so costs stay exact).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Protocol

import cv2
import numba as nb
import numpy as np
import numpy.typing as npt

from saferoute import planner
from saferoute.errors import DataError, InputError, NoRouteError
from saferoute.tiles import TiledMap

Mode = Literal["exact", "metro"]
Progress = Callable[[float, str], None]
MODES: tuple[Mode, ...] = ("exact", "metro")
CELL_PX = 16
"""Coarse cell and search block side [px] (a power of two dividing the tile size)."""
MARGIN_CELLS = 6
"""Metro corridor half-width in coarse cells around the coarse route (96 px at 16 px)."""
_PAD = 255  # class code outside the map: the weight table maps unknown codes to inf
SQRT2 = math.sqrt(2.0)
_DR = np.array([-1, -1, 0, 1, 1, 1, 0, -1], dtype=np.int64)
_DC = np.array([0, 1, 1, 1, 0, -1, -1, -1], dtype=np.int64)
_LEN = np.array([1.0, SQRT2, 1.0, SQRT2, 1.0, SQRT2, 1.0, SQRT2])
METRO_GAP_MEASURED_PCT = 0.59
"""The largest gap of metro mode to exact measured by benchmarks/citywide.py (README)."""
METRO_GAP_ZONES_MEASURED_PCT = 2.14
"""Metro's gap to exact under 30 random zones, benchmarks/tiledzones.py (docs/citywide.md)."""
NODE_BYTES = 11
"""Bytes per loaded pixel held by the search (class, g, parent, closed)."""


class Overlay(Protocol):
    """A flight's rule laid over the map's codes as blocks are loaded (the UAS zones,
    :class:`saferoute.tiledzones.ZoneOverlay`). It may only raise weights: then the bounds
    the exact mode prunes with stay admissible (proved there)."""

    def lut(self, base: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """The weight table of the codes :meth:`apply` writes (``base`` for the others)."""
        ...

    def apply(self, codes: npt.NDArray[np.uint8], r0: int, c0: int) -> None:
        """Rewrite, in place, the codes of the window whose top-left pixel is ``(r0, c0)``."""
        ...

    def coarse(
        self, coarse: npt.NDArray[np.float64], k: int, strict: bool = False
    ) -> npt.NDArray[np.float64]:
        """The coarse grid with cells the rule wholly blocks impassable (``strict``: every
        cell it touches)."""
        ...


def search_lut(tmap: TiledMap, overlay: Overlay | None = None) -> npt.NDArray[np.float64]:
    """The weight table of the search on ``tmap`` under ``overlay``."""
    lut = tmap.weights.lut()
    return lut if overlay is None else overlay.lut(lut)


def window(
    tmap: TiledMap, r0: int, r1: int, c0: int, c1: int, overlay: Overlay | None = None
) -> npt.NDArray[np.uint8]:
    """:meth:`TiledMap.window` with ``overlay`` applied (codes for :func:`search_lut`)."""
    codes = tmap.window(r0, r1, c0, c1)
    if overlay is not None:
        overlay.apply(codes, max(r0, 0), max(c0, 0))
    return codes


@dataclass(frozen=True)
class CityRoute:
    """A route over a tiled map and what finding it took."""

    mode: Mode
    exact: bool
    path: npt.NDArray[np.int64]
    """(N, 2) pixels ``(row, col)`` from start to goal."""
    cost: float
    loaded_px: int
    """Pixels the search held in memory (blocks loaded)."""
    expanded: int
    seconds: dict[str, float] = field(default_factory=dict)
    """Wall time per stage: coarse, corridor, load, search, total."""
    upper_bound: float | None = None
    """exact mode: the metro route's cost, the bound it pruned with."""

    @property
    def metro_gap_pct(self) -> float | None:
        """exact mode: how much dearer the metro route was than this optimum [%]."""
        if self.upper_bound is None or self.cost <= 0:
            return None
        return 100.0 * (self.upper_bound - self.cost) / self.cost

    def receipt(self) -> dict[str, object]:
        """The receipt's ``planner`` section: the mode, and whether the route is optimal."""
        out: dict[str, object] = {
            "mode": self.mode,
            "exact": self.exact,
            "cost": self.cost,
            "loaded_px": self.loaded_px,
            "expanded": self.expanded,
            "memory_bytes_search": self.loaded_px * NODE_BYTES,
            "seconds": self.seconds,
        }
        if self.exact:
            out["gap"] = "0 (the optimum over the whole map)"
        else:
            out["gap"] = (
                "not bounded: the optimum inside a corridor around a coarse route; measured "
                f"up to +{METRO_GAP_MEASURED_PCT} % against exact on the 100 Mpx benchmark "
                "pairs without zones (README, benchmarks/citywide.py), "
                f"+{METRO_GAP_ZONES_MEASURED_PCT} % under 30 zones (benchmarks/tiledzones.py)"
            )
        if self.upper_bound is not None:
            out["metro_gap_pct"] = self.metro_gap_pct
        return out


@nb.njit(cache=True, nogil=True)
def _pool(
    tile: npt.NDArray[np.uint8], lut: npt.NDArray[np.float64], k: int
) -> npt.NDArray[np.float64]:
    """Mean finite weight of each ``k x k`` cell of ``tile`` (inf where none is finite)."""
    h, w = tile.shape
    ch, cw = (h + k - 1) // k, (w + k - 1) // k
    out = np.full((ch, cw), np.inf)
    for i in range(ch):
        for j in range(cw):
            s = 0.0
            n = 0
            for r in range(i * k, min(h, i * k + k)):
                for c in range(j * k, min(w, j * k + k)):
                    x = lut[tile[r, c]]
                    if x < np.inf:
                        s += x
                        n += 1
            if n > 0:
                out[i, j] = s / n
    return out


def coarse_weights(
    tmap: TiledMap, k: int = CELL_PX, progress: Progress | None = None
) -> npt.NDArray[np.float64]:
    """The map's weights averaged over ``k x k`` cells (the coarse grid of metro mode)."""
    index = tmap.index
    if index.tile_px % k:
        raise InputError(f"the coarse cell ({k} px) must divide the tile size {index.tile_px}")
    H, W = tmap.shape
    lut = tmap.weights.lut()
    out = np.empty(((H + k - 1) // k, (W + k - 1) // k))
    t = index.tile_px // k
    for i in range(index.tile_rows):
        for j in range(index.tile_cols):
            cells = _pool(np.asarray(tmap.tile(i, j)), lut, k)
            out[i * t : i * t + cells.shape[0], j * t : j * t + cells.shape[1]] = cells
        if progress:
            progress((i + 1) / index.tile_rows, "coarse grid")
    return out


def _octile_to_boxes(
    p: tuple[int, int], n_rows: int, n_cols: int, b: int
) -> npt.NDArray[np.float64]:
    """Octile distance [px] from pixel ``p`` to the nearest pixel of every ``b x b`` block."""
    r0 = np.arange(n_rows)[:, None] * b
    c0 = np.arange(n_cols)[None, :] * b
    dy = np.maximum(0, np.maximum(r0 - p[0], p[0] - (r0 + b - 1)))
    dx = np.maximum(0, np.maximum(c0 - p[1], p[1] - (c0 + b - 1)))
    return np.maximum(dx, dy) + (SQRT2 - 1.0) * np.minimum(dx, dy)


def _load_blocks(
    tmap: TiledMap, keep: npt.NDArray[np.bool_], b: int, overlay: Overlay | None = None
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.int32], npt.NDArray[np.int64]]:
    """The ``b x b`` blocks marked in ``keep`` (block grid), read tile by tile, with
    ``overlay`` applied to each tile read.

    Returns the blocks' classes ``(n, b, b)``, the block id table (-1: not loaded) and each
    loaded block's ``(block row, block col)``.
    """
    index = tmap.index
    t = index.tile_px
    per = t // b
    bid = np.full(keep.shape, -1, dtype=np.int32)
    where = np.argwhere(keep)
    bid[where[:, 0], where[:, 1]] = np.arange(len(where), dtype=np.int32)
    blocks = np.empty((len(where), b, b), dtype=np.uint8)
    padded = np.empty((t, t), dtype=np.uint8)
    for i in range(index.tile_rows):
        for j in range(index.tile_cols):
            sub = keep[i * per : (i + 1) * per, j * per : (j + 1) * per]
            if not sub.any():
                continue  # the tile is never read
            tile = tmap.tile(i, j)
            padded.fill(_PAD)
            padded[: tile.shape[0], : tile.shape[1]] = tile
            if overlay is not None:
                overlay.apply(padded[: tile.shape[0], : tile.shape[1]], i * t, j * t)
            cells = padded.reshape(per, b, per, b).transpose(0, 2, 1, 3)
            li, lj = np.nonzero(sub)
            blocks[bid[i * per + li, j * per + lj]] = cells[li, lj]
    return blocks, bid, where.astype(np.int64)


@nb.njit(cache=True, nogil=True)
def _search(  # noqa: PLR0913, PLR0912, PLR0915
    cls: npt.NDArray[np.uint8],
    bid: npt.NDArray[np.int32],
    borg: npt.NDArray[np.int64],
    shift: int,
    H: int,
    W: int,
    lut: npt.NDArray[np.float64],
    sr: int,
    sc: int,
    gr: int,
    gc: int,
    gsd: float,
    h_scale: float,
    ub: float,
    lm: npt.NDArray[np.float32],
    lm_goal: npt.NDArray[np.float64],
    lm_eps: float,
    delta: float,
    n_ring: int,
    g: npt.NDArray[np.float64],
    parent: npt.NDArray[np.int8],
    closed: npt.NDArray[np.uint8],
) -> int:
    """Dial's Dijkstra over the block-sparse grid, pruning nodes with ``g + h > ub``.

    ``h`` is the octile bound, or the landmarks' bound where larger (``lm``: ``(L, H x W)``
    costs from the landmarks, row-major pixels; ``L = 0``: none). A goal off the map
    (``gr < 0``) makes it a full Dijkstra from the start (building landmarks).
    """
    b = 1 << shift
    shift2 = 2 * shift
    mask = b - 1
    mask2 = b * b - 1
    ring_mask = n_ring - 1  # a power of two
    inv_delta = 1.0 / delta
    g[:] = np.inf
    closed[:] = 0
    cap = 1024
    ring = np.empty((n_ring, cap), dtype=np.int32)
    count = np.zeros(n_ring, dtype=np.int64)
    s = (bid[sr >> shift, sc >> shift] << shift2) + ((sr & mask) << shift) + (sc & mask)
    goal = -1
    if gr >= 0:
        goal = (bid[gr >> shift, gc >> shift] << shift2) + ((gr & mask) << shift) + (gc & mask)
    n_lm = lm_goal.shape[0]
    g[s] = 0.0
    ring[0, 0] = s
    count[0] = 1
    pending = 1
    cur = 0
    expanded = 0
    while pending > 0:
        slot = cur & ring_mask
        if goal >= 0 and cur * delta > g[goal]:
            break  # every node left has g >= cur x delta: none can improve the goal
        i = 0
        while i < count[slot]:
            u = ring[slot, i]
            i += 1
            pending -= 1
            gu = g[u]
            if closed[u] or int(gu * inv_delta) > cur:
                continue  # expanded already, or improved and queued in a later bucket
            closed[u] = 1
            expanded += 1
            blk = u >> shift2
            loc = u & mask2
            ur = (borg[blk, 0] << shift) + (loc >> shift)
            uc = (borg[blk, 1] << shift) + (loc & mask)
            wu = lut[cls[u]]
            for d in range(8):
                vr = ur + _DR[d]
                vc = uc + _DC[d]
                if vr < 0 or vr >= H or vc < 0 or vc >= W:
                    continue
                vb = bid[vr >> shift, vc >> shift]
                if vb < 0:
                    continue
                v = (vb << shift2) + ((vr & mask) << shift) + (vc & mask)
                wv = lut[cls[v]]
                if not wv < np.inf:
                    continue
                ng = gu + _LEN[d] * gsd * 0.5 * (wu + wv)
                if not ng < g[v]:
                    continue
                if goal >= 0:
                    dy = abs(vr - gr)
                    dx = abs(vc - gc)
                    h = h_scale * (max(dx, dy) + 0.41421356237309515 * min(dx, dy))
                    for li in range(n_lm):
                        a = abs(lm_goal[li] - np.float64(lm[li, vr * W + vc])) - lm_eps
                        if a > h:
                            h = a
                    if ng + h > ub:
                        continue  # cannot be on a route within the bound
                g[v] = ng
                parent[v] = d
                closed[v] = 0  # re-opened if it was expanded (rounding): costs stay exact
                if v == goal and ng < ub:
                    ub = ng
                kb = max(int(ng * inv_delta), cur)
                ks = kb & ring_mask
                if count[ks] == ring.shape[1]:  # grow every bucket (frontiers are small)
                    bigger = np.empty((n_ring, 2 * ring.shape[1]), dtype=np.int32)
                    bigger[:, : ring.shape[1]] = ring
                    ring = bigger
                ring[ks, count[ks]] = v
                count[ks] += 1
                pending += 1
        count[slot] = 0
        cur += 1
    return expanded


@nb.njit(cache=True)
def _trace(
    parent: npt.NDArray[np.int8],
    bid: npt.NDArray[np.int32],
    shift: int,
    sr: int,
    sc: int,
    gr: int,
    gc: int,
) -> npt.NDArray[np.int64]:
    b = 1 << shift
    mask = b - 1
    out = [(gr, gc)]
    r, c = gr, gc
    while r != sr or c != sc:
        d = parent[bid[r >> shift, c >> shift] * b * b + (r & mask) * b + (c & mask)]
        r -= _DR[d]
        c -= _DC[d]
        out.append((r, c))
    res = np.empty((len(out), 2), dtype=np.int64)
    for i in range(len(out)):
        res[len(out) - 1 - i, 0] = out[i][0]
        res[len(out) - 1 - i, 1] = out[i][1]
    return res


def _check_pixel(
    tmap: TiledMap, p: tuple[int, int], what: str, overlay: Overlay | None = None
) -> None:
    H, W = tmap.shape
    r, c = p
    if not (0 <= r < H and 0 <= c < W):
        raise InputError(f"{what} pixel (row {r}, col {c}) is off the {H}x{W} map")
    if not search_lut(tmap, overlay)[window(tmap, r, r + 1, c, c + 1, overlay)[0, 0]] < np.inf:
        raise InputError(f"{what} pixel (row {r}, col {c}) is on impassable ground")


@dataclass(frozen=True)
class Precomputed:
    """A tiled map's precomputed data: its coarse grid and, optionally, landmark costs.

    ``landmarks`` are exact costs from a few pixels (the map's corners) to every pixel,
    ``(L, H x W)`` float32 rounded down, row-major pixels, usually memory-mapped: a search
    pages in only the pixels it looks at. By the triangle inequality
    ``|d(L, goal) - d(L, n)|`` is a lower bound of ``d(n, goal)``.
    """

    cell_px: int
    coarse: npt.NDArray[np.float64]
    landmarks: npt.NDArray[np.float32] | None = None
    landmark_eps: float = 0.0
    """Subtracted from the landmark bound: float32 rounding of the stored costs."""
    block_range: npt.NDArray[np.float32] | None = None
    """``(2, L, BH, BW)``: the smallest and largest finite landmark cost in each ``cell_px``
    block (inf, -inf: none), so that whole blocks are bounded without reading the table."""
    width: int = 0
    """The map's width [px] (the table's rows are row-major pixels)."""

    def block_bound(self, p: tuple[int, int]) -> npt.NDArray[np.float64]:
        """A lower bound of the cost from pixel ``p`` to every pixel of each block
        (``(BH, BW)``; inf: no pixel of the block is reachable from ``p``)."""
        assert self.landmarks is not None and self.block_range is not None
        W = self.width
        lo = self.block_range[0].astype(np.float64)
        hi = self.block_range[1].astype(np.float64)
        out = np.zeros(lo.shape[1:])
        for i in range(lo.shape[0]):
            dp = float(self.landmarks[i, p[0] * W + p[1]])
            if not math.isfinite(dp):
                continue  # p is not reachable from this landmark: it says nothing
            # |d(L, p) - d(L, n)| over n in the block is at least the distance to [lo, hi]
            gap = np.maximum(np.maximum(lo[i] - dp, dp - hi[i]), 0.0) - self.landmark_eps
            gap[~(lo[i] <= hi[i])] = np.inf  # no pixel of the block reachable from L
            np.maximum(out, gap, out=out)
        return out


def _search_blocks(  # noqa: PLR0913
    tmap: TiledMap,
    keep: npt.NDArray[np.bool_],
    b: int,
    start: tuple[int, int],
    goal: tuple[int, int] | None,
    ub: float,
    landmarks: npt.NDArray[np.float32] | None = None,
    lm_eps: float = 0.0,
    overlay: Overlay | None = None,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int8], npt.NDArray[np.int32], int, float]:
    """Search the blocks in ``keep`` from ``start`` (to ``goal``, or everywhere when None)
    under ``overlay``.

    Returns the costs and parent steps (block-sparse), the block id table, the expansions
    and the seconds spent loading the blocks.
    """
    t0 = time.perf_counter()
    blocks, bid, borg = _load_blocks(tmap, keep, b, overlay)
    load_s = time.perf_counter() - t0
    lut = search_lut(tmap, overlay)
    finite = lut[np.isfinite(lut)]
    gsd = tmap.grid.gsd_m
    delta = gsd * float(finite.min())
    n_ring = 1 << (int(SQRT2 * float(finite.max()) / float(finite.min())) + 3).bit_length()
    n = blocks.size
    g = np.empty(n)
    parent = np.empty(n, dtype=np.int8)
    closed = np.empty(n, dtype=np.uint8)
    H, W = tmap.shape
    gr, gc = goal if goal is not None else (-1, -1)
    lm = landmarks if landmarks is not None and goal is not None else _NO_LANDMARKS
    lm_goal = np.asarray(lm[:, gr * W + gc], dtype=np.float64) if len(lm) else np.zeros(0)
    expanded = _search(
        blocks.reshape(-1),
        bid,
        borg,
        b.bit_length() - 1,
        H,
        W,
        lut,
        start[0],
        start[1],
        gr,
        gc,
        gsd,
        delta,
        ub,
        lm,
        lm_goal,
        lm_eps,
        delta,
        n_ring,
        g,
        parent,
        closed,
    )
    return g, parent, bid, int(expanded), load_s


_NO_LANDMARKS = np.zeros((0, 1), dtype=np.float32)


def _route_in(
    tmap: TiledMap,
    keep: npt.NDArray[np.bool_],
    b: int,
    start: tuple[int, int],
    goal: tuple[int, int],
    ub: float,
    pre: Precomputed | None = None,
    overlay: Overlay | None = None,
) -> tuple[npt.NDArray[np.int64], float, int, int, float]:
    """The least-cost path inside the blocks in ``keep`` under ``overlay``: path, cost,
    loaded px, expansions, load seconds."""
    lm = pre.landmarks if pre is not None else None
    eps = pre.landmark_eps if pre is not None else 0.0
    g, parent, bid, expanded, load_s = _search_blocks(
        tmap, keep, b, start, goal, ub, lm, eps, overlay
    )
    gi = int(bid[goal[0] // b, goal[1] // b]) * b * b + (goal[0] % b) * b + goal[1] % b
    cost = float(g[gi])
    if not math.isfinite(cost):
        raise NoRouteError(f"no passable path from pixel {start} to pixel {goal}")
    path = _trace(parent, bid, b.bit_length() - 1, start[0], start[1], goal[0], goal[1])
    return path, cost, g.size, expanded, load_s


def _corners(tmap: TiledMap, coarse: npt.NDArray[np.float64], k: int) -> list[tuple[int, int]]:
    """The passable pixel nearest each corner of the map (searched in the nearest cells)."""
    H, W = tmap.shape
    cells = np.argwhere(np.isfinite(coarse))
    lut = tmap.weights.lut()
    picked: list[tuple[int, int]] = []
    for r, c in ((0, 0), (0, W - 1), (H - 1, W - 1), (H - 1, 0)):
        i = int(np.argmin((cells[:, 0] * k - r) ** 2 + (cells[:, 1] * k - c) ** 2))
        r0, c0 = int(cells[i, 0]) * k, int(cells[i, 1]) * k
        win = tmap.window(r0, r0 + k, c0, c0 + k)
        ok = np.argwhere(np.isfinite(lut[win]))
        j = int(np.argmin((ok[:, 0] + r0 - r) ** 2 + (ok[:, 1] + c0 - c) ** 2))
        p = (int(ok[j, 0]) + r0, int(ok[j, 1]) + c0)
        if p not in picked:
            picked.append(p)
    return picked


@nb.njit(cache=True)
def _unblock(
    g: npt.NDArray[np.float64],
    bid: npt.NDArray[np.int32],
    shift: int,
    H: int,
    W: int,
) -> tuple[npt.NDArray[np.float32], float]:
    """Block-sparse costs as a row-major float32 ``H x W`` plane rounded down (a lower
    bound), and the largest finite cost."""
    b = 1 << shift
    mask = b - 1
    out = np.empty(H * W, dtype=np.float32)
    top = 0.0
    for r in range(H):
        for c in range(W):
            k = bid[r >> shift, c >> shift]
            x = np.inf if k < 0 else g[(k << (2 * shift)) + ((r & mask) << shift) + (c & mask)]
            f = np.float32(x)
            while np.float64(f) > x:  # rounded up: step down until below
                f = np.float32(np.float64(f) * (1.0 - 1e-7))
            out[r * W + c] = f
            if x < np.inf and x > top:
                top = x
    return out, top


def _block_range(plane: npt.NDArray[np.float32], k: int) -> npt.NDArray[np.float32]:
    """``(2, BH, BW)`` smallest and largest finite value of each ``k x k`` block."""
    H, W = plane.shape
    BH, BW = -(-H // k), -(-W // k)
    pad = np.full((BH * k, BW * k), np.inf, dtype=np.float32)
    pad[:H, :W] = plane
    blocks = pad.reshape(BH, k, BW, k)
    lo = blocks.min(axis=(1, 3))
    pad[~np.isfinite(pad)] = -np.inf
    hi = blocks.max(axis=(1, 3))
    return np.stack([lo, hi])


def precompute(
    tmap: TiledMap,
    out: str | Path,
    cell_px: int = CELL_PX,
    landmarks: bool = True,
    progress: Progress | None = None,
) -> Precomputed:
    """Compute and write into ``out`` the map's coarse grid and (``landmarks``) its corners'
    landmark costs.

    One full Dijkstra per landmark (11 B per pixel), one at a time so that the peak memory
    stays one search's; each landmark's plane is written to ``landmarks.npy`` as it is done
    (``(L, H x W)`` float32), so the table is never held in memory.
    """
    root = Path(out)
    coarse = coarse_weights(tmap, cell_px, progress)
    H, W = tmap.shape
    picked = _corners(tmap, coarse, cell_px) if landmarks else []
    keep = np.isfinite(coarse)
    tops = [0.0]
    ranges = np.empty((2, len(picked), *coarse.shape), dtype=np.float32)
    try:
        root.mkdir(parents=True, exist_ok=True)
        np.save(root / "coarse.npy", coarse)
        (root / "landmarks.npy").unlink(missing_ok=True)
        if picked:
            tmp = root / "landmarks.npy.tmp"
            with tmp.open("wb") as f:
                header = {"descr": "<f4", "fortran_order": False, "shape": (len(picked), H * W)}
                np.lib.format.write_array_header_2_0(f, header)
                for i, p in enumerate(picked):
                    g, _, bid, _, _ = _search_blocks(tmap, keep, cell_px, p, None, np.inf)
                    plane, top = _unblock(g, bid, cell_px.bit_length() - 1, H, W)
                    del g
                    f.write(plane.tobytes())
                    ranges[:, i] = _block_range(plane.reshape(H, W), cell_px)
                    del plane  # before the next search: one plane at a time
                    tops.append(top)
                    if progress:
                        progress((i + 1) / len(picked), "landmarks")
            tmp.replace(root / "landmarks.npy")
            np.save(root / "block_range.npy", ranges)
        # a stored cost is low by at most ~2 float32 ulps of the largest: the difference of
        # two is off by at most that, so subtracting 4 ulps keeps the bound admissible
        eps = 4.0 * float(np.spacing(np.float32(max(tops))))
        (root / "precomputed.json").write_text(
            json.dumps({"cell_px": cell_px, "landmark_eps": eps, "landmarks": picked})
        )
    except OSError as exc:
        raise DataError(f"cannot write the precomputed data into {root}: {exc}") from None
    return load_precomputed(tmap, root)


def load_precomputed(tmap: TiledMap, directory: str | Path) -> Precomputed:
    """Precomputed data written by :func:`precompute` (the landmark table memory-mapped)."""
    root = Path(directory)
    try:
        info = json.loads((root / "precomputed.json").read_text())
        coarse = np.load(root / "coarse.npy")
        lm = np.load(root / "landmarks.npy", mmap_mode="r") if info["landmarks"] else None
        ranges = np.load(root / "block_range.npy") if info["landmarks"] else None
    except (OSError, ValueError, KeyError) as exc:
        raise DataError(f"cannot read the precomputed data in {root}: {exc}") from None
    k = int(info["cell_px"])
    H, W = tmap.shape
    if coarse.shape != ((H + k - 1) // k, (W + k - 1) // k) or (
        lm is not None and lm.shape[1:] != (H * W,)
    ):
        raise DataError(f"the precomputed data in {root} is for another map")
    if ranges is not None and ranges.shape[2:] != coarse.shape:
        raise DataError(f"the precomputed data in {root} is for another map")
    return Precomputed(k, coarse, lm, float(info["landmark_eps"]), ranges, W)


def plan_city(
    tmap: TiledMap,
    start: tuple[int, int],
    goal: tuple[int, int],
    mode: Mode = "exact",
    pre: Precomputed | None = None,
    cell_px: int = CELL_PX,
    margin_cells: int = MARGIN_CELLS,
    progress: Progress | None = None,
    overlay: Overlay | None = None,
) -> CityRoute:
    """The route from ``start`` to ``goal`` (pixels ``(row, col)``) over a tiled map, under
    the flight's ``overlay`` (its zones) when given.

    ``pre`` is the map's :func:`precompute` d data: its coarse grid saves reading every tile
    first, its landmarks tighten the exact mode's bound (far fewer pixels searched). Both
    are the map's without the overlay: the overlay only raises weights, so they stay lower
    bounds, and the coarse grid gets the cells the overlay wholly blocks impassable.
    """
    if mode not in MODES:
        raise InputError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if pre is not None:
        cell_px = pre.cell_px
    if cell_px < 2 or cell_px & (cell_px - 1):
        raise InputError(f"cell_px must be a power of two >= 2, got {cell_px}")
    if margin_cells < 1:
        raise InputError(f"margin_cells must be >= 1, got {margin_cells}")
    _check_pixel(tmap, start, "start", overlay)
    _check_pixel(tmap, goal, "goal", overlay)
    k = cell_px
    secs: dict[str, float] = {}
    t_all = time.perf_counter()
    t = t_all
    coarse = pre.coarse if pre is not None else coarse_weights(tmap, k, progress)
    if overlay is not None:
        coarse = overlay.coarse(coarse, k)
    secs["coarse"] = time.perf_counter() - t
    if progress:
        progress(0.3, "coarse route")
    t = time.perf_counter()
    cs, cg = (start[0] // k, start[1] // k), (goal[0] // k, goal[1] // k)
    corridor = _corridor(coarse, cs, cg, tmap.grid.gsd_m * k, margin_cells)
    secs["coarse_route"] = time.perf_counter() - t
    if progress:
        progress(0.4, "corridor search")
    t = time.perf_counter()
    try:
        try:
            found = _route_in(tmap, corridor, k, start, goal, np.inf, None, overlay)
        except NoRouteError:
            if overlay is None:
                raise
            # the coarse route passed cells the overlay blocks only in part: keep the
            # corridor off every cell it touches (the ends' cells stay: they are passable)
            strict = overlay.coarse(coarse, k, strict=True)
            strict[cs], strict[cg] = coarse[cs], coarse[cg]
            corridor = _corridor(strict, cs, cg, tmap.grid.gsd_m * k, margin_cells)
            found = _route_in(tmap, corridor, k, start, goal, np.inf, None, overlay)
        path, cost, loaded, expanded, load_s = found
    except NoRouteError:
        # the averaged cells passed where the pixels do not (a wall thinner than a cell):
        # metro says so; exact searches without an upper bound
        if mode == "metro":
            raise NoRouteError(
                f"metro mode found no route from pixel {start} to pixel {goal} inside its "
                f"corridor ({margin_cells} cells each side of the coarse route); a wider "
                "margin or the exact mode may find one"
            ) from None
        cost, loaded, expanded, load_s = np.inf, 0, 0, 0.0
    secs["corridor_load"] = load_s
    secs["corridor_search"] = time.perf_counter() - t - load_s
    if mode == "metro":
        secs["total"] = time.perf_counter() - t_all
        return CityRoute("metro", False, path, cost, loaded, expanded, secs)
    if progress:
        progress(0.6, "exact search")
    # exact: keep every block where a route within the bound can pass, prune inside
    t = time.perf_counter()
    ub = cost * (1.0 + 1e-9)  # the bound's own rounding must not cut the optimum
    lut = tmap.weights.lut()
    scale = tmap.grid.gsd_m * float(lut[np.isfinite(lut)].min())
    n_r, n_c = coarse.shape
    lb_s = _octile_to_boxes(start, n_r, n_c, k) * scale
    lb_g = _octile_to_boxes(goal, n_r, n_c, k) * scale
    if pre is not None and pre.block_range is not None:  # the landmarks bound whole blocks
        lb_s = np.maximum(lb_s, pre.block_bound(start))
        lb_g = np.maximum(lb_g, pre.block_bound(goal))
    lb = lb_s + lb_g
    keep = (lb <= ub) & np.isfinite(coarse)
    path, cost, loaded, expanded, load_s = _route_in(tmap, keep, k, start, goal, ub, pre, overlay)
    secs["exact_load"] = load_s
    secs["exact_search"] = time.perf_counter() - t - load_s
    secs["total"] = time.perf_counter() - t_all
    bound = ub if math.isfinite(ub) else None
    return CityRoute("exact", True, path, cost, loaded, expanded, secs, upper_bound=bound)


def _corridor(
    coarse: npt.NDArray[np.float64],
    cs: tuple[int, int],
    cg: tuple[int, int],
    cell_m: float,
    margin_cells: int,
) -> npt.NDArray[np.bool_]:
    """The coarse route's cells widened by ``margin_cells`` (raises NoRouteError: none)."""
    coarse_route = planner.plan(coarse, cs, cg, cell_m)
    band = np.zeros(coarse.shape, dtype=np.uint8)
    band[coarse_route.path[:, 0], coarse_route.path[:, 1]] = 1
    side = 2 * margin_cells + 1
    return cv2.dilate(band, np.ones((side, side), dtype=np.uint8)).astype(bool)
