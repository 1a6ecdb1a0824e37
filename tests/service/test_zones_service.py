"""Zone sets and flight rules in the service (in process: the API, the real tasks, a real
redis-server): zone upload, tenant scoping, missions that keep prohibited and unauthorised
zones, schedules, a ground risk class, alternatives with the route chosen, and the files the
real readers accept."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import geojson_validator
import numpy as np
import pytest
import shapely
from PIL import Image
from test_zones import circle, ed269, volume269, zone269

from inprocess import InProcess, in_process
from readers import kml_errors, mavsdk_import
from saferoute.export import preview
from saferoute.geo import LatLon
from service_helpers import BBOX, GOAL, START, weights_for
from services.core import routefiles
from services.core.mapcache import CACHE
from services.core.settings import Settings

pytestmark = pytest.mark.filterwarnings("ignore:Using `httpx` with `starlette.testclient`")

WEIGHTS = weights_for("zone-service")  # one map for every mission here
MONDAY_9 = "2026-06-01T09:00:00Z"  # 1 June 2026 is a Monday
MONDAY_12 = "2026-06-01T12:00:00Z"


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Any:
    folder = tmp_path_factory.mktemp("zones-svc")
    with in_process(folder, ("alpha", "bravo"), max_zone_bytes=200_000, max_zones=50) as s:
        yield s


def _upload(s: InProcess, doc: Any, tenant: str = "alpha", name: str = "zones.json") -> Any:
    data = doc if isinstance(doc, bytes) else json.dumps(doc).encode()
    files = {"file": (name, io.BytesIO(data), "application/json")}
    return s.client.post("/v1/zones", files=files, headers=s.headers[tenant])


def _mission(s: InProcess, tenant: str = "alpha", **fields: Any) -> Any:
    body = {"start": START, "goal": GOAL, "bbox": BBOX, "weights": WEIGHTS, **fields}
    return s.client.post("/v1/missions", json=body, headers=s.headers[tenant])


def _get(s: InProcess, path: str, tenant: str = "alpha") -> Any:
    return s.client.get(path, headers=s.headers[tenant])


def _planned(s: InProcess, **fields: Any) -> dict[str, Any]:
    r = _mission(s, **fields)
    assert r.status_code == 202, r.text
    s.run_jobs()
    view: dict[str, Any] = _get(s, f"/v1/missions/{r.json()['mission_id']}").json()
    assert view["status"] in ("finished", "failed"), view
    return view


def _pixels(s: InProcess, view: dict[str, Any], index: int = 0) -> list[LatLon]:
    """The route's optimal pixel path as points (pixel centres)."""
    mid = view["mission_id"]
    doc = _get(s, f"/v1/missions/{mid}/alternatives/{index}/route.json").json()
    loaded = CACHE.get(s.conn, s.settings, view["map_id"])
    assert loaded is not None
    grid = loaded.cmap.grid
    out = []
    for r, c in doc["pixel_path"]:
        lat, lon = grid.to_latlon(c + 0.5, r + 0.5)
        out.append(LatLon(float(lat), float(lon)))
    return out


def _inside(points: list[LatLon], shape: Any) -> int:
    return sum(shape.contains(shapely.Point(p.lon, p.lat)) for p in points)


@pytest.fixture(scope="module")
def baseline(svc: InProcess) -> dict[str, Any]:
    view = _planned(svc)
    assert view["status"] == "finished", view
    return view


