"""City-wide maps: tiles round trip, the exact mode against scipy's Dijkstra, metro's gap."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from saferoute import citywide, tiles
from saferoute.classes import DANGER, NEUTRAL, SAFE, Weights
from saferoute.errors import DataError, InputError, NoRouteError
from saferoute.geo import Grid
from saferoute.mapfile import ClassMap
from saferoute.planner import path_cost
from saferoute.synthetic import city_classes

GRID_WKT = 'LOCAL_CS["test"]'


def _cmap(classes: np.ndarray, weights: Weights | None = None) -> ClassMap:
    h, w = classes.shape
    grid = Grid(GRID_WKT, 1000.0, 2000.0, 1.0, w, h)
    return ClassMap(classes.astype(np.uint8), grid, weights or Weights(), {"src": "test"})


def _scipy_cost(w: np.ndarray, s: tuple[int, int], g: tuple[int, int], gsd: float) -> float:
    """Independent Dijkstra: the 8-connected graph with the planner's step cost, in scipy."""
    h, wd = w.shape
    idx = np.arange(h * wd).reshape(h, wd)
    rows, cols, vals = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        r0, r1 = max(0, dr), h + min(0, dr)
        c0, c1 = max(0, dc), wd + min(0, dc)
        b = idx[r0:r1, c0:c1]
        a = idx[r0 - dr : r1 - dr, c0 - dc : c1 - dc]
        wa, wb = w.flat[a.ravel()], w.flat[b.ravel()]
        ok = np.isfinite(wa) & np.isfinite(wb)
        cost = math.hypot(dr, dc) * gsd * 0.5 * (wa + wb)
        rows += [a.ravel()[ok]]
        cols += [b.ravel()[ok]]
        vals += [cost[ok]]
    m = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(h * wd,) * 2
    )
    d = dijkstra(m, directed=False, indices=s[0] * wd + s[1])
    return float(d[g[0] * wd + g[1]])


def test_tiles_round_trip_equals_the_untiled_map(tmp_path: Path) -> None:
    cmap = _cmap(city_classes(300, 470, seed=3))
    root = tiles.save(cmap, tmp_path / "t", tile_px=64)
    assert tiles.is_tiled(root)
    back = tiles.open_dir(root)
    assert back.index.tile_rows == 5 and back.index.tile_cols == 8
    full = back.to_classmap()
    assert np.array_equal(full.classes, cmap.classes)
    assert full.grid == cmap.grid and full.weights == cmap.weights and full.meta == cmap.meta
    assert np.array_equal(back.window(50, 200, 60, 333), cmap.classes[50:200, 60:333])
    # identical tiles are stored once
    _, blobs = tiles.split(_cmap(np.full((256, 256), NEUTRAL)), 64)
    assert len(blobs) == 1


def test_a_damaged_tile_is_refused(tmp_path: Path) -> None:
    root = tiles.save(_cmap(city_classes(128, 128, seed=1)), tmp_path / "t", tile_px=64)
    victim = sorted((root / "tiles").iterdir())[0]
    data = bytearray(victim.read_bytes())
    data[0] ^= 1
    victim.write_bytes(bytes(data))
    with pytest.raises(DataError, match="does not match its hash"):
        tiles.open_dir(root).to_classmap()
    doc = json.loads((root / "index.json").read_text())
    doc["grid"]["width"] = doc["grid"]["height"] = 10**6  # a hostile index: a huge grid
    (root / "index.json").write_text(json.dumps(doc))
    with pytest.raises(DataError, match="at most 2000000000 pixels"):
        tiles.open_dir(root)
    (root / "index.json").write_bytes(b'{"format": "x"}')
    with pytest.raises(DataError, match="not a saferoute tile index"):
        tiles.open_dir(root)


def test_a_map_with_layers_is_not_tiled() -> None:
    from saferoute.mapfile import Layer

    cmap = _cmap(np.full((32, 32), SAFE))
    cmap.layers["obstacles"] = Layer(np.zeros((32, 32), np.float32), "m")
    with pytest.raises(InputError, match="class raster only"):
        tiles.split(cmap, 16)


