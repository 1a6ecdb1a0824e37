"""City-wide maps in the service: a map above ``max_map_pixels`` is built as tiles (its
obstacles baked in), planned on by the workers with the library's city-wide search, and its
route files and map endpoints are bounded or refused by name. Small on purpose: the test map
is the Helsinki sample at 1 m/px with ``max_map_pixels`` lowered below it, in 64 px tiles."""

from __future__ import annotations

import io
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

from inprocess import InProcess, in_process
from saferoute import mapbuild, obstacles, planner, tiledrules, tiles
from saferoute.classes import Weights
from saferoute.geo import BBox, LatLon
from service_helpers import BBOX, GOAL, START, mission_body, tracks_csv, weights_for
from services.core import blobgc, blobs, keys, tiledmaps
from services.core.sources import OSM_LAYERS, MapSpec

pytestmark = pytest.mark.filterwarnings("ignore:Using `httpx` with `starlette.testclient`")


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Any:
    with in_process(
        tmp_path_factory.mktemp("city"),
        ("alpha",),
        max_map_pixels=100_000,
        max_tiled_map_pixels=2_000_000,
        tiled_tile_px=64,
        blobs_gc_grace_s=1,
    ) as s:
        yield s


def _post(s: InProcess, path: str, body: Any) -> Any:
    return s.client.post(path, json=body, headers=s.headers["alpha"])


def _get(s: InProcess, path: str) -> Any:
    return s.client.get(path, headers=s.headers["alpha"])


WEIGHTS = weights_for("city")


@pytest.fixture(scope="module")
def ends(svc: InProcess) -> dict[str, Any]:
    """Start and goal on ground the tiled map lets a route cross (near START and GOAL: the
    baked envelope covers every building)."""
    r = _post(svc, "/v1/maps", {"bbox": BBOX, "gsd_m": 1.0, "weights": WEIGHTS})
    assert r.status_code == 202, r.text
    svc.run_jobs()
    tmap = tiledmaps.open_finished(svc.conn, svc.settings, r.json()["map_id"])
    assert tmap is not None
    classes = tmap.to_classmap().classes
    # the largest 8-connected passable region (a courtyard may be closed off)
    labels, n = ndimage.label(np.isfinite(tmap.weights.lut()[classes]), np.ones((3, 3)))
    assert n >= 1
    biggest = 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
    ok = np.argwhere(labels == biggest)
    out: dict[str, Any] = {}
    for name, p in (("start", START), ("goal", GOAL)):
        col, row = tmap.grid.to_pixel(p["lat"], p["lon"])
        r0, c0 = ok[np.argmin((ok[:, 0] - row) ** 2 + (ok[:, 1] - col) ** 2)]
        lat, lon = tmap.grid.to_latlon(float(c0), float(r0))
        out[name] = {"lat": lat, "lon": lon}
    return out


def _mission(s: InProcess, ends: dict[str, Any], **kw: Any) -> dict[str, Any]:
    r = _post(s, "/v1/missions", mission_body("city", weights=WEIGHTS, **ends, **kw))
    assert r.status_code == 202, r.text
    s.run_jobs()
    view: dict[str, Any] = _get(s, f"/v1/missions/{r.json()['mission_id']}").json()
    return view


def _untiled(s: InProcess, map_id: str) -> Any:
    """The same map built by the library alone, obstacles baked as the mapper bakes them."""
    spec = MapSpec.from_json(s.conn.hget(keys.map_record(map_id), "spec"))  # type: ignore[arg-type]
    assert spec.layers == OSM_LAYERS
    cmap = mapbuild.build_from_file(
        s.settings.extracts_folder() / spec.source_name,
        BBox(*spec.bbox),
        spec.gsd_m,
        Weights.from_dict(spec.weights),
        10**7,
        layers=[obstacles.ObstacleSource()],
    )
    return cmap, tiledrules.bake_obstacles(cmap, s.settings.tiled_obstacle_lateral_m)


