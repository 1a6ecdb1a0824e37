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
