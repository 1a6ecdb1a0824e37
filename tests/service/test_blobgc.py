"""Garbage collection of blobs on the real stores: a local folder and a real SeaweedFS server
(``weed``), with a real redis-server. Records are filed and charged with the service's own
functions, with a 1 s TTL so that their expiry (Redis's own) is part of the test."""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from redis import Redis

from s3server import WeedS3
from saferoute.geo import BBox, Grid
from saferoute.mapfile import ClassMap
from saferoute.synthetic import city_classes
from services.core import blobgc, blobs, janitor, keys, records, tenants, tiledmaps, usage
from services.core.settings import Settings

GRACE_S = 1
TENANT = "gc-tenant"
BUCKET = f"gc-{uuid.uuid4().hex[:12]}"
"""The bucket of these tests (one: each new bucket takes volumes of the small test server):
a collection deletes what its Redis does not name, never another test's blobs."""


@pytest.fixture(params=["local", "s3"])
def settings(request: pytest.FixtureRequest, tmp_path: Path, quiet_redis: Redis) -> Settings:
    url = quiet_redis.connection_pool.connection_kwargs
    redis_url = f"redis://{url['host']}:{url['port']}/0"
    if request.param == "local":
        return Settings(redis_url=redis_url, blobs_dir=tmp_path / "blobs", blobs_gc_grace_s=1)
    s3: WeedS3 = request.getfixturevalue("s3_server")
    return Settings(
        redis_url=redis_url,
        blobs_dir=tmp_path / "cache",
        blobs_s3_url=s3.url.rsplit("/", 1)[0] + f"/{BUCKET}",
        blobs_retry_s=5,
        blobs_gc_grace_s=GRACE_S,
    )


def _stored(settings: Settings, digest: str) -> bool:
    """Whether the store holds the blob, asked of the store itself (a fresh client with an
    empty cache for S3)."""
    if settings.blobs_s3_url:
        cold = blobs.S3Blobs(settings.blobs_s3_url, Path(str(settings.blobs_dir) + "-cold"))
        return cold.exists(digest)
    return blobs.LocalBlobs(Path(str(settings.blobs_dir))).exists(digest)


def _file_mission(conn: Redis, files: dict[str, str], ttl_s: int) -> str:
    """A finished mission's record as the plans worker leaves it (``files``: ext -> digest)."""
    record = keys.mission_record(f"m-{uuid.uuid4().hex}")
    fields = {tenants.FIELD: TENANT, "files": keys.canonical_json(files)}
    assert records.file(conn, record, fields, ttl_s)
    return record


def _past_grace() -> None:
    time.sleep(GRACE_S + 0.3)


@pytest.fixture()
def unique() -> Iterator[bytes]:
    yield uuid.uuid4().bytes


def test_the_blob_of_an_expired_record_is_collected_and_its_bytes_leave_usage(
    quiet_redis: Redis, settings: Settings, unique: bytes
) -> None:
    conn = quiet_redis
    data = b"route file of a mission that expires " + unique
    (digest,) = blobs.put(conn, settings, {".plan": data}).values()
    record = _file_mission(conn, {".plan": digest}, ttl_s=1)
    usage.charge(conn, settings, TENANT, record, len(data), ttl_s=1)
    assert usage.stored(conn, TENANT) == len(data)
    _past_grace()
    assert not conn.exists(record), "Redis expired the record"
    assert _stored(settings, digest), "nothing deleted it yet"
    done = blobgc.collect(conn, settings)
    assert not _stored(settings, digest), "collected"
    assert done.deleted == 1 and done.deleted_bytes == len(data) and done.named == 0
    assert usage.stored(conn, TENANT) == 0, "the tenant's stored bytes went down"


def test_a_blob_named_by_a_live_record_is_kept_also_when_shared_with_an_expired_one(
    quiet_redis: Redis, settings: Settings, unique: bytes
) -> None:
    conn = quiet_redis
    shared = blobs.put(conn, settings, {"route": b"shared " + unique})["route"]
    own = blobs.put(conn, settings, {"route": b"only the expired one's " + unique})["route"]
    _file_mission(conn, {".plan": shared, ".kml": own}, ttl_s=1)  # expires
    # a map record names its blobs in blob_<name> fields; a check names its file in JSON
    conn.hset(keys.map_record(f"map-{uuid.uuid4().hex}"), mapping={"blob_classes": shared})
    check = keys.check_record(f"chk-{uuid.uuid4().hex}")
    records.file(conn, check, {"request": keys.canonical_json({"sha256": shared})}, 3600)
    _past_grace()
    done = blobgc.collect(conn, settings)
    assert _stored(settings, shared), "live records name it"
    assert not _stored(settings, own)
    assert done.deleted == 1 and done.named == 1


