"""``/v1/zones``: UAS geographical zone sets (ED-269 JSON, ED-318 GeoJSON) missions keep."""

from __future__ import annotations

from pathlib import PurePath
from typing import Annotated, Any

from fastapi import APIRouter, File, HTTPException, Path, UploadFile, status

from saferoute.errors import SafeRouteError
from services.api.deps import RedisDep, SettingsDep, TenantDep
from services.api.errors import invalid
from services.api.schemas import ZoneSetAccepted, ZoneSetView
from services.core import blobs, zonesets

router = APIRouter(prefix="/zones", tags=["zones"])

ZoneSetId = Annotated[str, Path(pattern=zonesets.ZONE_SET_ID.pattern, examples=["zns-" + "0" * 32])]


@router.post("", status_code=status.HTTP_201_CREATED, response_model=ZoneSetAccepted)
def create_zone_set(
    conn: RedisDep,
    settings: SettingsDep,
    tenant: TenantDep,
    file: Annotated[UploadFile, File(description="ED-269 JSON or ED-318 GeoJSON")],
) -> ZoneSetAccepted:
    """Upload a zone file (multipart form, field ``file``). It is read before it is kept: a
    bad file is a 422 naming the zone and the field, one over ``max_zone_bytes`` a 413, one
    with more than ``max_zones`` zones a 422. Idempotent: the same file gives the same id.
    Missions name it in ``"zones": [zone_set_id]``."""
    name = PurePath(file.filename or "zones.json").name[:200] or "zones.json"
    data = file.file.read(settings.max_zone_bytes + 1)
    if len(data) > settings.max_zone_bytes:
        raise HTTPException(
            status.HTTP_413_REQUEST_ENTITY_TOO_LARGE,
            f"the zone file exceeds {settings.max_zone_bytes:,} bytes (max_zone_bytes)",
        )
    try:
        stored, zone_set = zonesets.submit(conn, settings, tenant, data, name)
    except SafeRouteError as exc:
        raise invalid(["body", "file"], str(exc)) from None
    return ZoneSetAccepted(
        zone_set_id=stored.zone_set_id,
        summary=zonesets.summary(stored, zone_set),
        links={"self": f"/v1/zones/{stored.zone_set_id}"},
    )


@router.get("/{zone_set_id}", response_model=ZoneSetView)
def get_zone_set(
    zone_set_id: ZoneSetId, conn: RedisDep, settings: SettingsDep, tenant: TenantDep
) -> ZoneSetView:
    """The zone set's summary and its zones as a GeoJSON FeatureCollection."""
    stored = zonesets.read(conn, tenant, zone_set_id)
    if stored is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no zone set {zone_set_id}")
    try:
        zone_set = zonesets.parsed(settings, stored.sha256, stored.name)
    except blobs.BlobMissingError:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, f"the file of {zone_set_id} is gone; upload it again"
        ) from None
    features: dict[str, Any] = zonesets.features(zone_set)
    return ZoneSetView(
        zone_set_id=zone_set_id,
        summary=zonesets.summary(stored, zone_set),
        features=features,
        links={"self": f"/v1/zones/{zone_set_id}"},
    )
