"""Running an RQ worker the way every saferoute worker must run.

- exactly one queue per process: only then does RQ dequeue with BLMOVE into an intermediate
  list (a worker dying between pop and start loses nothing);
- the JSON serializer and :class:`~services.core.jobs.AllowlistJob`: a job naming any
  function outside the allowlist fails without anything being imported;
- a short worker TTL, maintenance and job-monitoring interval, so a killed worker's job is
  found abandoned (by the janitor, :mod:`services.core.janitor`) within
  ``settings.abandoned_bound_s()`` instead of up to 18 minutes (RQ's defaults);
- an optional ``before_fork`` hook that runs in the worker process before each work horse is
  forked: plans workers decode the job's map there once, and every horse inherits it.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Callable

from redis import Redis
from rq import Worker
from rq.job import Job
from rq.queue import Queue
from rq.serializers import JSONSerializer

from services.core import jobs
from services.core.connection import connect
from services.core.keys import QUEUES
from services.core.settings import Settings

log = logging.getLogger(__name__)

BeforeFork = Callable[[Job], None]


class SafeRouteWorker(Worker):
    before_fork: BeforeFork | None = None

    def execute_job(self, job: Job, queue: Queue) -> None:
        if self.before_fork is not None and job.func_name in jobs.ALLOWED:
            try:
                self.before_fork(job)
            except Exception:  # the horse retries and reports it properly
                log.exception("preparing job %s failed", job.id)
        super().execute_job(job, queue)


def make_worker(
    settings: Settings,
    queue_name: str,
    before_fork: BeforeFork | None = None,
    connection: Redis | None = None,
) -> SafeRouteWorker:
    if queue_name not in QUEUES:
        raise ValueError(f"unknown queue {queue_name!r}; accepted: {', '.join(QUEUES)}")
    conn = connection if connection is not None else connect(settings, for_worker=True)
    worker = SafeRouteWorker(
        [jobs.queue(conn, queue_name)],
        name=f"{queue_name}.{socket.gethostname()}.{os.getpid()}",
        connection=conn,
        serializer=JSONSerializer,
        job_class=jobs.AllowlistJob,
        worker_ttl=settings.worker_ttl_s,
        maintenance_interval=settings.maintenance_interval_s,
        job_monitoring_interval=settings.job_monitoring_interval_s,
    )
    worker.before_fork = before_fork
    return worker


def run(worker: SafeRouteWorker, burst: bool = False) -> None:
    worker.work(burst=burst, logging_level=os.environ.get("SAFEROUTE_LOG_LEVEL", "INFO"))
