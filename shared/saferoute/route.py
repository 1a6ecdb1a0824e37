"""From a class map and two GPS points to a mission: plan, simplify, measure."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from saferoute.geo import LatLon
from saferoute.lines import simplify
from saferoute.mapfile import ClassMap
from saferoute.mission import (
    DEFAULT_ALTITUDE_M,
    DEFAULT_SPEED_MPS,
    Mission,
    check_altitude,
    check_speed,
)
from saferoute.planner import Landmarks, plan
from saferoute.receipt import Receipt, measure

SIMPLIFY_TOLERANCE = 0.002
"""A straight leg may replace a piece of the optimal path when it costs at most 0.2 % more."""


@dataclass(frozen=True)
class Route:
    mission: Mission
    receipt: Receipt
    pixel_path: npt.NDArray[np.int64]
    """The optimal (row, col) pixel path."""
    waypoint_pixels: npt.NDArray[np.float64]
    """Continuous (row, col) of the mission's waypoints."""


def plan_route(
    cmap: ClassMap,
    start: LatLon,
    goal: LatLon,
    altitude_m: float = DEFAULT_ALTITUDE_M,
    speed_mps: float = DEFAULT_SPEED_MPS,
    landmarks: Landmarks | None = None,
    weights: npt.NDArray[np.float64] | None = None,
    tolerance: float = SIMPLIFY_TOLERANCE,
) -> Route:
    """The least-risk route from ``start`` to ``goal`` over ``cmap`` as a mission.

    ``weights`` overrides the map's class weights with a per-pixel weight map (e.g. raised
    around moving objects).
    """
    check_altitude(altitude_m)
    check_speed(speed_mps)
    grid = cmap.grid
    s_px = grid.pixel_of(start, "start")
    g_px = grid.pixel_of(goal, "goal")
    w = cmap.weight_array() if weights is None else weights
    t0 = time.perf_counter()
    result = plan(w, s_px, g_px, grid.gsd_m, landmarks)
    # the exact start and goal, not their pixel centres, begin and end the route
    s_col, s_row = grid.to_pixel(start.lat, start.lon)
    g_col, g_row = grid.to_pixel(goal.lat, goal.lon)
    pts = result.path.astype(np.float64)
    pts[0] = (s_row, s_col)
    pts[-1] = (g_row, g_col)
    keep = simplify(pts, w, tolerance, 400)
    wp = pts[keep]
    elapsed = time.perf_counter() - t0
    straight = np.array([[s_row, s_col], [g_row, g_col]])
    receipt = Receipt(
        route=measure(wp, cmap.classes, w, grid.gsd_m),
        straight=measure(straight, cmap.classes, w, grid.gsd_m),
        optimal_path_cost=result.cost,
        planning_time_s=elapsed,
        expanded_nodes=result.expanded,
    )
    lat, lon = grid.to_latlon(wp[:, 1], wp[:, 0])
    waypoints = tuple(LatLon(float(a), float(o)) for a, o in zip(lat, lon, strict=True))
    waypoints = (start, *waypoints[1:-1], goal)
    mission = Mission(waypoints, altitude_m, speed_mps, receipt.to_dict())
    return Route(mission, receipt, result.path, wp)
