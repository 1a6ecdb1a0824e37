"""The one record state machine as missions and batches use it, on a real redis-server with no
workers (whatever is enqueued stays queued): filing through the one filing script, parking on
a map's build as a move of a queued record only, and the one rule of a stranded record."""

from __future__ import annotations

import time

import pytest
from redis import Redis

from services.core import batches, jobs, keys, missions, records, tenants
from services.core.missions import MissionSpec
from services.core.settings import Settings
from services.core.sources import MapSpec
from services.core.status import FINISHED, QUEUED

TENANT = "rec-tenant"
MAP = MapSpec(
    "osm-extracts",
    "records.osm.pbf",
    "sha256:" + "5" * 64,
    (60.1665, 24.9365, 60.1715, 24.9455),
    2.0,
    {"safe": 5.0, "neutral": 20.0, "danger": 100.0, "nodata": 100.0},
)


def _settings(conn: Redis, **kw: object) -> Settings:
    url = conn.connection_pool.connection_kwargs
    return Settings(redis_url=f"redis://{url['host']}:{url['port']}/0", **kw)  # type: ignore[arg-type]


def _spec(i: int) -> MissionSpec:
    return MissionSpec((60.168, 24.938), (60.1702, 24.944 - i * 1e-4), 50.0, 8.0, MAP, TENANT)


def _run(conn: Redis, mission_id: str, status: str = FINISHED) -> None:
    """A plan job's run of the mission, start to end, through the state machine."""
    record = keys.mission_record(mission_id)
    run = records.start(conn, record, index=missions.index(mission_id))
    assert run is not None
    fields = {"error": "planner said no"} if status != FINISHED else {}
    ended = records.end(conn, record, run.token, status, fields, 0, missions.index(mission_id))  # type: ignore[arg-type]
    assert ended


def test_a_mission_is_filed_once_with_its_index_entries_in_one_script(quiet_redis: Redis) -> None:
    conn, settings = quiet_redis, _settings(quiet_redis)
    spec = _spec(0)
    mid = spec.mission_id
    assert missions.file_records(conn, settings, [spec, spec], time.time()) == [True, False]
    assert missions.file_records(conn, settings, [spec], time.time()) == [False]
    record = keys.mission_record(mid)
    raw = conn.hgetall(record)
    assert raw[b"status"] == b"queued" and raw[b"stage"] == b"queued", raw
    assert raw[b"tenant"] == TENANT.encode() and raw[b"map_id"] == MAP.map_id.encode()
    assert raw[b"seq"] == b"1", "numbered once"
    assert 0 < conn.ttl(record) <= settings.record_ttl_s
    assert conn.zscore(keys.missions_of(TENANT), mid) == 1.0
    assert conn.zscore(keys.missions_by_status(TENANT, QUEUED), mid) == 1.0
    assert conn.sismember(keys.TENANTS, TENANT)
    assert conn.zscore(keys.LIVE, record) is not None, "the janitor watches it"
    # its later moves keep the index: listed as finished only
    _run(conn, mid)
    assert conn.zscore(keys.missions_by_status(TENANT, QUEUED), mid) is None
    assert conn.zscore(keys.missions_by_status(TENANT, FINISHED), mid) == 1.0


