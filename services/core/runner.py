"""Running an RQ worker the way every saferoute worker must run.

- jobs of the short kinds (plans, replays, uploads) run **in the worker's own process**
  (:class:`SafeRouteWorker`, RQ's ``SimpleWorker``):
  no fork per job, so a job costs what its work costs, and what a job loads (a decoded map in
  :mod:`services.core.mapcache`, numba's compiled planner) serves every later job. A crash
  of one job is still contained: a job that raises is failed (or retried) by RQ and its
  record failed through the state machine by its failure callback; a job that hangs gets
  RQ's timeout (an alarm in this process) -- and if it is stuck where the alarm cannot reach
  it (native code), the heartbeat thread ends the process once the job is a minute past its
  timeout; a process that dies (killed, out of memory, that last resort) stops renewing its
  job's heartbeat, the janitor (:mod:`services.core.janitor`) finds the job abandoned and
  retries or fails it, and the supervisor (``saferoute up``, compose's restart) starts a new
  worker. Records' per-run tokens fence off a run that outlived its verdict. Map builds (and
  landmark tables, :data:`FORKING_QUEUES`) keep RQ's forking worker: a fork is nothing
  against a build of seconds to minutes, and a build whose worker parent is killed goes on
  in its work horse and releases the map's build lock, instead of leaving it held (and the
  retry waiting) until the lock's TTL;
- exactly one queue per process: only then does RQ dequeue with BLMOVE into an intermediate
  list (a worker dying between pop and start loses nothing);
- the JSON serializer and :class:`~services.core.jobs.AllowlistJob`: a job naming any
  function outside the allowlist fails without anything being imported;
- a short worker TTL, maintenance and job-monitoring interval, and a running job's heartbeat
  renewed every ``job_monitoring_interval_s`` by a thread (with a TTL of that + 60 s, like a
  forking worker's, not the job's whole timeout), so a killed worker's job is found abandoned
  within ``settings.abandoned_bound_s()`` instead of up to 18 minutes (RQ's defaults).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time

from redis import Redis
from redis.client import Pipeline
from redis.exceptions import RedisError
from rq import SimpleWorker, Worker
from rq.executions import Execution
from rq.job import Job
from rq.queue import Queue
from rq.serializers import JSONSerializer
from rq.worker import BaseWorker, WorkerStatus

from services.core import jobs
from services.core.connection import connect
from services.core.keys import QUEUE_LANDMARKS, QUEUE_MAPS, QUEUES
from services.core.settings import Settings

log = logging.getLogger(__name__)

FORKING_QUEUES = (QUEUE_MAPS, QUEUE_LANDMARKS)
"""The queues whose jobs (map builds, landmark tables: seconds to minutes each) run in a
forked work horse."""

STUCK_EXIT_CODE = 70
"""The exit code of a worker whose job was stuck past its timeout + ``stuck_grace_s``
(EX_SOFTWARE)."""


HEARTBEAT_EVERY_S = 1.0
"""A worker's own heartbeat (its key's TTL renewed) is sent at most this often with the same
TTL [s]."""


class SafeRouteWorker(SimpleWorker):
    stuck_grace_s: float = 60.0
    """How long past its timeout a job runs before the heartbeat thread ends the process."""
    _last_beat: tuple[float, int] | None = None
    """(monotonic time, TTL) of the last heartbeat sent."""

    def heartbeat(self, timeout: int | None = None, pipeline: Pipeline | None = None) -> None:
        # RQ renews the worker's key before and after every dequeue (and more), three round
        # trips each (HSET, EXPIRE, EXPIRE), in the time between a mission's filing and its
        # start: here one pipeline, and none within HEARTBEAT_EVERY_S of the last one with the
        # same TTL (worker_ttl + 60 s: a second more or less of it guards nothing)
        ttl = timeout or self.worker_ttl + 60
        t = time.monotonic()
        if pipeline is not None:
            super().heartbeat(timeout, pipeline)
        elif not (
            self._last_beat is not None
            and self._last_beat[1] == ttl
            and t - self._last_beat[0] < HEARTBEAT_EVERY_S
        ):
            with self.connection.pipeline(transaction=False) as pipe:
                super().heartbeat(timeout, pipe)
                pipe.execute()
        else:
            return
        self._last_beat = (t, ttl)

    def get_heartbeat_ttl(self, job: Job, working_time: float = 0.0) -> int:
        # a forking worker's (monitoring interval + 60 s), not SimpleWorker's (the job's
        # whole timeout + 60 s): our thread renews it while the job runs
        return BaseWorker.get_heartbeat_ttl(self, job, working_time)

    def execute_job(self, job: Job, queue: Queue) -> None:
        execution = self.prepare_execution(job)
        done = threading.Event()
        beat = threading.Thread(
            target=self._heartbeats, args=(job, execution, done), name="heartbeat", daemon=True
        )
        beat.start()
        try:
            self.perform_job(job, queue, execution)
        finally:
            done.set()
            beat.join()
        self.set_state(WorkerStatus.IDLE)

    def _heartbeats(self, job: Job, execution: Execution, done: threading.Event) -> None:
        t0 = time.monotonic()
        while not done.wait(self.job_monitoring_interval):
            overtime = time.monotonic() - t0 - self.stuck_grace_s
            if job.timeout and job.timeout > 0 and overtime > job.timeout:
                log.error("job %s is stuck past its timeout: ending this worker", job.id)
                os._exit(STUCK_EXIT_CODE)  # the janitor retries or fails the job
            try:
                self.maintain_heartbeats(job, execution)
            except RedisError as exc:  # Redis restarting: the next beat tries again
                log.warning("heartbeat of job %s failed: %s", job.id, exc)


def make_worker(settings: Settings, queue_name: str, connection: Redis | None = None) -> BaseWorker:
    if queue_name not in QUEUES:
        raise ValueError(f"unknown queue {queue_name!r}; accepted: {', '.join(QUEUES)}")
    conn = connection if connection is not None else connect(settings, for_worker=True)
    cls: type[BaseWorker] = Worker if queue_name in FORKING_QUEUES else SafeRouteWorker
    worker = cls(
        [jobs.queue(conn, queue_name)],
        name=f"{queue_name}.{socket.gethostname()}.{os.getpid()}",
        connection=conn,
        serializer=JSONSerializer,
        job_class=jobs.AllowlistJob,
        worker_ttl=settings.worker_ttl_s,
        maintenance_interval=settings.maintenance_interval_s,
        job_monitoring_interval=settings.job_monitoring_interval_s,
    )
    if isinstance(worker, SafeRouteWorker):
        worker.stuck_grace_s = settings.stuck_grace_s
    return worker


def run(worker: BaseWorker, burst: bool = False) -> None:
    worker.work(burst=burst, logging_level=os.environ.get("SAFEROUTE_LOG_LEVEL", "INFO"))
