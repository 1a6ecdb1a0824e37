"""Workers run saferoute's task functions and nothing else, whoever writes to Redis."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from rq import Queue
from rq.job import Job, JobStatus
from rq.serializers import JSONSerializer

from service_helpers import Service
from services.core import keys


def _wait_terminal(job: Job, timeout_s: float = 30.0) -> JobStatus:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = job.get_status(refresh=True)
        if status in (JobStatus.FINISHED, JobStatus.FAILED):
            return status
        time.sleep(0.05)
    raise AssertionError(f"job {job.id} still {job.get_status()}")


@pytest.mark.parametrize("queue_name", [keys.QUEUE_PLANS, keys.QUEUE_MAPS, keys.QUEUE_REPLAYS])
def test_a_job_naming_another_function_fails_and_does_not_run(
    service: Service, tmp_path: Path, queue_name: str
) -> None:
    # a plain RQ client with the JSON serializer, as anyone with Redis access could use
    q = Queue(queue_name, connection=service.redis, serializer=JSONSerializer)
    target = tmp_path / f"pwned-{queue_name}"
    getcwd = q.enqueue("os.getcwd")
    mkdir = q.enqueue("os.mkdir", str(target), result_ttl=600)
    for job in (getcwd, mkdir):
        assert _wait_terminal(job) == JobStatus.FAILED
        result = job.latest_result()
        assert result is not None and "refusing to run" in (result.exc_string or "")
        assert job.return_value() is None
    assert not target.exists()


def test_a_job_with_a_foreign_callback_does_not_run_it(service: Service, tmp_path: Path) -> None:
    q = Queue(keys.QUEUE_PLANS, connection=service.redis, serializer=JSONSerializer)
    from rq import Callback

    job = q.enqueue(
        "services.worker.tasks.plan_mission",
        "msn-" + "f" * 32,
        "map-" + "f" * 32,
        on_success=Callback("os.getcwd"),
    )
    assert _wait_terminal(job) == JobStatus.FAILED
    result = job.latest_result()
    assert result is not None and "refusing to run 'os.getcwd'" in (result.exc_string or "")


def test_an_abandoned_job_ends_failed_with_the_reason(service: Service) -> None:
    """A work horse killed mid-plan (its STARTED entry expired): RQ's registry cleanup runs
    our failure callback, and the mission reads ``failed`` instead of ``running`` forever.
    Deterministic: the entry is planted with an old score, as RQ's own tests do."""
    from rq import Callback
    from rq.registry import StartedJobRegistry

    from services.core import jobs

    mission_id, map_id = "msn-" + "a" * 32, "map-" + "a" * 32
    service.redis.hset(
        keys.mission_record(mission_id),
        mapping={"request": "{}", "map_id": map_id, "status": "running", "seq": 0},
    )
    job = jobs.AllowlistJob.create(
        jobs.PLAN_MISSION,
        args=[mission_id, map_id],
        id=mission_id,
        connection=service.redis,
        serializer=JSONSerializer,
        origin=keys.QUEUE_PLANS,
        on_failure=Callback(jobs.ON_MISSION_FAILURE),
        status=JobStatus.STARTED,
    )
    job.save()
    registry = StartedJobRegistry(
        keys.QUEUE_PLANS,
        connection=service.redis,
        job_class=jobs.AllowlistJob,
        serializer=JSONSerializer,
    )
    service.redis.zadd(registry.key, {f"{job.id}:lost-execution": 1})
    registry.cleanup()
    state = service.http.get(f"/v1/missions/{mission_id}").json()
    assert state["status"] == "failed", state
    assert "AbandonedJobError" in state["error"]
    assert job.get_status(refresh=True) == JobStatus.FAILED
