"""The dashboard in a real browser: Debian's headless Chromium driven by playwright, against
the real service (redis-server, mapper, workers, and an API with an API key) on 127.0.0.1.

Screenshots go to ``test-artifacts/dashboard/`` (gitignored) for a human to look at.
"""

from __future__ import annotations

import io
import json
import re
import shutil
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import geojson_validator
import httpx
import numpy as np
import pytest
from PIL import Image
from playwright.sync_api import BrowserContext, Page, expect, sync_playwright
from test_zones import circle, ed269, volume269, zone269

from readers import kml_errors, mavsdk_import, pymavlink_load
from service_helpers import API_KEY, GOAL, REPO, START, Service, tracks_csv

CHROMIUM = "/usr/bin/chromium"  # Debian's package, installed by `make setup`
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ARTIFACTS = REPO / "test-artifacts" / "dashboard"
SLOW_MS = 120_000  # map builds and replays on a loaded 2-core machine


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[BrowserContext]:
    shutil.rmtree(ARTIFACTS, ignore_errors=True)
    ARTIFACTS.mkdir(parents=True)
    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")),
            executable_path=CHROMIUM,
            args=ARGS,
            headless=True,
            accept_downloads=True,
            viewport={"width": 1400, "height": 1000},
        )
        yield context
        context.close()


@pytest.fixture(scope="module")
def page(browser: BrowserContext, service: Service) -> Iterator[Page]:
    """One tab for the whole module (the API key lives in the tab's sessionStorage)."""
    tab = browser.new_page()
    errors: list[str] = []
    tab.on("pageerror", lambda exc: errors.append(str(exc)))
    tab.set_default_timeout(30_000)
    tab.goto(service.url + "/")
    yield tab
    assert errors == [], errors  # no uncaught script error in any test
    tab.close()


def keyed(url: str) -> httpx.Client:
    return httpx.Client(base_url=url, headers={"X-API-Key": API_KEY}, timeout=30)


def shot(page: Page, name: str) -> Path:
    path = ARTIFACTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=True)
    return path


def click_at(page: Page, svg: str, lat: float, lon: float, georef: dict[str, Any]) -> None:
    """Click the map where (lat, lon) is, through the SVG's own screen transform."""
    a, b, c, d, e, f = georef["to_pixel"]
    col, row = a * lon + b * lat + c, d * lon + e * lat + f
    x, y = page.evaluate(
        """([sel, col, row]) => {
             const svg = document.querySelector(sel);
             const p = new DOMPoint(col, row).matrixTransform(svg.getScreenCTM());
             return [p.x, p.y];
           }""",
        [svg, col, row],
    )
    page.mouse.click(x, y)


