"""The task functions of the ``plans`` and ``replays`` queues (allowlisted in core.jobs;
the ``uploads`` queue's are in :mod:`services.worker.uploads`).

One write style for every task (:mod:`services.core.records`): a task takes ids only,
``records.start`` takes its record over with a fresh token (None: nothing to do), its big
results go to the blob store first (content addressed: a second run stores the same bytes),
and ``records.end`` ends the record with the token -- refused when the run was fenced off (a
retry took over, or the janitor's verdict came first), so a record gets exactly one result.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import shapely.geometry
from redis import Redis
from rq import get_current_job
from rq.job import Job
from rq.timeouts import BaseTimeoutException

from saferoute import missionfile
from saferoute.check import check_mission
from saferoute.errors import SafeRouteError
from saferoute.fence import FencePolygon
from saferoute.geo import LatLon
from saferoute.route import Route
from saferoute.zones import ZoneShape
from services.core import (
    alternatives,
    blobs,
    jobs,
    keys,
    maps,
    metrics,
    records,
    replays,
    tenants,
    tiledmaps,
    usage,
)
from services.core.mapcache import CACHE, LoadedMap
from services.core.missions import index, mark_failed
from services.core.records import Index, Run
from services.core.settings import Settings, get_settings
from services.core.sources import MapSpec
from services.core.status import FAILED, FINISHED, Reporter, now
from services.worker import planning, tiledplanning

log = logging.getLogger(__name__)


def _current() -> tuple[Job, Redis]:
    job = get_current_job()
    if job is None:
        raise RuntimeError("saferoute tasks run inside an RQ worker")
    return job, job.connection


def _failed(
    conn: Redis, record: str, run: Run, reason: str, idx: Index | None = None, counter: str = ""
) -> None:
    """The run's own answer: the request cannot be served (a retry would say the same)."""
    fields = {"error": reason}
    records.end(conn, record, run.token, FAILED, fields, index=idx, counter=counter or None)


def _store(conn: Redis, settings: Settings, data: dict[str, bytes]) -> tuple[dict[str, str], int]:
    """Put each blob; ``(name -> digest, total bytes)``."""
    return blobs.put(conn, settings, data), sum(len(b) for b in data.values())


# ---------------------------------------------------------------------------- plans


def plan_mission(mission_id: str, map_id: str) -> None:
    """Plan a mission on its (cached) map and store the route and its files."""
    plan_chunk([mission_id], map_id)


def plan_chunk(mission_ids: list[str], map_id: str) -> None:
    """Plan missions on one map, one after the other, each with its own result or failure.

    A mission whose request cannot be planned fails alone (its answer). One that raises
    unexpectedly does not stop the others; the job raises at the end, so RQ retries it and
    the retry plans only the missions left (an ended record refuses a new run), and once no
    retry is left the failure callback fails exactly those. A timeout ends the job at once.
    """
    job, conn = _current()
    settings = get_settings()
    loaded: LoadedMap | None = None
    raised: list[str] = []
    for mission_id in mission_ids:
        try:
            loaded = _plan_one(job, conn, settings, mission_id, map_id, loaded)
        except BaseTimeoutException:
            raise
        except Exception as exc:
            if len(mission_ids) == 1:
                raise
            log.exception("mission %s raised", mission_id)
            raised.append(f"{type(exc).__name__}: {exc}")
    if raised:
        raise ChunkError(f"{len(raised)} of {len(mission_ids)} missions raised; {raised[0]}")


class ChunkError(RuntimeError):
    """Missions of a chunk raised (the others ended): the job is retried for those."""


