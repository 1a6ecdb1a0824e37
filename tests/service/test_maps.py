"""The shared map cache: miss then hit, single flight, progress, the Overpass source."""

from __future__ import annotations

import io
import json
import math
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from saferoute import mapfile
from saferoute.export.preview import palette
from service_helpers import BBOX, Service, metric, mission_body, weights_for
from services.core import keys
from services.mapper.render import MAX_SIDE_PX


def _metrics(service: Service) -> str:
    return service.http.get("/metrics").text


def test_cache_miss_builds_then_hit_answers_fast_without_rebuild(
    service: Service, tmp_path: Path
) -> None:
    body = {"bbox": BBOX, "gsd_m": 1.0, "weights": weights_for("cache")}
    before = _metrics(service)
    miss = service.http.post("/v1/maps", json=body)
    assert miss.status_code == 202 and miss.json()["status"] in ("queued", "running")
    map_id = miss.json()["map_id"]
    built = service.wait(f"/v1/maps/{map_id}")
    assert built["status"] == "finished", built
    assert built["builds"] == 1
    meta = built["metadata"]
    assert meta["class_rules_version"] == "osm-classes/1"
    assert meta["source"] == "Helsinki.osm.pbf" and meta["source_sha256"]
    assert built["source_version"] == f"sha256:{meta['source_sha256']}"

    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        hit = service.http.post("/v1/maps", json=body)
        times.append(time.perf_counter() - t0)
        assert hit.status_code == 202 and hit.json() == {**miss.json(), "status": "finished"}
    best, worst = min(times) * 1000, max(times) * 1000
    # printed, not asserted: no timed assertions (the machine is shared)
    print(f"\ncache hit answered in {best:.1f} ms (worst of 5: {worst:.1f} ms)")
    assert service.http.get(f"/v1/maps/{map_id}").json()["builds"] == 1
    after = _metrics(service)
    hits = metric(after, "saferoute_map_cache_hits_total")
    assert hits - metric(before, "saferoute_map_cache_hits_total") >= 5
    assert metric(after, "saferoute_map_cache_misses_total") > metric(
        before, "saferoute_map_cache_misses_total"
    )

    tif = service.http.get(f"/v1/maps/{map_id}/classes.tif")
    assert tif.status_code == 200 and tif.headers["content-type"].startswith("image/tiff")
    (tmp_path / "classes.tif").write_bytes(tif.content)
    valid, errors, _ = mapfile.validate_cog(tmp_path / "classes.tif")
    assert valid, errors
    # the obstacle and population layers, the file `saferoute map` writes beside it
    layers = service.http.get(built["links"]["layers_tif"])
    assert layers.status_code == 200, layers.text
    mapfile.layers_path(tmp_path / "classes.tif").write_bytes(layers.content)
    cmap = mapfile.load(tmp_path / "classes.tif")
    assert {"obstacles", "population_residents"} <= set(cmap.layers)
    assert cmap.meta["map_id"] == map_id and cmap.weights.safe == body["weights"]["safe"]
    png = service.http.get(f"/v1/maps/{map_id}/preview.png")
    assert png.status_code == 200 and png.content.startswith(b"\x89PNG")
    # in the colours of every other picture of a map (weights.png, the route PNG, frames)
    shown = np.asarray(Image.open(io.BytesIO(png.content)).convert("RGB"))
    step = max(1, math.ceil(max(cmap.classes.shape) / MAX_SIDE_PX))
    assert np.array_equal(shown, palette()[cmap.classes[::step, ::step]])


def test_concurrent_identical_requests_build_once(service: Service) -> None:
    """Single flight: 12 map requests and 6 missions over one uncached map -> one build."""
    weights = weights_for("single-flight")
    map_body = {"bbox": BBOX, "gsd_m": 1.0, "weights": weights}
    goals = [{"lat": 60.1690 + 0.0003 * i, "lon": 24.9440} for i in range(6)]

    def post(i: int) -> Any:
        if i < 12:
            return service.http.post("/v1/maps", json=map_body)
        return service.http.post(
            "/v1/missions", json=mission_body("single-flight", goal=goals[i - 12])
        )

    with ThreadPoolExecutor(9) as pool:
        answers = list(pool.map(post, range(18)))
    assert {a.status_code for a in answers} == {202}, [a.text for a in answers]
    map_ids = {a.json()["map_id"] for a in answers}
    assert len(map_ids) == 1
    (map_id,) = map_ids
    for a in answers[12:]:
        done = service.wait(f"/v1/missions/{a.json()['mission_id']}")
        assert done["status"] == "finished", done
    state = service.http.get(f"/v1/maps/{map_id}").json()
    assert state["status"] == "finished" and state["builds"] == 1
    assert service.redis.hget(keys.map_record(map_id), "runs") == b"1"


