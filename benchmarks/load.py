"""Load benchmark of the service: N concurrent clients against one cached map, then a batch.

Each client submits a mission, waits for its end (``GET /v1/missions/{id}?wait=10``: the
answer comes when the route is ready; ``--poll``: polls every 10 ms at first, backing off to
50 ms, each poll costing the API CPU on the cores the workers plan on), and submits the next
one (a closed loop), so at most N missions are in flight. Reported per client count:
missions/s; latency from submit to route ready as the client saw it; as the service recorded it
(``created_at -> finished_at``: queueing included) and the worker's time for the mission
(``started_at -> finished_at``); and the planner's own time (the receipt's
``planning_time_s``: the A* alone), side by side. Then one batch of ``--batch`` missions over
the same area: the time to accept it, the time until every mission is final, and the time a
``GET /v1/batches/{id}`` takes while it runs.

By default the whole service is started here (``python -m services.up`` with a private Redis,
one plans worker per core) on a free loopback port with keys on: the benchmark's own tenant
``bench`` and a fresh key, and that tenant's rate limit and quotas raised in the service's
settings (``SAFEROUTE_TENANT_LIMITS``) -- every other tenant keeps the defaults. ``--url``
points it at a running service instead (loopback only) with ``SAFEROUTE_BENCH_KEY`` as the key.
Every run is bounded by a mission count and a time limit.

    python benchmarks/load.py [--clients 1,4,16] [--missions 300] [--batch 5000] [--poll]
"""

from __future__ import annotations

import argparse
import json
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
TENANT = "bench"
LIMITS = {
    "rate_limit_per_min": 10_000_000,
    "quota_missions": 100_000,
    "max_batch": 5000,
}
"""The benchmark tenant's own limits (the service's defaults stay for everyone else)."""
TERMINAL = ("finished", "failed")
WAIT_S = 10
"""A client's ``GET /v1/missions/{id}?wait=`` [s]: answered at the mission's end."""


@dataclass
class Level:
    clients: int
    missions: int = 0
    failed: int = 0
    wall_s: float = 0.0
    client_latency_s: list[float] = field(default_factory=list)
    server_latency_s: list[float] = field(default_factory=list)
    work_s: list[float] = field(default_factory=list)
    planner_s: list[float] = field(default_factory=list)
    submit_s: list[float] = field(default_factory=list)


@dataclass
class BatchRun:
    missions: int
    accepted_s: float = math.nan
    final_s: float = math.nan
    counts: dict[str, int] = field(default_factory=dict)
    status_s: list[float] = field(default_factory=list)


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


def run_level(
    url: str, key: str, clients: int, total: int, time_limit_s: float, seed: int, wait: bool
) -> Level:
    level = Level(clients)
    rng = random.Random(seed)
    tag = int(time.time()) + clients
    bodies = [mission(rng, tag) for _ in range(total)]
    lock = threading.Lock()
    deadline = time.monotonic() + time_limit_s

    def client() -> None:
        with httpx.Client(base_url=url, timeout=30, headers={"X-API-Key": key}) as http:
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
                    params = {"wait": WAIT_S} if wait else None
                    s = http.get(f"/v1/missions/{mid}", params=params)
                    s.raise_for_status()
                    state = s.json()
                    if state["status"] in TERMINAL:
                        break
                    if not wait:
                        time.sleep(min(0.05, 0.01 + (time.perf_counter() - t0) / 10))
                else:
                    return
                t_ready = time.perf_counter() - t0
                with lock:
                    level.missions += 1
                    level.failed += state["status"] == "failed"
                    level.submit_s.append(t_submit)
                    level.client_latency_s.append(t_ready)
                    level.server_latency_s.append(state["finished_at"] - state["created_at"])
                    if state["status"] == "finished":
                        level.work_s.append(state["finished_at"] - state["started_at"])
                        level.planner_s.append(state["receipt"]["planning_time_s"])

    threads = [threading.Thread(target=client) for _ in range(clients)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    level.wall_s = time.perf_counter() - t0
    return level


def run_batch(url: str, key: str, n: int, time_limit_s: float, seed: int) -> BatchRun:
    """One batch of ``n`` missions over the box: accepted, all final, status reads."""
    out = BatchRun(n)
    rng = random.Random(seed)
    tag = int(time.time()) + 77
    body = {"missions": [mission(rng, tag) for _ in range(n)]}
    with httpx.Client(base_url=url, timeout=60, headers={"X-API-Key": key}) as http:
        t0 = time.perf_counter()
        r = http.post("/v1/batches", json=body)
        out.accepted_s = time.perf_counter() - t0
        r.raise_for_status()
        batch = f"/v1/batches/{r.json()['batch_id']}"
        deadline = time.monotonic() + time_limit_s
        while time.monotonic() < deadline:
            t1 = time.perf_counter()
            s = http.get(batch)
            out.status_s.append(time.perf_counter() - t1)
            s.raise_for_status()
            state = s.json()
            out.counts = state["counts"]
            if state["status"] in TERMINAL:
                out.final_s = time.perf_counter() - t0
                break
            time.sleep(0.25)
    return out


def start_service(port: int, key_line: str, workers: int | None) -> subprocess.Popen[bytes]:
    env = {
        **{
            k: v
            for k, v in os.environ.items()
            if k != "REDIS_URL" and not k.startswith("SAFEROUTE_")
        },
        "SAFEROUTE_API_KEYS": key_line,
        "SAFEROUTE_TENANT_LIMITS": json.dumps({TENANT: LIMITS}),
    }
    argv = [sys.executable, "-m", "services.up", "--port", str(port)]
    if workers:
        argv += ["--plans-workers", str(workers)]
    return subprocess.Popen(
        argv, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )


def wait_ready(
    url: str, proc: subprocess.Popen[bytes] | None, workers: int, timeout_s: float = 120
) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise SystemExit(f"the service exited with {proc.returncode}")
        try:
            r = httpx.get(f"{url}/readyz", timeout=2)
            if r.status_code == 200 and r.json()["workers"].get("plans", 0) >= workers:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.25)
    raise SystemExit(f"the service did not become ready ({workers} plans workers)")


