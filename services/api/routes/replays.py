"""Replays: fly a planned mission through recorded tracks of people and vehicles."""

from __future__ import annotations

import importlib
import importlib.util
import tempfile
from pathlib import Path as FilePath
from typing import Annotated

from fastapi import APIRouter, File, Form, HTTPException, Path, Response, UploadFile, status

from saferoute.errors import DataError
from saferoute.mission import MAX_SPEED_MPS
from services.api.deps import BlobsDep, RedisDep, SettingsDep, TenantDep, blob_bytes, blob_json
from services.api.errors import invalid
from services.api.routes.missions import MissionId
from services.api.schemas import ReplayAccepted, ReplayView
from services.core import keys, missions, replays, tiledmaps
from services.core.settings import Settings
from services.core.status import FINISHED

router = APIRouter(tags=["replays"])

ReplayId = Annotated[str, Path(pattern=r"^rpl-[0-9a-f]{32}$", examples=["rpl-" + "0" * 32])]
DATASET_PATTERN = replays.DATASET_NAME.pattern


def _strategies() -> frozenset[str] | None:
    """The library's strategy names when it publishes them (``saferoute.replay.STRATEGIES``)."""
    if importlib.util.find_spec("saferoute.replay") is None:
        raise HTTPException(
            status.HTTP_501_NOT_IMPLEMENTED,
            "replays are not available in this build (no saferoute.replay module)",
        )
    names = getattr(importlib.import_module("saferoute.replay"), "STRATEGIES", None)
    return frozenset(names) if names is not None else None


def check_tracks(data: bytes, settings: Settings) -> str | None:
    """Why an uploaded tracks file cannot be replayed (:func:`services.core.replays.read_tracks`:
    too many rows, or the reader's errors with their line numbers), or None. Checked here so
    a bad upload is a 422 now, not a failed replay later."""
    from saferoute.errors import SafeRouteError

    with tempfile.TemporaryDirectory(prefix="saferoute-upload-") as tmp:
        path = FilePath(tmp) / "tracks.csv"
        path.write_bytes(data)
        try:
            replays.read_tracks(settings, path, "tracks")
        except SafeRouteError as exc:
            return str(exc)
    return None


@router.post(
    "/missions/{mission_id}/replays",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=ReplayAccepted,
)
def create_replay(
    mission_id: MissionId,
    conn: RedisDep,
    settings: SettingsDep,
    tenant: TenantDep,
    strategy: Annotated[str, Form(pattern=r"^[a-z][a-z0-9_-]{0,31}$")],
    speed_mps: Annotated[float | None, Form(gt=0.0, le=MAX_SPEED_MPS)] = None,
    dataset: Annotated[str | None, Form(pattern=DATASET_PATTERN)] = None,
    tracks: Annotated[UploadFile | None, File(description="tracks CSV")] = None,
) -> ReplayAccepted:
    """Replay a finished mission against moving tracks (multipart form): either upload
    ``tracks`` as CSV or name a server-side ``dataset``; ``strategy`` picks how the drone
    reacts; ``speed_mps`` defaults to the mission's speed. Idempotent like missions."""
    allowed = _strategies()
    if allowed is not None and strategy not in allowed:
        raise invalid(
            ["body", "strategy"], f"unknown strategy {strategy!r}; accepted: {sorted(allowed)}"
        )
    if (tracks is None) == (dataset is None):
        raise invalid(["body", "tracks"], "send exactly one of: a tracks CSV file, a dataset name")
    csv: bytes | None = None
    if tracks is not None:
        csv = tracks.file.read(settings.max_tracks_bytes + 1)
        if len(csv) > settings.max_tracks_bytes:
            raise invalid(["body", "tracks"], f"tracks exceed {settings.max_tracks_bytes:,} bytes")
        if not csv.strip():
            raise invalid(["body", "tracks"], "the tracks file is empty")
        problem = check_tracks(csv, settings)
        if problem:
            raise invalid(["body", "tracks"], problem)
    else:
        assert dataset is not None
        try:
            replays.dataset_path(settings, dataset)
        except DataError as exc:
            raise invalid(["body", "dataset"], str(exc)) from None
    (v,) = missions.views(conn, [mission_id], tenant)
    if v is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no mission {mission_id}")
    if v.status != FINISHED or v.map_id is None or v.request is None:
        raise HTTPException(
            status.HTTP_409_CONFLICT, f"mission {mission_id} is {v.status}; replay it once finished"
        )
    if conn.hexists(keys.map_record(v.map_id), tiledmaps.FIELD):
        raise invalid(
            ["path", "mission_id"],
            f"mission {mission_id} was planned on a tiled city-wide map: replays are not "
            "offered for tiled maps",
        )
    speed = speed_mps if speed_mps is not None else float(v.request["speed_mps"])
    replay_id, created = replays.submit(
        conn,
        settings,
        mission_id,
        v.map_id,
        strategy,
        speed,
        tenant=tenant,
        tracks_csv=csv,
        dataset=dataset,
    )
    view = replays.view(conn, replay_id, tenant)
    return ReplayAccepted(
        replay_id=replay_id,
        mission_id=mission_id,
        status=view.status if view else "queued",
        created=created,
    )


@router.get("/replays/{replay_id}", response_model=ReplayView)
def get_replay(
    replay_id: ReplayId, conn: RedisDep, tenant: TenantDep, store: BlobsDep
) -> ReplayView:
    """Status, stage, progress, and once finished the replay's metrics."""
    v = replays.view(conn, replay_id, tenant)
    if v is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no replay {replay_id}")
    fields = {k: x for k, x in v.__dict__.items() if k != "frames"}
    fields["metrics"] = blob_json(store, v.metrics)
    return ReplayView(**fields)


@router.get(
    "/replays/{replay_id}/frames",
    response_class=Response,
    responses={200: {"content": {"application/json": {}}}},
)
def get_replay_frames(
    replay_id: ReplayId, conn: RedisDep, tenant: TenantDep, store: BlobsDep
) -> Response:
    """Every frame of a finished replay in map pixels ``(row, col)`` of the mission's map: the
    UAV, its camera footprint and danger square, the objects near it with their velocity
    [px/s], the Gaussians placed, replans and the path after each (``saferoute.frames``)."""
    v = replays.view(conn, replay_id, tenant)
    if v is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no replay {replay_id}")
    if v.status != FINISHED:
        detail = f"replay {replay_id} is {v.status}" + (f": {v.error}" if v.error else "")
        raise HTTPException(status.HTTP_409_CONFLICT, detail)
    if v.frames is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"replay {replay_id} has no frames")
    return Response(blob_bytes(store, v.frames), media_type="application/json")
