"""UAS zones: ED-269 / ED-318 files read through uas-standards, evaluated per flight, kept by
the planner (impassable with a margin, exact on what remains), reported and drawn."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rasterio
import shapely
from affine import Affine
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from implicitdict import ImplicitDict
from pyproj import Transformer
from test_planner import reference_cost
from uas_standards import eurocae_ed318 as ed318
from uas_standards.eurocae_ed269 import ED269Schema
from uas_standards.eurocae_ed318 import ED318Schema

from saferoute import zones
from saferoute.constraints import Flight
from saferoute.errors import DataError, InputError, NoRouteError
from saferoute.geo import BBox, Grid, LatLon, ground_distance_m, local_crs
from saferoute.mapfile import ClassMap
from saferoute.route import plan_route
from saferoute.synthetic import city_classes
from saferoute.zones import read

BOX = BBox(60.1650, 24.9360, 60.1720, 24.9480)
START = LatLon(60.1660, 24.9380)
GOAL = LatLon(60.1710, 24.9460)
MONDAY_9 = datetime(2026, 6, 1, 9, 0, tzinfo=UTC)  # 1 June 2026 is a Monday


def volume269(
    shape: dict[str, Any],
    lower: float | None = 0,
    upper: float | None = 120,
    uom: str = "M",
    ref: str = "AGL",
) -> dict[str, Any]:
    v: dict[str, Any] = {
        "uomDimensions": uom,
        "lowerVerticalReference": ref,
        "upperVerticalReference": ref,
        "horizontalProjection": shape,
    }
    if lower is not None:
        v["lowerLimit"] = lower
    if upper is not None:
        v["upperLimit"] = upper
    return v


def circle(lat: float, lon: float, radius: float) -> dict[str, Any]:
    return {"type": "Circle", "center": [lon, lat], "radius": radius}


def square(lat: float, lon: float, half_m: float) -> dict[str, Any]:
    dlat = half_m / 111_300.0
    dlon = half_m / (111_300.0 * math.cos(math.radians(lat)))
    ring = [
        [lon - dlon, lat - dlat],
        [lon + dlon, lat - dlat],
        [lon + dlon, lat + dlat],
        [lon - dlon, lat + dlat],
        [lon - dlon, lat - dlat],
    ]
    return {"type": "Polygon", "coordinates": [ring]}


def zone269(
    ident: str,
    restriction: str,
    volumes: list[dict[str, Any]],
    applicability: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    return {
        "identifier": ident,
        "country": "FIN",
        "name": f"zone {ident}",
        "type": "COMMON",
        "restriction": restriction,
        "reason": ["SENSITIVE"],
        "applicability": applicability or [{"permanent": "YES"}],
        "zoneAuthority": [{"name": "Traficom", "purpose": "AUTHORIZATION"}],
        "geometry": volumes,
    }


def ed269(*features: dict[str, Any]) -> dict[str, Any]:
    return {"title": "test zones", "features": list(features)}


def read269(doc: dict[str, Any]) -> zones.ZoneSet:
    return zones.read_bytes(json.dumps(doc).encode(), "test.json")


# ---------------------------------------------------------------------------- reading


def test_ed269_circle_feet_amsl_schedule_missing_limits_and_round_trip() -> None:
    doc = ed269(
        zone269("C1", "PROHIBITED", [volume269(circle(60.1685, 24.9420, 300), 0, 400, "FT")]),
        zone269(
            "S1",
            "REQ_AUTHORISATION",
            [volume269(square(60.168, 24.94, 50), None, None)],
            [
                {
                    "permanent": "NO",
                    "schedule": [
                        {"day": ["MON"], "startTime": "08:00:00.00Z", "endTime": "10:00:00.00Z"}
                    ],
                }
            ],
        ),
        zone269("A1", "CONDITIONAL", [volume269(square(60.17, 24.945, 40), 100, 300, "M", "AMSL")]),
    )
    model = ED269Schema.from_dict(doc)  # the file is valid ED-269 to the reference models
    got = read269(doc)
    assert got.format == "ED-269" and got.warnings == ()
    c1, s1, a1 = got.zones
    v = c1.volumes[0]
    assert v.upper_m == pytest.approx(400 * 0.3048) and v.lower_m == 0
    # 300 FT radius, as a polygon covering the circle: its inscribed radius is the circle's
    crs = local_crs(LatLon(60.1685, 24.9420))
    m = zones.constraint.to_crs(c1.shape, crs)
    c = zones.constraint.to_crs(shapely.Point(24.9420, 60.1685), crs)
    assert m.exterior.distance(c) == pytest.approx(300 * 0.3048, rel=1e-3)
    assert s1.volumes[0].lower_m == 0 and math.isinf(s1.volumes[0].upper_m)
    assert s1.active(MONDAY_9, MONDAY_9) and not s1.active(
        datetime(2026, 6, 2, 9, tzinfo=UTC), datetime(2026, 6, 2, 12, tzinfo=UTC)
    )
    assert a1.volumes[0].band_overlaps(50.0) == (True, True)  # AMSL: conservative, said so
    # round trip: the models' own serialisation reads back to the same zones
    again = read269(json.loads(json.dumps(model)))
    assert [z.identifier for z in again.zones] == ["C1", "S1", "A1"]
    for z0, z1 in zip(got.zones, again.zones, strict=True):
        assert z0.restriction == z1.restriction and z0.applicability == z1.applicability
        assert z0.shape.equals_exact(z1.shape, 1e-9)
        assert [(v.lower_m, v.upper_m) for v in z0.volumes] == [
            (v.lower_m, v.upper_m) for v in z1.volumes
        ]


def test_untidy_ed269_is_accepted_with_warnings() -> None:
    ring = square(60.168, 24.94, 50)
    ring["coordinates"][0].pop()  # not closed
    z = zone269(
        "U1",
        "req_authorization",
        [volume269(ring, 0, 50, "ft"), volume269(circle(60.169, 24.941, 20), None, None)],
        [
            {
                "schedule": [
                    {"day": ["mon", "TUE"], "startTime": "22:00:00Z", "endTime": "02:00:00Z"},
                    {"day": ["SAT"], "startTime": "06:00", "endTime": "24:00"},
                ]
            }
        ],
    )
    del z["zoneAuthority"]
    with pytest.raises(Exception, match="not a valid Restriction"):
        ED269Schema.from_dict(ed269(copy.deepcopy(z)))  # the models alone refuse this file
    got = read269(ed269(z))
    (zone,) = got.zones
    assert zone.restriction == "REQ_AUTHORISATION" and len(zone.volumes) == 2
    text = "\n".join(got.warnings)
    for expected in (
        "REQ_AUTHORIZATION",
        "22:00:00Z",
        "'06:00' has no zone; read as UTC",
        "end of the day",
        "permanent: missing; read as NO",
        "ring not closed",
        "zoneAuthority: missing",
    ):
        assert expected in text
    assert all(w.startswith("zone 'U1', ") for w in got.warnings)
    # overnight: Monday 23:00 and Tuesday 01:00 are inside, Monday 12:00 is not
    assert zone.active(datetime(2026, 6, 1, 23, tzinfo=UTC), datetime(2026, 6, 1, 23, tzinfo=UTC))
    assert zone.active(datetime(2026, 6, 2, 1, tzinfo=UTC), datetime(2026, 6, 2, 1, tzinfo=UTC))
    assert not zone.active(MONDAY_9.replace(hour=12), MONDAY_9.replace(hour=13))
    assert zone.active(datetime(2026, 6, 6, 23, 59, tzinfo=UTC), datetime(2026, 6, 7, tzinfo=UTC))


def _broken(change: Any) -> dict[str, Any]:
    z = zone269("B7", "PROHIBITED", [volume269(circle(60.1685, 24.942, 50))])
    change(z)
    return ed269(z)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda z: z.update(restriction="FORBIDDEN"), r"zone 'B7', restriction: 'FORBIDDEN'"),
        (lambda z: z["geometry"][0].pop("uomDimensions"), r"B7', uomDimensions: limits without"),
        (
            lambda z: z["geometry"][0].pop("upperVerticalReference"),
            r"B7', upperVerticalReference: a upper limit without AGL or AMSL",
        ),
        (
            lambda z: z["geometry"][0]["horizontalProjection"].pop("radius"),
            r"B7', radius: a circle needs a radius",
        ),
        (
            lambda z: z["geometry"][0]["horizontalProjection"].update(center=[24.9, 95.0]),
            r"B7', horizontalProjection.center: position 24.9,95.0 is off the globe",
        ),
        (
            lambda z: z.update(
                applicability=[{"permanent": "NO", "startDateTime": "2026-06-01T08:00:00"}]
            ),
            r"B7', startDateTime: '2026-06-01T08:00:00' has no time zone",
        ),
        (
            lambda z: z.update(
                applicability=[
                    {
                        "permanent": "NO",
                        "startDateTime": "2026-06-02T08:00:00Z",
                        "endDateTime": "2026-06-01T08:00:00Z",
                    }
                ]
            ),
            r"B7', endDateTime: .* is before the start",
        ),
        (lambda z: z["geometry"][0].update(upperLimit="high"), r"B7', upperLimit: must be a num"),
        (lambda z: z.update(geometry=[]), r"B7', geometry: a zone needs at least one volume"),
        (
            lambda z: z.update(
                applicability=[
                    {"schedule": [{"day": ["XYZ"], "startTime": "08:00Z", "endTime": "09:00Z"}]}
                ]
            ),
            r"B7', applicability.*day",
        ),
        (lambda z: z.pop("country"), r"B7', country"),
    ],
)
def test_ambiguous_or_invalid_zones_are_refused_naming_zone_and_field(
    change: Any, message: str
) -> None:
    with pytest.raises(DataError, match=message):
        read269(_broken(change))


def test_hostile_and_malformed_files(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(DataError, match="not JSON"):
        zones.read_bytes(b'{"features": [', "x.json")
    with pytest.raises(DataError, match="nested deeper than"):
        zones.read_bytes(b'{"features": [' + b"[" * 200 + b"]" * 200 + b"]}", "x.json")
    with pytest.raises(DataError, match="not JSON|nested deeper"):
        zones.read_bytes(b"[" * 100_000 + b"]" * 100_000, "x.json")
    with pytest.raises(DataError, match="not a zone file; accepted: ED-269 JSON"):
        zones.read_bytes(b'{"type": "Feature"}', "x.json")
    with pytest.raises(DataError, match="cannot read zone file"):
        zones.read_file(tmp_path / "missing.json")
    monkeypatch.setattr(read, "MAX_BYTES", 1000)
    big = tmp_path / "big.json"
    big.write_text(json.dumps(ed269(*[zone269(f"Z{i}", "PROHIBITED", []) for i in range(20)])))
    with pytest.raises(DataError, match="larger than the 1,000 bytes accepted"):
        zones.read_file(big)
    monkeypatch.setattr(read, "MAX_BYTES", 10**6)
    monkeypatch.setattr(read, "MAX_ZONES", 5)
    with pytest.raises(DataError, match="20 zones, more than the 5"):
        zones.read_bytes(big.read_bytes())
    monkeypatch.setattr(read, "MAX_VERTICES", 100)
    ring = [[24.94 + 1e-5 * i, 60.168 + 1e-5 * (i % 2)] for i in range(200)]
    ring.append(ring[0])
    poly = {"type": "Polygon", "coordinates": [ring]}
    with pytest.raises(DataError, match="more than 100 vertices"):
        read269(ed269(zone269("V", "PROHIBITED", [volume269(poly)])))


def feature318(ident: str, kind: str, geometry: dict[str, Any], **props: Any) -> dict[str, Any]:
    return {
        "type": "Feature",
        "properties": {
            "identifier": ident,
            "country": "CHE",
            "name": [{"text": f"Zone {ident}", "lang": "en-GB"}, {"text": "Zone", "lang": "de"}],
            "type": kind,
            "variant": "COMMON",
            "reason": ["AIR_TRAFFIC"],
            "zoneAuthority": [
                {"purpose": "AUTHORIZATION", "name": [{"text": "FOCA", "lang": "en"}]}
            ],
            **props,
        },
        "geometry": geometry,
    }


def layer(lower: float, upper: float, uom: str = "m", ref: str = "AGL") -> dict[str, Any]:
    return {
        "lower": lower,
        "upper": upper,
        "lowerReference": ref,
        "upperReference": ref,
        "uom": uom,
    }


def test_ed318_polygons_circles_multi_volume_and_round_trip() -> None:
    poly = square(60.168, 24.94, 50) | {"layer": layer(0, 120)}
    point = {
        "type": "Point",
        "coordinates": [24.945, 60.170],
        "extent": {"subType": "Circle", "radius": 300},
        "layer": layer(0, 400, "ft"),
    }
    collection = {
        "type": "GeometryCollection",
        "geometries": [
            square(60.169, 24.943, 30) | {"layer": layer(0, 60)},
            square(60.169, 24.943, 80) | {"layer": layer(60, 150, "m", "WGS84")},
        ],
    }
    doc = {
        "type": "FeatureCollection",
        "metadata": {"provider": [{"text": "test", "lang": "en"}]},
        "features": [
            feature318("E1", "PROHIBITED", poly),
            feature318(
                "E2",
                "REQ_AUTHORIZATION",
                point,
                limitedApplicability=[
                    {
                        "startDateTime": "2026-06-01T00:00:00Z",
                        "endDateTime": "2026-06-30T00:00:00Z",
                        "schedule": [{"day": ["MON"], "startTime": "08:00", "endTime": "10:00"}],
                    }
                ],
            ),
            feature318("E3", "CONDITIONAL", collection, restrictionConditions="notify"),
        ],
    }
    # uas-standards 4.4 / implicitdict 5 read the geometry union as Optional[Point]: only
    # Points pass the whole-file model, so the reader checks each geometry with its own class
    # (and keeps working once a release fixes the union)
    bare = copy.deepcopy(doc)
    geometries = [f.pop("geometry") for f in bare["features"]]
    model = json.loads(json.dumps(ED318Schema.from_dict(bare)))
    for f, g in zip(model["features"], geometries, strict=True):
        parts = g["geometries"] if g["type"] == "GeometryCollection" else [g]
        typed = [ImplicitDict.parse(p, getattr(ed318, p["type"])) for p in parts]
        f["geometry"] = (
            {"type": "GeometryCollection", "geometries": typed} if len(typed) > 1 else typed[0]
        )
    got = zones.read_bytes(json.dumps(doc).encode())
    assert got.format == "ED-318"
    e1, e2, e3 = got.zones
    assert e1.name == "Zone E1" and e1.restriction == "PROHIBITED"
    assert e2.restriction == "REQ_AUTHORISATION"
    assert e2.volumes[0].upper_m == pytest.approx(400 * 0.3048)
    assert e2.active(MONDAY_9, MONDAY_9) and not e2.active(
        MONDAY_9.replace(month=7), MONDAY_9.replace(month=7)
    )
    assert len(e3.volumes) == 2 and e3.conditions == "notify"
    assert [v.band_overlaps(50.0) for v in e3.volumes] == [(True, False), (True, True)]
    assert any("WGS84 heights read as AMSL" in w for w in got.warnings)
    again = zones.read_bytes(json.dumps(model).encode())
    assert [(z.identifier, z.restriction) for z in again.zones] == [
        (z.identifier, z.restriction) for z in got.zones
    ]
    assert all(
        a.shape.equals_exact(b.shape, 1e-9) for a, b in zip(got.zones, again.zones, strict=True)
    )
    bad = copy.deepcopy(doc)
    bad["features"][1]["geometry"]["extent"].pop("radius")
    with pytest.raises(DataError, match="zone 'E2', .*radius"):
        zones.read_bytes(json.dumps(bad).encode())
    bad = copy.deepcopy(doc)
    bad["features"][0]["geometry"]["type"] = "LineString"
    with pytest.raises(DataError, match="zone 'E1'"):
        zones.read_bytes(json.dumps(bad).encode())


def test_vertical_band_and_applicability_decide_which_zones_apply() -> None:
    high = zone269("H", "PROHIBITED", [volume269(circle(60.1685, 24.942, 100), 60, 120)])
    later = zone269(
        "L",
        "PROHIBITED",
        [volume269(circle(60.1685, 24.942, 100))],
        [{"permanent": "NO", "startDateTime": "2026-06-01T12:00:00Z"}],
    )
    got = read269(ed269(high, later))
    grid = Grid.for_bbox(BOX, 2.0)
    rule = zones.ZoneConstraint(got.zones)

    def at(alt: float, t: datetime) -> set[str]:
        return {a.zone.identifier for a in rule.applied(grid, Flight(START, GOAL, alt, 8.0, t))}

    assert at(50.0, MONDAY_9) == set()
    assert at(60.0, MONDAY_9) == {"H"}  # touching the lower limit counts
    assert at(50.0, MONDAY_9.replace(hour=12)) == {"L"}
    # the window is a safe bound: 3 x the straight line at 8 m/s plus 5 minutes
    t0, t1 = rule.window(Flight(START, GOAL, 50.0, 8.0, MONDAY_9))
    straight = ground_distance_m(START, GOAL)
    assert (t1 - t0).total_seconds() == pytest.approx(300 + 3 * straight / 8.0)


# ---------------------------------------------------------------------------- planning


@pytest.fixture(scope="module")
def city() -> ClassMap:
    grid = Grid.for_bbox(BOX, 2.0)
    return ClassMap(city_classes(*grid.shape, seed=3), grid)


@pytest.fixture(scope="module")
def free_mid(city: ClassMap) -> LatLon:
    """A point in the middle of the least-risk route without zones."""
    route = plan_route(city, START, GOAL)
    return route.mission.waypoints[len(route.mission.waypoints) // 2]


def _on_route(mid: LatLon, ident: str, restriction: str, radius: float = 60) -> dict[str, Any]:
    return zone269(ident, restriction, [volume269(circle(mid.lat, mid.lon, radius))])


def test_route_bends_around_a_prohibited_zone_and_reports_it(
    city: ClassMap, free_mid: LatLon
) -> None:
    got = read269(ed269(_on_route(free_mid, "P1", "PROHIBITED")))
    rule = zones.ZoneConstraint(got.zones)
    free = plan_route(city, START, GOAL, departure=MONDAY_9)
    route = plan_route(city, START, GOAL, constraints=[rule], departure=MONDAY_9)
    line = zones.route_line(city.grid, route.waypoint_pixels)
    zone_m = zones.constraint.to_crs(got.zones[0].shape, city.grid.crs)
    assert line.distance(zone_m) >= rule.margin_m - 1e-6
    assert route.receipt.route.length_m > free.receipt.route.length_m
    section = route.receipt.to_dict()["zones"]
    (entry,) = section["zones"]
    assert entry["id"] == "P1" and entry["restriction"] == "PROHIBITED" and entry["blocking"]
    assert entry["metres_inside"] == 0
    assert rule.margin_m <= entry["distance_m"] <= rule.margin_m + zones.constraint.NEAR_M
    assert entry["active"][0]["from"] == "2026-06-01T09:00:00+00:00"
    assert section["margin_m"] == 10 and section["blocking"] == 1
    flight = Flight(START, GOAL, 50.0, 8.0, MONDAY_9)
    ref = reference_cost(
        rule.apply(city, city.weight_array(), flight),
        city.grid.pixel_of(START),
        city.grid.pixel_of(GOAL),
        city.grid.gsd_m,
    )
    assert route.receipt.optimal_path_cost == pytest.approx(ref, rel=1e-9)


def test_authorisation_conditional_and_no_restriction(city: ClassMap, free_mid: LatLon) -> None:
    got = read269(
        ed269(
            _on_route(free_mid, "R1", "REQ_AUTHORISATION"),
            _on_route(free_mid, "N1", "NO_RESTRICTION", 200),
        )
    )
    free = plan_route(city, START, GOAL, departure=MONDAY_9)
    authorised = zones.ZoneConstraint(got.zones, frozenset({"R1"}))
    route = plan_route(city, START, GOAL, constraints=[authorised], departure=MONDAY_9)
    assert route.receipt.route.length_m == pytest.approx(free.receipt.route.length_m)
    entries = {e["id"]: e for e in route.receipt.to_dict()["zones"]["zones"]}
    assert entries["R1"]["authorised"] and not entries["R1"]["blocking"]
    assert entries["R1"]["metres_inside"] > 50 and entries["N1"]["metres_inside"] > 100
    unauthorised = zones.ZoneConstraint(got.zones)
    around = plan_route(city, START, GOAL, constraints=[unauthorised], departure=MONDAY_9)
    entries = {e["id"]: e for e in around.receipt.to_dict()["zones"]["zones"]}
    assert entries["R1"]["blocking"] and entries["R1"]["metres_inside"] == 0
    with pytest.raises(InputError, match="authorisation for unknown zone"):
        zones.ZoneConstraint(got.zones, frozenset({"NOPE"}))

    cond = read269(ed269(_on_route(free_mid, "C1", "CONDITIONAL", 100)))
    for factor in (1.0, 50.0):
        rule = zones.ZoneConstraint(cond.zones, conditional_factor=factor)
        r = plan_route(city, START, GOAL, constraints=[rule], departure=MONDAY_9)
        (entry,) = r.receipt.to_dict()["zones"]["zones"]
        assert entry["restriction"] == "CONDITIONAL" and not entry["blocking"]
        if factor == 1.0:
            assert r.receipt.optimal_path_cost == pytest.approx(free.receipt.optimal_path_cost)
        else:  # much heavier inside: the route keeps out, at a higher cost
            assert entry["metres_inside"] < 1.0
            assert r.receipt.route.cost > free.receipt.route.cost


def test_start_or_goal_inside_and_no_way_around_name_the_zones(city: ClassMap) -> None:
    inside = read269(
        ed269(zone269("S9", "PROHIBITED", [volume269(circle(START.lat, START.lon, 30))]))
    )
    with pytest.raises(InputError, match=r"the start is where .*PROHIBITED zone S9 'zone S9'"):
        plan_route(city, START, GOAL, constraints=[zones.ZoneConstraint(inside.zones)])
    b = city.grid.bbox()
    wall = {
        "type": "Polygon",
        "coordinates": [
            [
                [b.west - 0.01, 60.1690],
                [b.east + 0.01, 60.1690],
                [b.east + 0.01, 60.1693],
                [b.west - 0.01, 60.1693],
                [b.west - 0.01, 60.1690],
            ]
        ],
    }
    walled = read269(ed269(zone269("W1", "REQ_AUTHORISATION", [volume269(wall)])))
    with pytest.raises(NoRouteError, match=r"rule in force \(zones\)"):
        plan_route(city, START, GOAL, constraints=[zones.ZoneConstraint(walled.zones)])


def test_a_route_that_outlasts_the_window_is_rechecked(city: ClassMap, free_mid: LatLon) -> None:
    # planned with a 1x window (to 09:11:11) the zone, active from 09:11:20, is not blocked;
    # the route (with the 5 min overhead) lasts past it and crosses it: refused, named
    late = zone269(
        "T1",
        "PROHIBITED",
        [volume269(circle(free_mid.lat, free_mid.lon, 60))],
        [{"permanent": "NO", "startDateTime": "2026-06-01T09:11:20Z"}],
    )
    got = read269(ed269(late))
    rule = zones.ZoneConstraint(got.zones, window_factor=1.0)
    with pytest.raises(
        NoRouteError, match=r"past the window .* PROHIBITED zone T1.*--window-factor"
    ):
        plan_route(city, START, GOAL, constraints=[rule], departure=MONDAY_9, speed_mps=2.0)
    wide = zones.ZoneConstraint(got.zones, window_factor=3.0)
    route = plan_route(city, START, GOAL, constraints=[wide], departure=MONDAY_9, speed_mps=2.0)
    assert route.receipt.to_dict()["zones"]["zones"][0]["metres_inside"] == 0


@st.composite
def scenes(
    draw: st.DrawFn,
) -> tuple[ClassMap, list[dict[str, Any]], float, tuple[int, int], tuple[int, int]]:
    h = draw(st.integers(20, 45))
    w = draw(st.integers(20, 45))
    gsd = draw(st.sampled_from([1.0, 2.0, 3.0]))
    grid = Grid.for_bbox(
        BBox(60.1650, 24.9360, 60.1650 + h * gsd / 111_300, 24.9360 + w * gsd / 55_500), gsd
    )
    classes = city_classes(*grid.shape, seed=draw(st.integers(0, 10_000)))
    cmap = ClassMap(classes, grid)
    H, W = grid.shape
    features = []
    for i in range(draw(st.integers(1, 4))):
        r, c = draw(st.floats(0, H - 1)), draw(st.floats(0, W - 1))
        lat, lon = grid.to_latlon(c, r)
        size = draw(st.floats(1.0, 8.0)) * gsd
        shape = circle(lat, lon, size) if draw(st.booleans()) else square(lat, lon, size)
        kind = draw(st.sampled_from(["PROHIBITED", "REQ_AUTHORISATION", "CONDITIONAL"]))
        features.append(zone269(f"Z{i}", kind, [volume269(shape)]))
    margin = draw(st.sampled_from([0.0, 1.0, 3.0, 10.0]))
    start = (draw(st.integers(0, H - 1)), draw(st.integers(0, W - 1)))
    goal = (draw(st.integers(0, H - 1)), draw(st.integers(0, W - 1)))
    return cmap, features, margin, start, goal


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes())
def test_no_route_enters_a_blocking_zone_and_it_is_optimal_among_those_that_dont(
    scene: tuple[ClassMap, list[dict[str, Any]], float, tuple[int, int], tuple[int, int]],
) -> None:
    cmap, features, margin, s, g = scene
    assume(s != g)
    got = read269(ed269(*features))
    rule = zones.ZoneConstraint(got.zones, margin_m=margin)
    grid = cmap.grid
    start, goal = (LatLon(*grid.to_latlon(float(p[1]), float(p[0]))) for p in (s, g))
    flight = Flight(start, goal, 50.0, 8.0, MONDAY_9)
    w_plan = rule.apply(cmap, cmap.weight_array(), flight)
    assume(np.isfinite(w_plan[s]) and np.isfinite(w_plan[g]))
    ref = reference_cost(w_plan, s, g, grid.gsd_m)
    try:
        route = plan_route(cmap, start, goal, constraints=[rule], departure=MONDAY_9)
    except NoRouteError:
        assert math.isinf(ref)
        return
    assert route.receipt.optimal_path_cost == pytest.approx(ref, rel=1e-9)
    line = zones.route_line(grid, route.waypoint_pixels)
    for z in got.zones:
        if z.restriction in zones.constraint.BLOCKING:
            zone_m = zones.constraint.to_crs(z.shape, grid.crs)
            assert line.distance(zone_m) >= margin - 1e-6, z.identifier


def _osm_xml(ways: list[tuple[dict[str, str], list[tuple[float, float]]]]) -> str:
    nodes, xml_ways = [], []
    n = 0
    for w, (tags, pts) in enumerate(ways, start=1):
        refs = []
        for lat, lon in pts:
            n += 1
            nodes.append(f'<node id="{n}" version="1" lat="{lat:.7f}" lon="{lon:.7f}"/>')
            refs.append(n)
        refs.append(refs[0])
        nd = "".join(f'<nd ref="{r}"/>' for r in refs)
        tag = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        xml_ways.append(f'<way id="{w}" version="1">{nd}{tag}</way>')
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6" generator="test">'
        f'<bounds minlat="{BOX.south}" minlon="{BOX.west}" maxlat="{BOX.north}" '
        f'maxlon="{BOX.east}"/>' + "".join(nodes) + "".join(xml_ways) + "</osm>"
    )


def _corners(lat: float, lon: float, half_m: float) -> list[tuple[float, float]]:
    ring = square(lat, lon, half_m)["coordinates"][0][:-1]
    return [(la, lo) for lo, la in ring]


def test_advisory_zones_from_osm(tmp_path: Path, city: ClassMap) -> None:
    path = tmp_path / "area.osm"
    path.write_text(
        _osm_xml(
            [
                ({"aeroway": "heliport", "name": "Pad"}, _corners(60.1685, 24.9420, 10)),
                ({"amenity": "prison"}, _corners(60.1700, 24.9400, 30)),
                ({"landuse": "military"}, _corners(60.1670, 24.9450, 30)),
                ({"building": "yes"}, _corners(60.1690, 24.9440, 10)),
            ]
        )
    )
    got = zones.osm.advisory_zones(path, BOX, heliport_buffer_m=100)
    assert got.format == "OSM"
    by_id = {z.identifier: z for z in got.zones}
    assert set(by_id) == {"osm-way-1", "osm-way-2", "osm-way-3"}
    assert all(z.advisory and z.restriction == "REQ_AUTHORISATION" for z in got.zones)
    assert by_id["osm-way-1"].name == "Pad (heliport, from OSM)"
    pad_m = zones.constraint.to_crs(by_id["osm-way-1"].shape, city.grid.crs)
    assert pad_m.area == pytest.approx(math.pi * 110**2, rel=0.1)  # the pad grown by 100 m
    rule = zones.ZoneConstraint(got.zones)
    route = plan_route(city, START, GOAL, constraints=[rule], departure=MONDAY_9)
    section = route.receipt.to_dict()["zones"]
    assert any("advisory zones are drawn from OpenStreetMap" in n for n in section["notes"])
    assert all(e["advisory"] and e["metres_inside"] == 0 for e in section["zones"])
    with pytest.raises(InputError, match="heliport buffer"):
        zones.osm.advisory_zones(path, BOX, heliport_buffer_m=-1)


def test_heliports_and_helipads_as_areas_and_nodes_get_the_buffer(
    tmp_path: Path, city: ClassMap
) -> None:
    # an OSM file as mappers draw them: a heliport area with a pad inside it, a helipad
    # polygon on a hospital roof, a lone helipad node and a heliport node
    xml = _osm_xml(
        [
            ({"aeroway": "heliport", "name": "Port"}, _corners(60.1685, 24.9420, 20)),
            ({"aeroway": "helipad", "name": "Pad in port"}, _corners(60.1685, 24.9420, 5)),
            ({"aeroway": "helipad", "name": "Roof"}, _corners(60.1700, 24.9450, 8)),
        ]
    )
    nodes = (
        '<node id="901" version="1" lat="60.1670000" lon="24.9390000">'
        '<tag k="aeroway" v="helipad"/><tag k="name" v="Lone pad"/></node>'
        '<node id="902" version="1" lat="60.1712000" lon="24.9380000">'
        '<tag k="aeroway" v="heliport"/></node>'
        '<node id="903" version="1" lat="60.1660000" lon="24.9470000">'
        '<tag k="aeroway" v="aerodrome"/></node>'  # an aerodrome as a point has no extent
    )
    path = tmp_path / "heli.osm"
    path.write_text(xml.replace("</osm>", nodes + "</osm>"))
    got = zones.osm.advisory_zones(path, BOX, heliport_buffer_m=60)
    by_id = {z.identifier: z for z in got.zones}
    # the pad inside the port is the port's zone; the aerodrome node is not a zone
    assert set(by_id) == {"osm-way-1", "osm-way-3", "osm-node-901", "osm-node-902"}
    assert by_id["osm-way-3"].name == "Roof (helipad, from OSM)"
    assert by_id["osm-node-901"].name == "Lone pad (helipad, from OSM)"
    assert by_id["osm-node-902"].name == "heliport (heliport, from OSM)"
    area = {k: zones.constraint.to_crs(z.shape, city.grid.crs).area for k, z in by_id.items()}
    # a node becomes a disc of the buffer, an area the area grown by it (a 16 m square
    # grown by 60 m: 16^2 + 4*16*60 + pi*60^2)
    assert area["osm-node-901"] == pytest.approx(math.pi * 60**2, rel=0.02)
    assert area["osm-way-3"] == pytest.approx(16**2 + 4 * 16 * 60 + math.pi * 60**2, rel=0.05)
    assert area["osm-way-1"] == pytest.approx(40**2 + 4 * 40 * 60 + math.pi * 60**2, rel=0.05)
    assert all(z.advisory and z.restriction == "REQ_AUTHORISATION" for z in got.zones)
    # the planner keeps off them all, by the zone margin
    rule = zones.ZoneConstraint(got.zones)
    route = plan_route(city, START, GOAL, constraints=[rule], departure=MONDAY_9)
    line = zones.constraint.route_line(city.grid, route.waypoint_pixels)
    for z in got.zones:
        assert line.distance(zones.constraint.to_crs(z.shape, city.grid.crs)) >= 10.0 - 1.5
    # no buffer: a node is still a small disc (1 m), an area stays as mapped
    bare = {z.identifier: z for z in zones.osm.advisory_zones(path, BOX, 0).zones}
    pad_m = zones.constraint.to_crs(bare["osm-node-901"].shape, city.grid.crs)
    assert pad_m.area == pytest.approx(math.pi, rel=0.05)
    roof_m = zones.constraint.to_crs(bare["osm-way-3"].shape, city.grid.crs)
    assert roof_m.area == pytest.approx(16**2, rel=0.05)


def _sloping_dtm(tmp: Path, grid: Grid) -> Path:
    """A DTM GeoTIFF in EPSG:3067 (10 m cells) over ``grid``: ground rising eastwards from
    10 m at the map's west edge, 7.5 m per 100 m (a valley west, a hill east)."""
    to3067 = Transformer.from_crs(4326, 3067, always_xy=True)
    box = grid.bbox().padded(50)
    xs, ys = to3067.transform([box.west, box.east], [box.south, box.north])
    x0, y1 = math.floor(min(xs)), math.ceil(max(ys))
    w, h = math.ceil((max(xs) - x0) / 10), math.ceil((y1 - min(ys)) / 10)
    west, _ = to3067.transform(BOX.west, BOX.south)
    cx = x0 + (np.arange(w) + 0.5) * 10
    ground = np.tile(10.0 + 0.075 * (cx - west), (h, 1))
    path = tmp / "dtm.tif"
    with rasterio.open(
        path, "w", driver="GTiff", width=w, height=h, count=1, dtype="float32",
        crs="EPSG:3067", transform=Affine(10, 0, x0, 0, -10, y1),
    ) as dst:  # fmt: skip
        dst.write(ground.astype(np.float32), 1)
    return path


