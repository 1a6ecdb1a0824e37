"""A city-wide route as a mission with its risk receipt, without the whole map in memory.

The single-file pipeline (:mod:`saferoute.route`) simplifies and measures on the map's full
weight array; a 100 Mpx map's is 800 MB. Here both run piece by piece over small windows read
from the tiles: the pixel path is cut into pieces of at most :data:`SIMPLIFY_PX` px a side,
each simplified by :func:`saferoute.lines.simplify` under the single-file rule (tolerance and
patience of :mod:`saferoute.route`) on its window's weights, impassable pixels included; and
the receipt's line integrals are summed piece by piece (a line integral is additive over a
polyline's pieces).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from datetime import datetime

import numpy as np
import numpy.typing as npt

from saferoute import citywide
from saferoute.classes import CLASS_NAMES
from saferoute.geo import LatLon
from saferoute.lines import class_lengths, polyline_integral, simplify
from saferoute.mission import Mission
from saferoute.receipt import LegStats, Receipt
from saferoute.route import SIMPLIFY_PATIENCE, SIMPLIFY_TOLERANCE
from saferoute.tiledrules import measure_lut
from saferoute.tiles import TiledMap

_PIECE_PX = 256
"""Largest extent of one measured piece [px]: its window is at most ~(256 + 4)^2 px."""
SIMPLIFY_PX = 1024
"""Largest extent of one simplified piece [px]: its window is ~(1024 + 5)^2 px (1 MB of
classes, 8.5 MB of weights). No leg spans two pieces; on the 100 Mpx benchmark route 256,
512 and 1024 px pieces kept 132, 101 and 78 waypoints, the whole map in one piece 72."""


@dataclass(frozen=True)
class CityMission:
    mission: Mission
    receipt: Receipt
    route: citywide.CityRoute
    waypoint_pixels: npt.NDArray[np.float64]


def corners(path: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Indices of a pixel path's ends and the points where its direction changes."""
    if len(path) < 3:
        return np.arange(len(path))
    d = np.diff(path, axis=0)
    turn = np.any(d[1:] != d[:-1], axis=1)
    return np.concatenate([[0], np.nonzero(turn)[0] + 1, [len(path) - 1]])


def simplify_tiled(
    tmap: TiledMap,
    points: npt.NDArray[np.float64],
    tolerance: float = SIMPLIFY_TOLERANCE,
    patience: int = SIMPLIFY_PATIENCE,
    piece_px: int = SIMPLIFY_PX,
) -> npt.NDArray[np.int64]:
    """Indices of the ``(row, col)`` path points kept as waypoints (:func:`lines.simplify`
    on a tiled map, piece by piece).

    Each piece of the path whose bounding box is at most ``piece_px`` a side is simplified on
    its window's weights (the search's table: baked obstacles and unknown codes ``inf``, so no
    leg crosses an impassable pixel), every leg thus at most ``(1 + tolerance)`` x the
    integral of the path it replaces. A piece's last leg ends only because the piece does, so
    the next piece starts at the waypoint before it: a piece end is a waypoint only where the
    piece is a single leg.
    """
    pts = np.asarray(points, dtype=np.float64)
    lut = tmap.weights.lut()
    keep = [0]
    i = 0
    while i < len(pts) - 1:
        j, (r0, r1, c0, c1) = _piece(pts, i, piece_px)
        win = tmap.window(r0, r1, c0, c1)
        sub = simplify(pts[i : j + 1] - [max(r0, 0), max(c0, 0)], lut[win], tolerance, patience)
        if j == len(pts) - 1 or len(sub) <= 2:
            keep.extend(int(k) + i for k in sub[1:])
            i = j
        else:
            keep.extend(int(k) + i for k in sub[1:-1])
            i += int(sub[-2])
    return np.array(keep, dtype=np.int64)


def _piece(
    pts: npt.NDArray[np.float64], i: int, piece_px: int
) -> tuple[int, tuple[int, int, int, int]]:
    """The last point ``j > i`` with ``pts[i..j]`` at most ``piece_px`` a side, and the
    window ``(r0, r1, c0, c1)`` holding every pixel a segment between them touches (2 px
    margin; :meth:`TiledMap.window` clips it to the map)."""
    lo = np.minimum.accumulate(pts[i:], axis=0)
    hi = np.maximum.accumulate(pts[i:], axis=0)
    fits = int(np.count_nonzero(np.all(hi - lo <= piece_px, axis=1)))  # a prefix: extents grow
    n = max(1, fits - 1)
    (lr, lc), (hr, hc) = lo[n], hi[n]
    return i + n, (
        math.floor(lr) - 2,
        math.ceil(hr) + 3,
        math.floor(lc) - 2,
        math.ceil(hc) + 3,
    )


