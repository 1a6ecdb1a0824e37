"""Garbage collection of blobs: the bytes no Redis record names any more are deleted.

Blobs are content addressed and shared (two missions with one route file, every tenant of
one map), so a blob is not owned by one record: it is kept while *any* record names it.
A collection (:func:`collect`, run by the janitor every ``blobs_gc_interval_s``):

1. lists the store (every digest, with when it was stored);
2. marks every digest that any ``sr:*`` hash or string names -- a field value holding a
   64-hex digest anywhere (``blob_route``, the ``files`` JSON, a request's ``sha256``...), so
   a new kind of record that names its blobs by digest is covered with no list to keep --
   and the blobs those blobs name: the tiles of each tiled map a record names by its index
   (field :data:`services.core.tiledmaps.FIELD`), read from the index blob. An index that
   cannot be read because the store is away stops the collection (nothing is deleted);
3. deletes each unmarked blob stored more than ``blobs_gc_grace_s`` ago that is not
   *fresh*: :func:`services.core.blobs.put` marks each digest fresh in Redis before writing
   it, and keeps the mark for the grace period when the bytes were stored already -- for
   the record about to be filed (whose filing the scan of step 2 may have missed); a new
   blob is protected by its age;
4. settles every tenant's stored bytes (:func:`services.core.usage.settle`): the charges of
   expired records end, so the tenant's usage goes down with its collected blobs.

Step 3 decides per blob in one Lua script (not fresh -> *doomed*), and ``put`` marks fresh and
reads doomed in one script: either the writer's mark comes first and the blob is kept, or the
writer sees the deletion and waits for it to end, then writes the bytes again. A blob being
written for a record is never deleted from under it.

With the S3 backend the bucket is collected (and this host's cache of it); other hosts'
caches keep their copies (correct bytes, content addressed) until their folder is cleared.
"""

from __future__ import annotations

import logging
import re
import time
from dataclasses import dataclass

from redis import Redis

from services.core import blobs, keys, tiledmaps, usage
from services.core.settings import Settings

log = logging.getLogger(__name__)

_DIGEST_IN_TEXT = re.compile(rb"(?<![0-9a-f])[0-9a-f]{64}(?![0-9a-f])")

# KEYS: fresh, doomed. ARGV: scan start, grace [s], digest, now. Dooms the digest (since now)
# unless a writer marked it fresh within the grace period before the scan began (or since);
# 1 when doomed.
_DOOM = """
local f = redis.call('ZSCORE', KEYS[1], ARGV[3])
if f and tonumber(f) > tonumber(ARGV[1]) - tonumber(ARGV[2]) then return 0 end
redis.call('ZADD', KEYS[2], ARGV[4], ARGV[3])
return 1
"""


@dataclass(frozen=True)
class Collected:
    stored: int
    """Blobs in the store when the collection began."""
    named: int
    """Of those, the ones a record names (kept)."""
    deleted: int
    """Blobs deleted."""
    deleted_bytes: int


def named_digests(conn: Redis, store: blobs.BlobStore) -> set[str]:
    """Every digest a record (an ``sr:*`` hash or string) names, and the tiles of every
    tiled map one names (their digests are in its index blob, in ``store``)."""
    found: set[str] = set()
    indexes: set[str] = set()
    for kind, read in (("hash", "hvals"), ("string", "get")):
        batch: list[bytes] = []
        for key in conn.scan_iter(match=f"{keys.PREFIX}:*", count=1000, _type=kind):
            batch.append(key)
            if len(batch) >= 500:
                found |= _digests_in(conn, batch, read, indexes)
                batch = []
        found |= _digests_in(conn, batch, read, indexes)
    for index in sorted(indexes):
        try:
            found.update(tiledmaps.tile_digests(store, index))
        except (blobs.BlobMissingError, ValueError) as exc:  # no index: no tiles to keep
            log.warning("blob collection: a record names tiled map %s: %s", index, exc)
    return found


def _digests_in(conn: Redis, names: list[bytes], read: str, indexes: set[str]) -> set[str]:
    """The digests the values of records ``names`` hold; adds the tiled maps' indexes among
    them to ``indexes``."""
    with conn.pipeline(transaction=False) as pipe:
        for name in names:
            getattr(pipe, read)(name)
            if read == "hvals":
                pipe.hget(name.decode(), tiledmaps.FIELD)
        values = pipe.execute()
    if read == "hvals":
        indexes.update(v.decode() for v in values[1::2] if v is not None)
        values = values[::2]
    found: set[str] = set()
    for value in values:
        for v in value if isinstance(value, list) else [value]:
            if isinstance(v, bytes) and len(v) >= 64:
                found.update(m.decode() for m in _DIGEST_IN_TEXT.findall(v))
    return found


def collect(conn: Redis, settings: Settings) -> Collected:
    """One collection (see the module's docstring)."""
    store = blobs.store(settings)
    grace = settings.blobs_gc_grace_s
    stored = list(store.listing())  # before the scan: a blob stored later is not looked at
    # Ages are taken at the scan's start, not when a blob's turn comes: a record filed after
    # the scan began is not in `named`, and its blob, written or marked at most a grace
    # period before the filing, is then younger than the grace period at that instant.
    scan_start = time.time()
    named = named_digests(conn, store)
    doom = conn.register_script(_DOOM)
    deleted = deleted_bytes = 0
    for digest, stored_at, size in stored:
        if digest in named or scan_start - stored_at < grace:
            continue
        args: list[str | float] = [scan_start, grace, digest, time.time()]
        if not doom(keys=[keys.BLOBS_FRESH, keys.BLOBS_DOOMED], args=args):
            continue
        try:
            store.delete(digest)
            deleted += 1
            deleted_bytes += size
        finally:
            conn.zrem(keys.BLOBS_DOOMED, digest)
    conn.zremrangebyscore(keys.BLOBS_FRESH, "-inf", scan_start - grace)
    bound = blobs.deletion_bound_s(settings)  # marks left by a collector that died
    conn.zremrangebyscore(keys.BLOBS_DOOMED, "-inf", time.time() - bound)
    for tenant in usage.tenants(conn):
        usage.settle(conn, tenant)
    kept = sum(1 for d, _, _ in stored if d in named)
    return Collected(len(stored), kept, deleted, deleted_bytes)
