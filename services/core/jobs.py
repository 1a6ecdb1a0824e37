"""Job names, the allowlist every worker enforces, and how jobs are enqueued.

A job stored in Redis names the function to run as a dotted path, and a stock RQ worker
imports whatever it names (importing a module runs its code). So jobs are only ever created
here, from constants, never from a client's input; and every worker loads jobs as
:class:`AllowlistJob`, which refuses -- before importing anything -- a function or callback
that is not in :data:`ALLOWED`. The JSON serializer keeps pickle (arbitrary code on load) out.
"""

from __future__ import annotations

from typing import Any

from redis import Redis
from redis.client import Pipeline
from rq import Callback, Queue, Retry
from rq.exceptions import DuplicateJobError, NoSuchJobError
from rq.job import Job
from rq.serializers import JSONSerializer

from services.core import keys
from services.core.settings import Settings

BUILD_MAP = "services.mapper.tasks.build_map"
ON_MAP_FAILURE = "services.mapper.tasks.on_map_failure"
BUILD_LANDMARKS = "services.mapper.landmarks.build_landmarks"
ON_LANDMARKS_FAILURE = "services.mapper.landmarks.on_landmarks_failure"
PLAN_MISSION = "services.worker.tasks.plan_mission"
ON_MISSION_FAILURE = "services.worker.tasks.on_mission_failure"
PLAN_CHUNK = "services.worker.tasks.plan_chunk"
ON_CHUNK_FAILURE = "services.worker.tasks.on_chunk_failure"
RUN_REPLAY = "services.worker.tasks.run_replay"
ON_REPLAY_FAILURE = "services.worker.tasks.on_replay_failure"
RUN_CHECK = "services.worker.tasks.run_check"
ON_CHECK_FAILURE = "services.worker.tasks.on_check_failure"
UPLOAD_MISSION = "services.worker.uploads.upload_mission"
ON_UPLOAD_FAILURE = "services.worker.uploads.on_upload_failure"

TASKS_BY_QUEUE: dict[str, frozenset[str]] = {
    keys.QUEUE_MAPS: frozenset({BUILD_MAP, ON_MAP_FAILURE}),
    keys.QUEUE_PLANS: frozenset(
        {
            PLAN_MISSION,
            ON_MISSION_FAILURE,
            PLAN_CHUNK,
            ON_CHUNK_FAILURE,
            RUN_CHECK,
            ON_CHECK_FAILURE,
        }
    ),
    keys.QUEUE_REPLAYS: frozenset({RUN_REPLAY, ON_REPLAY_FAILURE}),
    keys.QUEUE_UPLOADS: frozenset({UPLOAD_MISSION, ON_UPLOAD_FAILURE}),
    keys.QUEUE_LANDMARKS: frozenset({BUILD_LANDMARKS, ON_LANDMARKS_FAILURE}),
}
ALLOWED: frozenset[str] = frozenset().union(*TASKS_BY_QUEUE.values())


class NotAllowedError(RuntimeError):
    """A job names a function that is not a saferoute task."""


def _check(name: str | None, queue_name: str | None) -> None:
    allowed = TASKS_BY_QUEUE.get(queue_name or "", frozenset())
    if name is not None and name not in allowed:
        raise NotAllowedError(
            f"refusing to run {name!r} from queue {queue_name!r}: not a saferoute task of that "
            f"queue; allowed: {', '.join(sorted(allowed)) or 'nothing'}"
        )


class AllowlistJob(Job):
    """An RQ job that resolves only the allowlisted task functions and callbacks of the queue
    it came from (``origin``): a plan job pushed onto the maps queue fails too."""

    @property
    def func(self) -> Any:
        _check(self.func_name, self.origin)
        return super().func

    @property
    def success_callback(self) -> Any:
        _check(getattr(self, "_success_callback_name", None), self.origin)
        return super().success_callback

    @property
    def failure_callback(self) -> Any:
        _check(getattr(self, "_failure_callback_name", None), self.origin)
        return super().failure_callback

    @property
    def stopped_callback(self) -> Any:
        _check(getattr(self, "_stopped_callback_name", None), self.origin)
        return super().stopped_callback


