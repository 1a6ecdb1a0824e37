"""Every Redis key the service writes outside RQ's own ``rq:*`` keys, and the ids in them.

Ids are content addresses: ``<kind>-<first 32 hex of sha256(canonical JSON)>``, so the same
request always names the same object, whichever API process or host receives it.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

PREFIX = "sr"

QUEUE_MAPS = "maps"
QUEUE_PLANS = "plans"
QUEUE_REPLAYS = "replays"
QUEUE_UPLOADS = "uploads"
QUEUE_LANDMARKS = "landmarks"
"""Landmark tables of built maps: background work, its worker at a lower CPU priority."""
QUEUES = (QUEUE_MAPS, QUEUE_PLANS, QUEUE_REPLAYS, QUEUE_UPLOADS, QUEUE_LANDMARKS)


def canonical_json(value: Any) -> str:
    """Sorted keys, no whitespace, no NaN: equal values give equal text."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def content_id(kind: str, value: Any) -> str:
    return content_id_of_json(kind, canonical_json(value))


def content_id_of_json(kind: str, text: str) -> str:
    """:func:`content_id` of the value whose :func:`canonical_json` is ``text``."""
    digest = hashlib.sha256(text.encode()).hexdigest()
    return f"{kind}-{digest[:32]}"


# ---------------------------------------------------------------------------- maps


def map_record(map_id: str) -> str:
    """Hash: spec, status, error, permanent, meta, ``blob_<name>``/``bytes_<name>`` (the
    digests and sizes of its blobs, :data:`services.core.maps.BLOBS`), runs (builds), and
    the landmark table's side state (``landmarks``, ``landmarks_token``,
    ``landmarks_error``: :func:`services.core.records.side_start`)."""
    return f"{PREFIX}:map:{map_id}"


def landmarks_job(map_id: str) -> str:
    """The id of the job that builds a map's landmark table (one per map)."""
    return f"lm-{map_id}"


def map_waiting(map_id: str) -> str:
    """Set: missions waiting for this map; whoever SREMs/SPOPs a member enqueues it."""
    return f"{PREFIX}:map:{map_id}:waiting"


def map_lock(map_id: str) -> str:
    """String with a TTL: the build lock (single flight across mapper hosts)."""
    return f"{PREFIX}:map:{map_id}:lock"


SOURCES_OSM_EXTRACTS = f"{PREFIX}:sources:osm-extracts"
"""Hash: extract file name -> JSON {sha256, extent, bytes}, published by the mappers."""


# ---------------------------------------------------------------------------- missions


def mission_record(mission_id: str) -> str:
    """Hash: request, map_id, status, stage, error, seq, times, receipt, and once finished
    ``blob_route`` (digest of the route document) and ``files`` (JSON: extension -> digest)."""
    return f"{PREFIX}:mission:{mission_id}"


MISSION_SEQ = f"{PREFIX}:missions:seq"


def missions_of(tenant: str) -> str:
    """Sorted set: a tenant's mission ids scored by creation sequence (newest = highest)."""
    return f"{PREFIX}:t:{tenant}:missions"


def missions_by_status(tenant: str, status: str) -> str:
    return f"{PREFIX}:t:{tenant}:missions:status:{status}"


TENANTS = f"{PREFIX}:tenants"
"""Set: every tenant that has filed a mission (the janitor sweeps their queued missions)."""


def batch_record(batch_id: str) -> str:
    """Hash: the batch's record (:mod:`services.core.batches`): tenant, status, total,
    running, finished, failed, times, mission_ids (JSON). Its name is also built inside the
    transition script (:data:`services.core.records.BATCH_COUNT`)."""
    return f"{PREFIX}:batch:{batch_id}"


# ---------------------------------------------------------------------------- replays


def replay_record(replay_id: str) -> str:
    """Hash: request, mission_id, map_id, status, ..., and once finished ``blob_metrics`` and
    ``blob_frames`` (digests of the metrics and frames documents)."""
    return f"{PREFIX}:replay:{replay_id}"


# ---------------------------------------------------------------------------- uploads, checks


def upload_record(upload_id: str) -> str:
    """Hash: request, mission_id, vehicle, status, stage, error, ``blob_result`` (digest of
    the transfer's report), times."""
    return f"{PREFIX}:upload:{upload_id}"


def vehicle_lock(name: str) -> str:
    """Lock held while a mission transfer talks to vehicle ``name``: one at a time."""
    return f"{PREFIX}:vehicle:{name}:lock"


def check_record(check_id: str) -> str:
    """Hash: request, map_id, status, stage, error, ``blob_result`` (digest of the leg-by-leg
    report), times."""
    return f"{PREFIX}:check:{check_id}"


def zone_set_record(zone_set_id: str) -> str:
    """Hash: tenant, sha256 (the file's blob), name, format, zones, created_at."""
    return f"{PREFIX}:zones:{zone_set_id}"


# ---------------------------------------------------------------------------- records

LIVE = f"{PREFIX}:live"
"""Sorted set: every live (queued or running) record's key, scored by filing time; the
janitor's worklist (:mod:`services.core.records`)."""


def record_ended(record: str) -> str:
    """List with a short TTL: written by the transition that ends ``record`` (one element),
    so a request can wait for the end with a blocking pop instead of polling
    (:mod:`services.core.waits`)."""
    return f"{record}:ended"


def stored_by(tenant: str) -> str:
    """Hash: object (record key) -> bytes of blobs it holds, for the tenant's quota."""
    return f"{PREFIX}:t:{tenant}:stored"


def stored_until(tenant: str) -> str:
    """Sorted set: object (record key) -> when its charge ends (its record's expiry)."""
    return f"{PREFIX}:t:{tenant}:stored:until"


def stored_total(tenant: str) -> str:
    """Counter: the sum of :func:`stored_by` (bytes)."""
    return f"{PREFIX}:t:{tenant}:stored:total"


# ---------------------------------------------------------------------------- blobs

BLOBS_FRESH = f"{PREFIX}:blobs:fresh"
"""Sorted set: digest -> when a writer last stored it for a record, while it writes, and for
the grace period when the bytes were stored already (:func:`services.core.blobs.put`)."""

BLOBS_DOOMED = f"{PREFIX}:blobs:doomed"
"""Sorted set: digest -> when a collection began deleting it (a writer waits for the end)."""


# ---------------------------------------------------------------------------- limits


def rate_window(key_id: str, window: int) -> str:
    """Counter with a TTL: requests of one API key in one minute."""
    return f"{PREFIX}:rate:{key_id}:{window}"


# ---------------------------------------------------------------------------- metrics

METRIC_COUNTERS = f"{PREFIX}:metrics:counters"


def metric_histogram(name: str) -> str:
    return f"{PREFIX}:metrics:hist:{name}"
