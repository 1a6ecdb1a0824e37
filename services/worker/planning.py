"""A mission's routes under its rules: the request's options (filed by
:func:`services.api.convert.flight_rules`) -> :mod:`saferoute.rules` -> the planner.

The rules are the library's, built in the one place the CLI builds them too: obstacles always,
the zones of the mission's zone sets (its tenant's and the server's, read from the blob store
by digest), the ground risk and the risk model's weights. A route that cannot keep them is the
library's clear error (start or goal in a blocking zone, no way around, the densest place
under ``max_igrc``), and so the mission's answer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from saferoute import obstacles, rules, sora, timing, zones
from saferoute.errors import SafeRouteError
from saferoute.fence import DEFAULT_BUFFER_M, FencePolygon
from saferoute.geo import LatLon
from saferoute.mapfile import ClassMap
from saferoute.planner import Landmarks
from saferoute.route import Route, plan_alternatives, plan_route
from services.core import blobs, zonesets
from services.core.settings import Settings

MAP_NAME = "the mission's map"


@dataclass(frozen=True)
class Planned:
    routes: list[Route]
    """The recommended route first, then the alternatives (one route unless asked)."""
    zone_rule: zones.ZoneConstraint | None

    def for_files(
        self, cmap: ClassMap | None, index: int
    ) -> tuple[list[zones.ZoneShape], list[FencePolygon]]:
        """What route ``index``'s files carry of the zones: the zones to draw, the exclusion
        fences of the blocking ones near its corridor (``cmap``: the map planned on, None
        for a tiled map, which plans without zones)."""
        if self.zone_rule is None:
            return [], []
        assert cmap is not None, "zones are applied on single-file maps only"
        return zones.for_files(self.zone_rule, cmap, self.routes[index], DEFAULT_BUFFER_M)


def options(settings: Settings, filed: dict[str, Any]) -> rules.RuleOptions:
    """The library's options from a mission's filed rules (missing keys: the defaults).

    Raises
    ------
    SafeRouteError
        A zone set's file is gone from the blob store.
    """
    uas = filed.get("uas") or {}
    try:
        found = zonesets.zones_of(settings, filed.get("zones", []))
    except blobs.BlobMissingError:
        raise SafeRouteError(
            "a zone set of this mission is gone from the blob store: upload it again"
        ) from None
    return rules.RuleOptions(
        clearance_m=filed.get("clearance_m", obstacles.DEFAULT_CLEARANCE_M),
        lateral_m=filed.get("lateral_m", obstacles.DEFAULT_LATERAL_M),
        zones=tuple(found),
        authorisations=frozenset(filed.get("authorisations", [])),
        risk=filed.get("risk", "classes"),
        max_igrc=filed.get("max_igrc"),
        uas=sora.Uas(
            uas.get("dimension_m", sora.DEFAULT_DIMENSION_M),
            uas.get("max_speed_mps", sora.DEFAULT_MAX_SPEED_MPS),
        ),
    )


def plan(
    settings: Settings, cmap: ClassMap, landmarks: Landmarks | None, req: dict[str, Any]
) -> Planned:
    """Plan the mission of request ``req`` on ``cmap``.

    Raises
    ------
    SafeRouteError
        The request cannot be planned (a retry would fail the same way).
    """
    filed: dict[str, Any] = req.get("rules", {})
    when = filed.get("departure")
    departure = timing.parse_departure(when) if when else timing.now()
    start = LatLon(req["start"]["lat"], req["start"]["lon"])
    goal = LatLon(req["goal"]["lat"], req["goal"]["lon"])
    altitude, speed = req["altitude_m"], req["speed_mps"]
    flight = rules.for_flight(
        options(settings, filed), cmap, altitude, departure, DEFAULT_BUFFER_M, MAP_NAME
    )
    common: dict[str, Any] = {
        "landmarks": landmarks if flight.keeps_landmarks else None,
        "weights": flight.weights,
        "constraints": flight.constraints,
        "departure": departure,
        "max_detour_pct": filed.get("max_detour_pct"),
    }
    k = int(filed.get("alternatives", 1))
    if k > 1:
        routes = plan_alternatives(cmap, start, goal, k, altitude, speed, **common)
    else:
        routes = [plan_route(cmap, start, goal, altitude, speed, **common)]
    return Planned(routes, flight.zone_rule)
