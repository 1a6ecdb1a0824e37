"""The MAVLink mission items of a :class:`~saferoute.mission.Mission`.

One sequence feeds the ``.waypoints`` file, the ``.plan`` file and a live upload, so the three
cannot disagree. ``seq`` 0 is home, as ArduPilot numbers its missions::

    0  NAV_WAYPOINT      frame 0  home, altitude 0 (AMSL unknown to saferoute)
    1  NAV_TAKEOFF       frame 3  at home, climb to altitude_m
    2  DO_CHANGE_SPEED   frame 2  ground speed speed_mps (frame MISSION: no position)
    3.. NAV_WAYPOINT     frame 3  waypoints[1:], the goal included, at altitude_m
    n  NAV_LAND          frame 3  at the goal

The vehicle reaches the goal at cruise altitude along the planned route and only then descends
vertically (NAV_LAND), instead of gliding down diagonally over ground the planner did not
check. Landing at the goal, not returning to launch, is the mission: the route was planned one
way.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from saferoute.errors import InputError
from saferoute.fence import FencePolygon
from saferoute.geo import LatLon
from saferoute.mission import Mission

MAV_FRAME_GLOBAL = 0
MAV_FRAME_MISSION = 2
"""The frame of commands without a position (QGC writes it; PX4 requires it for DO_*)."""
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION = 5002
MAV_MISSION_TYPE_MISSION = 0
MAV_MISSION_TYPE_FENCE = 1
NAV_COMMANDS = frozenset({16, 17, 18, 19, 21, 22, 31, 82, 84, 85})
"""Navigation commands whose x, y, z are a place the vehicle flies to: WAYPOINT, the
LOITERs (17-19, 31), LAND, TAKEOFF, SPLINE_WAYPOINT, VTOL_TAKEOFF / VTOL_LAND."""
HERE_COMMANDS = frozenset({MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_LAND, 84, 85})
"""Commands where ArduPilot reads latitude/longitude 0 as "where the vehicle is" (Mission
Planner writes take-off and landing rows so)."""
SPEED_TYPE_GROUND = 1
"""DO_CHANGE_SPEED param1: 1 = ground speed (0 would be airspeed)."""
THROTTLE_NO_CHANGE = -1


def to_e7(deg: float) -> int:
    """Degrees -> integer degrees x 1e7, the resolution of MAVLink's ``*_INT`` messages."""
    return round(deg * 1e7)


@dataclass(frozen=True)
class MissionItem:
    """One MAVLink ``MISSION_ITEM_INT``.

    ``x``, ``y`` are latitude and longitude in integer degrees x 1e7 (0 for commands without a
    position); ``z`` is the altitude [m] in ``frame``; ``param1..4`` depend on ``command``;
    ``mission_type`` is 0 for the mission, 1 for geofence items.
    """

    seq: int
    frame: int
    command: int
    current: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    autocontinue: int = 1
    mission_type: int = MAV_MISSION_TYPE_MISSION

    @property
    def params(self) -> tuple[float, float, float, float]:
        return (self.param1, self.param2, self.param3, self.param4)


def _nav(
    seq: int, command: int, p: LatLon, alt_m: float, frame: int, current: int = 0
) -> MissionItem:
    return MissionItem(
        seq, frame, command, current, 0.0, 0.0, 0.0, 0.0, to_e7(p.lat), to_e7(p.lon), alt_m
    )


def mission_items(mission: Mission) -> list[MissionItem]:
    """The items to fly ``mission``, ``seq`` 0 being home (see the module docstring)."""
    return flight_items([(p, mission.altitude_m) for p in mission.waypoints], mission.speed_mps)


def flight_items(
    points: Sequence[tuple[LatLon, float]], speed_mps: float | None
) -> list[MissionItem]:
    """The items to fly through ``points`` ``(position, altitude above home [m])``.

    ``points[0]`` is home; the take-off climbs to the altitude of ``points[1]``; each later
    point is a waypoint at its own altitude; the vehicle lands at the last one. Without
    ``speed_mps`` there is no DO_CHANGE_SPEED (the vehicle keeps its configured speed).

    Every navigation item carries a real position: ArduCopter reads latitude/longitude 0 as
    "here", so 0,0 is never written for one. DO_CHANGE_SPEED has no position and carries 0.
    """
    if len(points) < 2:
        raise InputError(f"a mission needs at least 2 waypoints, got {len(points)}")
    rel = MAV_FRAME_GLOBAL_RELATIVE_ALT
    home = points[0][0]
    items = [
        # Mission Planner marks home as the current item; readers reset it anyway.
        _nav(0, MAV_CMD_NAV_WAYPOINT, home, 0.0, MAV_FRAME_GLOBAL, current=1),
        _nav(1, MAV_CMD_NAV_TAKEOFF, home, points[1][1], rel),
    ]
    if speed_mps is not None:
        items.append(
            MissionItem(
                2,
                MAV_FRAME_MISSION,
                MAV_CMD_DO_CHANGE_SPEED,
                0,
                float(SPEED_TYPE_GROUND),
                speed_mps,
                float(THROTTLE_NO_CHANGE),
                0.0,
                0,
                0,
                0.0,
            )
        )
    for p, alt in points[1:]:
        items.append(_nav(len(items), MAV_CMD_NAV_WAYPOINT, p, alt, rel))
    items.append(_nav(len(items), MAV_CMD_NAV_LAND, points[-1][0], 0.0, rel))
    return items


def fence_items(polygons: Sequence[FencePolygon]) -> list[MissionItem]:
    """Geofence polygons as MAVLink fence items (mission_type FENCE), numbered across all.

    One FENCE_POLYGON_VERTEX_INCLUSION (5001) or _EXCLUSION (5002) per vertex, param1 = its
    polygon's vertex count (how the vehicle knows where one polygon ends), frame GLOBAL.
    """
    items: list[MissionItem] = []
    for polygon in polygons:
        command = (
            MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
            if polygon.inclusion
            else MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
        )
        n = float(len(polygon.vertices))
        items += [
            MissionItem(
                len(items) + k,
                MAV_FRAME_GLOBAL,
                command,
                0,
                n,
                0.0,
                0.0,
                0.0,
                to_e7(p.lat),
                to_e7(p.lon),
                0.0,
                mission_type=MAV_MISSION_TYPE_FENCE,
            )
            for k, p in enumerate(polygon.vertices)
        ]
    return items