@pytest.fixture(scope="module")
def on_route(svc: InProcess, baseline: dict[str, Any]) -> LatLon:
    """A point halfway along the baseline route: a zone there lies across it."""
    pts = _pixels(svc, baseline)
    return pts[len(pts) // 2]


def _zone(ident: str, restriction: str, at: LatLon, **kw: Any) -> dict[str, Any]:
    return zone269(ident, restriction, [volume269(circle(at.lat, at.lon, 40))], **kw)


def _shape(at: LatLon) -> Any:
    from saferoute import zones

    doc = ed269(_zone("X", "PROHIBITED", at))
    return zones.read_bytes(json.dumps(doc).encode()).zones[0].shape


# ---------------------------------------------------------------------------- zone sets


def test_zone_upload_summary_features_and_tenant_scoping(svc: InProcess, on_route: LatLon) -> None:
    doc = ed269(
        _zone("P1", "PROHIBITED", on_route),
        _zone(
            "S1",
            "REQ_AUTHORISATION",
            on_route,
            applicability=[
                {
                    "permanent": "NO",
                    "schedule": [
                        {"day": ["MON"], "startTime": "08:00:00.00Z", "endTime": "10:00:00.00Z"}
                    ],
                }
            ],
        ),
    )
    r = _upload(svc, doc)
    assert r.status_code == 201, r.text
    body = r.json()
    zid, summary = body["zone_set_id"], body["summary"]
    assert zid.startswith("zns-") and summary["zone_set_id"] == zid
    assert summary["zones"] == 2 and summary["format"] == "ED-269"
    assert summary["by_restriction"]["PROHIBITED"] == 1
    assert summary["by_restriction"]["REQ_AUTHORISATION"] == 1
    assert 1 <= summary["active_now"] <= 2
    s, w, n, e = summary["bbox"]
    assert s < on_route.lat < n and w < on_route.lon < e
    assert _upload(svc, doc).json()["zone_set_id"] == zid, "the same file, the same set"
    got = _get(svc, f"/v1/zones/{zid}")
    assert got.status_code == 200, got.text
    features = got.json()["features"]
    assert geojson_validator.validate_structure(features, check_crs=True) == {}
    assert geojson_validator.validate_geometries(features)["invalid"] == {}
    props = [f["properties"] for f in features["features"]]
    assert [p["id"] for p in props] == ["P1", "S1"]
    assert props[0]["restriction"] == "PROHIBITED" and props[0]["advisory"] is False
    assert props[0]["lower_m"] == 0 and props[0]["upper_m"] == 120
    # another tenant sees nothing of it, and cannot fly with it
    assert _get(svc, f"/v1/zones/{zid}", "bravo").status_code == 404
    theirs = _mission(svc, "bravo", zones=[zid])
    assert theirs.status_code == 422, theirs.text
    (err,) = theirs.json()["detail"]
    assert err["loc"] == ["body", "zones", 0] and zid in err["msg"]
    unknown = _mission(svc, zones=["zns-" + "0" * 32])
    assert unknown.status_code == 422 and "zns-" + "0" * 32 in unknown.text
    # inside a batch too, located at the mission
    plain = {"start": START, "goal": GOAL, "bbox": BBOX, "weights": WEIGHTS}
    batch = {"missions": [plain, {**plain, "zones": [zid]}]}
    r = svc.client.post("/v1/batches", json=batch, headers=svc.headers["bravo"])
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "missions", 1, "zones", 0]


def _refused(r: Any, *words: str) -> None:
    assert r.status_code == 422, r.text
    text = json.dumps(r.json())
    for w in words:
        assert w in text, (w, text)


def test_hostile_and_malformed_zone_files_are_refused_clearly(
    svc: InProcess, on_route: LatLon
) -> None:
    huge = b'{"features": [' + b" " * 250_000 + b"]}"
    r = _upload(svc, huge)
    assert r.status_code == 413 and "max_zone_bytes" in r.text
    many = ed269(*[_zone(f"Z{i}", "PROHIBITED", on_route) for i in range(51)])
    _refused(_upload(svc, many), "51 zones", "50")
    _refused(_upload(svc, b"{not json"), "not JSON")
    _refused(_upload(svc, b"[1, 2, 3]"), "not a zone file")
    _refused(_upload(svc, b"[" * 100_000 + b"]" * 100_000))
    bad = ed269(_zone("W1", "PROHIBITED", on_route))
    bad["features"][0]["restriction"] = 5
    _refused(_upload(svc, bad), "W1", "restriction")
    geometry = ed269(_zone("G1", "PROHIBITED", on_route))
    geometry["features"][0]["geometry"] = "a string"
    _refused(_upload(svc, geometry), "G1", "geometry")
    nan = b'{"features": [{"identifier": "N1", "geometry": [{"lowerLimit": NaN}]}]}'
    assert _upload(svc, nan).status_code == 422
    # a body past the edge's upload limit never reaches the route
    over = svc.settings.max_upload_bytes + 1
    r = _upload(svc, b"{" + b" " * over + b"}")
    assert r.status_code == 413


