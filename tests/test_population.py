"""Population layers (raster by area, OSM estimate), risk weights, and the ground-risk
receipt and constraint: a dense block is found, avoided under --max-igrc, optimally."""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
import rasterio
from pyproj import Transformer
from rasterio.transform import from_origin

from saferoute import cli, mapbuild, mapfile, population, sora
from saferoute.classes import NEUTRAL, Weights
from saferoute.constraints import Flight
from saferoute.errors import DataError, InputError, NoRouteError
from saferoute.geo import BBox, Grid, LatLon
from saferoute.groundrisk import GroundRisk, _block_sum
from saferoute.mapfile import ClassMap
from saferoute.route import plan_route
from tests.test_planner import reference_cost
from tests.tinyosm import TinyOsm, tiny_at

CENTRE = LatLon(60.170, 24.940)
BOX = BBox(60.160, 24.920, 60.180, 24.960)  # about 2.2 km x 2.2 km
NOON = datetime(2026, 6, 3, 9, 0, tzinfo=UTC)  # a Wednesday, 12:00 in Helsinki
BLOCK_PEOPLE = 1_000.0  # per 100 m cell, 2 x 2 cells: 100 000 people/km^2
BACKGROUND = 10.0  # per 100 m cell: 1 000 people/km^2


def _raster(folder: Path, crs: str, wall: bool = False) -> tuple[Path, float]:
    """People per cell around CENTRE in ``crs``: background, and a 2 x 2 cell dense block
    at the centre (or a north-south wall of them). Returns the path and the total."""
    to = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    x, y = to.transform(CENTRE.lon, CENTRE.lat)
    if crs == "EPSG:4326":
        cell_x, cell_y = 100 / (111_320 * math.cos(math.radians(CENTRE.lat))), 100 / 110_574
    else:
        cell_x = cell_y = 100.0
    n = 14  # 1.4 km across: inside the map, so every person lands on it
    rows = 30 if wall else n  # a wall runs beyond the map's north and south edges
    data = np.full((rows, n), BACKGROUND, dtype=np.float32)
    if wall:
        data[:, 6:8] = BLOCK_PEOPLE
    else:
        data[6:8, 6:8] = BLOCK_PEOPLE
    path = folder / f"pop-{crs.replace(':', '')}{'-wall' if wall else ''}.tif"
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=n,
        height=rows,
        count=1,
        dtype="float32",
        crs=crs,
        transform=from_origin(x - 7 * cell_x, y + rows / 2 * cell_y, cell_x, cell_y),
        nodata=-200.0,
    ) as dst:
        dst.write(data, 1)
    return path, float(data.sum(dtype=np.float64))


def _map(gsd_m: float = 4.0) -> ClassMap:
    grid = Grid.for_bbox(BOX, gsd_m)
    return ClassMap(np.full(grid.shape, NEUTRAL, dtype=np.uint8), grid, Weights())


def _with_raster(tmp_path: Path, crs: str = "EPSG:3067", wall: bool = False) -> ClassMap:
    cmap = _map()
    path, _ = _raster(tmp_path, crs, wall)
    cmap.layers.update(population.from_raster(path, cmap.grid))
    return cmap


W_OF_BLOCK = LatLon(60.170, 24.928)
E_OF_BLOCK = LatLon(60.170, 24.952)


@pytest.mark.parametrize("crs", ["EPSG:3067", "EPSG:4326", "ESRI:54009"])
def test_raster_resampling_keeps_the_total(tmp_path: Path, crs: str) -> None:
    cmap = _map()
    path, total = _raster(tmp_path, crs)
    layer = population.from_raster(path, cmap.grid)["population"]
    on_map = float(layer.values.sum(dtype=np.float64)) * cmap.grid.gsd_m**2 / 1e6
    assert abs(on_map - total) <= 0.005 * total, (on_map, total)
    # the block is where it was put: the densest pixel is within 100 m of CENTRE
    rows, cols = np.nonzero(layer.values > 0.5 * layer.values.max())
    col0, row0 = cmap.grid.to_pixel(CENTRE.lat, CENTRE.lon)
    assert math.hypot(cols.mean() - col0, rows.mean() - row0) * 4.0 < 10
    assert len(rows) * 16.0 == pytest.approx(200 * 200, rel=0.05)
    # 100 000 people/km^2 (the 4326 cells are only about 100 m: their true area counts)
    assert float(layer.values.max()) == pytest.approx(BLOCK_PEOPLE / 0.01, rel=0.02)


