"""``/v1/missions``: plan a route; watch it; download it in the formats pilots load."""

from __future__ import annotations

import re
from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, Query, Response, status
from fastapi.concurrency import run_in_threadpool
from redis import Redis

from saferoute import export
from services.api import convert
from services.api.deps import BlobsDep, RedisDep, SettingsDep, TenantDep, WaitsDep, blob_bytes
from services.api.errors import invalid
from services.api.schemas import (
    Alternative,
    ChoiceRequest,
    MissionAccepted,
    MissionList,
    MissionRequest,
    MissionSummary,
    MissionView,
)
from services.core import alternatives, keys, missions, routefiles
from services.core import waits as waits_
from services.core.blobs import BlobStore
from services.core.missions import MissionView as CoreView
from services.core.settings import Settings
from services.core.status import FINISHED, TERMINAL, Status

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
    out = {"self": base, "replays": f"{base}/replays", "choice": f"{base}/choice"}
    out.update({f"route_{f.replace('.', '_')}": f"{base}/route.{f}" for f in ROUTE_FORMATS})
    return out


def alternative_links(mission_id: str, index: int) -> dict[str, str]:
    base = f"/v1/missions/{mission_id}/alternatives/{index}"
    return {f: f"{base}/route.{f}" for f in ROUTE_FORMATS}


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
async def get_mission(
    mission_id: MissionId,
    conn: RedisDep,
    tenant: TenantDep,
    waits: WaitsDep,
    wait: Annotated[
        str | None,
        Query(
            description="seconds (0 to 30) to wait for the mission to end before answering: "
            "the answer comes as soon as it is finished or failed, else with its state "
            "after that long. Without it: the state at once.",
            examples=["10"],
        ),
    ] = None,
) -> MissionView:
    """Status (``queued``, ``running``, ``finished``, ``failed``), stage, progress 0-1, the
    risk receipt once finished, or the reason it failed. ``wait=S`` waits up to S seconds
    for the end instead of polling (no thread is held while it waits)."""
    seconds = 0.0
    if wait is not None:
        try:
            seconds = waits_.parse_wait(wait)
        except ValueError as exc:
            raise invalid(["query", "wait"], str(exc)) from None
    view = await run_in_threadpool(_full_view, conn, mission_id, tenant)
    if seconds and view.status not in TERMINAL:
        record = keys.mission_record(mission_id)
        if await waits.until_ended(record, seconds):
            view = await run_in_threadpool(_full_view, conn, mission_id, tenant)
    return view


def _full_view(conn: Redis, mission_id: str, tenant: str) -> MissionView:
    v = _view(conn, mission_id, tenant)
    routes = alternatives.read(conn, mission_id, tenant) if v.status == FINISHED else None
    alts = []
    if routes is not None:
        alts = [
            Alternative(index=i, receipt=r, links=alternative_links(mission_id, i))
            for i, r in enumerate(routes.receipts)
        ]
    return MissionView(
        **summary(v).model_dump(),
        request=v.request,
        receipt=v.receipt,
        started_at=v.started_at,
        links=links(mission_id),
        alternatives=alts,
        chosen=routes.chosen if routes is not None else 0,
    )


@router.post("/{mission_id}/choice", response_model=MissionView)
def choose_route(
    mission_id: MissionId, req: ChoiceRequest, conn: RedisDep, tenant: TenantDep
) -> MissionView:
    """Choose the route to fly: ``{"alternative": i}`` (an index of ``alternatives``; 0 the
    primary). ``route.<format>`` and uploads then serve it. 409 before the mission finished,
    422 for an index it does not have."""
    done = alternatives.choose(conn, mission_id, tenant, req.alternative)
    if done == alternatives.NOT_FOUND:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no mission {mission_id}")
    if done == alternatives.NOT_FINISHED:
        v = _view(conn, mission_id, tenant)
        raise HTTPException(
            status.HTTP_409_CONFLICT, f"mission {mission_id} is {v.status}; choose once finished"
        )
    if done == alternatives.NO_SUCH_ROUTE:
        routes = alternatives.read(conn, mission_id, tenant)
        n = len(routes) if routes is not None else 1
        raise invalid(
            ["body", "alternative"],
            f"mission {mission_id} has routes 0..{n - 1}, not {req.alternative}",
        )
    return _full_view(conn, mission_id, tenant)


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
    return _route_file(conn, settings, store, mission_id, tenant, fmt, None)


@router.get(
    "/{mission_id}/alternatives/{index}/route.{fmt}",
    response_class=Response,
    responses={200: {"content": {media_type(f).split(";")[0]: {} for f in ROUTE_FORMATS}}},
)
def get_alternative_route(
    mission_id: MissionId,
    index: Annotated[int, Path(ge=0, le=99)],
    fmt: RouteFormat,
    conn: RedisDep,
    settings: SettingsDep,
    tenant: TenantDep,
    store: BlobsDep,
) -> Response:
    """Route ``index`` of ``alternatives`` (0: the primary) in any format of ``route.<fmt>``."""
    return _route_file(conn, settings, store, mission_id, tenant, fmt, index)


def _route_file(
    conn: Redis,
    settings: Settings,
    store: BlobStore,
    mission_id: str,
    tenant: str,
    fmt: str,
    index: int | None,
) -> Response:
    """Route ``index`` (None: the chosen one) of a finished mission, as a file."""
    v = _view(conn, mission_id, tenant)
    if v.status != FINISHED:
        detail = f"mission {mission_id} is {v.status}" + (f": {v.error}" if v.error else "")
        raise HTTPException(status.HTTP_409_CONFLICT, detail)
    routes = alternatives.read(conn, mission_id, tenant)
    if routes is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"the files of {mission_id} are gone")
    i = routes.chosen if index is None else index
    if i >= len(routes):
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, f"mission {mission_id} has routes 0..{len(routes) - 1}"
        )
    digest = routes.files[i].get(alternatives.ROUTE if fmt == "json" else f".{fmt}")
    if digest is None and f".{fmt}" in routefiles.LAZY:
        try:  # rendered on its first request (services.core.routefiles)
            route_doc = routes.files[i][alternatives.ROUTE]
            others = [f[alternatives.ROUTE] for f in routes.files[1:]] if i == 0 else []
            digest = routefiles.digest(conn, settings, mission_id, i, f".{fmt}", route_doc, others)
        except routefiles.FilesGoneError as exc:
            raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from None
    if digest is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"the files of {mission_id} are gone")
    name = mission_id if index is None else f"{mission_id}-{i}"
    return Response(
        blob_bytes(store, digest),
        media_type=media_type(fmt),
        headers={"Content-Disposition": f'attachment; filename="{name}.{fmt}"'},
    )