def test_a_mission_on_a_tiled_map_is_the_librarys_optimum_on_the_untiled_map(
    svc: InProcess, ends: dict[str, Any]
) -> None:
    done = _mission(svc, ends)
    assert done["status"] == "finished", done.get("error")
    map_id = done["map_id"]
    record = svc.conn.hgetall(keys.map_record(map_id))
    assert b"blob_classes" not in record and tiledmaps.FIELD.encode() in record
    store = blobs.store(svc.settings)
    tmap = tiledmaps.open_map(store, record[tiledmaps.FIELD.encode()].decode())
    assert tmap.index.tile_px == 64 and len(tmap.index.tiles) > 20
    receipt = done["receipt"]
    assert receipt["planner"]["exact"] is True and receipt["planner"]["mode"] == "exact"
    assert receipt["obstacles"]["known"] is True

    cmap, baked = _untiled(svc, map_id)
    assert np.array_equal(tmap.to_classmap().classes, baked.classes), "the tiles are the map"
    # the baked envelope holds the library's own obstacle rule at the mission's altitude
    env = obstacles.ObstacleConstraint().envelope_at(cmap, done["request"]["altitude_m"], None)
    assert env is not None and env.any()
    assert np.all(baked.classes[env] == tiledrules.BLOCKED)
    # the library's single-file planner on the untiled map: the same optimum
    s_px = baked.grid.pixel_of(LatLon(**ends["start"]))
    g_px = baked.grid.pixel_of(LatLon(**ends["goal"]))
    ref = planner.plan(baked.weight_array(), s_px, g_px, baked.grid.gsd_m)
    assert receipt["optimal_path_cost"] == pytest.approx(ref.cost, abs=1e-3)  # rounded to mm
    path = np.asarray(ref.path)
    assert not np.any(baked.classes[path[:, 0], path[:, 1]] == tiledrules.BLOCKED)

    # the route's files: the PNG is a window read tile by tile; the others as usual
    mid = done["mission_id"]
    png = _get(svc, f"/v1/missions/{mid}/route.png")
    assert png.status_code == 200, png.text
    assert max(Image.open(io.BytesIO(png.content)).size) <= 4096
    assert _get(svc, f"/v1/missions/{mid}/route.plan").status_code == 200
    assert _get(svc, f"/v1/missions/{mid}/route.geojson").status_code == 200

    # the blob collection keeps every tile of a map a live record names
    time.sleep(1.5)  # past the grace period: only being named keeps a blob
    blobgc.collect(svc.conn, svc.settings)
    assert all(store.exists(sha) for sha in tmap.index.tiles)


def test_a_short_route_reads_only_the_tiles_it_touches(
    svc: InProcess, ends: dict[str, Any]
) -> None:
    done = _mission(svc, ends)
    record = svc.conn.hgetall(keys.map_record(done["map_id"]))
    store = blobs.store(svc.settings)
    real = tiledmaps.open_map(store, record[tiledmaps.FIELD.encode()].decode())
    read: set[str] = set()

    def fetch(sha: str, n: int) -> Any:
        read.add(sha)
        return real.fetch(sha, n)

    counted = tiles.TiledMap(real.index, fetch)
    from saferoute import citywide

    pre = tiledmaps.precomputed(svc.conn, svc.settings, done["map_id"], real)
    assert pre is not None, "the mapper stores the coarse grid: no mission averages every tile"
    ok = np.argwhere(np.isfinite(real.weights.lut()[real.to_classmap().classes]))
    a = tuple(int(x) for x in ok[np.argmin(np.abs(ok - [40, 40]).sum(axis=1))])
    b = tuple(int(x) for x in ok[np.argmin(np.abs(ok - [90, 130]).sum(axis=1))])
    metro = citywide.plan_city(counted, a, b, "metro", pre=pre)
    distinct = len(set(real.index.tiles))
    assert 0 < len(read) < distinct / 2, (len(read), distinct)
    read.clear()
    exact = citywide.plan_city(counted, a, b, "exact", pre=pre)
    ref = planner.plan(real.weights.lut()[real.to_classmap().classes], a, b, real.grid.gsd_m)
    assert exact.cost == pytest.approx(ref.cost, rel=1e-9) and exact.exact
    assert metro.cost >= exact.cost * (1 - 1e-9)


