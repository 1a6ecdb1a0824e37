"""MAVLink upload against real vehicle-side peers on 127.0.0.1 (see tests/vehicles.py)."""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest
from pyproj import Transformer
from shapely import LineString, Polygon

from readers import MavsdkImporter
from saferoute import missionfile
from saferoute.cli import main
from saferoute.errors import InputError
from saferoute.export import geojson, kml, qgc_plan, waypoints_file
from saferoute.export.items import (
    MAV_MISSION_TYPE_FENCE,
    MissionItem,
    fence_items,
    mission_items,
)
from saferoute.fence import corridor
from saferoute.geo import LatLon, local_crs
from saferoute.mission import Mission
from saferoute.transfer import (
    MissionRejected,
    ReadbackMismatch,
    Timeouts,
    TransferError,
    TransferTimeout,
    Vehicle,
    VehicleNotFound,
    compare,
    send_mission,
)
from vehicles import MavsdkVehicle, Relay, StrictAutopilot

# A zig-zag over central Helsinki: 40 waypoints, 43 mission items with home.
WAYPOINTS = tuple(
    LatLon(60.1662 + 0.00025 * i, 24.9378 + (0.0004 if i % 2 else 0.0) + 0.0002 * i)
    for i in range(40)
)
FAST = Timeouts(default_s=0.5, item_s=0.25, retries=5)
"""Shorter waits where a test makes the vehicle silent on purpose."""


@pytest.fixture(scope="module")
def mission() -> Mission:
    return Mission(WAYPOINTS, 45.5, 7.5)


@pytest.fixture
def vehicle() -> Iterator[MavsdkVehicle]:
    with MavsdkVehicle() as v:
        yield v


def _received(v: MavsdkVehicle) -> list[tuple[int, int, int, int, int, float]]:
    """What MAVSDK says it received (its own MissionPlan, not our read-back)."""
    plans = [
        (result, plan)
        for result, plan, *_ in v.incoming
        if plan.mission_items and plan.mission_items[0].mission_type == 0
    ]
    assert plans, "MAVSDK reported no incoming mission"
    result, plan = plans[-1]
    assert result.name == "SUCCESS"
    return [(i.seq, i.frame, i.command, i.x, i.y, i.z) for i in plan.mission_items]


def _ours(items: list) -> list[tuple[int, int, int, int, int, float]]:  # type: ignore[type-arg]
    return [(i.seq, i.frame, i.command, i.x, i.y, i.z) for i in items]


@pytest.mark.parametrize("link", ["udpout", "udpin", "tcp", "serial"])
def test_upload_and_read_back_identical(mission: Mission, link: str) -> None:
    items = mission_items(mission)
    with MavsdkVehicle(link) as vehicle:
        _upload_and_read_back(items, vehicle)


def _upload_and_read_back(items: list[MissionItem], vehicle: MavsdkVehicle) -> None:
    report = send_mission(vehicle.url, items)
    assert report.verified and report.mission_items == len(items) == 43
    assert _received(vehicle) == _ours(items)
    with Vehicle(vehicle.url) as link:
        back = link.download()
    assert compare(items, back) == []
    assert [b.param2 for b in back if b.command == 178] == [7.5]


def test_upload_with_fence(mission: Mission, vehicle: MavsdkVehicle) -> None:
    items = mission_items(mission)
    fence = fence_items(corridor(mission.waypoints, 20.0))
    report = send_mission(vehicle.url, items, fence)
    assert report.fence_items == len(fence) >= 4
    with Vehicle(vehicle.url) as link:
        assert compare(items, link.download()) == []  # the fence did not replace the mission
        back = link.download(MAV_MISSION_TYPE_FENCE)
    assert compare(fence, back) == []
    assert {b.command for b in back} == {5001} and {b.param1 for b in back} == {len(fence)}


def test_progress_reaches_the_end(mission: Mission, vehicle: MavsdkVehicle) -> None:
    seen: list[tuple[float, str]] = []
    send_mission(vehicle.url, mission_items(mission), progress=lambda f, s: seen.append((f, s)))
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions) and fractions[-1] == pytest.approx(1.0)
    assert any("upload mission" in s for _, s in seen)
    assert any("read back" in s for _, s in seen)


