"""The FastAPI application: ``create_app()``; run by ``python -m services.api``."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import APIRouter, Depends, FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.staticfiles import StaticFiles
from prometheus_client import CollectorRegistry

from saferoute import __version__
from services.api import errors
from services.api.deps import authenticate
from services.api.edge import Edge
from services.api.routes import (
    batches,
    checks,
    health,
    maps,
    missions,
    replays,
    uploads,
    zones,
)
from services.core import mapcache
from services.core.connection import connect
from services.core.metrics import RedisCollector
from services.core.settings import Settings, get_settings
from services.core.waits import Waits

DESCRIPTION = """Risk-aware UAV routes over cities.

Submit a mission (start, goal) and get the least-risk route as GeoJSON, KML, Mission Planner
`.waypoints` or QGroundControl `.plan`. Maps are built from OpenStreetMap data and cached
content-addressed; every submission is idempotent. Altitudes are metres above home
(MAVLink frame 3). Statuses: `queued`, `running`, `finished`, `failed`.

The dashboard (plan, watch, replay, download) is served at `/`.
"""

DASHBOARD = Path(__file__).with_name("dashboard")
"""The web page and its scripts (plain JS, no build step), served at ``/`` without the API
key: it holds no data, and every ``/v1`` call it makes sends the key the user typed in."""


def create_app(settings: Settings | None = None, host: str | None = None) -> FastAPI:
    """The app; refuses (ValueError) to exist without API keys unless in dev mode. Dev mode
    answers loopback connections only, checked on every request from the connection's real
    ends (:mod:`services.api.edge`), whatever address the server binds; ``host``, when
    given, is checked at once too."""
    settings = settings or get_settings()
    settings.check_auth(host)
    mapcache.for_api(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        conn = connect(settings)
        registry = CollectorRegistry(auto_describe=True)
        registry.register(RedisCollector(conn))
        app.state.settings, app.state.redis, app.state.registry = settings, conn, registry
        app.state.waits = Waits(settings)  # on the loop that serves the requests
        yield
        await app.state.waits.close()
        conn.close()

    app = FastAPI(
        title="saferoute",
        version=__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
    )
    # authentication and body limits before any body is read (added first: innermost of the
    # middlewares, so CORS preflights, which carry no key, are answered before it)
    app.add_middleware(Edge, settings=settings)
    if settings.cors_origins:
        # exact origins only (settings refuse "*"); the key travels in X-API-Key, no cookies
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST"],
            allow_headers=["X-API-Key", "Content-Type"],
            allow_credentials=False,
        )
    # /v1 needs a key; /, static assets, /healthz, /readyz and /metrics do not (see SECURITY.md)
    v1 = APIRouter(prefix="/v1", dependencies=[Depends(authenticate)])
    for module in (maps, missions, batches, replays, uploads, checks, zones):
        v1.include_router(module.router)
    app.include_router(v1)
    app.include_router(health.router)
    errors.install(app)
    # mounted last: a fallback for every path that no route above answers
    app.mount("/", StaticFiles(directory=DASHBOARD, html=True), name="dashboard")
    return app
