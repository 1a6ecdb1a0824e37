"""The shared map cache: content-addressed class maps, built once (single flight).

A map is requested by its :class:`~services.core.sources.MapSpec`. Its id is the content
address of the spec, so the record ``sr:map:<id>`` is the cache; any API or worker on any
host finds the same map under the same key. The record is small: the map's bytes (class map,
landmark table, preview, satellite mosaic) are blobs (:mod:`services.core.blobs`) it names by
digest (``blob_<name>`` fields). A miss files the record (:mod:`services.core.records`) and
enqueues the build job with ``job_id=<map id>, unique=True``: concurrent identical requests
(from any number of API processes) enqueue one job, and the job itself holds a lock before
building, so even a re-delivered job does not build twice. A map is ready once its classes,
layers and preview are stored; its landmark table follows in the background
(:mod:`services.mapper.landmarks`) and is attached to the record when built.

Map completion does not know who waits for it: :data:`ON_FINISHED` and :data:`ON_FAILED`
are lists of callbacks (missions register theirs), run by whoever ended the map.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from redis import Redis

from services.core import jobs, keys, metrics, records
from services.core.settings import Settings
from services.core.sources import MapSpec, check_size, max_pixels
from services.core.status import FAILED, FINISHED, Status, number, text

BLOBS = ("classes", "landmarks", "preview", "satellite", "tiles", "coarse")
"""The blobs a finished map names: ``blob_<name>`` holds the digest, ``bytes_<name>`` the
size (landmarks and satellite are optional). A tiled map (above ``max_map_pixels``) names
``tiles`` (its tile index, :data:`services.core.tiledmaps.FIELD`; ``bytes_tiles``: its
distinct tiles' bytes) and ``coarse`` (the city-wide search's coarse grid) instead of
``classes``."""

LAYER_BYTES_PER_PX = 20
"""The companion layers of an OSM map (obstacles, four population components), float32 each,
before compression."""

ON_FINISHED: list[Callable[[Redis, Settings, str], None]] = []
"""Called with ``(conn, settings, map_id)`` once a map is stored (missions: plan the waiting)."""
ON_FAILED: list[Callable[[Redis, str, str], None]] = []
"""Called with ``(conn, map_id, reason)`` once a map failed (missions: fail the waiting)."""


@dataclass(frozen=True)
class MapState:
    map_id: str
    status: Status
    stage: str | None
    progress: float
    error: str | None
    permanent: bool
    """The failure comes from the request or the data (it would fail again), not a crash."""
    spec: MapSpec | None
    meta: dict[str, Any] | None
    builds: int
    created_at: float | None
    finished_at: float | None
    sizes: dict[str, int]
    blobs: dict[str, str]
    """Blob name -> digest, once finished."""
    landmarks: records.SideState | None = None
    """Once finished, its landmark table's state (built after the map, in the background:
    :mod:`services.mapper.landmarks`): queued, building, ready or absent (too large, or its
    build failed: :attr:`landmarks_error`)."""
    landmarks_progress: float | None = None
    """The table's build progress (0..1) while it is building."""
    landmarks_error: str | None = None


_FIELDS = (
    "stage",
    "error",
    "permanent",
    "spec",
    "meta",
    "runs",
    "created_at",
    "finished_at",
    "landmarks",
    "landmarks_error",
    *(f"blob_{b}" for b in BLOBS),
    *(f"bytes_{b}" for b in BLOBS),
)


def estimated_bytes(settings: Settings, spec: MapSpec) -> int:
    """An upper bound of the blobs a map will hold, known before it is built: one class byte
    per pixel (before compression), the landmark table when it fits, and the preview (a
    tiled map: its tiles and small blobs, 2 B/px)."""
    from services.core.blobs import landmarks_nbytes

    width, height = check_size(spec.bbox_obj(), spec.gsd_m, max_pixels(settings, spec.source))
    if width * height > settings.max_map_pixels:  # tiled: 1 B/px of tiles, no layers nor table
        return 2 * width * height
    lm = landmarks_nbytes(height, width)
    lm = lm if lm <= settings.landmarks_max_bytes else 0
    rgb = 3 * width * height if spec.source == "imagery" else 0
    layers = LAYER_BYTES_PER_PX * width * height if spec.layers else 0
    return 2 * width * height + lm + rgb + layers


def is_ready(conn: Redis, map_id: str) -> bool:
    status, cog, tiles = conn.hmget(  # type: ignore[misc]
        keys.map_record(map_id), ["status", "blob_classes", "blob_tiles"]
    )
    return bool(status == FINISHED.encode() and (cog or tiles))


def touch(conn: Redis, settings: Settings, map_id: str) -> None:
    """Keep a used map ``map_ttl_s`` longer."""
    if settings.map_ttl_s:
        conn.expire(keys.map_record(map_id), settings.map_ttl_s)


