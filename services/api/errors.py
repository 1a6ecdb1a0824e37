"""The one place where domain and infrastructure errors become HTTP answers."""

from __future__ import annotations

from collections.abc import Sequence

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from redis.exceptions import ConnectionError as RedisConnectionError
from redis.exceptions import TimeoutError as RedisTimeoutError

from saferoute.errors import SafeRouteError
from services.core.missions import QueueFullError
from services.core.sources import SourceUnavailableError

QUEUE_FULL_RETRY_S = 30


def invalid(loc: Sequence[str | int], message: str) -> RequestValidationError:
    """A 422 in FastAPI's own format, for checks that need the server's state (extracts,
    size limits) and so cannot live in the pydantic models."""
    return RequestValidationError([{"loc": tuple(loc), "msg": message, "type": "value_error"}])


def install(app: FastAPI) -> None:
    @app.exception_handler(SafeRouteError)
    async def _domain(request: Request, exc: SafeRouteError) -> JSONResponse:
        body = {"detail": [{"loc": ["body"], "msg": str(exc), "type": "value_error"}]}
        return JSONResponse(body, status_code=422)

    @app.exception_handler(SourceUnavailableError)
    async def _source(request: Request, exc: SourceUnavailableError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=503, headers={"Retry-After": "5"})

    @app.exception_handler(QueueFullError)
    async def _full(request: Request, exc: QueueFullError) -> JSONResponse:
        # back-pressure: the queue does not grow without bound, the client comes back later
        return JSONResponse(
            {"detail": str(exc)},
            status_code=503,
            headers={"Retry-After": str(QUEUE_FULL_RETRY_S)},
        )

    @app.exception_handler(RedisConnectionError)
    @app.exception_handler(RedisTimeoutError)
    async def _redis(request: Request, exc: Exception) -> JSONResponse:
        return JSONResponse(
            {"detail": f"the service's Redis is unreachable: {exc}"},
            status_code=503,
            headers={"Retry-After": "5"},
        )
