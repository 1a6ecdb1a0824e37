"""Checks of a mission file against a cached map (``saferoute.check``), as a job.

The check id is the content address of (tenant, map, file's sha256, format): the same file
checked on the same map is checked once (again only if it failed). The file is a blob
(:mod:`services.core.blobs`) named by its sha256, for the job to read.
"""

from __future__ import annotations

from redis import Redis

from services.core import blobs, jobs, keys, quotas, records, tenants, usage
from services.core.records import RecordView
from services.core.settings import Settings
from services.core.status import FAILED


def submit(
    conn: Redis, settings: Settings, tenant: str, map_id: str, data: bytes, fmt: str, name: str
) -> tuple[str, bool]:
    """File a check of mission file ``data`` (format ``fmt``, e.g. ``.plan``) on ``map_id``.

    Raises
    ------
    usage.StorageFullError
        The tenant's stored-bytes quota.
    """
    sha = blobs.digest_of(data)
    request = {"map_id": map_id, "sha256": sha, "format": fmt, "name": name}
    check_id = tenants.scoped_id("chk", tenant, request)
    quotas.admit(conn, settings, tenant, "checks", [check_id])  # 429 over the quota
    record = keys.check_record(check_id)
    usage.check(conn, settings, tenant)
    usage.charge(conn, settings, tenant, record, len(data), settings.record_ttl_s)
    blobs.put(conn, settings, {"file": data})  # before the record that names it
    fields = {"request": keys.canonical_json(request), tenants.FIELD: tenant}
    # a failed check is checked again (its map or file may be back); a finished one stands
    again = frozenset({FAILED})
    created = records.file(conn, record, fields, settings.record_ttl_s, again_when=again)
    if created or records.stranded(conn, record):
        opts = jobs.job_options(settings, jobs.RUN_CHECK, settings.plan_timeout_s)
        jobs.enqueue_afresh(
            jobs.queue(conn, keys.QUEUE_PLANS), jobs.RUN_CHECK, [check_id, map_id], check_id, opts
        )
    return check_id, created


def view(conn: Redis, check_id: str, tenant: str) -> RecordView | None:
    return records.view(conn, keys.check_record(check_id), tenant)