def test_a_mission_planned_by_clicking_on_the_map(
    page: Page, service: Service, tmp_path: Path
) -> None:
    # without a key the page says what is missing
    expect(page.locator("#notice")).to_contain_text("needs an API key")
    shot(page, "01-no-key")
    page.get_by_label("API key").fill(API_KEY)
    page.get_by_role("button", name="Use key").click()
    expect(page.locator("#notice")).to_be_empty()
    expect(page.locator("#area-status")).to_contain_text("Map ready", timeout=SLOW_MS)
    map_id = page.locator("#plan-map").get_attribute("data-map-id")
    with keyed(service.url) as http:
        georef = http.get(f"/v1/maps/{map_id}/georef").json()
    click_at(page, "#plan-map", START["lat"], START["lon"], georef)
    click_at(page, "#plan-map", GOAL["lat"], GOAL["lon"], georef)
    for field, want in [
        ("Start latitude", START["lat"]),
        ("Start longitude", START["lon"]),
        ("Goal latitude", GOAL["lat"]),
        ("Goal longitude", GOAL["lon"]),
    ]:
        # one screen pixel is about 0.8 m here: 1e-5 deg of latitude is 1.1 m
        assert abs(float(page.get_by_label(field).input_value()) - want) < 2e-5, field
    expect(page.locator("#plan-map line.straight")).to_have_attribute("stroke-dasharray", "8 6")
    shot(page, "02-start-and-goal-clicked")

    page.get_by_role("button", name="Plan mission").click()
    page.wait_for_url("**/#/missions/msn-*")
    mission_id = page.url.rsplit("/", 1)[1]
    expect(page.locator("#route-status")).to_contain_text("Mission finished", timeout=SLOW_MS)
    with keyed(service.url) as http:
        view = http.get(f"/v1/missions/{mission_id}").json()
    assert view["status"] == "finished" and view["map_id"] == map_id
    receipt = view["receipt"]
    # the route drawn: the planner's path, its waypoints, the dashed straight line
    points = page.locator("#route-map polyline.route").get_attribute("points") or ""
    doc_path = httpx.get(
        f"{service.url}/v1/missions/{mission_id}/route.json", headers={"X-API-Key": API_KEY}
    ).json()["pixel_path"]
    assert len(points.split()) == len(doc_path) > 2
    expect(page.locator("#route-map circle.waypoint")).to_have_count(
        receipt["route"]["waypoints"] - 2
    )
    expect(page.locator("#route-map line.straight")).to_have_attribute("stroke-dasharray", "8 6")
    receipt_table = page.locator("#receipt")
    length = f"{receipt['route']['length_m']:,.0f} m"
    expect(receipt_table).to_contain_text(length)
    expect(receipt_table).to_contain_text(f"{receipt['detour_pct']:.1f} % detour")
    danger = f"{100 * receipt['straight']['share']['danger']:.1f} %"
    expect(receipt_table.get_by_role("row", name="over danger ground")).to_contain_text(danger)
    shot(page, "03-route")

    # every download works, and the files load in the real readers
    files = {}
    for fmt, name in [
        ("plan", "QGroundControl .plan"),
        ("waypoints", "Mission Planner .waypoints"),
        ("kml", "KML"),
        ("geojson", "GeoJSON"),
        ("png", "PNG preview"),
        ("kmz", "DJI WPML .kmz"),
        ("oi.json", "UTM operational intent .oi.json"),
        ("fb.json", "Flight Blender declaration .fb.json"),
    ]:
        with page.expect_download() as info:
            page.get_by_role("button", name=name).click()
        download = info.value
        assert download.suggested_filename == f"{mission_id}.{fmt}"
        files[fmt] = tmp_path / download.suggested_filename
        download.save_as(files[fmt])
    plan = mavsdk_import(files["plan"], "plan")
    wps = mavsdk_import(files["waypoints"], "waypoints")
    assert len(plan) >= 3 and len(wps) >= 4
    assert abs(wps[-1].x / 1e7 - view["request"]["goal"]["lat"]) < 1e-6
    assert len(pymavlink_load(files["waypoints"])) == len(wps)
    assert kml_errors(files["kml"].read_bytes()) == []
    gj = json.loads(files["geojson"].read_text())
    assert geojson_validator.validate_structure(gj, check_crs=True) == {}
    assert files["png"].read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
    assert zipfile.ZipFile(files["kmz"]).namelist() == ["wpmz/template.kml", "wpmz/waylines.wpml"]
    assert json.loads(files["oi.json"].read_text())["volumes"]
    assert json.loads(files["fb.json"].read_text())["flight_declaration_geo_json"]["features"]


def _layer_pixels(page: Page, selector: str) -> list[Any]:
    """The picture an SVG <image> of the page shows: its size and its RGBA pixels."""
    return page.evaluate(
        """async (sel) => {
             const img = document.querySelector(sel);
             const blob = await (await fetch(img.getAttribute('href'))).blob();
             const bitmap = await createImageBitmap(blob);
             const c = new OffscreenCanvas(bitmap.width, bitmap.height);
             const ctx = c.getContext('2d');
             ctx.drawImage(bitmap, 0, 0);
             return [bitmap.width, bitmap.height,
                     Array.from(ctx.getImageData(0, 0, bitmap.width, bitmap.height).data)];
           }""",
        selector,
    )


