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
