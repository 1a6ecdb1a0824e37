"""Zones as a rule the planner keeps (:class:`saferoute.constraints.Constraint`).

For one flight, a zone *applies* when it is active at some moment of the flight window and one
of its volumes overlaps the flight's band (the ground to the flight altitude; AMSL limits are
read against the map's ``terrain`` layer when it has one, else conservatively, see
:meth:`~saferoute.zones.model.Volume.band_overlaps`). Of the zones
that apply:

- ``PROHIBITED``, and ``REQ_AUTHORISATION`` without an authorisation for that zone, *block*:
  every pixel whose cell comes within ``margin_m`` of the zone is impassable (the zone grown by
  the margin, rasterised with every touched cell), so no straight piece of the route through
  passable cells comes nearer than the margin;
- ``CONDITIONAL`` multiplies the weights inside it by ``conditional_factor`` (and is listed);
- ``NO_RESTRICTION`` and authorised zones change nothing and are listed when the route
  crosses them.

The flight window. How long the flight lasts depends on the route, which depends on the zones;
zones are therefore evaluated over a safe bound, from departure to departure +
``OVERHEAD_S`` + ``window_factor`` x the straight line / speed. After planning, the report
times the real route; if it lasts longer than the bound and a zone that becomes active in the
extra time would block the route, planning fails with that zone named (never a silent
route), and a larger ``window_factor`` plans for the longer window.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from functools import lru_cache
from typing import Any

import numpy as np
import numpy.typing as npt
import shapely
from affine import Affine
from pyproj import CRS, Transformer
from rasterio.features import rasterize
from shapely import LineString, Polygon
from shapely.geometry.base import BaseGeometry

from saferoute.constraints import Flight
from saferoute.errors import InputError, NoRouteError
from saferoute.fence import MAX_VERTICES, FencePolygon
from saferoute.geo import Grid, LatLon, ground_distance_m
from saferoute.mapfile import ClassMap
from saferoute.zones.model import Ground, Volume, Zone, ZoneShape

DEFAULT_MARGIN_M = 10.0
DEFAULT_CONDITIONAL_FACTOR = 2.0
DEFAULT_WINDOW_FACTOR = 3.0
OVERHEAD_S = 300.0
"""Take-off, climb, landing and holding added to the flight window [s]."""
BLOCKING = ("PROHIBITED", "REQ_AUTHORISATION")
NEAR_M = 50.0
"""The receipt lists zones the route crosses or passes within the margin + this [m]."""


@lru_cache(maxsize=16)
def _transformer(crs: CRS, inverse: bool) -> Transformer:
    # building a transformer takes ~0.1 s; a plan projects every zone near the map with one
    wgs84 = CRS.from_epsg(4326)
    return Transformer.from_crs(*((crs, wgs84) if inverse else (wgs84, crs)), always_xy=True)


def to_crs(geom: BaseGeometry, crs: CRS, inverse: bool = False) -> BaseGeometry:
    """``geom`` (WGS84 lon, lat) in ``crs``; ``inverse``: from ``crs`` to WGS84."""
    tr = _transformer(crs, inverse)

    def f(xy: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        x, y = tr.transform(xy[:, 0], xy[:, 1])
        return np.column_stack([x, y])

    return shapely.transform(geom, f)


@dataclass(frozen=True)
class Terrain:
    """The map's ``terrain`` layer (a DTM), against which AMSL zone limits are read (see
    :meth:`~saferoute.zones.model.Volume.band_overlaps`): altitudes are above the take-off
    point, so the flight's altitude AMSL is the take-off ground + the altitude."""

    grid: Grid
    elevation: npt.NDArray[np.float32]
    takeoff_m: float

    @classmethod
    def of(cls, cmap: ClassMap, flight: Flight) -> Terrain | None:
        """The terrain of ``cmap`` for ``flight`` (``None``: the map has no terrain layer)."""
        layer = cmap.layers.get("terrain")
        if layer is None:
            return None
        r, c = cmap.grid.pixel_of(flight.start, "start")
        return cls(cmap.grid, layer.values, float(layer.values[r, c]))

    def under(self, volume: Volume) -> Ground | None:
        """The ground under ``volume`` on the map (every cell it touches); ``None`` when it
        touches none (then the conservative rule holds)."""
        shape_m = to_crs(volume.shape, self.grid.crs)
        mask = ZoneConstraint._rasterise(self.grid, [shape_m], 0.0, touched=True)
        if not mask.any():
            return None
        under = self.elevation[mask]
        return Ground(self.takeoff_m, float(under.min()), float(under.max()))


