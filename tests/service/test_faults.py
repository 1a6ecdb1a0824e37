"""Fault injection: nothing accepted is lost while workers die and Redis restarts.

The whole service runs for real (API, mapper, landmarks worker, two plans workers, the janitor)
on its own redis-server with AOF and a blob folder of its own. While 240 missions are submitted,
worker processes (each runs its jobs in its own process: services.core.runner) are SIGKILLed at
random, mid-job or between jobs (MIN_KILLS at the least, MIN_MID_JOB_KILLS of them mid-job), and
redis-server is SIGKILLed and restarted from its AOF twice. Invariants:

- lost == 0: every accepted mission reaches exactly one final state (finished or failed with
  its reason) within BOUND_S of its acceptance;
- no duplicate results: one record per accepted mission, each in exactly one status index,
  and the "finished" counter (incremented with each stored result) equals the finished count;
- the map's landmark table, built in the background while its worker may be killed too,
  ends ready or absent, never left building;
- every finished route loads in the real readers (MAVSDK for .plan and .waypoints,
  pymavlink, the OGC KML schema, geojson-validator).

The harness prints the kills, how long a killed worker took to serve again, the exit codes
the supervisor saw, and accepted / finished / failed (reasons) / lost / max time to final.
"""

from __future__ import annotations

import json
import os
import random
import signal
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any, NamedTuple

import geojson_validator
import httpx
import pytest
from redis import Redis
from redis.exceptions import RedisError
from rq.utils import utcparse

from readers import MavsdkImporter, kml_errors, pymavlink_load
from service_helpers import BBOX, KEY_A, START, api_keys_setting, weights_for
from services.core import keys
from services.core.redis_server import RedisServer, free_port
from services.core.settings import Settings
from services.up import Child, Supervisor

MISSIONS = 240
SEED = 6
BOUND_S = 300.0
"""Acceptance -> final state, for every mission: queueing behind up to 240 missions on two
workers that keep dying (~2 min) plus the janitor's abandonment bound (120 s)."""
MIN_KILLS = 20
"""SIGKILLs of workers (plans workers, the mapper) a run makes at the least."""
MIN_MID_JOB_KILLS = 5
"""Of them, SIGKILLs of a plans worker running a job (15 of 20 in a run here)."""
TERMINAL = ("finished", "failed")
PASSWORD = "fault-harness-redis-password"


