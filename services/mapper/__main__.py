"""``python -m services.mapper``: publish the extracts catalogue, then work the ``maps`` queue;
``--landmarks``: work the ``landmarks`` queue (tables of built maps) at a lower CPU priority."""

from __future__ import annotations

import argparse
import logging
import os

from services.core import runner, sources
from services.core.connection import connect
from services.core.keys import QUEUE_LANDMARKS, QUEUE_MAPS
from services.core.settings import get_settings

log = logging.getLogger("services.mapper")

LANDMARKS_NICE = 10
"""How much lower the landmark tables' worker runs than the other processes (``nice``)."""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.mapper")
    p.add_argument("--burst", action="store_true", help="quit when the queue is empty")
    p.add_argument(
        "--landmarks",
        action="store_true",
        help="build the landmark tables of built maps (background work: niced)",
    )
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    settings = get_settings()
    if args.landmarks:
        # below missions and map builds on a shared host: a table only speeds missions up
        os.nice(LANDMARKS_NICE)
        runner.run(runner.make_worker(settings, QUEUE_LANDMARKS), burst=args.burst)
        return 0
    folder = settings.extracts_folder()
    extracts = sources.scan_extracts(folder) if folder.is_dir() else []
    sources.publish_extracts(connect(settings), extracts)
    log.info(
        "published %d extract(s) from %s: %s", len(extracts), folder, [e.name for e in extracts]
    )
    runner.run(runner.make_worker(settings, QUEUE_MAPS), burst=args.burst)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
