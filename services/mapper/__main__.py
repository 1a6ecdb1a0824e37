"""``python -m services.mapper``: publish the extracts catalogue, then work the ``maps`` queue."""

from __future__ import annotations

import argparse
import logging

from services.core import runner, sources
from services.core.connection import connect
from services.core.keys import QUEUE_MAPS
from services.core.settings import get_settings

log = logging.getLogger("services.mapper")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.mapper")
    p.add_argument("--burst", action="store_true", help="quit when the queue is empty")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    settings = get_settings()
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
