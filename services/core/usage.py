"""Stored bytes per tenant: the bytes of blobs a tenant's records hold, against its quota.

Each object a tenant holds (a map it asked for, a finished mission's route files, uploaded
tracks or mission files) is *charged* once, under the object's record key, until the record
expires; a map is charged at :func:`services.core.maps.estimated_bytes` when first asked for
(its real size is not known before it is built, and a flood of builds is exactly what the
quota must stop before they start). Several tenants using one map are each charged for it:
each holds it.

New work that would store more is refused while the tenant is at its quota
(``max_stored_bytes``): :class:`StorageFullError` (the API's 429 with Retry-After, the time
until the tenant's oldest charge ends). Results of work already accepted are charged
whatever the quota (a finished mission is never thrown away).

One Lua script keeps the charges, their end times and their total consistent.
"""

from __future__ import annotations

import math

from redis import Redis
from redis.client import Pipeline

from services.core import keys, maps
from services.core.settings import Settings
from services.core.sources import MapSpec
from services.core.status import now

# KEYS: stored_by, stored_until, stored_total. ARGV: now, object, bytes, until, limit (0: none).
# Drops ended charges, then (unless the object is '') charges the object -- the larger size and
# later end if charged before -- unless that takes the total over the limit.
# Returns {charged 0/1, total after, bytes added}.
_CHARGE = """
local ended = redis.call('ZRANGEBYSCORE', KEYS[2], '-inf', ARGV[1], 'LIMIT', 0, 1000)
for _, o in ipairs(ended) do
  redis.call('DECRBY', KEYS[3], tonumber(redis.call('HGET', KEYS[1], o) or 0))
  redis.call('HDEL', KEYS[1], o)
  redis.call('ZREM', KEYS[2], o)
end
local total = tonumber(redis.call('GET', KEYS[3]) or 0)
if ARGV[2] == '' then return {1, total, 0} end
local old = tonumber(redis.call('HGET', KEYS[1], ARGV[2]) or 0)
local new = math.max(old, tonumber(ARGV[3]))
local limit = tonumber(ARGV[5])
if new > old and limit > 0 and total - old + new > limit then return {0, total, 0} end
redis.call('HSET', KEYS[1], ARGV[2], new)
redis.call('ZADD', KEYS[2], 'GT', ARGV[4], ARGV[2])
redis.call('ZADD', KEYS[2], 'NX', ARGV[4], ARGV[2])
redis.call('INCRBY', KEYS[3], new - old)
return {1, total - old + new, new - old}
"""

_RELEASE = """
local b = tonumber(redis.call('HGET', KEYS[1], ARGV[1]) or 0)
redis.call('DECRBY', KEYS[3], b)
redis.call('HDEL', KEYS[1], ARGV[1])
redis.call('ZREM', KEYS[2], ARGV[1])
return b
"""


class StorageFullError(RuntimeError):
    """The tenant's records hold its stored-bytes quota: retry once some have expired."""

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


def _keys(tenant: str) -> list[str]:
    return [keys.stored_by(tenant), keys.stored_until(tenant), keys.stored_total(tenant)]


def charge(
    conn: Redis,
    settings: Settings,
    tenant: str,
    obj: str,
    nbytes: int,
    ttl_s: int,
    *,
    enforce: bool = True,
) -> int:
    """Charge ``tenant`` ``nbytes`` for ``obj`` (a record key) for ``ttl_s``; the bytes this
    added (0 when ``obj`` was charged as much already).

    Raises
    ------
    StorageFullError
        With ``enforce``, when the charge would take the tenant over ``max_stored_bytes``.
    """
    limit = settings.for_tenant(tenant).max_stored_bytes if enforce else 0
    t = now()
    script = conn.register_script(_CHARGE)
    ok, total, added = script(keys=_keys(tenant), args=[t, obj, int(nbytes), t + ttl_s, limit])
    if not ok:
        raise StorageFullError(
            f"tenant {tenant!r} stores {int(total):,} bytes of its quota of {limit:,} "
            f"(max_stored_bytes); this needs {int(nbytes):,} more: retry once older work has "
            "expired, or ask the operator for a larger quota",
            retry_after(conn, tenant),
        )
    return int(added)


