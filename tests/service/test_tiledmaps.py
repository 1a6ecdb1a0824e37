"""Tiled maps in the blob store: one blob per tile, memory-mapped, planned on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from redis import Redis

from s3server import WeedS3
from saferoute import cityroute, tiles
from saferoute.geo import BBox, Grid, LatLon
from saferoute.mapfile import ClassMap
from saferoute.synthetic import city_classes
from services.core import blobs, tiledmaps
from services.core.settings import Settings


def _cmap() -> ClassMap:
    grid = Grid.for_bbox(BBox(60.160, 24.920, 60.166, 24.935), 2.0)
    return ClassMap(city_classes(grid.height, grid.width, seed=4, block_px=40), grid)


def _settings(conn: Redis, **kw: object) -> Settings:
    url = conn.connection_pool.connection_kwargs
    return Settings(redis_url=f"redis://{url['host']}:{url['port']}/0", **kw)  # type: ignore[arg-type]


def _check(conn: Redis, settings: Settings, cmap: ClassMap) -> None:
    store = blobs.store(settings)
    digest = tiledmaps.put(conn, settings, cmap, tile_px=64)
    tmap = tiledmaps.open_map(store, digest)
    assert tmap.index.tile_rows * tmap.index.tile_cols == len(tmap.index.tiles)
    assert all(store.exists(sha) for sha in tmap.index.tiles), "every tile is its own blob"
    assert tiledmaps.tile_digests(store, digest) == tmap.index.tiles
    assert isinstance(tmap.tile(0, 0), np.memmap), "tiles are mapped, not read"
    assert np.array_equal(tmap.to_classmap().classes, cmap.classes)
    far = _ll(cmap, cmap.grid.height - 4, cmap.grid.width - 4)
    done = cityroute.plan(tmap, _ll(cmap, 3, 3), far, 50.0, 8.0, "metro")
    assert done.receipt.sections["planner"]["mode"] == "metro"
    assert len(done.mission.waypoints) >= 2


def _ll(cmap: ClassMap, r: int, c: int) -> LatLon:
    lat, lon = cmap.grid.to_latlon(float(c), float(r))
    return LatLon(float(lat), float(lon))


def test_a_tiled_map_is_stored_as_tile_blobs_and_planned_on(
    quiet_redis: Redis, tmp_path: Path
) -> None:
    _check(quiet_redis, _settings(quiet_redis, blobs_dir=tmp_path / "blobs"), _cmap())


def test_tiled_maps_on_a_real_s3_server(
    quiet_redis: Redis, s3_server: WeedS3, tmp_path: Path
) -> None:
    cmap = _cmap()
    writer = _settings(
        quiet_redis, blobs_dir=tmp_path / "w", blobs_s3_url=s3_server.url, blobs_retry_s=5
    )
    digest = tiledmaps.put(quiet_redis, writer, cmap, 64)
    # another host: an empty cache, tiles downloaded as they are read
    reader = blobs.S3Blobs(s3_server.url, tmp_path / "r", retry_s=5)
    tmap = tiledmaps.open_map(reader, digest)
    assert np.array_equal(tmap.window(10, 50, 20, 90), cmap.classes[10:50, 20:90])
    assert len(list((tmp_path / "r").rglob("*"))) < len(tmap.index.tiles), "only tiles read"
    assert np.array_equal(tmap.to_classmap().classes, cmap.classes)


def test_maps_above_the_single_blob_cap_are_tiled_up_to_the_tiled_cap() -> None:
    s = Settings()
    assert not tiledmaps.is_tiled(s, s.max_map_pixels)
    assert tiledmaps.is_tiled(s, s.max_map_pixels + 1)
    assert s.max_tiled_map_pixels >= 100_000_000
    with pytest.raises(Exception, match="class raster only"):
        from saferoute.mapfile import Layer

        cmap = _cmap()
        cmap.layers["obstacles"] = Layer(np.zeros(cmap.classes.shape, np.float32), "m")
        tiles.split(cmap)