def test_server_wide_zone_files_are_validated_without_leaking_paths(tmp_path: Path) -> None:
    from pydantic import ValidationError

    secret = tmp_path / "s3cr3t-folder"
    secret.mkdir()
    with pytest.raises(ValidationError) as missing:
        Settings(zone_files=str(secret / "nope.json"))  # type: ignore[arg-type]
    assert "SAFEROUTE_ZONE_FILES entry 1" in str(missing.value)
    assert "s3cr3t" not in str(missing.value)
    broken = secret / "national.json"
    broken.write_text('{"features": [{"identifier": "B1", "restriction": "NOPE"}]}')
    with pytest.raises(ValidationError) as bad:
        Settings(zone_files=str(broken))  # type: ignore[arg-type]
    assert "entry 1" in str(bad.value) and "B1" in str(bad.value)
    assert "s3cr3t" not in str(bad.value)


# ---------------------------------------------------------------------------- missions


def test_prohibited_zone_is_routed_around_with_exclusion_fences(
    svc: InProcess, baseline: dict[str, Any], on_route: LatLon, tmp_path: Path
) -> None:
    shape = _shape(on_route)
    assert _inside(_pixels(svc, baseline), shape) > 0, "the baseline crosses the zone"
    zid = _upload(svc, ed269(_zone("P1", "PROHIBITED", on_route))).json()["zone_set_id"]
    view = _planned(svc, zones=[zid])
    assert view["status"] == "finished", view
    assert _inside(_pixels(svc, view), shape) == 0, "no route pixel inside the zone"
    receipt = view["receipt"]
    assert {"zones", "obstacles", "ground_risk"} <= set(receipt), receipt.keys()
    mid = view["mission_id"]
    plan = _get(svc, f"/v1/missions/{mid}/route.plan")
    (tmp_path / "route.plan").write_bytes(plan.content)
    fence = json.loads(plan.content)["geoFence"]["polygons"]
    assert any(not p["inclusion"] for p in fence), fence
    from readers import MavsdkImporter

    with MavsdkImporter() as importer:
        got = importer.import_file(tmp_path / "route.plan", "plan").geofence
    assert {g.command for g in got} == {5001, 5002}, "corridor and exclusion imported"
    gj = _get(svc, f"/v1/missions/{mid}/route.geojson").json()
    zones_drawn = [f for f in gj["features"] if f["properties"].get("restriction")]
    assert zones_drawn and zones_drawn[0]["properties"]["id"] == "P1"
    # the PNG, drawn on its first request from the route document, draws the zone too
    doc = _get(svc, f"/v1/missions/{mid}/route.json").json()
    assert [z["properties"]["id"] for z in doc["zones"]] == ["P1"]
    png = np.asarray(Image.open(io.BytesIO(_get(svc, f"/v1/missions/{mid}/route.png").content)))
    cmap = routefiles.map_of(svc.conn, svc.settings, doc["map_id"])
    mission, path = routefiles.mission_of(doc), np.asarray(doc["pixel_path"])
    assert np.array_equal(
        png[..., :3], preview.render(mission, cmap, path, routefiles.zones_of(doc))
    )
    assert not np.array_equal(png[..., :3], preview.render(mission, cmap, path)), "zone drawn"
    # a start inside the zone: the mission fails naming it, never a traceback
    inside = {"lat": on_route.lat, "lon": on_route.lon}
    failed = _planned(svc, zones=[zid], start=inside)
    assert failed["status"] == "failed" and "P1" in failed["error"], failed


