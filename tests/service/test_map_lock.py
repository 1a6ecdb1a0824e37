"""A map's build lock is a lease: a live build keeps it however long it runs, a build killed
mid-way (or cut off from Redis, which equally never releases it) frees it within its short
TTL, and RQ's retry then builds the map.

A real mapper (``python -m services.mapper``, RQ's forking worker) on a Redis of the test's
own, building from an Overpass stand-in that answers only when the test lets it: the build
waits in its download as long as the test needs, holding the lock.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import psutil
import pytest
from redis import Redis

from saferoute.geo import BBox
from service_helpers import REPO, OverpassStub, weights_for
from services.core import keys, maps
from services.core.settings import Settings
from services.core.sources import resolve

TTL_S = 3.0
"""The lock TTL the mapper runs with here (default 30 s)."""


@pytest.fixture()
def overpass(tiny_osm: Any) -> Iterator[OverpassStub]:
    stub = OverpassStub(Path(tiny_osm.json_geom).read_bytes(), held=True)
    yield stub
    stub.stop()


@pytest.fixture()
def mapper(quiet_redis: Redis, overpass: OverpassStub, tmp_path: Path) -> Iterator[psutil.Process]:
    url = quiet_redis.connection_pool.connection_kwargs
    env = {
        **os.environ,
        "REDIS_URL": f"redis://{url['host']}:{url['port']}/{url.get('db', 0)}",
        "SAFEROUTE_OVERPASS_URL": overpass.url,
        "SAFEROUTE_MAP_LOCK_TTL_S": str(TTL_S),
        "PYTHONUNBUFFERED": "1",
    }
    with (tmp_path / "mapper.log").open("wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.mapper"],
            env=env,
            cwd=REPO,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    try:
        yield psutil.Process(proc.pid)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _request_map(conn: Redis, overpass: OverpassStub, tiny_osm: Any, name: str) -> str:
    doc = json.loads(Path(tiny_osm.json_geom).read_text())
    nodes = [e for e in doc["elements"] if e["type"] == "node"]
    lats, lons = [n["lat"] for n in nodes], [n["lon"] for n in nodes]
    settings = Settings(overpass_url=overpass.url)
    bbox = BBox(min(lats), min(lons), max(lats), max(lons))
    spec = resolve(conn, settings, "overpass", bbox, 1.0, weights_for(name))
    maps.ensure(conn, settings, spec)
    return spec.map_id


def _until(what: str, done: Any, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, f"not {what} within {timeout_s:.0f} s"
        time.sleep(0.05)


def _status(conn: Redis, map_id: str) -> tuple[bytes | None, bytes | None]:
    status, runs = conn.hmget(keys.map_record(map_id), ["status", "runs"])
    return status, runs


def _released(conn: Redis, lock: str, what: str) -> None:
    """The build lets its lock go once the map is finished: the record is ended just before
    the lease is released, so a reader may see the one a moment before the other. A lock
    left to expire instead would outlive this wait: renewed every third of its TTL, it has
    at least two thirds of it (2 s) left when the build ends."""
    _until(what, lambda: conn.get(lock) is None, TTL_S / 3)


def test_a_build_killed_mid_way_frees_its_lock_within_the_ttl_and_the_retry_builds(
    quiet_redis: Redis, overpass: OverpassStub, mapper: psutil.Process, tiny_osm: Any
) -> None:
    map_id = _request_map(quiet_redis, overpass, tiny_osm, "lock-killed")
    lock = keys.map_lock(map_id)
    _until("downloading", lambda: overpass.asked == 1)
    token = quiet_redis.get(lock)
    assert token is not None, "the build holds the map's lock while it downloads"
    (horse,) = mapper.children()  # RQ's work horse: the build
    horse.send_signal(signal.SIGKILL)
    horse.wait(30)
    # nothing released it: only its TTL frees it, and that is the short one
    ttl_ms = quiet_redis.pttl(lock)
    assert 0 < ttl_ms <= TTL_S * 1000, f"the dead build's lock is held {ttl_ms} ms more"
    _until("freed", lambda: quiet_redis.get(lock) != token, TTL_S + 30)
    overpass.answer.set()
    _until("built by the retry", lambda: _status(quiet_redis, map_id)[0] == b"finished")
    assert _status(quiet_redis, map_id)[1] == b"2", "the killed build and its retry"
    assert overpass.asked == 2
    _released(quiet_redis, lock, "the retry released its lock")


def test_a_long_build_keeps_its_lock_while_alive_and_releases_it_at_the_end(
    quiet_redis: Redis, overpass: OverpassStub, mapper: psutil.Process, tiny_osm: Any
) -> None:
    map_id = _request_map(quiet_redis, overpass, tiny_osm, "lock-long")
    lock = keys.map_lock(map_id)
    _until("downloading", lambda: overpass.asked == 1)
    token = quiet_redis.get(lock)
    assert token is not None
    end = time.monotonic() + 3 * TTL_S  # three TTLs: only the renewals keep it
    while time.monotonic() < end:
        assert quiet_redis.get(lock) == token, "a live build lost its lock"
        time.sleep(0.1)
    overpass.answer.set()
    _until("built", lambda: _status(quiet_redis, map_id)[0] == b"finished")
    assert _status(quiet_redis, map_id)[1] == b"1"
    _released(quiet_redis, lock, "released at the end")
