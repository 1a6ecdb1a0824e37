"""Missions end to end over HTTP: files the real readers accept, idempotency, failures."""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime, timedelta
from pathlib import Path

import geojson_validator
from rq.job import Job
from test_utm import Declaration, Volumes, check_f3548, parse_details
from test_wpml import NS, read_points, unpack

from readers import kml_errors, mavsdk_import
from saferoute import export, missionfile, timing
from saferoute.export.intent import TIME_BUFFER_S
from saferoute.geo import LatLon
from saferoute.mission import Mission
from service_helpers import BBOX, GOAL, START, Service, mission_body
from services.core import keys


def test_mission_end_to_end_files_load_in_real_readers(service: Service, tmp_path: Path) -> None:
    r = service.http.post("/v1/missions", json=mission_body("e2e"))
    assert r.status_code == 202, r.text
    accepted = r.json()
    assert accepted["status"] in ("queued", "running")
    done = service.wait(f"/v1/missions/{accepted['mission_id']}")
    assert done["status"] == "finished", done
    assert done["progress"] == 1.0 and done["error"] is None
    receipt = done["receipt"]
    assert receipt["route"]["cost"] <= receipt["straight"]["cost"]
    assert done["request"]["start"] == START and done["request"]["goal"] == GOAL

    files = {}
    for fmt in ("geojson", "kml", "waypoints", "plan", "png", "oi.json", "fb.json", "kmz", "json"):
        resp = service.http.get(f"/v1/missions/{accepted['mission_id']}/route.{fmt}")
        assert resp.status_code == 200, (fmt, resp.text)
        files[fmt] = resp.content
        (tmp_path / f"route.{fmt}").write_bytes(resp.content)

    # every format the library writes is served, with its media type, new ones included
    for ext in export.FORMATS:
        resp = service.http.get(done["links"][f"route_{ext.lstrip('.').replace('.', '_')}"])
        assert resp.status_code == 200, (ext, resp.text)
        assert resp.headers["content-type"].split(";")[0] == export.media_type(ext).split(";")[0]

    wps = mavsdk_import(tmp_path / "route.waypoints", "waypoints")
    plan = mavsdk_import(tmp_path / "route.plan", "plan")
    assert len(wps) >= 4 and len(plan) >= 3
    assert {i.command for i in wps} >= {16, 22, 21}
    lat0, lon0 = wps[-1].x / 1e7, wps[-1].y / 1e7
    assert abs(lat0 - GOAL["lat"]) < 1e-6 and abs(lon0 - GOAL["lon"]) < 1e-6
    assert kml_errors(files["kml"]) == []
    gj = json.loads(files["geojson"])
    assert geojson_validator.validate_structure(gj, check_crs=True) == {}
    assert geojson_validator.validate_geometries(gj)["invalid"] == {}
    lon, lat, _ = gj["features"][0]["geometry"]["coordinates"][0]
    assert (lat, lon) == (START["lat"], START["lon"])
    assert files["png"].startswith(b"\x89PNG\r\n\x1a\n")
    doc = json.loads(files["json"])
    assert doc["receipt"] == receipt
    assert len(doc["pixel_path"]) > len(doc["mission"]["waypoints"]) >= 2
    route = [LatLon(p["lat"], p["lon"]) for p in doc["mission"]["waypoints"]]
    details = parse_details(files["oi.json"].decode())
    check_f3548(details)
    # the departure is when the worker rendered the files; the windows open a buffer before
    departure = details.volumes[0].time_start.value.datetime + timedelta(seconds=TIME_BUFFER_S)
    m = Mission(tuple(route), doc["mission"]["altitude_m"], doc["mission"]["speed_mps"])
    vols = Volumes(details)
    for p, t in zip(route, timing.leg_times(m), strict=True):
        assert vols.inside(p, m.altitude_m, departure + timedelta(seconds=t))
    Declaration().load(json.loads(files["fb.json"]))
    _, waylines = unpack(files["kmz"])
    folder = waylines.find("kml:Document/kml:Folder", NS)
    kmz_points = [p for _, p in read_points(folder)] if folder is not None else []
    assert kmz_points == [LatLon(round(p.lat, 7), round(p.lon, 7)) for p in route]
    links = service.http.get(f"/v1/missions/{accepted['mission_id']}").json()["links"]
    assert links["route_oi_json"].endswith("/route.oi.json") and links["route_kmz"]