@dataclass(frozen=True)
class Applied:
    """A zone that applies to a flight."""

    zone: Zone
    volumes: tuple[Volume, ...]
    """The volumes the flight's band may meet."""
    active: tuple[tuple[datetime, datetime], ...]
    amsl_assumed: bool
    authorised: bool
    shape_m: BaseGeometry
    """The union of ``volumes`` in the map's CRS [m]."""
    ground: Ground | None = None
    """The ground under its AMSL volumes, when they were read against a terrain model."""

    @property
    def vertical_rule(self) -> str:
        """How its limits were read: ``AGL``, ``AMSL with the terrain model`` or ``AMSL,
        conservative (no terrain model)``."""
        if self.ground is not None:
            return "AMSL with the terrain model"
        return "AMSL, conservative (no terrain model)" if self.amsl_assumed else "AGL"

    @property
    def blocking(self) -> bool:
        return self.zone.restriction == "PROHIBITED" or (
            self.zone.restriction == "REQ_AUTHORISATION" and not self.authorised
        )

    def describe(self) -> str:
        z = self.zone
        advisory = " (advisory)" if z.advisory else ""
        return f"{z.restriction} zone {z.identifier} {z.name!r}{advisory}"

    def entry(self, line_m: LineString, margin_m: float) -> dict[str, Any]:
        z = self.zone
        low = min(v.lower_m for v in self.volumes)
        high = max(v.upper_m for v in self.volumes)
        return {
            "id": z.identifier,
            "name": z.name,
            "restriction": z.restriction,
            "advisory": z.advisory,
            "authorised": self.authorised,
            "blocking": self.blocking,
            "active": [{"from": a.isoformat(), "to": b.isoformat()} for a, b in self.active],
            "metres_inside": round(float(line_m.intersection(self.shape_m).length), 2),
            "distance_m": round(float(line_m.distance(self.shape_m)), 2),
            "lower_m": round(low, 1),
            "upper_m": None if math.isinf(high) else round(high, 1),
            "amsl_assumed": self.amsl_assumed,
            "vertical_rule": self.vertical_rule,
            **(
                {}
                if self.ground is None
                else {
                    "ground_m": {
                        "lowest": round(self.ground.lowest_m, 1),
                        "highest": round(self.ground.highest_m, 1),
                    },
                    "takeoff_ground_m": round(self.ground.takeoff_m, 1),
                }
            ),
            "conditions": z.conditions,
            "source": z.source,
        }


@dataclass
class _Evaluation:
    cmap: ClassMap
    flight: Flight
    window: tuple[datetime, datetime]
    applied: list[Applied]
    blocked: npt.NDArray[np.bool_]


