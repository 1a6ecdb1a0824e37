"""The SORA 2.5 ground risk of a route, and planning to a ground risk class.

- **Flight geography**: the route's corridor, ``corridor_m`` either side (the geofence's
  half-width).
- **Ground risk buffer**: the 1:1 rule (as wide as the flight is high) unless given.
- **Assessment grid**: the map's population averaged over square cells of ``cell_m``
  (200 m by default, as SORA Annex F suggests for flights under 150 m), aligned with the
  map's pixel grid; a cell counts when any of its pixels lies within corridor + buffer of
  the route. The iGRC comes from the densest such cell (:mod:`saferoute.sora`).
- **Adjacent area**: from the buffer's edge out to 3 minutes at the UA's maximum speed (at
  least 5 km, at most 35 km); assessed where the map covers it, and the share covered is
  said.
- **Time**: the density at the departure's local hour; the receipt also gives the lowest
  iGRC the same route would have at another hour of that day.

With ``max_igrc`` the constraint makes every pixel within corridor + buffer of a cell whose
density gives a higher iGRC impassable; the receipt of a route planned so can only find cells
at or below it (the same distance rule both ways).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from datetime import datetime
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import shapely

from saferoute import distance, memo, population, sora
from saferoute.classes import NODATA
from saferoute.constraints import Flight
from saferoute.errors import InputError, NoRouteError
from saferoute.fence import DEFAULT_BUFFER_M
from saferoute.mapfile import ClassMap

DEFAULT_CELL_M = 200.0
ADJACENT_TIME_S = 180.0
ADJACENT_MIN_M = 5_000.0
ADJACENT_MAX_M = 35_000.0
_CELL_PAIRS = 200_000_000
"""Up to this many (cell, route pixel) pairs the ground risk's reach is found cell by cell."""


