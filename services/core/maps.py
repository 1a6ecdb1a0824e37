"""The shared map cache: content-addressed class maps in Redis, built once (single flight).

A map is requested by its :class:`~services.core.sources.MapSpec`. Its id is the content
address of the spec, so the record ``sr:map:<id>`` and the blobs beside it are the cache; any
API or worker on any host finds the same map under the same key. A miss enqueues the build
job with ``job_id=<map id>, unique=True``: concurrent identical requests (from any number of
API processes) enqueue one job, and the job itself checks the cache and holds a lock before
building, so even a re-delivered job does not build twice.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from redis import Redis, WatchError

from services.core import jobs, keys, metrics
from services.core.settings import Settings
from services.core.sources import MapSpec, check_size
from services.core.status import (
    FAILED,
    FINISHED,
    QUEUED,
    TERMINAL,
    Status,
    as_status,
    from_job,
    now,
    number,
    text,
)


@dataclass(frozen=True)
class MapState:
    map_id: str
    status: Status
    stage: str | None
    progress: float
    error: str | None
    permanent: bool
    """The failure comes from the request or the data (it would fail again), not a crash."""
    spec: MapSpec | None
    meta: dict[str, Any] | None
    builds: int
    created_at: float | None
    finished_at: float | None
    sizes: dict[str, int]


_FIELDS = ("status", "error", "permanent", "spec", "meta", "builds", "created_at", "finished_at")


def blob_keys(map_id: str) -> list[str]:
    return [
        keys.map_cog(map_id),
        keys.map_landmarks(map_id),
        keys.map_preview(map_id),
        keys.map_satellite(map_id),
    ]


def is_ready(conn: Redis, map_id: str) -> bool:
    with conn.pipeline(transaction=False) as pipe:
        pipe.hget(keys.map_record(map_id), "status")
        pipe.exists(keys.map_cog(map_id))
        status, exists = pipe.execute()
    return bool(status == FINISHED.encode() and exists)


def touch(conn: Redis, settings: Settings, map_id: str) -> None:
    """Keep a used map ``map_ttl_s`` longer."""
    if settings.map_ttl_s:
        with conn.pipeline(transaction=False) as pipe:
            for key in (keys.map_record(map_id), *blob_keys(map_id)):
                pipe.expire(key, settings.map_ttl_s)
            pipe.execute()


def ensure(conn: Redis, settings: Settings, spec: MapSpec) -> MapState:
    """The map of ``spec`` from the cache, or its build started (or joined).

    A cache hit costs two round trips and no job. A map that failed for a permanent reason
    (bad data, bbox outside the extract) is not rebuilt: its state says why.
    """
    map_id = spec.map_id
    state = read(conn, map_id)
    if state is not None and state.status == FINISHED and is_ready(conn, map_id):
        with conn.pipeline(transaction=False) as pipe:
            metrics.count(pipe, "map_cache_hits")
            pipe.execute()
        touch(conn, settings, map_id)
        return state
    if state is not None and state.status == FAILED and state.permanent:
        return state
    record = keys.map_record(map_id)
    if state is not None and state.status == FAILED:
        _clear_failed_build(conn, record, map_id)
    with conn.pipeline(transaction=False) as pipe:
        pipe.hsetnx(record, "spec", spec.to_json())
        pipe.hsetnx(record, "created_at", str(now()))
        if state is None or state.status == FINISHED:
            # new, or its blobs expired: (re)queue it (a failed one was, just above)
            pipe.hset(record, mapping={"status": QUEUED, "error": "", "permanent": 0})
        if settings.map_ttl_s:
            pipe.expire(record, settings.map_ttl_s)
        metrics.count(pipe, "map_cache_misses")
        pipe.execute()
    width, height = check_size(spec.bbox_obj(), spec.gsd_m, settings.max_map_pixels)
    timeout = settings.map_timeout_s(width * height)
    jobs.enqueue_unique(
        jobs.queue(conn, keys.QUEUE_MAPS),
        jobs.BUILD_MAP,
        [map_id],
        map_id,
        jobs.job_options(settings, jobs.BUILD_MAP, timeout),
    )
    fresh = read(conn, map_id)
    assert fresh is not None
    return fresh


def _clear_failed_build(conn: Redis, record: str, map_id: str) -> None:
    """A map that failed for a passing reason (a provider outage) is built again when asked
    for again: its failed RQ job, which would block the new one's id, goes first.

    Only the caller that flips the record from failed to queued (WATCH/MULTI) deletes the old
    job, and before anyone can enqueue the new one under the same id: concurrent callers
    never delete a fresh build.
    """
    with conn.pipeline(transaction=True) as pipe:
        try:
            pipe.watch(record)  # type: ignore[no-untyped-call]
            status: bytes | None = pipe.hget(record, "status")  # type: ignore[assignment]
            if status != FAILED.encode():
                pipe.unwatch()
                return
            pipe.multi()
            pipe.hset(record, mapping={"status": QUEUED, "error": "", "permanent": 0})
            pipe.execute()
        except WatchError:
            return  # another request is doing it
    old = jobs.fetch(conn, map_id)
    if old is not None:
        old.delete()


def read(conn: Redis, map_id: str) -> MapState | None:
    """The map's state, stage and progress from the live job when there is one."""
    raw_list: list[bytes | None] = conn.hmget(keys.map_record(map_id), list(_FIELDS))  # type: ignore[assignment]
    raw = {f.encode(): v for f, v in zip(_FIELDS, raw_list, strict=True) if v is not None}
    if not raw:
        return None
    status = as_status(text(raw, "status"))
    stage: str | None = "done" if status == FINISHED else None
    progress = 1.0 if status in TERMINAL else 0.0
    error = text(raw, "error") or None
    if status not in TERMINAL:
        job = jobs.fetch(conn, map_id)
        if job is not None:
            status, stage, progress, job_err = from_job(job)
            if status == FAILED:
                error = job_err or "build failed"
                fail(conn, map_id, error, permanent=False)
        else:
            stage = "queued"
    spec_text = text(raw, "spec")
    meta_text = text(raw, "meta")
    sizes = {}
    if status == FINISHED:
        with conn.pipeline(transaction=False) as pipe:
            for key in blob_keys(map_id):
                pipe.strlen(key)
            cog, lm, png, sat = pipe.execute()
        sizes = {"classes_tif_bytes": cog, "landmarks_bytes": lm, "preview_png_bytes": png}
        if sat:
            sizes["satellite_tif_bytes"] = sat
    return MapState(
        map_id=map_id,
        status=status,
        stage=stage,
        progress=progress,
        error=error,
        permanent=text(raw, "permanent") == "1",
        spec=MapSpec.from_json(spec_text) if spec_text else None,
        meta=json.loads(meta_text) if meta_text else None,
        builds=int(number(raw, "builds") or 0),
        created_at=number(raw, "created_at"),
        finished_at=number(raw, "finished_at"),
        sizes=sizes,
    )


def fail(conn: Redis, map_id: str, error: str, *, permanent: bool) -> None:
    """Record a failed build and fail the missions waiting for it."""
    from services.core import missions

    with conn.pipeline(transaction=True) as pipe:
        pipe.hset(
            keys.map_record(map_id),
            mapping={
                "status": FAILED,
                "error": error,
                "permanent": int(permanent),
                "finished_at": now(),
            },
        )
        metrics.count(pipe, "map_build_failures")
        pipe.execute()
    missions.fail_waiting(conn, map_id, f"its map {map_id} failed: {error}")
