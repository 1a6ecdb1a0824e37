"""QGroundControl plan files (``.plan``, JSON).

The mission items are those of the ``.waypoints`` file (:mod:`saferoute.export.items`) minus
home, which a plan carries as ``plannedHomePosition`` instead. Optional geofence polygons
(a corridor around the route) go in ``geoFence``; note its vertices are ``[lat, lon]``, the
opposite order of GeoJSON. ``geoFence`` and ``rallyPoints`` are always present, since MAVSDK
refuses a plan without either.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from saferoute.export.items import MissionItem, mission_items
from saferoute.fence import FencePolygon
from saferoute.fileio import atomic_write
from saferoute.mission import Mission

FIRMWARE_ARDUPILOT = 3
VEHICLE_QUADROTOR = 2
GROUND_STATION = "saferoute"


def _param(value: float) -> float | None:
    # QGC writes NaN ("no change" / "unset") as null; JSON itself has no NaN.
    return None if math.isnan(value) else value


def _item(item: MissionItem, jump_id: int) -> dict[str, Any]:
    return {
        "type": "SimpleItem",
        "frame": item.frame,
        "command": item.command,
        "params": [
            *(_param(p) for p in item.params),
            item.x / 1e7,
            item.y / 1e7,
            _param(item.z),
        ],
        "autoContinue": bool(item.autocontinue),
        "doJumpId": jump_id,
    }


def _fence_polygon(polygon: FencePolygon) -> dict[str, Any]:
    return {
        "inclusion": polygon.inclusion,
        "polygon": [[round(p.lat, 7), round(p.lon, 7)] for p in polygon.vertices],
        "version": 1,
    }


def to_dict(mission: Mission, fence: Sequence[FencePolygon] = ()) -> dict[str, Any]:
    """The plan of ``mission`` as a JSON-able dict.

    Parameters
    ----------
    mission
        The mission; altitudes are metres above home (frame 3).
    fence
        Geofence polygons (inclusion: the vehicle stays inside; exclusion: outside).
    """
    home, *items = mission_items(mission)
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": GROUND_STATION,
        "mission": {
            "version": 2,
            "firmwareType": FIRMWARE_ARDUPILOT,
            "vehicleType": VEHICLE_QUADROTOR,
            "cruiseSpeed": mission.speed_mps,
            "hoverSpeed": mission.speed_mps,
            # The third value is home's altitude AMSL, unknown to saferoute.
            "plannedHomePosition": [home.x / 1e7, home.y / 1e7, 0],
            "items": [_item(item, i) for i, item in enumerate(items, start=1)],
        },
        "geoFence": {
            "version": 2,
            "polygons": [_fence_polygon(p) for p in fence],
            "circles": [],
        },
        "rallyPoints": {"version": 2, "points": []},
    }


def to_string(mission: Mission, fence: Sequence[FencePolygon] = ()) -> str:
    """The ``.plan`` JSON text of ``mission`` (see :func:`to_dict`)."""
    return json.dumps(to_dict(mission, fence), indent=4, allow_nan=False) + "\n"


def write(mission: Mission, path: Path, fence: Sequence[FencePolygon] = ()) -> None:
    """Write ``mission`` as a ``.plan`` file, atomically."""
    atomic_write(path, to_string(mission, fence).encode("utf-8"))