def test_same_request_twice_is_one_mission_and_one_job(service: Service) -> None:
    body = mission_body("idempotent")
    first = service.http.post("/v1/missions", json=body).json()
    # same request, other key order and explicit defaults: the canonical request is equal
    again = service.http.post(
        "/v1/missions",
        json={"speed_mps": 8.0, "altitude_m": 50.0, **dict(reversed(list(body.items())))},
    ).json()
    assert again["mission_id"] == first["mission_id"]
    assert (first["created"], again["created"]) == (True, False)
    done = service.wait(f"/v1/missions/{first['mission_id']}")
    assert done["status"] == "finished"
    after = service.http.post("/v1/missions", json=body).json()
    assert after == {**first, "created": False, "status": "finished"}
    record = keys.mission_record(first["mission_id"])
    assert service.redis.hget(record, "runs") == b"1"
    assert not Job.exists(first["mission_id"], connection=service.redis)


def test_concurrent_identical_submissions_create_one_mission(service: Service) -> None:
    body = mission_body("concurrent-idempotent", goal={"lat": 60.1705, "lon": 24.9420})
    with ThreadPoolExecutor(8) as pool:
        answers = list(pool.map(lambda _: service.http.post("/v1/missions", json=body), range(16)))
    assert {a.status_code for a in answers} == {202}
    ids = {a.json()["mission_id"] for a in answers}
    assert len(ids) == 1
    assert sum(a.json()["created"] for a in answers) == 1
    (mission_id,) = ids
    assert service.wait(f"/v1/missions/{mission_id}")["status"] == "finished"
    assert service.redis.hget(keys.mission_record(mission_id), "runs") == b"1"


def test_start_off_the_map_fails_with_the_reason(service: Service) -> None:
    body = mission_body("off-map", start={"lat": 60.1640, "lon": 24.9380})
    r = service.http.post("/v1/missions", json=body)
    assert r.status_code == 202
    done = service.wait(f"/v1/missions/{r.json()['mission_id']}")
    assert done["status"] == "failed"
    assert "start 60.164000,24.938000 is off the map" in done["error"], done["error"]
    files = service.http.get(f"/v1/missions/{r.json()['mission_id']}/route.geojson")
    assert files.status_code == 409 and "off the map" in files.json()["detail"]


def test_listing_with_status_filter_and_cursor(service: Service) -> None:
    ids = []
    for i in range(3):
        goal = {"lat": GOAL["lat"] - 0.0002 * i, "lon": GOAL["lon"]}
        r = service.http.post("/v1/missions", json=mission_body("listing", goal=goal))
        ids.append(r.json()["mission_id"])
    for mid in ids:
        service.wait(f"/v1/missions/{mid}")
    page1 = service.http.get("/v1/missions", params={"status": "finished", "limit": 2}).json()
    assert len(page1["items"]) == 2 and page1["next_cursor"]
    assert all(i["status"] == "finished" for i in page1["items"])
    page2 = service.http.get(
        "/v1/missions", params={"status": "finished", "limit": 2, "cursor": page1["next_cursor"]}
    ).json()
    first_ids = {i["mission_id"] for i in page1["items"]}
    assert first_ids.isdisjoint(i["mission_id"] for i in page2["items"])
    newest = service.http.get("/v1/missions", params={"limit": 3}).json()["items"]
    assert [i["mission_id"] for i in newest] == ids[::-1]
    bad = service.http.get("/v1/missions", params={"status": "lost"})
    assert bad.status_code == 422


