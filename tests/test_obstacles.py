"""Obstacle heights and the clearance envelope: OSM rules, DSM/DTM, routes that keep out."""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
import rasterio
import shapely
from affine import Affine
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from pyproj import Transformer
from scipy.ndimage import distance_transform_edt
from test_planner import reference_cost

from saferoute import discs, export, mapbuild, mapfile, missionfile, obstacles
from saferoute.check import check_mission
from saferoute.cli import main
from saferoute.constraints import Flight
from saferoute.distance import distance_px
from saferoute.errors import InputError, NoRouteError
from saferoute.export import preview
from saferoute.export._common import summary_lines
from saferoute.geo import BBox, Grid, LatLon, local_crs
from saferoute.lines import densify, polyline_integral
from saferoute.mapfile import ClassMap, Layer
from saferoute.obstacles import ObstacleConstraint, ObstacleSource, feature_height, parse_height
from saferoute.osm import Feature
from saferoute.route import Route, plan_route
from saferoute.synthetic import city_classes

TORNI = LatLon(60.16780, 24.93865)
"""Hotelli Torni, 70 m (OSM way 123525580)."""
STOCKMANN = LatLon(60.16830, 24.94208)
"""Stockmann department store, 39 m (way 122595241)."""
DEMO_START = LatLon(60.16620, 24.93780)
DEMO_GOAL = LatLon(60.17720, 24.95150)


# ---------------------------------------------------------------------------- rules


@pytest.mark.parametrize(
    ("text", "metres"),
    [
        ("45", 45.0),
        ("45 m", 45.0),
        ("48.5 m", 48.5),
        ("12,5", 12.5),
        ("120 ft", 36.576),
        ("12'6\"", 3.81),
        ("~30", 30.0),
        ("0", None),
        ("-3", None),
        ("tall", None),
        ("5000", None),
        (None, None),
    ],
)
def test_height_tags_with_units(text: str | None, metres: float | None) -> None:
    got = parse_height(text)
    assert got == (None if metres is None else pytest.approx(metres, abs=1e-3))


def test_height_rules() -> None:
    d = obstacles.DEFAULT_BUILDING_HEIGHT_M
    assert feature_height({"building": "yes", "height": "21"}, d) == (21.0, "height")
    # levels x 3 m + a 3 m roof, or the roof's own height or levels
    assert feature_height({"building": "yes", "building:levels": "6"}, d) == (
        21.0,
        "building:levels",
    )
    got = feature_height({"building": "yes", "building:levels": "6", "roof:height": "5"}, d)
    assert got == (23.0, "building:levels")
    got = feature_height({"building": "yes", "building:levels": "6", "roof:levels": "2"}, d)
    assert got == (24.0, "building:levels")
    assert feature_height({"building": "yes"}, d) == (d, "default building")
    assert feature_height({"building": "yes"}, 12.0) == (12.0, "default building")
    # a floating part is at least a storey above its bottom
    assert feature_height({"building:part": "yes", "height": "16", "min_height": "16"}, d) == (
        19.0,
        "height, raised to min_height + a storey",
    )
    assert feature_height({"man_made": "mast"}, d) == (50.0, "default man_made=mast")
    assert feature_height({"power": "tower", "height": "120 ft"}, d) == (
        pytest.approx(36.576),
        "height",
    )
    assert feature_height({"building": "yes", "layer": "-1"}, d) is None  # underground
    assert feature_height({"man_made": "surveillance"}, d) is None


def _grid() -> Grid:
    return Grid.for_bbox(BBox(60.1700, 24.9400, 60.1710, 24.9420), 1.0)


def _square(grid: Grid, row: int, col: int, half: int) -> shapely.Polygon:
    cols = [col - half, col + half, col + half, col - half]
    rows = [row - half, row - half, row + half, row + half]
    lat, lon = grid.to_latlon(np.array(cols, float), np.array(rows, float))
    return shapely.Polygon(np.column_stack([lon, lat]))


