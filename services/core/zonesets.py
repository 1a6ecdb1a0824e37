"""Zone sets: the UAS geographical zones (ED-269 / ED-318 files) missions keep.

A tenant's zone set is the file it uploaded, read by the library (:mod:`saferoute.zones`)
before it is accepted; its id is the content address of (tenant, file's sha256), its bytes a
blob named by that sha256, its record ``sr:zones:<id>`` small. Server-wide zone sets (the
country's official files, ``SAFEROUTE_ZONE_FILES``) are put into the blob store the same way,
and every mission keeps them.

A mission names its zone sets by blob digest (:func:`references`), so its content address
covers the zones it was planned with, and the worker reads them from the blob store by digest
(:func:`zones_of`): a zone set's record may expire, the mission's zones stay what they were.
"""

from __future__ import annotations

import json
import logging
import math
import re
import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import shapely
from redis import Redis

from saferoute import timing, zones
from saferoute.export.geojson import zone_geometry
from saferoute.zones import Zone, ZoneSet
from services.core import blobs, keys, tenants, usage
from services.core.settings import Settings
from services.core.status import now

log = logging.getLogger(__name__)

ZONE_SET_ID = re.compile(r"^zns-[0-9a-f]{32}$")
SERVER_PREFIX = "server:"
"""Server-wide zone sets are named ``server:<file name>`` in receipts and requests."""


class UnknownZoneSetError(LookupError):
    """A mission names a zone set its tenant does not have."""

    def __init__(self, index: int, zone_set_id: str) -> None:
        super().__init__(f"no zone set {zone_set_id} (upload it with POST /v1/zones)")
        self.index = index


@dataclass(frozen=True)
class StoredSet:
    zone_set_id: str
    sha256: str
    name: str
    created_at: float | None


def submit(
    conn: Redis, settings: Settings, tenant: str, data: bytes, name: str
) -> tuple[StoredSet, ZoneSet]:
    """Read ``data`` (an ED-269 or ED-318 file named ``name``) and keep it as ``tenant``'s.

    Raises
    ------
    saferoute.errors.DataError
        The file is not a zone file, or a zone in it is invalid (named with its field), or it
        holds more than ``max_zones`` zones.
    usage.StorageFullError
        The tenant's stored-bytes quota.
    """
    zone_set = zones.read_bytes(data, name, max_zones=settings.max_zones)
    digest = blobs.digest_of(data)
    zone_set_id = tenants.scoped_id("zns", tenant, {"sha256": digest})
    record = keys.zone_set_record(zone_set_id)
    usage.check(conn, settings, tenant)
    usage.charge(conn, settings, tenant, record, len(data), settings.record_ttl_s)
    blobs.store(settings).put(data)  # before the record that names it
    created = now()
    fields = {
        tenants.FIELD: tenant,
        "sha256": digest,
        "name": name,
        "format": zone_set.format,
        "zones": len(zone_set.zones),
        "created_at": created,
    }
    with conn.pipeline(transaction=True) as pipe:
        pipe.hsetnx(record, "created_at", str(created))
        pipe.hset(record, mapping={k: v for k, v in fields.items() if k != "created_at"})
        pipe.expire(record, settings.record_ttl_s)
        pipe.execute()
    _remember(digest, zone_set)
    return StoredSet(zone_set_id, digest, name, created), zone_set


def read(conn: Redis, tenant: str, zone_set_id: str) -> StoredSet | None:
    """``tenant``'s zone set; None when missing or another tenant's."""
    raw: dict[bytes, bytes] = conn.hgetall(keys.zone_set_record(zone_set_id))  # type: ignore[assignment]
    if not raw or not tenants.visible(raw, tenant):
        return None
    return StoredSet(
        zone_set_id,
        raw[b"sha256"].decode(),
        raw.get(b"name", b"zones").decode(),
        float(raw[b"created_at"]) if b"created_at" in raw else None,
    )


def references(
    conn: Redis, settings: Settings, tenant: str, ids: Sequence[str]
) -> list[dict[str, str]]:
    """The zone sets a mission keeps: ``tenant``'s ``ids`` (kept another ``record_ttl_s``),
    then the server's; each ``{"id", "sha256"}``.

    Raises
    ------
    UnknownZoneSetError
        One of ``ids`` is not ``tenant``'s (missing, expired, or another tenant's).
    """
    out: list[dict[str, str]] = []
    with conn.pipeline(transaction=False) as pipe:
        for zid in ids:
            pipe.hmget(keys.zone_set_record(zid), [tenants.FIELD, "sha256"])
        rows = pipe.execute()
    for i, (zid, (owner, sha)) in enumerate(zip(ids, rows, strict=True)):
        if owner != tenant.encode() or sha is None:
            raise UnknownZoneSetError(i, zid)
        out.append({"id": zid, "sha256": sha.decode()})
    if ids:
        with conn.pipeline(transaction=False) as pipe:
            for zid in ids:
                pipe.expire(keys.zone_set_record(zid), settings.record_ttl_s)
            pipe.execute()
    return out + server_references(settings)


