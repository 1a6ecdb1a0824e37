"""Missions: idempotent submission, waiting for maps, status and listing.

Idempotency: a mission id is the content address of its canonical request (map spec
included), and ``HSETNX <record> request`` claims it atomically: of any number of identical
submissions, on any API process, exactly one creates the record and enqueues the job; the
others answer with the same id. Batches do this for all missions in one pipeline round trip,
and enqueue all their jobs in another.

Waiting for a map: a mission whose map is not cached joins the map's ``waiting`` set. Both the
submitter (after re-reading the map's status) and the mapper (after storing the map) try to
remove it from that set; only the one whose SREM/SPOP removed it enqueues the plan job. So a
mission is never lost between "map not ready yet" and "map just finished", and never planned
twice; and the map is built once, whatever the number of missions waiting for it.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

from redis import Redis

from services.core import jobs, keys, maps, metrics, records, tenants, usage
from services.core.records import HEAL_AFTER_S, Index
from services.core.settings import Settings
from services.core.sources import MapSpec
from services.core.status import (
    FAILED,
    FINISHED,
    QUEUED,
    STATUSES,
    Status,
    now,
    number,
    text,
)

WAITING_STAGE = "waiting for map"


class QueueFullError(RuntimeError):
    """Back-pressure: the plans queue is at ``max_queued_jobs``; retry later."""


@dataclass(frozen=True)
class MissionSpec:
    start: tuple[float, float]
    """(lat, lon) [deg]."""
    goal: tuple[float, float]
    altitude_m: float
    """Above home (MAVLink frame 3, GLOBAL_RELATIVE_ALT)."""
    speed_mps: float
    map: MapSpec
    tenant: str
    rules: dict[str, Any] = field(default_factory=dict, hash=False)
    """The flight's rules (zone sets by digest, margins, risk, ...; the worker's
    :mod:`services.worker.planning` reads them); empty: the defaults."""

    def request(self) -> dict[str, Any]:
        req = {
            "start": {"lat": self.start[0], "lon": self.start[1]},
            "goal": {"lat": self.goal[0], "lon": self.goal[1]},
            "altitude_m": self.altitude_m,
            "speed_mps": self.speed_mps,
            "map": self.map.key(),
        }
        return {**req, "rules": self.rules} if self.rules else req

    @property
    def mission_id(self) -> str:
        return tenants.scoped_id("msn", self.tenant, self.request())


@dataclass(frozen=True)
class Submitted:
    mission_id: str
    map_id: str
    created: bool


@dataclass(frozen=True)
class MissionView:
    mission_id: str
    status: Status
    stage: str | None
    progress: float
    error: str | None
    map_id: str | None
    request: dict[str, Any] | None
    receipt: dict[str, Any] | None
    created_at: float | None
    started_at: float | None
    finished_at: float | None


def index(tenant: str, mission_id: str) -> Index:
    """Where a mission is listed by status (its tenant's per-status sorted sets)."""
    k = tuple(keys.missions_by_status(tenant, s) for s in STATUSES)
    return Index(mission_id, k)  # type: ignore[arg-type]


def plan_job(settings: Settings, mission_id: str, map_id: str) -> tuple[str, list[Any], str, Any]:
    opts = jobs.job_options(settings, jobs.PLAN_MISSION, settings.plan_timeout_s)
    return (jobs.PLAN_MISSION, [mission_id, map_id], mission_id, opts)


# ---------------------------------------------------------------------------- submission


def submit(conn: Redis, settings: Settings, specs: list[MissionSpec]) -> list[Submitted]:
    """Create (or find) the missions of ``specs`` and start whatever they need.

    Raises
    ------
    QueueFullError
        Back-pressure: the plans queue, plus the missions waiting for one of these maps,
        would exceed ``max_queued_jobs`` (nothing is created).
    usage.StorageFullError
        The tenant's stored-bytes quota (nothing is created).
    """
    pending = _pending(conn, {s.map.map_id for s in specs})
    if pending + len(specs) > settings.max_queued_jobs:
        raise QueueFullError(
            f"{pending} missions are queued or waiting for their map (limit "
            f"{settings.max_queued_jobs}); {len(specs)} more do not fit: retry later"
        )
    usage.charge_maps(conn, settings, [(s.tenant, s.map) for s in specs])
    by_id: dict[str, MissionSpec] = {}
    for spec in specs:
        by_id.setdefault(spec.mission_id, spec)
    order = list(by_id)
    created = file_records(conn, settings, [by_id[mid] for mid in order], now())
    new = [mid for mid, c in zip(order, created, strict=True) if c]
    old = [mid for mid, c in zip(order, created, strict=True) if not c]
    heal = _stale(conn, old)
    _route(conn, settings, new, heal, by_id)
    with conn.pipeline(transaction=False) as pipe:
        if new:
            metrics.count(pipe, "missions_submitted", len(new))
        if old:
            metrics.count(pipe, "missions_duplicate", len(old))
        pipe.execute()
    created_by_id = dict(zip(order, created, strict=True))
    return [Submitted(s.mission_id, s.map.map_id, created_by_id[s.mission_id]) for s in specs]


def file_records(
    conn: Redis, settings: Settings, specs: list[MissionSpec], created_at: float
) -> list[bool]:
    """File each mission's record with its index entries, atomically per mission; whether
    each was new. (Enqueueing is the next step: see :func:`submit`.)"""
    create = conn.register_script(_CREATE)
    with conn.pipeline(transaction=False) as pipe:
        for spec in specs:
            mid = spec.mission_id
            create(
                keys=[
                    keys.mission_record(mid),
                    keys.MISSION_SEQ,
                    keys.missions_of(spec.tenant),
                    keys.missions_by_status(spec.tenant, QUEUED),
                    keys.TENANTS,
                    keys.LIVE,
                ],
                args=[
                    keys.canonical_json(spec.request()),
                    spec.map.map_id,
                    spec.map.to_json(),
                    created_at,
                    spec.tenant,
                    settings.record_ttl_s,
                    mid,
                ],
                client=pipe,
            )
        return [bool(c) for c in pipe.execute()]


# The whole record and its index entries in one step, or nothing: a crash (of the API or of
# Redis) never leaves half a record that no retry would complete. Returns the new sequence
# number, or 0 when the mission exists already. (Its later moves: services.core.records.)
_CREATE = """
if redis.call('HSETNX', KEYS[1], 'request', ARGV[1]) == 0 then return 0 end
local seq = redis.call('INCR', KEYS[2])
redis.call('HSET', KEYS[1], 'map_id', ARGV[2], 'map_spec', ARGV[3], 'status', 'queued',
           'stage', 'queued', 'created_at', ARGV[4], 'seq', seq, 'tenant', ARGV[5])
redis.call('EXPIRE', KEYS[1], ARGV[6])
redis.call('ZADD', KEYS[3], seq, ARGV[7])
redis.call('ZADD', KEYS[4], seq, ARGV[7])
redis.call('SADD', KEYS[5], ARGV[5])
redis.call('ZADD', KEYS[6], ARGV[4], KEYS[1])
return seq
"""


def _pending(conn: Redis, map_ids: set[str]) -> int:
    """Plan jobs queued, plus missions parked on any of ``map_ids`` (a queue too)."""
    with conn.pipeline(transaction=False) as pipe:
        pipe.llen(jobs.queue(conn, keys.QUEUE_PLANS).key)
        for map_id in sorted(map_ids):
            pipe.scard(keys.map_waiting(map_id))
        return sum(int(n) for n in pipe.execute())


def _stale(conn: Redis, old: list[str]) -> list[str]:
    """Of existing missions, those whose submitter died before enqueueing them."""
    if not old:
        return []
    with conn.pipeline(transaction=False) as pipe:
        for mid in old:
            pipe.hmget(keys.mission_record(mid), ["status", "created_at", "map_id"])
        rows = pipe.execute()
    candidates = [
        (mid, row[2].decode())
        for mid, row in zip(old, rows, strict=True)
        if row[0] in (None, QUEUED.encode())
        and row[2] is not None
        and now() - float(row[1] or 0) > HEAL_AFTER_S
    ]
    if not candidates:
        return []
    with conn.pipeline(transaction=False) as pipe:
        for mid, map_id in candidates:
            pipe.exists(jobs.AllowlistJob.key_for(mid))
            pipe.sismember(keys.map_waiting(map_id), mid)
        flags = pipe.execute()
    return [
        mid for i, (mid, _) in enumerate(candidates) if not flags[2 * i] and not flags[2 * i + 1]
    ]


def heal_stranded(conn: Redis, settings: Settings, limit: int = 10_000) -> list[str]:
    """Give a job to every queued mission that has none and waits for no map (its submitter
    died, or Redis went away, between filing it and enqueueing it); for the janitor.

    Returns the ids healed. Only missions older than :data:`HEAL_AFTER_S` qualify, so a
    submission still in flight on another API process is never doubled.
    """
    tenant_names = sorted(t.decode() for t in conn.smembers(keys.TENANTS))  # type: ignore[union-attr]
    old: list[str] = []
    for tenant in tenant_names:
        ids: list[bytes] = conn.zrange(keys.missions_by_status(tenant, QUEUED), 0, limit - 1)  # type: ignore[assignment]
        old += [m.decode() for m in ids]
    heal = _stale(conn, old)
    if not heal:
        return []
    with conn.pipeline(transaction=False) as pipe:
        for mid in heal:
            pipe.hmget(keys.mission_record(mid), ["request", "map_spec", tenants.FIELD])
        rows = pipe.execute()
    by_id: dict[str, MissionSpec] = {}
    for mid, (request, map_spec, tenant) in zip(heal, rows, strict=True):
        if request is None or map_spec is None or tenant is None:
            continue
        req = json.loads(request)
        by_id[mid] = MissionSpec(
            (req["start"]["lat"], req["start"]["lon"]),
            (req["goal"]["lat"], req["goal"]["lon"]),
            req["altitude_m"],
            req["speed_mps"],
            MapSpec.from_json(map_spec),
            tenant.decode(),
            req.get("rules", {}),
        )
    _route(conn, settings, [], list(by_id), by_id)
    return list(by_id)


def _route(
    conn: Redis,
    settings: Settings,
    new: list[str],
    heal: list[str],
    by_id: dict[str, MissionSpec],
) -> None:
    """Enqueue the missions whose map is cached; park the others on their map's build."""
    by_map: dict[str, list[str]] = defaultdict(list)
    for mid in new + heal:
        by_map[by_id[mid].map.map_id].append(mid)
    ready: list[str] = []
    parked: dict[str, list[str]] = {}
    for map_id, mids in by_map.items():
        state = maps.ensure(conn, settings, by_id[mids[0]].map)
        if state.status == FINISHED:
            ready += mids
        elif state.status == FAILED:
            mark_failed(conn, mids, f"its map {map_id} failed: {state.error}")
        else:
            parked[map_id] = mids
    if parked:
        ready += _park(conn, parked, settings.record_ttl_s)
    healed = set(heal)
    q = jobs.queue(conn, keys.QUEUE_PLANS)
    jobs.enqueue_many(
        q,
        [plan_job(settings, mid, by_id[mid].map.map_id) for mid in ready if mid not in healed],
    )
    for mid in ready:
        if mid in healed:
            name, args, job_id, opts = plan_job(settings, mid, by_id[mid].map.map_id)
            jobs.enqueue_unique(q, name, args, job_id, opts)


def _park(conn: Redis, parked: dict[str, list[str]], ttl_s: int) -> list[str]:
    """Join the maps' waiting sets; returns the missions whose map finished meanwhile and that
    this call claimed back (so it, not the mapper, enqueues them)."""
    with conn.pipeline(transaction=False) as pipe:
        for map_id, mids in parked.items():
            for mid in mids:
                pipe.hset(keys.mission_record(mid), "stage", WAITING_STAGE)
            pipe.sadd(keys.map_waiting(map_id), *mids)
            pipe.expire(keys.map_waiting(map_id), ttl_s)
        pipe.execute()
    claimed: list[str] = []
    for map_id, mids in parked.items():
        # read the status only after joining the set: the mapper sets FINISHED before it
        # drains the set, so either it sees our members or we see FINISHED (or both)
        if maps.is_ready(conn, map_id):
            with conn.pipeline(transaction=False) as pipe:
                for mid in mids:
                    pipe.srem(keys.map_waiting(map_id), mid)
                removed = pipe.execute()
            claimed += [mid for mid, r in zip(mids, removed, strict=True) if r]
    return claimed


def drain_waiting(conn: Redis, settings: Settings, map_id: str) -> None:
    """Enqueue every mission waiting for ``map_id`` (once the map is stored)."""
    q = jobs.queue(conn, keys.QUEUE_PLANS)
    while True:
        popped: list[bytes] | None = conn.spop(keys.map_waiting(map_id), 1000)  # type: ignore[assignment]
        mids = [m.decode() for m in popped or []]
        if not mids:
            return
        jobs.enqueue_many(q, [plan_job(settings, mid, map_id) for mid in mids])


def fail_waiting(conn: Redis, map_id: str, reason: str) -> None:
    """Fail every mission waiting for ``map_id`` (once the map failed)."""
    while True:
        popped: list[bytes] | None = conn.spop(keys.map_waiting(map_id), 1000)  # type: ignore[assignment]
        mids = [m.decode() for m in popped or []]
        if not mids:
            return
        mark_failed(conn, mids, reason)


maps.ON_FINISHED.append(drain_waiting)
maps.ON_FAILED.append(fail_waiting)


def mark_failed(conn: Redis, mission_ids: list[str], reason: str) -> None:
    """A verdict: fail these missions (those still live; ended ones stay as they are)."""
    if not mission_ids:
        return
    with conn.pipeline(transaction=False) as pipe:
        for mid in mission_ids:
            pipe.hget(keys.mission_record(mid), tenants.FIELD)
        owners = pipe.execute()
    with conn.pipeline(transaction=True) as pipe:
        for mid, tenant in zip(mission_ids, owners, strict=True):
            if tenant is not None:
                records.fail(pipe, keys.mission_record(mid), reason, index(tenant.decode(), mid))
        moved = sum(int(m) for m in pipe.execute())
    if moved:
        with conn.pipeline(transaction=False) as pipe:
            metrics.count(pipe, "missions_failed", moved)
            pipe.execute()


# ---------------------------------------------------------------------------- reading

_FIELDS = (
    "request",
    "map_id",
    "stage",
    "error",
    "receipt",
    "created_at",
    "started_at",
    "finished_at",
)


def views(
    conn: Redis, mission_ids: list[str], tenant: str | None, *, full: bool = True
) -> list[MissionView | None]:
    """The missions' states; ``full=False`` skips request and receipt (for long lists).

    A mission of another tenant than ``tenant`` reads as None, like a missing one (``None``:
    any tenant, for the service's own sweeps). Pure: reading never writes.
    """
    rows = records.read(conn, [keys.mission_record(m) for m in mission_ids], _FIELDS, tenant)
    out: list[MissionView | None] = []
    for mid, (raw, job) in zip(mission_ids, rows, strict=True):
        if not raw:
            out.append(None)
            continue
        status, stage, progress, error = records.live_state(raw, job)
        request_text = text(raw, "request") if full else None
        receipt_text = text(raw, "receipt") if full else None
        out.append(
            MissionView(
                mission_id=mid,
                status=status,
                stage=stage,
                progress=progress,
                error=error,
                map_id=text(raw, "map_id"),
                request=json.loads(request_text) if request_text else None,
                receipt=json.loads(receipt_text) if receipt_text else None,
                created_at=number(raw, "created_at"),
                started_at=number(raw, "started_at"),
                finished_at=number(raw, "finished_at"),
            )
        )
    return out


def listing(
    conn: Redis, tenant: str, status: Status | None, limit: int, cursor: int | None
) -> tuple[list[MissionView], int | None]:
    """A tenant's missions, newest first; ``cursor`` is the sequence number to continue below."""
    key = keys.missions_of(tenant) if status is None else keys.missions_by_status(tenant, status)
    top: str = f"({cursor}" if cursor is not None else "+inf"
    rows: list[tuple[bytes, float]] = conn.zrevrangebyscore(
        key, top, "-inf", start=0, num=limit, withscores=True
    )
    ids = [m.decode() for m, _ in rows]
    found = views(conn, ids, tenant, full=False)
    items = [v for v in found if v is not None and (status is None or v.status == status)]
    next_cursor = int(rows[-1][1]) if len(rows) == limit else None
    return items, next_cursor


def expired_from_indexes(conn: Redis, tenant: str, limit: int = 10_000) -> int:
    """Drop the ids of expired missions from a tenant's indexes (the janitor's)."""
    ids: list[bytes] = conn.zrange(keys.missions_of(tenant), 0, limit - 1)  # type: ignore[assignment]
    with conn.pipeline(transaction=False) as pipe:
        for m in ids:
            pipe.exists(keys.mission_record(m.decode()))
        alive = pipe.execute()
    gone = [m for m, a in zip(ids, alive, strict=True) if not a]
    if gone:
        with conn.pipeline(transaction=False) as pipe:
            pipe.zrem(keys.missions_of(tenant), *gone)
            for s in STATUSES:
                pipe.zrem(keys.missions_by_status(tenant, s), *gone)
            pipe.execute()
    return len(gone)
