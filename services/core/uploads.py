"""Uploads of a planned mission to a vehicle named in the server's settings.

The upload id is the content address of (tenant, mission, route, vehicle, fence, buffer):
sending the same request while it is queued or running starts nothing new; once it has ended,
sending it again uploads again (the vehicle may have been reset since). One transfer at a
time talks to a vehicle (a renewed Redis lock in :mod:`services.worker.uploads`), and the
``uploads`` queue runs on its own worker. The vehicle must be the tenant's
(:mod:`services.core.vehicles`).
"""

from __future__ import annotations

from redis import Redis

from services.core import jobs, keys, quotas, records, tenants
from services.core.records import RecordView
from services.core.settings import Settings
from services.core.status import TERMINAL


def submit(
    conn: Redis,
    settings: Settings,
    tenant: str,
    mission_id: str,
    vehicle: str,
    fence: bool,
    fence_buffer_m: float,
    route: int = 0,
) -> tuple[str, bool]:
    """File an upload of the mission's route ``route`` (the chosen one,
    :mod:`services.core.alternatives`); returns ``(upload_id, created)``. ``vehicle`` must be
    configured."""
    request = {
        "mission_id": mission_id,
        "vehicle": vehicle,
        "fence": fence,
        "fence_buffer_m": fence_buffer_m,
    }
    if route:  # the primary keeps the ids uploads had before alternatives
        request["route"] = route
    upload_id = tenants.scoped_id("upl", tenant, request)
    quotas.admit(conn, settings, tenant, "uploads", [upload_id])  # 429 over the quota
    record = keys.upload_record(upload_id)
    fields = {"request": keys.canonical_json(request), tenants.FIELD: tenant}
    created = records.file(conn, record, fields, settings.record_ttl_s, again_when=TERMINAL)
    if created or records.stranded(conn, record):
        old = jobs.fetch(conn, upload_id)
        if old is not None:  # the failed job of an earlier attempt: keep its id free
            old.delete()
        # the upload's overall deadline (the task stops itself there), and time to report it
        opts = jobs.job_options(settings, jobs.UPLOAD_MISSION, settings.upload_timeout_s + 60)
        jobs.enqueue_unique(
            jobs.queue(conn, keys.QUEUE_UPLOADS), jobs.UPLOAD_MISSION, [upload_id], upload_id, opts
        )
    return upload_id, created


def view(conn: Redis, upload_id: str, tenant: str) -> RecordView | None:
    return records.view(conn, keys.upload_record(upload_id), tenant)