def test_the_tiles_of_a_tiled_map_a_record_names_are_kept_and_go_with_it(
    quiet_redis: Redis, settings: Settings, unique: bytes
) -> None:
    """A tiled map's record names only its index blob; the tiles are named inside it."""
    conn = quiet_redis
    grid = Grid.for_bbox(BBox(60.160, 24.920, 60.1615, 24.9235), 2.0)
    seed = int.from_bytes(unique[:4], "big")
    cmap = ClassMap(city_classes(grid.height, grid.width, seed=seed, block_px=20), grid)
    index = tiledmaps.put(conn, settings, cmap, tile_px=32)
    tiles = set(tiledmaps.tile_digests(blobs.store(settings), index))
    assert len(tiles) >= 4
    record = keys.map_record(f"map-{uuid.uuid4().hex}")
    assert records.file(conn, record, {tiledmaps.FIELD: index}, 3600)
    _past_grace()
    done = blobgc.collect(conn, settings)
    lost = [t for t in tiles if not _stored(settings, t)]
    assert not lost, f"{len(lost)} of {len(tiles)} tiles of a live map were collected"
    assert _stored(settings, index) and done.named == len(tiles) + 1
    reader = blobs.store(settings)
    if settings.blobs_s3_url:  # another host, with an empty cache
        reader = blobs.S3Blobs(settings.blobs_s3_url, Path(str(settings.blobs_dir) + "-read"))
    tmap = tiledmaps.open_map(reader, index)
    assert np.array_equal(tmap.to_classmap().classes, cmap.classes), "the whole map reads"
    # the record gone, the map's blobs are garbage: index and tiles
    conn.delete(record)
    done = blobgc.collect(conn, settings)
    assert done.deleted == len(tiles) + 1
    assert not _stored(settings, index) and not any(_stored(settings, t) for t in tiles)


def test_a_blob_written_just_before_its_record_is_filed_survives_a_collection_between(
    quiet_redis: Redis, settings: Settings, unique: bytes
) -> None:
    conn = quiet_redis
    store = blobs.store(settings)
    # the same bytes were stored long ago for a record that has expired: unreferenced and
    # older than the grace period, so only the writer's fresh mark protects them now
    old = b"tracks uploaded again " + unique
    digest = store.put(old)
    fresh = blobs.put(conn, settings, {"new": b"written for a record being filed " + unique})
    _past_grace()
    assert blobs.put(conn, settings, {"tracks": old}) == {"tracks": digest}  # the writer...
    blobgc.collect(conn, settings)  # ... and a collection before it files its record
    assert _stored(settings, digest), "a re-used blob marked fresh is kept"
    assert not _stored(settings, fresh["new"]), "its own mark is past the grace period"
    record = _file_mission(conn, {".csv": digest}, ttl_s=3600)  # now the record is filed
    _past_grace()
    blobgc.collect(conn, settings)
    assert _stored(settings, digest), "the record names it"
    assert conn.exists(record)
    # just written, no record yet, within the grace period: kept
    new = blobs.put(conn, settings, {"frames": b"frames " + unique})["frames"]
    blobgc.collect(conn, settings)
    assert _stored(settings, new)


def test_the_janitor_runs_the_collection(
    quiet_redis: Redis, settings: Settings, unique: bytes
) -> None:
    garbage = blobs.store(settings).put(b"no record names this " + unique)
    _past_grace()
    janitor.run(settings, once=True)
    assert not _stored(settings, garbage)


def test_writers_racing_a_collection_never_lose_a_blob_their_records_name(
    quiet_redis: Redis, settings: Settings, unique: bytes
) -> None:
    """Old unnamed blobs, re-used by writers while a collection deletes garbage: each blob a
    record names afterwards is stored (the writer's mark came first, or it waited for the
    deletion and wrote the bytes again)."""
    import threading

    conn = quiet_redis
    store = blobs.store(settings)
    olds = [b"re-used %d " % i + unique for i in range(150)]
    for data in olds:
        store.put(data)  # stored long ago by a record that has expired
    _past_grace()
    named: list[str] = []

    def writer() -> None:
        for i, data in enumerate(olds):
            (digest,) = blobs.put(conn, settings, {"tracks": data}).values()
            named.append(digest)
            _file_mission(conn, {".csv": digest}, ttl_s=3600)
            if i % 10 == 0:
                time.sleep(0.001)

    thread = threading.Thread(target=writer)
    thread.start()
    done = blobgc.collect(conn, settings)
    thread.join()
    missing = [d for d in named if not _stored(settings, d)]
    assert not missing, f"{len(missing)} named blobs were deleted"
    print(f"\n{done.deleted} of {len(olds)} old blobs collected before their writer came")
