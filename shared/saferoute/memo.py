"""Results derived from a map's arrays, computed once per map and kept while the map lives.

A service worker plans mission after mission on the same decoded map: the obstacle envelope at
an altitude or the population on the assessment grid are the same for each of them, and
computing them again costs more than the search itself. :func:`derived` keeps the last few such
results, keyed by the identity of the arrays they come from (held by weak references, so a
result never outlives its map or is handed to another map whose arrays reuse the addresses)
and by the parameters. Results are made read-only: a caller that needs to change one copies
it first.
"""

from __future__ import annotations

import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")

MAX_ENTRIES = 16
"""Kept results (a few altitudes x a few maps; each at most a map-sized array)."""

_entries: OrderedDict[tuple[Hashable, ...], tuple[tuple[weakref.ref[Any], ...], Any]] = (
    OrderedDict()
)
_lock = threading.Lock()
_computing: dict[tuple[Hashable, ...], threading.Event] = {}
"""The results being computed, each with the event set when it is done (then dropped)."""


def derived(sources: tuple[Any, ...], key: tuple[Hashable, ...], compute: Callable[[], T]) -> T:
    """``compute()``, or its result from an earlier call with the same ``sources`` objects
    (compared by identity: the arrays the result is computed from) and ``key``. A call made
    while another thread computes the same result waits for it instead of computing it too."""
    k = (*(id(s) for s in sources), *key)
    while True:
        with _lock:
            hit = _entries.get(k)
            if hit is not None and all(r() is s for r, s in zip(hit[0], sources, strict=True)):
                _entries.move_to_end(k)
                return hit[1]  # type: ignore[no-any-return]
            other = _computing.get(k)
            if other is None:
                mine = _computing[k] = threading.Event()
                break
        other.wait()  # then look again: it is kept, or it failed and this call computes it
    try:
        value = compute()
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
        with _lock:
            _entries[k] = (tuple(weakref.ref(s) for s in sources), value)
            _entries.move_to_end(k)
            while len(_entries) > MAX_ENTRIES:
                _entries.popitem(last=False)
    finally:
        with _lock:
            del _computing[k]
        mine.set()
    return value


def clear() -> None:
    """Forget every kept result."""
    with _lock:
        _entries.clear()