def test_the_map_shows_people_by_hour_and_obstacles_too_tall_for_the_altitude(
    page: Page, service: Service
) -> None:
    open_view(page, "#/missions")
    expect(page.locator("#area-status")).to_contain_text("Map ready", timeout=SLOW_MS)
    map_id = page.locator("#plan-map").get_attribute("data-map-id")
    with keyed(service.url) as http:
        georef = http.get(f"/v1/maps/{map_id}/georef").json()
        listing = http.get(f"/v1/maps/{map_id}/layers").json()
    view = page.locator("#view-missions")
    population = view.get_by_label("people on the ground")
    obstacles = view.get_by_label("obstacles too tall for the flight")
    expect(population).to_be_enabled()
    expect(obstacles).to_be_enabled()
    population.check()
    image = page.locator("#plan-map image.layer-population")
    expect(image).to_have_attribute(
        "data-src", f"/v1/maps/{map_id}/layers/population.png?hour=12&day=weekday"
    )
    expect(image).to_have_attribute("href", re.compile("^blob:"))
    # the legend is the service's: the rows of SORA's Table 2
    (pop,) = [layer for layer in listing["layers"] if layer["name"] == "population"]
    legend = page.locator("#plan-legend li")
    expect(legend).to_have_text([e["label"] for e in pop["legend"]])
    view.get_by_label("at local hour").select_option("3")
    view.get_by_label("on a").select_option("sunday")
    expect(image).to_have_attribute("data-src", re.compile(r"hour=3&day=sunday$"))
    shot(page, "10-population-at-3")
    # what the page shows is the service's picture, pixel for pixel, on the map's grid
    with keyed(service.url) as http:
        want = np.asarray(
            Image.open(
                io.BytesIO(http.get(pop["url"], params={"hour": 3, "day": "sunday"}).content)
            ).convert("RGBA")
        )
    page.wait_for_function(
        "() => document.querySelector('#plan-map image.layer-population').getAttribute('href')"
        "?.startsWith('blob:')"
    )
    expect(image).to_have_attribute("href", re.compile("^blob:"))
    w, h, data = _layer_pixels(page, "#plan-map image.layer-population")
    assert (w, h) == (georef["width"], georef["height"])
    shown = np.asarray(data, np.uint8).reshape(h, w, 4)
    np.testing.assert_array_equal(shown[..., 3], want[..., 3])
    # a canvas keeps colours premultiplied by alpha: they come back within a unit or two
    seen = want[..., 3] > 0
    diff = np.abs(shown[..., :3].astype(int) - want[..., :3].astype(int))
    assert seen.any() and diff[seen].max() <= 2
    assert image.get_attribute("width") == str(georef["width"])

    # obstacles for the form's altitude, from the clicked start; drawn above the people
    click_at(page, "#plan-map", START["lat"], START["lon"], georef)
    obstacles.check()
    shade = page.locator("#plan-map image.layer-obstacles")
    expect(shade).to_have_attribute("data-src", re.compile(r"altitude_m=50&start_lat=60\.16"))
    page.get_by_label("Altitude above home [m]").fill("20")
    page.get_by_label("Clearance above obstacles [m]").fill("5")
    page.get_by_label("Clearance above obstacles [m]").press("Tab")
    expect(shade).to_have_attribute(
        "data-src", re.compile(r"obstacles\.png\?altitude_m=20&clearance_m=5&start_lat=")
    )
    order = page.evaluate(
        "() => [...document.querySelectorAll('#plan-map > image')]"
        ".map((i) => i.getAttribute('class'))"
    )
    assert order == [None, "layer layer-population", "layer layer-obstacles"], order
    expect(legend).to_have_count(len(pop["legend"]) + 1)
    expect(legend.last).to_contain_text("too tall for the flight")
    page.wait_for_function(
        "() => document.querySelector('#plan-map image.layer-obstacles').getAttribute('href')"
        "?.startsWith('blob:')"
    )
    w, h, data = _layer_pixels(page, "#plan-map image.layer-obstacles")
    shaded = int((np.asarray(data, np.uint8).reshape(h, w, 4)[..., 3] > 0).sum())
    assert 0 < shaded < w * h  # the tall buildings of the centre, not the streets
    population.uncheck()
    expect(image).to_have_count(0)
    expect(legend).to_have_count(1)
    shot(page, "11-obstacles-at-20m")