def test_a_building_is_as_tall_as_its_tallest_part_and_nodes_get_discs() -> None:
    grid = _grid()
    outline = _square(grid, 30, 30, 12)
    low = _square(grid, 25, 25, 4)
    high = _square(grid, 35, 35, 3)
    lat, lon = grid.to_latlon(80.0, 60.0)
    features = [
        Feature("area", {"building": "yes"}, outline, "way/1"),
        Feature("area", {"building:part": "yes", "height": "12"}, low, "way/2"),
        Feature("area", {"building:part": "yes", "building:levels": "12"}, high, "way/3"),
        Feature("point", {"power": "tower"}, shapely.Point(lon, lat), "node/4"),
        Feature("line", {"building": "yes"}, outline.exterior, "way/1"),
    ]
    layer = obstacles.from_osm(features, grid)
    v = layer.values
    assert v[35, 35] == 39.0  # 12 levels + roof: the tallest part
    assert v[25, 25] == 39.0  # the outline takes its tallest part, not the 30 m default
    assert v[30, 30] == 39.0
    assert v[5, 5] == 0.0
    # the power tower: a 6 m disc (grown by half a pixel: a touched pixel counts)
    assert v[60, 80] == 35.0 and v[60, 86] == 35.0 and v[60, 87] == 0.0
    assert layer.meta["features_by_rule"] == {
        "building:levels": 1,
        "default power=tower": 1,
        "height": 1,
        "highest building:part": 1,
    }


# ---------------------------------------------------------------------------- Helsinki


@pytest.fixture(scope="module")
def helsinki(helsinki_pbf: Path) -> ClassMap:
    return mapbuild.build_from_file(helsinki_pbf, gsd_m=1.0, layers=[ObstacleSource()])


def _height_at(cmap: ClassMap, p: LatLon) -> float:
    return float(cmap.layers["obstacles"].values[cmap.grid.pixel_of(p)])


def test_helsinki_heights_come_from_the_tags(helsinki: ClassMap) -> None:
    layer = helsinki.layers["obstacles"]
    assert layer.unit == "m" and layer.meta["source"] == "osm"
    assert _height_at(helsinki, TORNI) == 70.0
    assert _height_at(helsinki, STOCKMANN) == 39.0
    assert layer.meta["max_m"] == 70.0
    rules = layer.meta["features_by_rule"]
    # buildings and parts with a height tag, with levels, and the rest on the default
    assert rules["height"] >= 30 and rules["building:levels"] >= 200
    assert rules["default building"] >= 250
    assert 0.2 < float(np.mean(layer.values > 0)) < 0.5


def _envelope(cmap: ClassMap, altitude: float, rule: ObstacleConstraint) -> npt.NDArray[np.bool_]:
    """The envelope computed independently: scipy's exact distance transform."""
    tall = cmap.layers["obstacles"].values + rule.clearance_m > altitude
    if not tall.any():
        return tall
    return distance_transform_edt(~tall) * cmap.grid.gsd_m <= rule.lateral_m


def _distance_rule(
    tall: npt.NDArray[np.bool_], gsd_m: float, lateral_m: float
) -> npt.NDArray[np.bool_]:
    """The envelope as it was computed before it was stamped (saferoute.discs): the exact
    distance transform of the whole map, thresholded."""
    return distance_px(tall) * gsd_m <= lateral_m


