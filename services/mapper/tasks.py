"""The task of the ``maps`` queue: build one class map into the shared cache.

Single flight, in three layers: the API enqueues the build as job ``<map id>`` with
``unique=True`` (one job however many requests); this task returns at once when the map is
already stored (a job re-delivered after its first run finished); and it builds only while
holding ``sr:map:<id>:lock`` (a re-delivered job whose first work horse is still alive waits
for that one instead of building beside it). The lock is a lease (:mod:`services.core.leases`):
a short TTL (``map_lock_ttl_s``) renewed while the build runs, so a build killed or cut off
from Redis frees it within that TTL, and a build that lost it stops and stores nothing. The
record moves through the state machine of :mod:`services.core.records` (``runs`` counts
builds); the map's bytes go to the blob store. The map is ready without its landmark table:
that follows in the background (:mod:`services.mapper.landmarks`, requested once the map is
stored).

This module wires map completion to its listeners: importing :mod:`services.core.missions`
registers the missions' callbacks (:data:`services.core.maps.ON_FINISHED`).
"""

from __future__ import annotations

import logging
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Protocol

from redis import Redis
from rq import get_current_job
from rq.job import Job

from saferoute import mapbuild, mapfile, obstacles, overpass
from saferoute.classes import Weights
from saferoute.errors import DataError, ProviderUnavailableError, SafeRouteError
from saferoute.imagery.build import build_from_imagery
from saferoute.imagery.fetch import Fetcher
from services.core import blobs, jobs, keys, maps, metrics, records
from services.core import missions as _missions  # noqa: F401  (registers its map callbacks)
from services.core.leases import Lease
from services.core.settings import Settings, get_settings
from services.core.sources import (
    OSM_LAYERS,
    MapSpec,
    check_size,
    file_sha256,
    imagery_provider,
    max_pixels,
)
from services.core.status import FINISHED, Reporter
from services.mapper import landmarks, tiled
from services.mapper.render import preview_png

log = logging.getLogger(__name__)


class _Report(Protocol):
    def __call__(self, fraction: float, stage: str, *, force: bool = False) -> None: ...


def build_map(map_id: str) -> None:
    job = get_current_job()
    if job is None:
        raise RuntimeError("build_map runs inside an RQ worker")
    conn: Redis = job.connection
    settings = get_settings()
    spec_text = conn.hget(keys.map_record(map_id), "spec")
    if spec_text is None:
        log.warning("map %s has no record (expired?): nothing to build", map_id)
        return
    spec = MapSpec.from_json(spec_text)  # type: ignore[arg-type]
    timeout = int(job.timeout or settings.map_timeout_base_s)
    deadline = time.monotonic() + timeout
    while not maps.is_ready(conn, map_id):
        lease = Lease(conn, keys.map_lock(map_id), settings.map_lock_ttl_s)
        if lease.acquire():
            with lease:
                _build(conn, settings, job, map_id, spec, lease)
            break
        if time.monotonic() > deadline:
            raise TimeoutError(f"another build of map {map_id} holds its lock for too long")
        time.sleep(0.5)
    if maps.is_ready(conn, map_id):  # also when a re-delivered job finds it built
        maps.finished(conn, settings, map_id)
        landmarks.request(conn, settings, map_id)