def test_zones_receipt_sections_and_alternatives_beside_the_route(
    page: Page, service: Service, tmp_path: Path
) -> None:
    """End to end with the mission/zone API: a zone file uploaded from the form, a mission
    with alternatives, the zones drawn and labelled, the receipt's sections, and the choice
    of the route to fly."""
    from saferoute.export.preview import ZONE_RGB

    mid = {"lat": (START["lat"] + GOAL["lat"]) / 2, "lon": (START["lon"] + GOAL["lon"]) / 2}
    doc = ed269(
        zone269("P-MID", "PROHIBITED", [volume269(circle(mid["lat"], mid["lon"], 40))]),
        zone269("A-NORTH", "REQ_AUTHORISATION", [volume269(circle(60.1712, 24.9390, 30))]),
    )
    open_view(page, "#/missions")
    expect(page.locator("#area-status")).to_contain_text("Map ready", timeout=SLOW_MS)
    page.get_by_label("Zone file (ED-269 or ED-318)").set_input_files(
        files=[{"name": "zones.json", "mimeType": "application/json",
                "buffer": json.dumps(doc).encode()}]
    )  # fmt: skip
    page.get_by_role("button", name="Upload zone file").click()
    expect(page.locator("#zones-status")).to_contain_text("stored: ED-269", timeout=SLOW_MS)
    box = page.locator("#zone-sets input[type=checkbox]").first
    expect(box).to_be_checked()
    zone_set = box.get_attribute("value")
    # the zones over the plan map, coloured by restriction and labelled
    prohibited = page.locator("#plan-map path.zone-PROHIBITED")
    expect(prohibited).to_have_attribute("data-zone-id", "P-MID")
    expect(prohibited).to_have_attribute(
        "stroke", f"rgb({' '.join(map(str, ZONE_RGB['PROHIBITED']))})"
    )
    expect(page.locator("#plan-map text.zone-label[data-zone-id=P-MID]")).to_have_text(
        "P-MID zone P-MID · PROHIBITED"
    )
    expect(page.locator("#plan-map path.zone-REQ_AUTHORISATION")).to_have_count(1)
    for field, value in [
        ("Start latitude", START["lat"]),
        ("Start longitude", START["lon"]),
        ("Goal latitude", GOAL["lat"]),
        ("Goal longitude", GOAL["lon"]),
        ("Alternative routes (1-5)", 3),
        ("Clearance above obstacles [m]", 8),
    ]:
        page.get_by_label(field).fill(str(value))
    page.get_by_label("Departure (your local time)").fill("2026-06-01T09:30")
    shot(page, "12-zones-on-the-plan-map")
    page.get_by_role("button", name="Plan mission").click()
    page.wait_for_url("**/#/missions/msn-*")
    mission_id = page.url.rsplit("/", 1)[1]
    expect(page.locator("#route-status")).to_contain_text("Mission finished", timeout=SLOW_MS)
    with keyed(service.url) as http:
        view = http.get(f"/v1/missions/{mission_id}").json()
    rules = view["request"]["rules"]
    assert rules["alternatives"] == 3 and rules["clearance_m"] == 8 and len(rules["zones"]) == 1
    assert zone_set and zone_set.startswith("zns-")
    receipt = view["receipt"]
    # the route keeps off the prohibited zone, which is drawn on the route map too
    assert [z["id"] for z in receipt["zones"]["zones"] if z["blocking"]] == ["P-MID"]
    assert all(z["metres_inside"] == 0 for z in receipt["zones"]["zones"])
    expect(page.locator("#route-map path.zone-PROHIBITED")).to_have_count(1)
    row = page.locator("#zones-table tbody tr[data-zone-id=P-MID]")
    expect(row.locator("td").nth(0)).to_have_text("PROHIBITED")
    expect(row.locator("td").nth(2)).to_have_text("0.0 m")
    # the receipt's ground risk and obstacles beside the route
    gr, ob = receipt["ground_risk"], receipt["obstacles"]
    risk = page.locator("#receipt-ground-risk")
    expect(risk).to_be_visible()
    igrc = risk.locator("tr", has=page.get_by_role("rowheader", name="iGRC", exact=True))
    expect(igrc.locator("td")).to_have_text(str(gr["igrc"]))
    expect(risk.get_by_role("row", name="densest place")).to_contain_text(
        f"{gr['max_density_per_km2']:,.0f} people/km²"
    )
    expect(page.locator("#route-map circle.densest")).to_have_count(1)
    obstacles = page.locator("#receipt-obstacles")
    expect(obstacles.get_by_role("row", name="least clearance")).to_contain_text(
        f"{ob['min_clearance_m']:.1f} m"
    )
    # the hour of the people's layer follows the departure (local time of the map)
    expect(page.locator("#route-hour")).to_have_value(str(int(gr["local_time"][11:13])))
    # the alternatives side by side, each with its receipt
    alts = view["alternatives"]
    assert len(alts) >= 2 and view["chosen"] == 0
    rows = page.locator("#alternatives-table tbody tr")
    expect(rows).to_have_count(len(alts))
    for k, a in enumerate(alts):
        cells = rows.nth(k).locator("td")
        # shown rounded (JS rounds the decimal text, Python the binary float: a half may differ)
        length = float(cells.nth(2).inner_text().removesuffix(" m").replace(",", ""))
        assert abs(length - a["receipt"]["route"]["length_m"]) <= 0.5 + 1e-9
        detour = float(cells.nth(3).inner_text().removesuffix(" %"))
        assert abs(detour - a["receipt"]["detour_pct"]) <= 0.05 + 1e-9
    expect(page.locator("#route-map polyline.alternative")).to_have_count(len(alts) - 1)
    shot(page, "13-route-with-zones-and-alternatives")
    # pick the second to fly: the service serves it as the mission's route
    page.locator("#alt-1").check()
    page.get_by_role("button", name="Fly the selected alternative").click()
    expect(page.locator("#choice-status")).to_contain_text("Alternative 1 is the route to fly")
    with keyed(service.url) as http:
        assert http.get(f"/v1/missions/{mission_id}").json()["chosen"] == 1
        chosen = http.get(f"/v1/missions/{mission_id}/alternatives/1/route.kml").content
    expect(page.locator("#alt-1")).to_be_checked()
    with page.expect_download() as info:
        page.get_by_role("button", name="KML").click()
    got = tmp_path / "chosen.kml"
    info.value.save_as(got)
    assert got.read_bytes() == chosen
    shot(page, "14-alternative-chosen")