def charge_on(pipe: Pipeline, tenant: str, obj: str, nbytes: int, ttl_s: int) -> None:
    """Queue on ``pipe`` the charge for a result already accepted (never refused): the
    worker sends it in the same round trip as the record's end. Charging an object again
    keeps the larger size, so a run whose end was refused charges nothing twice."""
    t = now()
    script = pipe.register_script(_CHARGE)
    script(keys=_keys(tenant), args=[t, obj, int(nbytes), t + ttl_s, 0], client=pipe)


def release(conn: Redis, tenant: str, obj: str) -> None:
    """Drop the charge for ``obj`` (a request that was refused after charging)."""
    script = conn.register_script(_RELEASE)
    script(keys=_keys(tenant), args=[obj])


def settle(conn: Redis, tenant: str) -> int:
    """End the tenant's charges whose records have expired; its stored bytes after."""
    t = now()
    script = conn.register_script(_CHARGE)
    _, total, _ = script(keys=_keys(tenant), args=[t, "", 0, t, 0])
    return int(total)


def tenants(conn: Redis) -> list[str]:
    """Every tenant charged for stored bytes."""
    head, tail = keys.stored_total("\0").split("\0")
    found = conn.scan_iter(match=keys.stored_total("*"), count=1000)
    return sorted(k.decode().removeprefix(head).removesuffix(tail) for k in found)


def check(conn: Redis, settings: Settings, tenant: str) -> None:
    """Refuse new work while the tenant is at or over its quota (:class:`StorageFullError`)."""
    limit = settings.for_tenant(tenant).max_stored_bytes
    # ended charges are dropped only when the total says "full" (the usual path is one GET)
    if limit and stored(conn, tenant) >= limit and settle(conn, tenant) >= limit:
        raise StorageFullError(
            f"tenant {tenant!r} stores {stored(conn, tenant):,} bytes, its quota is "
            f"{limit:,} (max_stored_bytes): retry once older work has expired",
            retry_after(conn, tenant),
        )


def stored(conn: Redis, tenant: str) -> int:
    return int(conn.get(keys.stored_total(tenant)) or 0)  # type: ignore[arg-type]


def retry_after(conn: Redis, tenant: str) -> int:
    """Seconds until the tenant's oldest charge ends (at least 1)."""
    first: list[tuple[bytes, float]] = conn.zrange(  # type: ignore[assignment]
        keys.stored_until(tenant), 0, 0, withscores=True
    )
    if not first:
        return 60
    return max(1, math.ceil(first[0][1] - now()))


def charge_maps(conn: Redis, settings: Settings, wanted: list[tuple[str, MapSpec]]) -> None:
    """Charge each tenant for the maps it asks for (their estimated bytes), before anything
    is filed or built: a request over the tenant's quota is refused whole, holding nothing.

    Raises
    ------
    StorageFullError
        The tenant is at its quota, or these maps would take it over.
    """
    seen: dict[tuple[str, str], MapSpec] = {}
    for tenant, spec in wanted:
        seen.setdefault((tenant, spec.map_id), spec)
    made: list[tuple[str, str]] = []
    ttl = settings.map_ttl_s or settings.record_ttl_s
    try:
        for tenant in sorted({t for t, _ in seen}):
            check(conn, settings, tenant)
        for (tenant, map_id), spec in seen.items():
            obj = keys.map_record(map_id)
            if charge(conn, settings, tenant, obj, maps.estimated_bytes(settings, spec), ttl):
                made.append((tenant, obj))
    except StorageFullError:
        for tenant, obj in made:
            release(conn, tenant, obj)
        raise