def test_what_tiled_maps_do_not_offer_is_refused_by_name(
    svc: InProcess, ends: dict[str, Any]
) -> None:
    done = _mission(svc, ends)
    map_id = done["map_id"]
    for what in ("classes.tif", "layers.tif", "weights.png", "georef", "layers"):
        r = _get(svc, f"/v1/maps/{map_id}/{what}")
        assert r.status_code == 404 and "tiled" in r.json()["detail"], (what, r.text)
    preview = _get(svc, f"/v1/maps/{map_id}/preview.png")
    assert preview.status_code == 200
    assert max(Image.open(io.BytesIO(preview.content)).size) <= 1024
    view = _get(svc, f"/v1/maps/{map_id}").json()
    assert view["sizes"]["tiles_bytes"] > 0
    # checks and replays need the whole map: refused by name, nothing filed
    mid = done["mission_id"]
    waypoints = _get(svc, f"/v1/missions/{mid}/route.waypoints").content
    files = {"mission": ("route.waypoints", waypoints)}
    check = svc.client.post(
        "/v1/checks", data={"map_id": map_id}, files=files, headers=svc.headers["alpha"]
    )
    assert check.status_code == 422 and "tiled" in check.text, check.text
    replay = svc.client.post(
        f"/v1/missions/{mid}/replays",
        data={"strategy": "dynamic"},
        files={"tracks": ("t.csv", tracks_csv(2, 60))},
        headers=svc.headers["alpha"],
    )
    assert replay.status_code == 422 and "tiled" in replay.text, replay.text
    for name, extra, words in (
        ("people", {"risk": "people"}, "risk"),
        ("wide", {"lateral_m": 20}, "lateral_m"),
        ("low", {"altitude_m": 5, "clearance_m": 10}, "clearance_m"),
        ("alts", {"alternatives": 2}, "alternatives"),
    ):
        failed = _mission(svc, ends, **extra)
        assert failed["status"] == "failed", (name, failed)
        assert words in failed["error"] and "tiled" in failed["error"], failed["error"]


def test_a_bbox_over_the_tiled_cap_is_refused_at_once(svc: InProcess) -> None:
    big = {"south": 60.150, "west": 24.900, "north": 60.175, "east": 24.960}
    r = _post(svc, "/v1/missions", mission_body("city-big", bbox=big))
    assert r.status_code == 422 and "limit" in r.text, r.text
    r = _post(svc, "/v1/maps", {"bbox": big, "gsd_m": 1.0})
    assert r.status_code == 422 and "limit" in r.text, r.text


def test_a_tiled_map_on_a_real_s3_server_is_planned_on_in_metro_mode_above_the_exact_cap(
    s3_server: Any, tmp_path: Path, ends: dict[str, Any]
) -> None:
    with in_process(
        tmp_path,
        ("alpha",),
        max_map_pixels=100_000,
        tiled_tile_px=64,
        blobs_s3_url=s3_server.url,
        blobs_retry_s=5,
        tiled_exact_max_pixels=100_000,  # this map is planned in metro mode
    ) as s3svc:
        done = _mission(s3svc, ends)
        assert done["status"] == "finished", done.get("error")
        planner = done["receipt"]["planner"]
        assert planner["mode"] == "metro" and planner["exact"] is False
        assert "not bounded" in planner["gap"]
        png = _get(s3svc, f"/v1/missions/{done['mission_id']}/route.png")
        assert png.status_code == 200
