"""``python -m services.core.healthcheck QUEUE``: exit 0 when a worker of this host listens on
QUEUE with a live heartbeat (for container healthchecks; RQ drops a worker's key when its
heartbeat stops)."""

from __future__ import annotations

import socket
import sys

from rq import Worker

from services.core import jobs
from services.core.connection import connect
from services.core.keys import QUEUES
from services.core.settings import get_settings


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or args[0] not in QUEUES:
        print(f"usage: python -m services.core.healthcheck {{{','.join(QUEUES)}}}", file=sys.stderr)
        return 2
    conn = connect(get_settings())
    prefix = f"{args[0]}.{socket.gethostname()}."
    workers = Worker.all(connection=conn, queue=jobs.queue(conn, args[0]))
    alive = [w for w in workers if w.name.startswith(prefix)]
    print(f"{len(alive)} worker(s) of this host on {args[0]}")
    return 0 if alive else 1


if __name__ == "__main__":
    raise SystemExit(main())