@pytest.mark.parametrize("seed", range(6))
def test_exact_mode_equals_scipy_dijkstra(tmp_path: Path, seed: int) -> None:
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(40, 120)), int(rng.integers(40, 120))
    classes = rng.choice([SAFE, NEUTRAL, DANGER, 9], size=(h, w), p=[0.4, 0.3, 0.2, 0.1])
    classes[0, 0] = classes[h - 1, w - 1] = SAFE
    cmap = _cmap(classes.astype(np.uint8), Weights(safe=1.0, neutral=3.5, danger=40.0))
    gsd = 1.0
    s = (int(rng.integers(0, h)), int(rng.integers(0, w)))
    g = (int(rng.integers(0, h)), int(rng.integers(0, w)))
    classes[s] = classes[g] = SAFE
    tmap = tiles.open_dir(
        tiles.save(_cmap(classes.astype(np.uint8), cmap.weights), tmp_path / "u", 32)
    )
    want = _scipy_cost(cmap.weights.lut()[classes], s, g, gsd)
    if not math.isfinite(want):
        with pytest.raises(NoRouteError):
            citywide.plan_city(tmap, s, g, "exact", cell_px=4, margin_cells=1)
        return
    got = citywide.plan_city(tmap, s, g, "exact", cell_px=4, margin_cells=1)
    assert got.exact and got.mode == "exact"
    assert got.cost == pytest.approx(want, rel=1e-9)
    assert got.path[0].tolist() == list(s) and got.path[-1].tolist() == list(g)
    assert path_cost(cmap.weights.lut()[classes], got.path, gsd) == pytest.approx(want, rel=1e-9)
    metro = citywide.plan_city(tmap, s, g, "metro", cell_px=4, margin_cells=1)
    assert not metro.exact and metro.cost >= want * (1 - 1e-9)
    assert got.metro_gap_pct == pytest.approx(100 * (metro.cost - got.cost) / got.cost, abs=1e-6)


def test_metro_mode_says_it_is_not_exact_and_its_gap_is_measured(tmp_path: Path) -> None:
    classes = city_classes(600, 600, seed=5)
    tmap = tiles.open_dir(tiles.save(_cmap(classes), tmp_path / "t", tile_px=128))
    s, g = (20, 20), (580, 570)
    for p in (s, g):
        classes[p] = NEUTRAL
    tmap = tiles.open_dir(tiles.save(_cmap(classes), tmp_path / "u", tile_px=128))
    metro = citywide.plan_city(tmap, s, g, "metro", margin_cells=2)
    exact = citywide.plan_city(tmap, s, g, "exact", margin_cells=2)
    want = _scipy_cost(Weights().lut()[classes], s, g, 1.0)
    assert exact.cost == pytest.approx(want, rel=1e-9)
    assert metro.receipt()["exact"] is False and "not bounded" in str(metro.receipt()["gap"])
    assert metro.cost >= exact.cost * (1 - 1e-9)
    assert exact.receipt()["metro_gap_pct"] == pytest.approx(
        100 * (metro.cost - exact.cost) / exact.cost
    )
    # the corridor holds far fewer pixels than the map
    assert metro.loaded_px < classes.size / 2


def test_bad_pixels_are_refused(tmp_path: Path) -> None:
    classes = np.full((64, 64), SAFE, dtype=np.uint8)
    classes[10, 10] = 9
    tmap = tiles.open_dir(tiles.save(_cmap(classes), tmp_path / "t", tile_px=32))
    with pytest.raises(InputError, match="off the 64x64 map"):
        citywide.plan_city(tmap, (0, 0), (64, 3))
    with pytest.raises(InputError, match="impassable"):
        citywide.plan_city(tmap, (10, 10), (3, 3))
    with pytest.raises(InputError, match="mode must be one of"):
        citywide.plan_city(tmap, (0, 0), (3, 3), "fast")  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", range(3))