def test_authorisation_and_schedule_decide_whether_a_zone_blocks(
    svc: InProcess, baseline: dict[str, Any], on_route: LatLon
) -> None:
    shape = _shape(on_route)
    schedule = [
        {
            "permanent": "NO",
            "schedule": [{"day": ["MON"], "startTime": "08:00:00.00Z", "endTime": "10:00:00.00Z"}],
        }
    ]
    doc = ed269(_zone("A1", "REQ_AUTHORISATION", on_route, applicability=schedule))
    zid = _upload(svc, doc).json()["zone_set_id"]
    blocked = _planned(svc, zones=[zid], departure=MONDAY_9)
    assert blocked["status"] == "finished", blocked
    assert _inside(_pixels(svc, blocked), shape) == 0, "unauthorised: kept out"
    (entry,) = blocked["receipt"]["zones"]["zones"]
    assert entry["id"] == "A1" and entry["authorised"] is False
    typo = _mission(svc, zones=[zid], departure=MONDAY_9, authorisations=["A1", "A7"])
    _refused(typo, "'A7' names no", "A1")
    assert typo.json()["detail"][0]["loc"] == ["body", "authorisations", 1]
    allowed = _planned(svc, zones=[zid], departure=MONDAY_9, authorisations=["A1"])
    assert allowed["status"] == "finished", allowed
    assert _inside(_pixels(svc, allowed), shape) > 0, "authorised: flown through"
    later = _planned(svc, zones=[zid], departure=MONDAY_12)
    assert later["status"] == "finished", later
    assert _inside(_pixels(svc, later), shape) > 0, "outside its schedule the zone is inactive"
    assert later["request"]["rules"]["departure"] == "2026-06-01T12:00:00+00:00"


def test_bad_rule_fields_are_422s(svc: InProcess) -> None:
    for fields, word in [
        ({"departure": "tomorrow"}, "ISO 8601"),
        ({"departure": "2026-06-01T09:00:00"}, "zone"),
        ({"risk": "vibes"}, "risk"),
        ({"max_igrc": 0}, "max_igrc"),
        ({"max_igrc": "3"}, "max_igrc"),
        ({"alternatives": 6}, "alternatives"),
        ({"clearance_m": -1.0}, "clearance_m"),
        ({"uas": {"dimension_m": 90.0}}, "Table 2"),
        ({"uas": {"wingspan": 1.0}}, "wingspan"),
        ({"zones": ["not-an-id"]}, "zones"),
    ]:
        _refused(_mission(svc, **fields), word)


def test_max_igrc_plans_within_the_class_or_names_the_densest_place(svc: InProcess) -> None:
    view = _planned(svc, max_igrc=7, risk="blend", departure="2026-06-01T12:00:00Z")
    assert view["status"] == "finished", view
    gr = view["receipt"]["ground_risk"]
    assert gr["igrc"] <= 7 and gr["max_igrc"] == 7 and gr["risk_model"] == "blend", gr
    assert gr["population"]["method"] == "osm-population/1", "the map carries its population"
    # the goal lies in a denser cell: no route keeps iGRC 6, and the error says where
    six = _planned(svc, max_igrc=6, risk="blend", departure="2026-06-01T12:00:00Z")
    assert six["status"] == "failed", six
    error = six["error"]
    assert "the goal" in error and "iGRC 7 > the maximum 6" in error, error
    assert "cell at 60.1" in error and "people/km^2" in error, error