def test_density_raster_flag(tmp_path: Path) -> None:
    cmap = _map()
    path, _ = _raster(tmp_path, "EPSG:3067")
    layer = population.from_raster(path, cmap.grid, is_density=True)["population"]
    assert float(layer.values.max()) == pytest.approx(BLOCK_PEOPLE, rel=1e-3)  # as given


def test_bad_rasters_are_named(tmp_path: Path) -> None:
    cmap = _map()
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"not a raster")
    with pytest.raises(DataError, match="junk.tif"):
        population.from_raster(junk, cmap.grid)
    far = _map()
    far_box = Grid.for_bbox(BBox(10.0, 10.0, 10.01, 10.01), 4.0)
    path, _ = _raster(tmp_path, "EPSG:4326")
    with pytest.raises(DataError, match="does not cover the map"):
        population.from_raster(path, far_box)
    del far


def test_receipt_finds_the_block_and_max_igrc_routes_around_it(tmp_path: Path) -> None:
    cmap = _with_raster(tmp_path)
    plain = GroundRisk()
    straight = plan_route(cmap, W_OF_BLOCK, E_OF_BLOCK, constraints=[plain], departure=NOON)
    gr = straight.receipt.sections["ground_risk"]
    assert gr["igrc"] >= 6 and gr["max_density_per_km2"] >= 25_000
    at = LatLon(gr["at"]["lat"], gr["at"]["lon"])
    col, row = cmap.grid.to_pixel(at.lat, at.lon)
    col0, row0 = cmap.grid.to_pixel(CENTRE.lat, CENTRE.lon)
    assert math.hypot(col - col0, row - row0) * cmap.grid.gsd_m <= 200
    assert gr["population"]["source"].startswith("pop-")
    # the 1.4 km raster covers (1.4 / 2.2)^2 of the map, and the receipt says so
    assert gr["population"]["map_share_covered"] == pytest.approx(0.40, abs=0.03)
    assert "counts as nobody" in gr["population"]["note"]
    assert (
        gr["adjacent_area"]["map_covers_share"] < 1.0
        and "not assessed" in (gr["adjacent_area"]["note"])
    )
    assert gr["best_hour"]["igrc"] == gr["igrc"]  # a raster has no time of day

    capped = GroundRisk(max_igrc=5)
    route = plan_route(cmap, W_OF_BLOCK, E_OF_BLOCK, constraints=[capped], departure=NOON)
    section = route.receipt.sections["ground_risk"]
    assert section["igrc"] <= 5 and section["max_igrc"] == 5
    assert route.receipt.route.length_m > straight.receipt.route.length_m
    # optimal on the weights the planner ran on (an independent Dijkstra)
    flight = Flight(W_OF_BLOCK, E_OF_BLOCK, 50.0, 8.0, NOON)
    w = capped.apply(cmap, cmap.weight_array(), flight)
    assert np.isinf(w).any()
    s = cmap.grid.pixel_of(W_OF_BLOCK)
    g = cmap.grid.pixel_of(E_OF_BLOCK)
    ref = reference_cost(w, s, g, cmap.grid.gsd_m)
    assert route.receipt.optimal_path_cost == pytest.approx(ref, rel=1e-9)
    # no pixel of the path is impassable
    assert np.isfinite(w[tuple(route.pixel_path.T)]).all()


