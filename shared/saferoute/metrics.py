"""Safety metrics of a flight (the paper's safety metric).

``C_g = sum over every object seen in the FOV, every frame, of alpha x exp(-D)`` with ``D``
the ground distance [m] between the UAV and the object. Because it sums over frames it
depends on the frame rate: compare flights at the same ``fps`` only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass
class FlightMetrics:
    alpha: float = 1.0
    dt_s: float = 0.5
    cg: float = 0.0
    objects_seen: int = 0
    histogram_0_10m: list[int] = field(default_factory=lambda: [0] * 10)
    min_distance_m: float = float("inf")
    time_within_5m_s: float = 0.0
    time_within_10m_s: float = 0.0
    path_length_m: float = 0.0
    straight_length_m: float = 0.0
    replans: int = 0
    replan_times_s: list[float] = field(default_factory=list)
    replan_detours_m: list[float] = field(default_factory=list)
    """Per replan: how much longer the path ahead became [m] (negative: shorter)."""
    replans_refused: int = 0
    """Threats seen for which no local path kept the detour budget (the path was kept)."""
    frames: int = 0
    flight_time_s: float = 0.0
    _distinct: set[str] = field(default_factory=set)

    def observe(self, ids: npt.NDArray[Any], distances_m: FloatArray) -> None:
        """One frame: the objects in the FOV and their ground distances to the UAV."""
        self.frames += 1
        if distances_m.size == 0:
            return
        self.cg += float(self.alpha * np.exp(-distances_m).sum())
        self.objects_seen += int(distances_m.size)
        self._distinct.update(str(i) for i in ids)
        hist, _ = np.histogram(distances_m, bins=10, range=(0.0, 10.0))
        self.histogram_0_10m = [a + int(b) for a, b in zip(self.histogram_0_10m, hist, strict=True)]
        d = float(distances_m.min())
        self.min_distance_m = min(self.min_distance_m, d)
        if d < 5.0:
            self.time_within_5m_s += self.dt_s
        if d < 10.0:
            self.time_within_10m_s += self.dt_s

    def to_dict(self) -> dict[str, Any]:
        times = np.array(self.replan_times_s) if self.replan_times_s else np.zeros(0)
        s = self.straight_length_m
        return {
            "cg": round(self.cg, 9),
            "objects_seen": self.objects_seen,
            "distinct_objects": len(self._distinct),
            "histogram_0_10m": self.histogram_0_10m,
            "min_distance_m": None
            if not np.isfinite(self.min_distance_m)
            else round(self.min_distance_m, 2),
            "time_within_5m_s": round(self.time_within_5m_s, 2),
            "time_within_10m_s": round(self.time_within_10m_s, 2),
            "path_length_m": round(self.path_length_m, 2),
            "straight_length_m": round(s, 2),
            "detour_pct": round(100.0 * (self.path_length_m - s) / s, 2) if s > 0 else 0.0,
            "replans": self.replans,
            "replans_refused": self.replans_refused,
            "replan_detours_m": [round(v, 2) for v in self.replan_detours_m],
            "replan_time_median_ms": round(1e3 * float(np.median(times)), 2)
            if times.size
            else None,
            "replan_time_p95_ms": round(1e3 * float(np.percentile(times, 95)), 2)
            if times.size
            else None,
            "frames": self.frames,
            "flight_time_s": round(self.flight_time_s, 2),
        }
