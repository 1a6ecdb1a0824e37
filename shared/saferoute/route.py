"""From a class map and two GPS points to a mission: plan, simplify, measure."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from saferoute import timing
from saferoute.constraints import Constraint, Flight, apply_all, no_route_hints, why_blocked
from saferoute.errors import InputError, NoRouteError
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
from saferoute.planner import SQRT2, Landmarks, plan
from saferoute.receipt import Receipt, measure
from saferoute.tradeoff import Budgeted, supported_front, within_length

SIMPLIFY_TOLERANCE = 0.002
"""A straight leg may replace a piece of the optimal path when it costs at most 0.2 % more."""
SIMPLIFY_PATIENCE = 400
"""Path points the simplification scans past its last accepted leg end (:func:`lines.simplify`)."""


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
    constraints: Sequence[Constraint] = (),
    departure: datetime | None = None,
    max_detour_pct: float | None = None,
) -> Route:
    """The least-risk route from ``start`` to ``goal`` over ``cmap`` as a mission.

    ``weights`` overrides the map's class weights with a per-pixel weight map (e.g. raised
    around moving objects). ``constraints`` (zones, obstacle clearance, ...) make pixels
    impassable or heavier for this flight (see :mod:`saferoute.constraints`); the receipt
    gets one section per constraint. ``departure`` (UTC; default now) is when it takes off.
    ``max_detour_pct`` bounds the route's length to ``(1 + pct/100) x`` the straight line
    (:func:`saferoute.tradeoff.within_length`; the receipt's ``detour_budget`` section gives
    the bound and the gap).

    The receipt's route and straight-line costs are line integrals of the risk weights
    (``weights`` or the map's), without the constraints' factors; ``optimal_path_cost`` is
    what the planner minimised, constraints included.

    Raises
    ------
    InputError
        Start or goal off the map, or on ground a constraint forbids (the reasons named).
    NoRouteError
        No passable route (the message names the constraints in force), or none within the
        detour budget.
    """
    pb = _problem(cmap, start, goal, altitude_m, speed_mps, weights, constraints, departure)
    t0 = time.perf_counter()
    if max_detour_pct is None:
        result = _exact(pb, lambda: plan(pb.w_plan, pb.s_px, pb.g_px, pb.gsd_m, landmarks))
        return _route(pb, result.path, result.cost, result.expanded, t0, tolerance)
    limit = pb.length_limit_m(max_detour_pct)
    b = _exact(pb, lambda: within_length(pb.w_plan, pb.s_px, pb.g_px, pb.gsd_m, limit, landmarks))
    section = {"detour_budget": _budget_section(b, max_detour_pct)}
    return _route(
        pb, b.best.result.path, b.best.cost, b.best.result.expanded, t0, tolerance, section
    )


def plan_alternatives(
    cmap: ClassMap,
    start: LatLon,
    goal: LatLon,
    k: int,
    altitude_m: float = DEFAULT_ALTITUDE_M,
    speed_mps: float = DEFAULT_SPEED_MPS,
    landmarks: Landmarks | None = None,
    constraints: Sequence[Constraint] = (),
    departure: datetime | None = None,
    max_detour_pct: float | None = None,
    weights: npt.NDArray[np.float64] | None = None,
) -> list[Route]:
    """Up to ``k`` distinct routes on the risk-vs-length front, least risk first.

    Each is exactly optimal for its own length price (:func:`saferoute.tradeoff.supported_front`)
    and has its own receipt, with an ``alternative`` section (rank, length price). With
    ``max_detour_pct``, routes over the budget are left out and the budgeted route leads.
    """
    pb = _problem(cmap, start, goal, altitude_m, speed_mps, weights, constraints, departure)
    t0 = time.perf_counter()
    front = _exact(pb, lambda: supported_front(pb.w_plan, pb.s_px, pb.g_px, pb.gsd_m, k, landmarks))
    lead: dict[str, Any] = {}
    if max_detour_pct is not None:
        limit = pb.length_limit_m(max_detour_pct)
        b = within_length(pb.w_plan, pb.s_px, pb.g_px, pb.gsd_m, limit, landmarks)
        front = [b.best] + [c for c in front if c.length_m <= limit and c.cost > b.best.cost]
        front = front[:k]
        lead = {"detour_budget": _budget_section(b, max_detour_pct)}
    routes = []
    for i, c in enumerate(front):
        sections = {"alternative": {"rank": i + 1, "of": len(front), "length_price": c.lam}}
        if i == 0:
            sections |= lead
        r = c.result
        routes.append(_route(pb, r.path, c.cost, r.expanded, t0, SIMPLIFY_TOLERANCE, sections))
    return routes


@dataclass(frozen=True)
class _Problem:
    """One flight to plan: the map, the ends and the weights the planner runs on."""

    cmap: ClassMap
    start: LatLon
    goal: LatLon
    flight: Flight
    constraints: Sequence[Constraint]
    w: npt.NDArray[np.float64]
    """The risk weights (the receipt's costs)."""
    w_plan: npt.NDArray[np.float64]
    """``w`` with the constraints applied (what the planner minimises)."""
    s_px: tuple[int, int]
    g_px: tuple[int, int]
    departure: datetime | None
    """As the user gave it (None: not given; the flight then assumes now)."""

    @property
    def gsd_m(self) -> float:
        return self.cmap.grid.gsd_m

    def ends(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The exact start and goal as continuous ``(row, col)`` pixels."""
        grid = self.cmap.grid
        s_col, s_row = grid.to_pixel(self.start.lat, self.start.lon)
        g_col, g_row = grid.to_pixel(self.goal.lat, self.goal.lon)
        return (s_row, s_col), (g_row, g_col)

    def length_limit_m(self, max_detour_pct: float) -> float:
        """The pixel-path length allowed by a detour budget.

        The route is the pixel path simplified (never longer) with its two end pixels moved to
        the exact start and goal (up to half a diagonal each): the limit keeps that slack back,
        so the route itself stays within the budget.
        """
        if not (isinstance(max_detour_pct, int | float) and 0 <= max_detour_pct <= 500):
            raise InputError(
                f"max detour must be a percentage from 0 to 500, got {max_detour_pct!r}"
            )
        (sr, sc), (gr, gc) = self.ends()
        straight_m = math.hypot(gr - sr, gc - sc) * self.gsd_m
        return (1 + max_detour_pct / 100) * straight_m - SQRT2 * self.gsd_m


def _problem(
    cmap: ClassMap,
    start: LatLon,
    goal: LatLon,
    altitude_m: float,
    speed_mps: float,
    weights: npt.NDArray[np.float64] | None,
    constraints: Sequence[Constraint],
    departure: datetime | None,
) -> _Problem:
    check_altitude(altitude_m)
    check_speed(speed_mps)
    grid = cmap.grid
    s_px = grid.pixel_of(start, "start")
    g_px = grid.pixel_of(goal, "goal")
    w = cmap.weight_array() if weights is None else weights
    flight = Flight(
        start,
        goal,
        altitude_m,
        speed_mps,
        timing.now() if departure is None else timing.check_departure(departure),
    )
    w_plan = apply_all(constraints, cmap, w, flight)
    for what, px in (("start", s_px), ("goal", g_px)):
        reasons = why_blocked(constraints, cmap, px, flight)
        if reasons:
            raise InputError(f"the {what} is where the route may not fly: " + "; ".join(reasons))
    return _Problem(cmap, start, goal, flight, constraints, w, w_plan, s_px, g_px, departure)


T = TypeVar("T")


def _exact(pb: _Problem, search: Callable[[], T]) -> T:
    """Run ``search``; a missing route names the constraints in force."""
    try:
        return search()
    except NoRouteError as exc:
        if not pb.constraints:
            raise
        names = ", ".join(c.key for c in pb.constraints)
        why = "".join(f"; {h}" for h in no_route_hints(pb.constraints, pb.cmap, pb.w, pb.flight))
        raise NoRouteError(f"{exc}: no route keeps every rule in force ({names}){why}") from None


def _budget_section(b: Budgeted, max_detour_pct: float) -> dict[str, Any]:
    return {
        "max_detour_pct": max_detour_pct,
        "length_limit_m": round(b.limit_m, 2),
        "binding": b.binding,
        "length_price": b.best.lam,
        "path_cost": round(b.best.cost, 3),
        "lower_bound": round(b.lower_bound, 3),
        "gap_pct": round(b.gap_pct, 3),
        "searches": b.searches,
        "labels": b.labels,
    }


def _route(
    pb: _Problem,
    path: npt.NDArray[np.int64],
    cost: float,
    expanded: int,
    t0: float,
    tolerance: float,
    extra: dict[str, Any] | None = None,
) -> Route:
    """The mission along an optimal pixel path: simplified, measured, with its receipt."""
    cmap, grid = pb.cmap, pb.cmap.grid
    # the exact start and goal, not their pixel centres, begin and end the route
    s_rc, g_rc = pb.ends()
    pts = path.astype(np.float64)
    pts[0] = s_rc
    pts[-1] = g_rc
    keep = simplify(pts, pb.w_plan, tolerance, SIMPLIFY_PATIENCE)
    wp = pts[keep]
    elapsed = time.perf_counter() - t0
    straight = np.array([s_rc, g_rc])
    sections = {c.key: c.report(cmap, wp, pb.flight) for c in pb.constraints} | (extra or {})
    receipt = Receipt(
        route=measure(wp, cmap.classes, pb.w, grid.gsd_m),
        straight=measure(straight, cmap.classes, pb.w, grid.gsd_m),
        optimal_path_cost=cost,
        planning_time_s=elapsed,
        expanded_nodes=expanded,
        sections=sections,
    )
    lat, lon = grid.to_latlon(wp[:, 1], wp[:, 0])
    waypoints = tuple(LatLon(float(a), float(o)) for a, o in zip(lat, lon, strict=True))
    waypoints = (pb.start, *waypoints[1:-1], pb.goal)
    mission = Mission(
        waypoints,
        pb.flight.altitude_m,
        pb.flight.speed_mps,
        receipt.to_dict(),
        departure=pb.departure,
    )
    return Route(mission, receipt, path, wp)
