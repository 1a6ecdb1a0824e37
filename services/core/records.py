"""The record state machine: one for every kind (map, mission, replay, check, upload).

A record is a Redis hash ``sr:<kind>:<id>`` (its id is also its RQ job's id). Its status
moves ``queued -> running -> finished | failed`` and nothing else:

- **file** creates it ``queued`` in one Lua script (whole or not at all; a crash never
  leaves a record without its tenant or TTL), with its index entries and its batch
  (:class:`Index`, ``batch``): of any number of identical filings, exactly one creates it;
- **park** keeps a queued record queued while it waits on a set (a mission on its map's
  build), its stage and its membership written in one step; refused once a run has taken
  the record (queued is the state before any run token), so it never touches a later state;
- **name_job** notes which job runs a live record (a chunk of missions runs under the
  chunk's id), and never touches an expired or ended one;
- **start** (a job's run begins) moves ``queued | running -> running`` and hands the run a
  fresh *token*; a later run of the same job (a retry, a re-delivery after its worker died)
  takes over with a new token, which fences the earlier run off;
- **note**: the run holding the token writes its own bookkeeping before it acts (an
  upload's ``attempted``); refused once it is fenced off, so a fenced-off run does not act;
- **end** moves ``running -> finished | failed`` only for the run holding the current token
  (compare-and-set): a work horse whose parent died and that outlived the janitor's verdict
  or a retry's takeover has its late write refused;
- **fail** moves any live record to ``failed`` without a token: the verdicts of the janitor
  and of RQ's failure callbacks (the run is gone), and of a map that failed;
- terminal states are never overwritten (a failed check or ended upload is *filed again*,
  as a new record under the same id, not moved).

A finished record may also carry a **side** product built later by a job of its own (a
map's landmark table): its state is the field ``<side>`` (``queued -> building -> ready |
absent``), moved only by :func:`side_queue`, :func:`side_start`, :func:`side_end` and
:func:`side_fail`, each one script that touches a *finished* record only -- a side job for a
record that expired (or failed, or was filed again) writes nothing and never brings it back
as a stub hash. ``ready`` is final (built once however many ask); a side run's token
(``<side>_token``) fences off an earlier run of it, as a record's token does.

Every transition is one script (one round trip), with the per-status indexes of the record
(missions), the ``sr:live`` set (the live records the janitor watches) and the counts of the
batches a mission belongs to (:data:`BATCH_COUNT`) updated in the same step. Reads are
pure: :func:`view` never writes; the janitor (:mod:`services.core.janitor`) is the only
healer.

A queued record that nothing will run -- no job, waiting on no set, older than
:data:`HEAL_AFTER_S` -- is *stranded* (:func:`stranded`): its submitter died between filing it
and enqueueing its job; resubmitting it, or the janitor, gives it one.

For other modules (and the throughput runner): :func:`file`, :func:`file_many`,
:func:`park`, :func:`name_job`, :func:`start`, :func:`note`, :func:`end`, :func:`fail`,
the side moves (:func:`side_queue`, :func:`side_start`, :func:`side_end`,
:func:`side_fail`), :func:`view`, :func:`live_state`, :func:`stranded` and :class:`Index`.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from redis import Redis
from redis.client import Pipeline

from services.core import jobs, keys, metrics, tenants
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

HEAL_AFTER_S = 30.0
"""A record left queued with no job (its submitter died between filing and enqueueing) gets
its job from the janitor, or the next identical submission, once it is this old [s]."""


@dataclass(frozen=True)
class Index:
    """Per-status sorted sets a record is listed in (its tenant's missions): ``member`` is the
    record's id there, and the set of status ``s`` is ``prefix`` with ``{tenant}`` replaced by
    the record's own tenant, then ``s`` appended -- so a transition needs no read first.

    Filing also uses the rest: the record gets the next number of counter ``seq`` (its field
    ``seq``, its score in every set of the index), and is listed in ``listing`` (``{tenant}``
    filled in likewise) whatever its status; its tenant joins the set ``tenants``."""

    member: str
    prefix: str
    listing: str = ""
    seq: str = ""
    tenants: str = ""


def job_id_of(record: str) -> str:
    """``sr:<kind>:<id>`` -> ``<id>``, the id of the record's job."""
    return record.split(":", 2)[2]


# What a mission's moves do to the batches it belongs to (its ``batches`` field, ids comma-
# separated): a batch runs from its first mission's start, counts its missions running (started
# once, not ended), finished and failed, and ends when every mission has ended -- ``finished``,
# or ``failed`` when none finished. Batch records (``sr:batch:<id>``, services.core.batches)
# are named here from the ids, not passed as KEYS: one Redis, never a cluster. Also used when
# a mission that had ended already joins a batch (services.core.missions).
BATCH_COUNT = """
local function batch_now()
  local t = redis.call('TIME')
  return string.format('%.3f', tonumber(t[1]) + tonumber(t[2]) / 1e6)
end
local function batch_start(batch)
  local b = '$BATCH' .. batch
  local st = redis.call('HGET', b, 'status')
  if st ~= 'queued' and st ~= 'running' then return end
  redis.call('HINCRBY', b, 'running', 1)
  if st == 'queued' then redis.call('HSET', b, 'status', 'running', 'started_at', batch_now()) end
end
local function count_end(batch, status, had_started)
  local b = '$BATCH' .. batch
  local st = redis.call('HGET', b, 'status')
  if st ~= 'queued' and st ~= 'running' then return end
  redis.call('HINCRBY', b, status, 1)
  if had_started then redis.call('HINCRBY', b, 'running', -1) end
  local fin = tonumber(redis.call('HGET', b, 'finished') or 0)
  local fai = tonumber(redis.call('HGET', b, 'failed') or 0)
  if fin + fai >= tonumber(redis.call('HGET', b, 'total') or 0) then
    local final = 'finished'
    if fin == 0 then final = 'failed' end
    redis.call('HSET', b, 'status', final, 'finished_at', batch_now())
  elseif st == 'queued' then
    redis.call('HSET', b, 'status', 'running', 'started_at', batch_now())
  end
end
""".replace("$BATCH", keys.batch_record(""))

ENDED_TTL_S = 60
"""How long the signal of a record's end (:func:`services.core.keys.record_ended`) stays: a
waiter reads the state, then blocks on the signal, so it needs to outlive that gap only."""

# The transition script. KEYS: record, live set, metric counters, the record's end signal.
# ARGV: mode (start | end |
# fail), token, new status, ttl (0: keep), index member ('' none), index key prefix (the
# record's ``{tenant}`` filled in, then the status appended), counter to increment ('' none),
# field/value pairs. Returns 0 when the transition was refused; 1 when it happened, and for
# ``start`` the record's fields (so a run starts in one round trip).
_MOVE = (
    BATCH_COUNT
    + """
local st = redis.call('HGET', KEYS[1], 'status')
if not st or st == 'finished' or st == 'failed' then return 0 end
local mode = ARGV[1]
if mode == 'end' and redis.call('HGET', KEYS[1], 'token') ~= ARGV[2] then return 0 end
if mode == 'start' then
  redis.call('HSET', KEYS[1], 'token', ARGV[2])
  redis.call('HINCRBY', KEYS[1], 'runs', 1)
end
local new = ARGV[3]
redis.call('HSET', KEYS[1], 'status', new)
for i = 8, #ARGV, 2 do redis.call('HSET', KEYS[1], ARGV[i], ARGV[i + 1]) end
if tonumber(ARGV[4]) > 0 then redis.call('EXPIRE', KEYS[1], ARGV[4]) end
local batches = redis.call('HGET', KEYS[1], 'batches')
if batches then
  local runs = tonumber(redis.call('HGET', KEYS[1], 'runs') or 0)
  for b in string.gmatch(batches, '[^,]+') do
    if new == 'finished' or new == 'failed' then count_end(b, new, runs > 0)
    elseif mode == 'start' and runs == 1 then batch_start(b) end
  end
end
if new == 'finished' or new == 'failed' then
  redis.call('ZREM', KEYS[2], KEYS[1])
  redis.call('DEL', KEYS[4])
  redis.call('RPUSH', KEYS[4], new)
  redis.call('EXPIRE', KEYS[4], $ENDED_TTL)
end
if ARGV[7] ~= '' then redis.call('HINCRBY', KEYS[3], ARGV[7], 1) end
if ARGV[5] ~= '' then
  local tenant = redis.call('HGET', KEYS[1], 'tenant') or ''
  local prefix = string.gsub(ARGV[6], '{tenant}', function() return tenant end)
  local seq = redis.call('HGET', KEYS[1], 'seq') or 0
  for _, s in ipairs({'queued', 'running', 'finished', 'failed'}) do
    redis.call('ZREM', prefix .. s, ARGV[5])
  end
  redis.call('ZADD', prefix .. new, seq, ARGV[5])
end
if mode == 'start' then return redis.call('HGETALL', KEYS[1]) end
return 1
"""
).replace("$ENDED_TTL", str(ENDED_TTL_S))

# Filing a record: ``file_record(K, A)``. K: record, live set ('' not watched), the index's
# counter and tenants set ('' none). A: ttl (0: none), created_at, statuses to file again over
# (comma-separated), batch ('' none), index member ('' none), index per-status prefix, index
# listing ('' none), field/value pairs. Returns 1 when this call filed the record. Filed
# again, a record keeps its ``runs`` (every run under its id). A record that exists (and is
# not filed again) joins ``batch`` once -- an ended one counted in it at once, a started one
# as running -- so a batch filed again after a crash mid-filing completes its count, never
# counting one twice.
_FILE_RECORD = (
    BATCH_COUNT
    + """
local function file_record(K, A)
  local st = redis.call('HGET', K[1], 'status')
  local batch = A[4]
  local runs = false
  if st then
    local again = false
    for s in string.gmatch(A[3], '[^,]+') do if s == st then again = true end end
    if not again then
      if batch == '' then return 0 end
      local bs = redis.call('HGET', K[1], 'batches')
      if bs then
        for b in string.gmatch(bs, '[^,]+') do if b == batch then return 0 end end
        bs = bs .. ',' .. batch
      else bs = batch end
      redis.call('HSET', K[1], 'batches', bs)
      local started = tonumber(redis.call('HGET', K[1], 'runs') or 0) > 0
      if st == 'finished' or st == 'failed' then count_end(batch, st, false)
      elseif started then batch_start(batch) end
      return 0
    end
    runs = redis.call('HGET', K[1], 'runs')
    redis.call('DEL', K[1])
  end
  redis.call('HSET', K[1], 'status', 'queued', 'stage', 'queued', 'created_at', A[2])
  if runs then redis.call('HSET', K[1], 'runs', runs) end
  for i = 8, #A, 2 do redis.call('HSET', K[1], A[i], A[i + 1]) end
  if batch ~= '' then redis.call('HSET', K[1], 'batches', batch) end
  if tonumber(A[1]) > 0 then redis.call('EXPIRE', K[1], A[1]) end
  if K[2] ~= '' then redis.call('ZADD', K[2], A[2], K[1]) end
  if A[5] ~= '' then
    local tenant = redis.call('HGET', K[1], 'tenant') or ''
    local function named(p) return (string.gsub(p, '{tenant}', function() return tenant end)) end
    local seq = 0
    if K[3] ~= '' then
      seq = redis.call('INCR', K[3])
      redis.call('HSET', K[1], 'seq', seq)
    end
    redis.call('ZADD', named(A[6]) .. 'queued', seq, A[5])
    if A[7] ~= '' then redis.call('ZADD', named(A[7]), seq, A[5]) end
    if K[4] ~= '' then redis.call('SADD', K[4], tenant) end
  end
  return 1
end
"""
)

# One record: KEYS and ARGV as ``file_record``'s K and A.
_FILE = _FILE_RECORD + "return file_record(KEYS, ARGV)\n"

# Many records in one call: ARGV[1] is a JSON array of [K, A] pairs (strings only), each filed
# as ``file_record(K, A)`` (the same steps as one record, atomic together); returns one 0/1
# each. JSON, not KEYS/ARGV: a batch's thousands of missions pack as one argument, not tens
# of thousands (the client's packing was most of a batch's filing time).
_FILE_MANY = (
    _FILE_RECORD
    + """
local out = {}
for i, f in ipairs(cjson.decode(ARGV[1])) do out[i] = file_record(f[1], f[2]) end
return out
"""
)

FILE_GROUP = 500
"""Records filed per script call by :func:`file_many` (a call blocks Redis while it runs:
~10 commands per record)."""

# Parking. KEYS: record, the set it waits on. ARGV: its member there, stage, ttl of the set.
# Returns 1 when the record (still queued) now waits on the set.
_PARK = """
if redis.call('HGET', KEYS[1], 'status') ~= 'queued' then return 0 end
redis.call('HSET', KEYS[1], 'stage', ARGV[2], 'waits_on', KEYS[2])
redis.call('SADD', KEYS[2], ARGV[1])
redis.call('EXPIRE', KEYS[2], ARGV[3])
return 1
"""


# Naming the job that runs records (a chunk of missions runs under the chunk's id). KEYS: the
# records. ARGV: the job's id ('': each record's own, the field removed). Returns how many
# were live: an expired one is not brought back as a stub hash (no tenant, no TTL), an ended
# one keeps the job it ended under.
_NAME_JOB = """
local n = 0
for _, k in ipairs(KEYS) do
  local st = redis.call('HGET', k, 'status')
  if st and st ~= 'finished' and st ~= 'failed' then
    if ARGV[1] == '' then redis.call('HDEL', k, 'job')
    else redis.call('HSET', k, 'job', ARGV[1]) end
    n = n + 1
  end
end
return n
"""


# A run's own bookkeeping, before it acts (an upload marks that bytes may reach the vehicle).
# KEYS: record. ARGV: token, field/value pairs. Returns 1 when the run holding the token wrote
# them; 0 (nothing written) when it was fenced off, the record ended or expired.
_NOTE = """
if redis.call('HGET', KEYS[1], 'status') ~= 'running' then return 0 end
if redis.call('HGET', KEYS[1], 'token') ~= ARGV[1] then return 0 end
for i = 2, #ARGV, 2 do redis.call('HSET', KEYS[1], ARGV[i], ARGV[i + 1]) end
return 1
"""


# A side product of a finished record (see the module's docstring). KEYS: record. ARGV: mode
# (queue | start | end | fail), side (the state's field name), token, field/value pairs.
# Returns 1 when the move happened; 0 (nothing written) when the record is not finished
# (expired, failed, filed again), its side is ready already, or -- end -- the run holding the
# token is not the side's current one; queue also refuses a side that is building (its job
# runs) and leaves a queued one queued (1: its job may be enqueued again, by its unique id).
_SIDE = """
if redis.call('HGET', KEYS[1], 'status') ~= 'finished' then return 0 end
local side = ARGV[2]
local st = redis.call('HGET', KEYS[1], side)
if st == 'ready' then return 0 end
local mode = ARGV[1]
local new
if mode == 'queue' then
  if st == 'building' then return 0 end
  new = 'queued'
elseif mode == 'start' then
  redis.call('HSET', KEYS[1], side .. '_token', ARGV[3])
  new = 'building'
elseif mode == 'end' then
  if st ~= 'building' or redis.call('HGET', KEYS[1], side .. '_token') ~= ARGV[3] then
    return 0
  end
  new = 'ready'
else
  new = 'absent'
end
redis.call('HSET', KEYS[1], side, new)
for i = 4, #ARGV, 2 do redis.call('HSET', KEYS[1], ARGV[i], ARGV[i + 1]) end
return 1
"""


def _flat(fields: dict[str, Any]) -> list[Any]:
    out: list[Any] = []
    for k, v in fields.items():
        out += [k, v]
    return out


@dataclass(frozen=True)
class Filing:
    """A record to file: its key, its fields and where it is listed (None: nowhere)."""

    record: str
    fields: dict[str, Any]
    index: Index | None = None


def _filing_call(
    filing: Filing, ttl_s: int, created_at: float, again: str, batch: str, watched: bool
) -> tuple[list[str], list[Any]]:
    ix = filing.index
    live = keys.LIVE if watched else ""
    keys_ = [filing.record, live, ix.seq if ix else "", ix.tenants if ix else ""]
    member, prefix, listing = (ix.member, ix.prefix, ix.listing) if ix else ("", "", "")
    args = [ttl_s, created_at, again, batch, member, prefix, listing, *_flat(filing.fields)]
    return keys_, args


def file(
    conn: Redis,
    record: str,
    fields: dict[str, Any],
    ttl_s: int,
    *,
    again_when: frozenset[str] = frozenset(),
    watched: bool = True,
    index: Index | None = None,
) -> bool:
    """Create ``record`` queued with ``fields`` unless it exists; whether this call did.

    A record whose status is in ``again_when`` is filed afresh: a failed check (its map may
    be back), or any ended upload (asking again means doing again). A queued or running one
    is never duplicated. ``watched=False``: not in the janitor's ``sr:live`` (a batch: it has
    no job of its own, its missions' moves move it). ``index``: where it is listed.
    """
    again = ",".join(sorted(again_when))
    keys_, args = _filing_call(Filing(record, fields, index), ttl_s, now(), again, "", watched)
    return bool(conn.register_script(_FILE)(keys=keys_, args=args))


def _text(value: Any) -> str:
    """A script argument as text inside JSON, as redis-py would send it."""
    if isinstance(value, str):
        return value
    if isinstance(value, int | float) and not isinstance(value, bool):
        return repr(value)
    raise TypeError(f"a filed field is text or a number, not {type(value).__name__}")


def file_many(
    conn: Redis,
    filings: Sequence[Filing],
    ttl_s: int,
    *,
    created_at: float | None = None,
    batch: str = "",
    watched: bool = True,
) -> list[bool]:
    """:func:`file` for many records in one round trip (never filed again: missions), in
    script calls of :data:`FILE_GROUP` records (each filing atomic on its own, and each call's
    together). With ``batch``, every record joins that batch (filed with it, or joining it
    once if it exists: see :data:`_FILE_RECORD`). Whether each was filed by this call."""
    script = conn.register_script(_FILE_MANY)
    at = now() if created_at is None else created_at
    calls = [
        [[_text(v) for v in part] for part in _filing_call(f, ttl_s, at, "", batch, watched)]
        for f in filings
    ]
    with conn.pipeline(transaction=False) as pipe:
        for i in range(0, len(calls), FILE_GROUP):
            group = json.dumps(calls[i : i + FILE_GROUP], separators=(",", ":"))
            script(keys=[], args=[group], client=pipe)
        return [bool(c) for answers in pipe.execute() for c in answers]


def park(
    client: Redis | Pipeline, record: str, waiting: str, member: str, stage: str, ttl_s: int
) -> Any:
    """A queued record waits on set ``waiting`` (as ``member``), with ``stage`` to show: 1
    when it does; 0 when it is not queued any more (a run took it, it ended or expired), and
    then it is not added. Whoever removes it from the set (SREM/SPOP: one of them) gives it
    its job; until then it is not :func:`stranded`. On a pipeline, queued."""
    script = client.register_script(_PARK)
    return script(keys=[record, waiting], args=[member, stage, ttl_s], client=client)


def name_job(client: Redis | Pipeline, records_: Sequence[str], job_id: str | None) -> Any:
    """The live ``records_`` run under job ``job_id`` (a chunk's), or each under its own id
    (None); how many were live (an expired or ended one is left as it is). Read by
    :func:`job_of`. One script call; on a pipeline, queued."""
    script = client.register_script(_NAME_JOB)
    return script(keys=list(records_), args=[job_id or ""], client=client)


def _move(
    client: Redis | Pipeline,
    record: str,
    mode: str,
    token: str,
    status: Status,
    fields: dict[str, Any],
    ttl_s: int,
    index: Index | None,
    counter: str | None = None,
) -> Any:
    script = client.register_script(_MOVE) if isinstance(client, Redis) else None
    keys_ = [record, keys.LIVE, keys.METRIC_COUNTERS, keys.record_ended(record)]
    member, prefix = (index.member, index.prefix) if index else ("", "")
    args: list[Any] = [mode, token, status, ttl_s, member, prefix, counter or "", *_flat(fields)]
    if script is not None:
        return script(keys=keys_, args=args)
    return client.eval(_MOVE, len(keys_), *keys_, *args)


@dataclass(frozen=True)
class Run:
    """A job's run of a record: its token and the record's fields as it started."""

    token: str
    raw: dict[bytes, bytes]

    def field(self, name: str) -> str | None:
        return text(self.raw, name)


def start(
    conn: Redis, record: str, stage: str = "started", index: Index | None = None
) -> Run | None:
    """For a job: take the record over (queued or running -> running, a fresh token); None
    when there is nothing to do (expired, or ended: a re-delivered job whose run ended).
    One round trip: the script returns the record's fields as it started."""
    token = uuid.uuid4().hex
    moved = _move(
        conn, record, "start", token, RUNNING, {"stage": stage, "started_at": now()}, 0, index
    )
    if not moved:
        return None
    flat: list[bytes] = moved
    return Run(token, dict(zip(flat[::2], flat[1::2], strict=True)))


def note(conn: Redis, record: str, token: str, fields: dict[str, Any]) -> bool:
    """The run holding ``token`` writes ``fields`` on its running record, before it acts;
    false when it is fenced off (another run took over, a verdict came first) or the record
    expired: the run then must not act (nothing is written, no stub hash is made)."""
    script = conn.register_script(_NOTE)
    return bool(script(keys=[record], args=[token, *_flat(fields)]))


def end(
    client: Redis | Pipeline,
    record: str,
    token: str,
    status: Status,
    fields: dict[str, Any],
    ttl_s: int = 0,
    index: Index | None = None,
    counter: str | None = None,
) -> Any:
    """The run holding ``token`` ends the record (finished with its result fields, or failed
    with ``error``) and increments metric ``counter`` in the same step; false when it is
    fenced off (another run took over, or a verdict came first): the caller then writes
    nothing more. On a pipeline, queued (the answer comes with ``execute``)."""
    assert status in TERMINAL
    assert counter is None or counter in metrics.COUNTERS, counter
    base = {"stage": "done" if status == FINISHED else "failed", "finished_at": now()}
    if status == FINISHED:
        base["error"] = ""
    fields = {**base, **fields}
    return _move(client, record, "end", token, status, fields, ttl_s, index, counter)


def fail(
    client: Redis | Pipeline,
    record: str,
    reason: str,
    index: Index | None = None,
    fields: dict[str, Any] | None = None,
) -> Any:
    """Fail a live record whatever run holds it (a verdict: the janitor, RQ's failure
    callback, a failed map); 1 when it was live. On a pipeline, queued (the result comes
    with ``execute``)."""
    base = {"stage": "failed", "error": reason, "finished_at": now(), **(fields or {})}
    return _move(client, record, "fail", "", FAILED, base, 0, index)


# ---------------------------------------------------------------------------- side products

SideState = Literal["queued", "building", "ready", "absent"]
"""The states of a finished record's side product (its field ``<side>``)."""
SIDE_QUEUED: SideState = "queued"
SIDE_BUILDING: SideState = "building"
SIDE_READY: SideState = "ready"
SIDE_ABSENT: SideState = "absent"
_SIDE_STATES: dict[str, SideState] = {
    s: s for s in (SIDE_QUEUED, SIDE_BUILDING, SIDE_READY, SIDE_ABSENT)
}


def side_state(raw: dict[bytes, bytes], side: str) -> SideState:
    """The side's state in a finished record's hash ``raw``; a record filed before its kind
    had the side has no state field: ``ready`` when it names the side's blob, else
    ``absent``."""
    if found := _SIDE_STATES.get(text(raw, side) or ""):
        return found
    return SIDE_READY if text(raw, f"blob_{side}") else SIDE_ABSENT


def _side(
    conn: Redis, record: str, mode: str, side: str, token: str, fields: dict[str, Any]
) -> bool:
    script = conn.register_script(_SIDE)
    return bool(script(keys=[record], args=[mode, side, token, *_flat(fields)]))


def side_queue(conn: Redis, record: str, side: str) -> bool:
    """The finished ``record``'s ``side`` is to be built: true when it is ``queued`` now
    (the caller then enqueues its job under its one id: a job that exists is not enqueued
    twice); false when it is building or ready already, or the record is not finished."""
    return _side(conn, record, "queue", side, "", {})


def side_start(conn: Redis, record: str, side: str) -> str | None:
    """A side job's run begins (``building``, a fresh token, which fences off any earlier
    run of it); None when there is nothing to do: the record is not finished (expired,
    collected) or its side is ready already."""
    token = uuid.uuid4().hex
    return token if _side(conn, record, "start", side, token, {}) else None


def side_end(conn: Redis, record: str, side: str, token: str, fields: dict[str, Any]) -> bool:
    """The side run holding ``token`` attaches its result ``fields`` (``ready``); false
    (nothing written) when it was fenced off or the record is not finished any more."""
    return _side(conn, record, "end", side, token, fields)


def side_fail(conn: Redis, record: str, side: str, reason: str) -> bool:
    """The side product will not be built (``absent``, ``<side>_error`` says why), whatever
    run holds it; false when the record is not finished or its side is ready."""
    return _side(conn, record, "fail", side, "", {f"{side}_error": reason})


# ---------------------------------------------------------------------------- reading


def live_state(
    raw: dict[bytes, bytes], job: Any | None
) -> tuple[Status, str | None, float, str | None]:
    """``(status, stage, progress, error)`` of a record (``raw``, its hash as bytes) and,
    while it is live, the stage and progress its job reports. The status is the record's
    own: a job that failed behind its back is the janitor's to record, never a reader's."""
    status = as_status(text(raw, "status"))
    stage, error = text(raw, "stage"), text(raw, "error") or None
    progress = 1.0 if status in TERMINAL else 0.0
    if status not in TERMINAL and job is not None:
        job_status, job_stage, job_progress, _ = from_job(job)
        if job_status == RUNNING:
            stage, progress = job_stage or stage, job_progress
    if status == FINISHED:
        stage = "done"
    return status, stage, progress, error


@dataclass(frozen=True)
class RecordView:
    record_id: str
    status: Status
    stage: str | None
    progress: float
    error: str | None
    request: dict[str, Any]
    result: str | None
    """Digest of the result document (a blob), once finished."""
    created_at: float | None
    finished_at: float | None


def read(
    conn: Redis, records: Sequence[str], fields: Sequence[str], tenant: str | None
) -> list[tuple[dict[bytes, bytes], Any | None]]:
    """Each record's ``fields`` (empty when missing or another tenant's; ``tenant=None``:
    any) and, while live, its RQ job: two round trips however many records."""
    names = list(dict.fromkeys([*fields, "status", tenants.FIELD, "job"]))
    with conn.pipeline(transaction=False) as pipe:
        for r in records:
            pipe.hmget(r, names)
        rows = pipe.execute()
    raws = [
        {f.encode(): v for f, v in zip(names, row, strict=True) if v is not None} for row in rows
    ]
    if tenant is not None:
        raws = [r if tenants.visible(r, tenant) else {} for r in raws]
    job_ids = [job_of(rec, raw) for rec, raw in zip(records, raws, strict=True)]
    live = sorted(
        {
            job_id
            for job_id, raw in zip(job_ids, raws, strict=True)
            if raw and as_status(text(raw, "status")) not in TERMINAL
        }
    )
    by_id = dict(zip(live, jobs.fetch_many(conn, live), strict=True))
    return [(raw, by_id.get(job_id)) for job_id, raw in zip(job_ids, raws, strict=True)]


def job_of(record: str, raw: dict[bytes, bytes]) -> str:
    """The id of the job that runs a record: its ``job`` field (a chunk of missions), else
    the record's own id."""
    return text(raw, "job") or job_id_of(record)


_FIELDS = ("request", "stage", "error", "blob_result", "created_at", "finished_at")


def view(conn: Redis, record: str, tenant: str) -> RecordView | None:
    """A one-job record (check, upload) as its tenant sees it; None unless it exists and is
    ``tenant``'s."""
    ((raw, job),) = read(conn, [record], _FIELDS, tenant)
    if not raw:
        return None
    status, stage, progress, error = live_state(raw, job)
    return RecordView(
        record_id=job_id_of(record),
        status=status,
        stage=stage,
        progress=progress,
        error=error,
        request=json.loads(text(raw, "request") or "{}"),
        result=text(raw, "blob_result"),
        created_at=number(raw, "created_at"),
        finished_at=number(raw, "finished_at"),
    )


def stranded(conn: Redis, record: str) -> bool:
    """Whether a queued record is stranded (see :func:`stranded_among`)."""
    return bool(stranded_among(conn, [record]))


def stranded_among(conn: Redis, records: Sequence[str]) -> list[str]:
    """Of ``records``, the queued ones nothing will run: no job, waiting on no set (a parked
    record still in its set is waited for), and older than :data:`HEAL_AFTER_S`, so that
    their submitter must have died between filing them and enqueueing their job
    (resubmitting, or the janitor, enqueues it). Two round trips however many.

    A mission parked before records named their set (no ``waits_on``: it joined its map's
    waiting set with a plain SADD) is looked for in the set of its ``map_id``: still there, it
    is waited for, and healing it too would plan it twice."""
    if not records:
        return []
    with conn.pipeline(transaction=False) as pipe:
        for r in records:
            pipe.hmget(r, ["status", "created_at", "job", "waits_on", "map_id"])
        rows: list[list[bytes | None]] = pipe.execute()
    old: list[tuple[str, bytes | None, str | None]] = []  # record, job, set it may wait on
    for r, (status, created_at, job, waits_on, map_id) in zip(records, rows, strict=True):
        if status != QUEUED.encode() or now() - float(created_at or 0) < HEAL_AFTER_S:
            continue
        waits = waits_on.decode() if waits_on else None
        if waits is None and map_id:
            waits = keys.map_waiting(map_id.decode())
        old.append((r, job, waits))
    if not old:
        return []
    with conn.pipeline(transaction=False) as pipe:
        for r, job, _ in old:
            pipe.exists(jobs.AllowlistJob.key_for(job.decode() if job else job_id_of(r)))
        for r, _, waits in old:
            if waits:
                pipe.sismember(waits, job_id_of(r))
        answers = iter(pipe.execute())
    has_job = [bool(next(answers)) for _ in old]
    waited = [w is not None and bool(next(answers)) for _, _, w in old]
    return [r for (r, _, _), j, w in zip(old, has_job, waited, strict=True) if not j and not w]