def test_progress_is_visible_while_a_map_builds(service: Service) -> None:
    """The whole Helsinki extract at 1 m/px (~1.7 Mpx): stages and 0 < progress < 1."""
    body = {
        "bbox": {"south": 60.1642, "west": 24.9352, "north": 60.1791, "east": 24.9534},
        "gsd_m": 1.0,
        "weights": weights_for("progress"),
    }
    map_id = service.http.post("/v1/maps", json=body).json()["map_id"]
    seen: list[tuple[str, str | None, float]] = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        s = service.http.get(f"/v1/maps/{map_id}").json()
        seen.append((s["status"], s["stage"], s["progress"]))
        if s["status"] in ("finished", "failed"):
            break
        time.sleep(0.02)
    assert seen[-1][0] == "finished", seen[-1]
    running = [(stage, p) for status, stage, p in seen if status == "running"]
    assert any(0.0 < p < 1.0 for _, p in running), seen
    stages = {stage for stage, _ in running}
    print(f"\nstages seen while building: {sorted(s or '' for s in stages)}")
    assert len(stages) >= 3
    progress = [p for _, p in running]
    assert progress == sorted(progress), "progress never goes back"


def test_overpass_source_from_a_local_endpoint(service: Service, tiny_osm: Any) -> None:
    doc = json.loads(Path(tiny_osm.json_geom).read_text())
    nodes = [e for e in doc["elements"] if e["type"] == "node"]
    lats, lons = [n["lat"] for n in nodes], [n["lon"] for n in nodes]
    bbox = {"south": min(lats), "west": min(lons), "north": max(lats), "east": max(lons)}
    asked = len(service.overpass.requests)
    body = {
        "source": "overpass",
        "bbox": bbox,
        "gsd_m": 1.0,
        "weights": weights_for("overpass"),
        "start": {"lat": min(lats) + 0.0002, "lon": min(lons) + 0.0002},
        "goal": {"lat": max(lats) - 0.0002, "lon": max(lons) - 0.0002},
    }
    r = service.http.post("/v1/missions", json=body)
    assert r.status_code == 202, r.text
    done = service.wait(f"/v1/missions/{r.json()['mission_id']}")
    assert done["status"] == "finished", done
    state = service.http.get(f"/v1/maps/{r.json()['map_id']}").json()
    assert state["source"] == "overpass" and state["metadata"]["source_format"] == "overpass"
    assert state["source_version"].startswith(service.overpass.url + "@")
    shares = state["metadata"]["class_shares"]
    assert shares["safe"] > 0 and shares["danger"] > 0
    assert len(service.overpass.requests) == asked + 1
    query = service.overpass.requests[-1]
    assert query.startswith("data=") and "out+geom" in query


@pytest.mark.parametrize("path", ["classes.tif", "preview.png"])
def test_map_files_wait_for_the_map(service: Service, path: str) -> None:
    body = {"bbox": BBOX, "gsd_m": 2.0, "weights": weights_for(f"files-{path}")}
    map_id = service.http.post("/v1/maps", json=body).json()["map_id"]
    early = service.http.get(f"/v1/maps/{map_id}/{path}")
    assert early.status_code in (200, 409)
    service.wait(f"/v1/maps/{map_id}")
    assert service.http.get(f"/v1/maps/{map_id}/{path}").status_code == 200


def test_a_map_that_left_the_cache_is_built_again_for_new_missions(service: Service) -> None:
    first = service.http.post("/v1/missions", json=mission_body("expired-map")).json()
    assert service.wait(f"/v1/missions/{first['mission_id']}")["status"] == "finished"
    map_id = first["map_id"]
    before = service.redis.hget(keys.map_record(map_id), "blob_classes")
    service.redis.delete(keys.map_record(map_id))  # its record expired
    body = mission_body("expired-map", goal={"lat": 60.1695, "lon": 24.9430})
    second = service.http.post("/v1/missions", json=body).json()
    assert second["map_id"] == map_id
    assert service.wait(f"/v1/missions/{second['mission_id']}")["status"] == "finished"
    assert service.http.get(f"/v1/maps/{map_id}").json()["builds"] == 1
    # content addressed: the rebuilt map is the same blob
    assert service.redis.hget(keys.map_record(map_id), "blob_classes") == before
