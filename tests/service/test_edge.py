"""The edge: authentication before the body, body limits by kind, dev mode from the real
connection, and what the open endpoints and error messages never show."""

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

from hostile import fcd_bomb, kml_bomb
from service_helpers import KEY_A, REPO, Service, api_keys_setting, mission_body
from services.api.app import create_app
from services.core import jobs, keys, tenants
from services.core.redis_server import RedisServer, free_port
from services.core.settings import Settings

pytestmark = pytest.mark.filterwarnings("ignore:Using `httpx` with `starlette.testclient`")

MIB = 1024 * 1024


def _memory_kb(pid: int) -> dict[str, int]:
    """VmRSS (now) and VmHWM (peak) of a process [kB]."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        name, _, value = line.partition(":")
        if name in ("VmRSS", "VmHWM"):
            out[name] = int(value.split()[0])
    return out


@pytest.fixture()
def api_process(redis_server: RedisServer, tmp_path: Path) -> Iterator[tuple[str, int]]:
    """An API process of this test alone (its memory is this test's to measure)."""
    port = free_port()
    env = {
        **os.environ,
        "REDIS_URL": redis_server.url,
        "SAFEROUTE_API_KEYS": api_keys_setting(),
        "PYTHONUNBUFFERED": "1",
    }
    argv = [sys.executable, "-m", "services.api", "--host", "127.0.0.1", "--port", str(port)]
    with (tmp_path / "api.log").open("wb") as log:
        proc = subprocess.Popen(argv, env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert proc.poll() is None and time.monotonic() < deadline, (
                tmp_path / "api.log"
            ).read_text()
            time.sleep(0.2)
        yield url, proc.pid
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _big_batch(size: int) -> bytes:
    one = json.dumps(mission_body("edge-big")).encode()
    n = size // (len(one) + 1)
    return b'{"missions": [' + b",".join([one] * n) + b"]}"


def _post(url: str, body: bytes, headers: dict[str, str]) -> tuple[int | str, float]:
    t0 = time.perf_counter()
    try:
        r = httpx.post(
            f"{url}/v1/batches",
            content=body,
            headers={"Content-Type": "application/json", **headers},
            timeout=60,
        )
        code: int | str = r.status_code
    except httpx.HTTPError as exc:  # the server may close before the client has sent it all
        code = type(exc).__name__
    return code, time.perf_counter() - t0


def test_an_unauthenticated_32_mib_body_is_never_read(api_process: tuple[str, int]) -> None:
    url, pid = api_process
    body = _big_batch(32 * MIB)
    before = _memory_kb(pid)
    code, seconds = _post(url, body, {})
    after = _memory_kb(pid)
    healthz = httpx.get(f"{url}/healthz", timeout=5).status_code
    print(
        f"\nunauthenticated {len(body) / MIB:.0f} MiB body: {code} in {seconds:.3f} s; API RSS "
        f"{before['VmRSS'] / 1024:.0f} -> {after['VmRSS'] / 1024:.0f} MB, peak "
        f"{before['VmHWM'] / 1024:.0f} -> {after['VmHWM'] / 1024:.0f} MB (shared machine)"
    )
    assert code in (401, "WriteError", "RemoteProtocolError", "ReadError"), code
    assert after["VmHWM"] - before["VmHWM"] < 16 * 1024, "the API buffered the body"
    assert healthz == 200
    # with a key, a JSON body of tens of MB is a 413, also without being parsed
    before = _memory_kb(pid)
    code, seconds = _post(url, body, {"X-API-Key": KEY_A})
    after = _memory_kb(pid)
    print(f"authenticated: {code} in {seconds:.3f} s, peak +{after['VmHWM'] - before['VmHWM']} kB")
    assert code in (413, "WriteError", "RemoteProtocolError", "ReadError"), code
    assert after["VmHWM"] - before["VmHWM"] < 16 * 1024


def test_json_and_file_bodies_have_their_own_limits(service: Service) -> None:
    settings = Settings(redis_url=service.redis_url, api_keys=api_keys_setting())
    assert settings.max_json_bytes < 8 * MIB < settings.max_upload_bytes
    # a 5 000-mission batch (~1 MB) is within the JSON limit
    assert len(_big_batch(1 * MIB)) < settings.max_json_bytes
    big = _big_batch(settings.max_json_bytes + MIB)
    r = service.http.post("/v1/batches", content=big, headers={"Content-Type": "application/json"})
    assert r.status_code == 413
    # a file of the same size is a multipart body: it reaches the route and its own limit
    tracks = b"track_id,time_s,lat,lon\n" + b"p,1,60.17,24.94\n" * (big.__len__() // 16)
    r = service.http.post(
        f"/v1/missions/msn-{'0' * 32}/replays",
        data={"strategy": "static"},
        files={"tracks": ("t.csv", tracks)},
    )
    assert r.status_code in (404, 422), r.text  # the route answered, not the edge's 413


def test_failed_authentications_are_limited_per_address(redis_server: RedisServer) -> None:
    from fastapi.testclient import TestClient

    settings = Settings(
        redis_url=redis_server.url, api_keys=api_keys_setting(), failed_auth_per_min=5
    )
    with TestClient(create_app(settings)) as client:
        codes = [client.get("/v1/missions", headers={"X-API-Key": "guess"}).status_code]
        codes += [client.get("/v1/missions").status_code for _ in range(5)]
        assert codes == [401] * 5 + [429], codes
        over = client.get("/v1/missions")
        assert 1 <= int(over.headers["Retry-After"]) <= 60
        assert client.get("/v1/missions", headers={"X-API-Key": KEY_A}).status_code == 200
    with TestClient(create_app(settings), client=("192.0.2.9", 40000)) as other:
        assert other.get("/v1/missions").status_code == 401, "per address"


def _dev_app(redis_url: str) -> Any:
    return create_app(Settings(redis_url=redis_url, dev=True, rate_limit_per_min=0))


def test_dev_mode_answers_loopback_connections_only(redis_server: RedisServer) -> None:
    from fastapi.testclient import TestClient

    app = _dev_app(redis_server.url)
    loop = {"base_url": "http://127.0.0.1:8000", "client": ("127.0.0.1", 40000)}
    with TestClient(app, **loop) as client:
        assert client.get("/v1/missions").status_code == 200
        assert client.get("/").status_code == 200
        # a page whose DNS name was rebound to 127.0.0.1 sends its own name as Host
        r = client.get("/v1/missions", headers={"Host": "evil.example:8000"})
        assert r.status_code == 403 and "loopback only" in r.text
    with TestClient(app, base_url="http://192.0.2.2:8000", client=("192.0.2.9", 40000)) as far:
        assert far.get("/v1/missions").status_code == 403
        assert far.get("/").status_code == 403


def test_dev_mode_bound_to_every_address_still_serves_loopback_only(
    redis_server: RedisServer,
) -> None:
    """``uvicorn --factory ... --host 0.0.0.0`` with dev mode: the app checks every
    connection's real ends, whatever the bind."""
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("SAFEROUTE_")}
    env.update({"SAFEROUTE_DEV": "1", "REDIS_URL": redis_server.url})
    argv = [sys.executable, "-m", "uvicorn", "--factory", "services.api.app:create_app"]
    argv += ["--host", "0.0.0.0", "--port", str(port)]
    proc = subprocess.Popen(argv, env=env, cwd=REPO, stdout=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                r = httpx.get(f"http://127.0.0.1:{port}/v1/missions", timeout=2)
                break
            except httpx.HTTPError:
                assert proc.poll() is None and time.monotonic() < deadline
                time.sleep(0.2)
        assert r.status_code == 200
        others = [a for a in _own_addresses() if not a.startswith("127.")]
        # no skip: without a second address this test could not show what it claims
        assert others, "this test needs a non-loopback IPv4 address on the host to connect to"
        r = httpx.get(f"http://{others[0]}:{port}/v1/missions", timeout=5)
        assert r.status_code == 403 and "loopback only" in r.text
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)


def _own_addresses() -> list[str]:
    """The host's global IPv4 addresses (iproute2, as Debian ships it)."""
    out = subprocess.run(
        ["ip", "-4", "-o", "addr", "show", "scope", "global"], capture_output=True, text=True
    ).stdout
    return [line.split()[3].split("/")[0] for line in out.splitlines() if len(line.split()) > 3]


def test_settings_errors_never_echo_the_values() -> None:
    raw_key = "sr_raw-key-pasted-by-mistake-0123456789"
    password = "s3cret-redis-password-9876"
    env = {k: v for k, v in os.environ.items() if not k.startswith("SAFEROUTE_")}
    cases = [
        {"SAFEROUTE_API_KEYS": f"ops:{raw_key}"},
        {"SAFEROUTE_API_KEYS": raw_key},
        {"SAFEROUTE_API_KEYS": f"BAD NAME {raw_key}:{'a' * 64}"},
        {"SAFEROUTE_VEHICLES": f'{{"v": "udpout:{raw_key}"}}'},
        {"SAFEROUTE_VEHICLES": f"not json {raw_key}"},
        # an imagery template holding its access token
        {
            "SAFEROUTE_IMAGERY_PROVIDER": "xyz",
            "SAFEROUTE_IMAGERY_URL_TEMPLATE": f"https://tiles.example/{raw_key}/{{q}}",
        },
        {
            "SAFEROUTE_IMAGERY_PROVIDER": "xyz",
            "SAFEROUTE_IMAGERY_URL_TEMPLATE": f"ftp://tiles.example/{{layer}}/{{z}}/{{x}}/{{y}}?k={raw_key}",
        },
    ]
    for case in cases:
        api = subprocess.run(
            [sys.executable, "-m", "services.api", "--port", "1"],
            env={**env, **case, "REDIS_URL": f"redis://:{password}@127.0.0.1:1/0"},
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert api.returncode != 0, case
        assert "SAFEROUTE_" in api.stderr or "vehicle" in api.stderr, api.stderr
        assert raw_key not in api.stderr and password not in api.stderr, api.stderr


def test_readyz_shows_no_redis_address() -> None:
    from fastapi.testclient import TestClient

    server = RedisServer(port=free_port()).start()
    _, line = tenants.new_key("ready")
    settings = Settings(redis_url=server.url, api_keys=line)
    try:
        with TestClient(create_app(settings)) as client:
            server.stop()  # Redis goes away under a running API
            r = client.get("/readyz")
            assert r.status_code == 503 and r.json()["redis"] is False
            assert str(server.port) not in r.text and "127.0.0.1" not in r.text, r.text
            r = client.get("/v1/missions", headers={"X-API-Key": "x"})
            assert r.status_code == 401  # the edge needs no Redis
    finally:
        server.stop()


def test_metrics_scrapes_write_nothing(quiet_redis: Redis) -> None:
    from fastapi.testclient import TestClient

    kw = quiet_redis.connection_pool.connection_kwargs
    _, line = tenants.new_key("metrics")
    settings = Settings(redis_url=f"redis://{kw['host']}:{kw['port']}/0", api_keys=line)
    q = jobs.queue(quiet_redis, keys.QUEUE_PLANS)
    job = q.enqueue_call(jobs.PLAN_MISSION, args=[f"msn-{1:032x}", "map-" + "0" * 32])
    # a job whose worker died long ago: RQ's cleanup would fail it (and run its callback)
    quiet_redis.zadd(q.started_job_registry.key, {f"{job.id}:ghost-execution": 1})
    before = quiet_redis.dbsize()
    with TestClient(create_app(settings)) as client:
        for _ in range(3):
            assert client.get("/metrics").status_code == 200
    assert quiet_redis.zcard(q.started_job_registry.key) == 1
    assert q.failed_job_registry.get_job_count(cleanup=False) == 0
    assert quiet_redis.dbsize() == before


def test_xml_entity_bombs_are_refused_at_the_door(quiet_redis: Redis) -> None:
    from fastapi.testclient import TestClient

    kw = quiet_redis.connection_pool.connection_kwargs
    key, line = tenants.new_key("bombs")
    settings = Settings(redis_url=f"redis://{kw['host']}:{kw['port']}/0", api_keys=line)
    headers = {"X-API-Key": key}
    with TestClient(create_app(settings)) as client:
        r = client.post(
            "/v1/checks",
            data={"map_id": "map-" + "0" * 32},
            files={"mission": ("bomb.kml", kml_bomb())},
            headers=headers,
        )
        assert r.status_code == 422 and "DOCTYPE or entity declaration" in r.text, r.text
        r = client.post(
            f"/v1/missions/msn-{'0' * 32}/replays",
            data={"strategy": "static"},
            files={"tracks": ("bomb.xml", fcd_bomb())},
            headers=headers,
        )
        assert r.status_code == 422 and "DOCTYPE or entity declaration" in r.text, r.text


def test_the_tracks_row_limit_counts_parsed_rows(quiet_redis: Redis) -> None:
    from fastapi.testclient import TestClient

    kw = quiet_redis.connection_pool.connection_kwargs
    key, line = tenants.new_key("rows")
    settings = Settings(
        redis_url=f"redis://{kw['host']}:{kw['port']}/0", api_keys=line, max_tracks_rows=50
    )
    vehicles = "".join(f'<vehicle id="v{i}" x="24.94" y="60.17" type="car"/>' for i in range(60))
    one_line = f'<fcd-export><!-- fcd-output.geo value="true" --><timestep time="0">{vehicles}'
    one_line += "</timestep></fcd-export>"
    with TestClient(create_app(settings)) as client:
        r = client.post(
            f"/v1/missions/msn-{'0' * 32}/replays",
            data={"strategy": "static"},
            files={"tracks": ("one-line.xml", one_line.encode())},
            headers={"X-API-Key": key},
        )
    assert r.status_code == 422 and "more than 50 rows" in r.text, r.text


def test_the_api_imports_none_of_the_heavy_extras() -> None:
    """The API image is built without the samples, traffic, plots and flying extras: the
    API process must not import them (the library imports each where it is used)."""
    heavy = ["pyrosm", "geopandas", "sumolib", "traci", "matplotlib", "pymavlink", "serial"]
    code = (
        "import sys, services.api.app, services.api.__main__\n"
        f"print([m for m in {heavy!r} if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout
