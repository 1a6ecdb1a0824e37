"""A map's landmark table is built in the background, after the map is ready: the first
mission on a new map never waits for it, the table attaches later (once, through the
record's side state) and the next mission uses it; a failing table build fails neither the
map nor a mission. In this process (the real tasks, real redis-server, real blob folder)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest

from inprocess import InProcess, in_process
from service_helpers import mission_body
from services.core import blobgc, blobs, jobs, keys, mapcache, records
from services.mapper import landmarks

pytestmark = pytest.mark.filterwarnings("ignore:Using `httpx` with `starlette.testclient`")

BUILDS = (keys.QUEUE_MAPS, keys.QUEUE_PLANS)
"""Every queue but the landmark tables': as if no worker listened there yet."""


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Any:
    with in_process(tmp_path_factory.mktemp("lm-bg"), ("alpha", "bravo")) as s:
        yield s


def _mission(s: InProcess, name: str, tenant: str = "alpha") -> dict[str, Any]:
    """Submit ``name``'s mission as ``tenant``, run the builds and plans (not the tables),
    return its finished view."""
    r = s.client.post("/v1/missions", json=mission_body(name), headers=s.headers[tenant])
    assert r.status_code == 202, r.text
    mid = r.json()["mission_id"]
    s.run_jobs(queues=BUILDS)
    view: dict[str, Any] = s.client.get(f"/v1/missions/{mid}", headers=s.headers[tenant]).json()
    assert view["status"] == "finished", view
    return view


def _map(s: InProcess, map_id: str) -> dict[str, Any]:
    state: dict[str, Any] = s.client.get(f"/v1/maps/{map_id}", headers=s.headers["alpha"]).json()
    return state


def _tables_queued(s: InProcess) -> int:
    return int(jobs.queue(s.conn, keys.QUEUE_LANDMARKS).count)


def _same_optimum(a: dict[str, Any], b: dict[str, Any]) -> None:
    """Two receipts of one mission planned exactly, with and without the table: the same
    optimal cost and straight line (among equal-cost pixel paths the two searches may pick
    different ones, so the simplified route's numbers may differ)."""
    assert a["optimal_path_cost"] == pytest.approx(b["optimal_path_cost"], rel=1e-9, abs=2e-3)
    assert a["straight"] == b["straight"]


def test_the_first_mission_plans_before_the_table_and_the_next_one_uses_it(
    svc: InProcess,
) -> None:
    first = _mission(svc, "lm-bg-first")
    map_id = first["map_id"]
    state = _map(svc, map_id)
    assert state["status"] == "finished" and state["landmarks"] == "queued", state
    assert state["sizes"]["landmarks_bytes"] == 0
    assert _tables_queued(svc) == 1, "the table's job waits on its own queue"
    cached = mapcache.CACHE.get(svc.conn, svc.settings, map_id)
    assert cached is not None and cached.landmarks is None, "planned without the table"

    # asked again (a re-delivered build, many requests): still one job
    assert landmarks.request(svc.conn, svc.settings, map_id)
    assert _tables_queued(svc) == 1

    svc.run_jobs(queues=(keys.QUEUE_LANDMARKS,))
    state = _map(svc, map_id)
    assert state["landmarks"] == "ready" and state["landmarks_error"] is None, state
    assert state["sizes"]["landmarks_bytes"] > 100_000
    assert not landmarks.request(svc.conn, svc.settings, map_id), "built once: ready is final"
    assert _tables_queued(svc) == 0

    # the same mission by another tenant (another mission, the same map): with the table
    second = _mission(svc, "lm-bg-first", tenant="bravo")
    assert second["map_id"] == map_id and second["mission_id"] != first["mission_id"]
    now = mapcache.CACHE.get(svc.conn, svc.settings, map_id)
    assert now is not None and now.landmarks is not None, "the table was picked up"
    assert now.cmap is cached.cmap, "the class map was not decoded again"
    # exact either way: the same optimum, fewer nodes expanded
    _same_optimum(second["receipt"], first["receipt"])
    assert second["receipt"]["expanded_nodes"] < first["receipt"]["expanded_nodes"]

    # the blob collector keeps the table the record names
    time.sleep(1.1)
    digest = svc.conn.hget(keys.map_record(map_id), "blob_landmarks")
    assert digest is not None
    blobgc.collect(svc.conn, svc.settings.model_copy(update={"blobs_gc_grace_s": 1}))
    assert blobs.store(svc.settings).path(digest.decode()).is_file()


def test_a_table_job_for_a_map_that_is_gone_writes_nothing(svc: InProcess) -> None:
    view = _mission(svc, "lm-bg-gone")
    record = keys.map_record(view["map_id"])
    assert _tables_queued(svc) == 1
    svc.conn.delete(record)  # expired (or collected) before its table's turn
    svc.run_jobs(queues=(keys.QUEUE_LANDMARKS,))
    assert not svc.conn.exists(record), "no stub hash brought back"
    # side moves touch finished records only
    assert not records.side_queue(svc.conn, record, landmarks.SIDE)
    assert records.side_start(svc.conn, record, landmarks.SIDE) is None
    assert not svc.conn.exists(record)


def test_a_later_run_fences_off_an_earlier_one(svc: InProcess) -> None:
    view = _mission(svc, "lm-bg-fence")
    record = keys.map_record(view["map_id"])
    svc.run_jobs(queues=(keys.QUEUE_LANDMARKS,))
    digest = svc.conn.hget(record, "blob_landmarks")
    # a fresh map whose side is queued again by hand, two runs: only the later one attaches
    svc.conn.hdel(record, "blob_landmarks", "bytes_landmarks")
    svc.conn.hset(record, landmarks.SIDE, records.SIDE_QUEUED)
    early = records.side_start(svc.conn, record, landmarks.SIDE)
    late = records.side_start(svc.conn, record, landmarks.SIDE)
    assert early is not None and late is not None and early != late
    fields = {"blob_landmarks": digest, "bytes_landmarks": 1}
    assert not records.side_end(svc.conn, record, landmarks.SIDE, early, fields)
    assert records.side_end(svc.conn, record, landmarks.SIDE, late, fields)
    assert svc.conn.hget(record, landmarks.SIDE) == b"ready"
    assert not records.side_fail(svc.conn, record, landmarks.SIDE, "late verdict"), "final"


def test_a_failing_table_build_fails_neither_the_map_nor_its_missions(tmp_path: Path) -> None:
    with in_process(tmp_path, ("alpha", "bravo")) as s:
        first = _mission(s, "lm-bg-broken")
        map_id = first["map_id"]
        classes = s.conn.hget(keys.map_record(map_id), "blob_classes")
        assert classes is not None
        path = blobs.store(s.settings).path(classes.decode())
        good = path.read_bytes()
        path.write_bytes(b"not a GeoTIFF")  # the table's build cannot read the map
        try:
            s.run_jobs(queues=(keys.QUEUE_LANDMARKS,))
        finally:
            path.write_bytes(good)
        state = _map(s, map_id)
        assert state["status"] == "finished", state
        assert state["landmarks"] == "absent" and state["landmarks_error"], state
        assert "cannot read class map" in state["landmarks_error"], "retried, then absent"
        assert _tables_queued(s) == 0
        built = int(s.conn.hget(keys.map_record(map_id), "runs") or 0)
        # a new mission on the map plans as before, without the table
        second = _mission(s, "lm-bg-broken", tenant="bravo")
        assert second["receipt"] == first["receipt"] | {
            k: second["receipt"][k] for k in ("planning_time_s",)
        }, "planned as before: without the table"
        assert int(s.conn.hget(keys.map_record(map_id), "runs") or 0) == built, "not rebuilt"


def test_a_map_too_large_for_a_table_is_ready_without_one(tmp_path: Path) -> None:
    with in_process(tmp_path, ("alpha",), landmarks_max_bytes=0) as s:
        view = _mission(s, "lm-bg-large")
        state = _map(s, view["map_id"])
        assert state["status"] == "finished" and state["landmarks"] == "absent", state
        assert _tables_queued(s) == 0, "no job for a table that would not be kept"
