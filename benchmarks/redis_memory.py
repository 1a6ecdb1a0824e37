"""Redis memory of the service: ``INFO memory used_memory`` after M map builds and N missions.

Everything big is a blob (:mod:`services.core.blobs`), so Redis should grow by a small,
bounded record per map and per mission. This runs the real thing in one process: a private
redis-server, the API (FastAPI's TestClient), the real map builds and plans (RQ's
SimpleWorker, no fork), a temporary blob folder. Maps are small (the test box of Helsinki at
``--gsd`` metres per pixel, distinct weights each); missions are spread over them in batches.

    python benchmarks/redis_memory.py [--maps 50] [--missions 5000] [--gsd 4]

Prints used_memory before and after, the growth per map and per mission, the largest key,
and the mean ``MEMORY USAGE`` of a map record and of a finished mission record. SIGUSR1
cuts the missions short (the report covers those made).
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

BBOX = {"south": 60.1665, "west": 24.9365, "north": 60.1715, "east": 24.9455}


def _weights(i: int) -> dict[str, float]:
    return {"safe": round(5.0 + i / 1000, 6)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--maps", type=int, default=50)
    p.add_argument("--missions", type=int, default=5000)
    p.add_argument("--gsd", type=float, default=4.0, help="metres per pixel of the maps")
    args = p.parse_args(argv)

    from redis import Redis
    from rq import SimpleWorker
    from rq.serializers import JSONSerializer

    from services.core import blobgc, jobs, keys, sources, tenants
    from services.core.keys import QUEUES
    from services.core.redis_server import RedisServer, free_port
    from services.core.settings import get_settings

    tmp = Path(tempfile.mkdtemp(prefix="saferoute-redis-memory-"))
    server = RedisServer(port=free_port()).start()
    key, line = tenants.new_key("bench")
    os.environ.update(
        {
            "REDIS_URL": server.url,
            "SAFEROUTE_API_KEYS": line,
            "SAFEROUTE_BLOBS_DIR": str(tmp / "blobs"),
            "SAFEROUTE_RATE_LIMIT_PER_MIN": "0",
            # one tenant asks for every map: the per-tenant quotas out of the way
            **{
                f"SAFEROUTE_QUOTA_{name}": "1000000"
                for name in ("MAP_BUILDS", "MAP_BUILDS_PER_DAY", "MISSIONS")
            },
            "SAFEROUTE_MAX_STORED_BYTES": "0",
        }
    )
    get_settings.cache_clear()
    settings = get_settings()
    conn = Redis.from_url(server.url)

    def used() -> int:
        return int(conn.info("memory")["used_memory"])

    def run_jobs() -> None:
        for _ in range(8):  # a burst per queue that has jobs (each costs ~1 s to start)
            for name in [n for n in QUEUES if jobs.queue(conn, n).count]:
                SimpleWorker(
                    [jobs.queue(conn, name)],
                    connection=conn,
                    serializer=JSONSerializer,
                    job_class=jobs.AllowlistJob,
                ).work(burst=True, logging_level="WARNING")
            if not any(jobs.queue(conn, n).count for n in QUEUES):
                return

    from fastapi.testclient import TestClient

    from services.api.app import create_app

    try:
        sources.publish_extracts(conn, sources.scan_extracts(settings.extracts_folder()))
        with TestClient(create_app(settings)) as client:
            headers = {"X-API-Key": key}
            client.get("/healthz")
            base = used()
            t0 = time.perf_counter()
            stop = {"now": False}
            # cut short with SIGUSR1 (RQ's workers take SIGTERM and SIGINT for themselves)
            signal.signal(signal.SIGUSR1, lambda *_: stop.update(now=True))
            for m in range(args.maps):  # the maps first, so a cut-short run still has them all
                body = {"bbox": BBOX, "gsd_m": args.gsd, "weights": _weights(m)}
                client.post("/v1/maps", json=body, headers=headers).raise_for_status()
            run_jobs()
            print(f"  {args.maps} maps: {used() / 1e6:.2f} MB", file=sys.stderr, flush=True)
            made = 0
            while made < args.missions and not stop["now"]:
                missions: list[dict[str, Any]] = []
                for j in range(min(100, args.missions - made)):
                    i = made + j
                    goal = {"lat": round(60.1702 - 0.00002 * (i % 100), 7), "lon": 24.9440}
                    start = {"lat": 60.1680, "lon": round(24.9380 + 0.00002 * (i // 100), 7)}
                    w = _weights(i % args.maps)
                    body = {"start": start, "goal": goal, "bbox": BBOX, "gsd_m": args.gsd}
                    missions.append({**body, "weights": w})
                r = client.post("/v1/batches", json={"missions": missions}, headers=headers)
                assert r.status_code == 202, r.text
                made += len(missions)
                run_jobs()
                print(f"  {made} missions: {used() / 1e6:.2f} MB", file=sys.stderr, flush=True)
            elapsed = time.perf_counter() - t0
            after = used()
            counters = conn.hgetall(keys.METRIC_COUNTERS)
            finished = int(counters.get(b"missions_finished", 0))
            builds = int(counters.get(b"map_builds", 0))
            map_keys = [k for k in conn.scan_iter("sr:map:*") if k.count(b":") == 2]
            msn_keys = [k for k in conn.scan_iter("sr:mission:*") if k.count(b":") == 2]
            map_rec = sum(int(conn.memory_usage(k) or 0) for k in map_keys) / max(len(map_keys), 1)
            msn_rec = sum(int(conn.memory_usage(k) or 0) for k in msn_keys) / max(len(msn_keys), 1)
            largest = max((int(conn.memory_usage(k) or 0), k.decode()) for k in conn.scan_iter())
            blob_bytes = sum(f.stat().st_size for f in (tmp / "blobs").rglob("*") if f.is_file())
            statuses: dict[str, int] = {}
            errors: dict[str, int] = {}
            for k in msn_keys:
                status, error = (
                    v.decode() if v else "" for v in conn.hmget(k, ["status", "error"])
                )
                statuses[status] = statuses.get(status, 0) + 1
                if error:
                    errors[error[:160]] = errors.get(error[:160], 0) + 1
            fields: dict[str, int] = {}
            for k in msn_keys:
                for f in conn.hkeys(k):
                    fields[f.decode()] = fields.get(f.decode(), 0) + conn.hstrlen(k, f)
            fields = {f: n // max(len(msn_keys), 1) for f, n in fields.items()}
            fresh = int(conn.zcard(keys.BLOBS_FRESH))
            fresh_bytes = int(conn.memory_usage(keys.BLOBS_FRESH) or 0)
            # what the janitor's next collection leaves: the fresh marks of the last grace period
            collected = blobgc.collect(conn, settings)
            after_gc = used()
    finally:
        conn.close()
        server.stop()
        shutil.rmtree(tmp, ignore_errors=True)
    grown = after - base
    print(
        f"redis memory after {builds} map builds and {finished} finished missions "
        f"({elapsed:.0f} s, shared machine):"
    )
    print(
        f"  used_memory before {base / 1e6:.2f} MB, after {after / 1e6:.2f} MB, "
        f"grew {grown / 1e6:.2f} MB"
    )
    print(f"  per mission (all growth / missions) {grown / max(finished, 1):.0f} bytes")
    print(f"  {len(msn_keys)} mission records by status: {statuses}")
    for error, n in sorted(errors.items(), key=lambda kv: -kv[1])[:3]:
        print(f"    {n} failed: {error}")
    print(
        f"  mean MEMORY USAGE: map record {map_rec:.0f} bytes, mission record {msn_rec:.0f} bytes"
    )
    print(f"  largest key {largest[1]}: {largest[0]} bytes")
    top = sorted(fields.items(), key=lambda kv: -kv[1])
    print("  mission record fields, mean bytes: " + ", ".join(f"{f} {n}" for f, n in top))
    print(
        f"  fresh blob marks (sr:blobs:fresh): {fresh} using {fresh_bytes / 1e6:.2f} MB; "
        f"after a collection ({collected.deleted} blobs deleted, marks older than "
        f"{settings.blobs_gc_grace_s} s dropped): used_memory {after_gc / 1e6:.2f} MB, "
        f"{(after_gc - base) / max(finished, 1):.0f} bytes per mission"
    )
    print(f"  blob store: {blob_bytes / 1e6:.1f} MB on disk (outside Redis)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