def _plan_one(
    job: Job,
    conn: Redis,
    settings: Settings,
    mission_id: str,
    map_id: str,
    loaded: LoadedMap | None,
) -> LoadedMap | None:
    """One mission of a job: start its record (one round trip: the script hands back its
    fields), plan (:func:`services.worker.planning.plan`: the request in, the routes with
    their receipts out), store the route documents (the files are rendered from them on
    first request: :mod:`services.core.routefiles`), end it with the usage charge and the
    metrics (one round trip). Returns the map, loaded for the job's next mission."""
    t0 = time.perf_counter()
    record = keys.mission_record(mission_id)
    idx = index(mission_id)
    run = records.start(conn, record, "plan", idx)
    if run is None:
        return loaded  # expired, or a re-delivered job whose run of this mission ended
    request = json.loads(run.field("request") or "{}")
    city = tiledmaps.open_finished(conn, settings, map_id) if loaded is None else None
    if loaded is None and city is None:
        spec = MapSpec.from_json(run.field("map_spec") or "{}")
        try:
            loaded = CACHE.get(conn, settings, map_id) or _wait_for_map(
                conn, settings, spec, Reporter(job)
            )
        except MapFailedError as exc:
            _failed(conn, record, run, str(exc), idx, "missions_failed")
            return None
    try:
        if city is not None:  # a city-wide map: tiles read as the search needs them
            pre = tiledmaps.precomputed(conn, settings, map_id, city)
            planned = tiledplanning.plan(settings, city, request, pre)
        else:
            assert loaded is not None
            planned = planning.plan(settings, loaded.cmap, loaded.landmarks, request)
    except SafeRouteError as exc:
        # the request cannot be planned (start off the map, in a prohibited zone, no
        # passable path...): a retry would fail the same way, so this is the mission's answer
        _failed(conn, record, run, str(exc), idx, "missions_failed")
        return loaded
    docs = {}
    for i, route in enumerate(planned.routes):
        shapes, exclusions = planned.for_files(None if loaded is None else loaded.cmap, i)
        doc = route_document(route, map_id, exclusions, shapes)
        docs[str(i)] = keys.canonical_json(doc).encode()
    digests, nbytes = _store(conn, settings, docs)  # the files: on first request (routefiles)
    stored = [{"route": digests[str(i)]} for i in range(len(planned.routes))]
    route = planned.routes[0]
    route_digest = stored[0].pop("route")
    finished_at = now()
    ttl = settings.record_ttl_s
    fields = {
        "receipt": keys.canonical_json(route.receipt.to_dict()),
        "blob_route": route_digest,
        "files": keys.canonical_json(stored[0]),
        "bytes": nbytes,
        alternatives.FIELD: alternatives.encode(planned.routes[1:], stored[1:]),
    }
    with conn.pipeline(transaction=False) as pipe:
        records.end(pipe, record, run.token, FINISHED, fields, ttl, idx, "missions_finished")
        usage.charge_on(pipe, run.field(tenants.FIELD) or "", record, nbytes, ttl)
        metrics.observe(pipe, "job_duration_plans", time.perf_counter() - t0)
        created = run.field("created_at")
        if created is not None:
            metrics.observe(pipe, "mission_latency", finished_at - float(created))
        ended = pipe.execute()[0]
    if not ended:
        log.info("mission %s: this run was fenced off; its result is not recorded", mission_id)
    return loaded


class MapFailedError(RuntimeError):
    """The map a job needs failed: the job's answer."""


def _wait_for_map(conn: Redis, settings: Settings, spec: MapSpec, report: Reporter) -> LoadedMap:
    """The map left the cache after the mission was accepted: (re)build and wait.

    Rare (maps outlive missions by default), so holding this worker is acceptable; the
    build itself is single-flight like any other.
    """
    deadline = time.monotonic() + max(settings.plan_timeout_s - 15, 1)
    state: maps.MapState | None = maps.ensure(conn, settings, spec)
    while time.monotonic() < deadline:
        if state is not None and state.status == FAILED:
            raise MapFailedError(f"its map {spec.map_id} failed: {state.error}")
        loaded = CACHE.get(conn, settings, spec.map_id)
        if loaded is not None:
            return loaded
        if tiledmaps.open_finished(conn, settings, spec.map_id) is not None:
            raise RuntimeError(
                f"map {spec.map_id} was rebuilt as tiles: the job's retry plans on it"
            )
        report(0.1, "waiting for map")
        time.sleep(0.5)
        state = maps.read(conn, spec.map_id)
    raise TimeoutError(f"map {spec.map_id} was not rebuilt within the mission's timeout")


