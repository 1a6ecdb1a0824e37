"""Obstacles on tiled maps: the baked envelope holds every flight's own obstacle rule it
accepts, flights it cannot hold are refused by name, and the exact city-wide search keeps
the baked pixels impassable (against scipy's Dijkstra)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_citywide import _scipy_cost

from saferoute import cityroute, citywide, obstacles, tiledrules, tiles
from saferoute.classes import Weights
from saferoute.errors import InputError
from saferoute.geo import Grid, LatLon
from saferoute.mapfile import ClassMap, Layer
from saferoute.synthetic import city_classes


def _with_obstacles(seed: int, h: int = 160, w: int = 200, gsd: float = 1.0) -> ClassMap:
    rng = np.random.default_rng(seed)
    heights = np.zeros((h, w), dtype=np.float32)
    for _ in range(25):  # buildings of random heights, some poles
        r, c = int(rng.integers(0, h - 12)), int(rng.integers(0, w - 12))
        dr, dc = int(rng.integers(1, 12)), int(rng.integers(1, 12))
        heights[r : r + dr, c : c + dc] = float(rng.choice([4.0, 15.0, 30.0, 80.0]))
    grid = Grid('LOCAL_CS["test"]', 1000.0, 2000.0, gsd, w, h)
    classes = city_classes(h, w, seed=seed).astype(np.uint8)
    return ClassMap(classes, grid, Weights(), {}, {"obstacles": Layer(heights, "m")})


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("gsd", [0.5, 1.0, 2.0])
def test_the_baked_envelope_holds_every_flight_it_accepts(seed: int, gsd: float) -> None:
    cmap = _with_obstacles(seed, gsd=gsd)
    baked = tiledrules.bake_obstacles(cmap, 6.0)
    assert baked.layers == {} and baked.meta[tiledrules.META_KEY]["lateral_m"] == 6.0
    blocked = baked.classes == tiledrules.BLOCKED
    assert np.array_equal(baked.classes[~blocked], cmap.classes[~blocked]), "the rest kept"
    for altitude, clearance, lateral in ((10, 10, 6), (20, 5, 0), (50, 10, 5), (120, 0, 3)):
        tiledrules.check_flight(baked.meta, altitude, clearance, lateral)  # accepted
        env = obstacles.ObstacleConstraint(clearance, lateral).envelope_at(cmap, altitude, None)
        assert env is not None
        assert not np.any(env & ~blocked), (altitude, clearance, lateral)


def test_flights_the_baked_envelope_cannot_hold_are_refused_by_name() -> None:
    baked = tiledrules.bake_obstacles(_with_obstacles(4), 5.0)
    with pytest.raises(InputError, match="lateral_m 8 m is over the 5 m"):
        tiledrules.check_flight(baked.meta, 50, 10, 8)
    with pytest.raises(InputError, match="altitude_m 5 m is below clearance_m 10 m"):
        tiledrules.check_flight(baked.meta, 5, 10, 5)
    section = tiledrules.check_flight(baked.meta, 50, 10, 5)
    assert section["known"] is True and section["blocked_px"] > 0
    bare = ClassMap(baked.classes, baked.grid, baked.weights, {})
    assert tiledrules.check_flight(tiledrules.bake_obstacles(bare, 5).meta, 50, 10, 5) == {
        "known": False,
        "note": "the map has no obstacle layer: obstacles not known",
    }
    hilly = _with_obstacles(5)
    hilly.layers["terrain"] = Layer(np.zeros(hilly.classes.shape, dtype=np.float32), "m")
    with pytest.raises(InputError, match="terrain layer cannot be tiled"):
        tiledrules.bake_obstacles(hilly, 5)


@pytest.mark.parametrize("seed", [6, 7])
def test_exact_search_on_a_baked_tiled_map_equals_scipy_dijkstra(seed: int) -> None:
    baked = tiledrules.bake_obstacles(_with_obstacles(seed), 3.0)
    index, data = tiles.split(baked, 32)
    tmap = tiles.TiledMap(index, lambda sha, n: data[sha])
    w = baked.weights.lut()[baked.classes]
    ok = np.argwhere(np.isfinite(w))
    s, g = tuple(int(x) for x in ok[0]), tuple(int(x) for x in ok[-1])
    ref = _scipy_cost(w, s, g, baked.grid.gsd_m)
    assert np.isfinite(ref), "these seeds' ends are connected: the test compares a route"
    route = citywide.plan_city(tmap, s, g, "exact")
    assert route.cost == pytest.approx(ref, rel=1e-9)
    assert not np.any(baked.classes[route.path[:, 0], route.path[:, 1]] == tiledrules.BLOCKED)
    lut = tiledrules.measure_lut(baked.weights)
    assert lut[tiledrules.BLOCKED] == max(baked.weights.by_code().values())


def test_an_overview_is_every_step_th_pixel_read_tile_by_tile() -> None:
    grid = Grid('LOCAL_CS["t"]', 10.0, 20.0, 1.0, 230, 150)
    cmap = ClassMap(city_classes(150, 230, seed=8).astype(np.uint8), grid)
    index, data = tiles.split(cmap, 32)
    tmap = tiles.TiledMap(index, lambda sha, n: data[sha])
    whole, step = tmap.overview(0, 150, 0, 230, 10**6)
    assert step == 1 and np.array_equal(whole.classes, cmap.classes)
    part, step = tmap.overview(20, 140, 30, 200, 2000)
    assert step == 4 and part.classes.size <= 2000
    assert np.array_equal(part.classes, cmap.classes[20:140:4, 30:200:4])
    assert part.grid.gsd_m == 4.0 and part.grid.x0 == 40.0 and part.grid.y0 == 0.0


def test_cli_tiles_a_map_with_obstacles_baked_in_and_keeps_them_when_planning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from saferoute import cli, mapfile
    from saferoute.geo import BBox

    grid = Grid.for_bbox(BBox(60.160, 24.920, 60.166, 24.935), 2.0)
    heights = np.zeros(grid.shape, dtype=np.float32)
    heights[:, grid.width // 2 : grid.width // 2 + 3] = 20.0  # a wall across, gap at the top
    heights[:40, grid.width // 2 : grid.width // 2 + 3] = 0.0
    cmap = ClassMap(
        city_classes(grid.height, grid.width, seed=2, block_px=40),
        grid,
        layers={"obstacles": Layer(heights, "m")},
    )
    mapfile.save(cmap, tmp_path / "m.tif")
    argv = ["tile", "--map", str(tmp_path / "m.tif"), "--out", str(tmp_path / "t")]
    assert cli.main([*argv, "--tile-px", "64", "--lateral-m", "4"]) == 0
    told = json.loads(capsys.readouterr().out)
    assert told["obstacles_baked"]["lateral_m"] == 4.0
    tmap = tiles.open_dir(tmp_path / "t")
    assert np.all(tmap.to_classmap().classes[60:, grid.width // 2] == tiledrules.BLOCKED)
    ends = ["--start", "60.1605,24.9205", "--goal", "60.1605,24.9345"]
    plan = ["plan", "--map", str(tmp_path / "t"), *ends, "--out", str(tmp_path / "r.geojson")]
    assert cli.main([*plan, "--altitude", "60", "--lateral-m", "4"]) == 0
    receipt = json.loads(capsys.readouterr().out)
    assert receipt["obstacles"]["known"] is True and receipt["planner"]["exact"] is True
    # the route goes round the wall (through the gap), though 60 m would fly over it
    wall_c = grid.width // 2
    done = cityroute.plan(tmap, LatLon(60.1605, 24.9205), LatLon(60.1605, 24.9345), 60.0, 10.0)
    crossing = done.route.path[np.abs(done.route.path[:, 1] - wall_c) <= 1]
    assert len(crossing) and crossing[:, 0].max() < 40
    assert cli.main([*plan, "--lateral-m", "6"]) == 2
    assert "lateral_m 6 m is over the 4 m" in capsys.readouterr().err


def test_baking_by_strips_is_the_whole_maps_envelope(monkeypatch: pytest.MonkeyPatch) -> None:
    cmap = _with_obstacles(9, h=301, w=157, gsd=0.5)
    whole = obstacles.ObstacleConstraint(0.0, 7.0).envelope_at(cmap, 0.0, None)
    assert whole is not None
    monkeypatch.setattr(tiledrules, "STRIP_PX", 157 * 10)  # 10 rows a strip: many seams
    baked = tiledrules.bake_obstacles(cmap, 7.0)
    assert np.array_equal(baked.classes == tiledrules.BLOCKED, whole)
    assert baked.meta[tiledrules.META_KEY]["pixels"] == int(whole.sum())
