"""The service under test, for real: a redis-server process on a free 127.0.0.1 port, a local
Overpass stand-in (http.server on 127.0.0.1), the fake imagery provider of the root conftest,
and the API (uvicorn), the mapper, two plans
workers and a replays worker as subprocesses. Nothing is mocked; tests talk HTTP.

Tests share one Redis and keep out of each other's way through content addressing: each test
asks for maps with weights of its own (``weights_for``), so its map ids are its own.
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

import httpx
import pytest
from redis import Redis

from fakeprovider import KEY as IMAGERY_KEY
from fakeprovider import FakeProvider
from s3server import WeedS3
from service_helpers import (
    KEY_A,
    KEY_B,
    QUOTAS_FOR_THE_SUITE,
    REPO,
    TENANT_A,
    TENANT_B,
    OverpassStub,
    Service,
    api_keys_setting,
)
from services.core import sources
from services.core.redis_server import RedisServer, free_port
from services.core.settings import Settings
from vehicles import MavsdkVehicle, StrictAutopilot, free_udp_port


@pytest.fixture(scope="session", autouse=True)
def blobs_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The blob store of every service process the tests start, and of in-process settings
    (``SAFEROUTE_BLOBS_DIR``): a temporary folder, never the user's cache."""
    folder = tmp_path_factory.mktemp("blobs")
    old = os.environ.get("SAFEROUTE_BLOBS_DIR")
    os.environ["SAFEROUTE_BLOBS_DIR"] = str(folder)
    yield folder
    if old is None:
        os.environ.pop("SAFEROUTE_BLOBS_DIR", None)
    else:
        os.environ["SAFEROUTE_BLOBS_DIR"] = old


@pytest.fixture(scope="session")
def s3_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[WeedS3]:
    """A real S3-compatible object store: SeaweedFS (``weed server -s3``) on free 127.0.0.1
    ports in a temporary folder, killed at teardown."""
    server = WeedS3(tmp_path_factory.mktemp("seaweedfs")).start()
    yield server
    server.stop()


@pytest.fixture(scope="session")
def redis_server() -> Iterator[RedisServer]:
    server = RedisServer(port=free_port()).start()
    yield server
    server.stop()


@pytest.fixture()
def quiet_redis() -> Iterator[Redis]:
    """A Redis of this test alone, with the extracts catalogue and no workers: whatever is
    enqueued stays queued."""
    server = RedisServer(port=free_port()).start()
    conn = Redis.from_url(server.url)
    sources.publish_extracts(conn, sources.scan_extracts(Settings().extracts_folder()))
    try:
        yield conn
    finally:
        conn.close()
        server.stop()


@pytest.fixture(scope="session")
def overpass_stub(tiny_osm: Any) -> Iterator[OverpassStub]:
    """Answers every Overpass query with the tiny dataset."""
    stub = OverpassStub(Path(tiny_osm.json_geom).read_bytes())
    yield stub
    stub.stop()


EXPECTED_WORKERS = {"maps": 1, "plans": 2, "replays": 1, "uploads": 1, "landmarks": 1}


