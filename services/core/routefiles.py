"""A finished mission's files, each rendered when it is first asked for.

The worker stores each route's document only (``services.worker.tasks.route_document``: the
mission, its receipt, the pixel path, the exclusion fences and the zones drawn). Every format
of ``export.FORMATS`` is rendered by :func:`digest` from the stored route document on its
first request -- the ``.plan`` with the corridor and the zones' exclusion fences, GeoJSON and
KML with the zones and (the primary's) the alternatives, read from their own route documents,
the PNG over the mission's map, read from the blob store -- stored in the blob store and named
in the record (field ``file:<route>:<ext>``, only while the mission is finished); later
requests, on any API process, serve the stored bytes.

Why (measured on the benchmark's 0.9 Mpx map, one mission): rendering every format took ~90
ms and storing them ~40 ms (a write and fsync per file) against ~10-20 ms for the A*; the
F3548 operational intent and the Flight Blender declaration alone ~40 and ~25 ms, the DJI
KMZ ~10 ms, the PNG ~45 ms (its zlib encoding 33 ms); the ``.plan``, GeoJSON and KML, kept
with the route until then, ~14 ms and their storing ~5 ms of a worker's ~75 ms per mission.
Most clients fetch one or two formats of a mission. Blobs are content addressed: two first
requests at once store one blob.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np
import shapely.geometry
from redis import Redis

from saferoute import export, timing
from saferoute.fence import DEFAULT_BUFFER_M, FencePolygon, corridor
from saferoute.geo import LatLon
from saferoute.mapfile import ClassMap
from saferoute.mission import Mission
from saferoute.zones.model import ZoneShape
from services.core import blobs, keys, tenants, tiledmaps, usage
from services.core.mapcache import CACHE
from services.core.settings import Settings

LAZY: frozenset[str] = frozenset(export.FORMATS)
"""Every format: rendered on its first request."""
PNG_MAX_PX = 4_000_000
"""A route's PNG over a tiled map shows at most this many map pixels (subsampled above)."""
PNG_PAD_PX = 64
"""... around the route's box, padded by this much or a tenth of its extent [px]."""
CONTEXT: frozenset[str] = frozenset({".plan", ".geojson", ".kml"})
"""The formats that carry the plan's context: the corridor and the exclusion fences (the
``.plan``), the zones and the alternatives (GeoJSON, KML)."""


def mission_of(doc: dict[str, Any]) -> Mission:
    """The mission of a stored route document (``services.worker.tasks.route_document``)."""
    m = doc["mission"]
    return Mission(
        waypoints=tuple(LatLon(p["lat"], p["lon"]) for p in m["waypoints"]),
        altitude_m=m["altitude_m"],
        speed_mps=m["speed_mps"],
        receipt=doc.get("receipt") or {},
        name=m["name"],
        departure=timing.parse_departure(m["departure"]) if m.get("departure") else None,
    )


def zones_of(doc: dict[str, Any]) -> list[ZoneShape]:
    """The zones a stored route document draws (``services.worker.tasks.route_document``)."""
    return [
        ZoneShape(shapely.geometry.shape(z["geometry"]), z["properties"])
        for z in doc.get("zones", [])
    ]


def exclusions_of(doc: dict[str, Any]) -> list[FencePolygon]:
    """The exclusion fences of the blocking zones near a stored route document's corridor."""
    return [
        FencePolygon(tuple(LatLon(lat, lon) for lat, lon in ring), inclusion=False)
        for ring in doc.get("exclusions", [])
    ]


def map_of(conn: Redis, settings: Settings, map_id: str) -> ClassMap:
    """The class map (with its layers) a route was planned on: the process's decoded copy
    (:data:`services.core.mapcache.CACHE`), read from the blob store once."""
    loaded = CACHE.get(conn, settings, map_id, landmarks=False)
    if loaded is None:
        raise FilesGoneError(f"the map {map_id} this route was planned on is gone")
    return loaded.cmap


