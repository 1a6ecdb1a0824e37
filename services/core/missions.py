"""Missions: idempotent submission, waiting for maps, status and listing.

Idempotency: a mission id is the content address of its canonical request (map spec
included), and filing its record (:func:`services.core.records.file_many`: the same steps
for every record, atomic per record) claims it atomically: of any number of identical
submissions, on any API process, exactly one creates the record and enqueues the job; the
others answer with the same id.
Batches (:mod:`services.core.batches`) file all their missions in one pipeline round trip
(a script call per 500), and enqueue all their jobs in another.

Waiting for a map: a mission whose map is not cached is parked on the map's ``waiting`` set
(:func:`services.core.records.park`). Both the submitter (after re-reading the map's status)
and the mapper (after storing the map) try to remove it from that set; only the one whose
SREM/SPOP removed it enqueues the plan job. So a mission is never lost between "map not ready
yet" and "map just finished", and never planned twice; and the map is built once, whatever
the number of missions waiting for it.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from redis import Redis

from services.core import jobs, keys, maps, metrics, records, tenants, usage
from services.core.records import Index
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

    @cached_property
    def request_json(self) -> str:
        """``canonical_json(self.request())`` (the record's ``request``), spliced from its
        parts' canonical JSON in the order of their sorted keys: the map's key is computed
        once per map spec, which a batch's missions on one map share."""
        c = keys.canonical_json
        parts = [
            ("altitude_m", c(self.altitude_m)),
            ("goal", c({"lat": self.goal[0], "lon": self.goal[1]})),
            ("map", self.map.key_json),
            ("rules", c(self.rules) if self.rules else ""),
            ("speed_mps", c(self.speed_mps)),
            ("start", c({"lat": self.start[0], "lon": self.start[1]})),
        ]
        return "{" + ",".join(f'"{k}":{v}' for k, v in parts if v) + "}"

    @cached_property
    def mission_id(self) -> str:
        """The content address of the tenant's request (computed once: a batch names each
        mission several times while filing it)."""
        return tenants.scoped_id_of_json("msn", self.tenant, self.request_json)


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


def index(mission_id: str) -> Index:
    """Where a mission is listed: its tenant's missions, all and by status, numbered by
    :data:`keys.MISSION_SEQ`; its tenant among those the janitor sweeps."""
    return Index(
        mission_id,
        keys.missions_by_status("{tenant}", ""),
        listing=keys.missions_of("{tenant}"),
        seq=keys.MISSION_SEQ,
        tenants=keys.TENANTS,
    )


Job = tuple[str, list[Any], str, dict[str, Any]]


def plan_jobs(settings: Settings, map_id: str, mission_ids: list[str]) -> list[Job]:
    """The plan jobs of missions on one map: one job per ``plan_chunk`` missions (one decoded
    map, one job's bookkeeping for all of them); a mission alone is a job of its own, under
    its own id. A chunk's job id is the content address of its missions."""
    if len(mission_ids) == 1:
        (mid,) = mission_ids
        opts = jobs.job_options(settings, jobs.PLAN_MISSION, settings.plan_timeout_s)
        return [(jobs.PLAN_MISSION, [mid, map_id], mid, opts)]
    out: list[Job] = []
    n = settings.plan_chunk
    opts = jobs.job_options(settings, jobs.PLAN_CHUNK, settings.plan_timeout_s)
    for i in range(0, len(mission_ids), n):
        chunk = mission_ids[i : i + n]
        out.append((jobs.PLAN_CHUNK, [chunk, map_id], keys.content_id("chk", chunk), opts))
    return out


def enqueue_plans(conn: Redis, settings: Settings, by_map: dict[str, list[str]]) -> None:
    """Enqueue the plan jobs of these missions (map id -> mission ids), chunked, in one round
    trip: each mission's record names its job (``job``, read by the janitor and readers)."""
    planned = [j for map_id, mids in by_map.items() for j in plan_jobs(settings, map_id, mids)]
    if not planned:
        return
    with conn.pipeline(transaction=True) as pipe:  # the jobs and the records naming them
        for name, args, job_id, _ in planned:
            if name == jobs.PLAN_CHUNK:
                records.name_job(pipe, [keys.mission_record(m) for m in args[0]], job_id)
            else:
                records.name_job(pipe, [keys.mission_record(job_id)], None)
        jobs.enqueue_many(jobs.queue(conn, keys.QUEUE_PLANS), planned, pipe)


# ---------------------------------------------------------------------------- submission


def submit(conn: Redis, settings: Settings, specs: list[MissionSpec]) -> list[Submitted]:
    """Create (or find) the missions of ``specs`` and start whatever they need: room made
    (:func:`reserve`), then filed and routed (:func:`enter`).

    Raises
    ------
    QueueFullError, usage.StorageFullError
        See :func:`reserve` (nothing is created).
    """
    reserve(conn, settings, specs)
    return enter(conn, settings, specs)


def reserve(conn: Redis, settings: Settings, specs: list[MissionSpec]) -> None:
    """Refuse ``specs`` when they do not fit, else charge their maps' bytes to their tenants:
    the step before anything of theirs (their batch included) is filed.

    Raises
    ------
    QueueFullError
        Back-pressure: the plans queue, plus the missions waiting for one of these maps,
        would exceed ``max_queued_jobs``.
    usage.StorageFullError
        The tenant's stored-bytes quota.
    """
    pending = _pending(conn, {s.map.map_id for s in specs})
    if pending + len(specs) > settings.max_queued_jobs:
        raise QueueFullError(
            f"{pending} missions are queued or waiting for their map (limit "
            f"{settings.max_queued_jobs}); {len(specs)} more do not fit: retry later"
        )
    usage.charge_maps(conn, settings, [(s.tenant, s.map) for s in specs])


def enter(
    conn: Redis, settings: Settings, specs: list[MissionSpec], batch_id: str = ""
) -> list[Submitted]:
    """File the missions of ``specs`` (room made: :func:`reserve`), each joining the batch
    ``batch_id`` if given (filed first, by :mod:`services.core.batches`, so its counts move
    with each mission's end), and enqueue or park the new ones and the stranded old ones."""
    by_id: dict[str, MissionSpec] = {}
    for spec in specs:
        by_id.setdefault(spec.mission_id, spec)
    order = list(by_id)
    created = file_records(conn, settings, [by_id[mid] for mid in order], now(), batch_id)
    new = [mid for mid, c in zip(order, created, strict=True) if c]
    old = [mid for mid, c in zip(order, created, strict=True) if not c]
    heal = _stranded(conn, old)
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
    conn: Redis,
    settings: Settings,
    specs: list[MissionSpec],
    created_at: float,
    batch_id: str = "",
) -> list[bool]:
    """File each mission's record with its index entries, atomically per mission (each one
    joining batch ``batch_id`` if given: :func:`services.core.records.file_many`); whether
    each was new. (Enqueueing is the next step: see :func:`enter`.)"""
    filings = [
        records.Filing(
            keys.mission_record(spec.mission_id),
            {
                "request": spec.request_json,
                "map_id": spec.map.map_id,
                "map_spec": spec.map.to_json(),
                tenants.FIELD: spec.tenant,
            },
            index(spec.mission_id),
        )
        for spec in specs
    ]
    return records.file_many(
        conn, filings, settings.record_ttl_s, created_at=created_at, batch=batch_id
    )


