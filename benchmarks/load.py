"""Load benchmark of the service: N concurrent clients against one cached map, 2 plans workers.

Each client submits a mission, polls it until its route is ready, and submits the next one
(a closed loop), so at most N missions are in flight. Reported per client count: missions/s,
and latency from submit to route ready, as the client saw it (includes its poll interval) and
as the service recorded it (``created_at`` -> ``finished_at`` of the mission).

By default the whole service is started here (``python -m services.up`` with a private Redis
and ``--plans-workers 2``) on a free loopback port and stopped at the end; ``--url`` points it
at a running service instead (loopback addresses only). Every run is bounded by a mission
count and a time limit.

    python benchmarks/load.py [--clients 1,4,16] [--missions 150] [--time-limit 120]
"""

from __future__ import annotations

import argparse
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

import httpx

REPO = Path(__file__).resolve().parents[1]
BBOX = {"south": 60.1650, "west": 24.9360, "north": 60.1740, "east": 24.9520}
"""About 890 m x 1000 m of central Helsinki (inside the bundled sample): 0.9 Mpx at 1 m/px."""
LOOPBACK = {"127.0.0.1", "localhost", "::1"}


@dataclass
class Level:
    clients: int
    missions: int = 0
    failed: int = 0
    wall_s: float = 0.0
    client_latency_s: list[float] = field(default_factory=list)
    server_latency_s: list[float] = field(default_factory=list)
    submit_s: list[float] = field(default_factory=list)


def pct(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    s = sorted(values)
    return s[min(len(s) - 1, max(0, math.ceil(q / 100 * len(s)) - 1))]


def mission(rng: random.Random, tag: int) -> dict[str, object]:
    """A random start/goal pair at least 300 m apart inside the box."""
    while True:
        a = (rng.uniform(60.1655, 60.1735), rng.uniform(24.9370, 24.9510))
        b = (rng.uniform(60.1655, 60.1735), rng.uniform(24.9370, 24.9510))
        dy = (a[0] - b[0]) * 111_400
        dx = (a[1] - b[1]) * 55_500
        if math.hypot(dx, dy) >= 300:
            break
    return {
        "start": {"lat": round(a[0], 7), "lon": round(a[1], 7)},
        "goal": {"lat": round(b[0], 7), "lon": round(b[1], 7)},
        "bbox": BBOX,
        # a distinct altitude per run keeps missions of earlier runs from answering at once
        "altitude_m": 30.0 + (tag % 9000) / 100.0,
    }


def run_level(url: str, clients: int, total: int, time_limit_s: float, seed: int) -> Level:
    level = Level(clients)
    rng = random.Random(seed)
    tag = int(time.time()) + clients
    bodies = [mission(rng, tag) for _ in range(total)]
    lock = threading.Lock()
    deadline = time.monotonic() + time_limit_s

    def client() -> None:
        with httpx.Client(base_url=url, timeout=30) as http:
            while time.monotonic() < deadline:
                with lock:
                    if not bodies:
                        return
                    body = bodies.pop()
                t0 = time.perf_counter()
                r = http.post("/v1/missions", json=body)
                t_submit = time.perf_counter() - t0
                r.raise_for_status()
                mid = r.json()["mission_id"]
                while time.monotonic() < deadline:
                    s = http.get(f"/v1/missions/{mid}").json()
                    if s["status"] in ("finished", "failed"):
                        break
                    time.sleep(0.02)
                else:
                    return
                t_ready = time.perf_counter() - t0
                with lock:
                    level.missions += 1
                    level.failed += s["status"] == "failed"
                    level.submit_s.append(t_submit)
                    level.client_latency_s.append(t_ready)
                    level.server_latency_s.append(s["finished_at"] - s["created_at"])

    threads = [threading.Thread(target=client) for _ in range(clients)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    level.wall_s = time.perf_counter() - t0
    return level


def start_service(port: int) -> subprocess.Popen[bytes]:
    env = {k: v for k, v in os.environ.items() if k != "REDIS_URL"}
    return subprocess.Popen(
        [sys.executable, "-m", "services.up", "--dev", "--port", str(port), "--plans-workers", "2"],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def wait_ready(url: str, proc: subprocess.Popen[bytes] | None, timeout_s: float = 120) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise SystemExit(f"the service exited with {proc.returncode}")
        try:
            r = httpx.get(f"{url}/readyz", timeout=2)
            if r.status_code == 200 and r.json()["workers"].get("plans", 0) >= 2:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.25)
    raise SystemExit("the service did not become ready (2 plans workers)")


def prime(url: str) -> float:
    """Build (or find) the benchmark's map; returns the build time [s]."""
    t0 = time.perf_counter()
    with httpx.Client(base_url=url, timeout=30) as http:
        map_id = http.post("/v1/maps", json={"bbox": BBOX, "gsd_m": 1.0}).json()["map_id"]
        while (s := http.get(f"/v1/maps/{map_id}").json())["status"] not in ("finished", "failed"):
            time.sleep(0.1)
    if s["status"] != "finished":
        raise SystemExit(f"the benchmark map failed: {s['error']}")
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--clients", default="1,4,16", help="comma-separated client counts")
    p.add_argument("--missions", type=int, default=150, help="missions per client count")
    p.add_argument("--time-limit", type=float, default=120.0, help="seconds per client count")
    p.add_argument("--url", help="a running service (loopback only); default: start one")
    p.add_argument("--seed", type=int, default=7)
    args = p.parse_args(argv)
    levels = [int(c) for c in args.clients.split(",")]
    if not all(1 <= c <= 64 for c in levels) or not 1 <= args.missions <= 5000:
        raise SystemExit("clients must be 1..64 and missions 1..5000")
    proc = None
    if args.url:
        url = args.url.rstrip("/")
        if urlsplit(url).hostname not in LOOPBACK:
            raise SystemExit(f"loopback addresses only, got {url}")
    else:
        from services.core.redis_server import free_port

        port = free_port()
        url = f"http://127.0.0.1:{port}"
        proc = start_service(port)
    try:
        wait_ready(url, proc)
        build_s = prime(url)
        print(f"map primed in {build_s:.1f} s; service at {url}; 2 plans workers", flush=True)
        rows = [
            run_level(url, c, args.missions, args.time_limit, args.seed + i)
            for i, c in enumerate(levels)
        ]
    finally:
        if proc is not None:
            proc.send_signal(signal.SIGINT)
            proc.wait(60)
    print()
    print(
        "| clients | missions | failed | missions/s | submit p50 ms | ready p50 s | ready p95 s"
        " | ready p99 s | service p50 s | service p95 s | service p99 s |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for lv in rows:
        c, s = lv.client_latency_s, lv.server_latency_s
        print(
            f"| {lv.clients} | {lv.missions} | {lv.failed} | {lv.missions / lv.wall_s:.2f} "
            f"| {1000 * pct(lv.submit_s, 50):.1f} | {pct(c, 50):.3f} | {pct(c, 95):.3f} "
            f"| {pct(c, 99):.3f} | {pct(s, 50):.3f} | {pct(s, 95):.3f} | {pct(s, 99):.3f} |"
        )
    print(
        "\nready = submit to route ready as a client saw it (20 ms polls); service = the "
        "mission's created_at -> finished_at in Redis."
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
