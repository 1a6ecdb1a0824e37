"""The bytes kept in Redis: class maps and landmark tables round-trip exactly."""

from __future__ import annotations

import io

import numpy as np

from saferoute import mapfile
from saferoute.classes import DANGER, NEUTRAL, SAFE, Weights
from saferoute.geo import BBox, Grid
from saferoute.mapfile import ClassMap
from saferoute.planner import Landmarks
from services.core import blobs


def _cmap() -> ClassMap:
    grid = Grid.for_bbox(BBox(60.0, 25.0, 60.001, 25.002), 2.0)
    rng = np.random.default_rng(3)
    classes = rng.choice([SAFE, NEUTRAL, DANGER], size=grid.shape).astype(np.uint8)
    return ClassMap(classes, grid, Weights(safe=4.5), {"map_id": "map-x", "n": [1, 2]})


def test_class_map_bytes_round_trip() -> None:
    cmap = _cmap()
    data = mapfile.to_bytes(cmap)
    assert data[:4] in (b"II*\x00", b"MM\x00*")
    back = mapfile.from_bytes(data)
    assert back.grid == cmap.grid and back.weights == cmap.weights and back.meta == cmap.meta
    assert np.array_equal(back.classes, cmap.classes)


def test_landmarks_bytes_round_trip() -> None:
    cmap = _cmap()
    lm = Landmarks.build(cmap.weight_array(), cmap.grid.gsd_m)
    back = blobs.landmarks_from_bytes(blobs.landmarks_to_bytes(lm))
    assert back is not None
    assert back.shape == lm.shape and back.gsd_m == lm.gsd_m and back.eps == lm.eps
    assert np.array_equal(back.dist, lm.dist) and np.array_equal(back.pixels, lm.pixels)
    assert blobs.landmarks_nbytes(*lm.shape, len(lm.pixels)) == lm.dist.nbytes


def test_landmarks_of_other_fields_are_ignored_not_misread() -> None:
    buf = io.BytesIO()
    np.savez(buf, __kinds__=np.frombuffer(b'{"dist": "array"}', dtype=np.uint8), dist=np.zeros(3))
    assert blobs.landmarks_from_bytes(buf.getvalue()) is None
    assert blobs.landmarks_from_bytes(b"not a zip") is None