def render(
    conn: Redis,
    settings: Settings,
    doc: dict[str, Any],
    ext: str,
    others: Sequence[dict[str, Any]] = (),
) -> bytes:
    """File ``ext`` (one of :data:`LAZY`) of a stored route document; ``others``: the route
    documents of the alternatives its GeoJSON and KML carry (the primary's)."""
    mission = mission_of(doc)
    if ext in CONTEXT:
        fence = [*corridor(mission.waypoints, DEFAULT_BUFFER_M), *exclusions_of(doc)]
        return export.to_bytes(
            mission,
            ext,
            fence=fence,
            alternatives=[mission_of(o) for o in others],
            zones=zones_of(doc),
        )
    if ext != ".png":
        return export.to_bytes(mission, ext)
    path = np.asarray(doc["pixel_path"], dtype=np.int64).reshape(-1, 2)
    city = tiledmaps.open_finished(conn, settings, doc["map_id"])
    if city is not None:  # a window around the route, read tile by tile: never the whole map
        lo, hi = path.min(axis=0), path.max(axis=0)
        pad = int(max(PNG_PAD_PX, 0.1 * float(np.max(hi - lo))))
        cmap, step = city.overview(
            int(lo[0]) - pad,
            int(hi[0]) + pad + 1,
            int(lo[1]) - pad,
            int(hi[1]) + pad + 1,
            PNG_MAX_PX,
        )
        r0, c0 = max(int(lo[0]) - pad, 0), max(int(lo[1]) - pad, 0)
        path = (path - np.array([r0, c0], dtype=np.int64)) // step
        return export.to_bytes(mission, ext, cmap, path, zones=zones_of(doc))
    cmap = map_of(conn, settings, doc["map_id"])
    return export.to_bytes(mission, ext, cmap, path, zones=zones_of(doc))


def field(route: int, ext: str) -> str:
    """The record's field naming route ``route``'s lazily rendered file ``ext``."""
    return f"file:{route}:{ext}"


# KEYS: mission record. ARGV: field, digest. Names the file while the mission is finished
# (never on a record that is gone or failed); 1 when it did.
_ADD_FILE = """
if redis.call('HGET', KEYS[1], 'status') ~= 'finished' then return 0 end
redis.call('HSET', KEYS[1], ARGV[1], ARGV[2])
return 1
"""


class FilesGoneError(LookupError):
    """The route document a file is rendered from is no longer stored."""


def digest(
    conn: Redis,
    settings: Settings,
    mission_id: str,
    route: int,
    ext: str,
    route_doc: str,
    others: Sequence[str] = (),
) -> str:
    """The digest of file ``ext`` (one of :data:`LAZY`) of route ``route`` (0: the primary)
    of a finished mission whose route document is blob ``route_doc``; rendered and stored on
    its first request. ``others``: the route documents' blobs of the alternatives (the
    primary's GeoJSON and KML carry them).

    Raises
    ------
    FilesGoneError
        The route document, or the map a PNG is drawn over, has gone.
    blobs.BlobStoreUnavailableError
        The object store is away (the API's 503).
    """
    record = keys.mission_record(mission_id)
    name = field(route, ext)
    row: list[bytes | None] = conn.hmget(record, [name, tenants.FIELD])  # type: ignore[assignment]
    found, tenant = row
    if found is not None:
        return found.decode()
    store = blobs.store(settings)
    try:
        doc = json.loads(store.get(route_doc))
        alts = [json.loads(store.get(d)) for d in others] if ext in CONTEXT else []
    except blobs.BlobMissingError:
        raise FilesGoneError(f"the route of {mission_id} is gone") from None
    data = render(conn, settings, doc, ext, alts)
    put = blobs.put(conn, settings, {ext: data})[ext]  # before the record names it
    conn.register_script(_ADD_FILE)(keys=[record], args=[name, put])
    if tenant is not None:  # the record holds these bytes too (a larger charge, same object)
        with conn.pipeline(transaction=False) as pipe:
            pipe.ttl(record)
            pipe.hget(record, "bytes")
            ttl, stored = pipe.execute()
        nbytes = int(stored or 0) + len(data)
        ttl_s = max(int(ttl), 1)
        usage.charge(conn, settings, tenant.decode(), record, nbytes, ttl_s, enforce=False)
    return put
