"""Batches: many missions filed together, with a record of their own.

A batch is a record on the one state machine (:mod:`services.core.records`), ``sr:batch:<id>``:
``queued -> running -> finished | failed``, filed with its ``total`` and its mission ids. It has
no job: each mission names the batches it belongs to (its ``batches`` field), and every move of
a mission updates their counts in the same script as the move itself
(:data:`services.core.records.BATCH_COUNT`): ``running`` from its first mission's start, the
counts of missions running, finished and failed, and the batch's end once every mission has
ended (``finished``; ``failed`` when none finished). So reading a batch's progress is one
``HMGET`` whatever its size, and the counts are exactly the missions' states: nothing else
writes them, and a mission ends once.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from redis import Redis

from services.core import keys, records, tenants
from services.core.settings import Settings
from services.core.status import TERMINAL, Status, as_status, number, text

_STATUS_FIELDS = (
    "status",
    tenants.FIELD,
    "total",
    "running",
    "finished",
    "failed",
    "created_at",
    "started_at",
    "finished_at",
)


def file(
    conn: Redis, settings: Settings, batch_id: str, tenant: str, mission_ids: list[str]
) -> bool:
    """File the batch (distinct ``mission_ids``) queued, unless it exists; whether this did.

    Filed before its missions join it, so no mission can end uncounted."""
    fields = {
        tenants.FIELD: tenant,
        "total": len(mission_ids),
        "running": 0,
        "finished": 0,
        "failed": 0,
        "mission_ids": json.dumps(mission_ids),
    }
    return records.file(
        conn, keys.batch_record(batch_id), fields, settings.record_ttl_s, watched=False
    )


@dataclass(frozen=True)
class BatchState:
    batch_id: str
    status: Status
    total: int
    counts: dict[str, int]
    """Missions per status: queued (not started yet), running, finished, failed."""
    progress: float
    """Share of the missions that have ended."""
    created_at: float | None
    started_at: float | None
    finished_at: float | None


def read(conn: Redis, batch_id: str, tenant: str) -> BatchState | None:
    """The batch's status and counts (one read); None unless it exists and is ``tenant``'s."""
    row: list[bytes | None] = conn.hmget(keys.batch_record(batch_id), list(_STATUS_FIELDS))  # type: ignore[assignment]
    raw = {f.encode(): v for f, v in zip(_STATUS_FIELDS, row, strict=True) if v is not None}
    if not raw or not tenants.visible(raw, tenant):
        return None
    total = int(number(raw, "total") or 0)
    running, finished, failed = (
        int(number(raw, f) or 0) for f in ("running", "finished", "failed")
    )
    status = as_status(text(raw, "status"))
    counts = {
        "queued": max(0, total - running - finished - failed),
        "running": running,
        "finished": finished,
        "failed": failed,
    }
    ended = finished + failed
    return BatchState(
        batch_id=batch_id,
        status=status,
        total=total,
        counts=counts,
        progress=1.0 if status in TERMINAL or not total else round(ended / total, 4),
        created_at=number(raw, "created_at"),
        started_at=number(raw, "started_at"),
        finished_at=number(raw, "finished_at"),
    )


def mission_ids(conn: Redis, batch_id: str) -> list[str]:
    """The batch's distinct mission ids, in submission order."""
    raw: bytes | None = conn.hget(keys.batch_record(batch_id), "mission_ids")  # type: ignore[assignment]
    ids: list[str] = json.loads(raw) if raw else []
    return ids
