"""Throughput without losing anything: the in-process runner, batches in chunks with a record
of their own, and the files rendered on first request.

The jobs run in the workers' own runner (no fork per job); a job that raises, and a worker
process killed in the middle of a chunk, still leave every mission with exactly one final
state, and the batch's counts -- kept by the missions' own transitions -- right.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import geojson_validator
import numpy as np
import pytest
from PIL import Image
from rq.registry import StartedJobRegistry
from rq.serializers import JSONSerializer

from inprocess import InProcess, in_process
from readers import MavsdkImporter, kml_errors
from saferoute import export
from saferoute.export import preview
from saferoute.fence import DEFAULT_BUFFER_M, corridor
from service_helpers import GOAL, REPO, START, mission_body
from services.core import janitor, jobs, keys, routefiles

pytestmark = pytest.mark.filterwarnings("ignore:Using `httpx` with `starlette.testclient`")

CHUNK = 10


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Any:
    tmp = tmp_path_factory.mktemp("throughput")
    with in_process(tmp, ("alpha",), plan_chunk=CHUNK, job_retries=1) as s:
        yield s


def _bodies(name: str, n: int, **overrides: Any) -> list[dict[str, Any]]:
    """``n`` distinct missions over one map (a grid of goals near GOAL)."""
    return [
        mission_body(
            name,
            goal={"lat": round(GOAL["lat"] - 0.00003 * (i % 40), 7), "lon": GOAL["lon"]},
            start={"lat": START["lat"], "lon": round(START["lon"] + 0.0001 * (i // 40), 7)},
            **overrides,
        )
        for i in range(n)
    ]


def _batch(s: InProcess, bodies: list[dict[str, Any]]) -> dict[str, Any]:
    r = s.client.post("/v1/batches", json={"missions": bodies}, headers=s.headers["alpha"])
    assert r.status_code == 202, r.text
    accepted: dict[str, Any] = r.json()
    return accepted


def _state(s: InProcess, batch_id: str, **params: Any) -> dict[str, Any]:
    r = s.client.get(f"/v1/batches/{batch_id}", params=params, headers=s.headers["alpha"])
    assert r.status_code == 200, r.text
    state: dict[str, Any] = r.json()
    return state


def _prime(s: InProcess, name: str) -> None:
    """Build the test's map (a mission of its own on it), so a batch's jobs are enqueued by
    its POST."""
    body = mission_body(name, goal={"lat": 60.1690, "lon": 24.9400})  # not one of _bodies'
    r = s.client.post("/v1/missions", json=body, headers=s.headers["alpha"])
    s.run_jobs()
    mid = r.json()["mission_id"]
    assert s.conn.hget(keys.mission_record(mid), "status") == b"finished"


def _statuses(s: InProcess, ids: list[str]) -> dict[str, str]:
    with s.conn.pipeline() as pipe:
        for m in ids:
            pipe.hget(keys.mission_record(m), "status")
        return {m: (st or b"gone").decode() for m, st in zip(ids, pipe.execute(), strict=True)}


def _counter(s: InProcess, name: str) -> int:
    return int(s.conn.hget(keys.METRIC_COUNTERS, name) or 0)


def test_a_chunked_batch_keeps_per_mission_results_and_failures(svc: InProcess) -> None:
    _prime(svc, "chunks")
    bodies = _bodies("chunks", 23)
    bodies[4]["start"] = {"lat": 60.1640, "lon": 24.9380}  # off the map: that mission's answer
    finished_before = _counter(svc, "missions_finished")
    accepted = _batch(svc, bodies)
    ids, batch_id = accepted["mission_ids"], accepted["batch_id"]
    q = jobs.queue(svc.conn, keys.QUEUE_PLANS)
    assert q.count == 3, "23 missions on one map: 3 jobs of up to 10"
    chunk = svc.conn.hget(keys.mission_record(ids[0]), "job")
    assert chunk is not None and chunk.decode().startswith("chk-")
    queued = _state(svc, batch_id)
    assert queued["status"] == "queued" and queued["counts"]["queued"] == 23
    svc.run_jobs()
    state = _state(svc, batch_id, missions=30)
    assert state["status"] == "finished" and state["progress"] == 1.0
    assert state["counts"] == {"queued": 0, "running": 0, "finished": 22, "failed": 1}
    by_id = {m["mission_id"]: m for m in state["missions"]}
    assert len(by_id) == 23 and state["next_cursor"] is None
    assert by_id[ids[4]]["status"] == "failed" and "off the map" in by_id[ids[4]]["error"]
    assert all(by_id[m]["status"] == "finished" for m in ids if m != ids[4])
    assert _counter(svc, "missions_finished") - finished_before == 22, "one result each"
    page = _state(svc, batch_id, missions=10, cursor=20)
    assert [m["mission_id"] for m in page["missions"]] == ids[20:] and page["next_cursor"] is None
    # the same batch again: the same record, counted once
    again = _batch(svc, bodies)
    assert again["batch_id"] == batch_id and again["created"] == 0
    assert _state(svc, batch_id)["counts"]["finished"] == 22


def test_a_mission_that_raises_fails_alone_and_its_chunk_goes_on(svc: InProcess) -> None:
    """A corrupt record makes one mission raise (not a planning answer: a bug's stand-in).
    The others of its chunk finish; the job raises at its end and is retried for that one
    mission only; once no retry is left the failure callback fails it, with the reason."""
    _prime(svc, "raises")
    accepted = _batch(svc, _bodies("raises", 12))
    ids, batch_id = accepted["mission_ids"], accepted["batch_id"]
    bad = ids[3]
    svc.conn.hset(keys.mission_record(bad), "request", "{not json")
    svc.run_jobs()
    statuses = _statuses(svc, ids)
    assert statuses[bad] == "failed" and all(statuses[m] == "finished" for m in ids if m != bad)
    error = svc.conn.hget(keys.mission_record(bad), "error")
    assert error is not None and b"ChunkError" in error and b"JSONDecodeError" in error, error
    runs = {m: int(svc.conn.hget(keys.mission_record(m), "runs") or 0) for m in ids}
    assert runs[bad] == 2, "the first run and the one retry"
    assert all(runs[m] == 1 for m in ids if m != bad), "the retry left the ended ones alone"
    state = _state(svc, batch_id)
    assert state["counts"] == {"queued": 0, "running": 0, "finished": 11, "failed": 1}
    assert state["status"] == "finished"


def test_a_worker_killed_mid_chunk_loses_nothing(svc: InProcess, tmp_path: Path) -> None:
    """A real worker process (the runner, no fork) is SIGKILLed while it plans a chunk; the
    janitor finds the chunk abandoned and re-queues it; the retry plans exactly the missions
    left. Each mission ends once, and the batch's counts are right."""
    _prime(svc, "killed")
    n = 60
    accepted = _batch(svc, _bodies("killed", n))
    ids, batch_id = accepted["mission_ids"], accepted["batch_id"]
    finished_before = _counter(svc, "missions_finished")
    log = (tmp_path / "worker.log").open("wb")
    worker = subprocess.Popen(
        [sys.executable, "-m", "services.worker", "plans"],
        cwd=REPO,
        env=dict(os.environ),
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            ended = [m for m, st in _statuses(svc, ids).items() if st in ("finished", "failed")]
            if len(ended) >= 3:
                break
            assert worker.poll() is None, (tmp_path / "worker.log").read_text()
            time.sleep(0.005)
        worker.send_signal(signal.SIGKILL)
        worker.wait()
    finally:
        if worker.poll() is None:
            worker.kill()
            worker.wait()
        log.close()
    left = [m for m, st in _statuses(svc, ids).items() if st not in ("finished", "failed")]
    assert 0 < len(left) < n, f"killed mid-batch ({len(left)} left)"
    assert _state(svc, batch_id)["status"] == "running"
    # the dead worker's heartbeat "expires" (planted: RQ waits interval + 60 s for it)
    registry = StartedJobRegistry(
        keys.QUEUE_PLANS,
        connection=svc.conn,
        job_class=jobs.AllowlistJob,
        serializer=JSONSerializer,
    )
    members = svc.conn.zrange(registry.key, 0, -1)
    assert members, "the chunk it ran is in the started registry"
    for member in members:
        svc.conn.zadd(registry.key, {member: time.time() - 1})
    swept = janitor.sweep(svc.conn, svc.settings)
    assert swept.abandoned >= 1
    svc.run_jobs()
    statuses = _statuses(svc, ids)
    assert all(st == "finished" for st in statuses.values()), statuses
    assert _counter(svc, "missions_finished") - finished_before == n, "one result per mission"
    runs = [int(svc.conn.hget(keys.mission_record(m), "runs") or 0) for m in ids]
    assert max(runs) <= 2 and runs.count(2) <= 1, "only the mission cut short ran twice"
    state = _state(svc, batch_id)
    assert state["status"] == "finished"
    assert state["counts"] == {"queued": 0, "running": 0, "finished": n, "failed": 0}
    print(f"\nworker killed with {len(left)} of {n} missions left; all {n} finished once")


def test_files_are_rendered_on_their_first_request(svc: InProcess) -> None:
    """The worker stores the route documents only; each file is rendered on its first GET,
    stored and named in the record, and served from the store after -- the library's own
    rendering of the route, the primary's GeoJSON and KML with the alternatives, its .plan
    with the corridor."""
    body = mission_body("lazy", alternatives=3)
    r = svc.client.post("/v1/missions", json=body, headers=svc.headers["alpha"])
    mid = r.json()["mission_id"]
    svc.run_jobs()
    record = keys.mission_record(mid)
    assert json.loads(svc.conn.hget(record, "files") or b"") == {}, "the route document only"
    assert set(export.FORMATS) == routefiles.LAZY
    doc = json.loads(
        svc.client.get(f"/v1/missions/{mid}/route.json", headers=svc.headers["alpha"]).content
    )
    mission = routefiles.mission_of(doc)
    view = svc.client.get(f"/v1/missions/{mid}", headers=svc.headers["alpha"]).json()
    assert len(view["alternatives"]) == 3, view
    alts = [
        routefiles.mission_of(
            svc.client.get(
                f"/v1/missions/{mid}/alternatives/{i}/route.json", headers=svc.headers["alpha"]
            ).json()
        )
        for i in (1, 2)
    ]
    got: dict[str, bytes] = {}
    for ext in sorted(routefiles.LAZY):
        assert svc.conn.hget(record, routefiles.field(0, ext)) is None, "not rendered yet"
        first = svc.client.get(f"/v1/missions/{mid}/route{ext}", headers=svc.headers["alpha"])
        assert first.status_code == 200, (ext, first.text)
        assert first.headers["content-type"].startswith(export.media_type(ext).split(";")[0])
        assert svc.conn.hget(record, routefiles.field(0, ext)) is not None, "stored, named"
        again = svc.client.get(f"/v1/missions/{mid}/route{ext}", headers=svc.headers["alpha"])
        assert again.content == first.content, "served from the store"
        got[ext] = first.content
    assert got[".waypoints"] == export.to_bytes(mission, ".waypoints")
    fence = corridor(mission.waypoints, DEFAULT_BUFFER_M)
    assert got[".plan"] == export.to_bytes(mission, ".plan", fence=fence)
    for ext in (".geojson", ".kml"):
        assert got[ext] == export.to_bytes(mission, ext, alternatives=alts), ext
    alt_kml = svc.client.get(
        f"/v1/missions/{mid}/alternatives/1/route.kml", headers=svc.headers["alpha"]
    )
    assert alt_kml.content == export.to_bytes(alts[0], ".kml"), "an alternative: alone"
    for ext in (".oi.json", ".fb.json"):  # the same document as the library's (keys)
        assert set(json.loads(got[ext])) == set(json.loads(export.to_bytes(mission, ext)))
    assert got[".kmz"].startswith(b"PK"), "a zip"
    # the PNG is drawn over the mission's map (read back from the blob store) with its path
    cmap = routefiles.map_of(svc.conn, svc.settings, doc["map_id"])
    path = np.asarray(doc["pixel_path"])
    drawn = preview.render(mission, cmap, path, routefiles.zones_of(doc))
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(got[".png"])).convert("RGB")), drawn)
    bare = preview.render(mission, cmap)  # without the path: differs where the route runs
    assert not np.array_equal(drawn, bare)
    with MavsdkImporter() as importer:
        assert len(importer.import_text(got[".waypoints"].decode(), "waypoints").mission) >= 4
    # the context's files are the stored ones, loaded by the pilots' tools' readers
    plan = svc.client.get(f"/v1/missions/{mid}/route.plan", headers=svc.headers["alpha"])
    with MavsdkImporter() as importer:
        assert len(importer.import_text(plan.text, "plan").mission) >= 3
    kml = svc.client.get(f"/v1/missions/{mid}/route.kml", headers=svc.headers["alpha"])
    assert kml_errors(kml.content) == []
    geo = json.loads(
        svc.client.get(f"/v1/missions/{mid}/route.geojson", headers=svc.headers["alpha"]).content
    )
    assert geojson_validator.validate_structure(geo, check_crs=True) == {}
