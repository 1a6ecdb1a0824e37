"""Rules a route must keep besides the least risk: the one interface every rule plugs into.

A :class:`Constraint` (UAS zones, obstacle clearance, a ground-risk class cap, ...) sees the
flight being planned and turns the map's weights into the weights the planner runs on:

- ``inf`` where the rule says *never* (the planner treats it as impassable and stays exact on
  what remains);
- a factor >= 1 where the rule only discourages (a conditional zone);
- never lower: :func:`apply_all` refuses a constraint that lowers any weight, because a rule
  must not make a route *more* willing to fly anywhere.

After planning, each constraint reports what the route met under its own key of the receipt
(``zones``, ``obstacles``, ...), and explains a blocked start, goal or a missing route in
words the operator can act on.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from saferoute.geo import LatLon
from saferoute.mapfile import ClassMap


@dataclass(frozen=True)
class Flight:
    """What a rule may depend on besides the map."""

    start: LatLon
    goal: LatLon
    altitude_m: float
    """Metres above the take-off point (MAVLink frame 3)."""
    speed_mps: float
    departure: datetime
    """Take-off time, UTC (now when the user gave none)."""


class Constraint(Protocol):
    """A rule the planner keeps. Implementations are small immutable objects."""

    @property
    def key(self) -> str:
        """Its section of the receipt, e.g. ``"zones"`` (read-only: frozen dataclasses
        implement it as a field)."""
        ...

    def apply(
        self, cmap: ClassMap, weights: npt.NDArray[np.float64], flight: Flight
    ) -> npt.NDArray[np.float64]:
        """The weights with this rule applied: ``inf`` where never, raised where discouraged,
        nowhere lower. May return ``weights`` itself when the rule changes nothing."""
        ...

    def blocked(self, cmap: ClassMap, pixel: tuple[int, int], flight: Flight) -> str | None:
        """Why ``pixel`` (row, col) is impassable under this rule, or None if it is not."""
        ...

    def report(
        self, cmap: ClassMap, waypoints: npt.NDArray[np.float64], flight: Flight
    ) -> dict[str, Any]:
        """What the route (continuous ``(row, col)`` waypoints) meets under this rule, JSON."""
        ...


def apply_all(
    constraints: Sequence[Constraint],
    cmap: ClassMap,
    weights: npt.NDArray[np.float64],
    flight: Flight,
) -> npt.NDArray[np.float64]:
    """``weights`` with every constraint applied in turn.

    A constraint may also have a ``prepare(cmap, flight) -> None``: what its report will need
    and the weights do not (the ground risk's population per cell), computed on a thread of
    its own meanwhile, done when this returns. Such work runs mostly without the GIL (GDAL's
    decoding, numpy's sums), so it takes the core that the rules leave idle: on a fresh
    process most of their time is spent waiting for numba's start-up.

    Raises
    ------
    ValueError
        A constraint lowered a weight or changed the shape (a bug in that constraint).
    """
    prepares = [p for p in (getattr(c, "prepare", None) for c in constraints) if p is not None]
    pool = ThreadPoolExecutor(max_workers=1)
    try:
        ahead = [pool.submit(prepare, cmap, flight) for prepare in prepares]
        w = weights
        for c in constraints:
            out = c.apply(cmap, w, flight)
            if out.shape != w.shape:
                raise ValueError(f"constraint {c.key!r} changed the weight map's shape")
            if out is not w and bool(np.any(out < w)):
                raise ValueError(f"constraint {c.key!r} lowered weights; rules may only raise them")
            w = out
        for done in ahead:
            done.result()
    finally:  # a rule's error is not held up by a prepare still running (it ends on its own)
        pool.shutdown(wait=False, cancel_futures=True)
    return w


def why_blocked(
    constraints: Sequence[Constraint], cmap: ClassMap, pixel: tuple[int, int], flight: Flight
) -> list[str]:
    """Every constraint's reason for ``pixel`` being impassable (empty: none blocks it)."""
    reasons = [c.blocked(cmap, pixel, flight) for c in constraints]
    return [r for r in reasons if r]


def no_route_hints(
    constraints: Sequence[Constraint],
    cmap: ClassMap,
    weights: npt.NDArray[np.float64],
    flight: Flight,
) -> list[str]:
    """What made a route impossible, from the constraints that can say (an optional
    ``why_no_route(cmap, weights, flight) -> str | None``, e.g. the densest unavoidable
    place of a ground-risk cap)."""
    hints = []
    for c in constraints:
        explain = getattr(c, "why_no_route", None)
        hint = explain(cmap, weights, flight) if explain is not None else None
        if hint:
            hints.append(str(hint))
    return hints
