"""``python -m services.worker plans|replays|uploads``: one RQ worker on one queue, running
its jobs in this process (:mod:`services.core.runner`)."""

from __future__ import annotations

import argparse
import logging

import numpy as np

from saferoute.classes import NEUTRAL, SAFE
from saferoute.geo import BBox, Grid, LatLon
from saferoute.mapfile import ClassMap
from saferoute.planner import Landmarks
from saferoute.route import plan_route
from services.core import keys, runner
from services.core.connection import connect
from services.core.mapcache import CACHE
from services.core.settings import get_settings


def warm_up() -> None:
    """Plan one mission on a tiny map before the first job: numba loads the compiled planner
    (~25 ms per function) once per worker process (every job runs in it:
    :mod:`services.core.runner`)."""
    bbox = BBox(60.0, 25.0, 60.0004, 25.0008)
    grid = Grid.for_bbox(bbox, 2.0)
    classes = np.full(grid.shape, NEUTRAL, dtype=np.uint8)
    classes[:, grid.width // 2] = SAFE
    cmap = ClassMap(classes, grid)
    landmarks = Landmarks.build(cmap.weight_array(), grid.gsd_m)
    start, goal = LatLon(60.0001, 25.0001), LatLon(60.0003, 25.0007)
    plan_route(cmap, start, goal, landmarks=landmarks)
    plan_route(cmap, start, goal)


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
    runner.run(runner.make_worker(settings, args.queue), burst=args.burst)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
