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

:func:`submit` is the whole submission (the API's route only validates and converts): room
made for the missions, the batch filed, then its missions filed into it and routed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from redis import Redis

from services.core import keys, missions, records, tenants
from services.core.missions import MissionSpec, MissionView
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


@dataclass(frozen=True)
class Submitted:
    batch_id: str
    mission_ids: list[str]
    """One per mission asked for, in order (duplicates included)."""
    created: int
    """Missions that did not exist before."""


def submit(conn: Redis, settings: Settings, tenant: str, specs: list[MissionSpec]) -> Submitted:
    """Submit ``specs`` (``tenant``'s, each idempotent like one mission) as one batch, whose
    id is the content address of their ids: the same batch submitted again is the same batch.

    Raises
    ------
    missions.QueueFullError, usage.StorageFullError
        As :func:`services.core.missions.reserve`: nothing is filed, not even the batch.
    """
    ids = [s.mission_id for s in specs]
    batch_id = tenants.scoped_id("bat", tenant, ids)
    missions.reserve(conn, settings, specs)
    file(conn, settings, batch_id, tenant, list(dict.fromkeys(ids)))
    entered = missions.enter(conn, settings, specs, batch_id)
    created = len({s.mission_id for s in entered if s.created})
    return Submitted(batch_id, ids, created)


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


def missions_page(
    conn: Redis, batch_id: str, tenant: str, cursor: int, n: int
) -> tuple[list[MissionView], int | None]:
    """The states of ``n`` of the batch's missions from position ``cursor`` (those still
    there: an expired one is left out), and the position to continue from (None: the end)."""
    ids = mission_ids(conn, batch_id)
    chosen = ids[cursor : cursor + n]
    page = [v for v in missions.views(conn, chosen, tenant, full=False) if v is not None]
    return page, cursor + n if cursor + n < len(ids) else None
