"""What a UAS geographical zone is once read: where, how high, when, and what it restricts.

Both ED-269 and ED-318 files become the same :class:`Zone`. Horizontal shapes are WGS84
polygons (``lon, lat``; circles already turned into polygons); vertical limits are metres,
with a missing lower limit read as the ground and a missing upper limit as unlimited (the
conservative reading); times are UTC.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any, Literal

from shapely import MultiPolygon, Polygon, unary_union

Restriction = Literal["PROHIBITED", "REQ_AUTHORISATION", "CONDITIONAL", "NO_RESTRICTION"]
RESTRICTIONS: tuple[Restriction, ...] = (
    "PROHIBITED",
    "REQ_AUTHORISATION",
    "CONDITIONAL",
    "NO_RESTRICTION",
)
Reference = Literal["AGL", "AMSL"]
"""ED-318's WGS84 (ellipsoid heights) is read as AMSL: both need the ground's elevation."""

DAY_S = 86_400


@dataclass(frozen=True)
class Volume:
    """One airspace volume of a zone."""

    shape: Polygon | MultiPolygon
    """WGS84 ``(lon, lat)``."""
    lower_m: float = 0.0
    upper_m: float = math.inf
    lower_ref: Reference = "AGL"
    upper_ref: Reference = "AGL"

    @property
    def amsl(self) -> bool:
        """Whether a limit is above mean sea level (and so needs the ground's elevation)."""
        return "AMSL" in (self.lower_ref, self.upper_ref)

    def band_overlaps(self, altitude_m: float, ground: Ground | None = None) -> tuple[bool, bool]:
        """``(overlaps, assumed)``: whether the flight's band, the ground to ``altitude_m``
        above the take-off point, may meet this volume, and whether that rests on an
        assumption.

        AGL limits compare directly. An AMSL limit needs the ground's elevation. Without it
        (``ground`` None), an AMSL lower limit is taken as the ground and an AMSL upper limit
        as above the flight, so an AMSL volume always counts (``assumed`` True). With the
        ``ground`` under this volume from a terrain model: an AMSL floor counts when it is not
        above the flight's altitude AMSL (take-off ground + ``altitude_m``), an AMSL ceiling
        when it is above the lowest ground under the volume (a volume wholly under the ground
        is not flown through); ``assumed`` False.
        """
        if ground is None:
            lower = 0.0 if self.lower_ref == "AMSL" else self.lower_m
            upper = math.inf if self.upper_ref == "AMSL" else self.upper_m
            return lower <= altitude_m and upper > 0.0, self.amsl
        top = ground.takeoff_m + altitude_m
        floor_ok = self.lower_m <= top if self.lower_ref == "AMSL" else self.lower_m <= altitude_m
        ceiling_ok = (
            self.upper_m > ground.lowest_m if self.upper_ref == "AMSL" else self.upper_m > 0
        )
        return floor_ok and ceiling_ok, False


@dataclass(frozen=True)
class Ground:
    """The ground elevation [m, the terrain model's datum, read as mean sea level] a volume's
    AMSL limits are compared with: at the take-off point and the lowest and highest under the
    volume (on the map)."""

    takeoff_m: float
    lowest_m: float
    highest_m: float


@dataclass(frozen=True)
class DailyPeriod:
    """Active on ``days`` (0 Monday .. 6 Sunday) from ``start_s`` to ``end_s`` seconds after
    midnight UTC; an end at or before the start runs past midnight into the next day."""

    days: frozenset[int]
    start_s: int = 0
    end_s: int = DAY_S


@dataclass(frozen=True)
class Period:
    """One entry of a zone's applicability: between ``start`` and ``end`` (None: open), and
    within that only during ``schedule`` when it has one."""

    start: datetime | None = None
    end: datetime | None = None
    schedule: tuple[DailyPeriod, ...] = ()

    def intervals(self, t0: datetime, t1: datetime) -> list[tuple[datetime, datetime]]:
        """The parts of ``[t0, t1]`` when this period is active."""
        lo = t0 if self.start is None else max(t0, self.start)
        hi = t1 if self.end is None else min(t1, self.end)
        if lo > hi:
            return []
        if not self.schedule:
            return [(lo, hi)]
        out = []
        day = datetime.combine(lo.date(), datetime.min.time(), lo.tzinfo) - timedelta(days=1)
        while day <= hi:
            for p in self.schedule:
                if day.weekday() not in p.days:
                    continue
                end_s = p.end_s if p.end_s > p.start_s else p.end_s + DAY_S
                a = max(lo, day + timedelta(seconds=p.start_s))
                b = min(hi, day + timedelta(seconds=end_s))
                if a <= b:
                    out.append((a, b))
            day += timedelta(days=1)
        return out


@dataclass(frozen=True)
class Zone:
    """A UAS geographical zone."""

    identifier: str
    name: str
    restriction: Restriction
    volumes: tuple[Volume, ...]
    applicability: tuple[Period, ...] = (Period(),)
    """When it applies; one open :class:`Period` means always."""
    conditions: str = ""
    """``restrictionConditions`` and ``message``: what the operator must do."""
    advisory: bool = False
    """Not from an authority (e.g. drawn from OpenStreetMap): a hint, not the official zone."""
    source: str = ""
    shape: Polygon | MultiPolygon = field(init=False, repr=False, compare=False)
    """The union of the volumes' shapes."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "shape", unary_union([v.shape for v in self.volumes]))

    def active(self, t0: datetime, t1: datetime) -> list[tuple[datetime, datetime]]:
        """The parts of ``[t0, t1]`` when the zone applies (empty: not at all)."""
        out: list[tuple[datetime, datetime]] = []
        for p in self.applicability:
            out.extend(p.intervals(t0, t1))
        return sorted(out)

    def volumes_for(
        self, altitude_m: float, grounds: Mapping[Volume, Ground | None] | None = None
    ) -> tuple[list[Volume], bool]:
        """The volumes the flight's band may meet, and whether any of them rests on the
        AMSL assumption (see :meth:`Volume.band_overlaps`); ``grounds`` holds the ground under
        AMSL volumes when a terrain model is known (a volume it lacks: the conservative rule)."""
        hits, assumed = [], False
        for v in self.volumes:
            overlaps, amsl = v.band_overlaps(altitude_m, (grounds or {}).get(v))
            if overlaps:
                hits.append(v)
                assumed = assumed or amsl
        return hits, assumed


@dataclass(frozen=True)
class ZoneSet:
    """The zones of one file, and what was read with a warning."""

    zones: tuple[Zone, ...]
    format: str
    """``ED-269``, ``ED-318`` or ``OSM`` (advisory)."""
    source: str
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class ZoneShape:
    """A zone as a file draws it: its shape (WGS84 ``lon, lat``) and its receipt entry
    (``id``, ``name``, ``restriction``, ``advisory``, ``blocking``, ``authorised``, ...)."""

    shape: Polygon | MultiPolygon
    properties: dict[str, Any]
