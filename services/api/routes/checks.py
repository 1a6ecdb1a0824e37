"""Checks: a mission file (drawn by hand or exported anywhere) against a cached map."""

from __future__ import annotations

from pathlib import PurePath
from typing import Annotated

from fastapi import APIRouter, File, Form, HTTPException, Path, UploadFile, status

from saferoute import missionfile
from services.api.deps import BlobsDep, RedisDep, SettingsDep, TenantDep, blob_json
from services.api.errors import invalid
from services.api.schemas import CheckAccepted, CheckView
from services.core import checks, maps
from services.core.status import FINISHED

router = APIRouter(prefix="/checks", tags=["checks"])

CheckId = Annotated[str, Path(pattern=r"^chk-[0-9a-f]{32}$", examples=["chk-" + "0" * 32])]


@router.post("", status_code=status.HTTP_202_ACCEPTED, response_model=CheckAccepted)
def create_check(
    conn: RedisDep,
    settings: SettingsDep,
    tenant: TenantDep,
    map_id: Annotated[str, Form(pattern=r"^map-[0-9a-f]{32}$")],
    mission: Annotated[UploadFile, File(description=".waypoints, .plan, .kml or .geojson")],
) -> CheckAccepted:
    """Check a mission file leg by leg on a finished map (multipart form: ``map_id`` and the
    file ``mission``; the format comes from the file name's extension). Every leg is
    integrated over the weight map; the report ranks the riskiest legs, checks the 120 m and
    15 m/s limits and compares with the least-risk route. Idempotent per (map, file)."""
    name = PurePath(mission.filename or "").name
    fmt = PurePath(name).suffix.lower()
    if fmt not in missionfile.FORMATS:
        raise invalid(
            ["body", "mission"],
            f"file name {name!r}: unknown mission format {fmt or '(no extension)'!r}; "
            f"accepted: {', '.join(missionfile.FORMATS)}",
        )
    data = mission.file.read(missionfile.MAX_BYTES + 1)
    if len(data) > missionfile.MAX_BYTES:
        raise invalid(["body", "mission"], f"the file exceeds {missionfile.MAX_BYTES:,} bytes")
    missionfile.parse(data, fmt, name)  # a bad file is the client's error, answered now
    state = maps.read(conn, map_id)
    if state is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no map {map_id}")
    if state.status != FINISHED:
        raise HTTPException(
            status.HTTP_409_CONFLICT, f"map {map_id} is {state.status}; check once it is finished"
        )
    if "tiles" in state.blobs:
        raise invalid(
            ["body", "map_id"],
            f"map {map_id} is a tiled city-wide map: checks are not offered for tiled maps",
        )
    check_id, created = checks.submit(conn, settings, tenant, map_id, data, fmt, name)
    view = checks.view(conn, check_id, tenant)
    return CheckAccepted(
        check_id=check_id,
        map_id=map_id,
        status=view.status if view else "queued",
        created=created,
        links={"self": f"/v1/checks/{check_id}", "map": f"/v1/maps/{map_id}"},
    )


@router.get("/{check_id}", response_model=CheckView)
def get_check(check_id: CheckId, conn: RedisDep, tenant: TenantDep, store: BlobsDep) -> CheckView:
    """Status and progress; once finished the leg-by-leg report."""
    v = checks.view(conn, check_id, tenant)
    if v is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no check {check_id}")
    data = v.__dict__.copy()
    data["check_id"] = data.pop("record_id")
    data["result"] = blob_json(store, v.result)
    return CheckView(**data)