def test_amsl_limits_are_read_against_the_terrain_model(
    tmp_path: Path, city: ClassMap, free_mid: LatLon
) -> None:
    from saferoute import obstacles
    from saferoute.mapfile import Layer

    none = Layer(np.zeros(city.grid.shape, np.float32), "m", {"source": "test"})
    layers = obstacles.from_rasters(
        city.grid, city.classes, None, _sloping_dtm(tmp_path, city.grid), none
    )
    hilly = dataclasses.replace(city, layers=layers)
    ground = hilly.layers["terrain"].values
    at = {p: float(ground[city.grid.pixel_of(p)]) for p in (START, GOAL, free_mid)}
    assert at[START] < 25 < 45 < at[GOAL]  # take-off in the valley, or on the hill
    # a zone on the straight-ish route whose floor, 90 m AMSL, is above a flight 50 m over
    # the valley (~68 m AMSL) but not over the hill (~100 m AMSL)
    floor = zone269(
        "F", "PROHIBITED", [volume269(circle(free_mid.lat, free_mid.lon, 60), 90, 300, ref="AMSL")]
    )
    rule = zones.ZoneConstraint(read269(ed269(floor)).zones)
    shape_m = zones.constraint.to_crs(rule.zones[0].shape, city.grid.crs)

    def flown(cmap: ClassMap, a: LatLon, b: LatLon) -> tuple[float, dict[str, Any]]:
        route = plan_route(cmap, a, b, 50.0, constraints=[rule], departure=MONDAY_9)
        line = zones.constraint.route_line(cmap.grid, route.waypoint_pixels)
        return float(line.distance(shape_m)), route.receipt.to_dict()["zones"]

    plain = plan_route(hilly, START, GOAL, 50.0, departure=MONDAY_9)
    plain_line = zones.constraint.route_line(city.grid, plain.waypoint_pixels)
    assert plain_line.intersects(shape_m)  # the zone lies on the unconstrained route
    # from the valley: the floor is above the flight, the route is today's unconstrained one
    d, section = flown(hilly, START, GOAL)
    assert d == pytest.approx(float(plain_line.distance(shape_m))) and d == 0.0
    assert section["amsl_rule"] == "terrain model" and section["applied"] == 0
    assert any("terrain model (DTM): the flight is at" in n for n in section["notes"])
    # the same flight with no terrain model: the conservative reading keeps off the zone
    d, section = flown(city, START, GOAL)
    assert d >= rule.margin_m - 2.0 and section["amsl_rule"] == "conservative"
    (entry,) = section["zones"]
    assert entry["amsl_assumed"] and entry["vertical_rule"].startswith("AMSL, conservative")
    # from the hill: the flight reaches the floor, and the route keeps off the zone
    d, section = flown(hilly, GOAL, START)
    assert d >= rule.margin_m - 2.0 and section["applied"] == 1
    (entry,) = section["zones"]
    assert entry["vertical_rule"] == "AMSL with the terrain model" and not entry["amsl_assumed"]
    assert entry["takeoff_ground_m"] == pytest.approx(at[GOAL], abs=0.1)
    assert entry["ground_m"]["lowest"] < at[free_mid] < entry["ground_m"]["highest"]
    # a ceiling at 40 m AMSL: under the ground on the hill, above it in the valley
    for lon, applies in ((24.9470, False), (24.9370, True)):
        low = zone269("C", "PROHIBITED", [volume269(circle(60.1690, lon, 30), 0, 40, ref="AMSL")])
        ceiling = zones.ZoneConstraint(read269(ed269(low)).zones)
        flight = Flight(START, GOAL, 50.0, 8.0, MONDAY_9)
        terrain = zones.constraint.Terrain.of(hilly, flight)
        got = ceiling.applied(city.grid, flight, None, terrain)
        assert bool(got) is applies, lon
        assert ceiling.applied(city.grid, flight)  # without the terrain: conservative