@dataclass(frozen=True)
class ZoneConstraint:
    """UAS zones for :func:`saferoute.route.plan_route` (see the module docstring)."""

    zones: tuple[Zone, ...]
    authorisations: frozenset[str] = frozenset()
    """Identifiers of the REQ_AUTHORISATION zones the operator holds an authorisation for."""
    margin_m: float = DEFAULT_MARGIN_M
    conditional_factor: float = DEFAULT_CONDITIONAL_FACTOR
    window_factor: float = DEFAULT_WINDOW_FACTOR
    key: str = "zones"
    _cache: list[_Evaluation] = field(default_factory=list, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.margin_m) and 0.0 <= self.margin_m <= 1000.0):
            raise InputError(f"the zone margin must be 0 to 1000 m, got {self.margin_m!r}")
        if not (math.isfinite(self.conditional_factor) and self.conditional_factor >= 1.0):
            raise InputError(
                f"the conditional-zone factor must be at least 1, got {self.conditional_factor!r}"
            )
        if not (math.isfinite(self.window_factor) and 1.0 <= self.window_factor <= 100.0):
            raise InputError(f"the window factor must be 1 to 100, got {self.window_factor!r}")
        known = {z.identifier for z in self.zones}
        unknown = sorted(self.authorisations - known)
        if unknown:
            raise InputError(
                f"authorisation for unknown zone(s) {', '.join(unknown)}; the zone files "
                "given have no zone with that identifier"
            )

    # -------------------------------------------------------------------- evaluation

    def window(self, flight: Flight) -> tuple[datetime, datetime]:
        """The flight window zones are evaluated over (a safe bound, see the module)."""
        straight = ground_distance_m(flight.start, flight.goal)
        seconds = OVERHEAD_S + self.window_factor * straight / flight.speed_mps
        return flight.departure, flight.departure + timedelta(seconds=seconds)

    def applied(
        self,
        grid: Grid,
        flight: Flight,
        window: tuple[datetime, datetime] | None = None,
        terrain: Terrain | None = None,
    ) -> list[Applied]:
        """The zones that apply to ``flight`` on ``grid``'s area during ``window`` (default
        :meth:`window`); AMSL limits are read against ``terrain`` when given, else
        conservatively."""
        t0, t1 = window or self.window(flight)
        area = shapely.box(*_lonlat_bounds(grid)).buffer(_deg(self.margin_m + 2 * grid.gsd_m))
        out = []
        for z in self.zones:
            if not z.shape.intersects(area):
                continue
            active = z.active(t0, t1)
            if not active:
                continue
            grounds = {v: terrain.under(v) for v in z.volumes if v.amsl} if terrain else {}
            volumes, assumed = z.volumes_for(flight.altitude_m, grounds)
            if not volumes:
                continue
            found = [g for v in volumes if (g := grounds.get(v)) is not None]
            ground = None
            if found:
                low, high = min(g.lowest_m for g in found), max(g.highest_m for g in found)
                ground = Ground(found[0].takeoff_m, low, high)
            shape = shapely.unary_union([v.shape for v in volumes])
            out.append(
                Applied(
                    z,
                    tuple(volumes),
                    tuple(active),
                    assumed,
                    z.identifier in self.authorisations,
                    to_crs(shape, grid.crs),
                    ground,
                )
            )
        return out

    def _evaluate(self, cmap: ClassMap, flight: Flight) -> _Evaluation:
        for e in self._cache:
            if e.cmap is cmap and e.flight == flight:
                return e
        window = self.window(flight)
        applied = self.applied(cmap.grid, flight, window, Terrain.of(cmap, flight))
        e = _Evaluation(cmap, flight, window, applied, self.blocked_cells(cmap.grid, applied))
        self._cache[:] = [e]  # one flight at a time: apply, blocked and report share it
        return e

    @staticmethod
    def _rasterise(
        grid: Grid, shapes_m: Sequence[BaseGeometry], margin_m: float, touched: bool
    ) -> npt.NDArray[np.bool_]:
        """The cells of ``grid`` the shapes grown by ``margin_m`` cover (``touched``: every
        cell they touch)."""
        if not shapes_m:
            return np.zeros(grid.shape, bool)
        # A hair more than the margin: cells touching the grown zone exactly at an edge count.
        grown = [s.buffer(margin_m + 1e-3 * grid.gsd_m, quad_segs=8) for s in shapes_m]
        mask: npt.NDArray[np.bool_] = rasterize(
            [(g, 1) for g in grown],
            out_shape=grid.shape,
            transform=Affine.from_gdal(*grid.geotransform),
            all_touched=touched,
            dtype="uint8",
        ).astype(bool)
        return mask

    # -------------------------------------------------------------------- Constraint

    def apply(
        self, cmap: ClassMap, weights: npt.NDArray[np.float64], flight: Flight
    ) -> npt.NDArray[np.float64]:
        e = self._evaluate(cmap, flight)
        raised = self.raised_cells(cmap.grid, e.applied)
        if not e.blocked.any() and raised is None:
            return weights
        out = weights.copy()
        if raised is not None:
            out[raised] *= self.conditional_factor
        out[e.blocked] = np.inf
        return out

    # The two rules on the cells of a grid: a map's, or any window of one (a tiled map
    # applies them block by block, :mod:`saferoute.tiledzones`). A window's cells get the
    # same answer as on the whole map: each cell is judged by its own square alone.

    def blocked_cells(self, grid: Grid, applied: Sequence[Applied]) -> npt.NDArray[np.bool_]:
        """The cells of ``grid`` no route may enter: every cell within the margin of a
        blocking zone of ``applied``."""
        blocking = [a.shape_m for a in applied if a.blocking]
        return self._rasterise(grid, blocking, self.margin_m, touched=True)

    def raised_cells(self, grid: Grid, applied: Sequence[Applied]) -> npt.NDArray[np.bool_] | None:
        """The cells of ``grid`` whose weight a CONDITIONAL zone of ``applied`` multiplies by
        ``conditional_factor`` (cell centre inside); None when no zone raises any."""
        conditional = [a.shape_m for a in applied if a.zone.restriction == "CONDITIONAL"]
        if not conditional or self.conditional_factor <= 1.0:
            return None
        return self._rasterise(grid, conditional, 0.0, touched=False)

    def reason(self, grid: Grid, applied: Sequence[Applied], pixel: tuple[int, int]) -> str:
        """Why ``pixel`` (row, col of ``grid``), a blocked cell, is impassable: the zones."""
        r, c = pixel
        x, y = grid.pixel_to_xy(np.array([c], float), np.array([r], float))
        point = shapely.Point(float(x[0]), float(y[0]))
        names = []
        for a in applied:
            if a.blocking and a.shape_m.distance(point) <= self.margin_m + grid.gsd_m:
                why = "unauthorised " if a.zone.restriction == "REQ_AUTHORISATION" else ""
                names.append(f"{why}{a.describe()}")
        inside = f"inside or within {self.margin_m:g} m of "
        return inside + ", ".join(names or [a.describe() for a in applied if a.blocking])

    def blocked(self, cmap: ClassMap, pixel: tuple[int, int], flight: Flight) -> str | None:
        e = self._evaluate(cmap, flight)
        if not e.blocked[pixel]:
            return None
        return self.reason(cmap.grid, e.applied, pixel)

    def report(
        self, cmap: ClassMap, waypoints: npt.NDArray[np.float64], flight: Flight
    ) -> dict[str, Any]:
        e = self._evaluate(cmap, flight)
        return self.report_on(cmap.grid, e.applied, Terrain.of(cmap, flight), waypoints, flight)

    def report_on(
        self,
        grid: Grid,
        applied: Sequence[Applied],
        terrain: Terrain | None,
        waypoints: npt.NDArray[np.float64],
        flight: Flight,
    ) -> dict[str, Any]:
        """:meth:`report` from the zones that apply on ``grid`` (a map without its classes
        in memory: a tiled one)."""
        line = route_line(grid, waypoints)
        t0, t1 = self.window(flight)
        arrival = flight.departure + timedelta(seconds=OVERHEAD_S + line.length / flight.speed_mps)
        if arrival > t1:
            self._recheck(grid, terrain, flight, line, (t1, arrival))
        # a route kept off a zone by the margin passes a little beyond it (the margin is
        # drawn in whole cells, simplified legs cut their own way): zones up to NEAR_M past
        # the margin are the ones it went around, and are listed with their distance
        reach = self.margin_m + NEAR_M
        near = [a for a in applied if line.distance(a.shape_m) <= reach]
        entries = [a.entry(line, self.margin_m) for a in near]
        entries.sort(key=lambda x: (-x["metres_inside"], x["distance_m"], x["id"]))
        notes = []
        if any(a.amsl_assumed for a in near):
            notes.append(
                "some zone limits are above mean sea level; without the ground elevation they "
                "are taken to reach from the ground through the flight altitude (conservative)"
            )
        if terrain is not None and any(
            z.volumes and any(v.amsl for v in z.volumes) for z in self.zones
        ):
            notes.append(
                "zone limits above mean sea level are read against the map's terrain model "
                f"(DTM): the flight is at {terrain.takeoff_m + flight.altitude_m:.1f} m AMSL "
                f"(take-off ground {terrain.takeoff_m:.1f} m + {flight.altitude_m:g} m); a "
                "zone counts when its floor is not above that and its ceiling is above the "
                "lowest ground under it"
            )
        if any(a.zone.advisory for a in near):
            notes.append(
                "advisory zones are drawn from OpenStreetMap, not from an authority: check the "
                "official zones before flight"
            )
        return {
            "window": {"from": t0.isoformat(), "to": t1.isoformat()},
            "amsl_rule": "terrain model" if terrain is not None else "conservative",
            "margin_m": self.margin_m,
            "conditional_factor": self.conditional_factor,
            "applied": len(applied),
            "blocking": sum(a.blocking for a in applied),
            "zones": entries,
            "notes": notes,
        }

    def _recheck(
        self,
        grid: Grid,
        terrain: Terrain | None,
        flight: Flight,
        line: LineString,
        extra: tuple[datetime, datetime],
    ) -> None:
        """The route outlasts the window: no zone active only in the extra time may block it."""
        late = [
            a
            for a in self.applied(grid, flight, extra, terrain)
            if a.blocking and line.distance(a.shape_m) <= self.margin_m
        ]
        if late:
            raise NoRouteError(
                f"the route lasts until {extra[1].isoformat()}, past the window the zones were "
                f"planned for (window factor {self.window_factor:g}), and then crosses "
                + ", ".join(a.describe() for a in late)
                + ": plan again with a larger --window-factor"
            )

    # -------------------------------------------------------------------- drawing

    def shapes(
        self, cmap: ClassMap, waypoints: npt.NDArray[np.float64], flight: Flight
    ) -> list[ZoneShape]:
        """The zones that apply on the map, with their receipt entries, for files to draw."""
        return self.shapes_on(cmap.grid, self._evaluate(cmap, flight).applied, waypoints)

    def shapes_on(
        self, grid: Grid, applied: Sequence[Applied], waypoints: npt.NDArray[np.float64]
    ) -> list[ZoneShape]:
        """:meth:`shapes` from the zones that apply on ``grid`` (a tiled map's)."""
        line = route_line(grid, waypoints)
        return [
            ZoneShape(
                shapely.unary_union([v.shape for v in a.volumes]), a.entry(line, self.margin_m)
            )
            for a in applied
        ]


