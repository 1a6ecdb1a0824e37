"""The points of SECURITY.md that are not tested elsewhere: no pickle, no path traversal, no
server-side requests to client-chosen hosts, no secrets in logs, explicit CORS origins."""

from __future__ import annotations

import ast
import io
import json
import tempfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rq.serializers import JSONSerializer

from service_helpers import KEY_A, KEY_B, REPO, Service, mission_body
from services.api.app import create_app
from services.core import blobs, jobs, keys, tenants
from services.core.keys import QUEUES
from services.core.settings import Settings

pytestmark = pytest.mark.filterwarnings("ignore:Using `httpx` with `starlette.testclient`")

SOURCE_DIRS = [REPO / "shared" / "saferoute", REPO / "services"]
UNSAFE_MODULES = {"pickle", "cPickle", "_pickle", "cloudpickle", "dill", "shelve", "marshal"}


def _python_files() -> list[Path]:
    return [p for d in SOURCE_DIRS for p in sorted(d.rglob("*.py"))]


# ---------------------------------------------------------------------------- no pickle


def test_no_module_imports_pickle_or_loads_pickled_arrays() -> None:
    offenders: list[str] = []
    for path in _python_files():
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module.split(".")[0]]
            offenders += [f"{path}:{node.lineno} imports {n}" for n in names if n in UNSAFE_MODULES]
            if (
                isinstance(node, ast.keyword)
                and node.arg == "allow_pickle"
                and not (isinstance(node.value, ast.Constant) and node.value.value is False)
            ):
                offenders.append(f"{path}:{node.value.lineno} allow_pickle not False")
            if isinstance(node, ast.Attribute) and node.attr in ("read_pickle", "to_pickle"):
                offenders.append(f"{path}:{node.lineno} {node.attr}")
    assert len(_python_files()) > 50
    assert offenders == []


def test_every_queue_stores_jobs_as_json(tmp_path: Path, service: Service) -> None:
    for name in QUEUES:
        q = jobs.queue(service.redis, name)
        assert q.serializer is JSONSerializer, name
    q = jobs.queue(service.redis, keys.QUEUE_PLANS)
    job = q.create_job(jobs.PLAN_MISSION, args=["msn-" + "e" * 32, "map-" + "e" * 32])
    job.save()
    try:
        raw = service.redis.hget(job.key, "data")
        assert raw is not None
        assert json.loads(zlib.decompress(raw)) == [
            jobs.PLAN_MISSION,
            None,
            ["msn-" + "e" * 32, "map-" + "e" * 32],
            {},
        ]
    finally:
        job.delete()


def test_a_landmarks_blob_holding_pickled_objects_is_not_loaded(tmp_path: Path) -> None:
    kinds = {"pixels": "array", "dist": "array", "eps": "float", "scale": "float"}
    kinds |= {"shape": "tuple", "gsd_m": "float"}
    evil = io.BytesIO()
    np.savez(
        evil,
        __kinds__=np.frombuffer(json.dumps(kinds).encode(), dtype=np.uint8),
        pixels=np.zeros((1, 2), dtype=np.int64),
        dist=np.array([object()]),  # pickled: loading it could run code
        eps=np.asarray(0.0),
        scale=np.asarray(1.0),
        shape=np.asarray((1, 1)),
        gsd_m=np.asarray(1.0),
    )
    (tmp_path / "evil").write_bytes(evil.getvalue())
    assert blobs.landmarks_from_file(tmp_path / "evil") is None


# ---------------------------------------------------------------------------- paths


@pytest.mark.parametrize("name", ["../secrets", "..", "a/b", "/etc/passwd", ".hidden", "x" * 65])
def test_dataset_names_that_are_paths_are_refused(service: Service, name: str) -> None:
    mission_id = "msn-" + "0" * 32
    r = service.http.post(
        f"/v1/missions/{mission_id}/replays", data={"strategy": "static", "dataset": name}
    )
    assert r.status_code == 422, r.text
    assert "dataset" in r.text


def test_a_planted_dataset_path_is_refused_by_the_worker() -> None:
    from saferoute.errors import SafeRouteError
    from services.core.settings import Settings
    from services.worker.tasks import _tracks_file

    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(tracks_dir=Path(tmp))
        (Path(tmp) / "passwd.csv").write_text("track_id,time_s,lat,lon\n")
        with pytest.raises(SafeRouteError, match="is not a plain name"):
            _tracks_file(settings, {"dataset": "../../etc/passwd"})
        with pytest.raises(SafeRouteError, match="is not a plain name"):
            _tracks_file(settings, {"dataset": "../passwd"})