def final_failure(
    job: Job, exc_type: type[BaseException] | None, exc: BaseException | None
) -> tuple[str, str] | None:
    """For an RQ failure callback: ``(record id, reason)`` once no retry is left, else None."""
    if job.should_retry or not job.args:
        return None
    return str(job.args[0]), f"{getattr(exc_type, '__name__', 'error')}: {exc}"


def queue(connection: Redis, name: str) -> Queue:
    return Queue(name, connection=connection, serializer=JSONSerializer, job_class=AllowlistJob)


def fetch(connection: Redis, job_id: str) -> Job | None:
    try:
        return AllowlistJob.fetch(job_id, connection=connection, serializer=JSONSerializer)
    except NoSuchJobError:
        return None


def fetch_many(connection: Redis, job_ids: list[str]) -> list[Job | None]:
    if not job_ids:
        return []
    jobs: list[Job | None] = AllowlistJob.fetch_many(
        job_ids, connection=connection, serializer=JSONSerializer
    )
    return jobs


def job_options(settings: Settings, name: str, timeout_s: int) -> dict[str, Any]:
    """What every saferoute job is enqueued with (``Queue.prepare_data`` keywords).

    - an explicit timeout sized to the work;
    - ``Retry(max=...)`` at once (no scheduler needed): the tasks are idempotent, results are
      keyed by the job id and written in one MULTI;
    - ``result_ttl=0``: results live in our own keys and RQ drops its copy at once, which
      also lets a later identical request enqueue again after the first run has finished;
    - failures kept as long as our records, so ``GET`` can still explain them;
    - a failure callback that records the failure in our keys once retries are exhausted.
    """
    options: dict[str, Any] = {
        "timeout": timeout_s,
        "result_ttl": 0,
        "failure_ttl": settings.record_ttl_s,
        "on_failure": Callback(_FAILURE_CALLBACKS[name], timeout=30),
    }
    if settings.job_retries:
        options["retry"] = Retry(max=settings.job_retries)
    return options


_FAILURE_CALLBACKS = {
    BUILD_MAP: ON_MAP_FAILURE,
    BUILD_LANDMARKS: ON_LANDMARKS_FAILURE,
    PLAN_MISSION: ON_MISSION_FAILURE,
    PLAN_CHUNK: ON_CHUNK_FAILURE,
    RUN_REPLAY: ON_REPLAY_FAILURE,
    RUN_CHECK: ON_CHECK_FAILURE,
    UPLOAD_MISSION: ON_UPLOAD_FAILURE,
}


def enqueue_unique(
    q: Queue, name: str, args: list[Any], job_id: str, options: dict[str, Any]
) -> bool:
    """Enqueue ``name(*args)`` as job ``job_id`` unless a job of that id exists (atomic).

    Returns whether this call created the job.
    """
    try:
        q.enqueue_call(name, args=args, job_id=job_id, unique=True, **options)
    except DuplicateJobError:
        return False
    return True


def enqueue_afresh(
    q: Queue, name: str, args: list[Any], job_id: str, options: dict[str, Any]
) -> bool:
    """For the caller that filed a record afresh (over a failed or ended one) or found it
    stranded: drop the earlier run's job, which holds the id, then :func:`enqueue_unique`."""
    old = fetch(q.connection, job_id)
    if old is not None:
        old.delete()
    return enqueue_unique(q, name, args, job_id, options)


def enqueue_many(
    q: Queue, jobs: list[tuple[str, list[Any], str, dict[str, Any]]], pipe: Pipeline | None = None
) -> None:
    """Enqueue ``(name, args, job_id, options)`` jobs in one pipeline round trip (``pipe``'s,
    executed here, with whatever the caller queued on it before).

    Only for jobs whose ids were claimed first (a HSETNX on their record): RQ's ``unique``
    check is a script per job and ignores pipelines.
    """
    if not jobs:
        return
    with pipe if pipe is not None else q.connection.pipeline() as p:
        q.enqueue_many(
            [
                Queue.prepare_data(name, args=args, job_id=job_id, **options)
                for name, args, job_id, options in jobs
            ],
            pipeline=p,
        )
        p.execute()
