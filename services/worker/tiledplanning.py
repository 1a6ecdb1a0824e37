"""A mission on a tiled (city-wide) map: :func:`saferoute.cityroute.plan` under the rules a
tiled map keeps.

- Obstacles: baked into the map's classes when it was built (:mod:`saferoute.tiledrules`:
  every mapped obstacle impassable, grown by the baked lateral margin);
  :func:`~saferoute.tiledrules.check_flight` refuses a flight that asks for more
  (``lateral_m`` over the baked margin, ``altitude_m`` below ``clearance_m``).
- Zones: not applied on tiled maps yet, so a mission any of whose zones (its zone sets' and
  the server's) reaches the map is refused by name; zones wholly off the map change nothing.
- Ground risk (``risk`` people/blend, ``max_igrc``), ``max_detour_pct`` and
  ``alternatives`` > 1: refused by name (a tiled map has no population layers; the
  city-wide search makes one route).

Maps up to ``tiled_exact_max_pixels`` are planned exactly, larger ones in metro mode (its
receipt says ``"exact": false`` and its measured gap).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import shapely.geometry

from saferoute import cityroute, citywide, timing
from saferoute.errors import InputError
from saferoute.geo import Grid, LatLon
from saferoute.route import Route
from saferoute.tiledrules import BLOCKED, check_flight
from saferoute.tiles import TiledMap
from saferoute.zones import Zone
from services.core.settings import Settings
from services.worker import planning

_UNSUPPORTED = ("max_detour_pct", "max_igrc")
_EDGE_DEG = 0.002
"""The map's lon/lat box is widened by this much [deg] (~200 m) before zones are matched:
more than the zones' margin, so a zone that could block a pixel is never taken as off it."""


def plan(
    settings: Settings,
    tmap: TiledMap,
    req: dict[str, Any],
    pre: citywide.Precomputed | None = None,
) -> planning.Planned:
    """Plan the mission of request ``req`` on the tiled map ``tmap`` (``pre``: its stored
    coarse grid, :func:`services.core.tiledmaps.precomputed`).

    Raises
    ------
    SafeRouteError
        The request cannot be planned on a tiled map, or has no route (the mission's
        answer: a retry would fail the same way).
    """
    filed: dict[str, Any] = req.get("rules", {})
    given = [name for name in _UNSUPPORTED if filed.get(name) is not None]
    if filed.get("risk", "classes") != "classes":
        given.append("risk")
    if int(filed.get("alternatives", 1)) > 1:
        given.append("alternatives")
    if given:
        raise InputError(
            f"{', '.join(given)}: not offered on tiled (city-wide) maps, this map is "
            f"{tmap.shape[1]} x {tmap.shape[0]} px; ask for a bbox up to "
            f"{settings.max_map_pixels} px for them"
        )
    opts = planning.options(settings, filed)
    _refuse_zones(tmap.grid, opts.zones, opts.authorisations)
    altitude, speed = req["altitude_m"], req["speed_mps"]
    section = check_flight(tmap.index.meta, altitude, opts.clearance_m, opts.lateral_m)
    when = filed.get("departure")
    departure = timing.parse_departure(when) if when else timing.now()
    start = LatLon(req["start"]["lat"], req["start"]["lon"])
    goal = LatLon(req["goal"]["lat"], req["goal"]["lon"])
    for what, p in (("start", start), ("goal", goal)):
        r, c = tmap.grid.pixel_of(p, what)
        if tmap.window(r, r + 1, c, c + 1)[0, 0] == BLOCKED:
            raise InputError(
                f"{what} {p.lat:.6f},{p.lon:.6f} is inside the obstacle envelope of this tiled "
                f"map (within {section['lateral_m']:g} m of a mapped obstacle; on a tiled map "
                "every obstacle is impassable at any altitude): move it into the open"
            )
    h, w = tmap.shape
    mode: citywide.Mode = "exact" if h * w <= settings.tiled_exact_max_pixels else "metro"
    done = cityroute.plan(
        tmap,
        start,
        goal,
        altitude,
        speed,
        mode,
        pre,
        departure=departure,
        sections={"obstacles": section},
    )
    route = Route(done.mission, done.receipt, done.route.path, done.waypoint_pixels)
    return planning.Planned([route], None)


def _refuse_zones(grid: Grid, found: tuple[Zone, ...], authorisations: frozenset[str]) -> None:
    rows = np.array([0.0, 0.0, grid.height, grid.height, grid.height / 2, 0.0])
    cols = np.array([0.0, grid.width, grid.width, 0.0, grid.width / 2, grid.width / 2])
    lat, lon = grid.to_latlon(cols, rows)
    box = shapely.geometry.box(
        float(lon.min()) - _EDGE_DEG,
        float(lat.min()) - _EDGE_DEG,
        float(lon.max()) + _EDGE_DEG,
        float(lat.max()) + _EDGE_DEG,
    )
    near = [z.identifier for z in found if z.shape.intersects(box)]
    if near or authorisations:
        names = ", ".join(near[:5]) + (f" and {len(near) - 5} more" if len(near) > 5 else "")
        what = f"zones {names} reach this tiled map" if near else "authorisations were given"
        raise InputError(
            f"{what}: zones are not applied on tiled (city-wide) maps yet; plan on a map "
            "up to max_map_pixels for them"
        )