def test_no_route_names_the_densest_unavoidable_place(tmp_path: Path) -> None:
    cmap = _with_raster(tmp_path, wall=True)
    with pytest.raises(NoRouteError, match=r"least dense route needs iGRC (6|7).*cell at 60\."):
        plan_route(
            cmap, W_OF_BLOCK, E_OF_BLOCK, constraints=[GroundRisk(max_igrc=5)], departure=NOON
        )
    with pytest.raises(InputError, match="the start is where the route may not fly"):
        plan_route(cmap, CENTRE, E_OF_BLOCK, constraints=[GroundRisk(max_igrc=5)], departure=NOON)


def test_osm_estimate_on_a_building_by_hand(tiny_osm: TinyOsm) -> None:
    cmap = mapbuild.build_from_file(tiny_osm.xml, gsd_m=0.5, population=True)
    visitors = cmap.layers["population_visitors"].values
    col, row = cmap.grid.to_pixel(*_latlon(tiny_at(55, 45)))
    # building=kiosk: retail, 2 levels by default, 300 ft^2 per person
    want = 2 / (300 * population.FT2) * 1e6
    assert float(visitors[int(row), int(col)]) == pytest.approx(want, rel=1e-5)
    # the multipolygon building=yes: half homes half offices, not in its courtyard (the hole)
    res = cmap.layers["population_residents"].values
    col, row = cmap.grid.to_pixel(*_latlon(tiny_at(30, 250)))
    assert float(res[int(row), int(col)]) == pytest.approx(0.5 * 2 / (40.3 / 0.8) * 1e6, rel=1e-5)
    col, row = cmap.grid.to_pixel(*_latlon(tiny_at(50, 230)))
    assert float(res[int(row), int(col)]) == 0.0
    # the underground building and the tunnel hold nobody; the residential street has people
    street = cmap.layers["population_street"].values
    col, row = cmap.grid.to_pixel(*_latlon(tiny_at(150, 50)))
    assert float(street[int(row), int(col)]) == 0.0
    col, row = cmap.grid.to_pixel(*_latlon(tiny_at(100, 100)))
    assert float(street[int(row), int(col)]) == pytest.approx(5_000.0)


def _latlon(p: LatLon) -> tuple[float, float]:
    return p.lat, p.lon


@pytest.mark.parametrize("sample", ["helsinki", "karhula"])
def test_osm_estimate_on_the_samples(sample: str, request: pytest.FixtureRequest) -> None:
    path = request.getfixturevalue(f"{sample}_pbf")
    cmap = mapbuild.build_from_file(path, gsd_m=2.0, population=True)
    assert population.has_population(cmap)
    night = datetime(2026, 6, 3, 0, 0, tzinfo=UTC)  # 03:00 local
    total = {
        h: float(population.density(cmap, t).sum()) * 4.0 / 1e6
        for h, t in (("03", night), ("12", NOON))
    }
    assert 1_000 < total["03"] < total["12"] < 500_000
    res_night = float(cmap.layers["population_residents"].values.sum()) * 0.95 * 4 / 1e6
    assert res_night / total["03"] > 0.8  # at night almost everyone is at home
    for layer in cmap.layers.values():
        assert layer.unit == "people/km2" and float(layer.values.min()) >= 0.0
        assert layer.meta["timezone"] == "Europe/Helsinki"
    # the layers are stored with the map and hashed with it
    blob = mapfile.to_bytes(cmap)
    back = mapfile.from_bytes(blob)
    assert np.array_equal(
        back.layers["population_workers"].values, cmap.layers["population_workers"].values
    )


