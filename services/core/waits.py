"""Waiting for a record's end without polling.

The transition that ends a record (:mod:`services.core.records`, the same script as the
state change) pushes one element onto the record's end signal
(:func:`services.core.keys.record_ended`, a list with a short TTL). A waiter reads the
record's state first, then blocks on the signal with ``BLMOVE signal signal`` (the element
moved back onto the same list, so every waiter on that record wakes, not only the first);
a record that ends between the read and the block has already pushed it, so the block
returns at once. No loop, no polling: one Redis round trip that answers on the end or at the
timeout.

The API waits on the event loop (:mod:`redis.asyncio`), so a waiting request holds no
thread of the pool the other requests run in; at most ``max_waiting_requests`` wait at once
(one connection each), beyond that a wait answers at once.
"""

from __future__ import annotations

import math

from redis.asyncio import Redis as AsyncRedis

from services.core import keys
from services.core.settings import Settings

MAX_WAIT_S = 30.0
"""The longest a request may wait for a record's end [s]."""

_MIN_BLOCK_S = 0.01
"""BLMOVE's timeout 0 blocks forever: a wait shorter than this is not a wait."""


def parse_wait(text: str) -> float:
    """Seconds to wait, from a query parameter.

    Raises
    ------
    ValueError
        Not a number from 0 to :data:`MAX_WAIT_S` (the message names the range).
    """
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0.0 <= value <= MAX_WAIT_S):
        raise ValueError(
            f"wait is the seconds to wait for the mission to end: a number from 0 to "
            f"{MAX_WAIT_S:g}, got {text!r}"
        )
    return value


class Waits:
    """The API's waits for records' ends (one per app, made on the event loop it serves)."""

    def __init__(self, settings: Settings) -> None:
        self.limit = settings.max_waiting_requests
        self.active = 0
        self.conn = AsyncRedis.from_url(
            settings.redis_url,
            socket_timeout=MAX_WAIT_S + 10,  # a block of up to MAX_WAIT_S is not a hung Redis
            socket_connect_timeout=5,
            max_connections=max(1, self.limit),
        )

    async def until_ended(self, record: str, timeout_s: float) -> bool:
        """Whether ``record`` ended within ``timeout_s`` (or had ended: the caller read it
        live before). False at once when ``max_waiting_requests`` already wait."""
        if timeout_s < _MIN_BLOCK_S or self.active >= self.limit:
            return False
        self.active += 1  # one event loop: no other coroutine runs between check and count
        try:
            signal = keys.record_ended(record)
            got = await self.conn.blmove(signal, signal, min(timeout_s, MAX_WAIT_S))  # type: ignore[arg-type]
        finally:
            self.active -= 1
        return got is not None

    async def close(self) -> None:
        await self.conn.aclose()