def route_line(grid: Grid, waypoints: npt.NDArray[np.float64]) -> LineString:
    """The route through continuous ``(row, col)`` waypoints, in the map's CRS [m]."""
    x, y = grid.pixel_to_xy(waypoints[:, 1], waypoints[:, 0])
    return LineString(np.column_stack([x, y]))


def _lonlat_bounds(grid: Grid) -> tuple[float, float, float, float]:
    b = grid.bbox()
    return (b.west, b.south, b.east, b.north)


def _deg(metres: float) -> float:
    """Metres as degrees, generously (a degree of longitude is shorter than of latitude up
    to 80 deg north, where it is 1/6 of it: used only to pre-select zones near the map)."""
    return 6.0 * metres / 111_000.0


def exclusion_fences(
    shapes: Sequence[ZoneShape], grid: Grid, margin_m: float, route: LineString, near_m: float
) -> list[FencePolygon]:
    """Exclusion geofences (WGS84) for the blocking zones within ``near_m`` of ``route`` (in
    the map's CRS), each grown by the margin. Autopilots store few vertices: a polygon is
    simplified until it has at most :data:`~saferoute.fence.MAX_VERTICES`, after growing it by
    the simplification's tolerance first, so the fence still covers the zone and its margin."""
    back = _transformer(grid.crs, inverse=True)
    out = []
    for s in shapes:
        if not s.properties["blocking"]:
            continue
        shape_m = to_crs(s.shape, grid.crs)
        if shape_m.distance(route) > near_m:
            continue
        for tol in (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0):
            fence = shape_m.buffer(margin_m + tol, quad_segs=4).simplify(tol)
            parts = [p for p in getattr(fence, "geoms", [fence]) if isinstance(p, Polygon)]
            if max(len(p.exterior.coords) - 1 for p in parts) <= MAX_VERTICES:
                break
        for p in parts:
            xs, ys = p.exterior.xy
            lon, lat = back.transform(list(xs)[:-1], list(ys)[:-1])
            vertices = tuple(
                LatLon(round(a, 7), round(o, 7)) for a, o in zip(lat, lon, strict=True)
            )
            out.append(FencePolygon(vertices, inclusion=False))
    return out