def test_risk_models(tmp_path: Path) -> None:
    cmap = _with_raster(tmp_path)
    classes = population.risk_weights(cmap, "classes", NOON)
    people = population.risk_weights(cmap, "people", NOON, smooth_m=50.0)
    blend = population.risk_weights(cmap, "blend", NOON)
    assert np.array_equal(classes, cmap.weight_array())
    assert float(people.min()) > 0  # empty ground still costs its length
    r, c = cmap.grid.pixel_of(CENTRE)
    assert people[r, c] == pytest.approx(100_000 / 1e6 * 1.6 * 1000, rel=0.05)
    assert blend[r, c] == pytest.approx(20 * (1 + 100_000 / 5_000), rel=1e-3)
    with pytest.raises(InputError, match="classes, people, blend"):
        population.risk_weights(cmap, "nope", NOON)  # type: ignore[arg-type]
    route = plan_route(
        cmap, W_OF_BLOCK, E_OF_BLOCK, weights=people, constraints=[GroundRisk()], departure=NOON
    )
    assert route.receipt.sections["ground_risk"]["igrc"] <= 5  # least people: around it


def test_hour_changes_the_osm_estimate_igrc(helsinki_pbf: Path) -> None:
    cmap = mapbuild.build_from_file(helsinki_pbf, gsd_m=2.0, population=True)
    s, g = LatLon(60.16620, 24.93780), LatLon(60.17720, 24.95150)
    route = plan_route(cmap, s, g, constraints=[GroundRisk()], departure=NOON)
    gr = route.receipt.sections["ground_risk"]
    assert len(gr["igrc_by_hour"]) == 24
    assert gr["best_hour"]["igrc"] == min(gr["igrc_by_hour"]) <= gr["igrc"]
    assert gr["igrc_by_hour"][3] < gr["igrc_by_hour"][12]


def test_cli_map_plan_check_with_a_raster(tiny_osm: TinyOsm, tmp_path: Path) -> None:
    # a raster around the tiny dataset in ETRS-TM35FIN, people per 100 m cell
    to = Transformer.from_crs("EPSG:4326", "EPSG:3067", always_xy=True)
    sw = tiny_at(0, 0)
    x, y = to.transform(sw.lon, sw.lat)
    data = np.full((5, 5), 1.0, dtype=np.float32)
    data[1:4, 2] = 600.0  # a dense north-south strip through the middle
    raster = tmp_path / "pop.tif"
    with rasterio.open(
        raster, "w", driver="GTiff", width=5, height=5, count=1, dtype="float32",
        crs="EPSG:3067", transform=from_origin(x - 100, y + 400, 100, 100),
    ) as dst:  # fmt: skip
        dst.write(data, 1)
    out = tmp_path / "m.tif"
    assert cli.main(["map", "--osm", str(tiny_osm.xml), "--population", str(raster),
                     "--out", str(out)]) == 0  # fmt: skip
    assert "population" in mapfile.load(out).layers
    a, b = tiny_at(20, 150), tiny_at(280, 150)
    plan = ["plan", "--map", str(out), "--start", f"{a.lat},{a.lon}", "--goal",
            f"{b.lat},{b.lon}", "--departure", "2026-06-03T09:00:00Z", "--altitude", "10",
            "--assessment-cell", "20", "--fence-buffer", "5",
            "--out", str(tmp_path / "r.plan")]  # fmt: skip
    assert cli.main([*plan, "--max-igrc", "3"]) == 2  # the strip cannot be avoided
    assert cli.main(plan) == 0
    report = tmp_path / "check.json"
    assert cli.main(["check", "--map", str(out), "--mission", str(tmp_path / "r.plan"),
                     "--departure", "2026-06-03T09:00:00Z", "--assessment-cell", "20",
                     "--out", str(report)]) == 0  # fmt: skip
    gr = json.loads(report.read_text())["ground_risk"]
    assert gr["igrc"] == sora.igrc(gr["max_density_per_km2"], sora.Uas())
    assert gr["max_density_per_km2"] > 10_000  # the strip: 600 people per 100 m cell