def test_a_planted_extract_path_fails_the_map_with_the_reason(service: Service) -> None:
    """Extract names come from the mappers' own catalogue, never from a client; a map spec
    planted in Redis with a path for a name still reads nothing outside the folder."""
    from services.core import maps
    from services.core.sources import MapSpec

    spec = MapSpec(
        "osm-extracts",
        "../../../etc/passwd",
        "sha256:" + "0" * 64,
        (60.1665, 24.9365, 60.1715, 24.9455),
        1.0,
        {"safe": 5.0, "neutral": 20.0, "danger": 100.0, "nodata": 100.0},
    )
    state = maps.ensure(service.redis, Settings(redis_url=service.redis_url), spec)
    done = service.wait(f"/v1/maps/{state.map_id}")
    assert done["status"] == "failed"
    assert "is not a plain file name" in done["error"], done["error"]


# ---------------------------------------------------------------------------- outbound


def _walk(schema: Any, spec: dict[str, Any], seen: set[str]) -> list[tuple[str, Any]]:
    """Every (property name, schema) reachable from ``schema``."""
    out: list[tuple[str, Any]] = []
    if isinstance(schema, dict):
        ref = schema.get("$ref")
        if isinstance(ref, str) and ref not in seen:
            seen.add(ref)
            out += _walk(spec["components"]["schemas"][ref.split("/")[-1]], spec, seen)
        for name, sub in (schema.get("properties") or {}).items():
            out.append((name, sub))
            out += _walk(sub, spec, seen)
        for key in ("items", "anyOf", "oneOf", "allOf", "additionalProperties"):
            out += _walk(schema.get(key), spec, seen)
    elif isinstance(schema, list):
        for sub in schema:
            out += _walk(sub, spec, seen)
    return out


def test_no_request_field_names_a_host_or_url(service: Service) -> None:
    spec = service.http.get("/openapi.json").json()
    fields: list[tuple[str, Any]] = []
    for path in spec["paths"].values():
        for op in path.values():
            for p in op.get("parameters", []):
                fields.append((p["name"], p.get("schema")))
            for media in (op.get("requestBody") or {}).get("content", {}).values():
                fields += _walk(media.get("schema"), spec, set())
    assert len(fields) > 20
    suspicious = [
        name
        for name, schema in fields
        if any(w in name.lower() for w in ("url", "uri", "host", "endpoint", "callback", "hook"))
        or (isinstance(schema, dict) and schema.get("format") in ("uri", "hostname", "url"))
    ]
    assert suspicious == []
    extra = service.http.post(
        "/v1/maps",
        json={"bbox": mission_body("x")["bbox"], "overpass_url": "http://attacker.example/"},
    )
    assert extra.status_code == 422 and "Extra inputs are not permitted" in extra.text


# ---------------------------------------------------------------------------- logs


def test_no_key_or_password_in_the_service_logs(service: Service) -> None:
    wrong = "sr_a-wrong-key-that-must-not-be-logged-0123456789"
    service.http.get("/v1/missions", headers={"X-API-Key": wrong})
    service.http.post("/v1/missions", json=mission_body("logs"))
    service.other.get("/v1/missions")
    logs = {p.name: p.read_text(errors="replace") for p in service.logs.glob("*.log")}
    every = {"api", "mapper", "landmarks", "plans-1", "plans-2", "replays", "uploads"}
    assert {f"{name}.log" for name in every} <= set(logs)
    for secret in (KEY_A, KEY_B, wrong, tenants.hash_key(KEY_A)):
        assert not [name for name, text in logs.items() if secret in text], secret


# ---------------------------------------------------------------------------- CORS


def test_cors_allows_exactly_the_listed_origins(service: Service) -> None:
    from fastapi.testclient import TestClient

    _, line = tenants.new_key("cors")
    with pytest.raises(ValueError, match="not '\\*'"):
        Settings(cors_origins=["*"])
    listed = "https://ops.example.org"
    settings = Settings(redis_url=service.redis_url, api_keys=line, cors_origins=[listed])
    preflight = {
        "Access-Control-Request-Method": "POST",
        "Access-Control-Request-Headers": "x-api-key",
    }
    with TestClient(create_app(settings)) as client:
        ok = client.options("/v1/missions", headers={"Origin": listed, **preflight})
        assert ok.status_code == 200 and ok.headers["access-control-allow-origin"] == listed
        assert "x-api-key" in ok.headers["access-control-allow-headers"].lower()
        assert "access-control-allow-credentials" not in ok.headers
        other = client.options(
            "/v1/missions", headers={"Origin": "https://evil.example", **preflight}
        )
        assert "access-control-allow-origin" not in other.headers
        simple = client.get("/healthz", headers={"Origin": "https://evil.example"})
        assert "access-control-allow-origin" not in simple.headers
    none = Settings(redis_url=service.redis_url, api_keys=line)
    with TestClient(create_app(none)) as client:
        r = client.get("/healthz", headers={"Origin": listed})
        assert "access-control-allow-origin" not in r.headers
