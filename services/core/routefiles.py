"""A finished mission's files, each rendered when it is first asked for.

The worker stores the route document only (``services.worker.tasks.route_document``: the
mission, its receipt and the optimal pixel path -- one blob, one write). Every file format of
:data:`saferoute.export.FORMATS` is rendered from it by :func:`digest` on its first request,
then stored in the blob store and named in the record's ``files`` (one script, only while
the mission is finished), so later requests -- on any API process -- serve the stored bytes.

Why (measured on the benchmark's 0.9 Mpx map, one mission): rendering every format took
~90 ms and storing them ~40 ms (a write and fsync per file) against ~10-20 ms for the A*; the
PNG preview alone is ~70 ms, the F3548 operational intent and the Flight Blender declaration
~40 and ~25 ms. Most clients fetch one or two formats of a mission, many none. Rendering is
deterministic and blobs are content addressed: two first requests at once store one blob.
Only the PNG needs the map (:mod:`services.core.mapcache`).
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

NEEDS_MAP = frozenset({".png"})


def render(
    mission: Mission,
    pixel_path: Sequence[Any] | np.ndarray[Any, Any],
    cmap: ClassMap | None,
    formats: Iterable[str],
) -> dict[str, bytes]:
    """The mission in each of ``formats`` (the ``.plan`` with the corridor as its fence;
    ``cmap`` only for :data:`NEEDS_MAP`)."""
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
    first when this is its first request; None when the mission has no route (yet).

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
    if ext in files or ext not in export.FORMATS:
        return files.get(ext)
    if route_digest is None or map_id is None:
        return None
    store = blobs.store(settings)
    try:
        doc = json.loads(store.get(route_digest.decode()))
    except blobs.BlobMissingError:
        raise FilesGoneError(f"the route of {mission_id} is gone") from None
    cmap = None
    if ext in NEEDS_MAP:
        loaded = CACHE.get(conn, settings, map_id.decode())
        if loaded is None:
            raise FilesGoneError(f"the map of {mission_id} is gone; submit the mission again")
        cmap = loaded.cmap
    (data,) = render(mission_of(doc), doc["pixel_path"], cmap, [ext]).values()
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