def test_batch_csv_shows_the_error_of_each_bad_line(page: Page) -> None:
    open_view(page, "#/missions")
    expect(page.locator("#area-status")).to_contain_text("Map ready", timeout=SLOW_MS)
    csv = (
        "start_lat,start_lon,goal_lat,goal_lon\n"
        f"{START['lat']},{START['lon']},{GOAL['lat']},{GOAL['lon'] - 0.0003}\n"
        f"abc,{START['lon']},{GOAL['lat']},{GOAL['lon']}\n"
        f"{START['lat'] + 0.0002},{START['lon']},{GOAL['lat']},{GOAL['lon']}\n"
        f"{START['lat']},{START['lon']},{GOAL['lat']}\n"
    )
    page.get_by_label("CSV of start/goal pairs").set_input_files(
        files=[{"name": "pairs.csv", "mimeType": "text/csv", "buffer": csv.encode()}]
    )
    page.get_by_role("button", name="Submit batch").click()
    result = page.locator("#batch-result")
    expect(result).to_contain_text("accepted: 2 missions")
    errors = page.locator("#batch-errors tbody tr")
    expect(errors).to_have_count(2)
    expect(errors.nth(0).locator("td")).to_have_text(["3", "start_lat 'abc' is not a number"])
    expect(errors.nth(1).locator("td")).to_have_text(["5", "3 fields, the header has 4"])
    batch = page.locator("#batches-table tbody tr").first
    expect(batch.locator(".counts")).to_have_text("2 finished", timeout=SLOW_MS)
    expect(batch.locator("progress")).to_have_attribute("value", "1")
    # the list follows the batch filter, with its status filter on top
    expect(page.locator("#missions-table tbody tr")).to_have_count(2)
    page.get_by_label("Status").select_option("failed")
    expect(page.locator("#missions-table tbody tr")).to_have_count(0)
    page.get_by_label("Status").select_option("finished")
    expect(page.locator("#missions-table tbody tr")).to_have_count(2)
    shot(page, "04-batch")

    # what the server refuses is shown against the file's line, and nothing is submitted
    out_of_range = (
        f"start_lat,start_lon,goal_lat,goal_lon\n{START['lat']},{START['lon']},95,{GOAL['lon']}\n"
    )
    page.get_by_label("CSV of start/goal pairs").set_input_files(
        files=[{"name": "bad.csv", "mimeType": "text/csv", "buffer": out_of_range.encode()}]
    )
    page.get_by_role("button", name="Submit batch").click()
    expect(result).to_contain_text("The service refused the batch, nothing was submitted")
    expect(errors).to_have_count(1)
    expect(errors.nth(0).locator("td")).to_have_text(
        ["2", "goal.lat: Input should be less than or equal to 90"]
    )


