"""Replays of a planned mission against recorded tracks of moving people and vehicles.

The work is one library call, ``saferoute.replay.run_replay`` (see the ``replays`` worker);
this module only files requests (:mod:`services.core.records`), idempotently like missions:
the replay id is the content address of (mission, tracks, strategy, speed), and uploaded
tracks are a blob (:mod:`services.core.blobs`) named by the sha256 of their bytes.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from redis import Redis

from saferoute.errors import DataError
from services.core import blobs, jobs, keys, quotas, records, tenants, usage
from services.core.settings import Settings
from services.core.status import Status, number, text

if TYPE_CHECKING:
    from saferoute.tracks import Tracks

DATASET_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
"""A server-side track dataset is ``<tracks_dir>/<name>.csv`` with such a name, never a path."""


def dataset_path(settings: Settings, name: str) -> Path:
    """The file of server-side track dataset ``name``, ``<tracks_dir>/<name>.csv``; checked by
    the API and again by the worker (a name planted in Redis gets no further).

    Raises
    ------
    DataError
        ``name`` is not a plain name, or no such dataset is on this server.
    """
    if not DATASET_NAME.match(name):
        raise DataError(f"track dataset name {name!r} is not a plain name ([A-Za-z0-9_-])")
    if settings.tracks_dir is None:
        raise DataError(f"no track dataset {name!r} on this server (it has no tracks_dir)")
    path = settings.tracks_dir / f"{name}.csv"
    if not path.is_file():
        raise DataError(f"no track dataset {name!r} on this server")
    return path


def read_tracks(settings: Settings, path: Path, name: str) -> Tracks:
    """Tracks as the service reads them, uploaded or a server-side dataset alike: at most
    ``max_tracks_rows`` rows as the reader parses them (not lines: one line of FCD XML can
    hold thousands). An error (:class:`saferoute.errors.DataError`) names ``name``, never a
    path on the server."""
    from saferoute.tracks import read_tracks as library_read

    try:
        return library_read(path, max_rows=settings.max_tracks_rows)
    except DataError as exc:
        why = str(exc).replace(str(path), name)
        raise DataError(why.replace("raise max_rows", "this server's max_tracks_rows")) from None


@dataclass(frozen=True)
class ReplayView:
    replay_id: str
    mission_id: str
    status: Status
    stage: str | None
    progress: float
    error: str | None
    request: dict[str, Any]
    metrics: str | None
    """Digest of the metrics document (a blob), once finished."""
    frames: str | None
    """Digest of the frames document (a blob), once finished."""
    created_at: float | None
    finished_at: float | None


def submit(
    conn: Redis,
    settings: Settings,
    mission_id: str,
    map_id: str,
    strategy: str,
    speed_mps: float,
    *,
    tenant: str,
    tracks_csv: bytes | None = None,
    dataset: str | None = None,
) -> tuple[str, bool]:
    """File a replay; returns ``(replay_id, created)``.

    Raises
    ------
    usage.StorageFullError
        Uploaded tracks that do not fit the tenant's stored-bytes quota.
    """
    assert (tracks_csv is None) != (dataset is None)
    tracks: dict[str, str]
    if tracks_csv is not None:
        tracks = {"sha256": blobs.digest_of(tracks_csv)}
    else:
        assert dataset is not None
        tracks = {"dataset": dataset}
    request = {
        "mission_id": mission_id,
        "tracks": tracks,
        "strategy": strategy,
        "speed_mps": speed_mps,
    }
    replay_id = tenants.scoped_id("rpl", tenant, request)
    quotas.admit(conn, settings, tenant, "replays", [replay_id])  # 429 over the quota
    record = keys.replay_record(replay_id)
    ttl = settings.record_ttl_s
    usage.check(conn, settings, tenant)
    if tracks_csv is not None:
        usage.charge(conn, settings, tenant, f"{record}:tracks", len(tracks_csv), ttl)
        blobs.put(conn, settings, {"tracks": tracks_csv})  # before the record that names it
    fields = {
        "request": keys.canonical_json(request),
        "mission_id": mission_id,
        "map_id": map_id,
        tenants.FIELD: tenant,
    }
    created = records.file(conn, record, fields, ttl)
    if not created and not records.stranded(conn, record):
        return replay_id, False
    opts = jobs.job_options(settings, jobs.RUN_REPLAY, settings.replay_timeout_s)
    jobs.enqueue_unique(
        jobs.queue(conn, keys.QUEUE_REPLAYS), jobs.RUN_REPLAY, [replay_id, map_id], replay_id, opts
    )
    return replay_id, created


_FIELDS = (
    "request",
    "mission_id",
    "stage",
    "error",
    "blob_metrics",
    "blob_frames",
    "created_at",
    "finished_at",
)


def view(conn: Redis, replay_id: str, tenant: str) -> ReplayView | None:
    """The replay's state (pure); None when it does not exist or belongs to another tenant."""
    ((raw, job),) = records.read(conn, [keys.replay_record(replay_id)], _FIELDS, tenant)
    if not raw:
        return None
    status, stage, progress, error = records.live_state(raw, job)
    return ReplayView(
        replay_id=replay_id,
        mission_id=text(raw, "mission_id") or "",
        status=status,
        stage=stage,
        progress=progress,
        error=error,
        request=json.loads(text(raw, "request") or "{}"),
        metrics=text(raw, "blob_metrics"),
        frames=text(raw, "blob_frames"),
        created_at=number(raw, "created_at"),
        finished_at=number(raw, "finished_at"),
    )
