"""Batches: 100 missions finishing over one shared map build (planned in chunks, counted by
the batch's own record); 1 000 accepted in one POST."""

from __future__ import annotations

import time
from typing import Any

import pytest

from service_helpers import GOAL, START, Service, mission_body
from services.core import jobs, keys
from services.core import missions as core_missions
from services.core.settings import Settings


def _missions(name: str, n: int) -> list[dict[str, Any]]:
    """``n`` distinct missions inside the test box (a grid of goals)."""
    out = []
    for i in range(n):
        goal = {"lat": round(GOAL["lat"] - 0.00003 * (i % 40), 7), "lon": GOAL["lon"]}
        start = {"lat": START["lat"], "lon": round(START["lon"] + 0.0001 * (i // 40), 7)}
        out.append(mission_body(name, start=start, goal=goal))
    return out


def test_batch_of_100_finishes_with_one_map_build(service: Service) -> None:
    body = {"missions": _missions("batch-100", 100)}
    r = service.http.post("/v1/batches", json=body)
    assert r.status_code == 202, r.text
    accepted = r.json()
    assert len(set(accepted["mission_ids"])) == 100 and accepted["created"] == 100
    batch = f"/v1/batches/{accepted['batch_id']}"
    progress = []
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        state = service.http.get(batch).json()
        progress.append(state["progress"])
        if state["counts"]["finished"] + state["counts"]["failed"] == 100:
            break
        time.sleep(0.2)
    assert state["counts"]["finished"] == 100, state["counts"]
    assert state["progress"] == 1.0 and state["total"] == 100
    assert state["status"] == "finished" and state["finished_at"] >= state["created_at"]
    assert any(0.0 < p < 1.0 for p in progress), progress
    page = service.http.get(batch, params={"missions": 60}).json()
    assert len(page["missions"]) == 60 and page["next_cursor"] == 60
    rest = service.http.get(batch, params={"missions": 60, "cursor": 60}).json()
    assert len(rest["missions"]) == 40 and rest["next_cursor"] is None
    seen = [m["mission_id"] for m in page["missions"] + rest["missions"]]
    assert seen == accepted["mission_ids"] and {m["status"] for m in rest["missions"]} == {
        "finished"
    }
    (map_id,) = {
        service.http.get(f"/v1/missions/{m}").json()["map_id"] for m in accepted["mission_ids"][:5]
    }
    assert service.redis.hget(keys.map_record(map_id), "runs") == b"1"
    again = service.http.post("/v1/batches", json=body).json()
    assert again["batch_id"] == accepted["batch_id"] and again["created"] == 0


def test_batch_reports_the_mission_that_is_wrong(service: Service) -> None:
    missions = _missions("batch-bad", 3)
    missions[1]["start"] = {"lat": True, "lon": 24.94}
    r = service.http.post("/v1/batches", json={"missions": missions})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"][:4] == ["body", "missions", 1, "start"]


@pytest.mark.slow
def test_batch_of_1000_is_accepted_in_one_post(service: Service) -> None:
    # prime the map so all 1000 plan jobs are enqueued by this one request
    primer_goal = {"lat": 60.1690, "lon": 24.9400}
    primer = service.http.post("/v1/missions", json=mission_body("batch-1000", goal=primer_goal))
    service.wait(f"/v1/missions/{primer.json()['mission_id']}")
    body = {"missions": _missions("batch-1000", 1000)}
    t0 = time.perf_counter()
    r = service.http.post("/v1/batches", json=body)
    elapsed = time.perf_counter() - t0
    assert r.status_code == 202, r.text[:500]
    ids = r.json()["mission_ids"]
    print(f"\nbatch of 1000 accepted in {elapsed:.2f} s")
    assert len(set(ids)) == 1000 and r.json()["created"] == 1000
    q = jobs.queue(service.redis, keys.QUEUE_PLANS)
    running = q.started_job_registry.count
    chunk = Settings().plan_chunk  # the service runs with the default
    assert q.count + running >= 1000 // chunk - 2, "the jobs were enqueued, in chunks"
    state = service.http.get(f"/v1/batches/{r.json()['batch_id']}", params={"missions": 1000})
    state = state.json()
    assert state["total"] == 1000 and sum(state["counts"].values()) == 1000
    # keep the suite short: drop the rest of this batch's queued jobs, and end their missions
    # (left queued without a job, the janitor would rightly give them their jobs back)
    q.empty()
    unfinished = [m["mission_id"] for m in state["missions"] if m["status"] == "queued"]
    core_missions.mark_failed(service.redis, unfinished, "dropped by the test")