@pytest.mark.parametrize(
    "lose",
    [
        {("gcs", "MISSION_COUNT", None)},
        {("gcs", "MISSION_ITEM_INT", 5)},
        {("vehicle", "MISSION_REQUEST_INT", 7)},
        {("vehicle", "MISSION_ITEM_INT", 3)},  # on read-back
        {("vehicle", "MISSION_COUNT", None)},  # on read-back
        {("vehicle", "MISSION_ACK", None)},  # the final ack of the upload
    ],
    ids=["count", "item", "request", "readback-item", "readback-count", "final-ack"],
)
def test_lost_messages_are_retried(
    mission: Mission, vehicle: MavsdkVehicle, lose: set[tuple[str, str, int | None]]
) -> None:
    items = mission_items(mission)
    with Relay(vehicle.port, lose=set(lose)) as relay:
        report = send_mission(relay.url, items, timeouts=FAST)
        assert relay.lost == [(k, s) for _, k, s in lose]  # the loss really happened
    assert report.verified
    assert _received(vehicle) == _ours(items)
    if ("vehicle", "MISSION_ACK", None) in lose:
        assert any("ack was lost; the read-back matches" in n for n in report.compared)


def test_vehicle_silent_mid_upload_is_a_timeout(mission: Mission, vehicle: MavsdkVehicle) -> None:
    with Relay(vehicle.port, cut_after=20) as relay, pytest.raises(TransferTimeout) as exc:
        send_mission(relay.url, mission_items(mission), timeouts=FAST)
    assert "no answer from the vehicle to mission item" in str(exc.value)
    assert "after 5 retries" in str(exc.value)


def test_no_vehicle() -> None:
    with StrictAutopilot(silent_after_count=True) as a:
        url = a.url
    with pytest.raises(VehicleNotFound, match="no autopilot heartbeat on 'udpout:127.0.0.1"):
        send_mission(url, [], timeouts=Timeouts(heartbeat_s=1.0))


def test_rejection_is_named(mission: Mission) -> None:
    items = mission_items(mission)
    with StrictAutopilot(capacity=10) as a, pytest.raises(MissionRejected) as exc:
        send_mission(a.url, items, timeouts=FAST)
    assert exc.value.result == "MAV_MISSION_NO_SPACE"
    assert "rejected the mission upload: MAV_MISSION_NO_SPACE (after 0 of 43 items)" in str(
        exc.value
    )
    with StrictAutopilot(frames=frozenset({0})) as a, pytest.raises(MissionRejected) as exc:
        send_mission(a.url, items, timeouts=FAST)
    assert exc.value.result == "MAV_MISSION_UNSUPPORTED_FRAME"
    assert a.results == ["MAV_MISSION_UNSUPPORTED_FRAME"]


def test_hanging_vehicle_is_a_timeout(mission: Mission) -> None:
    with StrictAutopilot(silent_after_count=True) as a, pytest.raises(TransferTimeout) as exc:
        send_mission(a.url, mission_items(mission), timeouts=FAST)
    assert "MISSION_COUNT (43 mission items)" in str(exc.value)


def test_ardupilot_normalises_and_still_verifies(mission: Mission) -> None:
    items = mission_items(mission)
    fence = fence_items(corridor(mission.waypoints))
    with StrictAutopilot(flavour="ardupilot") as a:
        report = send_mission(a.url, items, fence)
        with Vehicle(a.url) as link:
            back, back_fence = link.download(), link.download(MAV_MISSION_TYPE_FENCE)
    assert report.verified and report.vehicle["autopilot"] == "MAV_AUTOPILOT_ARDUPILOTMEGA"
    assert any("item 0 (home) not compared" in n for n in report.compared)
    # what ArduPilot hands back differs from what was sent, in ways that do not matter...
    assert (back[0].x, back[0].y) == a.home != (items[0].x, items[0].y)
    assert back[2].command == 178 and back[2].frame == 0 != items[2].frame
    assert back[-1].command == 21 and back[-1].param4 == 1.0 != items[-1].param4
    assert {f.autocontinue for f in back_fence} == {0}
    # ...and compare() tells them from what does
    assert compare(items, back, skip_home=True) == []
    assert compare(items, back)[0].startswith("item 0: x ")
    moved = [*back[:5], type(back[5])(**{**back[5].__dict__, "y": back[5].y + 10}), *back[6:]]
    assert compare(items, moved, skip_home=True) == [f"item 5: y {items[5].y} != {items[5].y + 10}"]


