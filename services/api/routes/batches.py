"""``/v1/batches``: many missions in one request (1 000s), watched together."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, Query, status

from services.api import convert
from services.api.deps import RedisDep, SettingsDep, TenantDep
from services.api.errors import invalid
from services.api.routes.missions import summary
from services.api.schemas import BatchAccepted, BatchRequest, BatchView, MissionSummary
from services.core import batches

router = APIRouter(prefix="/batches", tags=["batches"])

BatchId = Annotated[str, Path(pattern=r"^bat-[0-9a-f]{32}$", examples=["bat-" + "0" * 32])]


@router.post("", status_code=status.HTTP_202_ACCEPTED, response_model=BatchAccepted)
def create_batch(
    req: BatchRequest, conn: RedisDep, settings: SettingsDep, tenant: TenantDep
) -> BatchAccepted:
    """Submit missions together. Each is idempotent like ``POST /v1/missions``; the batch id
    is the content address of its mission ids. Missions over one map share one build, and
    are planned in chunks (one job per ``plan_chunk`` missions)."""
    limit = settings.for_tenant(tenant).max_batch
    if len(req.missions) > limit:
        raise invalid(
            ["body", "missions"],
            f"a batch holds at most {limit} missions, got {len(req.missions)}",
        )
    extracts = convert.catalogue(conn, settings, req.missions)
    common = convert.Specs(conn, settings, tenant, extracts)
    specs = [common.spec(m, ("body", "missions", i)) for i, m in enumerate(req.missions)]
    convert.admit(conn, settings, tenant, specs)
    done = batches.submit(conn, settings, tenant, specs)
    return BatchAccepted(batch_id=done.batch_id, mission_ids=done.mission_ids, created=done.created)


@router.get("/{batch_id}", response_model=BatchView)
def get_batch(
    batch_id: BatchId,
    conn: RedisDep,
    tenant: TenantDep,
    missions_: Annotated[int, Query(alias="missions", ge=0, le=1000)] = 0,
    cursor: Annotated[int, Query(ge=0)] = 0,
) -> BatchView:
    """The batch's status (``queued``, ``running``, ``finished`` once every mission has ended,
    ``failed`` when none finished), counts per status and progress (share of missions ended):
    one Redis read, cheap to poll whatever the batch's size. With ``missions=N``, also the
    states of N of its missions from position ``cursor`` (``next_cursor`` continues)."""
    state = batches.read(conn, batch_id, tenant)
    if state is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no batch {batch_id}")
    page: list[MissionSummary] = []
    next_cursor = None
    if missions_:
        views, next_cursor = batches.missions_page(conn, batch_id, tenant, cursor, missions_)
        page = [summary(v) for v in views]
    return BatchView(
        batch_id=batch_id,
        status=state.status,
        total=state.total,
        counts=state.counts,
        progress=state.progress,
        created_at=state.created_at,
        started_at=state.started_at,
        finished_at=state.finished_at,
        missions=page,
        next_cursor=next_cursor,
    )
