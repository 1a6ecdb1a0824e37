"""GeoJSON (RFC 7946): the route as a LineString plus one Point per waypoint.

Positions are ``[lon, lat, alt]`` with at most 7 decimals (1.1 cm, the resolution of MAVLink's
integer coordinates) and the altitude in metres above home. There is no ``crs`` member: RFC
7946 fixes WGS84.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import shapely
from shapely import MultiPolygon, Polygon
from shapely.geometry import mapping

from saferoute.errors import InputError
from saferoute.export._common import ALTITUDE_FRAME, role
from saferoute.fileio import atomic_write
from saferoute.geo import LatLon
from saferoute.mission import Mission
from saferoute.zones.model import ZoneShape

DECIMALS = 7


def _position(p: LatLon, alt_m: float) -> list[float]:
    return [round(p.lon, DECIMALS), round(p.lat, DECIMALS), round(alt_m, 2)]


def _line(mission: Mission, kind: str, **extra: Any) -> dict[str, Any]:
    alt = mission.altitude_m
    return {
        "type": "Feature",
        "geometry": {
            "type": "LineString",
            "coordinates": [_position(p, alt) for p in mission.waypoints],
        },
        "properties": {
            "kind": kind,
            **extra,
            "name": mission.name,
            "altitude_m": alt,
            "altitude_frame": ALTITUDE_FRAME,
            "speed_mps": mission.speed_mps,
            "receipt": mission.receipt,
        },
    }


def to_dict(
    mission: Mission, alternatives: Sequence[Mission] = (), zones: Sequence[ZoneShape] = ()
) -> dict[str, Any]:
    """The FeatureCollection of ``mission`` as a JSON-able dict.

    Feature 0 is the route (properties: ``kind`` route, ``name``, ``altitude_m``,
    ``altitude_frame``, ``speed_mps`` [m/s], ``receipt``); features 1.. are the waypoints in
    order (properties: ``index``, ``role`` takeoff/waypoint/goal, ``altitude_m``,
    ``altitude_frame``); then one LineString per alternative route (``kind`` alternative,
    ``rank`` 2.., the same properties as the route, its own receipt); then one
    (Multi)Polygon per UAS zone that applies to the flight (properties: ``kind`` zone and the
    zone's receipt entry: ``id``, ``name``, ``restriction``, ``blocking``, ``advisory``...).
    """
    alt = mission.altitude_m
    route = _line(mission, "route")
    n = len(mission.waypoints)
    points = [
        {
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": _position(p, alt)},
            "properties": {
                "kind": "waypoint",
                "index": i,
                "role": role(i, n),
                "altitude_m": alt,
                "altitude_frame": ALTITUDE_FRAME,
            },
        }
        for i, p in enumerate(mission.waypoints)
    ]
    others = [_line(m, "alternative", rank=i + 2) for i, m in enumerate(alternatives)]
    drawn = [
        {
            "type": "Feature",
            "geometry": zone_geometry(z.shape),
            "properties": {"kind": "zone", **z.properties},
        }
        for z in zones
    ]
    return {"type": "FeatureCollection", "features": [route, *points, *others, *drawn]}


def zone_geometry(shape: Polygon | MultiPolygon) -> Any:
    """A zone's shape as a GeoJSON geometry (RFC 7946: exterior rings counter-clockwise,
    holes clockwise; at most :data:`DECIMALS` decimals)."""
    return _rounded(mapping(shapely.orient_polygons(shape)))


def _rounded(geometry: Any) -> Any:
    """A GeoJSON geometry dict with lists and at most :data:`DECIMALS` decimals."""
    if isinstance(geometry, dict):
        return {k: _rounded(v) for k, v in geometry.items()}
    if isinstance(geometry, list | tuple):
        return [_rounded(v) for v in geometry]
    if isinstance(geometry, float):
        return round(geometry, DECIMALS)
    return geometry


def _plain(value: Any) -> Any:
    # Receipts are often computed with numpy: its scalars and arrays become plain JSON.
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def to_string(
    mission: Mission, alternatives: Sequence[Mission] = (), zones: Sequence[ZoneShape] = ()
) -> str:
    """The GeoJSON text of ``mission`` (see :func:`to_dict`)."""
    try:
        # allow_nan=False: NaN/Infinity are not JSON and strict parsers reject the whole file.
        return (
            json.dumps(
                to_dict(mission, alternatives, zones),
                indent=2,
                ensure_ascii=False,
                allow_nan=False,
                default=_plain,
            )
            + "\n"
        )
    except (TypeError, ValueError) as exc:
        raise InputError(f"the mission receipt must be plain JSON (no NaN/inf): {exc}") from exc


def write(
    mission: Mission,
    path: Path,
    alternatives: Sequence[Mission] = (),
    zones: Sequence[ZoneShape] = (),
) -> None:
    """Write ``mission`` (and any alternative routes and zones) as a ``.geojson`` file,
    atomically."""
    atomic_write(path, to_string(mission, alternatives, zones).encode("utf-8"))
