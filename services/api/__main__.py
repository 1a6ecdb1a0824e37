"""``python -m services.api [--host 127.0.0.1] [--port 8000] [--workers 1]``."""

from __future__ import annotations

import argparse
import sys

import uvicorn

from services.core.settings import get_settings


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.api")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--workers", type=int, default=1, help="uvicorn worker processes")
    args = p.parse_args(argv)
    try:
        get_settings().check_auth(args.host)
    except ValueError as exc:
        print(f"services.api: {exc}", file=sys.stderr)
        return 2
    uvicorn.run(
        "services.api.app:create_app",
        factory=True,
        host=args.host,
        port=args.port,
        workers=args.workers,
        log_level="info",
        access_log=False,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
