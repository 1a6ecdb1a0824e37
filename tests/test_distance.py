"""Exact distances, and the receipts' windows around a route: the same answers as the whole map.

The obstacle and ground risk sections of a receipt measure distances only in a window around
the route; each is checked here against the whole map's computation on random maps and
routes, routes along and past the map's edges included.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import distance_transform_edt

from saferoute import obstacles
from saferoute.classes import NEUTRAL
from saferoute.distance import covers, distance_px, distance_within, window
from saferoute.errors import InputError
from saferoute.geo import BBox, Grid
from saferoute.groundrisk import Assessment, route_mask
from saferoute.mapfile import ClassMap, Layer

SEEDS = st.integers(0, 2**32 - 1)


def _route(rng: np.random.Generator, shape: tuple[int, int]) -> npt.NDArray[np.float64]:
    """A polyline of 2-6 ``(row, col)`` points; some on or half a pixel past the edges."""
    n = int(rng.integers(2, 7))
    h, w = shape
    pts = np.column_stack([rng.uniform(-0.5, h - 0.5, n), rng.uniform(-0.5, w - 0.5, n)])
    for i in range(n):
        if rng.random() < 0.3:  # onto an edge (the exact start and goal may sit there)
            axis = int(rng.integers(0, 2))
            pts[i, axis] = rng.choice([-0.5, 0.0, shape[axis] - 1.0, shape[axis] - 0.5])
    if rng.random() < 0.3:  # a short route in a corner
        pts = np.clip(pts, 0, 6.0)
    return pts


@given(SEEDS)
@settings(max_examples=80, deadline=None)
def test_distances_are_exact(seed: int) -> None:
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(1, 90)), int(rng.integers(1, 90)))
    mask = rng.random(shape) < rng.choice([0.0, 0.002, 0.02, 0.3, 1.0])
    got = distance_px(mask)
    if not mask.any():
        assert np.isinf(got).all()
        return
    # scipy's is the square root of the integer sum of squares too: equal, bit for bit
    assert np.array_equal(got, distance_transform_edt(~mask))


@given(SEEDS)
@settings(max_examples=120, deadline=None)
def test_distances_within_a_limit_are_the_whole_maps(seed: int) -> None:
    """Computed only near the sources: the same numbers up to the limit, inf beyond it."""
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(1, 90)), int(rng.integers(1, 90)))
    mask = rng.random(shape) < rng.choice([0.0, 0.002, 0.02, 0.3, 1.0])
    if rng.random() < 0.3:  # a thin line across: the band is what is measured
        n = max(shape)
        t = np.linspace(0.0, 1.0, 2 * n)
        mask[(t * (shape[0] - 1)).astype(int), (t * (shape[1] - 1)).astype(int)] = True
    limit = float(rng.choice([0.0, 1.0, 1.5, 2.0, 5.0, 40.0, 1e3, np.inf, rng.uniform(0, 30)]))
    full = distance_px(mask)
    assert np.array_equal(distance_within(mask, limit), np.where(full <= limit, full, np.inf))


def test_a_distance_limit_is_a_number() -> None:
    with pytest.raises(ValueError, match="NaN"):
        distance_within(np.ones((3, 3), bool), float("nan"))


def test_a_window_holds_what_is_within_its_pad() -> None:
    shape = (50, 80)
    win = window((10, 12), (30, 31), 5.7, shape)
    assert win == (slice(5, 18), slice(25, 37))
    assert window((0, 49), (0, 79), 0.0, shape) == (slice(0, 50), slice(0, 80))
    assert covers(window((10, 12), (30, 31), 1e9, shape), shape)
    assert window((10, 12), (30, 31), 5.7, shape, align=8) == (slice(0, 24), slice(24, 40))
    assert window((40, 49), (70, 79), 3, shape, align=8) == (slice(32, 50), slice(64, 80))


@given(SEEDS)
@settings(max_examples=150, deadline=None)
def test_nearest_too_tall_is_the_whole_maps(seed: int) -> None:
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(5, 400)), int(rng.integers(5, 400)))
    tops = np.zeros(shape)
    for _ in range(int(rng.integers(0, 12))):  # buildings: boxes of heights
        r, c = int(rng.integers(0, shape[0])), int(rng.integers(0, shape[1]))
        hr, hc = int(rng.integers(1, 30)), int(rng.integers(1, 30))
        tops[r : r + hr, c : c + hc] = np.maximum(tops[r : r + hr, c : c + hc], rng.uniform(5, 90))
    if rng.random() < 0.5:
        tops += rng.uniform(0, 3, shape)  # uneven ground: ties are rarer, each pixel counts
    limit = float(rng.uniform(0, 100))
    points = _route(rng, shape)
    asked: list[obstacles.Where] = []

    def top(where: obstacles.Where) -> npt.NDArray[np.float64]:
        asked.append(where)
        return tops[where]

    got = obstacles.nearest_too_tall(top, shape, points, limit)
    # the whole map: the line's pixels as the corridor of width 0, every pixel measured
    line = obstacles.corridor(shape, points, 0.0)
    tall = tops > limit
    if not tall.any() or not line.any():
        assert got is None
        return
    dist = np.where(tall, distance_px(line), np.inf)
    j = int(np.argmin(dist))  # the first of the nearest in row-major order
    rc = np.unravel_index(j, shape)
    assert got == ((int(rc[0]), int(rc[1])), float(dist[rc]))
    assert all(np.size(tops[w]) <= tops.size for w in asked)


def _buildings(rng: np.random.Generator, shape: tuple[int, int]) -> npt.NDArray[np.float32]:
    tops = np.zeros(shape, np.float32)
    for _ in range(int(rng.integers(0, 40))):
        r, c = int(rng.integers(0, shape[0])), int(rng.integers(0, shape[1]))
        hr, hc = int(rng.integers(1, 25)), int(rng.integers(1, 25))
        tops[r : r + hr, c : c + hc] = np.float32(rng.choice([12.0, 25.0, rng.uniform(5, 90)]))
    return tops


@given(SEEDS)
@settings(max_examples=60, deadline=None)
def test_clearance_is_the_whole_maps(seed: int) -> None:
    """The obstacle section of a receipt: the corridor's highest obstacle (flat roofs: many
    ties, the first in row-major order wins) and the nearest too-tall one, against every
    pixel of the map measured; with a terrain layer now and then."""
    rng = np.random.default_rng(seed)
    grid = Grid.for_bbox(BBox(60.0, 25.0, 60.0 + rng.uniform(0.0005, 0.003), 25.004), 1.0)
    shape = grid.shape
    layers = {"obstacles": Layer(_buildings(rng, shape), "m")}
    if rng.random() < 0.3:
        layers["terrain"] = Layer(rng.uniform(0, 20, shape).astype(np.float32), "m")
    cmap = ClassMap(np.full(shape, NEUTRAL, np.uint8), grid, layers=layers)
    points = np.clip(_route(rng, shape), 0, None)
    start = (
        min(int(round(points[0, 0])), shape[0] - 1),
        min(int(round(points[0, 1])), shape[1] - 1),
    )
    altitude, clearance_m = float(rng.uniform(15, 90)), float(rng.choice([0.0, 10.0]))
    lateral_m = float(rng.choice([0.0, 5.0, rng.uniform(0, 80)]))
    if not obstacles.corridor(shape, points, 0.0).any():
        # e.g. along the map's far edge, half a pixel past its last row: on no pixel
        with pytest.raises(InputError, match="off the map"):
            obstacles.clearance(cmap, points, altitude, clearance_m, lateral_m, start)
        return
    got = obstacles.clearance(cmap, points, altitude, clearance_m, lateral_m, start)
    top = obstacles.tops(cmap, start)
    assert top is not None
    dist = distance_px(obstacles.corridor(shape, points, 0.0))
    inside = dist <= lateral_m / grid.gsd_m
    hr, hc = np.unravel_index(int(np.argmax(np.where(inside, top, -np.inf))), shape)
    assert got["min_clearance_m"] == round(altitude - float(top[hr, hc]), 2)
    assert got["highest"]["at"] == obstacles._where(cmap, (int(hr), int(hc)))
    tall = top + clearance_m > altitude
    if not tall.any():
        assert got["nearest_too_tall"] is None
    else:
        near = np.where(tall, dist, np.inf)
        rc = np.unravel_index(int(np.argmin(near)), shape)
        assert got["nearest_too_tall"]["at"] == obstacles._where(cmap, (int(rc[0]), int(rc[1])))
        assert got["nearest_too_tall"]["distance_m"] == round(float(near[rc]) * grid.gsd_m, 1)
    if "terrain" in layers:
        rise = layers["terrain"].values - float(layers["terrain"].values[start])
        k = np.unravel_index(int(np.argmax(np.where(inside, rise, -np.inf))), shape)
        assert got["terrain"]["at"] == obstacles._where(cmap, (int(k[0]), int(k[1])))


@pytest.mark.parametrize("seed", range(6))
def test_nearest_too_tall_looks_in_a_window_when_the_obstacle_is_near(seed: int) -> None:
    """On a large map with an obstacle beside the route only the route's surroundings are
    read."""
    rng = np.random.default_rng(seed)
    shape = (1500, 1600)
    tops = np.zeros(shape)
    tops[700:720, 790:800] = 50.0
    points = np.array([[600.0, 600.0], [800.0, 805.0 + rng.uniform(0, 5)]])
    asked: list[obstacles.Where] = []

    def top(where: obstacles.Where) -> npt.NDArray[np.float64]:
        asked.append(where)
        return tops[where]

    got = obstacles.nearest_too_tall(top, shape, points, 40.0)
    # the pixels within the pad (64 px) of the route's 250 px: a small part of the map
    assert got is not None and len(asked) == 1 and np.size(tops[asked[0]]) < tops.size / 10
    line = obstacles.corridor(shape, points, 0.0)
    dist = np.where(tops > 40.0, distance_px(line), np.inf)
    rc = np.unravel_index(int(np.argmin(dist)), shape)
    assert got == ((int(rc[0]), int(rc[1])), float(dist[rc]))


def _whole_map_reach(
    grid: Assessment, mask: npt.NDArray[np.bool_], near_px: float, far_px: float
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    dist = distance_px(mask)
    return grid.touched(dist <= near_px), grid.touched((dist > near_px) & (dist <= far_px))


@given(SEEDS)
@settings(max_examples=150, deadline=None)
def test_ground_risk_reach_is_the_whole_maps(seed: int) -> None:
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(3, 300)), int(rng.integers(3, 300)))
    grid = Assessment(int(rng.integers(1, 80)), {})
    mask, box = route_mask(_route(rng, shape), shape)
    assert mask.any()
    rows, cols = np.nonzero(mask)
    assert box[0][0] <= rows.min() and rows.max() <= box[0][1]
    assert box[1][0] <= cols.min() and cols.max() <= box[1][1]
    near_px = float(rng.choice([0.0, 1.0, rng.uniform(0, 60), 5.0]))
    # the adjacent area: beyond the map (everything is in it), or ending on it
    far_px = near_px + float(rng.choice([rng.uniform(1, 100), rng.uniform(100, 500), 1e5]))
    got = grid.reach(mask, box, near_px, far_px)
    want = _whole_map_reach(grid, mask, near_px, far_px)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


def test_ground_risk_reach_of_a_route_on_a_cells_edge() -> None:
    """Distances that are exact integers (3-4-5) fall on the limit: inside it, on both
    computations."""
    shape = (120, 130)
    grid = Assessment(10, {})
    mask, box = route_mask(np.array([[60.0, 0.0], [60.0, 129.0]]), shape)
    for near_px in (5.0, 10.0, 50.0):
        got = grid.reach(mask, box, near_px, near_px + 30.0)
        want = _whole_map_reach(grid, mask, near_px, near_px + 30.0)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
