"""The HTTP surface: health, readiness, metrics, OpenAPI, and requests refused with reasons."""

from __future__ import annotations

from typing import Any

import pytest

from service_helpers import BBOX, GOAL, START, Service, metric, mission_body
from services.core.settings import Settings


def test_health_ready_and_metrics(service: Service) -> None:
    assert service.http.get("/healthz").json() == {"status": "ok"}
    ready = service.http.get("/readyz")
    assert ready.status_code == 200, ready.text
    want = {"maps": 1, "plans": 2, "replays": 1, "uploads": 1, "landmarks": 1}
    assert ready.json()["workers"] == want
    text = service.http.get("/metrics").text
    for queue in ("maps", "plans", "replays"):
        assert metric(text, f'saferoute_queue_depth{{queue="{queue}"}}') >= 0
        assert f'saferoute_job_duration_seconds_bucket{{le="+Inf",queue="{queue}"}}' in text
    assert metric(text, "saferoute_map_cache_hits_total") >= 0
    assert metric(text, "saferoute_map_cache_misses_total") >= 0


def test_openapi_has_v1_routes_and_examples(service: Service) -> None:
    spec = service.http.get("/openapi.json").json()
    paths = set(spec["paths"])
    for p in (
        "/v1/maps",
        "/v1/maps/{map_id}",
        "/v1/maps/{map_id}/classes.tif",
        "/v1/maps/{map_id}/preview.png",
        "/v1/missions",
        "/v1/missions/{mission_id}",
        "/v1/missions/{mission_id}/route.{fmt}",
        "/v1/missions/{mission_id}/replays",
        "/v1/replays/{replay_id}",
        "/v1/missions/{mission_id}/upload",
        "/v1/uploads/{upload_id}",
        "/v1/vehicles",
        "/v1/checks",
        "/v1/checks/{check_id}",
        "/v1/batches",
        "/v1/batches/{batch_id}",
    ):
        assert p in paths, p
    schemas = spec["components"]["schemas"]
    for name in ("MissionRequest", "MapRequest", "BatchRequest"):
        assert schemas[name]["examples"], name


def _errors(r: Any) -> str:
    assert r.status_code == 422, r.text
    return " | ".join(f"{e['loc']}: {e['msg']}" for e in r.json()["detail"])


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ({"bbox": {**BBOX, "south": 60.18}}, "south 60.18 must be < north"),
        ({"bbox": {**BBOX, "west": 24.95}}, "west 24.95 must be < east"),
        ({"bbox": {"south": 1, "west": 2, "north": 3}}, "'bbox', 'east'"),
        ({"start": {"lat": False, "lon": 24.9}}, "'start', 'lat'"),
        ({"start": {"lat": "60.1", "lon": 24.9}}, "valid number"),
        ({"goal": {"lat": 91.0, "lon": 24.9}}, "less than or equal to 90"),
        ({"altitude_m": 500.0}, "'altitude_m'"),
        ({"speed_mps": 0}, "'speed_mps'"),
        ({"weights": {"safe": -1.0}}, "weight 'safe' must be between"),
        ({"colour": "red"}, "Extra inputs are not permitted"),
        ({"bbox": {"south": 10.0, "west": 10.0, "north": 10.01, "east": 10.01}}, "no OSM extract"),
        ({"gsd_m": 0.05}, "over this server's limit"),
        ({"source": "carrier-pigeon"}, "'source'"),
    ],
)
def test_bad_missions_are_422_with_the_reason(
    service: Service, body: dict[str, Any], expected: str
) -> None:
    bbox = {"bbox": {**BBOX, "north": 60.30, "east": 25.2}} if "gsd_m" in body else {}
    r = service.http.post("/v1/missions", json={**mission_body("api-422"), **bbox, **body})
    assert expected in _errors(r)


def test_bad_map_request_is_422(service: Service) -> None:
    r = service.http.post("/v1/maps", json={"bbox": {**BBOX, "north": 60.0}})
    assert "south 60.1665 must be < north 60.0" in _errors(r)


def test_unknown_ids_are_404_and_malformed_ids_422(service: Service) -> None:
    assert service.http.get("/v1/missions/msn-" + "0" * 32).status_code == 404
    assert service.http.get("/v1/maps/map-" + "0" * 32).status_code == 404
    assert service.http.get("/v1/batches/bat-" + "0" * 32).status_code == 404
    assert service.http.get("/v1/missions/../../etc").status_code == 404
    assert service.http.get("/v1/missions/not-an-id").status_code == 422


def test_oversized_body_is_413(service: Service) -> None:
    r = service.http.post(
        "/v1/batches",
        content=b'{"missions": [' + b" " * (33 * 1024 * 1024) + b"]}",
        headers={"Content-Type": "application/json"},
    )
    assert r.status_code == 413


def test_placeholder_secrets_are_refused() -> None:
    with pytest.raises(ValueError, match="placeholder password"):
        Settings(redis_url="redis://:changeme@redis:6379/0")


def test_default_box_is_shared_by_nearby_missions(service: Service) -> None:
    """Without a bbox the map is start+goal padded and snapped to a grid: nearby missions
    name the same map (one build), and the box holds start and goal."""
    a = service.http.post("/v1/missions", json={"start": START, "goal": GOAL})
    b = service.http.post(
        "/v1/missions",
        json={"start": {"lat": 60.1681, "lon": 24.9382}, "goal": GOAL},
    )
    assert a.status_code == b.status_code == 202
    assert a.json()["map_id"] == b.json()["map_id"]
    assert a.json()["mission_id"] != b.json()["mission_id"]
    done = service.wait(f"/v1/missions/{a.json()['mission_id']}")
    assert done["status"] == "finished", done
    s, w, n, e = done["request"]["map"]["bbox"]
    assert s < START["lat"] < n and w < START["lon"] < e


def test_the_api_accepts_exactly_the_librarys_risk_models() -> None:
    """Declared once (saferoute.population): a model the library gains is accepted at once."""
    from saferoute.population import RISK_MODELS
    from services.api.schemas import MissionRequest

    schema = MissionRequest.model_json_schema()["properties"]["risk"]
    assert tuple(schema["enum"]) == RISK_MODELS
