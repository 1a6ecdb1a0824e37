"""Advisory zones drawn from an OpenStreetMap extract, for areas with no official zone file.

They are hints, never the official zones: every one is marked ``advisory`` and named after
its OSM object (``osm-way-123``), so ``--authorisation osm-way-123`` authorises it. What is
drawn, all as REQ_AUTHORISATION from the ground up, always active (the careful reading of
places where a drone usually needs a permission):

- aerodromes (``aeroway=aerodrome``) as mapped;
- heliports and helipads (``aeroway=heliport``, ``aeroway=helipad``) grown by a configurable
  buffer (default :data:`HELIPORT_BUFFER_M`), since the approach paths reach well beyond the
  pad: mapped as areas (closed ways, multipolygons) the area is grown, mapped as a single node
  the point is (a disc of the buffer's radius); a pad inside a mapped heliport is left to the
  heliport's zone;
- military land (``landuse=military``, ``military=*`` areas);
- prisons (``amenity=prison``).

Aerodromes, military land and prisons are read as areas only (as nodes they have no extent).
"""

from __future__ import annotations

import math
from pathlib import Path

from shapely import MultiPolygon, Point, Polygon

from saferoute.errors import InputError
from saferoute.geo import BBox, LatLon, local_crs
from saferoute.osm import Feature, read_extract
from saferoute.zones.constraint import to_crs
from saferoute.zones.model import Volume, Zone, ZoneSet

HELIPORT_BUFFER_M = 150.0
KEYS = ("aeroway", "landuse", "military", "amenity")


HELI = ("heliport", "helipad")
"""``aeroway`` values grown by the heliport buffer, as areas or as nodes."""


def _kind(tags: dict[str, str]) -> str | None:
    if tags.get("aeroway") == "aerodrome":
        return "aerodrome"
    if tags.get("aeroway") in HELI:
        return tags["aeroway"]
    if tags.get("landuse") == "military" or "military" in tags:
        return "military area"
    if tags.get("amenity") == "prison":
        return "prison"
    return None


def advisory_zones(
    path: str | Path, bbox: BBox | None = None, heliport_buffer_m: float = HELIPORT_BUFFER_M
) -> ZoneSet:
    """The advisory zones of the extract at ``path`` near ``bbox``.

    Raises
    ------
    DataError
        The extract cannot be read.
    InputError
        A negative or huge heliport buffer, or ``bbox`` off the extract.
    """
    if not (math.isfinite(heliport_buffer_m) and 0.0 <= heliport_buffer_m <= 5000.0):
        raise InputError(f"the heliport buffer must be 0 to 5000 m, got {heliport_buffer_m!r}")
    found: list[tuple[str, Feature, Polygon | MultiPolygon]] = []
    seen: set[str] = set()
    for f in read_extract(path, bbox, keys=KEYS, node_keys=("aeroway",)).features:
        kind = _kind(dict(f.tags))
        if kind is None or f.osm_id in seen or f.geometry.is_empty:
            continue
        if f.kind == "point" and kind in HELI and isinstance(f.geometry, Point):
            shape: Polygon | MultiPolygon = f.geometry.buffer(1e-9)  # grown below
        elif f.kind == "area" and isinstance(f.geometry, Polygon | MultiPolygon):
            shape = f.geometry
        else:
            continue
        seen.add(f.osm_id)
        found.append((kind, f, shape))
    heliports = [s for k, _, s in found if k == "heliport"]
    zones = []
    for kind, f, shape in found:
        if kind == "helipad" and any(h.covers(shape) for h in heliports):
            continue  # the heliport's zone, grown by the same buffer, holds it
        if kind in HELI:
            shape = _grown(shape, max(heliport_buffer_m, 1.0 if f.kind == "point" else 0.0))
        name = f.tags.get("name") or kind
        zones.append(
            Zone(
                identifier="osm-" + f.osm_id.replace("/", "-"),
                name=f"{name} ({kind}, from OSM)",
                restriction="REQ_AUTHORISATION",
                volumes=(Volume(shape),),
                conditions=f"advisory: a {kind} mapped in OpenStreetMap; check the official zones",
                advisory=True,
                source=Path(path).name,
            )
        )
    return ZoneSet(tuple(zones), "OSM", Path(path).name)


def _grown(shape: Polygon | MultiPolygon, metres: float) -> Polygon | MultiPolygon:
    if metres <= 0:
        return shape
    c = shape.centroid
    crs = local_crs(LatLon(c.y, c.x))
    out = to_crs(to_crs(shape, crs).buffer(metres, quad_segs=8), crs, inverse=True)
    assert isinstance(out, Polygon | MultiPolygon)
    return out