def test_bbox_example_is_in_the_extract(service: Service) -> None:
    """The OpenAPI examples must work as given."""
    spec = service.http.get("/openapi.json").json()
    example = spec["components"]["schemas"]["MapRequest"]["examples"][0]
    assert example["bbox"] == BBOX
    r = service.http.post("/v1/maps", json=example)
    assert r.status_code == 202, r.text


def test_zones_and_alternatives_end_to_end(service: Service, tmp_path: Path) -> None:
    """Through the real processes: a zone set uploaded, a mission that keeps it with two
    alternatives, the choice, and the chosen route's files in the real readers."""
    from test_zones import circle, ed269, volume269, zone269

    mid_lat, mid_lon = 60.16915, 24.9412  # between START and GOAL, on the direct way
    doc = ed269(zone269("E2E-P", "PROHIBITED", [volume269(circle(mid_lat, mid_lon, 30))]))
    up = service.http.post("/v1/zones", files={"file": ("fin.json", json.dumps(doc).encode())})
    assert up.status_code == 201, up.text
    zid = up.json()["zone_set_id"]
    assert service.other.get(f"/v1/zones/{zid}").status_code == 404
    body = mission_body("e2e-zones", zones=[zid], alternatives=2, departure="2026-06-01T09:00Z")
    r = service.http.post("/v1/missions", json=body)
    assert r.status_code == 202, r.text
    mid = r.json()["mission_id"]
    done = service.wait(f"/v1/missions/{mid}", timeout_s=180)
    assert done["status"] == "finished", done
    assert [z["id"] for z in done["receipt"]["zones"]["zones"]] == ["E2E-P"]
    assert {"obstacles", "ground_risk"} <= set(done["receipt"])
    alts = done["alternatives"]
    assert len(alts) == 2 and done["chosen"] == 0
    chose = service.http.post(f"/v1/missions/{mid}/choice", json={"alternative": 1})
    assert chose.status_code == 200 and chose.json()["chosen"] == 1, chose.text
    plan = service.http.get(f"/v1/missions/{mid}/route.plan").content
    assert plan == service.http.get(alts[1]["links"]["plan"]).content
    (tmp_path / "chosen.plan").write_bytes(plan)
    assert len(mavsdk_import(tmp_path / "chosen.plan", "plan")) >= 3
    kml = service.http.get(f"/v1/missions/{mid}/alternatives/0/route.kml").content
    assert kml_errors(kml) == []
    # the UTM files are timed from the mission's departure, not from when they were rendered
    oi = parse_details(service.http.get(f"/v1/missions/{mid}/route.oi.json").text)
    opens = oi.volumes[0].time_start.value.datetime + timedelta(seconds=TIME_BUFFER_S)
    assert opens == datetime(2026, 6, 1, 9, 0, tzinfo=UTC), opens
    # the upload flies the chosen route, with the .plan's exclusion fences
    from test_uploads import _received

    up = service.http.post(f"/v1/missions/{mid}/upload", json={"vehicle": "sim"})
    assert up.status_code == 202, up.text
    sent = service.wait(up.json()["links"]["self"], timeout_s=120)
    assert sent["status"] == "finished", sent
    wp = service.http.get(f"/v1/missions/{mid}/route.waypoints").content
    expected = missionfile.parse(wp, ".waypoints").items
    sim = service.vehicles["sim"]
    assert _received(sim) == [(i.seq, i.frame, i.command, i.x, i.y, i.z) for i in expected]
    exclusions = [p for p in json.loads(plan)["geoFence"]["polygons"] if not p["inclusion"]]
    fences = [
        p for _, p, *_ in sim.incoming if p.mission_items and p.mission_items[0].mission_type == 1
    ]
    commands = {i.command for i in fences[-1].mission_items}
    assert (5002 in commands) == bool(exclusions), (commands, exclusions)