def route_document(
    route: Route,
    map_id: str,
    exclusions: Sequence[FencePolygon] = (),
    shapes: Sequence[ZoneShape] = (),
) -> dict[str, Any]:
    """The route as JSON: the mission, its risk receipt, the optimal pixel path, the
    exclusion fences of the blocking zones near it (uploads with a fence carry them) and the
    zones its files draw (the PNG is drawn from it on first request:
    :mod:`services.core.routefiles`)."""
    m = route.mission
    return {
        "map_id": map_id,
        "mission": {
            "name": m.name,
            "waypoints": [{"lat": p.lat, "lon": p.lon} for p in m.waypoints],
            "altitude_m": m.altitude_m,
            "altitude_frame": "relative to home (MAVLink frame 3, GLOBAL_RELATIVE_ALT)",
            "speed_mps": m.speed_mps,
            "departure": None if m.departure is None else m.departure.isoformat(),
        },
        "receipt": route.receipt.to_dict(),
        "pixel_path": np.asarray(route.pixel_path).tolist(),
        "exclusions": [[[p.lat, p.lon] for p in f.vertices] for f in exclusions],
        "zones": [
            {"geometry": shapely.geometry.mapping(z.shape), "properties": z.properties}
            for z in shapes
        ],
    }


def on_mission_failure(
    job: Job,
    connection: Redis,
    exc_type: type[BaseException] | None,
    exc: BaseException | None,
    tb: TracebackType | None,
) -> None:
    """RQ failure callback: record the failure once no retry is left."""
    if failed := jobs.final_failure(job, exc_type, exc):
        mark_failed(connection, [failed[0]], failed[1])


def on_chunk_failure(
    job: Job,
    connection: Redis,
    exc_type: type[BaseException] | None,
    exc: BaseException | None,
    tb: TracebackType | None,
) -> None:
    """RQ failure callback of a chunk: once no retry is left, fail the missions it left
    (a verdict moves only live records; the ended ones keep their results)."""
    if failed := jobs.final_failure(job, exc_type, exc):
        mark_failed(connection, [str(m) for m in job.args[0]], failed[1])


def _observe(conn: Redis, name: str, seconds: float) -> None:
    with conn.pipeline(transaction=False) as pipe:
        metrics.observe(pipe, name, seconds)
        pipe.execute()


# ---------------------------------------------------------------------------- replays


def run_replay(replay_id: str, map_id: str) -> None:
    """Replay a planned mission against tracks: ``saferoute.replay.run_replay`` -> metrics.

    Tracks are read with ``saferoute.tracks.read_tracks`` (the tracks CSV
    ``track_id,time_s,lat,lon[,width_m][,kind]`` or SUMO FCD, chosen by content).
    """
    job, conn = _current()
    settings = get_settings()
    t0 = time.perf_counter()
    record = keys.replay_record(replay_id)
    run = records.start(conn, record, "load")
    if run is None:
        return
    report = Reporter(job)
    report(0.02, "load", force=True)
    try:
        from saferoute.frames import FrameLog
        from saferoute.replay import ReplayConfig
        from saferoute.replay import run_replay as library_replay
    except ImportError as exc:
        reason = f"replays are not available on this worker: {exc}"
        _failed(conn, record, run, reason, counter="replays_failed")
        return
    req = json.loads(run.field("request") or "{}")
    mission_id = run.field("mission_id") or ""
    mission_request: bytes | None = conn.hget(  # type: ignore[assignment]
        keys.mission_record(mission_id), "request"
    )
    loaded = CACHE.get(conn, settings, map_id)
    if mission_request is None or loaded is None:
        reason = "the mission or its map expired; submit the mission again"
        _failed(conn, record, run, reason, counter="replays_failed")
        return
    mreq = json.loads(mission_request)
    try:
        report(0.05, "read tracks", force=True)
        path, name = _tracks_file(settings, req["tracks"])
        tracks = replays.read_tracks(settings, path, name)  # CSV or SUMO FCD, by content

        def progress(fraction: float, stage: str) -> None:
            report(0.1 + 0.85 * fraction, stage)

        cfg = ReplayConfig(speed_mps=req["speed_mps"], altitude_m=mreq["altitude_m"])
        frames = FrameLog.for_config(loaded.cmap.grid, cfg)  # for the dashboard's animation
        result = library_replay(
            loaded.cmap,
            tracks,
            LatLon(mreq["start"]["lat"], mreq["start"]["lon"]),
            LatLon(mreq["goal"]["lat"], mreq["goal"]["lon"]),
            req["strategy"],
            cfg,
            landmarks=loaded.landmarks,
            progress=progress,
            on_frame=frames,
        )
    except SafeRouteError as exc:
        _failed(conn, record, run, str(exc), counter="replays_failed")
        return
    ttl = settings.record_ttl_s
    docs = {
        "frames": keys.canonical_json(frames.to_dict()).encode(),
        "metrics": json.dumps(result, default=_jsonable).encode(),
    }
    digests, nbytes = _store(conn, settings, docs)
    fields = {
        "blob_metrics": digests["metrics"],
        "blob_frames": digests["frames"],
        "bytes": nbytes,
    }
    if records.end(conn, record, run.token, FINISHED, fields, ttl, counter="replays_finished"):
        tenant = run.field(tenants.FIELD) or ""
        usage.charge(conn, settings, tenant, record, nbytes, ttl, enforce=False)
        _observe(conn, "job_duration_replays", time.perf_counter() - t0)


