"""The MAVLink mission items of a :class:`~saferoute.mission.Mission`.

One sequence feeds the ``.waypoints`` file, the ``.plan`` file and a live upload, so the three
cannot disagree. ``seq`` 0 is home, as ArduPilot numbers its missions::

    0  NAV_WAYPOINT      frame 0  home, altitude 0 (AMSL unknown to saferoute)
    1  NAV_TAKEOFF       frame 3  at home, climb to altitude_m
    2  DO_CHANGE_SPEED   frame 3  ground speed speed_mps
    3.. NAV_WAYPOINT     frame 3  waypoints[1:], the goal included, at altitude_m
    n  NAV_LAND          frame 3  at the goal

The vehicle reaches the goal at cruise altitude along the planned route and only then descends
vertically (NAV_LAND), instead of gliding down diagonally over ground the planner did not
check. Landing at the goal, not returning to launch, is the mission: the route was planned one
way.
"""

from __future__ import annotations

from dataclasses import dataclass

from saferoute.geo import LatLon
from saferoute.mission import Mission

MAV_FRAME_GLOBAL = 0
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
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
    position); ``z`` is the altitude [m] in ``frame``; ``param1..4`` depend on ``command``.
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
    """The items to fly ``mission``, ``seq`` 0 being home (see the module docstring).

    Every navigation item carries a real position: ArduCopter reads latitude/longitude 0 as
    "here", so 0,0 is never written for one. DO_CHANGE_SPEED has no position and carries 0.
    """
    rel = MAV_FRAME_GLOBAL_RELATIVE_ALT
    alt = mission.altitude_m
    items = [
        # Mission Planner marks home as the current item; readers reset it anyway.
        _nav(0, MAV_CMD_NAV_WAYPOINT, mission.home, 0.0, MAV_FRAME_GLOBAL, current=1),
        _nav(1, MAV_CMD_NAV_TAKEOFF, mission.home, alt, rel),
        MissionItem(
            2,
            rel,
            MAV_CMD_DO_CHANGE_SPEED,
            0,
            float(SPEED_TYPE_GROUND),
            mission.speed_mps,
            float(THROTTLE_NO_CHANGE),
            0.0,
            0,
            0,
            0.0,
        ),
    ]
    for p in mission.waypoints[1:]:
        items.append(_nav(len(items), MAV_CMD_NAV_WAYPOINT, p, alt, rel))
    items.append(_nav(len(items), MAV_CMD_NAV_LAND, mission.waypoints[-1], 0.0, rel))
    return items
