"""The endpoints behind the dashboard: the page itself at ``/`` (no key needed), the weight
layer and the georeference of a map, and the frames of a replay."""

from __future__ import annotations

import io
from pathlib import Path

import httpx
import numpy as np
import rasterio
from PIL import Image
from pyproj import Transformer

from saferoute import mapfile, population, sora
from saferoute.export.preview import OBSTACLE_PURPLE, POPULATION_RGBA, overlay_rgba
from saferoute.mapfile import ClassMap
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


def _picture(service: Service, url: str, **query: object) -> np.ndarray:
    r = service.http.get(url, params=query)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png"
    return np.asarray(Image.open(io.BytesIO(r.content)).convert("RGBA"))


def _stored_map(service: Service, map_id: str, folder: Path) -> ClassMap:
    """The map as the service serves it: classes.tif and its layers saved side by side."""
    for part, name in (("classes.tif", "m.tif"), ("layers.tif", "m.layers.tif")):
        r = service.http.get(f"/v1/maps/{map_id}/{part}")
        assert r.status_code == 200, r.text
        (folder / name).write_bytes(r.content)
    return mapfile.load(folder / "m.tif")


def test_population_layer_by_hour_in_the_sora_rows(service: Service, tmp_path: Path) -> None:
    map_id = _finished_map(service, "dashboard-population")
    listing = service.http.get(f"/v1/maps/{map_id}/layers").json()
    layers = {layer["name"]: layer for layer in listing["layers"]}
    assert set(layers) == {"obstacles", "population"}
    pop = layers["population"]
    assert pop["url"] == f"/v1/maps/{map_id}/layers/population.png" and pop["hourly"]
    assert pop["unit"] == "people/km2" and pop["source"]["timezone"] == "Europe/Helsinki"
    assert [e["label"] for e in pop["legend"]] == [f"{b} people/km2" for b in sora.BAND_NAMES]
    assert [tuple(e["rgba"]) for e in pop["legend"]] == list(POPULATION_RGBA)

    cmap = _stored_map(service, map_id, tmp_path)
    g = service.http.get(f"/v1/maps/{map_id}/georef").json()
    night = _picture(service, pop["url"], hour=3)
    noon = _picture(service, pop["url"], hour=12, day="weekday")
    assert night.shape == noon.shape == (g["height"], g["width"], 4)
    # each pixel in the colour of its row of Table 2, the density summed here from the layers
    # and the hourly profiles
    rng = np.random.default_rng(7)
    rows = rng.integers(0, g["height"], 400)
    cols = rng.integers(0, g["width"], 400)
    for hour, picture in ((3, night), (12, noon)):
        for r, c in zip(rows, cols, strict=True):
            d = sum(
                population.PROFILES[k]["weekday"][hour]
                * float(cmap.layers[population.layer_name(k)].values[r, c])
                for k in population.COMPONENTS
            )
            assert tuple(picture[r, c]) == POPULATION_RGBA[sora.band(d)], (hour, r, c, d)
    # people move between homes, offices and streets: the hours differ, and so do the days
    assert not np.array_equal(noon, night)
    sunday = _picture(service, pop["url"], hour=12, day="sunday")
    assert not np.array_equal(sunday, noon)


def test_obstacle_layer_shades_what_is_too_tall_for_the_altitude(
    service: Service, tmp_path: Path
) -> None:
    map_id = _finished_map(service, "dashboard-obstacles")
    url = f"/v1/maps/{map_id}/layers/obstacles.png"
    heights = _stored_map(service, map_id, tmp_path).layers["obstacles"].values
    assert heights.max() > 20.0  # central Helsinki: buildings of many heights
    shaded = {}
    for altitude in (15.0, 40.0, 120.0):
        # no lateral margin: exactly the pixels whose top + clearance is above the altitude
        pic = _picture(service, url, altitude_m=altitude, clearance_m=5, lateral_m=0)
        mask = pic[..., 3] > 0
        np.testing.assert_array_equal(mask, heights + 5.0 > altitude)
        assert {tuple(p) for p in pic[mask][:, :3]} <= {OBSTACLE_PURPLE}
        shaded[altitude] = int(mask.sum())
    assert shaded[15.0] > shaded[40.0] and shaded[120.0] == (heights + 5.0 > 120.0).sum()
    # the lateral margin grows the shade by the disc of its radius (1 m pixels here)
    wide = _picture(service, url, altitude_m=15, clearance_m=5, lateral_m=6)[..., 3] > 0
    assert wide.sum() > shaded[15.0]
    tall = heights + 5.0 > 15.0
    r, c = np.nonzero(wide & ~tall)
    tr, tc = np.nonzero(tall)
    for i in range(0, len(r), max(1, len(r) // 50)):
        assert np.min(np.hypot(tr - r[i], tc - c[i])) <= 6.0 + 1e-9
    # a take-off point on the map is accepted (with no terrain layer it changes nothing)
    g = service.http.get(f"/v1/maps/{map_id}/georef").json()
    south, west, north, east = g["bbox"]
    here = {"start_lat": (south + north) / 2, "start_lon": (west + east) / 2}
    same = _picture(service, url, altitude_m=15, clearance_m=5, lateral_m=6, **here)
    np.testing.assert_array_equal(same[..., 3] > 0, wide)


def test_layer_pictures_refuse_what_they_cannot_draw(service: Service) -> None:
    map_id = _finished_map(service, "dashboard-layer-errors")
    base = f"/v1/maps/{map_id}/layers"
    nobody = "map-" + "0" * 32
    r = service.http.get(f"{base}/weather.png")
    assert r.status_code == 404 and "the layers are obstacles, population" in r.text
    assert service.http.get(f"/v1/maps/{nobody}/layers/population.png").status_code == 404
    assert service.http.get(f"/v1/maps/{nobody}/layers").status_code == 404
    assert service.http.get("/v1/maps/not-a-map/layers/population.png").status_code == 422
    for query, field in [
        ({"hour": 24}, "hour"),
        ({"hour": "noon"}, "hour"),
        ({"day": "monday"}, "day"),
    ]:
        r = service.http.get(f"{base}/population.png", params=query)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", field], r.text
    for query, want in [
        ({"altitude_m": 0}, "greater than 0"),
        ({"altitude_m": 500}, "less than or equal to 120"),
        ({"clearance_m": -1}, "greater than or equal to 0"),
        ({"start_lat": 60.17}, "give start_lat and start_lon together"),
        ({"start_lat": 61.0, "start_lon": 24.9}, "start 61.000000,24.900000 is off the map"),
    ]:
        r = service.http.get(f"{base}/obstacles.png", params=query)
        assert r.status_code == 422 and want in r.text, (query, r.text)
    # the map endpoints need a key, the layers too
    with httpx.Client(base_url=service.url, timeout=10) as anonymous:
        assert anonymous.get(f"{base}/population.png").status_code == 401
        assert anonymous.get(base).status_code == 401
