"""Waypoints on tiled maps: the pixel path simplified piece by piece under the single-file
rule. No leg crosses an impassable pixel (baked obstacles included), every leg keeps the
tolerance measured on the whole untiled map, and the waypoints are far fewer than corners."""

from __future__ import annotations

import numpy as np
import pytest

from saferoute import cityroute, citywide, lines, tiledrules, tiles
from saferoute.classes import Weights
from saferoute.geo import BBox, Grid, LatLon
from saferoute.mapfile import ClassMap, Layer
from saferoute.route import SIMPLIFY_PATIENCE, SIMPLIFY_TOLERANCE
from saferoute.synthetic import city_classes


def _baked(seed: int, grid: Grid, lateral_m: float = 3.0) -> ClassMap:
    """A random city with random buildings baked in as impassable envelopes."""
    h, w = grid.shape
    rng = np.random.default_rng(seed)
    heights = np.zeros((h, w), dtype=np.float32)
    for _ in range(h * w // 1200):
        r, c = int(rng.integers(0, h - 10)), int(rng.integers(0, w - 10))
        heights[r : r + int(rng.integers(1, 10)), c : c + int(rng.integers(1, 10))] = 20.0
    classes = city_classes(h, w, seed=seed).astype(np.uint8)
    cmap = ClassMap(classes, grid, Weights(), {}, {"obstacles": Layer(heights, "m")})
    return tiledrules.bake_obstacles(cmap, lateral_m)


def _tiled(cmap: ClassMap, tile_px: int = 32) -> tiles.TiledMap:
    index, data = tiles.split(cmap, tile_px)
    return tiles.TiledMap(index, lambda sha, n: data[sha])


def _ends(w: np.ndarray, rng: np.random.Generator) -> tuple[tuple[int, int], tuple[int, int]]:
    ok = np.argwhere(np.isfinite(w))
    near = ok[ok.sum(axis=1) < ok.sum(axis=1).min() + 20]
    far = ok[ok.sum(axis=1) > ok.sum(axis=1).max() - 20]
    s, g = near[rng.integers(len(near))], far[rng.integers(len(far))]
    return (int(s[0]), int(s[1])), (int(g[0]), int(g[1]))


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
@pytest.mark.parametrize("piece_px", [20, 64])
def test_no_leg_crosses_an_impassable_pixel_and_each_keeps_the_tolerance(
    seed: int, piece_px: int
) -> None:
    cmap = _baked(seed, Grid('LOCAL_CS["t"]', 0.0, 0.0, 1.0, 230, 170))
    tmap = _tiled(cmap)
    w = cmap.weights.lut()[cmap.classes]  # the whole map's weights, as the search sees them
    assert np.count_nonzero(cmap.classes == tiledrules.BLOCKED) > 500
    s, g = _ends(w, np.random.default_rng(seed))
    path = citywide.plan_city(tmap, s, g, "exact").path
    pts = path.astype(np.float64)
    pts[0] += (0.3, -0.4)  # exact ends off the pixel centres, as a mission's are
    pts[-1] += (-0.45, 0.2)
    keep = cityroute.simplify_tiled(tmap, pts, piece_px=piece_px)
    assert keep[0] == 0 and keep[-1] == len(pts) - 1 and np.all(np.diff(keep) > 0)
    for i, j in zip(keep[:-1], keep[1:], strict=True):
        leg = pts[[i, j]]
        over = lines.class_lengths(leg, cmap.classes, [tiledrules.BLOCKED])
        assert over[tiledrules.BLOCKED] == 0.0
        _, leg_cost = lines.polyline_integral(leg, w)
        _, sub_cost = lines.polyline_integral(pts[i : j + 1], w)
        assert np.isfinite(leg_cost), (i, j)
        assert leg_cost <= (1 + SIMPLIFY_TOLERANCE) * sub_cost + 1e-9
    _, route_cost = lines.polyline_integral(pts[keep], w)
    _, path_cost = lines.polyline_integral(pts, w)
    assert route_cost <= (1 + SIMPLIFY_TOLERANCE) * path_cost + 1e-9
    if piece_px >= 64:  # tiny pieces keep a waypoint every piece_px on straight runs
        assert len(keep) < len(cityroute.corners(path))


@pytest.mark.parametrize("seed", [5, 6])
def test_one_piece_over_the_whole_map_is_the_single_file_simplification(seed: int) -> None:
    cmap = _baked(seed, Grid('LOCAL_CS["t"]', 0.0, 0.0, 1.0, 200, 150))
    w = cmap.weights.lut()[cmap.classes]
    s, g = _ends(w, np.random.default_rng(seed))
    tmap = _tiled(cmap)
    pts = citywide.plan_city(tmap, s, g, "exact").path.astype(np.float64)
    whole = lines.simplify(pts, w, SIMPLIFY_TOLERANCE, SIMPLIFY_PATIENCE)
    assert np.array_equal(cityroute.simplify_tiled(tmap, pts, piece_px=400), whole)


def test_a_tiled_mission_has_few_waypoints_and_its_receipt_keeps_the_tolerance() -> None:
    grid = Grid.for_bbox(BBox(60.160, 24.920, 60.166, 24.935), 1.0)
    cmap = _baked(7, grid)
    tmap = _tiled(cmap, 64)
    w = cmap.weights.lut()[cmap.classes]
    (sr, sc), (gr, gc) = _ends(w, np.random.default_rng(7))
    start, goal = (LatLon(*grid.to_latlon(float(c), float(r))) for r, c in ((sr, sc), (gr, gc)))
    done = cityroute.plan(tmap, start, goal, 60.0, 10.0)
    n_corners = len(cityroute.corners(done.route.path))
    waypoints = len(done.mission.waypoints)
    assert waypoints < n_corners / 2, (waypoints, n_corners)
    pixels = done.route.path.astype(np.float64)
    whole = lines.simplify(pixels, w, SIMPLIFY_TOLERANCE, SIMPLIFY_PATIENCE)
    assert waypoints == len(whole)  # the path fits one piece: the single-file simplification
    r = done.receipt
    assert r.route.cost <= (1 + SIMPLIFY_TOLERANCE) * r.optimal_path_cost
    told = r.to_dict()
    assert told["route"]["waypoints"] == waypoints
    assert told["planner"]["simplified"] == {
        "pixel_path_px": len(done.route.path),
        "corners": n_corners,
        "waypoints": waypoints,
        "tolerance": SIMPLIFY_TOLERANCE,
        "piece_px": cityroute.SIMPLIFY_PX,
    }
    assert done.mission.waypoints[0] == start and done.mission.waypoints[-1] == goal
    legs = done.waypoint_pixels
    for a, b in zip(legs[:-1], legs[1:], strict=True):
        assert np.isfinite(lines.polyline_integral(np.array([a, b]), w)[1])
