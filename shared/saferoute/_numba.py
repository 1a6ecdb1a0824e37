"""The compute threads of a saferoute command: numba's start-up, begun early on a thread of
its own, and OpenBLAS kept to one thread.

The first compiled function a process calls pays for numba's start-up (~0.4 s of CPU: its
typing and target tables, then that function read from the on-disk cache), whichever
function it is. A one-shot command (``saferoute plan``) starts it here before it reads its
map: the file's tiles are decoded by GDAL without the GIL, so on a second core the two
overlap. Nothing depends on it having finished: a compiled function called meanwhile waits
for numba's own compiler lock.

**OpenBLAS** (numpy's and scipy's copies) starts a thread per core when it loads; idle, those
threads spin on ``sched_yield`` before they sleep. saferoute's heavy work is numba's and
GDAL's, never BLAS's, so on two cores the spinning only takes time from the search (a
one-shot ``saferoute plan`` on a 27 Mpx map: ~0.3 s of wall time). Importing this module
before numpy (the CLI does) sets ``OPENBLAS_NUM_THREADS=1`` unless it is set already; the
command's child processes (``saferoute up``'s workers) inherit it.
"""

from __future__ import annotations

import os
import threading

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _start_up() -> None:
    import numpy as np

    from saferoute.distance import distance_within

    distance_within(np.zeros((1, 1), dtype=np.bool_), 0.0)


def start() -> threading.Thread:
    """Numba's start-up on a daemon thread (a failure there is the first real call's too)."""
    thread = threading.Thread(target=_start_up, name="saferoute-numba-start", daemon=True)
    thread.start()
    return thread
