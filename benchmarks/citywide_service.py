"""A city-wide map through the service: the mapper builds it as tiles, a plans worker plans a
mission corner to corner on it; each in its own process, so its peak memory is its own.

The map is the bundled Helsinki extract (1.7 km x 1.0 km of real OSM) at a GSD fine enough
for ``--mpx`` megapixels (0.13 m/px for 100 Mpx): the pixels are what a 10 km x 10 km map at
1 m/px would hold, built by the real mapper task (rasterising, obstacles, baking, tiles) and
planned by the real worker task. A private redis-server and blob folder; nothing else runs.

Run::

    python benchmarks/citywide_service.py [--mpx 100] [--mode exact|metro] [--dir DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve()


def _hwm_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _role(queue: str) -> None:
    """Run every job of ``queue`` (burst) in this process; print its peak RSS and times."""
    import resource

    from redis import Redis
    from rq import SimpleWorker
    from rq.serializers import JSONSerializer

    from services.core import jobs, runner
    from services.core.keys import QUEUE_MAPS
    from services.core.settings import get_settings

    settings = get_settings()
    conn = Redis.from_url(settings.redis_url)
    t0 = time.perf_counter()
    if queue == QUEUE_MAPS:  # as the mapper runs a build (without its fork)
        worker: Any = SimpleWorker(
            [jobs.queue(conn, queue)],
            connection=conn,
            serializer=JSONSerializer,
            job_class=jobs.AllowlistJob,
        )
    else:
        worker = runner.make_worker(settings, queue, connection=conn)
    worker.work(burst=True, logging_level="WARNING")
    ru = resource.getrusage(resource.RUSAGE_SELF)
    out = {
        "queue": queue,
        "wall_s": round(time.perf_counter() - t0, 2),
        "cpu_s": round(ru.ru_utime + ru.ru_stime, 2),
        "peak_rss_mb": round(_hwm_mb()),
    }
    print(json.dumps(out))


def _run_role(queue: str, env: dict[str, str]) -> dict[str, Any]:
    proc = subprocess.run(
        [sys.executable, str(HERE), "--role", queue],
        env=env,
        capture_output=True,
        text=True,
        timeout=3600,
        check=False,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"{queue} worker failed:\n{proc.stderr[-4000:]}")
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


def main() -> int:  # noqa: PLR0915
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--role", help=argparse.SUPPRESS)
    ap.add_argument("--mpx", type=float, default=100.0, help="map size [Mpx] (default 100)")
    ap.add_argument("--mode", choices=("exact", "metro"), default="exact")
    ap.add_argument("--dir", type=Path, help="blob folder (default: a temporary one)")
    args = ap.parse_args()
    if args.role:
        _role(args.role)
        return 0

    import numpy as np
    from fastapi.testclient import TestClient
    from redis import Redis
    from scipy import ndimage

    from saferoute.geo import BBox, Grid
    from services.api.app import create_app
    from services.core import sources, tenants, tiledmaps
    from services.core.redis_server import RedisServer, free_port
    from services.core.settings import get_settings

    folder = Path(args.dir or tempfile.mkdtemp(prefix="saferoute-citybench-"))
    server = RedisServer(port=free_port()).start()
    key, line = tenants.new_key("bench")
    env = {
        **os.environ,
        "REDIS_URL": server.url,
        "SAFEROUTE_API_KEYS": line,
        "SAFEROUTE_BLOBS_DIR": str(folder / "blobs"),
        "SAFEROUTE_RATE_LIMIT_PER_MIN": "0",
        "SAFEROUTE_PLAN_TIMEOUT_S": "3600",
        "SAFEROUTE_TILED_EXACT_MAX_PIXELS": str(10**9 if args.mode == "exact" else 1),
    }
    os.environ.update(env)
    get_settings.cache_clear()
    settings = get_settings()
    conn = Redis.from_url(server.url)
    try:
        sources.publish_extracts(conn, sources.scan_extracts(settings.extracts_folder()))
        ext = next(
            e for e in sources.scan_extracts(settings.extracts_folder()) if "Helsinki" in e.name
        )
        b = ext.extent
        box = {
            "south": b.south + 1e-4,
            "west": b.west + 1e-4,
            "north": b.north - 1e-4,
            "east": b.east - 1e-4,
        }
        probe = Grid.for_bbox(BBox(**box), 1.0)
        gsd = round(math.sqrt(probe.width * probe.height / (args.mpx * 1e6)), 3)
        headers = {"X-API-Key": key}
        with TestClient(create_app(settings)) as client:
            r = client.post("/v1/maps", json={"bbox": box, "gsd_m": gsd}, headers=headers)
            assert r.status_code == 202, r.text
            map_id = r.json()["map_id"]
            mapper = _run_role("maps", env)
            state = client.get(f"/v1/maps/{map_id}", headers=headers).json()
            assert state["status"] == "finished", state
            tmap = tiledmaps.open_finished(conn, settings, map_id)
            assert tmap is not None, "the map was not tiled"
            h, w = tmap.shape
            # ends near two opposite corners, in the largest passable region (coarse cells)
            pre = tiledmaps.precomputed(conn, settings, map_id, tmap)
            assert pre is not None
            free = np.isfinite(pre.coarse)
            labels, _ = ndimage.label(free, np.ones((3, 3)))
            big = 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
            cells = np.argwhere(labels == big)
            ends = []
            for corner in ((0, 0), (free.shape[0] - 1, free.shape[1] - 1)):
                i, j = cells[np.argmin(((cells - corner) ** 2).sum(axis=1))]
                k = pre.cell_px
                win = tmap.window(i * k, i * k + k, j * k, j * k + k)
                ok = np.argwhere(np.isfinite(tmap.weights.lut()[win]))
                r0, c0 = ok[len(ok) // 2] + [i * k, j * k]
                lat, lon = tmap.grid.to_latlon(float(c0), float(r0))
                ends.append({"lat": lat, "lon": lon})
            body = {"start": ends[0], "goal": ends[1], "bbox": box, "gsd_m": gsd}
            r = client.post("/v1/missions", json=body, headers=headers)
            assert r.status_code == 202, r.text
            mid = r.json()["mission_id"]
            plans = _run_role("plans", env)
            done = client.get(f"/v1/missions/{mid}", headers=headers).json()
            t = time.perf_counter()
            png = client.get(f"/v1/missions/{mid}/route.png", headers=headers)
            png_s = time.perf_counter() - t
        planner = (done.get("receipt") or {}).get("planner", {})
        print(
            json.dumps(
                {
                    "map_px": [w, h],
                    "mpx": round(w * h / 1e6, 1),
                    "gsd_m": gsd,
                    "tiles": len(tmap.index.tiles),
                    "distinct_tiles": len(set(tmap.index.tiles)),
                    "mapper": mapper,
                    "worker": plans,
                    "mission": done["status"],
                    "error": done.get("error"),
                    "mode": planner.get("mode"),
                    "exact": planner.get("exact"),
                    "loaded_px": planner.get("loaded_px"),
                    "search_s": planner.get("seconds", {}).get("total"),
                    "simplified": planner.get("simplified"),
                    "route_png": [png.status_code, len(png.content), round(png_s, 2)],
                    "load_avg": os.getloadavg(),
                },
                indent=1,
            )
        )
    finally:
        conn.close()
        server.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