def test_px4_numbering_frames_and_echoed_acks(mission: Mission) -> None:
    items = mission_items(mission)
    with StrictAutopilot(flavour="px4") as a:
        report = send_mission(a.url, items)
        stored = a.stored[0]
    assert report.verified and report.vehicle["autopilot"] == "MAV_AUTOPILOT_PX4"
    assert report.mission_items == len(items) - 1
    assert any("PX4 numbers missions without a home item" in n for n in report.compared)
    assert stored[0][2] == 22  # PX4's first item is the take-off, not a home at 0 m AMSL
    assert stored[1][1] == 2  # DO_CHANGE_SPEED in MAV_FRAME_MISSION, which PX4 requires
    assert {f[1] for f in stored if f[2] == 16} == {6}  # answered in the _INT frame
    assert a.results.count("MAV_MISSION_ACCEPTED") == 2  # the extra ack did not derail it


def test_px4_refuses_do_items_outside_mission_frame(mission: Mission) -> None:
    items = mission_items(mission)
    items[2] = type(items[2])(**{**items[2].__dict__, "frame": 3})
    with StrictAutopilot(flavour="px4") as a, pytest.raises(MissionRejected) as exc:
        send_mission(a.url, items, timeouts=FAST)
    assert exc.value.result == "MAV_MISSION_UNSUPPORTED"


def test_values_that_do_not_fit_are_a_clear_error(mission: Mission, vehicle: MavsdkVehicle) -> None:
    items = mission_items(mission)
    items[3] = type(items[3])(**{**items[3].__dict__, "command": 70000})
    with pytest.raises(TransferError, match="cannot encode a mission item"):
        send_mission(vehicle.url, items, timeouts=FAST)


def test_compare_finds_differences(mission: Mission) -> None:
    items = mission_items(mission)
    moved = [*items[:5], type(items[5])(**{**items[5].__dict__, "x": items[5].x + 1}), *items[6:]]
    assert compare(items, moved) == [f"item 5: x {items[5].x} != {items[5].x + 1}"]
    assert compare(items, items[:-1])[0] == "43 items uploaded, 42 read back"
    rounded = [type(i)(**{**i.__dict__, "z": i.z + 0.004}) for i in items]
    assert compare(items, rounded) == []  # ArduPilot's centimetres
    assert str(ReadbackMismatch(0, ["a", "b"])).endswith("uploaded: a; b")


# ---------------------------------------------------------------------------- fence


def _metric(points: Sequence[LatLon]) -> list[tuple[float, float]]:
    t = Transformer.from_crs(4326, local_crs(WAYPOINTS[0]), always_xy=True)
    return [t.transform(p.lon, p.lat) for p in points]


def test_corridor_contains_the_route_with_the_buffer() -> None:
    (fence,) = corridor(WAYPOINTS, 20.0)
    assert fence.inclusion
    poly = Polygon(_metric(fence.vertices))
    line = LineString(_metric(WAYPOINTS))
    assert poly.is_valid and poly.exterior.is_ccw
    assert poly.contains(line.buffer(17.9))  # at least 0.9 x the buffer everywhere
    assert line.buffer(22.01).contains(poly)  # and at most 1.1 x the buffer
    assert len(fence.vertices) < 200  # 40 sharp turns