def test_replay_view_animates_the_three_strategies(page: Page, service: Service) -> None:
    body = {"start": START, "goal": GOAL, "bbox": page_area(page)}
    with keyed(service.url) as http:
        mission_id = http.post("/v1/missions", json=body).json()["mission_id"]
    open_view(page, f"#/missions/{mission_id}")
    expect(page.locator("#route-status")).to_contain_text("Mission finished", timeout=SLOW_MS)
    with keyed(service.url) as http:
        route = http.get(f"/v1/missions/{mission_id}/route.json").json()
    walkers = tracks_csv() + crossing_the_route(route["mission"]["waypoints"])
    page.get_by_label("Tracks CSV file").set_input_files(
        files=[{"name": "walkers.csv", "mimeType": "text/csv", "buffer": walkers}]
    )
    page.get_by_role("button", name="Replay straight, static and dynamic").click()
    page.wait_for_url("**/#/replays/rpl-*")
    ids = page.url.rsplit("/", 1)[1].split(",")
    assert len(ids) == 3
    expect(page.locator("#replay-progress li")).to_have_count(3)
    # the flights are on the canvas once all three are done and their frames loaded
    expect(page.locator("#replay-clock")).to_contain_text("frame 1 of", timeout=SLOW_MS)
    with keyed(service.url) as http:
        metrics = {
            r["request"]["strategy"]: r["metrics"]
            for r in (http.get(f"/v1/replays/{i}").json() for i in ids)
        }
    table = page.locator("#replay-metrics")
    for label, key in [("objects seen", "objects_seen"), ("replans", "replans")]:
        row = table.get_by_role("row", name=label, exact=False).first
        cells = row.locator("td")
        expect(cells).to_have_count(3)
        for k, s in enumerate(("straight", "static", "dynamic")):
            expect(cells.nth(k)).to_have_text(f"{metrics[s][key]:,}")
    assert metrics["straight"]["objects_seen"] > 0 and metrics["dynamic"]["replans"] > 0
    expect(page.locator("#replay-chart rect.bar")).to_have_count(30)
    bars = page.locator("#replay-chart rect.bar-straight")
    heights = [float(bars.nth(i).get_attribute("height") or 0) for i in range(10)]
    hist = metrics["straight"]["histogram_0_10m"]
    assert [h > 0 for h in heights] == [v > 0 for v in hist]
    frames = int(page.locator("#replay-time").get_attribute("max") or 0) + 1
    assert frames == metrics["dynamic"]["frames"]
    shot(page, "05-replay-start")

    page.get_by_role("button", name="Play").click()
    expect(page.get_by_role("button", name="Pause")).to_have_attribute("aria-pressed", "true")
    page.wait_for_function(
        "() => Number(document.getElementById('replay-time').value) >= 20", timeout=SLOW_MS
    )
    page.get_by_role("button", name="Pause").click()
    at = int(page.locator("#replay-time").input_value())
    expect(page.locator("#replay-clock")).to_contain_text(f"frame {at + 1} of {frames}")
    # the canvas shows the camera footprint (white) and the danger square (yellow)
    colours = page.evaluate(
        """() => {
             const c = document.getElementById('replay-canvas');
             const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
             let white = 0, yellow = 0;
             for (let i = 0; i < d.length; i += 4) {
               if (d[i] === 255 && d[i + 1] === 255 && d[i + 2] === 255) white++;
               if (d[i] === 255 && d[i + 1] === 200 && d[i + 2] === 0) yellow++;
             }
             return [white, yellow];
           }"""
    )
    assert colours[0] > 100 and colours[1] > 100, colours
    shot(page, "06-replay-playing")
    # the replans of the dynamic flight: announced as the animation passes them
    page.get_by_label("Playback").select_option("8")
    page.get_by_role("button", name="Play").click()
    expect(page.locator("#replay-event")).to_contain_text("replanned at", timeout=SLOW_MS)
    page.get_by_label("Zoom on the UAV (160 m)").check()
    page.get_by_label("straight", exact=True).check()
    shot(page, "07-replay-zoomed-straight")