def _goal(i: int) -> dict[str, float]:
    """240 distinct goals on a 16 x 15 grid inside BBOX (one shared map)."""
    return {
        "lat": round(60.1685 + (i % 16) * 0.0002, 6),
        "lon": round(24.9400 + (i // 16) * 0.0003, 6),
    }


class Serving(NamedTuple):
    """A plans worker as RQ has it registered."""

    state: str
    born: float
    """Its registration [epoch s]."""
    jobs: frozenset[str]
    """The jobs it is running."""


class Chaos(threading.Thread):
    """Every 0.7-2 s SIGKILLs the mapper or the landmarks worker (5 %) or a plans worker: one
    running a job when there is one (its RQ state ``busy``: a kill mid-job), else an idle
    one that is serving; never one still starting (killing those would only test restarts),
    nor a worker or the mapper running a job a kill interrupted before (the retry of a
    killed job or map build waits out the abandonment bound once, as BOUND_S allows for, not
    again and again)."""

    def __init__(self, sup: Supervisor, rng: random.Random, redis_url: str) -> None:
        super().__init__(daemon=True)
        self.sup, self.rng = sup, rng
        self.conn = Redis.from_url(redis_url, socket_timeout=1)  # reconnects by itself
        self.stop = threading.Event()
        self.kills: Counter[str] = Counter()
        self.rounds = 0
        self.blind = 0
        """Rounds that found no plans worker serving (all restarting, or Redis away)."""
        self.interrupted: set[str] = set()
        """The jobs killed mid-job."""
        self.killed_at: dict[str, float] = {}  # child name -> when its last run was killed
        self.restarts_s: list[float] = []
        """Per killed plans worker: from the kill to its successor's registration [s]."""
        self.error: BaseException | None = None

    def _serving(self, queue: str = keys.QUEUE_PLANS) -> dict[int, Serving]:
        """pid -> the workers of ``queue`` RQ has registered, read from its registry of the
        queue's workers. (A scan of ``rq:worker:plans.*`` finds each worker's
        ``...:executions`` set too, while it runs a job and up to 70 s after it died
        mid-job: taken for a worker, its name hid every worker for that long.)"""
        try:
            names = [m.decode() for m in self.conn.smembers(f"rq:workers:{queue}")]
            with self.conn.pipeline(transaction=False) as pipe:
                for name in names:
                    pipe.hmget(name, ["state", "birth"])
                    pipe.smembers(f"{name}:executions")
                rows = pipe.execute()
        except RedisError:  # Redis may be the one killed just now
            return {}
        out = {}
        for name, (state, birth), runs in zip(names, rows[::2], rows[1::2], strict=True):
            if state is not None and birth is not None:
                jobs = frozenset(r.decode().rsplit(":", 1)[0] for r in runs)
                born = utcparse(birth.decode()).timestamp()
                out[int(name.rsplit(".", 1)[1])] = Serving(state.decode(), born, jobs)
        return out

    def _pick(self) -> tuple[Child, str, frozenset[str]] | None:
        """A plans worker running a job, looked for during up to a second (jobs are short),
        else a serving idle one; None while every one is still starting."""
        deadline = time.monotonic() + 1.0
        while True:
            serving = self._serving()
            live = [
                (k, serving[k.proc.pid])
                for k in self.sup.kids
                if k.name.startswith("plans")
                and k.proc is not None
                and k.proc.poll() is None
                and k.proc.pid in serving
            ]
            for k, w in live:
                if k.name in self.killed_at:  # its successor is serving
                    self.restarts_s.append(w.born - self.killed_at.pop(k.name))
            busy = [
                (k, w)
                for k, w in live
                if w.state == "busy" and w.jobs and not w.jobs & self.interrupted
            ]
            if busy:
                kid, w = self.rng.choice(busy)
                return kid, "plans busy", w.jobs
            if time.monotonic() > deadline or self.stop.is_set():
                idle = [k for k, w in live if w.state != "busy"]
                return (self.rng.choice(idle), "plans idle", frozenset()) if idle else None
            time.sleep(0.005)

    def enough(self) -> bool:
        total = sum(self.kills.values())
        return total >= MIN_KILLS and self.kills["plans busy"] >= MIN_MID_JOB_KILLS

    def summary(self) -> str:
        return (
            f"{dict(self.kills)} in {self.rounds} rounds, {self.blind} with no plans worker "
            f"serving (at least {MIN_KILLS} kills, {MIN_MID_JOB_KILLS} mid-job)"
        )

    def run(self) -> None:
        try:
            self._rounds()
        except BaseException as exc:  # the harness fails with it, not with "too few kills"
            self.error = exc
            raise

    def _rounds(self) -> None:
        while not self.stop.wait(self.rng.uniform(0.7, 2.0)):
            self.rounds += 1
            jobs: frozenset[str] = frozenset()
            if self.rng.random() < 0.05:
                what, queue = self.rng.choice(
                    [("mapper", keys.QUEUE_MAPS), ("landmarks", keys.QUEUE_LANDMARKS)]
                )
                kid = next(k for k in self.sup.kids if k.name == what)
                mapper = self._serving(queue).get(kid.proc.pid if kid.proc else 0)
                jobs = mapper.jobs if mapper is not None else frozenset()
                if jobs & self.interrupted:  # the retry of a build a kill interrupted
                    continue
            else:
                picked = self._pick()
                if picked is None:
                    self.blind += 1
                    continue
                kid, what, jobs = picked
            if kid.proc is None or kid.proc.poll() is not None:
                continue
            try:
                os.kill(kid.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                continue
            self.kills[what] += 1
            self.interrupted |= jobs
            if kid.name.startswith("plans"):
                self.killed_at[kid.name] = time.time()


@pytest.mark.slow
def test_nothing_accepted_is_lost_while_workers_and_redis_die(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = random.Random(SEED)
    redis = RedisServer(
        port=free_port(),
        password=PASSWORD,
        appendonly=True,
        data_dir=tmp_path / "redis",
    ).start()
    logs = tmp_path / "logs"
    logs.mkdir()
    port = free_port()
    env = {
        **{k: v for k, v in os.environ.items() if not k.startswith("SAFEROUTE_")},
        "REDIS_URL": redis.url,
        "SAFEROUTE_API_KEYS": api_keys_setting(),
        "SAFEROUTE_RATE_LIMIT_PER_MIN": "0",
        # a blob folder of its own: its janitor collects what this Redis names no more
        "SAFEROUTE_BLOBS_DIR": str(tmp_path / "blobs"),
        "PYTHONUNBUFFERED": "1",
    }
    py = sys.executable
    kids = [
        Child("api", [py, "-m", "services.api", "--host", "127.0.0.1", "--port", str(port)], False),
        Child("mapper", [py, "-m", "services.mapper"], True),
        Child("landmarks", [py, "-m", "services.mapper", "--landmarks"], True),
        Child("plans-1", [py, "-m", "services.worker", "plans"], True),
        Child("plans-2", [py, "-m", "services.worker", "plans"], True),
        Child("janitor", [py, "-m", "services.core.janitor"], True),
    ]
    sup = Supervisor(kids, env, max_restarts=10_000, log_dir=logs)
    url = f"http://127.0.0.1:{port}"
    http = httpx.Client(base_url=url, timeout=10, headers={"X-API-Key": KEY_A})
    chaos = Chaos(sup, rng, redis.url)
    accepted: dict[str, float] = {}
    final_at: dict[str, float] = {}
    restarts: list[float] = []
    try:
        sup.start_all()
        _wait_ready(http, sup)

        def supervise_until(t_end: float) -> None:
            while time.monotonic() < t_end:
                problem = sup.check()
                assert problem is None, problem
                time.sleep(0.1)

        for i in range(MISSIONS):
            body = {
                "start": START,
                "goal": _goal(i),
                "bbox": BBOX,
                "weights": weights_for("faults"),
            }
            mission_id = _submit(http, sup, body)
            accepted[mission_id] = time.monotonic()
            if i == 0:
                # the missions' one map is built before the chaos starts, so the chaos is
                # spent on plans (a build cut short frees its lease within
                # SAFEROUTE_MAP_LOCK_TTL_S and is retried: tests/service/test_map_lock.py)
                _wait_map_built(http, sup, mission_id)
                chaos.start()
            if i in (MISSIONS // 3, 2 * MISSIONS // 3):  # Redis dies, comes back from its AOF
                redis.kill()
                supervise_until(time.monotonic() + 1.0)
                redis.start()
                restarts.append(time.monotonic())
            sup.check()
            time.sleep(0.05)
        # chaos goes on after the last submission: 10 s, and until it has killed MIN_KILLS
        # times, MIN_MID_JOB_KILLS of them mid-job (a fast run must not pass with less chaos
        # than the harness promises)
        t_min = time.monotonic() + 10.0
        while time.monotonic() < t_min or not chaos.enough():
            assert chaos.error is None, f"the chaos thread failed: {chaos.error!r}"
            assert time.monotonic() < t_min + 120, f"chaos killed only {chaos.summary()}"
            supervise_until(time.monotonic() + 0.5)
        chaos.stop.set()
        chaos.join()

        deadline = max(accepted.values()) + BOUND_S
        while len(final_at) < len(accepted) and time.monotonic() < deadline:
            for m in _listing(http):
                if m["status"] in TERMINAL and m["mission_id"] not in final_at:
                    final_at[m["mission_id"]] = time.monotonic()
            supervise_until(time.monotonic() + 0.5)
        states = {m["mission_id"]: m for m in _listing(http)}
        table = _wait_table_final(http, sup, next(iter(accepted)))
        _check_and_report(
            http, redis, accepted, final_at, states, chaos, sup, restarts, tmp_path, capsys
        )
        with capsys.disabled():
            print(f"  the map's landmark table: {table}")
        # through crashes and reconnects no process logged the Redis password or a key
        for log in logs.glob("*.log"):
            text = log.read_text(errors="replace")
            assert PASSWORD not in text and KEY_A not in text, log.name
    finally:
        chaos.stop.set()
        sup.stop_all()
        http.close()
        redis.stop()


def _wait_ready(http: httpx.Client, sup: Supervisor) -> None:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        assert sup.check() is None
        try:
            r = http.get("/readyz")
            if r.status_code == 200 and r.json()["workers"]["plans"] == 2:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise AssertionError("the service did not become ready")


def _wait_map_built(http: httpx.Client, sup: Supervisor, mission_id: str) -> None:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        assert sup.check() is None
        mission = http.get(f"/v1/missions/{mission_id}").json()
        if mission.get("map_id"):
            built = http.get(f"/v1/maps/{mission['map_id']}").json()
            if built["status"] == "finished":
                return
            assert built["status"] != "failed", built
        time.sleep(0.2)
    raise AssertionError("the missions' map was not built in 120 s")


def _wait_table_final(http: httpx.Client, sup: Supervisor, mission_id: str) -> str:
    """The missions' map's landmark table state once final (ready or absent): a table job
    killed or cut off from Redis is retried or failed like any job, never left building."""
    deadline = time.monotonic() + BOUND_S
    state = "?"
    while time.monotonic() < deadline:
        assert sup.check() is None
        map_id = http.get(f"/v1/missions/{mission_id}").json()["map_id"]
        state = http.get(f"/v1/maps/{map_id}").json()["landmarks"]
        if state in ("ready", "absent"):
            return str(state)
        time.sleep(0.5)
    raise AssertionError(f"the map's landmark table was still {state!r} after {BOUND_S:.0f} s")


def _submit(http: httpx.Client, sup: Supervisor, body: dict[str, Any]) -> str:
    """POST until accepted: 503 (Redis away) and dropped connections are retried; any other
    answer is a failure. Resubmitting is safe: the mission id is the request's address."""
    for _ in range(600):
        try:
            r = http.post("/v1/missions", json=body)
        except httpx.HTTPError:
            r = None
        if r is not None and r.status_code == 202:
            mission_id: str = r.json()["mission_id"]
            return mission_id
        assert r is None or r.status_code == 503, (r.status_code, r.text)
        sup.check()
        time.sleep(0.2)
    raise AssertionError("a mission was never accepted")


def _listing(http: httpx.Client) -> list[dict[str, Any]]:
    for _ in range(100):
        try:
            r = http.get("/v1/missions", params={"limit": 500})
            if r.status_code == 200:
                items: list[dict[str, Any]] = r.json()["items"]
                return items
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise AssertionError("the listing did not answer")


def _check_and_report(
    http: httpx.Client,
    redis: RedisServer,
    accepted: dict[str, float],
    final_at: dict[str, float],
    states: dict[str, dict[str, Any]],
    chaos: Chaos,
    sup: Supervisor,
    restarts: list[float],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    conn = Redis.from_url(redis.url)
    finished = [m for m in accepted if states.get(m, {}).get("status") == "finished"]
    failed = [m for m in accepted if states.get(m, {}).get("status") == "failed"]
    lost = [m for m in accepted if m not in final_at]
    reasons = Counter(str(states[m]["error"]).split(":")[0] for m in failed)
    times = [final_at[m] - accepted[m] for m in final_at]

    # no duplicates: one record each, one status index each, one stored result each
    records = {
        k.decode().split(":")[2] for k in conn.scan_iter("sr:mission:msn-*") if k.count(b":") == 2
    }
    in_indexes: Counter[str] = Counter()
    for status in ("queued", "running", "finished", "failed"):
        for m in conn.zrange(keys.missions_by_status("alpha", status), 0, -1):
            in_indexes[m.decode()] += 1
    stored = int(conn.hget(keys.METRIC_COUNTERS, "missions_finished") or 0)
    runs = Counter(int(conn.hget(keys.mission_record(m), "runs") or 0) for m in accepted)

    # every finished route in the real readers
    bad_routes: list[str] = []
    with MavsdkImporter() as importer:
        for m in finished:
            files = {
                f: http.get(f"/v1/missions/{m}/route.{f}")
                for f in ("plan", "waypoints", "kml", "geojson")
            }
            if any(r.status_code != 200 for r in files.values()):
                bad_routes.append(f"{m}: download failed")
                continue
            (tmp_path / "r.waypoints").write_bytes(files["waypoints"].content)
            try:
                plan = importer.import_text(files["plan"].text, "plan").mission
                wps = importer.import_text(files["waypoints"].text, "waypoints").mission
                assert len(plan) >= 3 and len(wps) >= 4
                assert len(pymavlink_load(tmp_path / "r.waypoints")) == len(wps)
                assert kml_errors(files["kml"].content) == []
                gj = json.loads(files["geojson"].content)
                assert geojson_validator.validate_structure(gj, check_crs=True) == {}
            except Exception as exc:  # noqa: BLE001 (collected, asserted below)
                bad_routes.append(f"{m}: {exc}")
    conn.close()

    with capsys.disabled():
        print(
            "\nfault harness (2 plans workers, mapper, landmarks, janitor; redis-server with AOF)"
        )
        print(f"  kills: {chaos.summary()}")
        print(f"  redis-server SIGKILLed and restarted {len(restarts)}x")
        waits = sorted(chaos.restarts_s) or [float("nan")]
        print(
            f"  a killed plans worker's successor registered after median "
            f"{waits[len(waits) // 2]:.1f} s, max {waits[-1]:.1f} s"
        )
        # -9: the chaos; 1: RQ quits on a Redis error (here: redis-server killed mid-job)
        exits = {k.name: dict(Counter(k.exits)) for k in sup.kids if k.exits}
        print(f"  exit codes before each restart: {exits}")
        counts = f"finished {len(finished)} / failed {len(failed)} {dict(reasons)}"
        print(f"  accepted {len(accepted)} / {counts}")
        print(f"  lost {len(lost)} / max time to final {max(times):.1f} s (bound {BOUND_S:.0f} s)")
        print(f"  plan runs per mission {dict(sorted(runs.items()))}; stored results {stored}")

    assert len(accepted) == MISSIONS
    assert lost == [], f"{len(lost)} missions never reached a final state: {lost[:5]}"
    assert len(finished) + len(failed) == len(accepted)
    assert records == set(accepted), "one record per accepted mission, no others"
    assert all(in_indexes[m] == 1 for m in accepted), "each mission in exactly one status"
    assert stored == len(finished), "each finished mission's result stored exactly once"
    assert bad_routes == [], bad_routes[:5]
    assert Settings().abandoned_final_s <= BOUND_S
    assert chaos.enough() and len(restarts) == 2, chaos.summary()


# ---------------------------------------------------------------------------- fencing, the
# janitor against a slow live job, and the object store dying: one small deployment of its own
# (API, mapper, two plans workers; blobs on a real SeaweedFS; no janitor process: the tests
# sweep when they mean to)


class Deployment:
    def __init__(self, tmp_path: Path) -> None:
        from s3server import WeedS3

        self.s3 = WeedS3(tmp_path / "seaweedfs").start()
        self.redis = RedisServer(port=free_port()).start()
        self.conn = Redis.from_url(self.redis.url)
        port = free_port()
        self.env = {
            **{k: v for k, v in os.environ.items() if not k.startswith("SAFEROUTE_")},
            "REDIS_URL": self.redis.url,
            "SAFEROUTE_API_KEYS": api_keys_setting(),
            "SAFEROUTE_RATE_LIMIT_PER_MIN": "0",
            "SAFEROUTE_BLOBS_S3_URL": self.s3.url,
            "SAFEROUTE_BLOBS_DIR": str(tmp_path / "cache"),
            "SAFEROUTE_BLOBS_RETRY_S": "60",
            "PYTHONUNBUFFERED": "1",
        }
        self.settings = Settings(
            redis_url=self.redis.url,
            blobs_s3_url=self.s3.url,
            blobs_dir=tmp_path / "cache-test",
        )
        py = sys.executable
        api = [py, "-m", "services.api", "--host", "127.0.0.1", "--port", str(port)]
        self.kids = [
            Child("api", api, False),
            Child("mapper", [py, "-m", "services.mapper"], True),
            Child("plans-1", [py, "-m", "services.worker", "plans"], True),
            Child("plans-2", [py, "-m", "services.worker", "plans"], True),
        ]
        self.logs = tmp_path / "logs"
        self.logs.mkdir()
        self.sup = Supervisor(self.kids, self.env, max_restarts=100, log_dir=self.logs)
        self.http = httpx.Client(
            base_url=f"http://127.0.0.1:{port}", timeout=30, headers={"X-API-Key": KEY_A}
        )
        self.sup.start_all()
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            assert self.sup.check() is None
            try:
                r = self.http.get("/readyz")
                if r.status_code == 200 and r.json()["workers"]["plans"] == 2:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        else:
            raise AssertionError("the deployment did not become ready")

    def plans(self) -> list[Child]:
        return [k for k in self.kids if k.name.startswith("plans")]

    def wait_final(self, mission_id: str, timeout_s: float = 180) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.sup.check()
            try:
                r = self.http.get(f"/v1/missions/{mission_id}")
                if r.status_code == 200 and r.json()["status"] in TERMINAL:
                    body: dict[str, Any] = r.json()
                    return body
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        raise AssertionError(f"{mission_id} did not reach a final state in {timeout_s} s")

    def close(self) -> None:
        self.sup.stop_all()
        self.http.close()
        self.conn.close()
        self.redis.stop()
        self.s3.stop()


@pytest.fixture(scope="module")
def deployment(tmp_path_factory: pytest.TempPathFactory) -> Any:
    d = Deployment(tmp_path_factory.mktemp("fencing"))
    try:
        yield d
    finally:
        d.close()


def _body(name: str, i: int) -> dict[str, Any]:
    return {"start": START, "goal": _goal(i), "bbox": BBOX, "weights": weights_for(name)}


def _stopped_worker(d: Deployment, name: str, first: int) -> tuple[str, Child]:
    """Submit missions until one is caught running; SIGSTOP the worker process running it
    (jobs run in the worker's own process) and SIGCONT the other."""
    from rq import Worker

    from services.core import jobs

    for i in range(first, first + 40):
        mid = d.http.post("/v1/missions", json=_body(name, i)).json()["mission_id"]
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            kids = d.plans()
            for kid in kids:
                assert kid.proc is not None
                os.kill(kid.proc.pid, signal.SIGSTOP)
            if d.conn.hget(keys.mission_record(mid), "status") == b"running":
                q = jobs.queue(d.conn, keys.QUEUE_PLANS)
                for w in Worker.all(connection=d.conn, queue=q):
                    if w.get_current_job_id() == mid:
                        pid = int(w.name.rsplit(".", 1)[1])
                        frozen = next(k for k in kids if k.proc is not None and k.proc.pid == pid)
                        for kid in kids:
                            if kid is not frozen and kid.proc is not None:
                                os.kill(kid.proc.pid, signal.SIGCONT)
                        return mid, frozen
            for kid in kids:
                assert kid.proc is not None
                os.kill(kid.proc.pid, signal.SIGCONT)  # not started yet, or between steps
            if d.conn.hget(keys.mission_record(mid), "status") in (b"finished", b"failed"):
                break  # too fast to catch: the next one
            time.sleep(0.002)
    raise AssertionError("no worker was caught running a mission")


@pytest.mark.slow
def test_a_frozen_worker_whose_job_was_retried_is_fenced_off_by_the_token(
    deployment: Deployment,
) -> None:
    """Freeze (SIGSTOP) the worker process running a mission: its heartbeat stops, the
    janitor's sweep finds the job abandoned and retries it, the other worker's retry
    finishes; then the frozen worker wakes and tries to write its result: refused by the
    token. One terminal state, one result."""
    from rq.registry import StartedJobRegistry
    from rq.serializers import JSONSerializer

    from services.core import janitor, jobs

    d = deployment
    warm = d.http.post("/v1/missions", json=_body("fence", 0)).json()["mission_id"]
    assert d.wait_final(warm)["status"] == "finished"
    counter = keys.METRIC_COUNTERS
    finished_before = int(d.conn.hget(counter, "missions_finished") or 0)
    mid, frozen = _stopped_worker(d, "fence", 1)
    assert frozen.proc is not None
    try:
        old_token = d.conn.hget(keys.mission_record(mid), "token")
        # its heartbeat "expires" (planted: RQ waits interval + 60 s for it)
        registry = StartedJobRegistry(
            keys.QUEUE_PLANS,
            connection=d.conn,
            job_class=jobs.AllowlistJob,
            serializer=JSONSerializer,
        )
        for member in d.conn.zrange(registry.key, 0, -1):
            if member.decode().startswith(f"{mid}:"):
                d.conn.zadd(registry.key, {member: time.time() - 1})
        swept = janitor.sweep(d.conn, d.settings)
        assert swept.abandoned >= 1
        done = d.wait_final(mid)
        assert done["status"] == "finished", done
        record = d.conn.hgetall(keys.mission_record(mid))
        assert record[b"runs"] == b"2" and record[b"token"] != old_token, "the retry took over"
    finally:
        os.kill(frozen.proc.pid, signal.SIGCONT)  # the frozen worker finishes its plan
    log = d.logs / f"{frozen.name}.log"
    deadline = time.monotonic() + 60
    while f"mission {mid}: this run was fenced off" not in log.read_text(errors="replace"):
        assert time.monotonic() < deadline, "the woken worker tried, and was refused"
        time.sleep(0.2)
    after = d.conn.hgetall(keys.mission_record(mid))
    assert after[b"token"] == record[b"token"] and after[b"files"] == record[b"files"]
    assert after[b"finished_at"] == record[b"finished_at"], "the late write was refused"
    finished = int(d.conn.hget(counter, "missions_finished") or 0) - finished_before
    assert finished == 1, "one result for the record"
    assert d.http.get(f"/v1/missions/{mid}/route.plan").status_code == 200
    assert frozen.proc.poll() is None, "the woken worker goes on serving"
    print(f"\nfenced: runs 2, one result; the woken worker {frozen.name} was refused its write")


@pytest.mark.slow
def test_a_slow_live_job_is_left_alone_by_the_janitor(deployment: Deployment) -> None:
    """A job that takes long (its worker frozen 15 s, longer than a heartbeat interval, less
    than the heartbeat's TTL): sweeps leave it alone, it finishes once."""
    from services.core import janitor

    d = deployment
    warm = d.http.post("/v1/missions", json=_body("slow", 0)).json()["mission_id"]
    assert d.wait_final(warm)["status"] == "finished"
    mid, frozen = _stopped_worker(d, "slow", 1)
    assert frozen.proc is not None
    try:
        t_end = time.monotonic() + 15
        while time.monotonic() < t_end:
            swept = janitor.sweep(d.conn, d.settings)
            assert swept.abandoned == 0 and swept.failed == 0, swept
            assert d.conn.hget(keys.mission_record(mid), "status") == b"running"
            time.sleep(1.0)
    finally:
        os.kill(frozen.proc.pid, signal.SIGCONT)
    done = d.wait_final(mid)
    assert done["status"] == "finished", done
    assert d.conn.hget(keys.mission_record(mid), "runs") == b"1"


@pytest.mark.slow
def test_the_object_store_killed_and_restarted_mid_run_loses_nothing(
    deployment: Deployment,
) -> None:
    """40 missions on a new map; SeaweedFS is SIGKILLed while the map is built and the
    missions planned, and restarted from its folder: every mission ends exactly once, and
    every finished one serves its files."""
    d = deployment
    accepted: list[str] = []
    for i in range(40):
        accepted.append(
            d.http.post("/v1/missions", json=_body("s3-outage", i)).json()["mission_id"]
        )
        if i == 5:
            d.s3.kill()
            t_killed = time.monotonic()
    time.sleep(max(0.0, 3.0 - (time.monotonic() - t_killed)))
    during = d.http.get(f"/v1/missions/{accepted[0]}/route.json")
    assert during.status_code in (409, 503), during.text  # never a 500
    d.s3.start()
    states = {m: d.wait_final(m, timeout_s=300) for m in accepted}
    finished = [m for m, s in states.items() if s["status"] == "finished"]
    failed = {m: s["error"] for m, s in states.items() if s["status"] == "failed"}
    in_indexes: Counter[str] = Counter()
    for status in ("queued", "running", "finished", "failed"):
        for m in d.conn.zrange(keys.missions_by_status("alpha", status), 0, -1):
            in_indexes[m.decode()] += 1
    bad = [m for m in finished if d.http.get(f"/v1/missions/{m}/route.kml").status_code != 200]
    runs = Counter(int(d.conn.hget(keys.mission_record(m), "runs") or 0) for m in accepted)
    print(
        f"\nobject store killed and restarted: accepted {len(accepted)} / finished "
        f"{len(finished)} / failed {len(failed)} {set(failed.values())}; runs {dict(runs)}"
    )
    assert len(finished) + len(failed) == len(accepted), "nothing lost"
    assert all(in_indexes[m] == 1 for m in accepted), "each mission in exactly one status"
    assert bad == [], "every finished mission serves its files"
    assert len(finished) == len(accepted), failed
