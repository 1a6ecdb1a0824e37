"""A lease: a Redis lock with a short TTL, renewed by a thread while its holder works.

The rule for every lock that guards work of unknown length (a map build, a transfer to a
vehicle): never a TTL as long as the work may take, because a holder that dies without
releasing it (killed, or Redis away when it would release) then blocks every successor for
that long. Instead the TTL is short and a thread renews it every third of it, by
compare-and-set on the holder's token (redis-py's ``Lock.reacquire``), so

- a live holder keeps it however long it works;
- a dead holder's lease expires within ``ttl_s``;
- a holder whose lease expired or was taken (Redis lost it, or it went unrenewed for
  ``ttl_s``) sees ``lost`` and must stop, or at least write nothing: another may hold it.

A renewal that fails because Redis is unreachable is tried again; the lease is lost only
when Redis says the token is no longer ours or no renewal succeeded for a whole TTL.
"""

from __future__ import annotations

import contextlib
import threading
import time
from types import TracebackType

from redis import Redis
from redis.exceptions import LockError, LockNotOwnedError, RedisError
from redis.lock import Lock


class LeaseLostError(RuntimeError):
    """The lease expired or was taken while its holder worked (a retry may run the work)."""


class Lease:
    """``acquire`` it, then use it as a context manager (renewed inside, released at the
    end)."""

    def __init__(self, conn: Redis, key: str, ttl_s: float) -> None:
        # not thread-local: the renewing thread must see the token the holder acquired
        self.lock: Lock = conn.lock(key, timeout=ttl_s, thread_local=False)
        self.key = key
        self.ttl_s = ttl_s
        self.lost = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def acquire(self, blocking_timeout: float | None = None) -> bool:
        """Take the lease (``blocking_timeout=None``: one try, no waiting); on success its
        renewal starts."""
        if blocking_timeout is None:
            got = self.lock.acquire(blocking=False)
        else:
            got = self.lock.acquire(blocking_timeout=max(blocking_timeout, 0.01))
        if got:
            self._thread = threading.Thread(target=self._renew, daemon=True)
            self._thread.start()
        return bool(got)

    def _renew(self) -> None:
        renewed = time.monotonic()
        while not self._stop.wait(self.ttl_s / 3):
            try:
                self.lock.reacquire()
                renewed = time.monotonic()
            except LockNotOwnedError:
                self.lost = True
                return
            except (LockError, RedisError):
                if time.monotonic() - renewed >= self.ttl_s:  # expired meanwhile, surely
                    self.lost = True
                    return

    def check(self) -> None:
        """Raise :class:`LeaseLostError` once the lease is lost."""
        if self.lost:
            raise LeaseLostError(f"lost the lock {self.key}; stopped so as not to overlap")

    def release(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        with contextlib.suppress(LockError, RedisError):
            self.lock.release()  # expired, taken, or Redis away: nothing of ours to free

    def __enter__(self) -> Lease:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.release()