def test_a_server_without_a_key_needs_none(browser: BrowserContext, dev_api: str) -> None:
    tab = browser.new_page()
    try:
        tab.goto(dev_api + "/")
        expect(tab.locator("#area-status")).to_contain_text("Map ready", timeout=SLOW_MS)
        expect(tab.locator("#notice")).to_be_empty()
        assert tab.evaluate("() => sessionStorage.getItem('saferoute.apiKey')") is None
    finally:
        tab.close()


def test_failures_are_shown_with_their_reasons(page: Page, service: Service) -> None:
    off_map = {"start": {"lat": 60.1640, "lon": START["lon"]}, "goal": GOAL}
    with keyed(service.url) as http:
        failed = http.post("/v1/missions", json={**off_map, "bbox": page_area(page)}).json()
        fine = http.post("/v1/missions", json={"start": START, "goal": GOAL}).json()
    open_view(page, f"#/missions/{failed['mission_id']}")
    status = page.locator("#route-status")
    expect(status).to_contain_text("Mission failed: start 60.164000,24.938000 is off the map")
    expect(page.locator("#downloads button")).to_have_count(0)
    open_view(page, f"#/missions/{fine['mission_id']}")
    expect(status).to_contain_text("Mission finished", timeout=SLOW_MS)
    button = page.get_by_role("button", name="Replay straight, static and dynamic")
    button.click()
    form_status = page.locator("#replay-form-status")
    expect(form_status).to_have_text("Choose a tracks file or name a dataset (one of the two).")
    page.get_by_label("or a dataset on the server").fill("no-such-set")
    button.click()
    expect(form_status).to_contain_text("body.dataset: no track dataset 'no-such-set'")
    shot(page, "09-errors")


def crossing_the_route(
    waypoints: list[dict[str, float]], speed_mps: float = 8.0, seconds: int = 120
) -> bytes:
    """Rows of pedestrians walking east across the middle of each third of the route at
    1.4 m/s, each reaching the route when the UAV does (so the dynamic strategy, which reacts
    only to objects predicted to come close, has something to replan around)."""
    rows = []
    along = [0.0]
    for a, b in zip(waypoints, waypoints[1:], strict=False):
        dy = (b["lat"] - a["lat"]) * 111_320.0
        dx = (b["lon"] - a["lon"]) * 55_400.0
        along.append(along[-1] + (dx * dx + dy * dy) ** 0.5)
    for k in (1, 2):
        i = k * len(waypoints) // 3
        w = waypoints[i]
        meet_s = along[i] / speed_mps
        for t in range(seconds):
            lon = w["lon"] + 1.4 * (t - meet_s) / 55_400.0
            rows.append(f"r{k},{t},{w['lat']:.7f},{lon:.7f},0.6,pedestrian\n")
    return "".join(rows).encode()