def _tracks_file(settings: Settings, tracks: dict[str, str]) -> tuple[Path, str]:
    """The file of a replay's tracks and the name its errors give it."""
    if "dataset" in tracks:
        name = str(tracks["dataset"])
        return replays.dataset_path(settings, name), f"track dataset {name!r}"
    try:
        return blobs.store(settings).path(tracks["sha256"]), "the uploaded tracks"
    except blobs.BlobMissingError:
        raise SafeRouteError("the uploaded tracks are gone; upload them again") from None


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"replay metrics hold a {type(value).__name__}, not JSON")


def on_replay_failure(
    job: Job,
    connection: Redis,
    exc_type: type[BaseException] | None,
    exc: BaseException | None,
    tb: TracebackType | None,
) -> None:
    if failed := jobs.final_failure(job, exc_type, exc):
        records.fail(connection, keys.replay_record(failed[0]), failed[1])


# ---------------------------------------------------------------------------- checks


def run_check(check_id: str, map_id: str) -> None:
    """Check an uploaded mission file leg by leg on a cached map (``saferoute.check``)."""
    job, conn = _current()
    settings = get_settings()
    record = keys.check_record(check_id)
    run = records.start(conn, record)
    if run is None:
        return
    req = json.loads(run.field("request") or "{}")
    report = Reporter(job)
    report(0.05, "load map", force=True)
    loaded = CACHE.get(conn, settings, map_id)
    store = blobs.store(settings)
    if loaded is None or not store.exists(req["sha256"]):
        _failed(conn, record, run, "the map or the uploaded file is gone; check again")
        return
    try:
        report(0.2, "read file", force=True)
        data = store.get(req["sha256"])
        mission = missionfile.parse(data, req["format"], req["name"])
        report(0.3, "legs and optimum", force=True)
        result = check_mission(loaded.cmap, mission, landmarks=loaded.landmarks).to_dict()
    except SafeRouteError as exc:
        _failed(conn, record, run, str(exc))  # the file's answer: a retry would say the same
        return
    digests, _ = _store(conn, settings, {"result": json.dumps(result, allow_nan=False).encode()})
    fields = {"blob_result": digests["result"]}
    records.end(conn, record, run.token, FINISHED, fields, settings.record_ttl_s)


def on_check_failure(
    job: Job,
    connection: Redis,
    exc_type: type[BaseException] | None,
    exc: BaseException | None,
    tb: TracebackType | None,
) -> None:
    if failed := jobs.final_failure(job, exc_type, exc):
        records.fail(connection, keys.check_record(failed[0]), failed[1])