def _wait_ready(url: str, procs: dict[str, subprocess.Popen[bytes]], logs: Path) -> None:
    """Until /readyz is green and every worker has registered."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        for name, p in procs.items():
            if p.poll() is not None:
                log = (logs / f"{name}.log").read_text(errors="replace")[-3000:]
                raise RuntimeError(f"{name} exited with {p.returncode}:\n{log}")
        try:
            r = httpx.get(f"{url}/readyz", timeout=2)
            if r.status_code == 200 and r.json()["workers"] == EXPECTED_WORKERS:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise RuntimeError("the service did not become ready in 120 s")


@pytest.fixture(scope="session")
def vehicle_peers() -> Iterator[dict[str, Any]]:
    """The vehicles the service may upload to: MAVSDK as an autopilot ("sim"), a strict
    autopilot with room for 5 items ("tiny"), and an address where nothing answers ("ghost")."""
    with MavsdkVehicle() as sim, StrictAutopilot(capacity=5) as tiny:
        yield {"sim": sim, "tiny": tiny, "ghost": f"udpout:127.0.0.1:{free_udp_port()}"}


@pytest.fixture(scope="session")
def service(
    redis_server: RedisServer,
    overpass_stub: OverpassStub,
    vehicle_peers: dict[str, Any],
    fake_imagery_server: FakeProvider,
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[Service]:
    logs = tmp_path_factory.mktemp("service-logs")
    tracks_dir = tmp_path_factory.mktemp("tracks")
    port = free_port()
    env = {
        **os.environ,
        "REDIS_URL": redis_server.url,
        "SAFEROUTE_OVERPASS_URL": overpass_stub.url,
        "SAFEROUTE_TRACKS_DIR": str(tracks_dir),
        "SAFEROUTE_VEHICLES": json.dumps(
            {k: v if isinstance(v, str) else v.url for k, v in vehicle_peers.items()}
        ),
        "SAFEROUTE_API_KEYS": api_keys_setting(),
        # tenant A has every vehicle, B only "ghost" (a vehicle may serve several tenants)
        "SAFEROUTE_VEHICLE_TENANTS": json.dumps(
            {"sim": [TENANT_A], "tiny": [TENANT_A], "ghost": [TENANT_A, TENANT_B]}
        ),
        # the whole suite runs as two tenants; the quotas themselves are tested in
        # test_quotas.py with their defaults
        **QUOTAS_FOR_THE_SUITE,
        # the tests poll every 50 ms; the limit itself is tested in test_limits.py
        "SAFEROUTE_RATE_LIMIT_PER_MIN": "1000000",
        "SAFEROUTE_IMAGERY_PROVIDER": "google-static",
        "SAFEROUTE_IMAGERY_URL_TEMPLATE": fake_imagery_server.url,
        "SAFEROUTE_IMAGERY_KEY": IMAGERY_KEY,
        "SAFEROUTE_IMAGERY_CACHE_DIR": str(tmp_path_factory.mktemp("imagery-cache")),
        "PYTHONUNBUFFERED": "1",
    }
    py = sys.executable
    argv = {
        "api": [py, "-m", "services.api", "--host", "127.0.0.1", "--port", str(port)],
        "mapper": [py, "-m", "services.mapper"],
        "landmarks": [py, "-m", "services.mapper", "--landmarks"],
        "plans-1": [py, "-m", "services.worker", "plans"],
        "plans-2": [py, "-m", "services.worker", "plans"],
        "replays": [py, "-m", "services.worker", "replays"],
        "uploads": [py, "-m", "services.worker", "uploads"],
    }
    procs: dict[str, subprocess.Popen[bytes]] = {}
    try:
        for name, args in argv.items():
            with (logs / f"{name}.log").open("wb") as log:
                procs[name] = subprocess.Popen(
                    args, env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT
                )
        url = f"http://127.0.0.1:{port}"
        _wait_ready(url, procs, logs)
        conn = Redis.from_url(redis_server.url)
        a = httpx.Client(base_url=url, timeout=30, headers={"X-API-Key": KEY_A})
        b = httpx.Client(base_url=url, timeout=30, headers={"X-API-Key": KEY_B})
        with a, b:
            yield Service(
                url, redis_server.url, conn, a, logs, overpass_stub, tracks_dir, b, vehicle_peers
            )
        conn.close()
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture(scope="session")
def dev_api(service: Service) -> Iterator[str]:
    """A second API process on the same Redis and workers in dev mode (no keys, tenant
    ``dev``, loopback only); yields its URL."""
    port = free_port()
    env = {
        **os.environ,
        "REDIS_URL": service.redis_url,
        "SAFEROUTE_DEV": "1",
        **QUOTAS_FOR_THE_SUITE,
    }
    env["SAFEROUTE_TRACKS_DIR"] = str(service.tracks_dir)
    log_path = service.logs / "api-dev.log"
    argv = [sys.executable, "-m", "services.api", "--host", "127.0.0.1", "--port", str(port)]
    with log_path.open("wb") as log:
        proc = subprocess.Popen(argv, env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        _wait_ready(url, {"api-dev": proc}, service.logs)
        yield url
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
