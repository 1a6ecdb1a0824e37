"""The endpoints behind the dashboard: the page itself at ``/`` (no key needed), the weight
layer and the georeference of a map, and the frames of a replay."""

from __future__ import annotations

import io

import httpx
import numpy as np
import rasterio
from PIL import Image
from pyproj import Transformer

from saferoute.export.preview import overlay_rgba
from service_helpers import (
    API_KEY,
    BBOX,
    START,
    Service,
    mission_body,
    tracks_csv,
    weights_for,
)


def _finished_map(service: Service, name: str) -> str:
    r = service.http.post("/v1/maps", json={"bbox": BBOX, "weights": weights_for(name)})
    assert r.status_code == 202, r.text
    map_id: str = r.json()["map_id"]
    assert service.wait(f"/v1/maps/{map_id}", timeout_s=120)["status"] == "finished"
    return map_id


def test_the_page_and_its_scripts_are_served_without_a_key(service: Service) -> None:
    with httpx.Client(base_url=service.url, timeout=10) as http:
        page = http.get("/")
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        assert "<title>saferoute dashboard</title>" in page.text
        script = http.get("/js/main.js")
        assert script.status_code == 200 and "javascript" in script.headers["content-type"]
        assert http.get("/dashboard.css").status_code == 200
        # the data behind the page is not
        assert http.get("/v1/missions").status_code == 401
        keyed = http.get("/v1/missions", headers={"X-API-Key": API_KEY})
        assert keyed.status_code == 200
        assert http.get("/no-such-file.js").status_code == 404
        # the API's own pages are still its own
        assert http.get("/docs").status_code == 200 and http.get("/healthz").json()
        assert http.get("/openapi.json").json()["paths"]["/v1/replays/{replay_id}/frames"]


def test_weights_layer_is_the_class_map_in_the_papers_colours(service: Service) -> None:
    map_id = _finished_map(service, "dashboard-weights")
    r = service.http.get(f"/v1/maps/{map_id}/weights.png")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    layer = np.asarray(Image.open(io.BytesIO(r.content)))
    cog = service.http.get(f"/v1/maps/{map_id}/classes.tif").content
    with rasterio.MemoryFile(cog) as mem, mem.open() as src:
        classes = src.read(1)
    assert layer.shape == (*classes.shape, 4)
    np.testing.assert_array_equal(layer, overlay_rgba(classes))
    # every class of a city block is there: red roads, transparent neutral, green roofs
    colours = {tuple(int(v) for v in p) for p in layer.reshape(-1, 4)}
    assert {(215, 48, 39, 255), (160, 160, 160, 0), (26, 152, 80, 140)} <= colours


def test_georef_places_a_point_where_the_map_file_does(service: Service) -> None:
    map_id = _finished_map(service, "dashboard-georef")
    g = service.http.get(f"/v1/maps/{map_id}/georef").json()
    cog = service.http.get(f"/v1/maps/{map_id}/classes.tif").content
    with rasterio.MemoryFile(cog) as mem, mem.open() as src:
        assert (g["width"], g["height"]) == (src.width, src.height)
        assert abs(g["gsd_m"] - src.res[0]) < 1e-9
        to_map = Transformer.from_crs("EPSG:4326", src.crs, always_xy=True)
        x, y = to_map.transform(START["lon"], START["lat"])
        col, row = ~src.transform @ (x, y)  # continuous, from the outer corner of pixel 0
    col, row = col - 0.5, row - 0.5  # our pixel centres sit at integers
    a, b, c, d, e, f = g["to_pixel"]
    lon, lat = START["lon"], START["lat"]
    assert abs(a * lon + b * lat + c - col) < 0.05 and abs(d * lon + e * lat + f - row) < 0.05
    assert g["max_error_m"] < 0.05 and g["base_rgb"] == [160, 160, 160]
    south, west, north, east = g["bbox"]
    assert south <= BBOX["south"] and north >= BBOX["north"] and west <= BBOX["west"]


def test_map_layers_refuse_unknown_and_unfinished_maps(service: Service) -> None:
    nobody = "map-" + "0" * 32
    assert service.http.get(f"/v1/maps/{nobody}/weights.png").status_code == 404
    assert service.http.get(f"/v1/maps/{nobody}/georef").status_code == 404
    assert service.http.get("/v1/maps/not-a-map/georef").status_code == 422


def test_replay_frames_follow_the_flight(service: Service) -> None:
    r = service.http.post("/v1/missions", json=mission_body("dashboard-frames"))
    mission_id = r.json()["mission_id"]
    assert service.wait(f"/v1/missions/{mission_id}")["status"] == "finished"
    sent = service.http.post(
        f"/v1/missions/{mission_id}/replays",
        data={"strategy": "dynamic"},
        files={"tracks": ("t.csv", tracks_csv())},
    )
    assert sent.status_code == 202, sent.text
    replay_id = sent.json()["replay_id"]
    done = service.wait(f"/v1/replays/{replay_id}", timeout_s=120)
    assert done["status"] == "finished", done
    doc = service.http.get(f"/v1/replays/{replay_id}/frames").json()
    frames, m = doc["frames"], done["metrics"]
    assert len(frames) == m["frames"]
    assert sum(f["replanned"] for f in frames) == m["replans"]
    assert "path" in frames[0] and doc["gsd_m"] == 1.0
    seen = sum(sum(o[4] == 1.0 for o in f["objects"]) for f in frames)
    assert seen == m["objects_seen"]  # every object in the footprint is within the 120 m listed

    bad = service.http.post(
        f"/v1/missions/{mission_id}/replays",
        data={"strategy": "static"},
        files={"tracks": ("t.csv", b"track_id,time_s,lat,lon\np1,0,abc,24.94\n")},
    )
    # bad tracks are refused when sent, with their line (no replay to fail later)
    assert bad.status_code == 422 and "line 2" in bad.text, bad.text
    # the frames are the tenant's: another tenant, or an unknown id, gets a 404
    assert service.other.get(f"/v1/replays/{replay_id}/frames").status_code == 404
    assert service.http.get("/v1/replays/rpl-" + "0" * 32 + "/frames").status_code == 404