@dataclass(frozen=True)
class Assessment:
    """The population of a map on the assessment grid, per layer (linear in the profile)."""

    k: int
    """Cell side [px]."""
    parts: dict[str, npt.NDArray[np.float64]]
    """Mean people/km^2 of each population layer over each cell's mapped pixels."""

    @classmethod
    def of(cls, cmap: ClassMap, cell_m: float) -> Assessment:
        """The map's assessment grid, kept per map (:func:`saferoute.memo.derived`)."""
        sources = (cmap.classes, *population.layers_of(cmap).values())
        return memo.derived(sources, ("assessment", cell_m), lambda: cls._of(cmap, cell_m))

    @classmethod
    def _of(cls, cmap: ClassMap, cell_m: float) -> Assessment:
        k = max(1, int(round(cell_m / cmap.grid.gsd_m)))
        mapped = _block_sum(cmap.classes != NODATA, k)
        parts = {  # a layer not decoded yet is decoded for its sums and not kept
            name: _block_sum(layer.read(), k) / np.maximum(mapped, 1.0)
            for name, layer in population.layers_of(cmap).items()
        }
        return cls(k, parts)

    def centre(self, index: Any) -> Any:
        """Pixel coordinate (integers are pixel centres) of the centre of cell ``index``."""
        return index * self.k + (self.k - 1) / 2

    def at(self, cmap: ClassMap, when: datetime) -> npt.NDArray[np.float64]:
        """People/km^2 per cell at ``when``."""
        return population.combine(self.parts, population.factors(cmap, when))

    def to_pixels(self, cells: npt.NDArray[Any], shape: tuple[int, int]) -> npt.NDArray[Any]:
        """A per-cell array spread over the pixels (cropped to the map)."""
        out: npt.NDArray[Any] = np.kron(cells, np.ones((self.k, self.k), dtype=cells.dtype))
        return out[: shape[0], : shape[1]]

    def touched(self, near: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
        """Cells with at least one pixel of ``near`` (a mask of the map, or of a window of it
        that starts on a cell's corner: the cells of that window)."""
        h, w = near.shape
        k = self.k
        padded = np.zeros((-(-h // k) * k, -(-w // k) * k), dtype=np.bool_)
        padded[:h, :w] = near
        blocks = padded.reshape(padded.shape[0] // k, k, -1, k)
        return np.asarray(blocks.any(axis=(1, 3)), dtype=np.bool_)

    def reach(
        self,
        mask: npt.NDArray[np.bool_],
        box: tuple[tuple[int, int], tuple[int, int]],
        near_px: float,
        far_px: float,
    ) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
        """The cells with a pixel within ``near_px`` of a ``mask`` pixel, and those with a
        pixel farther than that but within ``far_px``; ``box``: the rows and columns (first,
        last) of a box holding every ``mask`` pixel.

        Only a window around the box is measured (exact distances, :mod:`saferoute.distance`,
        so the same cells as the whole map's): the pixels within ``near_px`` of it when every
        pixel of the map is within ``far_px`` of a mask pixel (all the farther pixels are of
        the second kind), else those within ``far_px``.
        """
        shape = mask.shape
        (r0, r1), (c0, c1) = box
        cells = (-(-shape[0] // self.k), -(-shape[1] // self.k))
        inside = mask[r0 : r1 + 1, c0 : c1 + 1]
        first = int(np.argmax(inside))
        pr, pc = divmod(first, inside.shape[1])
        if not inside[pr, pc]:
            return np.zeros(cells, np.bool_), np.zeros(cells, np.bool_)
        pr, pc = pr + r0, pc + c0
        # the farthest pixel from (pr, pc) is a corner; the distances are exact, compared as
        # distance_px computes them (the square root of an integer)
        corners = [(r, c) for r in (0, shape[0] - 1) for c in (0, shape[1] - 1)]
        farthest = max(math.sqrt((r - pr) ** 2 + (c - pc) ** 2) for r, c in corners)
        everywhere = farthest <= far_px  # no pixel is farther than that from the mask pixel
        if everywhere:
            src = np.nonzero(inside)
            if len(src[0]) * cells[0] * cells[1] <= _CELL_PAIRS:
                return self._reach_by_cells(mask, (src[0] + r0, src[1] + c0), near_px)
        pad = near_px if everywhere else far_px
        win = distance.window(*box, pad, shape)
        dist = distance.distance_within(mask[win], pad)  # inf beyond pad: what is asked
        # the whole cells over the window: outside it no pixel is within near_px, and every
        # pixel is within far_px when everywhere is
        over = distance.window(*box, pad, shape, align=self.k)
        inner = tuple(
            slice(w.start - o.start, w.stop - o.start) for w, o in zip(win, over, strict=True)
        )
        size = (over[0].stop - over[0].start, over[1].stop - over[1].start)
        near_px_over = np.zeros(size, np.bool_)
        near_px_over[inner] = dist <= near_px
        ring_px_over = np.full(size, everywhere, np.bool_)
        # inf is beyond pad: within far_px when everywhere is, as every pixel is
        ring_px_over[inner] = (dist > near_px) & (everywhere | (dist <= far_px))
        cr, cc = (slice(o.start // self.k, -(-o.stop // self.k)) for o in over)
        near = np.zeros(cells, np.bool_)
        near[cr, cc] = self.touched(near_px_over)
        ring = np.full(cells, everywhere, np.bool_)
        ring[cr, cc] = self.touched(ring_px_over)
        return near, ring

    def _reach_by_cells(
        self,
        mask: npt.NDArray[np.bool_],
        src: tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]],
        near_px: float,
    ) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
        """:meth:`reach` when every pixel is within ``far_px``, cell by cell instead of pixel
        by pixel: the same cells. ``src``: the mask's pixels.

        A cell's pixel nearest to a source pixel is the source clamped into the cell, so a
        cell is near when that distance is within ``near_px`` for some source (compared as
        :mod:`saferoute.distance` computes it: the square root of the integer). A cell is in
        the ring when one of its pixels is farther than ``near_px`` from every source: one of
        its corners is, or else (a cell within reach at all four corners) its pixels measured
        in a window holding every source within ``near_px`` of them.
        """
        h, w = mask.shape
        k = self.k
        starts_r, starts_c = np.arange(0, h, k), np.arange(0, w, k)
        span_r = np.column_stack([starts_r, np.minimum(starts_r + k, h) - 1])
        span_c = np.column_stack([starts_c, np.minimum(starts_c + k, w) - 1])
        rows, cols = (np.asarray(a, dtype=np.int64) for a in src)
        near = np.sqrt(_min_d2(rows, cols, span_r, span_c)) <= near_px
        ring = np.zeros(near.shape, np.bool_)
        for a in (0, 1):  # the corners: first or last row, first or last column
            for b in (0, 1):
                at_r = np.repeat(span_r[:, a : a + 1], 2, axis=1)
                at_c = np.repeat(span_c[:, b : b + 1], 2, axis=1)
                ring |= np.sqrt(_min_d2(rows, cols, at_r, at_c)) > near_px
        reach = math.floor(near_px) + 1
        for i, j in zip(*np.nonzero(~ring), strict=True):
            (r0, r1), (c0, c1) = span_r[i], span_c[j]
            win = distance.window((r0, r1), (c0, c1), reach, (h, w))
            d = distance.distance_within(mask[win], near_px)
            cell = d[
                r0 - win[0].start : r1 + 1 - win[0].start, c0 - win[1].start : c1 + 1 - win[1].start
            ]
            ring[i, j] = bool(np.isinf(cell).any())
        return near, ring


def _min_d2(
    rows: npt.NDArray[np.int64],
    cols: npt.NDArray[np.int64],
    at_rows: npt.NDArray[np.int64],
    at_cols: npt.NDArray[np.int64],
) -> npt.NDArray[np.float64]:
    """Per ``(at_rows[i], at_cols[j])`` pair of ranges, as ``(lo, hi)`` columns: the smallest
    squared distance from a pixel in it to a pixel ``(rows, cols)``, as float64 (exact: below
    2^53)."""
    out = np.empty((len(at_rows), len(at_cols)), dtype=np.float64)
    dc = np.maximum(np.maximum(at_cols[:, :1] - cols, cols - at_cols[:, 1:]), 0) ** 2
    for i, (lo, hi) in enumerate(at_rows):
        dr = np.maximum(np.maximum(lo - rows, rows - hi), 0) ** 2
        out[i] = (dc + dr).min(axis=1)
    return out


def _block_sum(a: npt.NDArray[Any], k: int) -> npt.NDArray[np.float64]:
    """Sums over ``k`` x ``k`` blocks (the last ones cropped) in float64.

    One row of blocks at a time, cast (exactly, from bool or float32) into a zero-padded
    buffer that is reused: the same sums, bit for bit, as over a padded float64 copy of the
    whole map (each block summed in the same order), without two map-sized copies."""
    h, w = a.shape
    bh, bw = -(-h // k), -(-w // k)
    out = np.empty((bh, bw), dtype=np.float64)
    buf = np.zeros((k, bw * k), dtype=np.float64)
    for i in range(bh):
        part = a[i * k : (i + 1) * k]
        buf[: part.shape[0], :w] = part
        buf[part.shape[0] :] = 0.0
        out[i] = buf.reshape(k, bw, k).sum(axis=(0, 2))
    return out


def route_mask(
    waypoints: npt.NDArray[np.float64], shape: tuple[int, int]
) -> tuple[npt.NDArray[np.bool_], tuple[tuple[int, int], tuple[int, int]]]:
    """The pixels of ``shape`` the route's legs cross (8-connected lines between the rounded
    ``(row, col)`` waypoints), and the rows and columns (first, last) of a box holding them."""
    mask = np.zeros(shape, dtype=np.uint8)
    pts = np.round(waypoints[:, ::-1]).astype(np.int32)  # (col, row) for OpenCV
    cv2.polylines(mask, [pts], False, 1, 1, cv2.LINE_8)
    lo = np.clip(pts.min(axis=0), 0, np.array(shape[::-1]) - 1)
    hi = np.clip(pts.max(axis=0), 0, np.array(shape[::-1]) - 1)
    return mask.view(np.bool_), ((int(lo[1]), int(hi[1])), (int(lo[0]), int(hi[0])))


@dataclass
class GroundRisk:
    """The SORA 2.5 ground risk of a flight (see the module docstring); a Constraint."""

    uas: sora.Uas = field(default_factory=sora.Uas)
    corridor_m: float = DEFAULT_BUFFER_M
    """Half-width of the flight geography [m]."""
    buffer_m: float | None = None
    """Ground risk buffer [m]; ``None``: the 1:1 rule (the flight's altitude)."""
    cell_m: float = DEFAULT_CELL_M
    max_igrc: int | None = None
    risk_model: str = "classes"
    """The weights the route was planned on (:data:`saferoute.population.RISK_MODELS`), for
    the receipt."""
    key: str = "ground_risk"

    def __post_init__(self) -> None:
        for name, v in (("corridor", self.corridor_m), ("assessment cell", self.cell_m)):
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"the {name} must be a positive number of metres, got {v!r}")
        if not (math.isfinite(self.cell_m) and 10.0 <= self.cell_m <= 5_000.0):
            raise InputError(f"the assessment cell must be 10-5000 m, got {self.cell_m!r}")
        if self.buffer_m is not None and not (math.isfinite(self.buffer_m) and self.buffer_m >= 0):
            raise InputError(
                f"the ground risk buffer must be a number of metres >= 0, got {self.buffer_m!r}"
            )
        if self.max_igrc is not None:
            sora.max_density_for(self.max_igrc, self.uas)  # validates it
        self.uas.column  # noqa: B018 -- refuses a UA beyond the table now, not mid-plan

    def reach_m(self, flight: Flight) -> float:
        """Corridor + ground risk buffer [m]: how far from the route the ground counts."""
        return self.corridor_m + self.ground_buffer_m(flight)

    def ground_buffer_m(self, flight: Flight) -> float:
        return flight.altitude_m if self.buffer_m is None else self.buffer_m

    def adjacent_m(self) -> float:
        """How far beyond the reach the adjacent area extends [m] (SORA: 3 minutes of
        flight, 5-35 km)."""
        return min(max(ADJACENT_TIME_S * self.uas.max_speed_mps, ADJACENT_MIN_M), ADJACENT_MAX_M)

    # ------------------------------------------------------------------ constraint

    def _too_dense(self, cmap: ClassMap, flight: Flight) -> tuple[Assessment, npt.NDArray[Any]]:
        """The assessment and its cells whose density makes the iGRC exceed ``max_igrc``."""
        grid = Assessment.of(cmap, self.cell_m)
        cells = grid.at(cmap, flight.departure)
        assert self.max_igrc is not None
        limit = sora.max_density_for(self.max_igrc, self.uas)
        return grid, cells >= limit

    def _blocked_mask(self, cmap: ClassMap, flight: Flight) -> npt.NDArray[np.bool_] | None:
        if self.max_igrc is None or math.isinf(sora.max_density_for(self.max_igrc, self.uas)):
            return None
        grid, bad = self._too_dense(cmap, flight)
        bad_px = grid.to_pixels(bad, cmap.grid.shape)
        reach_px = self.reach_m(flight) / cmap.grid.gsd_m
        out: npt.NDArray[np.bool_] = distance.distance_px(bad_px) <= reach_px
        return out

    def prepare(self, cmap: ClassMap, flight: Flight) -> None:
        """The map's assessment grid, which the report needs (see
        :func:`saferoute.constraints.apply_all`)."""
        Assessment.of(cmap, self.cell_m)

    def apply(
        self, cmap: ClassMap, weights: npt.NDArray[np.float64], flight: Flight
    ) -> npt.NDArray[np.float64]:
        blocked = self._blocked_mask(cmap, flight)
        if blocked is None or not blocked.any():
            return weights
        return np.where(blocked, np.inf, weights)

    def blocked(self, cmap: ClassMap, pixel: tuple[int, int], flight: Flight) -> str | None:
        blocked = self._blocked_mask(cmap, flight)
        if blocked is None or not blocked[pixel]:
            return None
        grid, bad = self._too_dense(cmap, flight)
        cells = grid.at(cmap, flight.departure)
        r, c = pixel
        rows, cols = np.nonzero(bad)
        centres = grid.centre(rows), grid.centre(cols)
        i = int(np.argmin((centres[0] - r) ** 2 + (centres[1] - c) ** 2))
        place = self._place(cmap, grid, int(rows[i]), int(cols[i]))
        d = float(cells[rows[i], cols[i]])
        return (
            f"within {self.reach_m(flight):g} m (corridor + ground risk buffer) of the "
            f"{self.cell_m:g} m cell at {place} with {d:,.0f} people/km^2, iGRC "
            f"{_igrc_text(sora.igrc(d, self.uas))} > the maximum {self.max_igrc}"
        )

    def why_no_route(
        self, cmap: ClassMap, weights: npt.NDArray[np.float64], flight: Flight
    ) -> str | None:
        """The densest place no route can avoid under ``max_igrc``: the iGRC the least
        dense connection between start and goal needs, and where it occurs."""
        if self.max_igrc is None:
            return None
        from saferoute.route import plan_route  # route imports constraints, not us

        for level in range(self.max_igrc + 1, 11):
            relaxed = replace(self, max_igrc=level)
            try:
                route = plan_route(
                    cmap,
                    flight.start,
                    flight.goal,
                    flight.altitude_m,
                    flight.speed_mps,
                    weights=weights,
                    constraints=[relaxed],
                    departure=flight.departure,
                )
            except (InputError, NoRouteError):
                continue
            worst = route.receipt.sections[self.key]
            return (
                f"the least dense route needs iGRC {level}: it cannot avoid the "
                f"{self.cell_m:g} m cell at {worst['at']['lat']:.6f},{worst['at']['lon']:.6f} "
                f"with {worst['max_density_per_km2']:,.0f} people/km^2 at "
                f"{worst['local_time']}; fly at another hour (lowest iGRC of that route: "
                f"{worst['best_hour']['igrc']} at {worst['best_hour']['hour']:02d}:00) or "
                f"allow a higher iGRC"
            )
        return "no route exists even without the iGRC limit"

    # ------------------------------------------------------------------ receipt

    def report(
        self, cmap: ClassMap, waypoints: npt.NDArray[np.float64], flight: Flight
    ) -> dict[str, Any]:
        g = cmap.grid
        grid = Assessment.of(cmap, self.cell_m)
        reach_m = self.reach_m(flight)
        extent_m = self.adjacent_m()
        touched, ring = grid.reach(
            *route_mask(waypoints, g.shape), reach_m / g.gsd_m, (reach_m + extent_m) / g.gsd_m
        )
        cells = grid.at(cmap, flight.departure)
        masked = np.where(touched, cells, -1.0)
        r, c = np.unravel_index(int(np.argmax(masked)), masked.shape)
        worst = float(cells[r, c])
        value = sora.igrc(worst, self.uas)
        local = population.local_time(cmap, flight.departure)
        hours = []
        for h in range(24):
            at_h = grid.at(cmap, local.replace(hour=h, minute=0, second=0, microsecond=0))
            d = float(at_h[touched].max())
            hours.append((sora.igrc(d, self.uas), d, h))
        best = min(hours, key=lambda t: (_rank(t[0]), t[1]))
        centre = (np.array([grid.centre(r)]), np.array([grid.centre(c)]))
        out: dict[str, Any] = {
            "population": population.source(cmap),
            "uas": {
                "dimension_m": self.uas.dimension_m,
                "max_speed_mps": self.uas.max_speed_mps,
                "mass_kg": self.uas.mass_kg,
                "column": self.uas.column_name(),
                "small_ua_rule": self.uas.small,
            },
            "local_time": local.isoformat(timespec="minutes"),
            "flight_geography_m": self.corridor_m,
            "ground_risk_buffer_m": self.ground_buffer_m(flight),
            "buffer_rule": "1:1 (altitude)" if self.buffer_m is None else "given",
            "assessment_cell_m": round(grid.k * g.gsd_m, 3),
            "cells_assessed": int(touched.sum()),
            "max_density_per_km2": round(worst, 1),
            "density_band": sora.BAND_NAMES[sora.band(worst)],
            "igrc": value,
            "at": {
                **self._latlon(cmap, float(centre[0][0]), float(centre[1][0])),
                "leg": _nearest_leg(waypoints, float(centre[0][0]), float(centre[1][0])),
            },
            "best_hour": {
                "hour": best[2],
                "igrc": best[0],
                "max_density_per_km2": round(best[1], 1),
            },
            "igrc_by_hour": [t[0] for t in hours],
            "adjacent_area": self._adjacent(cmap, waypoints, ring, reach_m, extent_m, cells),
            "max_igrc": self.max_igrc,
            "risk_model": self.risk_model,
        }
        if value is None:
            out["note"] = "the density is beyond SORA's Table 2 for this UA (certified category)"
        return out

    def _adjacent(
        self,
        cmap: ClassMap,
        waypoints: npt.NDArray[np.float64],
        ring_cells: npt.NDArray[np.bool_],
        reach_m: float,
        extent_m: float,
        cells: npt.NDArray[np.float64],
    ) -> dict[str, Any]:
        g = cmap.grid
        line = (
            shapely.LineString(waypoints[:, ::-1])
            if len(waypoints) > 1
            else shapely.Point(waypoints[0, ::-1])
        )
        outer = line.buffer((reach_m + extent_m) / g.gsd_m, quad_segs=16)
        ring = outer.difference(line.buffer(reach_m / g.gsd_m, quad_segs=16))
        on_map = ring.intersection(shapely.box(0, 0, g.width, g.height))
        covered = on_map.area / ring.area if ring.area > 0 else 0.0
        out: dict[str, Any] = {
            "extent_m": extent_m,
            "map_covers_share": round(covered, 4),
        }
        if not ring_cells.any():
            out["note"] = "the map does not reach beyond the ground risk buffer: not assessed"
            return out
        out["max_density_per_km2"] = round(float(cells[ring_cells].max()), 1)
        out["mean_density_per_km2"] = round(float(cells[ring_cells].mean()), 1)
        if covered < 0.999:
            out["note"] = (
                f"the map covers {100 * covered:.1f} % of the adjacent area; the rest is not "
                "assessed (build a larger map or give a population raster that covers it)"
            )
        return out

    # ------------------------------------------------------------------ helpers

    def _latlon(self, cmap: ClassMap, row: float, col: float) -> dict[str, float]:
        lat, lon = cmap.grid.to_latlon(col, row)
        return {"lat": round(float(lat), 7), "lon": round(float(lon), 7)}

    def _place(self, cmap: ClassMap, grid: Assessment, r: int, c: int) -> str:
        p = self._latlon(cmap, grid.centre(r), grid.centre(c))
        return f"{p['lat']:.6f},{p['lon']:.6f}"


def _rank(v: int | None) -> int:
    return 99 if v is None else v


def _igrc_text(v: int | None) -> str:
    return "beyond SORA" if v is None else str(v)


def _nearest_leg(waypoints: npt.NDArray[np.float64], row: float, col: float) -> int:
    """Index of the leg (0 = first) passing nearest to ``(row, col)``."""
    if len(waypoints) < 2:
        return 0
    p = shapely.Point(col, row)
    d = [
        shapely.LineString([a[::-1], b[::-1]]).distance(p)
        for a, b in zip(waypoints[:-1], waypoints[1:], strict=True)
    ]
    return int(np.argmin(d))
