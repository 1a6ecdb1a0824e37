"""The runner's last resort: a job stuck where its timeout's alarm cannot reach it ends its
worker, and the janitor gives every mission of it exactly one final state.

A real plans worker process (``python -m services.worker plans``) runs a real chunk whose map
left the cache after the missions were accepted: each mission waits for a rebuild nobody
runs, one after the other, far past the job's timeout. The worker runs with SIGALRM blocked
-- the stand-in for native code, where RQ's alarm is never handled -- so only the heartbeat
thread's watchdog can end it.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from rq.registry import StartedJobRegistry
from rq.serializers import JSONSerializer

from inprocess import in_process
from service_helpers import BBOX, GOAL, REPO, START
from services.core import janitor, jobs, keys, runner

pytestmark = pytest.mark.filterwarnings("ignore:Using `httpx` with `starlette.testclient`")

N = 6
WORKER = (
    "import signal, sys; signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM}); "
    "from services.worker.__main__ import main; sys.exit(main(['plans']))"
)
"""A plans worker whose process never handles RQ's timeout alarm."""


def _statuses(conn: Any, ids: list[str]) -> list[str]:
    with conn.pipeline() as pipe:
        for m in ids:
            pipe.hget(keys.mission_record(m), "status")
        return [(st or b"gone").decode() for st in pipe.execute()]


def _failed_count(conn: Any) -> int:
    return int(conn.hget(keys.METRIC_COUNTERS, "missions_failed") or 0)


def test_a_job_stuck_past_its_timeout_ends_its_worker_and_each_mission_fails_once(
    tmp_path: Path,
) -> None:
    with in_process(
        tmp_path,
        ("alpha",),
        plan_chunk=N,
        job_retries=0,
        plan_timeout_s=1,
        stuck_grace_s=1,
        job_monitoring_interval_s=1,
    ) as s:
        h = s.headers["alpha"]
        r = s.client.post("/v1/maps", json={"bbox": BBOX}, headers=h)
        assert r.status_code in (200, 202), r.text
        map_id = r.json()["map_id"]
        s.run_jobs()  # the map, built in this process
        assert s.conn.hget(keys.map_record(map_id), "status") == b"finished"
        bodies = [
            {
                "start": START,
                "goal": {"lat": round(GOAL["lat"] - 0.00005 * i, 7), "lon": GOAL["lon"]},
                "bbox": BBOX,
            }
            for i in range(N)
        ]
        r = s.client.post("/v1/batches", json={"missions": bodies}, headers=h)
        assert r.status_code == 202, r.text
        ids, batch_id = r.json()["mission_ids"], r.json()["batch_id"]
        assert jobs.queue(s.conn, keys.QUEUE_PLANS).count == 1, "one chunk"
        recs = [s.conn.hget(keys.mission_record(m), "map_id") for m in ids]
        assert recs == [map_id.encode()] * N, "on the built map"
        s.conn.delete(keys.map_record(map_id))  # the map left the cache after acceptance
        failed_before = _failed_count(s.conn)

        log_path = tmp_path / "worker.log"
        with log_path.open("wb") as log:
            worker = subprocess.Popen(
                [sys.executable, "-c", WORKER],
                cwd=REPO,
                env=dict(os.environ),
                stdout=log,
                stderr=subprocess.STDOUT,
            )
            try:
                code = worker.wait(timeout=180)
            finally:
                if worker.poll() is None:
                    worker.kill()
                    worker.wait()
        log_text = log_path.read_text(errors="replace")
        assert code == runner.STUCK_EXIT_CODE, log_text[-3000:]
        assert "is stuck past its timeout: ending this worker" in log_text
        statuses = _statuses(s.conn, ids)
        assert "running" in statuses, "the chunk was cut short, its missions not ended"
        assert all(st in ("queued", "running") for st in statuses), statuses

        # the dead worker's heartbeat "expires" (planted: RQ waits interval + 60 s for it)
        registry = StartedJobRegistry(
            keys.QUEUE_PLANS,
            connection=s.conn,
            job_class=jobs.AllowlistJob,
            serializer=JSONSerializer,
        )
        members = s.conn.zrange(registry.key, 0, -1)
        assert len(members) == 1, "the stuck chunk is in the started registry"
        for member in members:
            s.conn.zadd(registry.key, {member: time.time() - 1})
        swept = janitor.sweep(s.conn, s.settings)
        assert swept.abandoned == 1
        assert _statuses(s.conn, ids) == ["failed"] * N, "no retry left: each mission failed"
        assert _failed_count(s.conn) - failed_before == N, "one verdict per mission"
        for m in ids:
            rec = s.conn.hgetall(keys.mission_record(m))
            assert rec[b"error"], rec
            assert int(rec.get(b"runs", b"0")) <= 1, "no mission ran twice"
        # a later sweep finds nothing more to do: the verdicts stand, counted once
        again = janitor.sweep(s.conn, s.settings)
        assert again.abandoned == 0
        assert _failed_count(s.conn) - failed_before == N
        state = s.client.get(f"/v1/batches/{batch_id}", headers=h).json()
        assert state["status"] == "failed", state
        assert state["counts"] == {"queued": 0, "running": 0, "finished": 0, "failed": N}