def open_view(page: Page, hash_: str) -> None:
    """Open a view of the dashboard afresh, with the key in the tab (as a user who typed it
    earlier), so that each test stands alone."""
    page.evaluate("key => sessionStorage.setItem('saferoute.apiKey', key)", API_KEY)
    page.goto(page.url.split("#")[0] + hash_)
    page.reload()


def page_area(page: Page) -> dict[str, float]:
    return {
        k: float(page.locator(f"#area-{k}").input_value())
        for k in ("south", "west", "north", "east")
    }


def test_every_control_is_labelled_and_the_tab_order_follows_the_page(page: Page) -> None:
    open_view(page, "#/missions")
    unnamed = page.evaluate(
        """() => [...document.querySelectorAll('input, select, textarea, button')]
             .filter((el) => {
               if (el.type === 'hidden') return false;
               if (el.tagName === 'BUTTON') return !(el.textContent.trim() || el.ariaLabel);
               return !(el.labels.length || el.ariaLabel || el.getAttribute('aria-labelledby'));
             })
             .map((el) => el.outerHTML)"""
    )
    assert unnamed == []
    # ids are unique (the scripts find their elements by id)
    twice = page.evaluate(
        """() => { const ids = [...document.querySelectorAll('[id]')].map((e) => e.id);
                   return ids.filter((id, i) => ids.indexOf(id) !== i); }"""
    )
    assert twice == []
    # each view has one h1 and its sections are headed
    assert page.locator("h1").count() == 1
    expect(page.get_by_role("heading", name="Plan a mission")).to_be_visible()
    page.reload()  # focus back at the start of the document; the key stays in the tab
    expect(page.locator("#area-status")).to_contain_text("Map ready", timeout=SLOW_MS)
    checked = page.evaluate("() => document.querySelector('input[name=pick]:checked').id")
    order: list[str] = []
    for _ in range(45):
        page.keyboard.press("Tab")
        here = page.evaluate("() => document.activeElement.id || document.activeElement.tagName")
        if not (order and here == order[-1] == "departure"):  # one stop per part of the date
            order.append(here)
    sets = page.evaluate(
        "() => [...document.querySelectorAll('#zone-sets input')].map((e) => e.id)"
    )
    expected = [
        "A",  # skip link
        "nav-missions",
        "api-key",
        "BUTTON",  # Use key
        "area-south",
        "area-west",
        "area-north",
        "area-east",
        "area-gsd",
        "BUTTON",  # Load map
        "plan-show-obstacles",  # the layers under the map
        "plan-show-population",
        "plan-hour",
        "plan-day",
        checked,  # the radio group is one stop: its checked radio
        "start-lat",
        "start-lon",
        "goal-lat",
        "goal-lon",
        "altitude",
        "speed",
        "departure",
        "clearance",
        "lateral",
        "zones-file",
        "zones-upload",
        *sets,  # this tab's zone sets, uploaded by an earlier test
        "authorisations",
        "risk",
        "max-igrc",
        "uas-dimension",
        "uas-speed",
        "max-detour",
        "alternatives",
        "plan-button",
        "batch-file",
        "BUTTON",  # Submit batch
        "filter-status",
        "filter-batch",
    ]
    assert order[: len(expected)] == expected, order
    # the mission form works from the keyboard alone: Enter submits it
    for field, value in [
        ("Start latitude", START["lat"]),
        ("Start longitude", START["lon"]),
        ("Goal latitude", GOAL["lat"]),
        ("Goal longitude", GOAL["lon"] - 0.0006),
    ]:
        page.get_by_label(field).fill("")
        page.get_by_label(field).press_sequentially(str(value))
    page.get_by_label("Goal longitude").press("Enter")
    page.wait_for_url("**/#/missions/msn-*")
    expect(page.locator("#route-status")).to_contain_text("Mission finished", timeout=SLOW_MS)
    download = page.get_by_role("button", name="KML")
    download.focus()
    with page.expect_download() as info:
        page.keyboard.press("Enter")
    assert info.value.suggested_filename.endswith(".kml")
    shot(page, "08-keyboard-route")