@pytest.mark.parametrize(
    ("altitude", "lateral"), [(30.0, 5.0), (40.0, 5.0), (50.0, 5.0), (65.0, 5.0), (50.0, 300.0)]
)
def test_the_envelope_is_the_distance_rule_and_the_routes_are_the_same(
    helsinki: ClassMap, altitude: float, lateral: float
) -> None:
    rule = ObstacleConstraint(lateral_m=lateral)
    tall_px = rule.too_tall_at(helsinki, altitude, None)
    assert tall_px is not None  # a wide margin is cheaper as a distance transform: both ways
    assert discs.stamping_pays(tall_px, lateral / helsinki.grid.gsd_m) == (lateral < 10)
    start = helsinki.grid.pixel_of(DEMO_START)
    flight = Flight(DEMO_START, DEMO_GOAL, altitude, 8.0, datetime(2026, 6, 1, tzinfo=UTC))
    env = rule.envelope(helsinki, flight)
    tops = obstacles.tops(helsinki, start)
    assert tops is not None and env is not None
    tall = tops + rule.clearance_m > altitude
    assert np.array_equal(rule.too_tall(helsinki, flight), tall)
    assert np.array_equal(env, _distance_rule(tall, helsinki.grid.gsd_m, rule.lateral_m))
    if env[start] or env[helsinki.grid.pixel_of(DEMO_GOAL)]:
        return  # (at 30 m) no route to compare
    # the route with the rule is the route on the weights blocked by the rule's old pixels
    kept = plan_route(helsinki, DEMO_START, DEMO_GOAL, altitude, constraints=[rule])
    blocked = np.where(
        _distance_rule(tall, helsinki.grid.gsd_m, rule.lateral_m), np.inf, helsinki.weight_array()
    )
    ref = plan_route(helsinki, DEMO_START, DEMO_GOAL, altitude, weights=blocked)
    # the same optimum (which path of that cost the two-way search returns depends on its
    # threads' timing), and the route keeps out of the old rule's pixels
    assert kept.receipt.optimal_path_cost == pytest.approx(ref.receipt.optimal_path_cost)
    assert not _enters(kept, np.isinf(blocked))


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    density=st.sampled_from([0.0005, 0.01, 0.2, 0.7]),
    gsd=st.sampled_from([0.1, 0.25, 0.3, 0.5, 1.0, 2.0]),
    lateral=st.sampled_from([0.0, 0.1, 0.25, 3.3, 5.0, 7.5]),
)
def test_growing_by_a_disc_is_the_distance_rule(
    seed: int, density: float, gsd: float, lateral: float
) -> None:
    rng = np.random.default_rng(seed)
    tall = rng.random((int(rng.integers(1, 90)), int(rng.integers(1, 90)))) < density
    if density >= 0.2:  # blocks too, with insides that stamp nothing
        r, c = rng.integers(0, tall.shape, size=2)
        tall[r : r + 12, c : c + 9] = True
    disc = discs.disc_from_distance(
        lateral / gsd, lambda point: _distance_rule(point, gsd, lateral)
    )
    grown = discs.grow(tall, disc)
    assert np.array_equal(grown, _distance_rule(tall, gsd, lateral))


def test_a_rule_that_is_not_a_disc_is_refused() -> None:
    with pytest.raises(ValueError, match="not a disc"):
        discs.disc_from_distance(3.0, lambda point: np.roll(point, 1, axis=0) | point)
    with pytest.raises(ValueError, match="beyond the radius"):
        discs.disc_from_distance(1.0, lambda point: np.ones_like(point))


def _route_pixels(route: Route) -> npt.NDArray[np.int64]:
    """Every pixel the flown polyline crosses (sampled finely), and the planner's path."""
    pts = np.rint(densify(route.waypoint_pixels, 0.1)).astype(np.int64)
    return np.vstack([pts, route.pixel_path])


def _enters(route: Route, env: npt.NDArray[np.bool_]) -> bool:
    """Whether the route runs over a pixel of ``env``: the planner's path visits one, or the
    flown polyline has any length over one (the exact grid walk of the receipts; a leg
    through a pixel corner touches the two pixels beside it over no length, as the
    planner's own diagonal steps do, and a sample rounded to a pixel there would take the
    touch for a crossing). Up to 1e-6 px: the route's exact ends are a hair off their pixel
    centres, so a leg from one through a corner runs ~1e-9 px over a pixel beside it."""
    path = route.pixel_path
    over = polyline_integral(route.waypoint_pixels, env.astype(np.float64))[1]
    return bool(env[path[:, 0], path[:, 1]].any() or over > 1e-6)