def prime(url: str, key: str) -> float:
    """Build (or find) the benchmark's map; returns the build time [s]."""
    t0 = time.perf_counter()
    with httpx.Client(base_url=url, timeout=30, headers={"X-API-Key": key}) as http:
        r = http.post("/v1/maps", json={"bbox": BBOX, "gsd_m": 1.0})
        r.raise_for_status()
        map_id = r.json()["map_id"]
        while (s := http.get(f"/v1/maps/{map_id}").json())["status"] not in TERMINAL:
            time.sleep(0.1)
    if s["status"] != "finished":
        raise SystemExit(f"the benchmark map failed: {s['error']}")
    return time.perf_counter() - t0


def print_table(rows: list[Level], batch: BatchRun | None, wait: bool) -> None:
    print(
        "| clients | missions | failed | missions/s | submit p50 ms | ready p50 s | ready p95 s"
        " | ready p99 s | service p50 s | service p95 s | worker p50 ms | planner p50 ms"
        " | service / planner |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for lv in rows:
        c, s = lv.client_latency_s, lv.server_latency_s
        planner = pct(lv.planner_s, 50)
        print(
            f"| {lv.clients} | {lv.missions} | {lv.failed} | {lv.missions / lv.wall_s:.1f} "
            f"| {1000 * pct(lv.submit_s, 50):.1f} | {pct(c, 50):.3f} | {pct(c, 95):.3f} "
            f"| {pct(c, 99):.3f} | {pct(s, 50):.3f} | {pct(s, 95):.3f} "
            f"| {1000 * pct(lv.work_s, 50):.1f} | {1000 * planner:.1f} "
            f"| {pct(s, 50) / planner:.1f}x |"
        )
    print(
        "\nready = submit to route ready as a client saw it ("
        + (f"GET ?wait={WAIT_S}" if wait else "polls 10-50 ms apart")
        + "); service = "
        "the mission's created_at -> finished_at (queueing included); worker = started_at -> "
        "finished_at; planner = the receipt's planning_time_s (the A* alone)."
    )
    if batch is not None:
        st = batch.status_s
        print(
            f"\nbatch of {batch.missions}: accepted in {batch.accepted_s:.2f} s, all final in "
            f"{batch.final_s:.1f} s ({batch.counts}); GET /v1/batches/{{id}} p50 "
            f"{1000 * pct(st, 50):.1f} ms, p95 {1000 * pct(st, 95):.1f} ms, max "
            f"{1000 * max(st, default=math.nan):.1f} ms over {len(st)} reads"
        )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    p.add_argument("--clients", default="1,4,16", help="comma-separated client counts")
    p.add_argument("--missions", type=int, default=300, help="missions per client count")
    p.add_argument("--time-limit", type=float, default=120.0, help="seconds per client count")
    p.add_argument("--batch", type=int, default=5000, help="missions of the batch (0: none)")
    p.add_argument("--batch-time-limit", type=float, default=600.0)
    p.add_argument("--workers", type=int, default=None, help="plans workers; default per core")
    p.add_argument("--url", help="a running service (loopback only); default: start one")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument(
        "--poll",
        dest="wait",
        action="store_false",
        help="clients poll (10-50 ms apart) instead of waiting (?wait=) for the end",
    )
    args = p.parse_args(argv)
    levels = [int(c) for c in args.clients.split(",")]
    if not all(1 <= c <= 64 for c in levels) or not 1 <= args.missions <= 5000:
        raise SystemExit("clients must be 1..64 and missions 1..5000")
    if not 0 <= args.batch <= 5000:
        raise SystemExit("the batch holds 0..5000 missions")
    proc = None
    if args.url:
        url = args.url.rstrip("/")
        if urlsplit(url).hostname not in LOOPBACK:
            raise SystemExit(f"loopback addresses only, got {url}")
        key = os.environ.get("SAFEROUTE_BENCH_KEY", "")
        if not key:
            raise SystemExit("--url needs the benchmark tenant's key in SAFEROUTE_BENCH_KEY")
    else:
        from services.core.redis_server import free_port
        from services.core.tenants import new_key
        from services.up import cores

        key, line = new_key(TENANT)
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        proc = start_service(port, line, args.workers)
    workers = args.workers or (1 if args.url else cores())
    batch = None
    try:
        wait_ready(url, proc, workers)
        build_s = prime(url, key)
        print(
            f"map primed in {build_s:.1f} s; service at {url}; {workers} plans workers; "
            f"tenant {TENANT!r} with its own limits {LIMITS}",
            flush=True,
        )
        rows = []
        for i, c in enumerate(levels):
            rows.append(
                run_level(url, key, c, args.missions, args.time_limit, args.seed + i, args.wait)
            )
            print(f"  {c} clients: {rows[-1].missions} missions", flush=True)
        if args.batch:
            batch = run_batch(url, key, args.batch, args.batch_time_limit, args.seed + 99)
    finally:
        if proc is not None:
            proc.send_signal(signal.SIGINT)
            proc.wait(60)
    print()
    print_table(rows, batch, args.wait)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
