"""A finished mission's files: the cheap ones stored with the route, the dear ones on first ask.

The worker renders :data:`EAGER` (every format of :data:`saferoute.export.FORMATS` but the
PNG preview, a few milliseconds together) with the route and stores them in the blob store.
:data:`LAZY` (the PNG: ~70 ms, more than the A* itself) is rendered by :func:`digest` when it
is first asked for, from the stored route document and the map, then stored like the others
and named in the record's ``files`` (one script, only while the mission is finished), so a
later request -- on any API process -- serves the stored bytes. Rendering is deterministic and
blobs are content addressed: two first requests at once store the same blob.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from redis import Redis

from saferoute import export
from saferoute.fence import DEFAULT_BUFFER_M, corridor
from saferoute.geo import LatLon
from saferoute.mapfile import ClassMap
from saferoute.mission import Mission
from services.core import blobs, keys, tenants, usage
from services.core.mapcache import CACHE
from services.core.settings import Settings

LAZY: frozenset[str] = frozenset({".png"})
EAGER: tuple[str, ...] = tuple(f for f in export.FORMATS if f not in LAZY)


def render(
    mission: Mission,
    pixel_path: Sequence[Any] | np.ndarray[Any, Any],
    cmap: ClassMap,
    formats: Iterable[str],
) -> dict[str, bytes]:
    """The mission in each of ``formats`` (the ``.plan`` with the corridor as its fence)."""
    fence = corridor(mission.waypoints, DEFAULT_BUFFER_M)
    path = np.asarray(pixel_path)
    return {ext: export.to_bytes(mission, ext, cmap, path, fence=fence) for ext in formats}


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


# KEYS: mission record. ARGV: extension, digest. Adds the file to ``files`` while the mission
# is finished (never to a record that is gone or failed); 1 when it did.
_ADD_FILE = """
if redis.call('HGET', KEYS[1], 'status') ~= 'finished' then return 0 end
local files = cjson.decode(redis.call('HGET', KEYS[1], 'files') or '{}')
files[ARGV[1]] = ARGV[2]
redis.call('HSET', KEYS[1], 'files', cjson.encode(files))
return 1
"""


class FilesGoneError(LookupError):
    """The route document or the map a lazy file is rendered from is no longer stored."""


def digest(conn: Redis, settings: Settings, mission_id: str, ext: str) -> str | None:
    """The digest of a finished mission's file ``ext`` (``".kml"``), rendering and storing it
    first when it is lazy and not yet rendered; None when the mission has no such file.

    Raises
    ------
    FilesGoneError
        The route document or the map needed to render it has gone.
    blobs.BlobStoreUnavailableError
        The object store is away (the API's 503).
    """
    record = keys.mission_record(mission_id)
    row: list[bytes | None] = conn.hmget(  # type: ignore[assignment]
        record, ["files", "blob_route", "map_id", tenants.FIELD]
    )
    files_raw, route_digest, map_id, tenant = row
    files: dict[str, str] = json.loads(files_raw) if files_raw else {}
    if ext in files or ext not in LAZY:
        return files.get(ext)
    if route_digest is None or map_id is None:
        return None
    store = blobs.store(settings)
    loaded = CACHE.get(conn, settings, map_id.decode())
    try:
        doc = json.loads(store.get(route_digest.decode()))
    except blobs.BlobMissingError:
        raise FilesGoneError(f"the route of {mission_id} is gone") from None
    if loaded is None:
        raise FilesGoneError(f"the map of {mission_id} is gone; submit the mission again")
    (data,) = render(mission_of(doc), doc["pixel_path"], loaded.cmap, [ext]).values()
    found = store.put(data)
    conn.register_script(_ADD_FILE)(keys=[record], args=[ext, found])
    if tenant is not None:  # the record holds these bytes too (a larger charge, same object)
        with conn.pipeline(transaction=False) as pipe:
            pipe.ttl(record)
            pipe.hget(record, "bytes")
            ttl, stored = pipe.execute()
        nbytes = int(stored or 0) + len(data)
        usage.charge(
            conn, settings, tenant.decode(), record, nbytes, max(int(ttl), 1), enforce=False
        )
    return found
