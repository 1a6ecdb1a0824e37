"""Records of requests that are one job each (uploads, checks): file, read, end.

A record is a Redis hash holding its tenant, the canonical request, the status and, once the
job ends, its result or the reason it failed; only its tenant can read it (others get None,
the API's 404). While the job runs, stage and progress come from the RQ
job; a job RQ marked failed behind our back (worker lost, retries exhausted) is written back
to the record on the next read, like missions and replays.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from redis import Redis, WatchError

from services.core import jobs, keys, tenants
from services.core.missions import HEAL_AFTER_S
from services.core.status import (
    FAILED,
    FINISHED,
    QUEUED,
    RUNNING,
    TERMINAL,
    Status,
    as_status,
    from_job,
    now,
    number,
    text,
)


@dataclass(frozen=True)
class RecordView:
    record_id: str
    status: Status
    stage: str | None
    progress: float
    error: str | None
    request: dict[str, Any]
    result: dict[str, Any] | None
    created_at: float | None
    finished_at: float | None


def file(
    conn: Redis,
    record: str,
    request: dict[str, Any],
    tenant: str,
    ttl_s: int,
    *,
    again_when: frozenset[str] = frozenset(),
) -> bool:
    """Create the record of ``request`` unless it exists; returns whether this call did.

    A record whose status is in ``again_when`` is started afresh: a failed check (its map
    may be back), or any ended upload (its effect is outside our storage: asking again
    means doing again). A queued or running one is never duplicated.
    """
    fields = {
        tenants.FIELD: tenant,
        "request": keys.canonical_json(request),
        "status": QUEUED,
        "stage": "queued",
        "created_at": now(),
    }
    with conn.pipeline(transaction=True) as pipe:
        try:
            pipe.watch(record)  # type: ignore[no-untyped-call]
            status: bytes | None = pipe.hget(record, "status")  # type: ignore[assignment]
            if status is not None and status.decode() not in again_when:
                pipe.unwatch()
                return False
            pipe.multi()
            pipe.delete(record)
            pipe.hset(record, mapping=fields)
            pipe.expire(record, ttl_s)
            pipe.execute()
        except WatchError:
            return False  # another request filed it at the same moment
    return True


def orphaned(conn: Redis, record: str, job_id: str) -> bool:
    """Whether a queued record has no job and is old enough that its submitter must have died
    between filing it and enqueueing its job (the next identical request enqueues it)."""
    row: list[bytes | None] = conn.hmget(record, ["status", "created_at"])  # type: ignore[assignment]
    status, created_at = row
    if status != QUEUED.encode() or now() - float(created_at or 0) < HEAL_AFTER_S:
        return False
    return jobs.fetch(conn, job_id) is None


def start(conn: Redis, record: str) -> dict[str, Any] | None:
    """For the job: mark running; the request, or None when there is nothing to do (the
    record expired, or a re-delivered job whose first run finished)."""
    row: list[bytes | None] = conn.hmget(record, ["status", "request"])  # type: ignore[assignment]
    status, request = row
    if request is None or status == FINISHED.encode():
        return None
    conn.hset(record, mapping={"status": RUNNING, "stage": "started", "started_at": now()})
    loaded: dict[str, Any] = json.loads(request)
    return loaded


def finish(conn: Redis, record: str, result: dict[str, Any], ttl_s: int) -> None:
    with conn.pipeline(transaction=True) as pipe:
        pipe.hset(
            record,
            mapping={
                "status": FINISHED,
                "stage": "done",
                "error": "",
                "result": json.dumps(result, allow_nan=False),
                "finished_at": now(),
            },
        )
        pipe.expire(record, ttl_s)
        pipe.execute()


def fail(conn: Redis, record: str, reason: str) -> None:
    conn.hset(
        record, mapping={"status": FAILED, "stage": "failed", "error": reason, "finished_at": now()}
    )


def live_state(
    conn: Redis, record: str, job_id: str, raw: dict[bytes, bytes]
) -> tuple[Status, str | None, float, str | None]:
    """``(status, stage, progress, error)`` of a record (``raw``, its hash read as bytes) and,
    while it is not terminal, of its job; a job RQ failed behind the record's back is
    written back to the record."""
    status = as_status(text(raw, "status"))
    stage, error = text(raw, "stage"), text(raw, "error") or None
    progress = 1.0 if status in TERMINAL else 0.0
    if status not in TERMINAL:
        job = jobs.fetch(conn, job_id)
        if job is not None:
            status, job_stage, progress, job_error = from_job(job)
            stage = job_stage or stage
            if status == FAILED:
                error = job_error
                fail(conn, record, error or "job failed")
    return status, stage, progress, error


_FIELDS = (
    tenants.FIELD,
    "request",
    "status",
    "stage",
    "error",
    "result",
    "created_at",
    "finished_at",
)


def view(conn: Redis, record: str, record_id: str, tenant: str) -> RecordView | None:
    """The record's state, None unless it exists and is ``tenant``'s; ``record_id`` is also
    its job's id."""
    values: list[bytes | None] = conn.hmget(record, list(_FIELDS))  # type: ignore[assignment]
    raw = {f.encode(): v for f, v in zip(_FIELDS, values, strict=True) if v is not None}
    if not raw or not tenants.visible(raw, tenant):
        return None
    status, stage, progress, error = live_state(conn, record, record_id, raw)
    result = text(raw, "result")
    return RecordView(
        record_id=record_id,
        status=status,
        stage=stage,
        progress=progress,
        error=error,
        request=json.loads(text(raw, "request") or "{}"),
        result=json.loads(result) if result else None,
        created_at=number(raw, "created_at"),
        finished_at=number(raw, "finished_at"),
    )