def _pending(conn: Redis, map_ids: set[str]) -> int:
    """Plan jobs queued, plus missions parked on any of ``map_ids`` (a queue too)."""
    with conn.pipeline(transaction=False) as pipe:
        pipe.llen(jobs.queue(conn, keys.QUEUE_PLANS).key)
        for map_id in sorted(map_ids):
            pipe.scard(keys.map_waiting(map_id))
        return sum(int(n) for n in pipe.execute())


def _stranded(conn: Redis, mission_ids: list[str]) -> list[str]:
    """Of existing missions, those whose submitter died before enqueueing them."""
    found = records.stranded_among(conn, [keys.mission_record(m) for m in mission_ids])
    return [records.job_id_of(r) for r in found]


def heal_stranded(conn: Redis, settings: Settings, limit: int = 10_000) -> list[str]:
    """Give a job to every queued mission that has none and waits for no map (its submitter
    died, or Redis went away, between filing it and enqueueing it); for the janitor.

    Returns the ids healed. Only missions older than :data:`records.HEAL_AFTER_S` qualify, so a
    submission still in flight on another API process is never doubled.
    """
    tenant_names = sorted(t.decode() for t in conn.smembers(keys.TENANTS))  # type: ignore[union-attr]
    old: list[str] = []
    for tenant in tenant_names:
        ids: list[bytes] = conn.zrange(keys.missions_by_status(tenant, QUEUED), 0, limit - 1)  # type: ignore[assignment]
        old += [m.decode() for m in ids]
    heal = _stranded(conn, old)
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
    by_ready: dict[str, list[str]] = defaultdict(list)
    for mid in ready:
        if mid not in healed:
            by_ready[by_id[mid].map.map_id].append(mid)
    enqueue_plans(conn, settings, by_ready)
    q = jobs.queue(conn, keys.QUEUE_PLANS)
    for mid in ready:
        if mid in healed:  # one job each, unique: two janitors healing at once enqueue one
            ((name, args, job_id, opts),) = plan_jobs(settings, by_id[mid].map.map_id, [mid])
            records.name_job(conn, [keys.mission_record(mid)], None)
            jobs.enqueue_unique(q, name, args, job_id, opts)


def _park(conn: Redis, parked: dict[str, list[str]], ttl_s: int) -> list[str]:
    """Park the missions on their maps' builds (:func:`services.core.records.park`); returns
    those whose map finished meanwhile and that this call claimed back (so it, not the
    mapper, enqueues them). A mission no longer queued (a run took it: it was never stranded)
    is left as it is."""
    with conn.pipeline(transaction=False) as pipe:
        for map_id, mids in parked.items():
            for mid in mids:
                record = keys.mission_record(mid)
                records.park(pipe, record, keys.map_waiting(map_id), mid, WAITING_STAGE, ttl_s)
        answers = iter(pipe.execute())
    waiting: dict[str, list[str]] = {}
    for map_id, mids in parked.items():
        waiting[map_id] = [mid for mid in mids if next(answers)]
    claimed: list[str] = []
    for map_id, mids in waiting.items():
        # read the status only after joining the set: the mapper sets FINISHED before it
        # drains the set, so either it sees our members or we see FINISHED (or both)
        if mids and maps.is_ready(conn, map_id):
            with conn.pipeline(transaction=False) as pipe:
                for mid in mids:
                    pipe.srem(keys.map_waiting(map_id), mid)
                removed = pipe.execute()
            claimed += [mid for mid, r in zip(mids, removed, strict=True) if r]
    return claimed


def drain_waiting(conn: Redis, settings: Settings, map_id: str) -> None:
    """Enqueue every mission waiting for ``map_id`` (once the map is stored), in chunks."""
    while True:
        popped: list[bytes] | None = conn.spop(keys.map_waiting(map_id), 1000)  # type: ignore[assignment]
        mids = sorted(m.decode() for m in popped or [])
        if not mids:
            return
        enqueue_plans(conn, settings, {map_id: mids})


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
    with conn.pipeline(transaction=True) as pipe:
        for mid in mission_ids:
            records.fail(pipe, keys.mission_record(mid), reason, index(mid))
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
