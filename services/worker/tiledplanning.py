"""A mission on a tiled (city-wide) map: :func:`saferoute.cityroute.plan` under the rules a
tiled map keeps.

- Obstacles: baked into the map's classes when it was built (:mod:`saferoute.tiledrules`:
  every mapped obstacle impassable, grown by the baked lateral margin);
  :func:`~saferoute.tiledrules.check_flight` refuses a flight that asks for more
  (``lateral_m`` over the baked margin, ``altitude_m`` below ``clearance_m``).
- Zones: the mission's zones (its zone sets' and the server's) and authorisations, kept as
  on a single-file map (:mod:`saferoute.tiledzones`: the same rule, overlaid on each block
  the search loads); the receipt's ``zones`` section and the files' zones and exclusion
  fences as on a single-file map. A tiled map has no terrain layer: AMSL limits are read
  conservatively.
- Ground risk (``risk`` people/blend, ``max_igrc``), ``max_detour_pct`` and
  ``alternatives`` > 1: refused by name (a tiled map has no population layers; the
  city-wide search makes one route).

Maps up to ``tiled_exact_max_pixels`` are planned exactly, larger ones in metro mode (its
receipt says ``"exact": false`` and its measured gap).
"""

from __future__ import annotations

from typing import Any

from saferoute import cityroute, citywide, rules, timing
from saferoute.errors import InputError
from saferoute.geo import LatLon
from saferoute.route import Route
from saferoute.tiledrules import BLOCKED, check_flight
from saferoute.tiles import TiledMap
from services.core.settings import Settings
from services.worker import planning

_UNSUPPORTED = ("max_detour_pct", "max_igrc")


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
        zones=rules.zone_rule(opts),
    )
    route = Route(done.mission, done.receipt, done.route.path, done.waypoint_pixels)
    on = None if done.zones is None else (tmap.grid, done.zones.applied)
    return planning.Planned([route], None if done.zones is None else done.zones.rule, on)
