"""Dependencies shared by the routes, as ``Annotated`` aliases.

Every ``/v1`` route runs :func:`authenticate` (the router's dependency): the edge
(:mod:`services.api.edge`) has already answered 401 to a request without a valid
``X-API-Key``; this adds 429 over the key's rate. A route that reads or writes tenant-scoped records
takes ``tenant: TenantDep`` (FastAPI evaluates :func:`authenticate` once per request however
many dependencies ask for it) and passes the name to the core's tenant-aware helpers.
"""

from __future__ import annotations

import json
import time
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, Security, status
from fastapi.security import APIKeyHeader
from redis import Redis

from services.api import edge
from services.core import blobs, keys
from services.core.blobs import BlobStore
from services.core.settings import Settings
from services.core.tenants import Principal
from services.core.waits import Waits

_api_key_header = APIKeyHeader(name="X-API-Key", auto_error=False)


def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def get_redis(request: Request) -> Redis:
    conn: Redis = request.app.state.redis
    return conn


def get_waits(request: Request) -> Waits:
    waits: Waits = request.app.state.waits
    return waits


SettingsDep = Annotated[Settings, Depends(get_settings)]
RedisDep = Annotated[Redis, Depends(get_redis)]
WaitsDep = Annotated[Waits, Depends(get_waits)]


def get_blobs(settings: SettingsDep) -> BlobStore:
    return blobs.store(settings)


BlobsDep = Annotated[BlobStore, Depends(get_blobs)]


def blob_bytes(store: BlobStore, digest: str) -> bytes:
    """A blob a record names: 404 when it is gone (not 500); the store away is a 503."""
    try:
        return store.get(digest)
    except blobs.BlobMissingError:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "the stored file is gone") from None


def blob_json(store: BlobStore, digest: str | None) -> Any:
    """The JSON document a record names (a replay's metrics, a check's or upload's result),
    or None before there is one."""
    return json.loads(blob_bytes(store, digest)) if digest else None


def authenticate(
    request: Request,
    settings: SettingsDep,
    conn: RedisDep,
    _key: Annotated[str | None, Security(_api_key_header)],  # declares the scheme in OpenAPI
) -> Principal:
    """The request's principal, found from its ``X-API-Key`` by the edge middleware before
    the body was read (dev mode: tenant ``dev``); 429 over the key's rate."""
    principal: Principal | None = getattr(request.state, edge.PRINCIPAL, None)
    if principal is None:  # only an app assembled without the edge gets here
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "missing or wrong API key")
    _rate_limit(conn, settings, principal)
    return principal


def _rate_limit(conn: Redis, settings: Settings, principal: Principal) -> None:
    """A fixed one-minute window per key, counted in Redis (shared by every API process)."""
    limit = settings.for_tenant(principal.tenant).rate_limit_per_min
    if not limit:
        return
    t = time.time()
    window = int(t // 60)
    key = keys.rate_window(principal.key_id, window)
    with conn.pipeline(transaction=False) as pipe:
        pipe.incr(key)
        pipe.expire(key, 120)
        count, _ = pipe.execute()
    if int(count) > limit:
        retry_after = max(1, int((window + 1) * 60 - t + 0.999))
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            f"rate limit of {limit} requests per minute for this API key exceeded; "
            f"retry in {retry_after} s",
            headers={"Retry-After": str(retry_after)},
        )


def tenant_of(principal: Annotated[Principal, Depends(authenticate)]) -> str:
    return principal.tenant


TenantDep = Annotated[str, Depends(tenant_of)]
"""The requesting tenant's name, for tenant-scoped routes."""
