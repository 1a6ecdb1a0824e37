"""The service in this process, for fast tests: the API as FastAPI's TestClient on
``create_app``, jobs run by the workers' own runner (:mod:`services.core.runner`: RQ's
``SimpleWorker``, no fork; map builds, which fork in production, in a plain ``SimpleWorker``)
in burst mode (the real task functions, the real allowlist), a real
redis-server of its own and a blob folder of its own. Nothing is mocked; only the process
boundaries are gone.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from redis import Redis
from rq import SimpleWorker
from rq.serializers import JSONSerializer

from service_helpers import QUOTAS_FOR_THE_SUITE
from services.api.app import create_app
from services.core import jobs, runner, sources, tenants
from services.core.keys import QUEUES
from services.core.redis_server import RedisServer, free_port
from services.core.settings import Settings, get_settings


class InProcess:
    def __init__(self, settings: Settings, conn: Redis, client: Any, keys: dict[str, str]):
        self.settings, self.conn, self.client = settings, conn, client
        self.headers = {t: {"X-API-Key": k} for t, k in keys.items()}

    def run_jobs(self, rounds: int = 4, queues: tuple[str, ...] = QUEUES) -> None:
        """Run every queued job of ``queues`` (and the jobs they enqueue there) to the end,
        in this process."""
        for _ in range(rounds):
            for name in [n for n in queues if jobs.queue(self.conn, n).count]:
                if name in runner.FORKING_QUEUES:  # production forks; not in this process
                    worker: Any = SimpleWorker(
                        [jobs.queue(self.conn, name)],
                        connection=self.conn,
                        serializer=JSONSerializer,
                        job_class=jobs.AllowlistJob,
                    )
                else:
                    worker = runner.make_worker(self.settings, name, connection=self.conn)
                worker.work(burst=True, logging_level="WARNING")
            if not any(jobs.queue(self.conn, n).count for n in queues):
                return

    def memory(self) -> int:
        """Redis's ``used_memory`` [bytes]."""
        return int(self.conn.info("memory")["used_memory"])

    def largest_value(self) -> tuple[str, int]:
        """The largest of our own keys (``sr:*``) by ``MEMORY USAGE`` [bytes]."""
        best = ("", 0)
        for key in self.conn.scan_iter("sr:*", count=1000):
            size = int(self.conn.memory_usage(key) or 0)
            if size > best[1]:
                best = (key.decode(), size)
        return best


@contextmanager
def in_process(
    tmp_path: Path, tenant_names: tuple[str, ...], **overrides: Any
) -> Iterator[InProcess]:
    """An :class:`InProcess` service with a fresh redis-server and one key per tenant; the
    task functions read the same settings (environment, ``get_settings``)."""
    from fastapi.testclient import TestClient

    server = RedisServer(port=free_port()).start()
    made = {t: tenants.new_key(t) for t in tenant_names}
    env = {
        "REDIS_URL": server.url,
        "SAFEROUTE_API_KEYS": ",".join(line for _, line in made.values()),
        "SAFEROUTE_BLOBS_DIR": str(tmp_path / "blobs"),
        "SAFEROUTE_RATE_LIMIT_PER_MIN": "0",
        **QUOTAS_FOR_THE_SUITE,  # the counting quotas out of the way; a test may set its own
        **{f"SAFEROUTE_{k.upper()}": str(v) for k, v in overrides.items()},
    }
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    get_settings.cache_clear()
    conn = Redis.from_url(server.url)
    try:
        settings = get_settings()
        sources.publish_extracts(conn, sources.scan_extracts(settings.extracts_folder()))
        with TestClient(create_app(settings)) as client:
            yield InProcess(settings, conn, client, {t: k for t, (k, _) in made.items()})
    finally:
        conn.close()
        server.stop()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        get_settings.cache_clear()
