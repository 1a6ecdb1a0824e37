"""Redis connections. Bytes in, bytes out (RQ and the map blobs need raw bytes)."""

from __future__ import annotations

from redis import Redis

from services.core.settings import Settings


def connect(settings: Settings, *, for_worker: bool = False) -> Redis:
    """A client for ``settings.redis_url``.

    Workers get no socket timeout: RQ blocks on BLMOVE for up to ``worker_ttl - 15`` s, and a
    redis ``TimeoutError`` ends an RQ worker (a ``ConnectionError`` is retried with backoff).
    The API gets short timeouts so a stuck Redis turns into 503s, not hung requests.
    """
    if for_worker:
        return Redis.from_url(settings.redis_url, health_check_interval=30)
    return Redis.from_url(
        settings.redis_url,
        socket_timeout=10,
        socket_connect_timeout=5,
        health_check_interval=30,
        retry_on_timeout=False,
    )
