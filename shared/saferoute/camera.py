"""The downward camera: its ground footprint and which objects it sees.

The paper's camera: PointGrey Blackfly 1288 x 964 with a Kowa LM3PB lens, horizontal FOV
97.40 deg; at 50 m above ground the footprint is about 114 m x 85 m and the camera GSD
8.84 cm/px. The long side of the image is taken along the direction of flight, so the UAV
sees 57 m ahead (about 5 s at 11 m/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Camera:
    hfov_deg: float = 97.40
    sensor_px: tuple[int, int] = (1288, 964)

    def footprint_m(self, altitude_m: float) -> tuple[float, float]:
        """(long side, short side) of the ground footprint at ``altitude_m`` [m]."""
        long_side = 2.0 * altitude_m * math.tan(math.radians(self.hfov_deg) / 2.0)
        return long_side, long_side * self.sensor_px[1] / self.sensor_px[0]

    def gsd_m(self, altitude_m: float) -> float:
        """Ground size of one camera pixel [m]."""
        return self.footprint_m(altitude_m)[0] / self.sensor_px[0]


def frame_axes(heading: tuple[float, float]) -> tuple[FloatArray, FloatArray]:
    """Unit vectors (along, across) in metres east/north for a direction of flight."""
    along = np.asarray(heading, dtype=np.float64)
    n = float(np.hypot(along[0], along[1]))
    along = np.array([0.0, 1.0]) if n == 0 else along / n
    return along, np.array([along[1], -along[0]])


def in_rectangle(
    x: FloatArray,
    y: FloatArray,
    centre: tuple[float, float],
    heading: tuple[float, float],
    length_m: float,
    width_m: float,
) -> npt.NDArray[np.bool_]:
    """Which points lie in the ``length x width`` rectangle about ``centre``, long side along
    ``heading`` (a direction vector east/north)."""
    along, across = frame_axes(heading)
    dx, dy = x - centre[0], y - centre[1]
    a = dx * along[0] + dy * along[1]
    c = dx * across[0] + dy * across[1]
    inside: npt.NDArray[np.bool_] = (np.abs(a) <= length_m / 2) & (np.abs(c) <= width_m / 2)
    return inside


def rectangle_corners(
    centre: tuple[float, float], heading: tuple[float, float], length_m: float, width_m: float
) -> FloatArray:
    """The 4 corners (x, y) of such a rectangle, for drawing."""
    along, across = frame_axes(heading)
    c = np.asarray(centre, dtype=np.float64)
    out = [
        c + sa * along * length_m / 2 + sc * across * width_m / 2
        for sa, sc in ((1, 1), (1, -1), (-1, -1), (-1, 1))
    ]
    return np.array(out)