def ensure(conn: Redis, settings: Settings, spec: MapSpec) -> MapState:
    """The map of ``spec`` from the cache, or its build started (or joined).

    A cache hit costs two round trips and no job. A map that failed for a permanent reason
    (bad data, bbox outside the extract) is not rebuilt: its state says why; one that failed
    for a passing reason (a provider outage) is filed again and rebuilt.
    """
    map_id = spec.map_id
    state = read(conn, map_id)
    if state is not None and state.status == FINISHED:
        with conn.pipeline(transaction=False) as pipe:
            metrics.count(pipe, "map_cache_hits")
            pipe.execute()
        touch(conn, settings, map_id)
        return state
    if state is not None and state.status == FAILED and state.permanent:
        return state
    record = keys.map_record(map_id)
    fields = {"spec": spec.to_json(), "permanent": 0}
    if records.file(conn, record, fields, settings.map_ttl_s, again_when=frozenset({FAILED})):
        # only the caller that filed it afresh removes the failed job that holds its id,
        # before anyone can enqueue the new one: concurrent callers never delete a new build
        old = jobs.fetch(conn, map_id)
        if old is not None:
            old.delete()
        with conn.pipeline(transaction=False) as pipe:
            metrics.count(pipe, "map_cache_misses")
            pipe.execute()
    width, height = check_size(spec.bbox_obj(), spec.gsd_m, max_pixels(settings, spec.source))
    timeout = settings.map_timeout_s(width * height)
    jobs.enqueue_unique(
        jobs.queue(conn, keys.QUEUE_MAPS),
        jobs.BUILD_MAP,
        [map_id],
        map_id,
        jobs.job_options(settings, jobs.BUILD_MAP, timeout),
    )
    fresh = read(conn, map_id)
    assert fresh is not None
    return fresh


def read(conn: Redis, map_id: str) -> MapState | None:
    """The map's state (pure: never writes), stage and progress from the live job."""
    ((raw, job),) = records.read(conn, [keys.map_record(map_id)], _FIELDS, None)
    if not raw:
        return None
    status, stage, progress, error = records.live_state(raw, job)
    spec_text = text(raw, "spec")
    meta_text = text(raw, "meta")
    blobs = {b: d for b in BLOBS if (d := text(raw, f"blob_{b}"))}
    sizes = {}
    table: records.SideState | None = None
    table_progress = None
    if status == FINISHED:
        table = records.side_state(raw, "landmarks")
        if table == records.SIDE_BUILDING:
            lm_job = jobs.fetch(conn, keys.landmarks_job(map_id))
            table_progress = float(lm_job.meta.get("progress", 0.0)) if lm_job else 0.0
        names = {"classes": "classes_tif", "landmarks": "landmarks", "preview": "preview_png"}
        names["satellite"] = "satellite_tif"
        names["tiles"], names["coarse"] = "tiles", "coarse_npy"
        sizes = {f"{names[b]}_bytes": int(number(raw, f"bytes_{b}") or 0) for b in BLOBS}
        for optional in ("satellite_tif_bytes", "tiles_bytes", "coarse_npy_bytes"):
            if not sizes[optional]:
                del sizes[optional]
    return MapState(
        map_id=map_id,
        status=status,
        stage=stage,
        progress=progress,
        error=error,
        permanent=text(raw, "permanent") == "1",
        spec=MapSpec.from_json(spec_text) if spec_text else None,
        meta=json.loads(meta_text) if meta_text else None,
        builds=int(number(raw, "runs") or 0),
        created_at=number(raw, "created_at"),
        finished_at=number(raw, "finished_at"),
        sizes=sizes,
        blobs=blobs,
        landmarks=table,
        landmarks_progress=table_progress,
        landmarks_error=(text(raw, "landmarks_error") or None)
        if table == records.SIDE_ABSENT
        else None,
    )


def finished(conn: Redis, settings: Settings, map_id: str) -> None:
    """Tell whoever waits for the map that it is stored."""
    for callback in ON_FINISHED:
        callback(conn, settings, map_id)


def fail(
    conn: Redis,
    settings: Settings,
    map_id: str,
    error: str,
    *,
    permanent: bool,
    token: str | None = None,
) -> None:
    """The build failed: the run holding ``token`` says so, or (no token) a verdict on a run
    that is gone. Whoever waits for the map then hears how it ended (a map that finished
    after all -- a late verdict -- is announced as finished)."""
    record = keys.map_record(map_id)
    fields = {"error": error, "permanent": int(permanent)}
    if token is not None:
        moved = records.end(conn, record, token, FAILED, fields)
    else:
        moved = bool(records.fail(conn, record, error, fields=fields))
    if moved:
        with conn.pipeline(transaction=False) as pipe:
            metrics.count(pipe, "map_build_failures")
            pipe.execute()
    if is_ready(conn, map_id):
        finished(conn, settings, map_id)
        return
    for callback in ON_FAILED:
        callback(conn, map_id, f"its map {map_id} failed: {error}")
