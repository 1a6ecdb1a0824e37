"""The decoded-map cache (services.core.mapcache): maps stored for real (a redis-server of
the test's own, a blob folder), read back through the cache the workers and the API use --
kept once decoded, bounded by maps or by decoded bytes, the class map alone for the API,
and one decode for many threads asking at once."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from redis import Redis

from inprocess import InProcess, in_process
from saferoute import mapfile
from saferoute.classes import NEUTRAL, SAFE
from saferoute.geo import BBox, Grid
from saferoute.mapfile import ClassMap, Layer
from saferoute.planner import Landmarks
from service_helpers import mission_body
from services.core import blobs, keys, mapcache
from services.core.mapcache import LoadedMap, MapCache
from services.core.settings import Settings

pytestmark = pytest.mark.filterwarnings("ignore:Using `httpx` with `starlette.testclient`")


@pytest.fixture()
def settings(tmp_path: Path) -> Settings:
    return Settings(blobs_dir=tmp_path / "blobs")


def _store_map(conn: Redis, settings: Settings, i: int) -> tuple[str, ClassMap, str]:
    """A finished map of 60 x 80 px with obstacle and population layers, stored as the mapper
    stores one (its blobs, its record); returns (map id, the map, its landmarks' digest)."""
    grid = Grid.for_bbox(BBox(60.0, 25.0 + i, 60.0005, 25.0012 + i), 1.0)
    classes = np.full(grid.shape, NEUTRAL, dtype=np.uint8)
    classes[:, i % grid.width] = SAFE
    layers = {
        "obstacles": Layer(np.full(grid.shape, 10.0 + i, dtype=np.float32), "m"),
        "population": Layer(np.full(grid.shape, 1000.0, dtype=np.float32), "people/km2"),
    }
    cmap = ClassMap(classes, grid, layers=layers)
    landmarks = Landmarks.build(cmap.weight_array(), grid.gsd_m)
    digests = blobs.put(
        conn,
        settings,
        {"classes": mapfile.to_bytes(cmap), "landmarks": blobs.landmarks_to_bytes(landmarks)},
    )
    map_id = f"map-{i:032x}"
    conn.hset(
        keys.map_record(map_id),
        mapping={
            "status": "finished",
            "blob_classes": digests["classes"],
            "blob_landmarks": digests["landmarks"],
        },
    )
    return map_id, cmap, digests["landmarks"]


def _same_map(loaded: LoadedMap | None, cmap: ClassMap) -> None:
    assert loaded is not None
    assert np.array_equal(loaded.cmap.classes, cmap.classes)
    assert loaded.cmap.layers.keys() == cmap.layers.keys()
    for name, layer in cmap.layers.items():
        assert np.array_equal(loaded.cmap.layers[name].values, layer.values)


def test_a_map_is_decoded_once_and_kept(quiet_redis: Redis, settings: Settings) -> None:
    map_id, cmap, _ = _store_map(quiet_redis, settings, 0)
    cache = MapCache(4)
    first = cache.get(quiet_redis, settings, map_id)
    _same_map(first, cmap)
    assert first is not None and first.landmarks is not None
    assert cache.get(quiet_redis, settings, map_id) is first, "the kept copy"
    assert map_id in cache
    # the decoded bytes: 1 a pixel of classes, 4 a pixel per layer
    assert mapcache.decoded_bytes(first.cmap) == cmap.classes.size * (1 + 4 * 2)
    assert cache.get(quiet_redis, settings, "map-" + "f" * 32) is None, "not stored"


def test_the_api_reads_the_class_map_without_the_landmark_table(
    quiet_redis: Redis, settings: Settings
) -> None:
    """landmarks=False never touches the table (with an object store it would download
    it); a worker asking later gets the table and the very same class map (the per-map
    memo keys on its arrays)."""
    map_id, cmap, lm_digest = _store_map(quiet_redis, settings, 1)
    table = blobs.store(settings).path(lm_digest)
    moved = table.with_name("elsewhere")
    table.rename(moved)
    cache = MapCache(4)
    api = cache.get(quiet_redis, settings, map_id, landmarks=False)
    _same_map(api, cmap)
    assert api is not None and api.landmarks is None
    assert cache.get(quiet_redis, settings, map_id, landmarks=False) is api
    assert cache.get(quiet_redis, settings, map_id) is None, "the table is not stored"
    moved.rename(table)
    worker = cache.get(quiet_redis, settings, map_id)
    assert worker is not None and worker.landmarks is not None
    assert worker.cmap is api.cmap
    assert cache.get(quiet_redis, settings, map_id, landmarks=False) is worker


def test_the_byte_bound_keeps_the_most_recent_maps_that_fit(
    quiet_redis: Redis, settings: Settings
) -> None:
    stored = [_store_map(quiet_redis, settings, i) for i in range(2, 5)]
    one = mapcache.decoded_bytes(stored[0][1])
    cache = MapCache(None, max_bytes=2 * one + one // 2)  # room for two
    for map_id, cmap, _ in stored:
        _same_map(cache.get(quiet_redis, settings, map_id, landmarks=False), cmap)
    assert [m in cache for m, _, _ in stored] == [False, True, True]
    assert cache.kept_bytes() == 2 * one
    cache.get(quiet_redis, settings, stored[1][0], landmarks=False)  # now the most recent
    cache.get(quiet_redis, settings, stored[0][0], landmarks=False)
    assert [m in cache for m, _, _ in stored] == [True, True, False]
    small = MapCache(None, max_bytes=one - 1)  # a map larger than the bound: served, not kept
    _same_map(small.get(quiet_redis, settings, stored[0][0], landmarks=False), stored[0][1])
    assert stored[0][0] not in small and small.kept_bytes() == 0
    none = MapCache(0)
    _same_map(none.get(quiet_redis, settings, stored[0][0]), stored[0][1])
    assert stored[0][0] not in none


def test_threads_asking_for_a_new_map_at_once_share_one_decode(
    quiet_redis: Redis, settings: Settings
) -> None:
    """The API's threads: 16 first requests for one map get the one decoded copy; 8 threads
    each over 3 maps with room for 2 get every map right, and the bound holds."""
    stored = [_store_map(quiet_redis, settings, i) for i in range(5, 8)]
    cache = MapCache(None, max_bytes=int(2.5 * mapcache.decoded_bytes(stored[0][1])))
    start = threading.Barrier(16)

    def first(_: int) -> LoadedMap | None:
        start.wait(timeout=30)
        return cache.get(quiet_redis, settings, stored[0][0], landmarks=False)

    with ThreadPoolExecutor(16) as pool:
        got = list(pool.map(first, range(16)))
    assert got[0] is not None and all(g is got[0] for g in got), "decoded once"

    def many(t: int) -> None:
        for k in range(30):
            map_id, cmap, _ = stored[(t + k) % 3]
            _same_map(cache.get(quiet_redis, settings, map_id, landmarks=bool(k % 2)), cmap)

    with ThreadPoolExecutor(8) as pool:
        list(pool.map(many, range(8)))
    assert cache.max_bytes is not None and cache.kept_bytes() <= cache.max_bytes


@pytest.fixture(scope="module")
def api_cache() -> Iterator[None]:
    """The process's cache as it was: these tests set the API's bound their own way."""
    size, max_bytes = mapcache.CACHE.size, mapcache.CACHE.max_bytes
    yield
    mapcache.CACHE.size, mapcache.CACHE.max_bytes = size, max_bytes
    mapcache.CACHE.clear()


def _built_map(s: InProcess, name: str) -> str:
    r = s.client.post("/v1/missions", json=mission_body(name), headers=s.headers["alpha"])
    assert r.status_code == 202, r.text
    s.run_jobs()
    done = s.client.get(f"/v1/missions/{r.json()['mission_id']}", headers=s.headers["alpha"])
    assert done.json()["status"] == "finished", done.text
    map_id: str = done.json()["map_id"]
    return map_id


def _pictures(s: InProcess, map_id: str) -> dict[str, int]:
    paths = ("weights.png", "georef", "layers", "layers/obstacles.png")
    got = {p: s.client.get(f"/v1/maps/{map_id}/{p}", headers=s.headers["alpha"]) for p in paths}
    return {p: r.status_code for p, r in got.items()}


def _classes_blob(s: InProcess, map_id: str) -> Path:
    digest = s.conn.hget(keys.map_record(map_id), "blob_classes")
    assert digest is not None
    return blobs.store(s.settings).path(digest.decode())


@pytest.mark.parametrize(("cache_mb", "kept"), [(256, True), (0, False)])
def test_the_api_draws_a_map_s_pictures_from_its_kept_copy(
    api_cache: None, tmp_path: Path, cache_mb: int, kept: bool
) -> None:
    """weights.png, georef and the layers decode the map once per API process (the kept
    copy answers even with the bundle moved away); SAFEROUTE_API_MAP_CACHE_MB=0 decodes per
    request (the bundle away: 404, never a 500)."""
    with in_process(tmp_path, ("alpha",), api_map_cache_mb=cache_mb) as s:
        mapcache.CACHE.clear()
        map_id = _built_map(s, f"api-map-cache-{cache_mb}")
        mapcache.CACHE.clear()  # the in-process workers' copy: the API decodes its own
        assert set(_pictures(s, map_id).values()) == {200}
        assert (map_id in mapcache.CACHE) is kept
        if kept:
            loaded = mapcache.CACHE.get(s.conn, s.settings, map_id, landmarks=False)
            assert loaded is not None
            px = loaded.cmap.classes.size
            print(f"\nAPI map cache: {mapcache.decoded_bytes(loaded.cmap) / px:.0f} B/px")
        bundle = _classes_blob(s, map_id)
        moved = bundle.with_name("elsewhere")
        bundle.rename(moved)
        try:
            want = {200} if kept else {404}
            assert set(_pictures(s, map_id).values()) == want
        finally:
            moved.rename(bundle)
