"""Plumbing shared by the writers: atomic files, waypoint roles and the receipt summary."""

from __future__ import annotations

import contextlib
import math
import os
import secrets
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from saferoute.geo import ground_distance_m
from saferoute.mission import Mission

ALTITUDE_FRAME = "relative to home"
"""How every altitude we write is referenced (MAVLink frame 3, GLOBAL_RELATIVE_ALT)."""


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one.

    The temporary file lives in the same directory, because ``os.replace`` is atomic only
    within one file system. It is created with mode 0o666 so the umask applies as it would to
    a plain ``open``.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def role(index: int, count: int) -> str:
    """``takeoff`` for the first waypoint, ``goal`` for the last, ``waypoint`` in between."""
    if index == 0:
        return "takeoff"
    return "goal" if index == count - 1 else "waypoint"


def route_length_m(mission: Mission) -> float:
    """Geodesic length of the polyline through the waypoints [m]."""
    wps = mission.waypoints
    return sum(ground_distance_m(a, b) for a, b in zip(wps, wps[1:], strict=False))


def _number(receipt: Mapping[str, Any], *keys: str) -> float | None:
    for key in keys:
        value = receipt.get(key)
        if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
    return None


def receipt_numbers(mission: Mission) -> dict[str, float]:
    """The few numbers a human checks first, from the receipt where it has them.

    Lengths fall back to the geodesic length of the waypoints, which is what the vehicle
    flies, so a preview is informative even without a receipt. Keys of the result:
    ``length_m``, ``straight_m``, ``detour_pct`` and, only when the receipt gives costs,
    ``cost_ratio`` (route cost / straight-line cost, dimensionless; below 1 is safer).
    """
    r = mission.receipt
    length = _number(r, "length_m", "route_length_m")
    if length is None:
        length = route_length_m(mission)
    straight = _number(r, "straight_length_m", "straight_m")
    if straight is None:
        straight = ground_distance_m(mission.waypoints[0], mission.waypoints[-1])
    out = {"length_m": length, "straight_m": straight}
    detour = _number(r, "detour_pct")
    if detour is None and straight > 0:
        detour = 100.0 * (length / straight - 1.0)
    if detour is not None:
        out["detour_pct"] = detour
    ratio = _number(r, "cost_ratio")
    cost, straight_cost = _number(r, "cost", "route_cost"), _number(r, "straight_cost")
    if ratio is None and cost is not None and straight_cost:
        ratio = cost / straight_cost
    if ratio is not None:
        out["cost_ratio"] = ratio
    return out


def summary_lines(mission: Mission) -> list[str]:
    """A short human-readable summary of the mission and its receipt (ASCII plus names)."""
    n = receipt_numbers(mission)
    lines = [
        f"{mission.name}: {len(mission.waypoints)} waypoints, "
        f"{mission.altitude_m:g} m {ALTITUDE_FRAME}, {mission.speed_mps:g} m/s",
        f"length {n['length_m']:.0f} m, straight line {n['straight_m']:.0f} m"
        + (f", detour {n['detour_pct']:+.1f} %" if "detour_pct" in n else ""),
    ]
    if "cost_ratio" in n:
        lines.append(f"risk cost vs straight line: {n['cost_ratio']:.2f} x")
    return lines
