"""The task of the ``landmarks`` queue: a built map's landmark table, in the background.

A map is ready -- and its missions plan -- as soon as its classes, layers and preview are
stored; its landmark table (the A* heuristic's precomputation, tens of seconds at 16 Mpx)
follows as a job of its own on a queue of its own, worked at a lower CPU priority
(``python -m services.mapper --landmarks``), so neither a mission nor a map build ever waits
for it. Missions plan without it until it is there: the search is exact either way, only
slower (:mod:`services.core.mapcache` picks the table up once it is attached).

The table is the map record's *side* product (:func:`services.core.records.side_start`): its
state, field ``landmarks``, goes ``queued -> building -> ready | absent`` (``absent`` also for
a map whose table would exceed ``landmarks_max_bytes``). One job per map (id
:func:`services.core.keys.landmarks_job`, enqueued unique) and ``ready`` is final, so it is
built once however many ask; a run's token fences off an earlier run; a map that expired,
failed or was filed again meanwhile gets nothing written (its blob, named by no record, is
the blob collector's). A build that raises is retried (``job_retries``), then left
``absent`` with its reason by the failure callback; one whose worker died is retried or
failed by the janitor the same way.
"""

from __future__ import annotations

import logging
import time
from types import TracebackType

from redis import Redis
from rq import get_current_job
from rq.job import Job

from saferoute import mapfile
from saferoute.planner import Landmarks
from services.core import blobs, jobs, keys, records, tiledmaps
from services.core.settings import Settings, get_settings
from services.core.status import Reporter

log = logging.getLogger(__name__)

SIDE = "landmarks"
"""The map record's field holding the table's state (its side product's name)."""


def wanted(settings: Settings, height: int, width: int) -> bool:
    """Whether a map of ``height`` x ``width`` px gets a landmark table (the size bound; a
    tiled map has none: its search's precomputed data is its coarse grid)."""
    if tiledmaps.is_tiled(settings, height * width):
        return False
    return blobs.landmarks_nbytes(height, width) <= settings.landmarks_max_bytes


def request(conn: Redis, settings: Settings, map_id: str) -> bool:
    """Have the finished map's table built, unless it is building or ready or the map too
    large for one (:func:`wanted`); whether its job is (now) enqueued. Called once the map is
    stored (and again by a re-delivered build)."""
    record = keys.map_record(map_id)
    row: list[bytes | None] = conn.hmget(record, ["height", "width"])  # type: ignore[assignment]
    height, width = (int(v or 0) for v in row)
    if not width or not wanted(settings, height, width):
        return False
    if not records.side_queue(conn, record, SIDE):
        return False
    jobs.enqueue_unique(
        jobs.queue(conn, keys.QUEUE_LANDMARKS),
        jobs.BUILD_LANDMARKS,
        [map_id],
        keys.landmarks_job(map_id),
        jobs.job_options(settings, jobs.BUILD_LANDMARKS, settings.map_timeout_s(width * height)),
    )
    return True


def build_landmarks(map_id: str) -> None:
    job = get_current_job()
    if job is None:
        raise RuntimeError("build_landmarks runs inside an RQ worker")
    conn: Redis = job.connection
    settings = get_settings()
    record = keys.map_record(map_id)
    token = records.side_start(conn, record, SIDE)
    if token is None:
        log.info("map %s: gone or its landmark table ready already: nothing to build", map_id)
        return
    t0 = time.perf_counter()
    classes = conn.hget(record, "blob_classes")
    if classes is None:  # a tiled map: no whole-map table
        records.side_fail(conn, record, SIDE, "the map has no single class map to build on")
        return
    reporter = Reporter(job)
    reporter(0.0, "load map", force=True)
    try:
        cmap = mapfile.from_bytes(blobs.store(settings).get(classes.decode()))  # type: ignore[union-attr]
    except blobs.BlobMissingError as exc:
        records.side_fail(conn, record, SIDE, str(exc))
        return
    table = Landmarks.build(
        cmap.weight_array(), cmap.grid.gsd_m, lambda f, stage: reporter(0.05 + 0.9 * f, stage)
    )
    reporter(0.96, "store", force=True)
    data = blobs.landmarks_to_bytes(table)
    digest = blobs.put(conn, settings, {SIDE: data})[SIDE]
    fields = {"blob_landmarks": digest, "bytes_landmarks": len(data), "landmarks_error": ""}
    if records.side_end(conn, record, SIDE, token, fields):
        log.info("map %s: landmark table in %.1f s", map_id, time.perf_counter() - t0)
    else:  # expired, filed again or fenced off meanwhile: the blob is the collector's
        log.info("map %s: landmark table built but not attached (map gone or re-run)", map_id)


def on_landmarks_failure(
    job: Job,
    connection: Redis,
    exc_type: type[BaseException] | None,
    exc: BaseException | None,
    tb: TracebackType | None,
) -> None:
    """RQ failure callback: once retries are exhausted the map stays without its table (its
    missions plan without it, as they did meanwhile)."""
    if failed := jobs.final_failure(job, exc_type, exc):
        map_id, reason = failed
        records.side_fail(connection, keys.map_record(map_id), SIDE, reason)
