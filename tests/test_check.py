"""Reading mission files back, and checking them leg by leg on a real map."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from saferoute import mapbuild, mapfile, missionfile
from saferoute.check import check_mission
from saferoute.cli import main
from saferoute.errors import DataError, InputError
from saferoute.export import geojson, kml, qgc_plan, waypoints_file
from saferoute.export.items import mission_items
from saferoute.fence import corridor
from saferoute.geo import LatLon
from saferoute.mapfile import ClassMap
from saferoute.mission import Mission
from saferoute.receipt import measure
from saferoute.route import Route, plan_route

START = LatLon(60.16620, 24.93780)
GOAL = LatLon(60.17720, 24.95150)


@pytest.fixture(scope="module")
def cmap(helsinki_pbf: Path) -> ClassMap:
    return mapbuild.build_from_file(helsinki_pbf, gsd_m=1.0)


@pytest.fixture(scope="module")
def route(cmap: ClassMap) -> Route:
    return plan_route(cmap, START, GOAL, 50.0, 8.0)


def _write_all(mission: Mission, folder: Path) -> dict[str, Path]:
    paths = {ext: folder / f"m{ext}" for ext in missionfile.FORMATS}
    qgc_plan.write(mission, paths[".plan"], corridor(mission.waypoints))
    waypoints_file.write(mission, paths[".waypoints"])
    kml.write(mission, paths[".kml"])
    geojson.write(mission, paths[".geojson"])
    return paths


# ---------------------------------------------------------------------------- reading


def test_every_format_reads_back_our_items(route: Route, tmp_path: Path) -> None:
    mission = route.mission
    items = mission_items(mission)
    paths = _write_all(mission, tmp_path)
    assert missionfile.read(paths[".waypoints"]).items == tuple(items)
    plan = missionfile.read(paths[".plan"])
    assert plan.items == tuple(items)
    assert plan.fence == tuple(corridor(mission.waypoints))
    for ext in (".kml", ".geojson"):
        got = missionfile.read(paths[ext])
        # positions to 1e-7 deg and altitudes as written; KML carries no speed
        want = items if ext == ".geojson" else [i for i in items if i.command != 178]
        assert [(i.command, i.x, i.y, i.z) for i in got.items] == [
            (i.command, i.x, i.y, i.z) for i in want
        ], ext
        assert got.route() == missionfile.read(paths[".waypoints"]).route()


def test_hand_drawn_kml_without_altitudes(tmp_path: Path) -> None:
    path = tmp_path / "drawn.kml"
    path.write_text(
        '<?xml version="1.0"?><kml xmlns="http://www.opengis.net/kml/2.2"><Document>'
        "<Placemark><LineString><coordinates>24.9378,60.1662 24.9450,60.1700\n"
        "24.9515,60.1772</coordinates></LineString></Placemark></Document></kml>"
    )
    got = missionfile.read(path)
    assert [(i.command, i.z) for i in got.items[1:]] == [(22, 50), (16, 50), (16, 50), (21, 0)]
    assert got.notes == ("positions without an altitude were given 50 m above home",)


@pytest.mark.parametrize(
    ("ext", "text", "message"),
    [
        (".waypoints", "QGC WPL 120\n", "header 'QGC WPL 120'; accepted: 'QGC WPL 110'"),
        (".waypoints", "hello\n", "line 1 must be the header 'QGC WPL 110'"),
        (
            ".waypoints",
            "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t60.1\t24.9\t0\n",
            "line 2: 11 columns; a row has 12",
        ),
        (
            ".waypoints",
            "QGC WPL 110\n0\t1\t0.5\t16\t0\t0\t0\t0\t60.1\t24.9\t0\t1\n",
            "line 2: frame must be an integer, got '0.5'",
        ),
        (
            ".waypoints",
            "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t160.1\t24.9\t0\t1\n",
            "line 2: lat 160.1, lon 24.9 out of range",
        ),
        (
            ".waypoints",
            "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t60.1\t24.9\t0\t1\n"
            "2\t0\t3\t16\t0\t0\t0\t0\t60.1\t24.9\t50\t1\n",
            "item 1 has seq 2; seq must count 0, 1, 2",
        ),
        (".plan", "{", "not JSON"),
        (".plan", '{"fileType": "Nope"}', "not a QGroundControl plan"),
        (
            ".plan",
            '{"fileType": "Plan", "mission": {"plannedHomePosition": [60.1, 24.9, 0],'
            ' "items": [{"type": "ComplexItem"}]}}',
            "type 'ComplexItem'; only 'SimpleItem' is read",
        ),
        (".kml", "<kml><Document/></kml>", "no LineString"),
        (".kml", "<gpx/>", "the root element is 'gpx', not 'kml'"),
        (".geojson", '{"type": "FeatureCollection", "features": []}', "no LineString feature"),
        (
            ".geojson",
            '{"type": "Feature", "properties": null, "geometry": {"type": "LineString",'
            ' "coordinates": [[24.9, 60.1], [0, 0]]}}',
            "position 1: position 0,0",
        ),
    ],
)
def test_bad_files_get_clear_errors(ext: str, text: str, message: str) -> None:
    with pytest.raises(DataError, match=None) as exc:
        missionfile.parse(text.encode(), ext, "f" + ext)
    assert message in str(exc.value)
    assert str(exc.value).startswith("f" + ext)


HUGE = "1" + "0" * 400


@pytest.mark.parametrize(
    ("ext", "text", "message"),
    [
        (".plan", "[" * 100_000, "JSON the reader refuses"),
        (".geojson", "[" * 100_000, "JSON the reader refuses"),
        (".plan", "1" * 5000, "JSON the reader refuses"),
        (
            ".plan",
            f'{{"fileType": "Plan", "mission": {{"plannedHomePosition": [{HUGE}, 24.9, 0]}}}}',
            "is too large",
        ),
        (
            ".geojson",
            f'{{"type": "Feature", "geometry": {{"type": "LineString", "coordinates": '
            f"[[24.9, 60.1], [24.9, {HUGE}]]}}}}",
            "is too large",
        ),
        (
            ".waypoints",
            "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t60.1\t24.9\t0\t1\n"
            "1\t0\t3\t70000\t0\t0\t0\t0\t60.1\t24.9\t50\t1\n",
            "item 1: command 70000 is outside 0..65535",
        ),
        (
            ".waypoints",
            "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t60.1\t24.9\t0\t1\n"
            "1\t0\t-3\t16\t0\t0\t0\t0\t60.1\t24.9\t50\t1\n",
            "item 1: frame -3 is outside 0..255",
        ),
        (
            ".waypoints",
            "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t60.1\t24.9\t0\t1\n"
            "1\t0\t3\t16\t1e300\t0\t0\t0\t60.1\t24.9\t50\t1\n",
            "item 1: param1 1e+300 is not a finite 32-bit float",
        ),
        (
            ".kml",
            "<kml><LineString><altitudeMode>relativetoground</altitudeMode><coordinates>"
            "24.9,60.1,50 24.91,60.11,50</coordinates></LineString></kml>",
            "altitudeMode 'relativetoground'; accepted: relativeToGround, clampToGround",
        ),
        (
            ".kml",
            "<kml><LineString><altitudeMode>relativeToGround</altitudeMode><coordinates>"
            "24.9,60.1,nan 24.91,60.11,50</coordinates></LineString></kml>",
            "coordinate 0 '24.9,60.1,nan' is not finite",
        ),
        (
            ".plan",
            '{"fileType": "Plan", "mission": {"plannedHomePosition": [60.1, 24.9, 0], "items": '
            '[{"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": "false", '
            '"params": [0, 0, 0, 0, 60.1, 24.9, 50]}]}}',
            "'autoContinue' has the wrong type (str)",
        ),
        (
            ".plan",
            '{"fileType": "Plan", "mission": {"plannedHomePosition": [60.1, 24.9, 0], "items": '
            '[{"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": true, '
            '"params": [0, 0, 0, 0, 60.1, 24.9, 50]}]}, "geoFence": {"polygons": [], '
            '"circles": [{"circle": {"center": [60.1, 24.9], "radius": 50}, "inclusion": true}]}}',
            "geoFence circles are not read",
        ),
    ],
    ids=[
        "deep-plan",
        "deep-geojson",
        "long-int",
        "huge-home",
        "huge-coordinate",
        "command-range",
        "frame-range",
        "float32-range",
        "altitude-mode",
        "kml-nan",
        "autocontinue-type",
        "fence-circles",
    ],
)
def test_hostile_files_get_clear_errors(ext: str, text: str, message: str) -> None:
    with pytest.raises(DataError) as exc:
        missionfile.parse(text.encode(), ext, "f" + ext)
    assert message in str(exc.value)


def test_special_files_are_refused(tmp_path: Path) -> None:
    folder = tmp_path / "x.plan"
    folder.mkdir()
    with pytest.raises(DataError, match="not a regular file"):
        missionfile.read(folder)
    fifo = tmp_path / "f.waypoints"
    os.mkfifo(fifo)
    with pytest.raises(DataError, match="not a regular file"):
        missionfile.read(fifo)  # would block forever if opened
    link = tmp_path / "zero.kml"
    link.symlink_to("/dev/zero")
    with pytest.raises(DataError, match="not a regular file"):
        missionfile.read(link)


def test_mission_planner_takeoff_and_land_here(cmap: ClassMap) -> None:
    """Mission Planner writes take-off and landing at 0,0: "where the vehicle is"."""
    text = (
        "QGC WPL 110\n"
        "0\t1\t0\t16\t0\t0\t0\t0\t60.1662\t24.9378\t12\t1\n"
        "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t40\t1\n"
        "2\t0\t3\t16\t0\t0\t0\t0\t60.1700\t24.9450\t40\t1\n"
        "3\t0\t3\t82\t0\t0\t0\t0\t60.1740\t24.9480\t40\t1\n"
        "4\t0\t3\t19\t30\t0\t0\t0\t60.1772\t24.9515\t40\t1\n"
        "5\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1\n"
    )
    mission = missionfile.parse(text.encode(), ".waypoints", "mp.waypoints")
    route = mission.route()
    assert route == [
        LatLon(60.1662, 24.9378),
        LatLon(60.17, 24.945),
        LatLon(60.174, 24.948),
        LatLon(60.1772, 24.9515),
    ]  # the spline waypoint and the loiter are places flown to, take-off/land are "here"
    report = check_mission(cmap, mission, with_optimum=False)
    assert [(leg.from_item, leg.to_item) for leg in report.legs] == [(1, 2), (2, 3), (3, 4)]
    assert report.violations == []


def test_non_numbers_and_speed_types_in_limits(cmap: ClassMap) -> None:
    items = mission_items(Mission((START, GOAL), 50.0, 8.0))
    items[3] = type(items[3])(**{**items[3].__dict__, "z": float("nan")})
    climb = type(items[2])(**{**items[2].__dict__, "param1": 2.0, "param2": 40.0})
    report = check_mission(cmap, missionfile.MissionFile((*items[:2], climb, *items[3:])))
    assert report.violations == ["item 3: altitude nan is not a number of metres"]
    assert report.legs[0].altitude_m is None and report.legs[0].speed_mps is None
    json.dumps(report.to_dict(), allow_nan=False)  # the report stays valid JSON
    fast = type(items[2])(**{**items[2].__dict__, "param2": float("inf")})
    report = check_mission(cmap, missionfile.MissionFile((*items[:2], fast, *items[3:])))
    assert "item 2: speed inf is not a number of m/s" in report.violations


def test_unknown_format_and_size(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"accepted: \.waypoints, \.plan, \.kml, \.geojson"):
        missionfile.read(tmp_path / "m.gpx")
    with pytest.raises(DataError, match="not UTF-8"):
        missionfile.parse(b"\xff\xfe\x00", ".plan", "x.plan")


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    fmt=st.sampled_from(missionfile.FORMATS),
    data=st.one_of(
        st.binary(max_size=300),
        st.text(max_size=300).map(str.encode),
        st.sampled_from(
            [
                b"QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\tnan\t24.9\t0\t1\n",
                b"QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t60\tinf\t0\t1\n",
                b'{"fileType":"Plan","mission":{"plannedHomePosition":[60,24,true],"items":[]}}',
                b'{"fileType":"Plan","mission":{"plannedHomePosition":[60,24,0],"items":[1]}}',
                b'{"type":"Feature","geometry":{"type":"LineString","coordinates":[[1,2,3,4]]}}',
                b"<kml><LineString><coordinates>a,b</coordinates></LineString></kml>",
            ]
        ),
    ),
)
def test_readers_never_crash(fmt: str, data: bytes) -> None:
    """Malformed input ends in a DataError naming the problem, never another exception."""
    try:
        got = missionfile.parse(data, fmt, "fuzz")
    except DataError as exc:
        assert str(exc)
    else:
        assert len(got.items) >= 2


# ---------------------------------------------------------------------------- checking


def test_check_our_route_matches_its_receipt(cmap: ClassMap, route: Route, tmp_path: Path) -> None:
    for path in _write_all(route.mission, tmp_path).values():
        report = check_mission(cmap, missionfile.read(path))
        assert report.length_m == pytest.approx(route.receipt.route.length_m, rel=5e-4)
        assert report.cost == pytest.approx(route.receipt.route.cost, rel=5e-4)
        assert report.share == pytest.approx(route.receipt.route.share, abs=2e-4)
        assert report.violations == []
        assert report.optimum is not None
        assert abs(report.optimum["saving_pct"]) < 0.5  # it is (near) the optimum itself
        assert len(report.legs) == len(route.mission.waypoints) - 1


def test_check_straight_line_is_worse_and_ranked(cmap: ClassMap, route: Route) -> None:
    mid = LatLon((START.lat + GOAL.lat) / 2, (START.lon + GOAL.lon) / 2)
    items = mission_items(Mission((START, mid, GOAL), 50.0, 14.0))
    items[4] = type(items[4])(**{**items[4].__dict__, "z": 150.0})  # the goal waypoint
    items[2] = type(items[2])(**{**items[2].__dict__, "param2": 20.0})  # the speed
    report = check_mission(cmap, missionfile.MissionFile(tuple(items)))
    assert len(report.legs) == 2
    # every pixel of the leg counts: the same as measuring the straight line itself
    grid = cmap.grid
    (c0, r0), (c1, r1) = grid.to_pixel(START.lat, START.lon), grid.to_pixel(GOAL.lat, GOAL.lon)
    whole = measure(np.array([[r0, c0], [r1, c1]]), cmap.classes, cmap.weight_array(), 1.0)
    assert report.cost == pytest.approx(whole.cost, rel=1e-3)
    assert report.cost > 2 * route.receipt.route.cost
    assert report.riskiest == sorted(range(2), key=lambda i: -report.legs[i].cost)
    assert report.optimum is not None and report.optimum["saving_pct"] > 50
    assert "item 4: altitude 150 m is above the 120 m limit" in report.violations
    assert "item 2: speed 20 m/s is above the 15 m/s limit" in report.violations


def test_check_off_map_names_the_item(cmap: ClassMap) -> None:
    far = Mission((START, LatLon(60.30, 24.95)))
    with pytest.raises(InputError, match="item 3 60.300000,24.950000 is off the map"):
        check_mission(cmap, missionfile.MissionFile(tuple(mission_items(far))))


def test_cli_check(
    cmap: ClassMap, route: Route, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    map_path = mapfile.save(cmap, tmp_path / "map.tif")
    plan = _write_all(route.mission, tmp_path)[".plan"]
    out = tmp_path / "report.json"
    args = ["check", "--map", str(map_path), "--mission", str(plan), "--out", str(out)]
    assert main(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    assert printed["cost"] == pytest.approx(route.receipt.route.cost, rel=5e-4)
    bad = tmp_path / "bad.waypoints"
    bad.write_text("QGC WPL 110\n0\t1\n")
    assert main(["check", "--map", str(map_path), "--mission", str(bad)]) == 2
    assert "bad.waypoints: line 2: 2 columns" in capsys.readouterr().err
