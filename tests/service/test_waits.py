"""Waiting for a mission's end (``GET /v1/missions/{id}?wait=S``) instead of polling.

In this process on a real redis-server: nothing runs a job until the test runs them, so a
mission stays queued exactly as long as the test wants. The waits run in a real uvicorn
server (in a thread of this process) hit from many client threads at once, so a wait that
held a thread of the server's pool would show as plain requests starved.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
import uvicorn
from redis import Redis

from inprocess import InProcess, in_process
from service_helpers import mission_body
from services.api.app import create_app
from services.core import keys
from services.core.redis_server import free_port

pytestmark = pytest.mark.filterwarnings("ignore:Using `httpx` with `starlette.testclient`")

WAITERS = 60
"""More than the server's thread pool (anyio's default: 40 threads)."""


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[InProcess]:
    with in_process(tmp_path_factory.mktemp("waits"), ("alpha", "bravo")) as s:
        yield s


@pytest.fixture(scope="module")
def server(svc: InProcess) -> Iterator[str]:
    """The same service as a real uvicorn server on a free loopback port."""
    port = free_port()
    config = uvicorn.Config(
        create_app(svc.settings), host="127.0.0.1", port=port, log_level="warning"
    )
    srv = uvicorn.Server(config)
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not srv.started and time.monotonic() < deadline:
        time.sleep(0.05)
    assert srv.started, "uvicorn did not start"
    yield f"http://127.0.0.1:{port}"
    srv.should_exit = True
    thread.join(30)


def _submit(s: InProcess, name: str, tenant: str = "alpha", **overrides: Any) -> str:
    body = mission_body(name, **overrides)
    r = s.client.post("/v1/missions", json=body, headers=s.headers[tenant])
    assert r.status_code == 202, r.text
    mid: str = r.json()["mission_id"]
    return mid


def _blocked(conn: Redis) -> int:
    """Clients blocked in a wait (BLMOVE) right now."""
    clients: list[dict[str, Any]] = conn.client_list()  # type: ignore[assignment]
    return sum(1 for c in clients if c.get("cmd") == "blmove" and "b" in c.get("flags", ""))


def _until_blocked(conn: Redis, n: int, bound_s: float = 30.0) -> None:
    deadline = time.monotonic() + bound_s
    while _blocked(conn) < n and time.monotonic() < deadline:
        time.sleep(0.02)
    assert _blocked(conn) >= n, f"{_blocked(conn)} of {n} waits blocked"


def test_a_wait_answers_when_the_mission_ends(svc: InProcess) -> None:
    mid = _submit(svc, "wait-ends")
    answers: list[dict[str, Any]] = []

    def waiter() -> None:
        r = svc.client.get(f"/v1/missions/{mid}?wait=25", headers=svc.headers["alpha"])
        answers.append({"code": r.status_code, **r.json()})

    t = threading.Thread(target=waiter)
    t.start()
    _until_blocked(svc.conn, 1)
    assert not answers, "it waits while the mission is queued"
    svc.run_jobs()  # builds the map and plans the mission
    t.join(20)  # well before the wait's 25 s: the end woke it
    assert not t.is_alive() and answers[0]["code"] == 200, answers
    assert answers[0]["status"] == "finished" and answers[0]["receipt"] is not None
    # ended already: the same wait answers at once, and plain polling still works
    again = svc.client.get(f"/v1/missions/{mid}?wait=25", headers=svc.headers["alpha"])
    plain = svc.client.get(f"/v1/missions/{mid}", headers=svc.headers["alpha"])
    assert again.json()["status"] == plain.json()["status"] == "finished"
    assert again.json()["receipt"] == plain.json()["receipt"]


def test_a_wait_times_out_with_the_current_state(svc: InProcess) -> None:
    mid = _submit(svc, "wait-times-out")
    r = svc.client.get(f"/v1/missions/{mid}?wait=0.3", headers=svc.headers["alpha"])
    assert r.status_code == 200 and r.json()["status"] == "queued", r.text
    assert r.json()["stage"] == "waiting for map"
    r0 = svc.client.get(f"/v1/missions/{mid}?wait=0", headers=svc.headers["alpha"])
    assert r0.status_code == 200 and r0.json()["status"] == "queued"


@pytest.mark.parametrize("bad", ["abc", "-1", "30.5", "nan", "inf", "", "1e9"])
def test_a_bad_wait_is_a_422_naming_the_accepted_range(svc: InProcess, bad: str) -> None:
    mid = _submit(svc, "wait-bad")
    r = svc.client.get(f"/v1/missions/{mid}", params={"wait": bad}, headers=svc.headers["alpha"])
    assert r.status_code == 422, r.text
    (err,) = r.json()["detail"]
    assert err["loc"] == ["query", "wait"] and "from 0 to 30" in err["msg"], err
    assert repr(bad) in err["msg"], "it says what it got"


def test_another_tenants_mission_is_a_404_without_waiting(svc: InProcess) -> None:
    mid = _submit(svc, "wait-other-tenant")
    r = svc.client.get(f"/v1/missions/{mid}?wait=25", headers=svc.headers["bravo"])
    assert r.status_code == 404, r.text
    assert _blocked(svc.conn) == 0, "no wait was started for it"
    missing = "msn-" + "0" * 32
    r = svc.client.get(f"/v1/missions/{missing}?wait=25", headers=svc.headers["alpha"])
    assert r.status_code == 404


def test_many_waiting_clients_do_not_starve_other_requests(svc: InProcess, server: str) -> None:
    """WAITERS clients wait on queued missions (more than the server's thread pool); while
    every one of them is still blocked, plain reads and a submission are answered. Then the
    missions end and every waiter answers with the end."""
    # on one built map: planning them is quick, nothing waits for a build
    _submit(svc, "wait-ends", altitude_m=39.0)
    svc.run_jobs()
    mids = [_submit(svc, "wait-ends", altitude_m=40.0 + i) for i in range(3)]
    headers = svc.headers["alpha"]
    answers: list[str] = []
    lock = threading.Lock()

    def waiter(mid: str) -> None:
        with httpx.Client(base_url=server, headers=headers, timeout=60) as http:
            r = http.get(f"/v1/missions/{mid}", params={"wait": 28})
            with lock:
                answers.append(r.json()["status"] if r.status_code == 200 else str(r.status_code))

    threads = [threading.Thread(target=waiter, args=(mids[i % 3],)) for i in range(WAITERS)]
    for t in threads:
        t.start()
    _until_blocked(svc.conn, WAITERS)
    with httpx.Client(base_url=server, headers=headers, timeout=60) as http:
        for mid in mids:
            r = http.get(f"/v1/missions/{mid}")
            assert r.status_code == 200 and r.json()["status"] == "queued"
        listed = http.get("/v1/missions", params={"limit": 5})
        assert listed.status_code == 200
        r = http.post("/v1/missions", json=mission_body("wait-many-new"))
        assert r.status_code == 202, r.text
    assert _blocked(svc.conn) == WAITERS and not answers, "answered while every waiter waits"
    svc.run_jobs()
    for t in threads:
        t.join(25)
    assert not any(t.is_alive() for t in threads)
    assert sorted(set(answers)) == ["finished"] and len(answers) == WAITERS, answers


def test_the_end_signal_is_written_with_the_state_change(svc: InProcess) -> None:
    """The signal a wait blocks on is the end's own: written by the transition script that
    ends the record (a failure verdict too), with a short TTL."""
    mid = _submit(svc, "wait-signal")
    signal = keys.record_ended(keys.mission_record(mid))
    assert not svc.conn.exists(signal), "no signal while queued"
    from services.core import missions

    missions.mark_failed(svc.conn, [mid], "a verdict")
    assert svc.conn.lrange(signal, 0, -1) == [b"failed"]
    assert 0 < svc.conn.ttl(signal) <= 60
    r = svc.client.get(f"/v1/missions/{mid}?wait=25", headers=svc.headers["alpha"])
    assert r.json()["status"] == "failed" and r.json()["error"] == "a verdict"