def test_cli_refuses_risk_options_on_a_map_without_population(
    tmp_path: Path, tiny_osm: TinyOsm
) -> None:
    cmap = mapbuild.build_from_file(tiny_osm.xml)
    mapfile.save(cmap, tmp_path / "bare.tif")
    a, b = tiny_at(20, 150), tiny_at(280, 150)
    code = cli.main(["plan", "--map", str(tmp_path / "bare.tif"), "--start", f"{a.lat},{a.lon}",
                     "--goal", f"{b.lat},{b.lon}", "--risk", "people",
                     "--out", str(tmp_path / "r.geojson")])  # fmt: skip
    assert code == 2


def test_profiles_and_local_day(tmp_path: Path) -> None:
    for comp, days in population.PROFILES.items():
        for day, hours in days.items():
            assert len(hours) == 24 and all(0 <= v <= 1 for v in hours), (comp, day)
    cmap = _map()
    cmap.layers.update(
        {
            population.layer_name(c): mapfile.Layer(
                np.ones(cmap.grid.shape, np.float32), "people/km2", {"timezone": "Europe/Helsinki"}
            )
            for c in population.COMPONENTS
        }
    )
    # Saturday 22:30 UTC is Sunday 01:30 in Helsinki (UTC+3 in June)
    f = population.factors(cmap, datetime(2026, 6, 6, 22, 30, tzinfo=UTC))
    assert f == {c: population.PROFILES[c]["sunday"][1] for c in population.COMPONENTS}


def test_huge_raster_window_refused(tmp_path: Path) -> None:
    cmap = _map()
    to = Transformer.from_crs("EPSG:4326", "EPSG:3067", always_xy=True)
    x, y = to.transform(CENTRE.lon, CENTRE.lat)
    path = tmp_path / "fine.tif"
    with rasterio.open(
        path, "w", driver="GTiff", width=60_000, height=60_000, count=1, dtype="uint8",
        crs="EPSG:3067", transform=from_origin(x - 3000, y + 3000, 0.1, 0.1), tiled=True,
        sparse_ok=True,
    ) as dst:  # fmt: skip
        del dst  # nothing written: a sparse file of 3.6 billion cells
    with pytest.raises(DataError, match="more than 25,000,000"):
        population.from_raster(path, cmap.grid)


def test_no_route_planned_under_max_igrc_breaks_it(tmp_path: Path) -> None:
    cmap = _with_raster(tmp_path)
    rng = np.random.default_rng(7)
    south, west, north, east = 60.163, 24.925, 60.177, 24.955
    planned = 0
    for _ in range(6):
        a = LatLon(float(rng.uniform(south, north)), float(rng.uniform(west, east)))
        b = LatLon(float(rng.uniform(south, north)), float(rng.uniform(west, east)))
        try:
            route = plan_route(cmap, a, b, constraints=[GroundRisk(max_igrc=5)], departure=NOON)
        except (InputError, NoRouteError) as exc:
            assert "iGRC" in str(exc)
            continue
        planned += 1
        section = route.receipt.sections["ground_risk"]
        assert section["igrc"] <= 5, (a, b, section)
    assert planned >= 3


@pytest.mark.parametrize("seed", range(8))
def test_block_sums_are_those_of_a_padded_copy_bit_for_bit(seed: int) -> None:
    """The assessment grid's sums, a row of blocks at a time: the numbers of the whole map's
    padded float64 copy, exactly (the receipts of earlier versions stay the same)."""
    rng = np.random.default_rng(seed)
    h, w, k = int(rng.integers(1, 700)), int(rng.integers(1, 700)), int(rng.integers(1, 260))
    layer = (rng.random((h, w)) * rng.choice([1.0, 3e4])).astype(np.float32)
    mapped = rng.random((h, w)) < 0.9
    for a in (layer, mapped):
        bh, bw = -(-h // k), -(-w // k)
        padded = np.zeros((bh * k, bw * k))
        padded[:h, :w] = a.astype(np.float64)
        assert np.array_equal(_block_sum(a, k), padded.reshape(bh, k, bw, k).sum(axis=(1, 3)))