@pytest.mark.parametrize("altitude", [40.0, 50.0, 65.0, 85.0])
def test_routes_at_several_altitudes_keep_the_clearance(
    helsinki: ClassMap, altitude: float
) -> None:
    rule = ObstacleConstraint()
    route = plan_route(helsinki, DEMO_START, DEMO_GOAL, altitude, constraints=[rule])
    env = _envelope(helsinki, altitude, rule)
    assert not _enters(route, env)
    px = _route_pixels(route)
    section = route.receipt.to_dict()["obstacles"]
    assert section["known"] is True
    assert section["min_clearance_m"] >= rule.clearance_m
    # the receipt's highest obstacle is the highest within the lateral margin of the route
    values = helsinki.layers["obstacles"].values
    near = np.zeros(values.shape, bool)
    near[px[:, 0], px[:, 1]] = True
    near = distance_transform_edt(~near) * helsinki.grid.gsd_m <= rule.lateral_m
    assert section["highest"]["height_m"] >= float(values[near].max()) - 1e-3
    assert section["min_clearance_m"] == pytest.approx(altitude - section["highest"]["top_m"])
    if section["nearest_too_tall"] is not None:
        assert section["nearest_too_tall"]["distance_m"] > rule.lateral_m
        assert section["nearest_too_tall"]["top_m"] + rule.clearance_m > altitude


def test_above_every_obstacle_the_route_is_todays(helsinki: ClassMap) -> None:
    free = plan_route(helsinki, DEMO_START, DEMO_GOAL, 90.0)
    kept = plan_route(helsinki, DEMO_START, DEMO_GOAL, 90.0, constraints=[ObstacleConstraint()])
    # nothing blocked, so the same optimum (the path itself may be another of that cost: the
    # two-way search's choice among equal-cost paths depends on its threads' timing)
    assert kept.receipt.optimal_path_cost == pytest.approx(free.receipt.optimal_path_cost)
    assert kept.receipt.to_dict()["obstacles"]["nearest_too_tall"] is None


def test_west_to_east_across_the_tower_now_goes_around(helsinki: ClassMap) -> None:
    west = LatLon(TORNI.lat, TORNI.lon - 0.0012)
    east = LatLon(TORNI.lat, TORNI.lon + 0.0012)
    rule = ObstacleConstraint()
    env = _envelope(helsinki, 50.0, rule)
    tower = helsinki.layers["obstacles"].values >= 70.0
    free = plan_route(helsinki, west, east, 50.0)
    px = _route_pixels(free)
    assert tower[px[:, 0], px[:, 1]].any()  # today: straight through the 70 m tower
    kept = plan_route(helsinki, west, east, 50.0, constraints=[rule])
    assert not _enters(kept, env)
    assert kept.receipt.route.length_m > free.receipt.route.length_m
    near = kept.receipt.to_dict()["obstacles"]["nearest_too_tall"]
    assert near["distance_m"] > rule.lateral_m and near["top_m"] > 40.0


def test_start_at_the_tower_is_refused_with_the_reason(helsinki: ClassMap) -> None:
    with pytest.raises(InputError, match=r"the start .* obstacle 70.0 m tall.* at least 80.0 m"):
        plan_route(helsinki, TORNI, DEMO_GOAL, 50.0, constraints=[ObstacleConstraint()])


def test_a_map_without_obstacles_says_so(helsinki: ClassMap) -> None:
    bare = ClassMap(helsinki.classes, helsinki.grid, helsinki.weights, helsinki.meta)
    route = plan_route(bare, DEMO_START, DEMO_GOAL, 50.0, constraints=[ObstacleConstraint()])
    section = route.receipt.to_dict()["obstacles"]
    assert section["known"] is False and "NOT checked" in section["note"]


