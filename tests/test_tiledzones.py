"""UAS zones on tiled maps: the overlay gives the single-file rule's weights pixel for pixel,
no route enters a blocking zone, the exact route is the single-file planner's optimum under
the same zones (and scipy's), an authorised zone is passable, a start in a blocking zone is
refused naming it, and the receipt has the single-file ``zones`` section."""

from __future__ import annotations

import contextlib
import json
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
import shapely
from test_citywide import _scipy_cost
from test_zones import circle, ed269, square, volume269, zone269

from saferoute import cityroute, citywide, planner, tiles
from saferoute.classes import Weights
from saferoute.constraints import Flight
from saferoute.errors import InputError, NoRouteError
from saferoute.geo import BBox, Grid, LatLon
from saferoute.mapfile import ClassMap
from saferoute.synthetic import city_classes
from saferoute.tiledzones import ZoneOverlay
from saferoute.zones import Zone, ZoneConstraint
from saferoute.zones.constraint import to_crs
from saferoute.zones.model import RESTRICTIONS, Volume

DEPARTURE = datetime(2026, 6, 1, 9, 0, tzinfo=UTC)
BOX = BBox(60.1650, 24.9360, 60.1672, 24.9400)  # ~220 m x 245 m


def _map(seed: int, gsd: float = 1.0) -> ClassMap:
    grid = Grid.for_bbox(BOX, gsd)
    classes = city_classes(grid.height, grid.width, seed=seed).astype(np.uint8)
    return ClassMap(classes, grid, Weights(), {})


def _zone(grid: Grid, ident: str, restriction: str, shape_m: shapely.Geometry) -> Zone:
    shape = to_crs(shape_m, grid.crs, inverse=True)
    return Zone(ident, f"zone {ident}", restriction, (Volume(shape, 0.0, 120.0),))  # type: ignore[arg-type]


def _box_m(grid: Grid, r0: float, c0: float, r1: float, c1: float) -> shapely.Geometry:
    """A rectangle of pixel rows ``r0:r1``, columns ``c0:c1`` in the map's CRS."""
    g = grid.gsd_m
    return shapely.box(grid.x0 + c0 * g, grid.y0 - r1 * g, grid.x0 + c1 * g, grid.y0 - r0 * g)


def _random_zones(grid: Grid, rng: np.random.Generator, n: int) -> tuple[list[Zone], set[str]]:
    H, W = grid.shape
    found, authorised = [], set()
    for i in range(n):
        r, c = float(rng.uniform(0, H)), float(rng.uniform(0, W))
        size = float(rng.uniform(6, 40))
        if rng.random() < 0.5:
            shape = _box_m(grid, r, c, r + size, c + float(rng.uniform(6, 40)))
        else:
            x, y = grid.pixel_to_xy(np.array([c]), np.array([r]))
            shape = shapely.Point(float(x[0]), float(y[0])).buffer(size * grid.gsd_m / 2)
        restriction = RESTRICTIONS[int(rng.integers(0, len(RESTRICTIONS)))]
        found.append(_zone(grid, f"Z{i}", restriction, shape))
        if restriction == "REQ_AUTHORISATION" and rng.random() < 0.5:
            authorised.add(f"Z{i}")
    return found, authorised


def _tiled(cmap: ClassMap, tile_px: int = 32) -> tiles.TiledMap:
    index, data = tiles.split(cmap, tile_px)
    return tiles.TiledMap(index, lambda sha, n: data[sha])


def _flight(cmap: ClassMap, s: tuple[int, int], g: tuple[int, int]) -> Flight:
    grid = cmap.grid
    lat, lon = grid.to_latlon(np.array([s[1], g[1]], float), np.array([s[0], g[0]], float))
    return Flight(
        LatLon(float(lat[0]), float(lon[0])),
        LatLon(float(lat[1]), float(lon[1])),
        50.0,
        10.0,
        DEPARTURE,
    )


def _overlaid(tmap: tiles.TiledMap, overlay: ZoneOverlay) -> np.ndarray:
    """The whole map's weights under the overlay, read tile by tile as the search reads."""
    H, W = tmap.shape
    codes = citywide.window(tmap, 0, H, 0, W, overlay)
    return citywide.search_lut(tmap, overlay)[codes]


