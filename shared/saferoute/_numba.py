"""Numba's one-time start-up, begun early on a thread of its own.

The first compiled function a process calls pays for numba's start-up (~0.4 s of CPU: its
typing and target tables, then that function read from the on-disk cache), whichever
function it is. A one-shot command (``saferoute plan``) starts it here before it reads its
map: the file's tiles are decoded by GDAL without the GIL, so on a second core the two
overlap. Nothing depends on it having finished: a compiled function called meanwhile waits
for numba's own compiler lock.
"""

from __future__ import annotations

import threading

import numpy as np


def _start_up() -> None:
    from saferoute.distance import distance_within

    distance_within(np.zeros((1, 1), dtype=np.bool_), 0.0)


def start() -> threading.Thread:
    """Numba's start-up on a daemon thread (a failure there is the first real call's too)."""
    thread = threading.Thread(target=_start_up, name="saferoute-numba-start", daemon=True)
    thread.start()
    return thread