def test_check_on_a_map_without_obstacles_says_so(helsinki: ClassMap, tmp_path: Path) -> None:
    route = plan_route(helsinki, DEMO_START, DEMO_GOAL, 50.0, constraints=[ObstacleConstraint()])
    path = tmp_path / "r.waypoints"
    export.write(route.mission, path)
    mission = missionfile.read(path)
    bare = ClassMap(helsinki.classes, helsinki.grid, helsinki.weights, helsinki.meta)
    report = check_mission(bare, mission, obstacles=ObstacleConstraint(), with_optimum=False)
    assert report.obstacles is not None and report.obstacles["known"] is False
    kept = check_mission(helsinki, mission, obstacles=ObstacleConstraint(), with_optimum=False)
    assert kept.obstacles is not None and kept.obstacles["breaking"] == []
    assert min(leg["min_clearance_m"] for leg in kept.obstacles["legs"]) >= 10.0


def test_bad_margins_are_refused() -> None:
    with pytest.raises(InputError, match="--clearance-m must be 0-500 m"):
        ObstacleConstraint(clearance_m=-1)
    with pytest.raises(InputError, match="--lateral-m"):
        ObstacleConstraint(lateral_m=math.nan)
    with pytest.raises(InputError, match="--building-height-default"):
        ObstacleSource(default_building_m=-5)


# ---------------------------------------------------------------------------- property


@st.composite
def obstacle_maps(draw: st.DrawFn) -> tuple[ClassMap, float, ObstacleConstraint, LatLon, LatLon]:
    h = draw(st.integers(16, 40))
    w = draw(st.integers(16, 40))
    seed = draw(st.integers(0, 10_000))
    rng = np.random.default_rng(seed)
    crs = local_crs(LatLon(60.17, 24.94))
    gsd = draw(st.sampled_from([1.0, 2.0]))
    grid = Grid(crs.to_wkt(), 0.0, 0.0, gsd, w, h)
    heights = np.zeros((h, w), np.float32)
    for _ in range(draw(st.integers(0, 16))):
        r, c = rng.integers(0, h), rng.integers(0, w)
        heights[r : r + rng.integers(1, 12), c : c + rng.integers(1, 12)] = rng.uniform(1, 120)
    rule = ObstacleConstraint(
        draw(st.sampled_from([0.0, 5.0, 10.0])), draw(st.sampled_from([0.0, 2.0, 5.0]))
    )
    altitude = draw(st.sampled_from([20.0, 50.0, 80.0]))
    (r0, c0), (r1, c1) = rng.integers(0, (h, w), size=(2, 2))
    if draw(st.booleans()):  # a tall block between start and goal
        mr, mc, k = (r0 + r1) // 2, (c0 + c1) // 2, int(rng.integers(1, 5))
        heights[max(mr - k, 0) : mr + k + 1, max(mc - k, 0) : mc + k + 1] = rng.uniform(40, 120)
    cmap = ClassMap(
        city_classes(h, w, seed=seed, block_px=8),
        grid,
        layers={"obstacles": Layer(heights, "m")},
    )
    s = LatLon(*grid.to_latlon(float(c0), float(r0)))
    g = LatLon(*grid.to_latlon(float(c1), float(r1)))
    return cmap, altitude, rule, s, g


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(obstacle_maps())
def test_no_route_enters_the_envelope_and_it_is_optimal_outside(
    case: tuple[ClassMap, float, ObstacleConstraint, LatLon, LatLon],
) -> None:
    cmap, altitude, rule, start, goal = case
    env = _envelope(cmap, altitude, rule)
    event(f"envelope {'empty' if not env.any() else 'set'}")
    s, g = cmap.grid.pixel_of(start), cmap.grid.pixel_of(goal)
    w = np.where(env, np.inf, cmap.weight_array())
    if env[s] or env[g]:
        event("start or goal blocked")
        with pytest.raises(InputError, match="may not fly"):
            plan_route(cmap, start, goal, altitude, constraints=[rule])
        return
    ref = reference_cost(w, s, g, cmap.grid.gsd_m)
    try:
        route = plan_route(cmap, start, goal, altitude, constraints=[rule])
    except NoRouteError:
        assert math.isinf(ref)
        event("no route around")
        return
    free = reference_cost(cmap.weight_array(), s, g, cmap.grid.gsd_m)
    event("detour" if ref > free + 1e-9 else "same cost as without obstacles")
    assert route.receipt.optimal_path_cost == pytest.approx(ref, rel=1e-9, abs=1e-9)
    assert not _enters(route, env)