def test_exact_mode_with_landmarks_equals_scipy_dijkstra(tmp_path: Path, seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    classes = city_classes(200, 260, seed=seed, block_px=40)
    classes[rng.random(classes.shape) < 0.05] = 9  # scattered impassable pixels
    s = (int(rng.integers(0, 200)), int(rng.integers(0, 260)))
    g = (int(rng.integers(0, 200)), int(rng.integers(0, 260)))
    classes[s] = classes[g] = NEUTRAL
    tmap = tiles.open_dir(tiles.save(_cmap(classes), tmp_path / "t", tile_px=64))
    pre = citywide.precompute(tmap, tmp_path / "pre", cell_px=8)
    assert isinstance(pre.landmarks, np.memmap) and pre.landmarks.shape == (4, 200 * 260)
    again = citywide.load_precomputed(tmap, tmp_path / "pre")
    assert np.array_equal(again.coarse, pre.coarse)
    want = _scipy_cost(Weights().lut()[classes], s, g, 1.0)
    got = citywide.plan_city(tmap, s, g, "exact", pre=pre, margin_cells=1)
    plain = citywide.plan_city(tmap, s, g, "exact", cell_px=8, margin_cells=1)
    assert got.cost == pytest.approx(want, rel=1e-9)
    assert plain.cost == pytest.approx(want, rel=1e-9)
    assert got.expanded <= plain.expanded and got.loaded_px <= plain.loaded_px
    # the landmark table holds exact costs (rounded down) from the corners
    lm_px = tuple(int(x) for x in np.argwhere(pre.landmarks[0] == 0)[0])
    r0, c0 = divmod(lm_px[0], 260)
    corner = _scipy_cost(Weights().lut()[classes], (r0, c0), g, 1.0)
    assert float(pre.landmarks[0, g[0] * 260 + g[1]]) == pytest.approx(corner, rel=1e-6)


def test_cli_tiles_a_map_and_plans_on_it_in_both_modes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from saferoute import cli, mapfile
    from saferoute.geo import BBox

    grid = Grid.for_bbox(BBox(60.160, 24.920, 60.166, 24.935), 2.0)
    cmap = ClassMap(city_classes(grid.height, grid.width, seed=2, block_px=40), grid)
    mapfile.save(cmap, tmp_path / "m.tif")
    pre = tmp_path / "pre"
    argv = ["tile", "--map", str(tmp_path / "m.tif"), "--out", str(tmp_path / "t")]
    assert cli.main([*argv, "--tile-px", "64", "--precompute", str(pre)]) == 0
    capsys.readouterr()
    assert np.array_equal(tiles.open_dir(tmp_path / "t").to_classmap().classes, cmap.classes)
    ends = ["--start", "60.1605,24.9205", "--goal", "60.1655,24.9345"]
    receipts = {}
    for mode in ("exact", "metro"):
        out = tmp_path / f"{mode}.geojson"
        plan = ["plan", "--map", str(tmp_path / "t"), *ends, "--mode", mode, "--out", str(out)]
        assert cli.main([*plan, "--precomputed", str(pre)]) == 0
        receipts[mode] = json.loads(capsys.readouterr().out)
        assert json.loads(out.read_text())["type"] == "FeatureCollection"
    assert receipts["exact"]["planner"]["exact"] is True
    assert receipts["metro"]["planner"] == receipts["metro"]["planner"] | {
        "mode": "metro",
        "exact": False,
    }
    assert receipts["metro"]["optimal_path_cost"] >= receipts["exact"]["optimal_path_cost"]
    # the single-file pipeline plans the same optimum on the untiled map
    capsys.readouterr()
    single = ["plan", "--map", str(tmp_path / "m.tif"), *ends, "--out", str(tmp_path / "s.kml")]
    assert cli.main(single) == 0
    want = json.loads(capsys.readouterr().out)["optimal_path_cost"]
    assert receipts["exact"]["optimal_path_cost"] == pytest.approx(want, rel=1e-9)
    # options the tiled path does not apply are refused, by name
    plan = ["plan", "--map", str(tmp_path / "t"), *ends, "--out", str(tmp_path / "x.geojson")]
    assert cli.main([*plan, "--alternatives", "3"]) == 2
    assert "--alternatives: not applied to tiled maps" in capsys.readouterr().err
    assert cli.main([*single, "--mode", "metro"]) == 2
    assert "for tiled maps" in capsys.readouterr().err


def test_a_wall_thinner_than_a_cell_fails_metro_clearly_and_exact_goes_round(
    tmp_path: Path,
) -> None:
    classes = np.full((64, 64), NEUTRAL, dtype=np.uint8)
    classes[:63, 30:32] = 9  # impassable, with a one-pixel gap at the bottom
    tmap = tiles.open_dir(tiles.save(_cmap(classes), tmp_path / "t", tile_px=32))
    s, g = (5, 5), (5, 58)
    with pytest.raises(NoRouteError, match="inside its corridor"):
        citywide.plan_city(tmap, s, g, "metro", cell_px=4, margin_cells=1)
    got = citywide.plan_city(tmap, s, g, "exact", cell_px=4, margin_cells=1)
    assert got.cost == pytest.approx(_scipy_cost(Weights().lut()[classes], s, g, 1.0), rel=1e-9)
    assert got.upper_bound is None and got.metro_gap_pct is None
    assert (got.path[:, 0] == 63).any(), "through the gap"
