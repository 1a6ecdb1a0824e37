"""The task of the ``uploads`` queue: send a finished mission to one of the tenant's vehicles.

Three rules, each here:

- The vehicle must be the tenant's (checked again here: the settings may have changed since
  the API accepted the upload). Every message names the vehicle, never its address.
- One transfer per vehicle at a time: a Redis lock with a short TTL, renewed by a thread
  while the transfer runs, so a long transfer on a lossy link keeps it and a dead worker
  frees it within :data:`LOCK_TTL_S`. The whole upload (waiting for the lock, then the
  transfer) has one deadline, ``upload_timeout_s``; past it, or when the lock is lost, the
  transfer stops at its next step.
- A run that may have sent bytes marks the record (``attempted``) first. A later run of the
  same upload (RQ's retry after a crash) does not send blindly: it reads the vehicle's
  mission back, and only if that differs does it upload again.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from dataclasses import asdict
from types import TracebackType

from redis import Redis
from redis.exceptions import LockError, RedisError
from redis.lock import Lock
from rq import get_current_job
from rq.job import Job

from saferoute.export.items import fence_items, mission_items
from saferoute.fence import FencePolygon, corridor
from saferoute.geo import LatLon
from saferoute.mission import Mission
from saferoute.transfer import ReadbackMismatch, TransferError, TransferTimeout, send_mission
from services.core import alternatives, blobs, jobs, keys, records, tenants, vehicles
from services.core.settings import get_settings
from services.core.status import FAILED, FINISHED, Reporter

LOCK_TTL_S = 30
"""The vehicle lock's TTL [s]; renewed every third of it while a transfer runs."""

ATTEMPTED = "attempted"
"""Record field: a run of this upload started sending (its bytes may be on the vehicle)."""


class VehicleBusyError(TransferError):
    """The vehicle stayed busy with another transfer until the deadline."""


class HeldLock:
    """The vehicle's lock, renewed in a thread until released; ``lost`` once a renewal
    failed (another transfer may start: ours must stop)."""

    def __init__(self, conn: Redis, name: str, deadline: float, ttl_s: float = LOCK_TTL_S) -> None:
        # not thread-local: the renewing thread must see the token the transfer acquired
        self.lock: Lock = conn.lock(keys.vehicle_lock(name), timeout=ttl_s, thread_local=False)
        self.ttl_s = ttl_s
        self.deadline = deadline
        self.lost = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._renew, daemon=True)

    def __enter__(self) -> HeldLock:
        wait = max(self.deadline - time.monotonic(), 0.1)
        if not self.lock.acquire(blocking_timeout=wait):
            raise VehicleBusyError("it stayed busy with another upload")
        self._thread.start()
        return self

    def _renew(self) -> None:
        while not self._stop.wait(self.ttl_s / 3):
            try:
                self.lock.reacquire()
            except (LockError, RedisError):
                self.lost = True
                return

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._stop.set()
        self._thread.join()
        with contextlib.suppress(LockError, RedisError):
            self.lock.release()  # expired or taken: nothing of ours to free

    def check(self) -> None:
        """Raise when the transfer must stop: past the deadline or the lock lost."""
        if self.lost:
            raise TransferTimeout("the vehicle's lock was lost; stopped so as not to overlap")
        if time.monotonic() > self.deadline:
            raise TransferTimeout("the upload's deadline passed")


def upload_mission(upload_id: str) -> None:
    """Upload a finished mission (and its geofence corridor) to the tenant's vehicle, read it
    back and compare (``saferoute.transfer.send_mission``)."""
    job = get_current_job()
    if job is None:
        raise RuntimeError("saferoute tasks run inside an RQ worker")
    conn: Redis = job.connection
    settings = get_settings()
    deadline = time.monotonic() + settings.upload_timeout_s
    record = keys.upload_record(upload_id)
    row: list[bytes | None] = conn.hmget(record, [ATTEMPTED, tenants.FIELD])  # type: ignore[assignment]
    attempted, tenant = row
    run = records.start(conn, record)
    if run is None:
        return

    def failed(reason: str) -> None:
        records.end(conn, record, run.token, FAILED, {"error": reason})

    req = json.loads(run.field("request") or "{}")
    name = req["vehicle"]
    try:
        url = vehicles.connection(settings, (tenant or b"").decode(), name)
    except vehicles.VehicleError as exc:
        failed(str(exc))
        return
    owner = (tenant or b"").decode()
    digest = alternatives.route_digest(conn, req["mission_id"], owner, req.get("route", 0))
    if digest is None:
        failed(f"the route of {req['mission_id']} expired; plan it again")
        return
    doc = json.loads(blobs.store(settings).get(digest))
    m = doc["mission"]
    waypoints = tuple(LatLon(p["lat"], p["lon"]) for p in m["waypoints"])
    items = mission_items(Mission(waypoints, m["altitude_m"], m["speed_mps"]))
    # the corridor, and the exclusion fences of the blocking zones near the route
    exclusions = [
        FencePolygon(tuple(LatLon(lat, lon) for lat, lon in ring), inclusion=False)
        for ring in doc.get("exclusions", [])
    ]
    fence = []
    if req["fence"]:
        fence = fence_items([*corridor(waypoints, req["fence_buffer_m"]), *exclusions])
    report = Reporter(job)
    report(0.02, f"waiting for vehicle {name}", force=True)
    try:
        with HeldLock(conn, name, deadline) as held:

            def progress(fraction: float, stage: str) -> None:
                held.check()
                report(0.05 + 0.9 * fraction, stage)

            result = None
            if attempted is not None:
                # an earlier run may have reached the vehicle: the read-back decides
                report(0.05, "read back an earlier attempt", force=True)
                try:
                    result = send_mission(url, items, fence, progress=progress, verify_only=True)
                    result.compared.append("found on the vehicle from an earlier attempt")
                except ReadbackMismatch:
                    result = None  # it does not hold this mission: send it
            if result is None:
                if not records.note(conn, record, run.token, {ATTEMPTED: "1"}):
                    return  # fenced off (a retry took over, or a verdict): send nothing
                report(0.05, "connect", force=True)
                result = send_mission(url, items, fence, progress=progress)
    except TransferError as exc:
        # the vehicle's answer (rejected, silent, different read-back, busy): final
        failed(f"vehicle {name!r}: {vehicles.scrub(str(exc), settings, name)}")
        return
    doc = json.dumps(asdict(result), allow_nan=False).encode()
    fields = {"blob_result": blobs.put(conn, settings, {"result": doc})["result"]}
    records.end(conn, record, run.token, FINISHED, fields, settings.record_ttl_s)


def on_upload_failure(
    job: Job,
    connection: Redis,
    exc_type: type[BaseException] | None,
    exc: BaseException | None,
    tb: TracebackType | None,
) -> None:
    """RQ failure callback: record the failure once no retry is left (vehicle named, never
    its address)."""
    if failed := jobs.final_failure(job, exc_type, exc):
        upload_id, reason = failed
        record = keys.upload_record(upload_id)
        raw: bytes | None = connection.hget(record, "request")  # type: ignore[assignment]
        name = json.loads(raw)["vehicle"] if raw else ""
        records.fail(connection, record, vehicles.scrub(reason, get_settings(), name))