# ---------------------------------------------------------------------------- DSM / DTM

SMALL = BBox(60.1665, 24.9370, 60.1690, 24.9410)


def _write_tif(path: Path, data: np.ndarray, crs: str, transform: Affine) -> Path:
    with rasterio.open(
        path, "w", driver="GTiff", width=data.shape[1], height=data.shape[0], count=1,
        dtype="float32", crs=crs, transform=transform, nodata=-9999.0,
    ) as dst:  # fmt: skip
        dst.write(data.astype(np.float32), 1)
    return path


def _models(tmp: Path, grid: Grid) -> tuple[Path, Path, shapely.Polygon, float]:
    """A DSM and DTM in EPSG:3067 (0.5 m) over ``grid``: ground sloping up 1 m per 20 m to the
    east from 12 m, and one 25 m block; the block's footprint in WGS84 and its ground rise."""
    to3067 = Transformer.from_crs(4326, 3067, always_xy=True)
    box = grid.bbox().padded(30)
    xs, ys = to3067.transform([box.west, box.east], [box.south, box.north])
    x0, y1 = math.floor(min(xs)), math.ceil(max(ys))
    W, H = math.ceil((max(xs) - x0) / 0.5), math.ceil((y1 - min(ys)) / 0.5)
    t = Affine(0.5, 0, x0, 0, -0.5, y1)
    cx = x0 + (np.arange(W) + 0.5) * 0.5
    cy = y1 - (np.arange(H) + 0.5) * 0.5
    X, Y = np.meshgrid(cx, cy)
    ground = 12.0 + (X - x0) / 20.0
    mx, my = to3067.transform(TORNI.lon, TORNI.lat)
    block = (np.abs(X - mx) < 7.0) & (np.abs(Y - my) < 4.0)
    surface = ground + np.where(block, 25.0, 0.0)
    dsm = _write_tif(tmp / "dsm.tif", surface, "EPSG:3067", t)
    dtm = _write_tif(tmp / "dtm.tif", ground, "EPSG:3067", t)
    back = Transformer.from_crs(3067, 4326, always_xy=True)
    ring = [(mx - 7, my - 4), (mx + 7, my - 4), (mx + 7, my + 4), (mx - 7, my + 4)]
    foot = shapely.Polygon([back.transform(x, y) for x, y in ring])
    return dsm, dtm, foot, float(max(xs) - x0) / 20.0


