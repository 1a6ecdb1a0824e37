"""The constraint interface: impassable and heavier ground, never lighter, exact on the rest."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from test_planner import reference_cost

from saferoute import timing
from saferoute.constraints import Flight, apply_all
from saferoute.errors import InputError, NoRouteError
from saferoute.geo import BBox, Grid, LatLon
from saferoute.lines import densify
from saferoute.mapfile import ClassMap
from saferoute.route import plan_route
from saferoute.synthetic import city_classes

BOX = BBox(60.1650, 24.9360, 60.1720, 24.9480)


@dataclass(frozen=True)
class Box:
    """A test rule: a pixel rectangle that may never be flown over."""

    rows: tuple[int, int]
    cols: tuple[int, int]
    key: str = "box"

    def mask(self, shape: tuple[int, int]) -> npt.NDArray[np.bool_]:
        m = np.zeros(shape, bool)
        m[self.rows[0] : self.rows[1], self.cols[0] : self.cols[1]] = True
        return m

    def apply(
        self, cmap: ClassMap, weights: npt.NDArray[np.float64], flight: Flight
    ) -> npt.NDArray[np.float64]:
        return np.where(self.mask(weights.shape), np.inf, weights)

    def blocked(self, cmap: ClassMap, pixel: tuple[int, int], flight: Flight) -> str | None:
        return "inside the box" if self.mask(cmap.grid.shape)[pixel] else None

    def report(
        self, cmap: ClassMap, waypoints: npt.NDArray[np.float64], flight: Flight
    ) -> dict[str, Any]:
        pts = np.rint(densify(waypoints, 0.25)).astype(int)
        return {"pixels_inside": int(self.mask(cmap.grid.shape)[pts[:, 0], pts[:, 1]].sum())}


@dataclass(frozen=True)
class Lighter:
    key: str = "lighter"

    def apply(
        self, cmap: ClassMap, weights: npt.NDArray[np.float64], flight: Flight
    ) -> npt.NDArray[np.float64]:
        return weights * 0.5

    def blocked(self, cmap: ClassMap, pixel: tuple[int, int], flight: Flight) -> str | None:
        return None

    def report(
        self, cmap: ClassMap, waypoints: npt.NDArray[np.float64], flight: Flight
    ) -> dict[str, Any]:
        return {}


@pytest.fixture(scope="module")
def city() -> ClassMap:
    grid = Grid.for_bbox(BOX, 2.0)
    return ClassMap(city_classes(*grid.shape, seed=3), grid)


START = LatLon(60.1660, 24.9380)
GOAL = LatLon(60.1710, 24.9460)


def test_route_keeps_out_of_an_impassable_box_and_stays_optimal(city: ClassMap) -> None:
    s = city.grid.pixel_of(START)
    g = city.grid.pixel_of(GOAL)
    box = Box((min(s[0], g[0]) + 20, max(s[0], g[0]) - 20), (0, city.grid.width - 40))
    free = plan_route(city, START, GOAL)
    route = plan_route(city, START, GOAL, constraints=[box])
    assert route.receipt.to_dict()["box"] == {"pixels_inside": 0}
    assert free.receipt.optimal_path_cost < route.receipt.optimal_path_cost
    w = box.apply(city, city.weight_array(), None)  # type: ignore[arg-type]
    ref = reference_cost(w, s, g, city.grid.gsd_m)
    assert route.receipt.optimal_path_cost == pytest.approx(ref, rel=1e-9)


def test_start_inside_a_blocked_area_is_a_clear_error(city: ClassMap) -> None:
    s = city.grid.pixel_of(START)
    box = Box((s[0] - 2, s[0] + 3), (s[1] - 2, s[1] + 3))
    with pytest.raises(InputError, match="the start is where the route may not fly: inside"):
        plan_route(city, START, GOAL, constraints=[box])


def test_no_route_around_names_the_rules(city: ClassMap) -> None:
    g = city.grid.pixel_of(GOAL)
    wall = Box((g[0] + 5, g[0] + 8), (0, city.grid.width))
    with pytest.raises(NoRouteError, match=r"rule in force \(box\)"):
        plan_route(city, START, GOAL, constraints=[wall])


def test_a_rule_may_not_lower_weights(city: ClassMap) -> None:
    with pytest.raises(ValueError, match="lowered weights"):
        plan_route(city, START, GOAL, constraints=[Lighter()])


def test_departure_is_kept_in_utc_and_naive_times_are_refused(city: ClassMap) -> None:
    t = timing.parse_departure("2026-06-01T11:30:00+03:00")
    assert t == datetime(2026, 6, 1, 8, 30, tzinfo=UTC)
    route = plan_route(city, START, GOAL, departure=t)
    assert route.mission.departure == t
    start, end = timing.flight_window(route.mission)
    assert start == t
    assert (end - start).total_seconds() == pytest.approx(
        route.receipt.route.length_m / route.mission.speed_mps, rel=0.01
    )
    with pytest.raises(InputError, match="no time zone"):
        timing.parse_departure("2026-06-01T08:30:00")
    with pytest.raises(InputError, match="ISO 8601"):
        timing.parse_departure("tomorrow")


@dataclass(frozen=True)
class Prepared(Box):
    """A box whose report needs something made ahead (as the ground risk's grid is)."""

    made: list[str] = field(default_factory=list, compare=False)
    fail: bool = False

    def prepare(self, cmap: ClassMap, flight: Flight) -> None:
        if self.fail:
            raise InputError("cannot prepare the box")
        self.made.append(threading.current_thread().name)


def test_a_rule_prepares_on_a_thread_of_its_own_before_the_weights_are_done(
    city: ClassMap,
) -> None:
    s = city.grid.pixel_of(START)
    rule = Prepared((s[0] + 30, s[0] + 40), (0, 30))
    flight = Flight(START, GOAL, 50.0, 10.0, datetime(2026, 6, 1, 8, tzinfo=UTC))
    w = apply_all([rule], city, city.weight_array(), flight)
    assert rule.made and rule.made[0] != threading.current_thread().name  # done, elsewhere
    assert np.isinf(w[rule.mask(w.shape)]).all()
    route = plan_route(city, START, GOAL, constraints=[rule])
    assert route.receipt.to_dict()["box"] == {"pixels_inside": 0} and len(rule.made) == 2
    with pytest.raises(InputError, match="cannot prepare the box"):  # its error is the plan's
        plan_route(city, START, GOAL, constraints=[Prepared((0, 1), (0, 1), fail=True)])
