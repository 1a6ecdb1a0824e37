"""Uploads: send a finished mission to a vehicle named in the server's settings."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, status

from services.api.deps import RedisDep, SettingsDep, TenantDep
from services.api.errors import invalid
from services.api.routes.missions import MissionId
from services.api.schemas import UploadAccepted, UploadRequest, UploadView, VehicleList
from services.core import alternatives, missions, uploads, vehicles
from services.core.status import FINISHED

router = APIRouter(tags=["uploads"])

UploadId = Annotated[str, Path(pattern=r"^upl-[0-9a-f]{32}$", examples=["upl-" + "0" * 32])]


@router.get("/vehicles", response_model=VehicleList)
def list_vehicles(settings: SettingsDep, tenant: TenantDep) -> VehicleList:
    """Your vehicles, which missions can be uploaded to (names only; addresses stay on the
    server)."""
    return VehicleList(vehicles=vehicles.owned(settings, tenant))


@router.post(
    "/missions/{mission_id}/upload",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=UploadAccepted,
)
def create_upload(
    mission_id: MissionId,
    req: UploadRequest,
    conn: RedisDep,
    settings: SettingsDep,
    tenant: TenantDep,
) -> UploadAccepted:
    """Upload a finished mission's chosen route (``POST .../choice``; the primary unless
    chosen) over MAVLink (and, with ``fence``, its geofence corridor and the exclusion fences
    of the blocking zones near it),
    then read it back and compare item by item. Runs as a job: follow ``links.self``. The
    upload finishes only once the vehicle has accepted it and the read-back matches; a
    rejection (named by its ``MAV_MISSION_RESULT``) or a silent vehicle fails it."""
    try:
        vehicles.connection(settings, tenant, req.vehicle)
    except vehicles.VehicleError as exc:
        raise invalid(["body", "vehicle"], str(exc)) from None
    (v,) = missions.views(conn, [mission_id], tenant, full=False)
    if v is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no mission {mission_id}")
    if v.status != FINISHED:
        raise HTTPException(
            status.HTTP_409_CONFLICT, f"mission {mission_id} is {v.status}; upload it once finished"
        )
    routes = alternatives.read(conn, mission_id, tenant)
    chosen = routes.chosen if routes is not None else 0
    upload_id, created = uploads.submit(
        conn, settings, tenant, mission_id, req.vehicle, req.fence, req.fence_buffer_m, chosen
    )
    view = uploads.view(conn, upload_id, tenant)
    return UploadAccepted(
        upload_id=upload_id,
        mission_id=mission_id,
        vehicle=req.vehicle,
        status=view.status if view else "queued",
        created=created,
        links={"self": f"/v1/uploads/{upload_id}", "mission": f"/v1/missions/{mission_id}"},
    )


@router.get("/uploads/{upload_id}", response_model=UploadView)
def get_upload(upload_id: UploadId, conn: RedisDep, tenant: TenantDep) -> UploadView:
    """Status, stage and progress; once finished the vehicle and what was verified, or why
    the upload failed."""
    v = uploads.view(conn, upload_id, tenant)
    if v is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no upload {upload_id}")
    data = v.__dict__.copy()
    data["upload_id"] = data.pop("record_id")
    return UploadView(**data)