def test_dsm_minus_dtm_in_another_crs_lands_on_the_grid(helsinki_pbf: Path, tmp_path: Path) -> None:
    grid = Grid.for_bbox(SMALL, 0.5)
    dsm, dtm, foot, _ = _models(tmp_path, grid)
    cmap = mapbuild.build_from_file(
        helsinki_pbf, SMALL, 0.5, layers=[ObstacleSource(dsm=dsm, dtm=dtm)]
    )
    v = cmap.layers["obstacles"].values
    assert cmap.layers["obstacles"].meta["source"] == "dsm"
    assert cmap.layers["obstacles"].meta["dsm_coverage"] == 1.0
    # every map pixel whose centre lies on the block holds its full 25 m: nothing shrank
    rows, cols = np.mgrid[0 : grid.height, 0 : grid.width]
    lat, lon = grid.to_latlon(cols.ravel().astype(float), rows.ravel().astype(float))
    on = shapely.contains_xy(foot, lon, lat).reshape(grid.shape)
    assert on.sum() > 300
    assert float(v[on].min()) >= 25.0 - 0.05
    # and it grew by the resampling's partial pixel and the one-pixel growth: three pixels
    # off, it is ground again (the slope makes DSM max - DTM min a few cm there)
    near = distance_transform_edt(~on) <= 3.0
    assert float(v[~near].max()) < 0.2
    assert float(v.max()) <= 25.0 + 0.1
    # the terrain: the DTM's elevation, bilinear (12 m + 1 m per 20 m eastwards)
    terrain = cmap.layers["terrain"].values
    assert float(terrain.min()) > 12.0 and float(terrain[:, -1].mean()) > terrain[:, 0].mean() + 10
    # the same DTM in EPSG:4326 gives the same terrain
    with rasterio.open(dtm) as src:
        from rasterio.warp import calculate_default_transform, reproject

        t, w, h = calculate_default_transform(
            src.crs, "EPSG:4326", src.width, src.height, *src.bounds
        )
        arr = np.full((h, w), -9999.0, np.float32)
        reproject(
            rasterio.band(src, 1), arr, dst_transform=t, dst_crs="EPSG:4326", dst_nodata=-9999.0
        )
    dtm4326 = _write_tif(tmp_path / "dtm4326.tif", arr, "EPSG:4326", t)
    layers = obstacles.from_rasters(grid, cmap.classes, None, dtm4326, cmap.layers["obstacles"])
    assert np.allclose(layers["terrain"].values, terrain, atol=0.1)


def test_rising_ground_eats_the_clearance_and_is_reported(
    helsinki_pbf: Path, tmp_path: Path
) -> None:
    grid = Grid.for_bbox(SMALL, 0.5)
    dsm, dtm, _, rise = _models(tmp_path, grid)
    cmap = mapbuild.build_from_file(
        helsinki_pbf, SMALL, 0.5, layers=[ObstacleSource(dsm=dsm, dtm=dtm)]
    )
    west = LatLon(60.1668, 24.9372)
    east = LatLon(60.1668, 24.9408)
    rule = ObstacleConstraint()
    route = plan_route(cmap, west, east, 40.0, constraints=[rule])
    section = route.receipt.to_dict()["obstacles"]
    assert section["terrain"]["known"] is True
    assert section["terrain"]["max_rise_m"] > 10.0
    assert "rises" in section["terrain"]["warnings"][0]
    assert section["min_clearance_m"] >= rule.clearance_m
    # at an altitude the rising ground itself reaches into, there is no way east
    with pytest.raises((NoRouteError, InputError)):
        plan_route(cmap, west, east, 15.0, constraints=[rule])


def test_a_dsm_of_elevations_without_dtm_is_refused(helsinki_pbf: Path, tmp_path: Path) -> None:
    grid = Grid.for_bbox(SMALL, 0.5)
    dsm, _, _, _ = _models(tmp_path, grid)
    with pytest.raises(InputError, match="looks like elevations.*--dtm"):
        mapbuild.build_from_file(helsinki_pbf, SMALL, 0.5, layers=[ObstacleSource(dsm=dsm)])


def test_bad_surface_models_get_clear_errors(
    helsinki_pbf: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = str(tmp_path / "m.tif")
    base = ["map", "--osm", str(helsinki_pbf), "--bbox", "60.1665,24.9370,60.1690,24.9410"]
    code, _, err = _run(capsys, *base, "--dsm", str(tmp_path / "none.tif"), "--out", out)
    assert code == 2 and "DSM" in err and "no such file" in err
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"not a tiff at all" * 10)
    code, _, err = _run(capsys, *base, "--dsm", str(junk), "--out", out)
    assert code == 2 and "cannot read DSM" in err and "Traceback" not in err
    far = _write_tif(
        tmp_path / "far.tif",
        np.full((10, 10), 5.0),
        "EPSG:3067",
        Affine(1, 0, 300000, 0, -1, 7000000),
    )
    code, _, err = _run(capsys, *base, "--dsm", str(far), "--out", out)
    assert code == 2 and "no data on this map" in err
    code, _, err = _run(capsys, *base, "--dtm", str(far), "--out", out)
    assert code == 2 and "DTM far.tif covers 0.0 % of the map" in err
    code, _, err = _run(capsys, *base, "--building-height-default", "-1", "--out", out)
    assert code == 2 and "--building-height-default must be" in err


