"""``/v1/missions``: plan a route; watch it; download it in the formats pilots load."""

from __future__ import annotations

import re
from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, Query, Response, status
from redis import Redis

from saferoute import export
from services.api import convert
from services.api.deps import BlobsDep, RedisDep, SettingsDep, TenantDep, blob_bytes
from services.api.schemas import (
    MissionAccepted,
    MissionList,
    MissionRequest,
    MissionSummary,
    MissionView,
)
from services.core import keys, missions, routefiles
from services.core.missions import MissionView as CoreView
from services.core.status import FINISHED, Status

router = APIRouter(prefix="/missions", tags=["missions"])

MissionId = Annotated[str, Path(pattern=r"^msn-[0-9a-f]{32}$", examples=["msn-" + "0" * 32])]


ROUTE_FORMATS: tuple[str, ...] = (*(ext.lstrip(".") for ext in export.FORMATS), "json")
"""``route.<format>``: every file format of the library (new ones appear by themselves), and
``json`` (the mission, its receipt and the optimal pixel path)."""

RouteFormat = Annotated[
    str,
    Path(
        pattern="^(" + "|".join(re.escape(f) for f in ROUTE_FORMATS) + ")$",
        description="one of: " + ", ".join(ROUTE_FORMATS),
        examples=["geojson"],
    ),
]


def media_type(fmt: str) -> str:
    return "application/json" if fmt == "json" else export.media_type(f".{fmt}")


def links(mission_id: str) -> dict[str, str]:
    base = f"/v1/missions/{mission_id}"
    out = {"self": base, "replays": f"{base}/replays"}
    out.update({f"route_{f.replace('.', '_')}": f"{base}/route.{f}" for f in ROUTE_FORMATS})
    return out


def summary(v: CoreView) -> MissionSummary:
    return MissionSummary(
        mission_id=v.mission_id,
        status=v.status,
        stage=v.stage,
        progress=v.progress,
        error=v.error,
        map_id=v.map_id,
        created_at=v.created_at,
        finished_at=v.finished_at,
    )


@router.post("", status_code=status.HTTP_202_ACCEPTED, response_model=MissionAccepted)
def create_mission(
    req: MissionRequest, conn: RedisDep, settings: SettingsDep, tenant: TenantDep
) -> MissionAccepted:
    """Plan the least-risk route from ``start`` to ``goal``.

    Idempotent: the mission id is the sha256 of the canonical request (defaults filled in), so
    sending the same request again returns the same mission and starts nothing new. Without a
    ``bbox`` the map covers start and goal padded by the server's margin.
    """
    spec = convert.mission_spec(conn, settings, req, tenant)
    convert.admit(conn, settings, tenant, [spec])
    (sub,) = missions.submit(conn, settings, [spec])
    (view,) = missions.views(conn, [sub.mission_id], tenant, full=False)
    return MissionAccepted(
        mission_id=sub.mission_id,
        map_id=sub.map_id,
        status=view.status if view else "queued",
        created=sub.created,
        links=links(sub.mission_id),
    )


@router.get("", response_model=MissionList)
def list_missions(
    conn: RedisDep,
    tenant: TenantDep,
    status_: Annotated[Status | None, Query(alias="status")] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    cursor: Annotated[str | None, Query(pattern=r"^\d+$")] = None,
) -> MissionList:
    """Your missions, newest first. Pass ``next_cursor`` back as ``cursor`` for the next page."""
    items, nxt = missions.listing(conn, tenant, status_, limit, int(cursor) if cursor else None)
    return MissionList(
        items=[summary(v) for v in items], next_cursor=str(nxt) if nxt is not None else None
    )


def _view(conn: Redis, mission_id: str, tenant: str) -> CoreView:
    (v,) = missions.views(conn, [mission_id], tenant)
    if v is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no mission {mission_id}")
    return v


@router.get("/{mission_id}", response_model=MissionView)
def get_mission(mission_id: MissionId, conn: RedisDep, tenant: TenantDep) -> MissionView:
    """Status (``queued``, ``running``, ``finished``, ``failed``), stage, progress 0-1, the
    risk receipt once finished, or the reason it failed."""
    v = _view(conn, mission_id, tenant)
    return MissionView(
        **summary(v).model_dump(),
        request=v.request,
        receipt=v.receipt,
        started_at=v.started_at,
        links=links(mission_id),
    )


@router.get(
    "/{mission_id}/route.{fmt}",
    response_class=Response,
    responses={200: {"content": {media_type(f).split(";")[0]: {} for f in ROUTE_FORMATS}}},
)
def get_route(
    mission_id: MissionId,
    fmt: RouteFormat,
    conn: RedisDep,
    settings: SettingsDep,
    tenant: TenantDep,
    store: BlobsDep,
) -> Response:
    """The route as GeoJSON, KML, Mission Planner ``.waypoints``, QGroundControl ``.plan``,
    a PNG preview over the class map, an ASTM F3548-21 operational intent (``oi.json``), a
    Flight Blender flight declaration (``fb.json``), a DJI WPML mission (``kmz``), or JSON
    (mission, receipt and optimal pixel path). Altitudes are metres above home (MAVLink frame
    3), except in the UTM files: metres above the WGS84 ellipsoid, take-off assumed at 0."""
    v = _view(conn, mission_id, tenant)
    if v.status != FINISHED:
        detail = f"mission {mission_id} is {v.status}" + (f": {v.error}" if v.error else "")
        raise HTTPException(status.HTTP_409_CONFLICT, detail)
    if fmt == "json":
        stored: bytes | None = conn.hget(keys.mission_record(mission_id), "blob_route")  # type: ignore[assignment]
        digest = stored.decode() if stored else None
    else:
        try:  # the PNG is rendered on its first request (services.core.routefiles)
            digest = routefiles.digest(conn, settings, mission_id, f".{fmt}")
        except routefiles.FilesGoneError as exc:
            raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from None
    if digest is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"the files of {mission_id} are gone")
    return Response(
        blob_bytes(store, digest),
        media_type=media_type(fmt),
        headers={"Content-Disposition": f'attachment; filename="{mission_id}.{fmt}"'},
    )