def test_a_batch_filed_again_after_a_crash_mid_filing_counts_each_mission_once(
    quiet_redis: Redis,
) -> None:
    conn, settings = quiet_redis, _settings(quiet_redis)
    specs = [_spec(i) for i in range(6)]
    ids = [s.mission_id for s in specs]
    missions.submit(conn, settings, specs[:1])
    _run(conn, ids[0])  # one mission ended before the batch
    # a submitter died after filing the batch and 4 of its missions (batches.submit's steps)
    batch_id = tenants.scoped_id("bat", TENANT, ids)
    missions.reserve(conn, settings, specs)
    assert batches.file(conn, settings, batch_id, TENANT, ids)
    filed = missions.file_records(conn, settings, specs[:4], time.time(), batch_id)
    assert filed == [False, True, True, True], "the ended one joined it, counted at once"
    _run(conn, ids[1])  # one of them ends meanwhile
    again = batches.submit(conn, settings, TENANT, specs)
    assert again.batch_id == batch_id and again.mission_ids == ids and again.created == 2
    assert batches.submit(conn, settings, TENANT, specs).created == 0
    for mid in ids:
        joined = conn.hget(keys.mission_record(mid), "batches")
        assert joined is not None and joined.decode().split(",").count(batch_id) == 1
    state = batches.read(conn, batch_id, TENANT)
    assert state is not None and state.total == 6
    assert state.counts == {"queued": 4, "running": 0, "finished": 2, "failed": 0}, state
    for mid in ids[2:5]:
        _run(conn, mid)
    _run(conn, ids[5], "failed")
    state = batches.read(conn, batch_id, TENANT)
    assert state is not None and state.status == FINISHED
    assert state.counts == {"queued": 0, "running": 0, "finished": 5, "failed": 1}, state
    page, cursor = batches.missions_page(conn, batch_id, TENANT, 4, 4)
    assert [v.mission_id for v in page] == ids[4:] and cursor is None
    assert batches.missions_page(conn, batch_id, "someone-else", 0, 4)[0] == []


def test_a_batch_refused_for_back_pressure_files_nothing(quiet_redis: Redis) -> None:
    conn, settings = quiet_redis, _settings(quiet_redis, max_queued_jobs=3)
    specs = [_spec(i) for i in range(4)]
    with pytest.raises(missions.QueueFullError):
        batches.submit(conn, settings, TENANT, specs)
    assert not conn.keys(keys.batch_record("*")), "no batch record"
    assert not any(conn.exists(keys.mission_record(s.mission_id)) for s in specs)


def test_parking_moves_a_queued_record_only_and_never_writes_a_later_state(
    quiet_redis: Redis,
) -> None:
    conn, settings = quiet_redis, _settings(quiet_redis)
    waiting = keys.map_waiting(MAP.map_id)
    # a new mission of an unbuilt map is parked on the map's build
    (sub,) = missions.submit(conn, settings, [_spec(0)])
    record = keys.mission_record(sub.mission_id)
    assert conn.hget(record, "stage") == missions.WAITING_STAGE.encode()
    assert conn.sismember(waiting, sub.mission_id)
    # a run took it (the mapper drained it): parking again is refused, its stage stands
    conn.srem(waiting, sub.mission_id)
    run = records.start(conn, record, "planning", missions.index(sub.mission_id))
    assert run is not None
    stage = missions.WAITING_STAGE
    assert records.park(conn, record, waiting, sub.mission_id, stage, 60) == 0
    assert conn.hget(record, "stage") == b"planning"
    assert not conn.sismember(waiting, sub.mission_id), "not waiting: it would be run twice"
    records.end(conn, record, run.token, FINISHED, {}, 0, missions.index(sub.mission_id))
    assert records.park(conn, record, waiting, sub.mission_id, stage, 60) == 0
    assert conn.hmget(record, ["status", "stage"]) == [b"finished", b"done"], "terminal"
    # an expired record is not brought back as a stub hash
    gone = keys.mission_record("msn-" + "0" * 32)
    assert records.park(conn, gone, waiting, "msn-" + "0" * 32, stage, 60) == 0
    assert not conn.exists(gone)


