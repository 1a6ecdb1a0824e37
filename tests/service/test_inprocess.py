"""The fast layer: the API (TestClient) and the real tasks run in this process (RQ's
SimpleWorker) on a real redis-server; the record state machine, the blob store, the
stored-bytes quota and the janitor's verdicts, without starting a single subprocess but
Redis."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pytest
from rq.job import JobStatus
from rq.serializers import JSONSerializer

from inprocess import InProcess, in_process
from service_helpers import BBOX, GOAL, START, mission_body, weights_for
from services.core import blobs, janitor, jobs, keys, missions, records, routefiles, tenants
from services.core.status import FAILED, FINISHED, RUNNING

pytestmark = pytest.mark.filterwarnings("ignore:Using `httpx` with `starlette.testclient`")


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Any:
    with in_process(tmp_path_factory.mktemp("inproc"), ("alpha", "bravo")) as s:
        yield s


def _post(s: InProcess, path: str, body: Any, tenant: str = "alpha") -> Any:
    return s.client.post(path, json=body, headers=s.headers[tenant])


def _get(s: InProcess, path: str, tenant: str = "alpha") -> Any:
    return s.client.get(path, headers=s.headers[tenant])


def test_a_mission_runs_end_to_end_with_its_bytes_outside_redis(svc: InProcess) -> None:
    r = _post(svc, "/v1/missions", mission_body("inproc-e2e"))
    assert r.status_code == 202, r.text
    mid = r.json()["mission_id"]
    svc.run_jobs()
    done = _get(svc, f"/v1/missions/{mid}").json()
    assert done["status"] == "finished", done
    plan = _get(svc, f"/v1/missions/{mid}/route.plan")
    assert plan.status_code == 200 and json.loads(plan.content)["fileType"] == "Plan"
    record = svc.conn.hgetall(keys.mission_record(mid))
    stored = record[routefiles.field(0, ".plan").encode()].decode()  # on its first request
    assert hashlib.sha256(plan.content).hexdigest() == stored, "content addressed"
    blobs_dir = svc.settings.blobs_dir
    assert blobs_dir is not None and (blobs_dir / stored[:2] / stored).is_file()
    state = _get(svc, f"/v1/maps/{done['map_id']}").json()
    assert state["sizes"]["landmarks_bytes"] > 100_000
    # Redis keeps small records only: the map's landmark table and the route are blobs
    key, size = svc.largest_value()
    print(f"\nlargest Redis key {key}: {size} bytes")
    assert size < 64 * 1024, (key, size)
    assert svc.conn.zscore(keys.LIVE, keys.mission_record(mid)) is None, "ended: not live"
    encoding = svc.conn.object("encoding", keys.mission_record(mid))
    sizes = {f.decode(): len(v) for f, v in record.items()}
    assert encoding in (b"ziplist", b"listpack"), f"one compact list (HASH_ENCODING): {sizes}"


def test_every_transition_is_a_compare_and_set_on_the_runs_token(svc: InProcess) -> None:
    rec = keys.check_record("chk-" + "a" * 32)
    fields = {"request": "{}", tenants.FIELD: "alpha"}
    assert records.file(svc.conn, rec, fields, 600)
    assert not records.file(svc.conn, rec, fields, 600), "filed once"
    assert svc.conn.ttl(rec) > 0 and svc.conn.hget(rec, tenants.FIELD) == b"alpha"
    first = records.start(svc.conn, rec)
    second = records.start(svc.conn, rec)  # a retry took over while the first still ran
    assert first is not None and second is not None and first.token != second.token
    assert not records.end(svc.conn, rec, first.token, FINISHED, {"result": '"late"'})
    assert records.end(svc.conn, rec, second.token, FINISHED, {"result": '"ok"'}, 600)
    # terminal states are never overwritten: not by a verdict, a late run or a new start
    assert not records.fail(svc.conn, rec, "a late verdict")
    assert not records.end(svc.conn, rec, second.token, FAILED, {"error": "again"})
    assert records.start(svc.conn, rec) is None
    row = svc.conn.hmget(rec, ["status", "result", "runs"])
    assert row == [b"finished", b'"ok"', b"2"]
    # a horse whose run the janitor failed is fenced off too
    rec2 = keys.check_record("chk-" + "b" * 32)
    records.file(svc.conn, rec2, fields, 600)
    run = records.start(svc.conn, rec2)
    assert run is not None and records.fail(svc.conn, rec2, "its worker died")
    assert not records.end(svc.conn, rec2, run.token, FINISHED, {"result": "{}"})
    assert svc.conn.hmget(rec2, ["status", "error"]) == [b"failed", b"its worker died"]
    # filed again (a failed check is checked again): a new record under the same id
    assert records.file(svc.conn, rec2, fields, 600, again_when=frozenset({FAILED}))
    assert svc.conn.hget(rec2, "status") == b"queued" and svc.conn.hget(rec2, "error") is None


def test_reads_are_pure_and_the_janitor_is_the_only_healer(svc: InProcess) -> None:
    """A job RQ failed while its failure callback never ran: readers report the record as it
    is (running) and write nothing; the janitor's sweep fails it with the job's reason."""
    mid = "msn-" + "c" * 32
    rec = keys.mission_record(mid)
    svc.conn.hset(
        rec,
        mapping={
            "request": "{}",
            "map_id": "map-x",
            "status": "queued",
            "seq": 1,
            tenants.FIELD: "alpha",
            "created_at": 1.0,
        },
    )
    svc.conn.zadd(keys.LIVE, {rec: 1.0})
    svc.conn.zadd(keys.missions_by_status("alpha", "queued"), {mid: 1})
    run = records.start(svc.conn, rec, index=missions.index(mid))
    assert run is not None
    job = jobs.AllowlistJob.create(
        jobs.PLAN_MISSION,
        args=[mid, "map-x"],
        id=mid,
        connection=svc.conn,
        serializer=JSONSerializer,
        origin=keys.QUEUE_PLANS,
        status=JobStatus.FAILED,
    )
    job.save()
    before = svc.conn.hgetall(rec)
    for _ in range(3):
        view = _get(svc, f"/v1/missions/{mid}").json()
        assert view["status"] == RUNNING
        assert _get(svc, "/v1/missions").status_code == 200
    assert svc.conn.hgetall(rec) == before, "reading wrote to the record"
    assert janitor.verdicts(svc.conn, svc.settings) >= 1
    assert _get(svc, f"/v1/missions/{mid}").json()["status"] == FAILED
    assert svc.conn.zscore(keys.missions_by_status("alpha", "failed"), mid) is not None
    assert svc.conn.zscore(keys.missions_by_status("alpha", "running"), mid) is None
    assert not records.end(svc.conn, rec, run.token, FINISHED, {}), "the late horse is fenced"


def _maps_body(i: int) -> dict[str, Any]:
    return {"bbox": BBOX, "gsd_m": 1.0, "weights": weights_for(f"flood-{i}")}


def test_a_tenant_flood_is_refused_by_its_stored_bytes_quota(tmp_path: Path) -> None:
    """30 distinct maps and a batch of 500 missions on 500 maps from one key: the tenant's
    quota refuses them (429 + Retry-After, never a 500) before any build is queued, while
    another tenant is served; Redis stays small."""
    quota = 60_000_000
    with in_process(tmp_path, ("flood", "calm"), max_stored_bytes=quota) as s:
        base = s.memory()
        codes = [_post(s, "/v1/maps", _maps_body(i), "flood").status_code for i in range(30)]
        accepted = codes.count(202)
        assert set(codes) <= {202, 429} and 1 <= accepted < 30, codes
        assert codes[accepted:] == [429] * (30 - accepted), (
            "refused from the first that did not fit"
        )
        over = _post(s, "/v1/maps", _maps_body(99), "flood")
        assert int(over.headers["Retry-After"]) >= 1
        assert "max_stored_bytes" in over.json()["detail"]
        batch = {
            "missions": [
                mission_body(f"flood-batch-{i}", start=START, goal=GOAL) for i in range(500)
            ]
        }
        r = _post(s, "/v1/batches", batch, "flood")
        assert r.status_code == 429, r.text
        queued = jobs.queue(s.conn, keys.QUEUE_MAPS).count
        assert queued == accepted, "nothing of a refused request was queued"
        stored = int(s.conn.get(keys.stored_total("flood")) or 0)
        assert stored <= quota
        # the other tenant is served
        calm = _post(s, "/v1/missions", mission_body("calm-one"), "calm")
        assert calm.status_code == 202, calm.text
        grown = s.memory() - base
        print(
            f"\nflood: {accepted} of 30 maps accepted, batch of 500 refused; Redis grew "
            f"{grown / 1e6:.2f} MB; the tenant holds {stored / 1e6:.1f} of {quota / 1e6:.0f} MB"
        )
        assert grown < 5_000_000


def test_replays_keep_their_metrics_in_a_blob_and_datasets_meet_the_row_limit(
    tmp_path: Path,
) -> None:
    """A replay's metrics are a blob its record names (the API answers as before); a
    server-side track dataset over ``max_tracks_rows`` parsed rows fails the replay with a
    reason naming the dataset and the setting, never the server's path."""
    from service_helpers import tracks_csv

    tracks_dir = tmp_path / "tracks"
    tracks_dir.mkdir()
    (tracks_dir / "crowd.csv").write_bytes(tracks_csv(4, 90))  # 360 rows
    with in_process(tmp_path, ("alpha",), tracks_dir=tracks_dir, max_tracks_rows=200) as s:
        r = _post(s, "/v1/missions", mission_body("inproc-replay"))
        mid = r.json()["mission_id"]
        s.run_jobs()
        url = f"/v1/missions/{mid}/replays"
        small = tracks_csv(2, 60)  # 120 rows
        up = s.client.post(
            url,
            data={"strategy": "dynamic"},
            files={"tracks": ("t.csv", small)},
            headers=s.headers["alpha"],
        )
        big = s.client.post(
            url, data={"strategy": "static", "dataset": "crowd"}, headers=s.headers["alpha"]
        )
        assert up.status_code == 202 and big.status_code == 202, (up.text, big.text)
        s.run_jobs()
        done = _get(s, f"/v1/replays/{up.json()['replay_id']}").json()
        assert done["status"] == "finished", done
        assert done["metrics"]["strategy"] == "dynamic" and done["metrics"]["frames"] > 0
        record = s.conn.hgetall(keys.replay_record(up.json()["replay_id"]))
        assert b"metrics" not in record, "the metrics are not in Redis"
        stored = blobs.store(s.settings).get(record[b"blob_metrics"].decode())
        assert json.loads(stored) == done["metrics"]
        size = s.conn.memory_usage(keys.replay_record(up.json()["replay_id"]))
        print(f"\nreplay metrics: {len(stored)} bytes in a blob; the record: {size} bytes")
        failed = _get(s, f"/v1/replays/{big.json()['replay_id']}").json()
        assert failed["status"] == "failed", failed
        assert "track dataset 'crowd'" in failed["error"], failed["error"]
        assert "more than 200 rows" in failed["error"] and "max_tracks_rows" in failed["error"]
        assert str(tracks_dir) not in failed["error"], "no server path in the answer"
