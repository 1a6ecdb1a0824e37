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
QUEUES = (QUEUE_MAPS, QUEUE_PLANS, QUEUE_REPLAYS, QUEUE_UPLOADS)


def canonical_json(value: Any) -> str:
    """Sorted keys, no whitespace, no NaN: equal values give equal text."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def content_id(kind: str, value: Any) -> str:
    digest = hashlib.sha256(canonical_json(value).encode()).hexdigest()
    return f"{kind}-{digest[:32]}"


# ---------------------------------------------------------------------------- maps


def map_record(map_id: str) -> str:
    """Hash: spec, status, error, permanent, meta, sizes, builds (a build counter)."""
    return f"{PREFIX}:map:{map_id}"


def map_cog(map_id: str) -> str:
    """String: the class map as COG bytes."""
    return f"{PREFIX}:map:{map_id}:cog"


def map_landmarks(map_id: str) -> str:
    """String: the planner's landmark table (see :mod:`services.core.blobs`)."""
    return f"{PREFIX}:map:{map_id}:lm"


def map_preview(map_id: str) -> str:
    """String: PNG preview of the classes."""
    return f"{PREFIX}:map:{map_id}:png"


def map_satellite(map_id: str) -> str:
    """String: the satellite mosaic of an ``imagery`` map (RGB COG bytes)."""
    return f"{PREFIX}:map:{map_id}:sat"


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
    """Hash: request, map_id, status, stage, error, seq, created_at, finished_at."""
    return f"{PREFIX}:mission:{mission_id}"


def mission_route(mission_id: str) -> str:
    """String: JSON of the mission, its receipt and the pixel path."""
    return f"{PREFIX}:mission:{mission_id}:route"


def mission_files(mission_id: str) -> str:
    """Hash: file extension (``.geojson`` ...) -> rendered file bytes."""
    return f"{PREFIX}:mission:{mission_id}:files"


MISSION_SEQ = f"{PREFIX}:missions:seq"


def missions_of(tenant: str) -> str:
    """Sorted set: a tenant's mission ids scored by creation sequence (newest = highest)."""
    return f"{PREFIX}:t:{tenant}:missions"


def missions_by_status(tenant: str, status: str) -> str:
    return f"{PREFIX}:t:{tenant}:missions:status:{status}"


TENANTS = f"{PREFIX}:tenants"
"""Set: every tenant that has filed a mission (the janitor sweeps their queued missions)."""


def batch_record(batch_id: str) -> str:
    """String: JSON {tenant, mission_ids}."""
    return f"{PREFIX}:batch:{batch_id}"


# ---------------------------------------------------------------------------- replays


def replay_record(replay_id: str) -> str:
    return f"{PREFIX}:replay:{replay_id}"


def replay_metrics(replay_id: str) -> str:
    return f"{PREFIX}:replay:{replay_id}:metrics"


def replay_frames(replay_id: str) -> str:
    """String: JSON of every frame in map pixels (``saferoute.frames.FrameLog``)."""
    return f"{PREFIX}:replay:{replay_id}:frames"


def tracks_blob(sha256: str) -> str:
    """String: an uploaded tracks CSV, content addressed."""
    return f"{PREFIX}:tracks:{sha256}"


# ---------------------------------------------------------------------------- uploads, checks


def upload_record(upload_id: str) -> str:
    """Hash: request, mission_id, vehicle, status, stage, error, report (JSON), times."""
    return f"{PREFIX}:upload:{upload_id}"


def vehicle_lock(name: str) -> str:
    """Lock held while a mission transfer talks to vehicle ``name``: one at a time."""
    return f"{PREFIX}:vehicle:{name}:lock"


def check_record(check_id: str) -> str:
    """Hash: request, map_id, status, stage, error, report (JSON), times."""
    return f"{PREFIX}:check:{check_id}"


def mission_file_blob(sha256: str) -> str:
    """String: an uploaded mission file, content addressed."""
    return f"{PREFIX}:missionfile:{sha256}"


# ---------------------------------------------------------------------------- limits


def rate_window(key_id: str, window: int) -> str:
    """Counter with a TTL: requests of one API key in one minute."""
    return f"{PREFIX}:rate:{key_id}:{window}"


# ---------------------------------------------------------------------------- metrics

METRIC_COUNTERS = f"{PREFIX}:metrics:counters"


def metric_histogram(name: str) -> str:
    return f"{PREFIX}:metrics:hist:{name}"
