"""``saferoute up``: the whole service on one machine, as child processes of this one.

API (uvicorn) + mapper + the landmark tables' worker (niced: background work) + one plans
worker per core (:func:`cores`; each runs its jobs in its own process,
:mod:`services.core.runner`) + replays and uploads workers + the janitor. When
``REDIS_URL`` is unset a private real ``redis-server`` is started on a unix socket in a
temporary folder (only this user can connect; a random password; AOF, ``noeviction``) and
removed on exit, with a blob folder of its own (unless ``SAFEROUTE_BLOBS_DIR`` or ``_S3_URL``
names one).
Without ``SAFEROUTE_API_KEYS`` it refuses to start unless ``--dev`` (one tenant, ``dev``, no
keys, loopback only). Crashed workers are restarted, never given up on (RQ ends a worker on
a redis ``TimeoutError``, and a worker started while Redis is away exits within seconds:
workers need a supervisor that outlasts an outage): a crash is restarted at once, a child
that keeps crashing with growing delays (:func:`restart_delay`); if the API dies, everything
stops. Ctrl-C
or SIGTERM stops the children (warm shutdown: running jobs finish), then Redis.
"""

from __future__ import annotations

import argparse
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType

from services.core.redis_server import RedisServer
from services.core.settings import Settings

READY_TIMEOUT_S = 120.0
STOP_GRACE_S = 20.0
MAX_RESTARTS = 5
"""Restarts of a crash-looping child made at once; each later one waits (:func:`restart_delay`)."""
BACKOFF_FIRST_S = 0.5
"""The wait before the first delayed restart [s]; it doubles with each further crash."""
BACKOFF_CAP_S = 30.0
"""The longest wait between restarts [s]: a dependency back within it is used within it."""
STABLE_S = 60.0
"""A run that lasted this long [s] ends a crash loop: the next crash restarts at once."""


def restart_delay(
    crashes: int,
    immediate: int = MAX_RESTARTS,
    first_s: float = BACKOFF_FIRST_S,
    cap_s: float = BACKOFF_CAP_S,
) -> float:
    """The wait [s] before restarting a child after its ``crashes``-th crash in a row
    (each within :data:`STABLE_S` of its start): none for the first ``immediate``, then
    ``first_s`` doubling up to ``cap_s``."""
    if crashes <= immediate:
        return 0.0
    return float(min(first_s * 2.0 ** min(crashes - immediate - 1, 60), cap_s))


@dataclass
class Child:
    name: str
    argv: list[str]
    restart: bool
    proc: subprocess.Popen[bytes] | None = None
    started: float = 0.0
    """When its current run started [monotonic s]."""
    crashes: int = 0
    """Its runs in a row that ended within :data:`STABLE_S` of their start."""
    restart_at: float | None = None
    """When its restart is due [monotonic s], while one waits."""
    exits: list[int] = field(default_factory=list)
    """The exit code of each run that ended and was followed by a restart; a negative code:
    killed by that signal."""