# ---------------------------------------------------------------------------- CLI, check, PNG


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_map_plan_check_and_png(
    helsinki_pbf: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    m = tmp_path / "m.tif"
    box = "60.1660,24.9350,60.1700,24.9430"
    code, _, err = _run(capsys, "map", "--osm", str(helsinki_pbf), "--bbox", box, "--gsd", "1",
                        "--building-height-default", "20", "--out", str(m))  # fmt: skip
    assert code == 0, err
    loaded = mapfile.load(m)
    assert loaded.layers["obstacles"].meta["default_building_m"] == 20.0
    assert mapfile.layers_path(m).is_file()
    west, east = f"{TORNI.lat},{TORNI.lon - 0.0012}", f"{TORNI.lat},{TORNI.lon + 0.0012}"
    plan = tmp_path / "r.plan"
    png = tmp_path / "r.png"
    code, out, err = _run(capsys, "plan", "--map", str(m), "--start", west, "--goal", east,
                          "--altitude", "50", "--lateral-m", "8", "--out", str(plan),
                          "--out", str(png))  # fmt: skip
    assert code == 0, err
    receipt = json.loads(out)
    assert receipt["obstacles"]["lateral_m"] == 8.0
    assert receipt["obstacles"]["min_clearance_m"] >= 10.0
    # the PNG shades the tower purple
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB"))
    assert (np.abs(img.astype(int) - preview.OBSTACLE_PURPLE).sum(axis=2) < 60).any()
    # the planned mission keeps the clearance; at 15 m its legs over roofs break it
    code, out, err = _run(capsys, "check", "--map", str(m), "--mission", str(plan))
    assert code == 0, err
    report = json.loads(out)
    assert report["obstacles"]["known"] is True and report["obstacles"]["breaking"] == []
    doc = json.loads(plan.read_text())
    for item in doc["mission"]["items"]:
        if "params" in item and item.get("frame") == 3:
            item["params"][6] = 15
    low = tmp_path / "low.plan"
    low.write_text(json.dumps(doc))
    code, out, err = _run(capsys, "check", "--map", str(m), "--mission", str(low))
    report = json.loads(out)
    assert report["obstacles"]["breaking"], (code, err, report["obstacles"])
    assert any("clearance is required" in v for v in report["violations"])


def test_png_without_obstacles_is_unshaded(helsinki: ClassMap) -> None:
    bare = ClassMap(helsinki.classes, helsinki.grid, helsinki.weights, helsinki.meta)
    route = plan_route(bare, DEMO_START, DEMO_GOAL, 50.0, constraints=[ObstacleConstraint()])
    assert preview.obstacle_envelope(bare, route.mission) is None
    assert "obstacles: the map has no heights" in summary_lines(route.mission)[-1]
    route = plan_route(helsinki, DEMO_START, DEMO_GOAL, 45.0, constraints=[ObstacleConstraint()])
    env = preview.obstacle_envelope(helsinki, route.mission)
    low = route.receipt.to_dict()["obstacles"]["min_clearance_m"]
    assert summary_lines(route.mission)[-1].startswith(f"obstacles: at least {low:.0f} m above")
    assert env is not None and env[helsinki.grid.pixel_of(TORNI)]
    flight = Flight(DEMO_START, DEMO_GOAL, 45.0, 8.0, datetime(2026, 1, 1, tzinfo=UTC))
    assert np.array_equal(env, ObstacleConstraint().envelope(helsinki, flight))
