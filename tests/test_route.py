"""Route = optimal path -> few waypoints that add no risk -> mission + receipt."""

from __future__ import annotations

import numpy as np
import pytest

from saferoute.classes import DANGER, NEUTRAL, SAFE
from saferoute.errors import InputError
from saferoute.geo import BBox, Grid, LatLon
from saferoute.lines import class_lengths, polyline_integral
from saferoute.mapfile import ClassMap
from saferoute.planner import path_cost
from saferoute.route import SIMPLIFY_TOLERANCE, plan_route
from saferoute.synthetic import city_classes

BOX = BBox(60.1650, 24.9360, 60.1720, 24.9480)


@pytest.fixture(scope="module")
def city() -> ClassMap:
    grid = Grid.for_bbox(BOX, 0.5)
    return ClassMap(city_classes(*grid.shape, seed=2), grid)


def test_line_integral_equals_the_planners_step_cost_on_a_pixel_path() -> None:
    rng = np.random.default_rng(0)
    w = rng.choice([5.0, 20.0, 100.0], size=(30, 30))
    path = np.array([[0, 0], [1, 1], [2, 2], [2, 3], [3, 4], [4, 4], [5, 3]])
    _, integral = polyline_integral(path.astype(float), w)
    assert abs(integral - path_cost(w, path, 1.0)) < 1e-9


def test_line_integral_of_a_known_segment() -> None:
    w = np.array([[1.0, 10.0, 100.0]])
    length, integral = polyline_integral(np.array([[0.0, 0.0], [0.0, 2.0]]), w)
    assert length == 2.0 and integral == pytest.approx(0.5 * 1 + 1 * 10 + 0.5 * 100)


def test_route_avoids_danger_and_simplification_adds_no_risk(city: ClassMap) -> None:
    start, goal = LatLon(60.1655, 24.9370), LatLon(60.1712, 24.9470)
    route = plan_route(city, start, goal)
    r = route.receipt
    # simplification: few waypoints, cost within the tolerance of the optimal pixel path
    assert 2 <= len(route.mission.waypoints) < len(route.pixel_path) / 10
    assert r.route.cost <= (1 + SIMPLIFY_TOLERANCE) * r.optimal_path_cost
    # every leg obeys the rule, measured independently on the weight map
    w = city.weight_array()
    pts = route.pixel_path.astype(float)
    pts[0], pts[-1] = route.waypoint_pixels[0], route.waypoint_pixels[-1]
    idx = [int(np.flatnonzero((pts == p).all(axis=1))[0]) for p in route.waypoint_pixels]
    assert idx == sorted(idx) and idx[0] == 0 and idx[-1] == len(pts) - 1
    for i, j in zip(idx[:-1], idx[1:], strict=True):
        _, leg = polyline_integral(pts[[i, j]], w)
        _, sub = polyline_integral(pts[i : j + 1], w)
        assert leg <= (1 + SIMPLIFY_TOLERANCE) * sub + 1e-9
    # the route is safer than the straight line and says so
    assert r.route.cost < r.straight.cost
    assert r.route.share["danger"] < r.straight.share["danger"]
    assert r.route.length_m >= r.straight.length_m
    assert r.detour_pct >= 0
    shares = r.route.share
    assert abs(sum(shares.values()) - 1.0) < 1e-3
    # start and goal are exact
    m = route.mission
    assert m.waypoints[0] == start and m.waypoints[-1] == goal
    d = r.to_dict()
    for key in ("route", "straight", "detour_pct", "risk_reduction_pct", "planning_time_s"):
        assert key in d
    assert d["route"]["waypoints"] == len(m.waypoints)


def test_route_prefers_safe_ground_when_it_is_cheap() -> None:
    """A danger band with a safe bridge: the route crosses at the bridge."""
    grid = Grid.for_bbox(BBox(60.1700, 24.9400, 60.1710, 24.9420), 0.5)
    c = np.full(grid.shape, NEUTRAL, np.uint8)
    H, W = grid.shape
    c[:, W // 2 - 10 : W // 2 + 10] = DANGER
    c[H // 2 - 5 : H // 2 + 5, W // 2 - 12 : W // 2 + 12] = SAFE
    cmap = ClassMap(c, grid)
    s_lat, s_lon = grid.to_latlon(5.0, 10.0)
    g_lat, g_lon = grid.to_latlon(W - 6.0, 10.0)
    route = plan_route(cmap, LatLon(s_lat, s_lon), LatLon(g_lat, g_lon))
    crossing = route.pixel_path[np.abs(route.pixel_path[:, 1] - W // 2) == 0]
    assert np.all(np.abs(crossing[:, 0] - H // 2) <= 5)


@pytest.mark.parametrize(
    ("alt", "speed", "msg"),
    [(121, 8, "altitude"), (0, 8, "altitude"), (50, 15.5, "speed"), (50, 0, "speed")],
)
def test_altitude_and_speed_limits(city: ClassMap, alt: float, speed: float, msg: str) -> None:
    with pytest.raises(InputError, match=msg):
        plan_route(city, LatLon(60.1655, 24.9370), LatLon(60.1712, 24.9470), alt, speed)


def test_start_off_the_map_is_a_clear_error(city: ClassMap) -> None:
    with pytest.raises(InputError, match="start .* is off the map"):
        plan_route(city, LatLon(60.30, 24.9370), LatLon(60.1712, 24.9470))


def test_class_lengths_in_one_walk_match_the_integral_of_each_class_mask() -> None:
    rng = np.random.default_rng(3)
    classes = rng.choice([SAFE, NEUTRAL, DANGER], size=(60, 80)).astype(np.uint8)
    pts = rng.uniform(-2.0, 62.0, size=(12, 2))  # some legs leave the map
    got = class_lengths(pts, classes, [SAFE, NEUTRAL, DANGER])
    for code in (SAFE, NEUTRAL, DANGER):
        want = polyline_integral(pts, (classes == code).astype(np.float64))[1]
        assert got[code] == pytest.approx(want, rel=1e-12, abs=1e-9)