def measure_tiled(tmap: TiledMap, points: npt.NDArray[np.float64]) -> LegStats:
    """:func:`saferoute.receipt.measure` of a polyline over a tiled map, piece by piece."""
    pts = _densify(np.asarray(points, dtype=np.float64))
    lut = measure_lut(tmap.weights)
    length = cost = 0.0
    by_code = dict.fromkeys(CLASS_NAMES, 0.0)
    i = 0
    while i < len(pts) - 1:
        j, (r0, r1, c0, c1) = _piece(pts, i, _PIECE_PX)
        win = tmap.window(r0, r1, c0, c1)
        piece = np.ascontiguousarray(pts[i : j + 1] - [max(r0, 0), max(c0, 0)])
        seg_len, seg_cost = polyline_integral(piece, lut[win])
        length += seg_len
        cost += seg_cost
        for code, v in class_lengths(piece, win, list(CLASS_NAMES)).items():
            by_code[code] += v
        i = j
    share = {
        CLASS_NAMES[c]: (round(v / length, 4) if length > 0 else 0.0) for c, v in by_code.items()
    }
    gsd = tmap.grid.gsd_m
    return LegStats(length * gsd, cost * gsd, share, len(points))


def _densify(pts: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The polyline with points added so that no segment is longer than a piece."""
    out = [pts[:1]]
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        n = max(1, math.ceil(float(np.max(np.abs(b - a))) / (_PIECE_PX / 2)))
        t = np.linspace(0, 1, n + 1)[1:, None]
        out.append(a + t * (b - a))
    return np.concatenate(out)


def plan(
    tmap: TiledMap,
    start: LatLon,
    goal: LatLon,
    altitude_m: float,
    speed_mps: float,
    mode: citywide.Mode = "exact",
    pre: citywide.Precomputed | None = None,
    departure: datetime | None = None,
    progress: citywide.Progress | None = None,
    sections: dict[str, object] | None = None,
) -> CityMission:
    """Plan over a tiled map and make the mission; the receipt's ``planner`` section names
    the mode and whether the route is the optimum. ``sections``: more receipt sections (the
    rules kept, e.g. the baked obstacles of :func:`saferoute.tiledrules.check_flight`)."""
    # the mission checks altitude and speed: fail before the search, not after it
    Mission((start, goal), altitude_m, speed_mps, departure=departure)
    t0 = time.perf_counter()
    grid = tmap.grid
    s_px = grid.pixel_of(start, "start")
    g_px = grid.pixel_of(goal, "goal")
    route = citywide.plan_city(tmap, s_px, g_px, mode, pre=pre, progress=progress)
    if progress:
        progress(0.9, "receipt")
    s_col, s_row = grid.to_pixel(start.lat, start.lon)
    g_col, g_row = grid.to_pixel(goal.lat, goal.lon)
    pts = route.path.astype(np.float64)
    pts[0] = (s_row, s_col)  # the exact ends, not their pixel centres
    pts[-1] = (g_row, g_col)
    wp = pts[simplify_tiled(tmap, pts)]
    simplified = {
        "pixel_path_px": len(pts),
        "corners": len(corners(route.path)),
        "waypoints": len(wp),
        "tolerance": SIMPLIFY_TOLERANCE,
        "piece_px": SIMPLIFY_PX,
    }
    receipt = Receipt(
        route=measure_tiled(tmap, wp),
        straight=measure_tiled(tmap, np.array([wp[0], wp[-1]])),
        optimal_path_cost=route.cost,
        planning_time_s=time.perf_counter() - t0,
        expanded_nodes=route.expanded,
        sections={**(sections or {}), "planner": {**route.receipt(), "simplified": simplified}},
    )
    lat, lon = grid.to_latlon(wp[:, 1], wp[:, 0])
    inner = tuple(LatLon(float(a), float(o)) for a, o in zip(lat[1:-1], lon[1:-1], strict=True))
    mission = Mission(
        (start, *inner, goal), altitude_m, speed_mps, receipt.to_dict(), departure=departure
    )
    return CityMission(mission, receipt, route, wp)
