"""UAS geographical zones (ED-269, ED-318; advisory ones from OSM) as rules a route keeps.

- :mod:`.model`: what a zone is (volumes, applicability) once read;
- :mod:`.read`: ED-269 JSON and ED-318 GeoJSON through the ``uas-standards`` models;
- :mod:`.osm`: advisory zones from an OpenStreetMap extract;
- :mod:`.constraint`: :class:`ZoneConstraint`, the planner's rule and the receipt's ``zones``;
- :mod:`.legs`: which legs of a mission enter which zone (``saferoute check --zones``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import shapely

from saferoute.constraints import Flight
from saferoute.fence import FencePolygon
from saferoute.geo import BBox, Grid
from saferoute.mapfile import ClassMap
from saferoute.zones import constraint, legs, osm
from saferoute.zones.constraint import (
    DEFAULT_MARGIN_M,
    Applied,
    ZoneConstraint,
    exclusion_fences,
    route_line,
)
from saferoute.zones.model import RESTRICTIONS, Zone, ZoneSet, ZoneShape
from saferoute.zones.read import read_bytes, read_file

if TYPE_CHECKING:  # route imports the planner; zones are imported by the exporters
    from saferoute.route import Route

__all__ = [
    "DEFAULT_MARGIN_M",
    "Applied",
    "constraint",
    "exclusion_fences",
    "for_files",
    "load",
    "legs",
    "osm",
    "route_line",
    "Zone",
    "ZoneConstraint",
    "ZoneSet",
    "ZoneShape",
    "read_bytes",
    "read_file",
    "summary",
]


def load(
    paths: Sequence[str | Path],
    osm_extract: str | Path | None = None,
    bbox: BBox | None = None,
    heliport_buffer_m: float = osm.HELIPORT_BUFFER_M,
) -> tuple[list[Zone], list[str]]:
    """The zones of the ``paths`` files and the advisory ones of ``osm_extract`` near
    ``bbox``, and the warnings (each prefixed with its file's name)."""
    found: list[Zone] = []
    warnings: list[str] = []
    for path in paths:
        zone_set = read_file(path)
        warnings += [f"{Path(path).name}: {w}" for w in zone_set.warnings]
        found.extend(zone_set.zones)
    if osm_extract is not None:
        found.extend(osm.advisory_zones(osm_extract, bbox, heliport_buffer_m).zones)
    return found, warnings


def for_files(
    rule: ZoneConstraint,
    cmap: ClassMap | None,
    route: Route,
    fence_buffer_m: float,
    on: tuple[Grid, Sequence[Applied]] | None = None,
) -> tuple[list[ZoneShape], list[FencePolygon]]:
    """What the files of a planned ``route`` carry of ``rule``: the zones to draw, and the
    exclusion fences of the blocking ones within the corridor (buffer + margin) of it.
    ``on``: the grid and the zones that apply on it, for a map without its classes in
    memory (a tiled one, ``cmap`` None)."""
    m = route.mission
    if on is None:
        assert cmap is not None, "a map or the zones that apply on its grid"
        assert m.departure is not None, "zones are judged at a departure time: plan with one"
        flight = Flight(m.waypoints[0], m.waypoints[-1], m.altitude_m, m.speed_mps, m.departure)
        grid = cmap.grid
        shapes = rule.shapes(cmap, route.waypoint_pixels, flight)
    else:
        grid = on[0]
        shapes = rule.shapes_on(grid, on[1], route.waypoint_pixels)
    line = route_line(grid, route.waypoint_pixels)
    near = fence_buffer_m + rule.margin_m
    return shapes, exclusion_fences(shapes, grid, rule.margin_m, line, near)


def summary(zone_set: ZoneSet, now: datetime, bbox: BBox | None = None) -> dict[str, Any]:
    """What a zone file holds (``saferoute zones``): counts by restriction, how many are
    active at ``now``, and, with ``bbox``, the same for the zones reaching into it."""

    def counts(found: Sequence[Zone]) -> dict[str, Any]:
        by = Counter(z.restriction for z in found)
        return {
            "zones": len(found),
            "by_restriction": {r: by.get(r, 0) for r in RESTRICTIONS},
            "active_now": sum(bool(z.active(now, now)) for z in found),
        }

    out: dict[str, Any] = {
        "source": zone_set.source,
        "format": zone_set.format,
        "now": now.isoformat(),
        **counts(zone_set.zones),
    }
    if bbox is not None:
        box = shapely.box(bbox.west, bbox.south, bbox.east, bbox.north)
        inside = [z for z in zone_set.zones if z.shape.intersects(box)]
        out["in_bbox"] = {
            "bbox": [bbox.south, bbox.west, bbox.north, bbox.east],
            **counts(inside),
            "ids": sorted(z.identifier for z in inside)[:200],
        }
    out["warnings"] = list(zone_set.warnings)
    return out
