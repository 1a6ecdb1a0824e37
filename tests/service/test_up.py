"""``saferoute up``: the whole service with a private Redis, stopped cleanly by Ctrl-C."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from service_helpers import REPO, START
from services.core.redis_server import free_port
from services.up import BACKOFF_CAP_S, Child, Supervisor, restart_delay

SAFEROUTE = Path(sys.executable).parent / "saferoute"


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("REDIS_URL", "SAFEROUTE_"))}
    env["PYTHONUNBUFFERED"] = "1"
    return env


def test_up_without_keys_refuses_to_start_unless_dev() -> None:
    port = str(free_port())
    r = subprocess.run(
        [str(SAFEROUTE), "up", "--port", port], env=_env(), capture_output=True, timeout=60
    )
    assert r.returncode == 2, r.stderr
    assert b"no API keys configured" in r.stderr and b"saferoute keys new" in r.stderr
    wide = subprocess.run(
        [str(SAFEROUTE), "up", "--dev", "--host", "0.0.0.0", "--port", port],
        env=_env(),
        capture_output=True,
        timeout=60,
    )
    assert wide.returncode == 2 and b"loopback only" in wide.stderr, wide.stderr


@pytest.mark.slow
def test_up_starts_everything_with_a_private_redis_and_stops_it(tmp_path: Path) -> None:
    port = free_port()
    env = _env()
    log = (tmp_path / "up.log").open("wb")
    proc = subprocess.Popen(
        [str(SAFEROUTE), "up", "--dev", "--port", str(port)],
        env=env,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=log,
    )
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline().decode()
        second = proc.stdout.readline().decode()
        assert f"ready at http://127.0.0.1:{port}" in first, (
            first,
            (tmp_path / "up.log").read_text()[-3000:],
        )
        sock = re.search(r"unix://(\S+redis\.sock)", second)
        assert sock, second
        assert "dev mode" in second and "password" not in second, second
        redis_dir = Path(sock.group(1)).parent
        assert redis_dir.is_dir()
        assert (redis_dir / "appendonly.aof").is_file(), "the private Redis keeps an AOF"
        base = f"http://127.0.0.1:{port}"
        assert httpx.get(f"{base}/readyz").json()["ready"] is True
        r = httpx.post(
            f"{base}/v1/missions", json={"start": START, "goal": {"lat": 60.1690, "lon": 24.9400}}
        )
        assert r.status_code == 202, r.text
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            state = httpx.get(f"{base}/v1/missions/{r.json()['mission_id']}").json()
            if state["status"] in ("finished", "failed"):
                break
            time.sleep(0.2)
        assert state["status"] == "finished", state
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 0
        assert not redis_dir.exists(), "the private Redis folder is removed"
        with pytest.raises(httpx.HTTPError):
            httpx.get(f"{base}/healthz", timeout=2)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()


def test_restart_delays_double_after_the_quick_restarts_up_to_the_cap() -> None:
    delays = [restart_delay(n, immediate=2, first_s=0.5, cap_s=30) for n in range(1, 12)]
    assert delays == [0, 0, 0.5, 1, 2, 4, 8, 16, 30, 30, 30]
    assert restart_delay(10_000) == BACKOFF_CAP_S


# a child that fails fast (as a worker does while Redis is away) until its 5th run, which serves
_FLAKY_CHILD = """
import pathlib, sys, time
runs = pathlib.Path(sys.argv[1])
with runs.open("a") as f:
    f.write(f"{time.monotonic()}\\n")
if len(runs.read_text().split()) < 5:
    sys.exit(3)
pathlib.Path(sys.argv[2]).write_text("serving")
time.sleep(120)
"""


def test_a_child_that_keeps_failing_is_restarted_with_growing_delays_until_it_serves(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    runs, serving = tmp_path / "runs", tmp_path / "serving"
    kid = Child("flaky", [sys.executable, "-c", _FLAKY_CHILD, str(runs), str(serving)], True)
    sup = Supervisor([kid], dict(os.environ), max_restarts=1, backoff_s=(0.3, 30))
    try:
        sup.start_all()
        deadline = time.monotonic() + 60
        while not serving.exists():
            assert time.monotonic() < deadline, runs.read_text() if runs.exists() else "no run"
            assert sup.check() is None  # never given up on
            time.sleep(0.02)
        for _ in range(10):  # it keeps serving: no restart, no give-up
            assert sup.check() is None
            time.sleep(0.05)
        assert kid.proc is not None and kid.proc.poll() is None
    finally:
        sup.stop_all()
    assert kid.exits == [3, 3, 3, 3]
    starts = [float(t) for t in runs.read_text().split()]
    gaps = [b - a for a, b in zip(starts, starts[1:], strict=False)]
    # restart 1 at once, then 0.3, 0.6, 1.2 s: each start waited at least its delay
    assert all(gap >= delay for gap, delay in zip(gaps[1:], [0.3, 0.6, 1.2], strict=True)), gaps
    log = capsys.readouterr().err
    for n, when in enumerate(["now", "in 0.3 s", "in 0.6 s", "in 1.2 s"], start=1):
        assert re.search(rf"flaky exited \(3\) after [\d.]+ s; restart {n} in a row {when}", log)