def test_a_record_is_stranded_only_when_nothing_will_run_it(quiet_redis: Redis) -> None:
    conn, settings = quiet_redis, _settings(quiet_redis)
    past = time.time() - records.HEAL_AFTER_S - 5
    old, young, parked, enqueued = (_spec(i) for i in range(4))
    assert missions.file_records(conn, settings, [old, parked, enqueued], past) == [True] * 3
    assert missions.file_records(conn, settings, [young], time.time()) == [True]
    rec = {s.mission_id: keys.mission_record(s.mission_id) for s in (old, young, parked, enqueued)}
    waiting = keys.map_waiting(MAP.map_id)
    assert records.park(conn, rec[parked.mission_id], waiting, parked.mission_id, "w", 60)
    ((name, args, job_id, opts),) = missions.plan_jobs(settings, MAP.map_id, [enqueued.mission_id])
    jobs.enqueue_unique(jobs.queue(conn, keys.QUEUE_PLANS), name, args, job_id, opts)
    assert records.stranded_among(conn, list(rec.values())) == [rec[old.mission_id]]
    assert records.stranded(conn, rec[old.mission_id])
    # a parked mission whose drainer died between SPOP and enqueueing is stranded too
    conn.srem(waiting, parked.mission_id)
    assert records.stranded(conn, rec[parked.mission_id])
    # and a running one never is
    assert records.start(conn, rec[old.mission_id]) is not None
    assert not records.stranded(conn, rec[old.mission_id])
    # the janitor heals what is stranded: a job each, parked again on the unbuilt map
    healed = missions.heal_stranded(conn, settings)
    assert healed == [parked.mission_id]
    assert conn.sismember(waiting, parked.mission_id)
    assert not records.stranded(conn, rec[parked.mission_id])


def test_naming_a_job_never_brings_back_an_expired_or_ended_record(quiet_redis: Redis) -> None:
    conn, settings = quiet_redis, _settings(quiet_redis)
    live, ended, expired = (_spec(i) for i in range(3))
    assert missions.file_records(conn, settings, [live, ended, expired], time.time()) == [True] * 3
    _run(conn, ended.mission_id)
    conn.delete(keys.mission_record(expired.mission_id))  # its TTL ran out meanwhile
    ids = [live.mission_id, ended.mission_id, expired.mission_id]
    missions.enqueue_plans(conn, settings, {MAP.map_id: ids})
    ((_, _, chunk_id, _),) = missions.plan_jobs(settings, MAP.map_id, ids)
    assert conn.hget(keys.mission_record(live.mission_id), "job") == chunk_id.encode()
    assert not conn.exists(keys.mission_record(expired.mission_id)), "no stub hash"
    assert conn.hget(keys.mission_record(ended.mission_id), "job") is None, "terminal: untouched"
    # planned alone again (a retry), the live one runs under its own id
    missions.enqueue_plans(conn, settings, {MAP.map_id: [live.mission_id, expired.mission_id]})
    missions.enqueue_plans(conn, settings, {MAP.map_id: [live.mission_id]})
    assert conn.hget(keys.mission_record(live.mission_id), "job") is None
    assert not conn.exists(keys.mission_record(expired.mission_id)), "no stub hash"


def test_a_mission_parked_by_older_code_without_waits_on_is_waited_for(
    quiet_redis: Redis,
) -> None:
    conn, settings = quiet_redis, _settings(quiet_redis)
    spec = _spec(0)
    past = time.time() - records.HEAL_AFTER_S - 5
    assert missions.file_records(conn, settings, [spec], past) == [True]
    record, waiting = keys.mission_record(spec.mission_id), keys.map_waiting(MAP.map_id)
    # parked as the code before records.park did: its stage, and a plain SADD to its map's set
    conn.hset(record, "stage", missions.WAITING_STAGE)
    conn.sadd(waiting, spec.mission_id)
    assert conn.hget(record, "waits_on") is None
    assert not records.stranded(conn, record), "the map's build will drain it"
    assert missions.heal_stranded(conn, settings) == []
    assert conn.llen(jobs.queue(conn, keys.QUEUE_PLANS).key) == 0, "not planned twice"
    # its drainer died between SPOP and enqueueing: stranded, and healed once
    conn.srem(waiting, spec.mission_id)
    assert records.stranded(conn, record)
    assert missions.heal_stranded(conn, settings) == [spec.mission_id]
    assert conn.sismember(waiting, spec.mission_id), "parked again on the unbuilt map"
    assert conn.hget(record, "waits_on") == waiting.encode()