def test_preview_draws_and_labels_zones(city: ClassMap, free_mid: LatLon) -> None:
    from saferoute.export import preview

    got = read269(ed269(_on_route(free_mid, "P1", "PROHIBITED")))
    rule = zones.ZoneConstraint(got.zones)
    route = plan_route(city, START, GOAL, constraints=[rule], departure=MONDAY_9)
    flight = Flight(START, GOAL, 50.0, 8.0, MONDAY_9)
    shapes = rule.shapes(city, route.waypoint_pixels, flight)
    plain = preview.render(route.mission, city, route.pixel_path)
    drawn = preview.render(route.mission, city, route.pixel_path, shapes)
    purple = np.all(drawn == preview.ZONE_RGB["PROHIBITED"], axis=-1)
    assert purple.sum() > 100 and not np.all(plain == preview.ZONE_RGB["PROHIBITED"], axis=-1).any()


def test_the_readme_example_zone_file_is_valid_ed269() -> None:
    path = Path(__file__).parent.parent / "docs" / "examples" / "zones-helsinki.json"
    ED269Schema.from_dict(json.loads(path.read_text()))
    got = zones.read_file(path)
    assert got.warnings == () and [z.restriction for z in got.zones] == [
        "PROHIBITED",
        "REQ_AUTHORISATION",
        "CONDITIONAL",
    ]