def _build(
    conn: Redis, settings: Settings, job: Job, map_id: str, spec: MapSpec, lease: Lease
) -> None:
    t0 = time.perf_counter()
    record = keys.map_record(map_id)
    run = records.start(conn, record, "fetch source")
    if run is None:
        return  # ended meanwhile (a verdict, or another build)
    reporter = Reporter(job)

    def report(fraction: float, stage: str, *, force: bool = False) -> None:
        # every step checks the lease: a build that lost it stops (LeaseLostError, a
        # RuntimeError: RQ retries the job, which waits for whoever holds the lock now)
        lease.check()
        reporter(fraction, stage, force=force)

    report(0.01, "fetch source", force=True)

    def progress(fraction: float, stage: str) -> None:
        report(0.05 + 0.6 * fraction, stage)

    satellite = b""
    try:
        with tempfile.TemporaryDirectory(prefix="saferoute-map-") as tmp:
            if spec.source == "imagery":
                cmap, satellite = _from_imagery(settings, spec, Path(tmp), progress)
            else:
                if spec.layers not in ("", OSM_LAYERS):
                    raise DataError(
                        f"this mapper builds the layers {OSM_LAYERS}, not {spec.layers}"
                    )
                path = _source_file(settings, spec, Path(tmp), report)
                w, h = check_size(spec.bbox_obj(), spec.gsd_m, max_pixels(settings, spec.source))
                # the layers as `saferoute map` builds them: obstacles and the population
                # (a tiled map bakes its obstacles in and has no population: tiled.py)
                cmap = mapbuild.build_from_file(
                    path,
                    spec.bbox_obj(),
                    spec.gsd_m,
                    Weights.from_dict(spec.weights),
                    max_pixels(settings, spec.source),
                    progress=progress,
                    layers=[obstacles.ObstacleSource()] if spec.layers else (),
                    population=bool(spec.layers) and not tiled.wanted(settings, w, h),
                )
        cmap.meta.update(
            {
                "map_id": map_id,
                "source": spec.source_name,
                "source_kind": spec.source,
                "source_version": spec.source_version,
            }
        )
        h, w = cmap.grid.shape
        tile_fields: dict[str, str | int] = {}
        if tiled.wanted(settings, w, h):
            cmap, data, tile_fields = tiled.store(conn, settings, cmap, report)
        else:
            report(0.66, "encode COG", force=True)
            data = {"classes": mapfile.to_bytes(cmap)}
        report(0.9, "store", force=True)
        data.setdefault("preview", preview_png(cmap.classes))
        if satellite:
            data["satellite"] = satellite
    except ProviderUnavailableError as exc:
        # the provider's outage, not the request's fault: let RQ retry the job
        raise RuntimeError(str(exc)) from None
    except SafeRouteError as exc:
        # bad data or a request the data cannot serve: building again would fail again
        maps.fail(conn, settings, map_id, str(exc), permanent=True, token=run.token)
        return
    fields: dict[str, str | int] = {
        "permanent": 0,
        "meta": keys.canonical_json(cmap.meta),
        "width": w,
        "height": h,
        **tile_fields,
        # the table follows in the background (services.mapper.landmarks), or never
        landmarks.SIDE: records.SIDE_QUEUED
        if landmarks.wanted(settings, h, w)
        else records.SIDE_ABSENT,
    }
    lease.check()  # never store the results of a build that lost its lock
    # blobs first: the record names only stored ones
    for name, digest in blobs.put(conn, settings, data).items():
        fields[f"blob_{name}"] = digest
        fields[f"bytes_{name}"] = len(data[name])
    ended = records.end(
        conn, record, run.token, FINISHED, fields, settings.map_ttl_s, counter="map_builds"
    )
    if ended:
        with conn.pipeline(transaction=False) as pipe:
            metrics.observe(pipe, "job_duration_maps", time.perf_counter() - t0)
            pipe.execute()
        log.info("map %s built: %d x %d px in %.1f s", map_id, w, h, time.perf_counter() - t0)


def _from_imagery(
    settings: Settings, spec: MapSpec, folder: Path, progress: Callable[[float, str], None]
) -> tuple[mapfile.ClassMap, bytes]:
    """The class map and the satellite mosaic (RGB COG bytes) from the server's provider."""
    assert spec.zoom is not None
    key = settings.imagery_key.get_secret_value() if settings.imagery_key else None
    fetcher = Fetcher(cache_dir=settings.imagery_cache_dir, rate_per_s=settings.imagery_rate_per_s)
    result = build_from_imagery(
        imagery_provider(settings),
        spec.bbox_obj(),
        spec.zoom,
        key=key,
        fetcher=fetcher,
        scale=settings.imagery_scale,
        gsd_m=spec.gsd_m,
        weights=Weights.from_dict(spec.weights),
        max_pixels=settings.max_map_pixels,
        progress=progress,
    )
    for warning in result.warnings:
        log.warning("map %s: %s", spec.map_id, warning)
    satellite = b""
    if result.satellite is not None:
        path = mapfile.save_rgb(
            result.satellite, result.cmap.grid, folder / "satellite.tif", result.cmap.meta
        )
        satellite = path.read_bytes()
    return result.cmap, satellite


def _source_file(settings: Settings, spec: MapSpec, folder: Path, report: _Report) -> Path:
    if spec.source == "overpass":
        report(0.02, "download", force=True)
        if not settings.overpass_url:
            raise DataError("source 'overpass' is not configured on this mapper")
        return overpass.fetch(
            settings.overpass_url,
            spec.bbox_obj(),
            folder,
            timeout_s=settings.overpass_timeout_s,
            max_bytes=settings.overpass_max_bytes,
            progress=report,
        )
    if Path(spec.source_name).name != spec.source_name:
        raise DataError(f"extract name {spec.source_name!r} is not a plain file name")
    path = settings.extracts_folder() / spec.source_name
    if not path.is_file():
        raise DataError(f"extract {spec.source_name} is not in this mapper's extracts folder")
    if f"sha256:{file_sha256(path)}" != spec.source_version:
        # another version of the file than the one the request was keyed on: not permanent,
        # another mapper (or this one after its folder is updated) may hold the right one
        raise RuntimeError(
            f"extract {spec.source_name} on this mapper is not version {spec.source_version}"
        )
    return path


def on_map_failure(
    job: Job,
    connection: Redis,
    exc_type: type[BaseException] | None,
    exc: BaseException | None,
    tb: TracebackType | None,
) -> None:
    """RQ failure callback: once retries are exhausted, fail the map and its missions."""
    if failed := jobs.final_failure(job, exc_type, exc):
        maps.fail(connection, get_settings(), *failed, permanent=False)
