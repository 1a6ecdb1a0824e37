"""A finished mission's files: the ones that carry the plan's context stored with the route,
the others rendered when they are first asked for.

The worker stores each route's document (``services.worker.tasks.route_document``: the
mission, its receipt, the pixel path, the exclusion fences and the zones drawn) and the
formats of :data:`EAGER` -- GeoJSON and KML (the alternatives and the zones), the ``.plan``
(the corridor and the zones' exclusion fences). The formats of :data:`LAZY` are rendered by
:func:`digest` from the stored route document on their first request -- the PNG over the
mission's map, read from the blob store -- stored in the blob store and named in the record
(field ``file:<route>:<ext>``, only while the mission is finished); later requests, on any
API process, serve the stored bytes.

Why (measured on the benchmark's 0.9 Mpx map, one mission): rendering every format took ~90
ms and storing them ~40 ms (a write and fsync per file) against ~10-20 ms for the A*; the
F3548 operational intent and the Flight Blender declaration alone ~40 and ~25 ms, the DJI
KMZ ~10 ms, the PNG ~45 ms (its zlib encoding 33 ms). Most clients fetch one or two formats
of a mission. Blobs are content addressed: two first requests at once store one blob.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import shapely.geometry
from redis import Redis

from saferoute import export
from saferoute.geo import LatLon
from saferoute.mapfile import ClassMap
from saferoute.mission import Mission
from saferoute.zones.model import ZoneShape
from services.core import blobs, keys, tenants, usage
from services.core.mapcache import CACHE
from services.core.settings import Settings

LAZY: frozenset[str] = frozenset({".waypoints", ".oi.json", ".fb.json", ".kmz", ".png"})
EAGER: tuple[str, ...] = tuple(f for f in export.FORMATS if f not in LAZY)


def mission_of(doc: dict[str, Any]) -> Mission:
    """The mission of a stored route document (``services.worker.tasks.route_document``)."""
    m = doc["mission"]
    return Mission(
        waypoints=tuple(LatLon(p["lat"], p["lon"]) for p in m["waypoints"]),
        altitude_m=m["altitude_m"],
        speed_mps=m["speed_mps"],
        receipt=doc.get("receipt") or {},
        name=m["name"],
    )


def zones_of(doc: dict[str, Any]) -> list[ZoneShape]:
    """The zones a stored route document draws (``services.worker.tasks.route_document``)."""
    return [
        ZoneShape(shapely.geometry.shape(z["geometry"]), z["properties"])
        for z in doc.get("zones", [])
    ]


def map_of(conn: Redis, settings: Settings, map_id: str) -> ClassMap:
    """The class map (with its layers) a route was planned on: the process's decoded copy
    (:data:`services.core.mapcache.CACHE`), read from the blob store once."""
    loaded = CACHE.get(conn, settings, map_id, landmarks=False)
    if loaded is None:
        raise FilesGoneError(f"the map {map_id} this route was planned on is gone")
    return loaded.cmap


def render(conn: Redis, settings: Settings, doc: dict[str, Any], ext: str) -> bytes:
    """File ``ext`` (one of :data:`LAZY`) of a stored route document."""
    mission = mission_of(doc)
    if ext != ".png":
        return export.to_bytes(mission, ext)
    cmap = map_of(conn, settings, doc["map_id"])
    path = np.asarray(doc["pixel_path"], dtype=np.int64).reshape(-1, 2)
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
    conn: Redis, settings: Settings, mission_id: str, route: int, ext: str, route_doc: str
) -> str:
    """The digest of file ``ext`` (one of :data:`LAZY`) of route ``route`` (0: the primary)
    of a finished mission whose route document is blob ``route_doc``; rendered and stored on
    its first request.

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
    except blobs.BlobMissingError:
        raise FilesGoneError(f"the route of {mission_id} is gone") from None
    data = render(conn, settings, doc, ext)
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