_SERVER: dict[tuple[str, ...], list[dict[str, str]]] = {}
_LOCK = threading.Lock()


def server_references(settings: Settings) -> list[dict[str, str]]:
    """The server-wide zone sets, each put into the blob store once per process."""
    paths = tuple(str(p) for p in settings.zone_files)
    if not paths:
        return []
    with _LOCK:
        if paths not in _SERVER:
            store = blobs.store(settings)
            refs = []
            for path in settings.zone_files:
                data = Path(path).read_bytes()
                refs.append({"id": SERVER_PREFIX + Path(path).name, "sha256": store.put(data)})
            _SERVER[paths] = refs
        return list(_SERVER[paths])


# ---------------------------------------------------------------------------- reading

_PARSED: OrderedDict[str, ZoneSet] = OrderedDict()
_PARSED_SIZE = 16


def _remember(digest: str, zone_set: ZoneSet) -> None:
    with _LOCK:
        _PARSED[digest] = zone_set
        _PARSED.move_to_end(digest)
        while len(_PARSED) > _PARSED_SIZE:
            _PARSED.popitem(last=False)


def parsed(settings: Settings, digest: str, name: str = "zones") -> ZoneSet:
    """The zone set stored under ``digest``, read once per process (sets are content
    addressed: a cached copy is never stale).

    Raises
    ------
    blobs.BlobMissingError
        The file is gone from the blob store.
    """
    with _LOCK:
        if digest in _PARSED:
            _PARSED.move_to_end(digest)
            return _PARSED[digest]
    zone_set = zones.read_bytes(blobs.store(settings).get(digest), name)
    _remember(digest, zone_set)
    return zone_set


def zones_of(settings: Settings, refs: Sequence[dict[str, str]]) -> list[Zone]:
    """Every zone of a mission's zone sets (:func:`references`)."""
    found: list[Zone] = []
    for ref in refs:
        found.extend(parsed(settings, ref["sha256"], ref["id"]).zones)
    return found


def preload(conn: Redis, settings: Settings, mission_id: str) -> None:
    """Read a mission's zone sets into this process's cache (a plans worker does it before it
    forks the job's work horse, which inherits them instead of reading them again). Errors
    are the task's to report: here they are ignored."""
    request: bytes | None = conn.hget(keys.mission_record(mission_id), "request")  # type: ignore[assignment]
    try:
        refs = json.loads(request or b"{}").get("rules", {}).get("zones", [])
        zones_of(settings, refs)
    except Exception as exc:  # noqa: BLE001 -- the work horse meets it again and says why
        log.info("mission %s: zone sets not preloaded (%s)", mission_id, exc)


def summary(stored: StoredSet, zone_set: ZoneSet) -> dict[str, Any]:
    """What ``saferoute zones`` prints (counts by restriction, active now, warnings), the
    set's bbox (south, west, north, east [deg]) and its id."""
    out = zones.summary(zone_set, timing.now())
    if zone_set.zones:
        w, s, e, n = shapely.union_all([z.shape for z in zone_set.zones]).bounds
        out["bbox"] = [s, w, n, e]
    else:
        out["bbox"] = None
    return {"zone_set_id": stored.zone_set_id, "sha256": stored.sha256, **out}


def _limit(value: float) -> float | None:
    return value if math.isfinite(value) else None  # JSON has no infinity: null = unlimited


def features(zone_set: ZoneSet) -> dict[str, Any]:
    """The zones as a GeoJSON FeatureCollection (WGS84), one feature a zone: ``id``,
    ``name``, ``restriction``, ``lower_m``/``upper_m`` (null upper: unlimited) with their
    references (AGL/AMSL), ``advisory``, ``conditions`` and ``active_now``."""
    t = timing.now()
    out = []
    for z in zone_set.zones:
        lowest = min(z.volumes, key=lambda v: v.lower_m)
        highest = max(z.volumes, key=lambda v: v.upper_m)
        out.append(
            {
                "type": "Feature",
                "geometry": zone_geometry(z.shape),
                "properties": {
                    "id": z.identifier,
                    "name": z.name,
                    "restriction": z.restriction,
                    "lower_m": _limit(lowest.lower_m),
                    "lower_ref": lowest.lower_ref,
                    "upper_m": _limit(highest.upper_m),
                    "upper_ref": highest.upper_ref,
                    "advisory": z.advisory,
                    "conditions": z.conditions,
                    "active_now": bool(z.active(t, t)),
                },
            }
        )
    return {"type": "FeatureCollection", "features": out}