def test_a_runs_note_is_written_only_while_it_holds_the_record(quiet_redis: Redis) -> None:
    """An upload marks ``attempted`` before it sends (services/worker/uploads.py): a run that
    was fenced off, or whose record ended or expired, writes nothing and must not send."""
    conn = quiet_redis
    record = keys.upload_record("upl-" + "1" * 32)
    assert records.file(conn, record, {tenants.FIELD: TENANT}, 600)
    first = records.start(conn, record)
    assert first is not None
    assert records.note(conn, record, first.token, {"attempted": "1"})
    assert conn.hget(record, "attempted") == b"1"
    retry = records.start(conn, record)  # a retry took over: the first run is fenced off
    assert retry is not None
    conn.hdel(record, "attempted")
    assert not records.note(conn, record, first.token, {"attempted": "1"})
    assert conn.hget(record, "attempted") is None
    assert records.end(conn, record, retry.token, FINISHED, {})
    assert not records.note(conn, record, retry.token, {"attempted": "1"}), "ended"
    conn.delete(record)  # expired
    assert not records.note(conn, record, retry.token, {"attempted": "1"})
    assert not conn.exists(record), "no stub hash"


def test_a_missions_request_text_and_id_are_those_of_its_canonical_request() -> None:
    """The record's ``request`` and the id are spliced from cached parts (the map's key once
    per spec): the same text as the canonical JSON of the whole request, so ids do not move."""
    rules = {"zones": [], "risk": "classes", "uas": {"dimension_m": 1.0}, "max_igrc": None}
    specs = [
        _spec(3),
        MissionSpec((60.1, 24.9), (-60.25, -0.5), 1e-3, 19.5, MAP, TENANT, rules),
        MissionSpec((0.0, 1e-7), (89.9999999, 179.0), 120.0, 8.0, MAP, "t\u00e9nant", rules),
    ]
    for spec in specs:
        assert spec.request_json == keys.canonical_json(spec.request())
        assert spec.mission_id == tenants.scoped_id("msn", spec.tenant, spec.request())
    assert MAP.map_id == keys.content_id("map", MAP.key())


def test_a_batch_larger_than_a_filing_script_is_filed_whole(quiet_redis: Redis) -> None:
    """More missions than one filing script takes (records.FILE_GROUP): every one filed once,
    numbered once, listed, and counted in its batch, before submit returns."""
    conn, settings = quiet_redis, _settings(quiet_redis)
    n = 2 * records.FILE_GROUP + 7
    specs = [_spec(1000 + i) for i in range(n)]
    seq0 = int(conn.get(keys.MISSION_SEQ) or 0)
    done = batches.submit(conn, settings, TENANT, specs)
    assert done.created == n and len(done.mission_ids) == n
    with conn.pipeline() as pipe:
        for mid in done.mission_ids:
            pipe.hmget(keys.mission_record(mid), ["status", "seq", "batches", "request"])
        rows = pipe.execute()
    assert all(st == b"queued" and b == done.batch_id.encode() for st, _, b, _ in rows)
    assert sorted(int(s) for _, s, _, _ in rows) == list(range(seq0 + 1, seq0 + n + 1))
    assert [r[3].decode() for r in rows] == [s.request_json for s in specs]
    listed = conn.zmscore(keys.missions_of(TENANT), done.mission_ids)
    assert None not in listed
    state = batches.read(conn, done.batch_id, TENANT)
    assert state is not None and state.total == n and state.counts["queued"] == n
    again = batches.submit(conn, settings, TENANT, specs)
    assert again.batch_id == done.batch_id and again.created == 0
    assert int(conn.get(keys.MISSION_SEQ) or 0) == seq0 + n, "nothing filed twice"