def cores() -> int:
    """The cores this process may run on (its CPU affinity, else the machine's)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def children(host: str, port: int, plans_workers: int = 1) -> list[Child]:
    py = sys.executable
    out = [
        Child("api", [py, "-m", "services.api", "--host", host, "--port", str(port)], False),
        Child("mapper", [py, "-m", "services.mapper"], True),
        Child("landmarks", [py, "-m", "services.mapper", "--landmarks"], True),
        Child("replays", [py, "-m", "services.worker", "replays"], True),
        Child("uploads", [py, "-m", "services.worker", "uploads"], True),
        Child("janitor", [py, "-m", "services.core.janitor"], True),
    ]
    out += [
        Child(f"plans-{i + 1}", [py, "-m", "services.worker", "plans"], True)
        for i in range(plans_workers)
    ]
    return out


class Supervisor:
    def __init__(
        self,
        kids: list[Child],
        env: dict[str, str],
        max_restarts: int = MAX_RESTARTS,
        log_dir: Path | None = None,
        backoff_s: tuple[float, float] = (BACKOFF_FIRST_S, BACKOFF_CAP_S),
        stable_s: float = STABLE_S,
    ) -> None:
        self.kids = kids
        self.env = env
        self.max_restarts = max_restarts
        """Restarts of a crash loop made at once (:func:`restart_delay`)."""
        self.backoff_s = backoff_s
        """The first and the longest delay of a delayed restart [s]."""
        self.stable_s = stable_s
        self.log_dir = log_dir
        """Each child's output appended to ``<name>.log`` here (default: ours)."""
        self.stopping = False

    def start(self, kid: Child) -> None:
        # a session of its own: a Ctrl-C reaches only us, and we stop the children in order
        kid.started = time.monotonic()
        kid.restart_at = None
        if self.log_dir is None:
            kid.proc = subprocess.Popen(kid.argv, env=self.env, start_new_session=True)
            return
        with (self.log_dir / f"{kid.name}.log").open("ab") as log:
            kid.proc = subprocess.Popen(
                kid.argv,
                env=self.env,
                start_new_session=True,
                stdout=log,
                stderr=subprocess.STDOUT,
            )

    def start_all(self) -> None:
        for kid in self.kids:
            self.start(kid)

    def check(self) -> str | None:
        """Restart crashed workers (each when its delay is over); the name of a child that
        cannot go on (the API), if any. Never waits: call it every fraction of a second."""
        for kid in self.kids:
            assert kid.proc is not None
            if self.stopping:
                break
            t = time.monotonic()
            if kid.restart_at is not None:
                if t >= kid.restart_at:
                    self.start(kid)
                continue
            code = kid.proc.poll()
            if code is None:
                continue
            if not kid.restart:
                return f"{kid.name} exited with code {code}"
            kid.exits.append(code)
            ran_s = t - kid.started
            kid.crashes = kid.crashes + 1 if ran_s < self.stable_s else 1
            delay = restart_delay(kid.crashes, self.max_restarts, *self.backoff_s)
            when = f"in {delay:.1f} s" if delay else "now"
            print(
                f"saferoute up: {kid.name} exited ({code}) after {ran_s:.1f} s; "
                f"restart {kid.crashes} in a row {when}",
                file=sys.stderr,
                flush=True,
            )
            if delay:
                kid.restart_at = t + delay
            else:
                self.start(kid)
        return None

    def stop_all(self) -> None:
        self.stopping = True
        live = [k.proc for k in self.kids if k.proc is not None and k.proc.poll() is None]
        for proc in live:
            proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        for proc in live:
            try:
                proc.wait(max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def wait_ready(url: str, sup: Supervisor, timeout_s: float = READY_TIMEOUT_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if sup.check() is not None:
            return False
        try:
            with urllib.request.urlopen(f"{url}/readyz", timeout=2) as r:
                if r.status == 200:
                    return True
        except OSError:
            pass
        time.sleep(0.25)
    return False


def run(
    host: str = "127.0.0.1", port: int = 8000, plans_workers: int | None = None, dev: bool = False
) -> int:
    """Run until Ctrl-C / SIGTERM; returns the exit code (2: refused to start).
    ``plans_workers``: default one per core."""
    env = dict(os.environ)
    if dev:
        env["SAFEROUTE_DEV"] = "1"
    try:
        settings = Settings(dev=True) if dev else Settings()
        settings.check_auth(host)
    except ValueError as exc:
        print(f"saferoute up: {exc}", file=sys.stderr)
        return 2
    stop = {"signal": 0}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop["signal"] = signum

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    redis: RedisServer | None = None
    private_blobs: Path | None = None
    if not env.get("REDIS_URL"):
        redis = RedisServer(port=None, password=secrets.token_hex(16), appendonly=True).start()
        env["REDIS_URL"] = redis.url
        where = f"private redis-server at {redis.url.split('?')[0]} (removed on exit)"
        if not env.get("SAFEROUTE_BLOBS_DIR") and not env.get("SAFEROUTE_BLOBS_S3_URL"):
            # the blobs go with the records that name them: a folder shared with another
            # Redis would have each one's janitor collect the other's blobs
            private_blobs = Path(tempfile.mkdtemp(prefix="saferoute-blobs-"))
            env["SAFEROUTE_BLOBS_DIR"] = str(private_blobs)
    else:
        where = "REDIS_URL from the environment"
    sup = Supervisor(children(host, port, plans_workers or cores()), env)
    code = 0
    try:
        sup.start_all()
        url = f"http://{host}:{port}"
        if not wait_ready(url, sup) and not stop["signal"]:
            print(f"saferoute up: the service did not become ready: {sup.check()}", file=sys.stderr)
            return 1
        if not stop["signal"]:
            print(f"saferoute service ready at {url}  (API docs: {url}/docs)", flush=True)
            mode = "dev mode: no API keys, tenant 'dev'; " if dev else ""
            print(f"  {mode}Redis: {where}; stop with Ctrl-C", flush=True)
        while not stop["signal"]:
            problem = sup.check()
            if problem:
                print(f"saferoute up: {problem}; stopping", file=sys.stderr)
                code = 1
                break
            time.sleep(0.5)
    finally:
        sup.stop_all()
        if redis is not None:
            redis.stop()
        if private_blobs is not None:
            shutil.rmtree(private_blobs, ignore_errors=True)
        for s, handler in previous.items():
            signal.signal(s, handler)
        print("saferoute up: stopped", file=sys.stderr, flush=True)
    return code


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.up")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument(
        "--plans-workers", type=int, default=None, help=f"default: one per core ({cores()} here)"
    )
    p.add_argument("--dev", action="store_true", help="no API keys: one tenant, loopback only")
    args = p.parse_args(argv)
    return run(args.host, args.port, args.plans_workers, args.dev)


if __name__ == "__main__":
    raise SystemExit(main())
