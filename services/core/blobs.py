"""Bytes for the blobs kept in Redis: the landmark table of a map.

The class map itself travels as its COG (:func:`saferoute.mapfile.to_bytes`). Landmarks are an
uncompressed ``.npz`` (float32 distances do not compress), loaded with ``allow_pickle=False``
so a blob can never carry code.
"""

from __future__ import annotations

import io

import numpy as np

from saferoute.planner import Landmarks


def landmarks_to_bytes(lm: Landmarks) -> bytes:
    buf = io.BytesIO()
    np.savez(
        buf,
        pixels=lm.pixels,
        dist=lm.dist,
        eps=np.float64(lm.eps),
        shape=np.array(lm.shape, dtype=np.int64),
        gsd_m=np.float64(lm.gsd_m),
    )
    return buf.getvalue()


def landmarks_from_bytes(data: bytes) -> Landmarks:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        shape = z["shape"]
        return Landmarks(
            pixels=z["pixels"].astype(np.int64),
            dist=np.ascontiguousarray(z["dist"], dtype=np.float32),
            eps=float(z["eps"]),
            shape=(int(shape[0]), int(shape[1])),
            gsd_m=float(z["gsd_m"]),
        )


def landmarks_nbytes(height: int, width: int, count: int = 8) -> int:
    """Size of a landmark table [bytes]: float32 per pixel per landmark."""
    return height * width * count * 4
