"""``python -m services.worker plans|replays|uploads``: one RQ worker on one queue."""

from __future__ import annotations

import argparse
import logging

import numpy as np
from rq.job import Job

from saferoute.classes import NEUTRAL, SAFE
from saferoute.geo import BBox, Grid, LatLon
from saferoute.mapfile import ClassMap
from saferoute.planner import Landmarks
from saferoute.route import plan_route
from services.core import jobs, keys, runner, zonesets
from services.core.connection import connect
from services.core.settings import get_settings
from services.worker.mapcache import CACHE
from services.worker.tasks import render_files


def warm_up() -> None:
    """Plan and render one mission on a tiny map, here in the worker process: numba loads the
    compiled planner (~25 ms per function) and PIL its fonts once, and every forked work horse
    inherits them instead of loading them again per job."""
    bbox = BBox(60.0, 25.0, 60.0004, 25.0008)
    grid = Grid.for_bbox(bbox, 2.0)
    classes = np.full(grid.shape, NEUTRAL, dtype=np.uint8)
    classes[:, grid.width // 2] = SAFE
    cmap = ClassMap(classes, grid)
    landmarks = Landmarks.build(cmap.weight_array(), grid.gsd_m)
    start, goal = LatLon(60.0001, 25.0001), LatLon(60.0003, 25.0007)
    render_files(plan_route(cmap, start, goal, landmarks=landmarks), cmap)
    render_files(plan_route(cmap, start, goal), cmap)


def preload(job: Job) -> None:
    if job.func_name in (jobs.PLAN_MISSION, jobs.RUN_REPLAY, jobs.RUN_CHECK) and len(job.args) >= 2:
        CACHE.get(job.connection, get_settings(), str(job.args[1]))
    if job.func_name == jobs.PLAN_MISSION and job.args:
        zonesets.preload(job.connection, get_settings(), str(job.args[0]))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.worker")
    p.add_argument("queue", choices=[keys.QUEUE_PLANS, keys.QUEUE_REPLAYS, keys.QUEUE_UPLOADS])
    p.add_argument("--burst", action="store_true", help="quit when the queue is empty")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    settings = get_settings()
    CACHE.size = settings.worker_map_cache
    connect(settings).ping()  # fail fast with a clear error when Redis is unreachable
    warm_up()
    runner.run(runner.make_worker(settings, args.queue, before_fork=preload), burst=args.burst)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
