"""The janitor: every job abandoned by a dead worker reaches a final state in bounded time.

RQ notices abandoned jobs only during a live worker's maintenance (every 10 min by default,
and only between jobs), so with every worker of a queue dead -- or busy -- a job can stay
``started`` for a long time. The janitor sweeps every ``janitor_interval_s`` instead:

- each queue's ``StartedJobRegistry``: a job whose heartbeat expired (its worker and work
  horse are gone; the heartbeat is renewed every ``job_monitoring_interval_s`` and expires 60 s
  later) is retried while it has retries left, else failed with our failure callback, which
  writes the reason into the mission/map/replay record;
- each queue's intermediate list: a job popped (BLMOVE) by a worker that died before
  starting it is failed or retried once RQ has seen it stuck for a minute;
- stranded missions: queued, with no job and no map to wait for (the submitter or Redis went
  away between filing and enqueueing) get their job (``missions.heal_stranded``);
- live records (``sr:live``, every kind): one whose job RQ failed while its failure callback
  did not run (or did not reach Redis) is failed with the job's reason; one running with no
  job for longer than any job may run is failed; a mission waiting for a map that failed is
  failed (:func:`verdicts`). Readers never do this: the janitor is the only healer;
- the ids of expired missions leave their tenant's indexes;
- every ``blobs_gc_interval_s``, the blobs no record names any more are deleted and the
  tenants' stored bytes settled (:mod:`services.core.blobgc`), in a thread of its own: a
  collection scans every record, and the sweeps above must keep their interval meanwhile.

So a job abandoned at time t is final by ``t + settings.abandoned_bound_s()`` (<=
``abandoned_final_s``, 120 s by default). ``python -m services.core.janitor`` runs it; one or
more per deployment (sweeps take RQ's cleanup lock, so extra janitors are harmless).
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from dataclasses import dataclass
from types import FrameType

from redis import Redis
from redis.exceptions import RedisError
from rq import Queue
from rq.intermediate_queue import IntermediateQueue
from rq.job import JobStatus
from rq.registry import StartedJobRegistry
from rq.serializers import JSONSerializer

from services.core import blobgc, jobs, keys, maps, missions, records
from services.core.blobs import BlobStoreUnavailableError
from services.core.connection import connect
from services.core.keys import QUEUES
from services.core.records import HEAL_AFTER_S, job_id_of
from services.core.settings import Settings, get_settings
from services.core.status import (
    FAILED,
    QUEUED,
    RUNNING,
    TERMINAL,
    as_status,
    job_error,
    now,
    number,
    text,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Sweep:
    abandoned: int
    """Jobs found started with an expired heartbeat (retried or failed)."""
    stuck: int
    """Jobs found stuck between dequeue and start (retried or failed)."""
    healed: int
    """Queued missions that had no job, given one."""
    failed: int = 0
    """Live records failed by a verdict (:func:`verdicts`)."""


def sweep(conn: Redis, settings: Settings) -> Sweep:
    """One pass over every queue and the stranded missions."""
    abandoned = stuck = 0
    for name in QUEUES:
        q = jobs.queue(conn, name)
        registry = StartedJobRegistry(
            name, connection=conn, job_class=jobs.AllowlistJob, serializer=JSONSerializer
        )
        expired = registry.get_expired_job_ids()
        if expired:
            registry.cleanup()  # retries, or fails and runs our failure callback
            abandoned += len(expired)
        stuck += _unstick(conn, settings, q)
    healed = missions.heal_stranded(conn, settings)
    failed = verdicts(conn, settings)
    for tenant in conn.smembers(keys.TENANTS):  # type: ignore[union-attr]
        missions.expired_from_indexes(conn, tenant.decode())
    return Sweep(abandoned, stuck, len(healed), failed)


def verdicts(conn: Redis, settings: Settings, limit: int = 5000) -> int:
    """Fail the live records whose run is over without having ended them; how many.

    Only records filed more than :data:`records.HEAL_AFTER_S` ago are looked at (oldest
    first), so a job being enqueued right now is never judged.
    """
    members: list[bytes] = conn.zrangebyscore(  # type: ignore[assignment]
        keys.LIVE, "-inf", now() - HEAL_AFTER_S, start=0, num=limit
    )
    recs = [m.decode() for m in members]
    rows = records.read(conn, recs, ("stage", "map_id", "started_at"), None)
    longest = max(settings.plan_timeout_s, settings.replay_timeout_s, settings.upload_timeout_s)
    longest = max(longest * 2, settings.map_timeout_s(settings.max_map_pixels))
    # a tiled map's build may run longer (its job's timeout grows with its pixels)
    biggest = max(settings.max_map_pixels, settings.max_tiled_map_pixels)
    longest_map = max(longest, settings.map_timeout_s(biggest))
    map_prefix = keys.map_record("")
    gone: list[str] = []
    failed = 0
    map_states: dict[str, maps.MapState | None] = {}
    for rec, (raw, job) in zip(recs, rows, strict=True):
        status = as_status(text(raw, "status")) if raw else None
        if status is None or status in TERMINAL:
            gone.append(rec)  # expired (or ended by a writer that did not drop it)
            continue
        reason = None
        if job is not None:
            if job.get_status(refresh=False) in (JobStatus.FAILED, JobStatus.STOPPED):
                reason = job_error(job)
        elif status == RUNNING and now() - (number(raw, "started_at") or 0) > (
            longest_map if rec.startswith(map_prefix) else longest
        ):
            reason = "its job was lost (its worker died with no retry left)"
        elif status == QUEUED and text(raw, "stage") == missions.WAITING_STAGE:
            map_id = text(raw, "map_id") or ""
            if map_id not in map_states:
                map_states[map_id] = maps.read(conn, map_id)
            state = map_states[map_id]
            if state is None or state.status == FAILED:
                why = state.error if state is not None else "it expired"
                reason = f"its map {map_id} failed: {why}"
        if reason is None:
            continue
        kind = rec.split(":")[1]
        index = missions.index(job_id_of(rec)) if kind == "mission" else None
        failed += int(records.fail(conn, rec, reason, index))
    if gone:
        conn.zrem(keys.LIVE, *gone)
    return failed


def _unstick(conn: Redis, settings: Settings, q: Queue) -> int:
    """RQ's own intermediate-list cleanup, then our failure callback for the jobs it failed
    (RQ's ``handle_job_failure`` does not run callbacks)."""
    from services.core.runner import make_worker  # the worker object RQ's cleanup needs

    inter = IntermediateQueue(q.key, connection=conn)
    before = set(inter.get_job_ids())
    if not before:
        return 0
    inter.cleanup(make_worker(settings, q.name, connection=conn), q)
    gone = before - set(inter.get_job_ids())
    for job in jobs.fetch_many(conn, sorted(gone)):
        if job is not None and job.get_status(refresh=False) == JobStatus.FAILED:
            reason = RuntimeError("its worker died between taking and starting it")
            callback = job.failure_callback
            if callback is not None:
                callback(job, conn, RuntimeError, reason, None)
    return len(gone)


def run(settings: Settings, once: bool = False) -> None:
    conn = connect(settings)
    stop = {"now": False}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop["now"] = True

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_signal)
    log.info(
        "janitor: sweeping every %d s; abandoned jobs final within %d s",
        settings.janitor_interval_s,
        settings.abandoned_bound_s(),
    )
    next_gc = time.monotonic()  # a first collection at start, then every interval
    collection: threading.Thread | None = None
    while not stop["now"]:
        due = settings.blobs_gc_interval_s and time.monotonic() >= next_gc
        if due and not (collection and collection.is_alive()):
            next_gc = time.monotonic() + settings.blobs_gc_interval_s
            collection = threading.Thread(target=_collect, args=(settings,), daemon=True)
            collection.start()
        try:
            done = sweep(conn, settings)
            if done.abandoned or done.stuck or done.healed or done.failed:
                log.info("janitor: %s", done)
        except RedisError as exc:  # Redis restarting: try again next round
            log.warning("janitor: sweep failed: %s", exc)
        if once:
            if collection is not None:
                collection.join()
            return
        deadline = time.monotonic() + settings.janitor_interval_s
        while not stop["now"] and time.monotonic() < deadline:
            time.sleep(0.2)


def _collect(settings: Settings) -> None:
    """One blob collection on a connection of its own (the janitor's thread)."""
    conn = connect(settings)
    try:
        log.info("janitor: blobs %s", blobgc.collect(conn, settings))
    except (RedisError, BlobStoreUnavailableError) as exc:  # the next interval tries again
        log.warning("janitor: blob collection failed: %s", exc)
    finally:
        conn.close()


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    run(get_settings())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