def test_alternatives_have_their_files_and_the_choice_switches_the_route(
    svc: InProcess, tmp_path: Path
) -> None:
    view = _planned(svc, alternatives=3)
    assert view["status"] == "finished", view
    alts = view["alternatives"]
    assert len(alts) >= 2 and [a["index"] for a in alts] == list(range(len(alts)))
    assert view["chosen"] == 0 and alts[0]["receipt"] == view["receipt"]
    mid = view["mission_id"]
    paths = []
    for a in alts:
        links = a["links"]
        for fmt in ("geojson", "kml", "plan", "waypoints", "png", "json"):
            assert links[fmt].endswith(f"/alternatives/{a['index']}/route.{fmt}")
        files = {f: _get(svc, links[f]).content for f in ("geojson", "kml", "plan", "waypoints")}
        gj = json.loads(files["geojson"])
        assert geojson_validator.validate_structure(gj, check_crs=True) == {}
        assert kml_errors(files["kml"]) == []
        for fmt in ("plan", "waypoints"):
            (tmp_path / f"a.{fmt}").write_bytes(files[fmt])
            assert len(mavsdk_import(tmp_path / f"a.{fmt}", fmt)) >= 3  # type: ignore[arg-type]
        paths.append(json.loads(_get(svc, links["json"]).content)["pixel_path"])
    assert len({json.dumps(p) for p in paths}) == len(paths), "distinct routes"
    primary = _get(svc, f"/v1/missions/{mid}/route.geojson").json()
    lines = [f for f in primary["features"] if f["geometry"]["type"] == "LineString"]
    assert len(lines) >= len(alts), "the primary's GeoJSON carries the alternatives"
    # choosing: the served route switches; bad index 422; other tenant 404
    r = svc.client.post(
        f"/v1/missions/{mid}/choice", json={"alternative": 1}, headers=svc.headers["alpha"]
    )
    assert r.status_code == 200 and r.json()["chosen"] == 1, r.text
    served = _get(svc, f"/v1/missions/{mid}/route.json").content
    assert served == _get(svc, alts[1]["links"]["json"]).content
    assert _get(svc, f"/v1/missions/{mid}").json()["chosen"] == 1
    r = svc.client.post(
        f"/v1/missions/{mid}/choice", json={"alternative": 9}, headers=svc.headers["alpha"]
    )
    assert r.status_code == 422 and "0.." in r.text
    r = svc.client.post(
        f"/v1/missions/{mid}/choice", json={"alternative": 0}, headers=svc.headers["bravo"]
    )
    assert r.status_code == 404
    queued = _mission(svc, alternatives=2, clearance_m=12.5)
    qid = queued.json()["mission_id"]
    r = svc.client.post(
        f"/v1/missions/{qid}/choice", json={"alternative": 0}, headers=svc.headers["alpha"]
    )
    assert r.status_code == 409, r.text
    svc.run_jobs()


def test_server_wide_zone_sets_apply_to_every_mission(
    svc: InProcess, on_route: LatLon, tmp_path: Path
) -> None:
    """``SAFEROUTE_ZONE_FILES`` as the settings hold it (this process's settings are the ones
    the API and the tasks read): a mission that names no zone set keeps the server's."""
    national = tmp_path / "national.json"
    national.write_text(json.dumps(ed269(_zone("NAT-1", "PROHIBITED", on_route))))
    before = svc.settings.zone_files
    svc.settings.zone_files = [national]
    try:
        view = _planned(svc, clearance_m=11.0)  # a mission of its own
    finally:
        svc.settings.zone_files = before
    assert view["status"] == "finished", view
    assert [z["id"] for z in view["receipt"]["zones"]["zones"]] == ["NAT-1"]
    assert _inside(_pixels(svc, view), _shape(on_route)) == 0
    assert view["request"]["rules"]["zones"][0]["id"] == "server:national.json"


def test_a_map_cached_without_layers_is_never_the_map_of_a_new_mission(svc: InProcess) -> None:
    from dataclasses import replace

    from services.core import sources
    from services.core.sources import OSM_LAYERS, MapSpec

    r = _mission(svc, clearance_m=9.0)
    spec = MapSpec.from_json(svc.conn.hget(f"sr:mission:{r.json()['mission_id']}", "map_spec"))
    assert spec.layers == OSM_LAYERS and spec.has_population
    old = replace(spec, layers="")  # as maps were filed before they carried layers
    assert old.map_id != spec.map_id, "the layers are part of the content address"
    again = json.loads(old.to_json())
    assert "layers" not in again and MapSpec.from_json(old.to_json()).map_id == old.map_id
    assert sources.MapSpec.from_json(spec.to_json()) == spec
    svc.run_jobs()
