"""``python -m services.worker plans|replays``: one RQ worker on one queue."""

from __future__ import annotations

import argparse
import logging

import numpy as np
from rq.job import Job

from saferoute.planner import Landmarks, plan
from services.core import jobs, keys, runner
from services.core.connection import connect
from services.core.settings import get_settings
from services.worker.mapcache import CACHE


def warm_up() -> None:
    """Compile (or load from numba's cache) the planner once, before any horse is forked."""
    w = np.full((8, 8), 5.0)
    plan(w, (0, 0), (7, 7), 1.0, Landmarks.build(w, 1.0))


def preload(job: Job) -> None:
    if job.func_name in (jobs.PLAN_MISSION, jobs.RUN_REPLAY) and len(job.args) >= 2:
        CACHE.get(job.connection, str(job.args[1]))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.worker")
    p.add_argument("queue", choices=[keys.QUEUE_PLANS, keys.QUEUE_REPLAYS])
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