def test_corridor_around_a_block_excludes_the_block() -> None:
    # around a 300 m x 300 m block and back to the start
    d_lat, d_lon = 300 / 111_320, 300 / 55_600
    a = LatLon(60.17, 24.94)
    loop = [a, LatLon(a.lat, a.lon + d_lon), LatLon(a.lat + d_lat, a.lon + d_lon)]
    loop += [LatLon(a.lat + d_lat, a.lon), LatLon(a.lat + 0.0001, a.lon)]
    outer, hole = corridor(loop, 20.0)
    assert outer.inclusion and not hole.inclusion
    centre = LatLon(a.lat + d_lat / 2, a.lon + d_lon / 2)
    assert Polygon(_metric(hole.vertices)).contains(Polygon(_metric([centre] * 3)).buffer(100))
    items = fence_items([outer, hole])
    assert {i.command for i in items} == {5001, 5002}
    with MavsdkImporter() as importer:
        plan = qgc_plan.to_string(Mission(tuple(loop)), [outer, hole])
        imported = importer.import_text(plan, "plan")
    assert [g.command for g in imported.geofence] == [i.command for i in items]
    assert missionfile.parse(plan.encode(), ".plan").fence == (outer, hole)


def test_corridor_vertex_cap() -> None:
    zigzag = [LatLon(60.1 + 0.0003 * i, 24.9 + (0.0006 if i % 2 else 0)) for i in range(100)]
    (fence,) = corridor(zigzag, 20.0)
    assert len(fence.vertices) <= 250
    with pytest.raises(InputError, match="more than the 250 autopilots store"):
        corridor([LatLon(60.1 + 0.0003 * i, 24.9 + (0.0006 if i % 2 else 0)) for i in range(900)])


def test_corridor_errors() -> None:
    with pytest.raises(ValueError, match="buffer must be 5 to 1000 m, got 1"):
        corridor(WAYPOINTS, 1)
    with pytest.raises(ValueError, match="at least 2 points"):
        corridor(WAYPOINTS[:1])


def test_plan_fence_read_by_mavsdk(mission: Mission) -> None:
    fence = corridor(mission.waypoints, 20.0)
    with MavsdkImporter() as importer:
        imported = importer.import_text(qgc_plan.to_string(mission, fence), "plan")
    assert [(g.x, g.y) for g in imported.geofence] == [(f.x, f.y) for f in fence_items(fence)]


# ---------------------------------------------------------------------------- CLI


def _files(mission: Mission, folder: Path) -> dict[str, Path]:
    fence = corridor(mission.waypoints, 25.0)
    out = {
        ".plan": folder / "m.plan",
        ".waypoints": folder / "m.waypoints",
        ".kml": folder / "m.kml",
        ".geojson": folder / "m.geojson",
    }
    qgc_plan.write(mission, out[".plan"], fence)
    waypoints_file.write(mission, out[".waypoints"])
    kml.write(mission, out[".kml"])
    geojson.write(mission, out[".geojson"])
    return out


@pytest.mark.parametrize("fmt", [".plan", ".waypoints", ".kml", ".geojson"])
def test_cli_upload_every_format(
    fmt: str,
    mission: Mission,
    vehicle: MavsdkVehicle,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    path = _files(mission, tmp_path)[fmt]
    assert main(["upload", "--mission", str(path), "--connect", vehicle.url, "--fence"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["verified"] is True
    expected = missionfile.read(path).items
    assert _received(vehicle) == _ours(list(expected))
    if fmt == ".plan":  # the plan's own fence, 25 m, not a new 20 m corridor
        assert report["fence_items"] == len(fence_items(corridor(mission.waypoints, 25.0)))
    else:
        assert report["fence_items"] == len(fence_items(corridor(missionfile.read(path).route())))


def test_cli_upload_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "m.txt"
    bad.write_text("x")
    assert main(["upload", "--mission", str(bad), "--connect", "udpout:127.0.0.1:9"]) == 2
    assert "unknown mission format '.txt'; accepted: .waypoints, .plan, .kml, .geojson" in (
        capsys.readouterr().err
    )
    good = _files(Mission(WAYPOINTS), tmp_path)[".waypoints"]
    with StrictAutopilot(capacity=3) as a:
        assert main(["upload", "--mission", str(good), "--connect", a.url]) == 2
    assert "MAV_MISSION_NO_SPACE" in capsys.readouterr().err
    high = tmp_path / "high.waypoints"
    waypoints_file.write(Mission(WAYPOINTS, 100.0), high)
    high.write_text(high.read_text().replace("\t100\t1\n", "\t150\t1\n", 1))
    assert main(["upload", "--mission", str(high), "--connect", "udpout:127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert "breaks the flight limits, not uploaded" in err and "150 m is above" in err