@pytest.mark.parametrize("seed", range(10))
def test_no_tiled_route_enters_a_blocking_zone_and_exact_is_the_single_file_optimum(
    seed: int,
) -> None:
    rng = np.random.default_rng(seed)
    cmap = _map(seed, gsd=float(rng.choice([0.7, 1.0, 1.5])))
    zones, authorised = _random_zones(cmap.grid, rng, 8)
    rule = ZoneConstraint(
        tuple(zones),
        frozenset(authorised),
        margin_m=float(rng.uniform(0, 8)),
        conditional_factor=3.0,
    )
    tmap = _tiled(cmap, int(rng.choice([16, 32, 64])))
    base = cmap.weight_array()
    ok = np.argwhere(np.isfinite(base))
    s = tuple(int(x) for x in ok[int(rng.integers(0, len(ok) // 10))])
    g = tuple(int(x) for x in ok[-1 - int(rng.integers(0, len(ok) // 10))])
    flight = _flight(cmap, s, g)
    single = rule.apply(cmap, base, flight)  # the single-file rule on the untiled map
    overlay = ZoneOverlay.of(rule, cmap.grid, flight)
    assert np.array_equal(_overlaid(tmap, overlay), single), "the same weights, pixel for pixel"
    blocked = np.isinf(single) & np.isfinite(base)
    if not (np.isfinite(single[s]) and np.isfinite(single[g])):
        assert overlay.reason(s if np.isinf(single[s]) else g) is not None
        with pytest.raises(InputError, match="impassable"):
            citywide.plan_city(tmap, s, g, "exact", cell_px=8, overlay=overlay)
        return
    ref = _scipy_cost(single, s, g, cmap.grid.gsd_m)
    if not np.isfinite(ref):
        with pytest.raises(NoRouteError):
            citywide.plan_city(tmap, s, g, "exact", cell_px=8, overlay=overlay)
        return
    assert blocked.any(), "the seeds give zones that block something"
    exact = citywide.plan_city(tmap, s, g, "exact", cell_px=8, overlay=overlay)
    assert exact.cost == pytest.approx(ref, rel=1e-9)
    assert exact.cost == pytest.approx(planner.plan(single, s, g, cmap.grid.gsd_m).cost, rel=1e-9)
    routes = [exact]
    with contextlib.suppress(NoRouteError):  # metro may miss a route; it never enters a zone
        routes.append(citywide.plan_city(tmap, s, g, "metro", cell_px=8, overlay=overlay))
    for route in routes:
        assert not blocked[route.path[:, 0], route.path[:, 1]].any(), route.mode
        assert np.isfinite(single[route.path[:, 0], route.path[:, 1]]).all()


def _wall_map() -> tuple[ClassMap, tuple[int, int], tuple[int, int]]:
    """A uniform map, start on the left, goal on the right."""
    grid = Grid.for_bbox(BOX, 1.0)
    classes = np.full(grid.shape, 1, dtype=np.uint8)
    H, W = grid.shape
    return ClassMap(classes, grid, Weights(), {}), (H // 2, 10), (H // 2, W - 10)


def test_an_authorised_zone_is_passable_and_an_unauthorised_one_is_not() -> None:
    cmap, s, g = _wall_map()
    H, W = cmap.grid.shape
    zone = _zone(cmap.grid, "AIRPORT", "REQ_AUTHORISATION", _box_m(cmap.grid, 20, 100, H - 20, 130))
    tmap = _tiled(cmap)
    flight = _flight(cmap, s, g)
    free = citywide.plan_city(tmap, s, g, "exact")
    held = ZoneOverlay.of(ZoneConstraint((zone,), frozenset({"AIRPORT"})), cmap.grid, flight)
    through = citywide.plan_city(tmap, s, g, "exact", overlay=held)
    assert through.cost == pytest.approx(free.cost, rel=1e-12)
    refused = ZoneOverlay.of(ZoneConstraint((zone,)), cmap.grid, flight)
    around = citywide.plan_city(tmap, s, g, "exact", overlay=refused)
    assert around.cost > free.cost * 1.05
    single = refused.rule.apply(cmap, cmap.weight_array(), flight)
    assert np.isinf(single[s[0], 100:130]).all(), "the zone is across the straight line"
    assert np.isfinite(single[around.path[:, 0], around.path[:, 1]]).all()
    metro = citywide.plan_city(tmap, s, g, "metro", overlay=refused)
    assert metro.cost >= around.cost
    assert np.isfinite(single[metro.path[:, 0], metro.path[:, 1]]).all()


def test_a_thin_zone_the_coarse_route_crosses_is_gone_round_in_metro_too() -> None:
    cmap, s, g = _wall_map()
    H, W = cmap.grid.shape
    # 3 px wide, margin 0: every coarse cell it crosses keeps passable pixels
    wall = _zone(cmap.grid, "WALL", "PROHIBITED", _box_m(cmap.grid, 10, 120.2, H - 10, 122.8))
    tmap = _tiled(cmap)
    overlay = ZoneOverlay.of(ZoneConstraint((wall,), margin_m=0.0), cmap.grid, _flight(cmap, s, g))
    single = ZoneConstraint((wall,), margin_m=0.0).apply(cmap, cmap.weight_array(), overlay.flight)
    for mode in citywide.MODES:
        route = citywide.plan_city(tmap, s, g, mode, overlay=overlay)  # type: ignore[arg-type]
        assert np.isfinite(single[route.path[:, 0], route.path[:, 1]]).all(), mode


def test_a_start_inside_a_blocking_zone_is_refused_naming_it_and_the_receipt_lists_zones() -> None:
    cmap, s, g = _wall_map()
    H, W = cmap.grid.shape
    tmap = _tiled(cmap)
    no_fly = _zone(cmap.grid, "PRISON", "PROHIBITED", _box_m(cmap.grid, s[0] - 5, 5, s[0] + 5, 20))
    park = _zone(cmap.grid, "PARK", "CONDITIONAL", _box_m(cmap.grid, 0, 60, H, 90))
    flight = _flight(cmap, s, g)
    with pytest.raises(InputError, match="the start is where the route may not fly: .*PRISON"):
        cityroute.plan(
            tmap,
            flight.start,
            flight.goal,
            50,
            10,
            departure=DEPARTURE,
            zones=ZoneConstraint((no_fly, park)),
        )
    rule = ZoneConstraint((park,), conditional_factor=4.0)
    done = cityroute.plan(tmap, flight.start, flight.goal, 50, 10, departure=DEPARTURE, zones=rule)
    section = done.receipt.to_dict()["zones"]
    assert section["applied"] == 1 and section["blocking"] == 0
    assert section["conditional_factor"] == 4.0
    assert [z["id"] for z in section["zones"]] == ["PARK"]
    assert section["zones"][0]["metres_inside"] > 25  # a 30 m wide band across the map
    ref = planner.plan(rule.apply(cmap, cmap.weight_array(), flight), s, g, cmap.grid.gsd_m)
    assert done.route.cost == pytest.approx(ref.cost, rel=1e-9)


def test_cli_plans_with_zones_on_a_tiled_map_as_on_the_single_file_map(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from saferoute import cli, mapfile

    grid = Grid.for_bbox(BBox(60.160, 24.920, 60.166, 24.935), 2.0)
    cmap = ClassMap(city_classes(grid.height, grid.width, seed=2, block_px=40), grid)
    mapfile.save(cmap, tmp_path / "m.tif")
    assert cli.main(["tile", "--map", str(tmp_path / "m.tif"), "--out", str(tmp_path / "t")]) == 0
    doc = ed269(
        zone269("P1", "PROHIBITED", [volume269(circle(60.1630, 24.9275, 80))]),
        zone269("C1", "CONDITIONAL", [volume269(square(60.1612, 24.9230, 60))]),
    )
    (tmp_path / "z.json").write_text(json.dumps(doc))
    ends = ["--start", "60.1605,24.9205", "--goal", "60.1655,24.9345"]
    rules = ["--zones", str(tmp_path / "z.json"), "--departure", DEPARTURE.isoformat()]
    receipts = {}
    for name, where in (("tiled", "t"), ("single", "m.tif")):
        capsys.readouterr()
        out = tmp_path / f"{name}.geojson"
        argv = ["plan", "--map", str(tmp_path / where), *ends, *rules, "--out", str(out)]
        assert cli.main(argv) == 0
        receipts[name] = json.loads(capsys.readouterr().out)
        drawn = [
            f for f in json.loads(out.read_text())["features"] if "restriction" in f["properties"]
        ]
        assert {f["properties"]["id"] for f in drawn} == {"P1", "C1"}, name
    tiled, single = receipts["tiled"], receipts["single"]
    assert tiled["optimal_path_cost"] == pytest.approx(single["optimal_path_cost"], rel=1e-9)
    assert tiled["zones"]["blocking"] == single["zones"]["blocking"] == 1
    assert [z["id"] for z in tiled["zones"]["zones"]] == [z["id"] for z in single["zones"]["zones"]]
    assert "P1" in [z["id"] for z in tiled["zones"]["zones"]], "the route goes round P1"
