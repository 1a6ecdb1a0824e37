"""Quotas per tenant: what one tenant may have queued or building at once, and per day.

One mechanism for every kind of work (:data:`KINDS`: map builds, missions, replays, checks,
uploads): each tenant has a set of its *open* records per kind (a sorted set, scored by when
it was admitted). :func:`admit` adds the ids a request would open, atomically (one Lua
script, so concurrent requests cannot overshoot), or refuses all of them with
:class:`QuotaError` (429 with Retry-After). Nothing has to remember to release a slot: when
the set is full, members whose records have ended (finished, failed) or expired are dropped
first, and the request is tried again. Map builds also count per UTC day.

A map is charged to the tenant whose request starts its build; joining a build that runs, or
using a built map, costs nothing. The defaults suit one operator (a handful of builds at once,
~100 new maps a day); a burst of dozens of distinct maps from one key is refused while other
tenants' requests go on.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from redis import Redis

from services.core import keys, maps
from services.core.settings import Settings
from services.core.status import FINISHED, TERMINAL

FRESH_S = 60.0
"""An admitted id whose record does not exist yet (its request is still filing it) is kept
this long [s] before a prune counts it as gone."""

IN_FLIGHT_RETRY_S = 30
"""Retry-After when a tenant has too much open: the time a typical job takes to end."""


@dataclass(frozen=True)
class Kind:
    name: str
    record: Callable[[str], str]
    """The record key of an id (its hash holds ``status``)."""
    limit: Callable[[Settings], int]
    what: str
    """Plural noun for messages."""


KINDS: dict[str, Kind] = {
    k.name: k
    for k in (
        Kind("maps", keys.map_record, lambda s: s.quota_map_builds, "map builds"),
        Kind("missions", keys.mission_record, lambda s: s.quota_missions, "missions"),
        Kind("replays", keys.replay_record, lambda s: s.quota_replays, "replays"),
        Kind("checks", keys.check_record, lambda s: s.quota_checks, "checks"),
        Kind("uploads", keys.upload_record, lambda s: s.quota_uploads, "uploads"),
    )
}


class QuotaError(RuntimeError):
    """A tenant's quota is used up; ``retry_after_s`` says when to come back."""

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


def open_set(tenant: str, kind: str) -> str:
    """Sorted set: the tenant's open ids of ``kind`` -> when admitted."""
    return f"{keys.PREFIX}:t:{tenant}:quota:{kind}"


def day_counter(tenant: str, kind: str, day: int) -> str:
    """Counter: the ids of ``kind`` admitted for the tenant on UTC day ``day``."""
    return f"{keys.PREFIX}:t:{tenant}:quota:{kind}:day:{day}"


# KEYS: open set, day counter. ARGV: now, open limit, day limit (0: none), set TTL, ids...
# -> {0, added} admitted; {1, open} over the open limit; {2, today} over the day limit.
_ADMIT = """
local new = 0
for i = 5, #ARGV do
  if not redis.call('ZSCORE', KEYS[1], ARGV[i]) then new = new + 1 end
end
if new == 0 then return {0, 0} end
local open = redis.call('ZCARD', KEYS[1])
if open + new > tonumber(ARGV[2]) then return {1, open} end
local day_limit = tonumber(ARGV[3])
if day_limit > 0 then
  local today = tonumber(redis.call('GET', KEYS[2]) or '0')
  if today + new > day_limit then return {2, today} end
  redis.call('INCRBY', KEYS[2], new)
  redis.call('EXPIRE', KEYS[2], 2 * 86400)
end
for i = 5, #ARGV do redis.call('ZADD', KEYS[1], 'NX', ARGV[1], ARGV[i]) end
redis.call('EXPIRE', KEYS[1], ARGV[4])
return {0, new}
"""


def admit(
    conn: Redis,
    settings: Settings,
    tenant: str,
    kind: str,
    ids: Iterable[str],
    *,
    day_limit: int = 0,
) -> None:
    """Count ``ids`` among ``tenant``'s open ``kind``, or refuse them all.

    Raises
    ------
    QuotaError
        The tenant would have more than its limit open (or admitted today, with
        ``day_limit``); the message says how many and when to retry.
    """
    wanted = sorted(set(ids))
    if not wanted:
        return
    spec = KINDS[kind]
    limit = spec.limit(settings.for_tenant(tenant))
    t = time.time()
    day = int(t // 86400)
    key, counter = open_set(tenant, kind), day_counter(tenant, kind, day)
    ttl = max(settings.record_ttl_s, settings.map_ttl_s)
    script = conn.register_script(_ADMIT)
    argv: list[str | float | int] = [t, limit, day_limit, ttl, *wanted]
    code, n = script(keys=[key, counter], args=argv)
    if code == 1:
        _prune(conn, spec, key, t)
        code, n = script(keys=[key, counter], args=argv)
    if code == 1:
        raise QuotaError(
            f"this tenant has {n} {spec.what} queued or running (limit {limit}); "
            f"{len(wanted)} more do not fit: retry once some have finished",
            IN_FLIGHT_RETRY_S,
        )
    if code == 2:
        midnight = (day + 1) * 86400
        raise QuotaError(
            f"this tenant started {n} {spec.what} today (limit {day_limit} a day, UTC); "
            f"{len(wanted)} more do not fit: retry after midnight UTC",
            max(1, int(midnight - t)),
        )


def _prune(conn: Redis, spec: Kind, key: str, t: float) -> None:
    """Drop the members whose record has ended or is gone (kept while fresh)."""
    members: list[tuple[bytes, float]] = conn.zrange(key, 0, -1, withscores=True)  # type: ignore[assignment]
    with conn.pipeline(transaction=False) as pipe:
        for member, _ in members:
            pipe.hget(spec.record(member.decode()), "status")
        statuses: list[bytes | None] = pipe.execute()
    ended = [
        m
        for (m, admitted), status in zip(members, statuses, strict=True)
        if (status is None and t - admitted > FRESH_S)
        or (status is not None and status.decode() in TERMINAL)
    ]
    if ended:
        conn.zrem(key, *ended)


def admit_map_builds(conn: Redis, settings: Settings, tenant: str, map_ids: Sequence[str]) -> None:
    """Charge ``tenant`` for the maps of ``map_ids`` whose build its request would start
    (no record, a failed one that is built again, or finished with its files gone)."""
    ids = sorted(set(map_ids))
    with conn.pipeline(transaction=False) as pipe:
        for map_id in ids:
            pipe.hmget(keys.map_record(map_id), ["status", "permanent"])
        rows: list[list[bytes | None]] = pipe.execute()
    starts = []
    for map_id, (status, permanent) in zip(ids, rows, strict=True):
        if status is None:
            starts.append(map_id)
        elif status == FINISHED.encode():
            if not maps.is_ready(conn, map_id):
                starts.append(map_id)
        elif status.decode() in TERMINAL and permanent != b"1":
            starts.append(map_id)
    per_day = settings.for_tenant(tenant).quota_map_builds_per_day
    admit(conn, settings, tenant, "maps", starts, day_limit=per_day)
