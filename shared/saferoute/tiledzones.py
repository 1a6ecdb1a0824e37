"""UAS zones on a tiled (city-wide) map: the single-file zone rule applied block by block.

The city-wide search (:mod:`saferoute.citywide`) holds class codes, not weights, and maps
them to weights with a 256-entry table. A flight's zones are a per-flight *overlay* on the
codes of each block as it is loaded, with the cells the single-file rule picks
(:meth:`ZoneConstraint.blocked_cells <saferoute.zones.ZoneConstraint.blocked_cells>` and
:meth:`~saferoute.zones.ZoneConstraint.raised_cells` on the block's window of the map's
grid: each cell is judged by its own square, so a window gets the whole map's answer):

- a blocked cell (within the margin of a PROHIBITED zone, or of a REQ_AUTHORISATION zone
  the flight holds no authorisation for) gets the code :data:`~saferoute.tiledrules.BLOCKED`
  (``inf``);
- a cell a CONDITIONAL zone raises gets its code + :data:`RAISED`, whose table entry is its
  class's weight x ``conditional_factor``: the very product the single-file rule makes.

So every weight of the search is the single-file planner's under the same zones.

Exactness. The overlay only raises weights, so the bounds the exact mode prunes with stay
admissible: for any path ``P``, ``cost_zones(P) >= cost_map(P)``, hence
``d_zones(n, goal) >= d_map(n, goal) >= lb(n, goal)`` for the octile bound
(``octile x gsd x`` the table's smallest finite weight, which the overlay keeps) and the
landmark bound (``|d_map(L, goal) - d_map(L, n)| <= d_map(n, goal)``, precomputed without
zones). The upper bound is the cost under the zones of a path the corridor search found, so
it is at least the optimum under the zones. A coarse cell is made impassable only when
every one of its pixels is blocked (:meth:`ZoneOverlay.coarse`), so no block an optimal
path can use is dropped: the exact mode stays the optimum of the whole map under the zones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from saferoute.constraints import Flight
from saferoute.geo import Grid
from saferoute.tiledrules import BLOCKED
from saferoute.zones import ZoneConstraint
from saferoute.zones.constraint import Applied

RAISED = 128
"""Added to the class code of a pixel a CONDITIONAL zone raises (class codes are below it)."""
CHUNK_PX = 1024
"""Side of the windows the coarse overlay rasterises the blocking zones on [px] (1 MB)."""

Box = tuple[int, int, int, int]


@dataclass(frozen=True)
class ZoneOverlay:
    """The zones of one flight over one tiled map's grid (see the module)."""

    rule: ZoneConstraint
    grid: Grid
    flight: Flight
    applied: tuple[Applied, ...]
    boxes: tuple[Box, ...]
    """Each applied zone's pixel box ``(r0, r1, c0, c1)``, grown by the margin and a pixel:
    no cell outside it is blocked or raised by that zone."""

    @classmethod
    def of(cls, rule: ZoneConstraint, grid: Grid, flight: Flight) -> ZoneOverlay:
        """The zones of ``rule`` that apply to ``flight`` on ``grid`` (a tiled map has no
        terrain layer: AMSL limits are read conservatively, as on a single-file map
        without one)."""
        applied = tuple(rule.applied(grid, flight))
        g = grid.gsd_m
        pad = rule.margin_m + 2 * g
        boxes = []
        for a in applied:
            x0, y0, x1, y1 = a.shape_m.bounds
            boxes.append(
                (
                    math.floor((grid.y0 - y1 - pad) / g),
                    math.ceil((grid.y0 - y0 + pad) / g),
                    math.floor((x0 - pad - grid.x0) / g),
                    math.ceil((x1 + pad - grid.x0) / g),
                )
            )
        return cls(rule, grid, flight, applied, tuple(boxes))

    @property
    def blocking(self) -> bool:
        return any(a.blocking for a in self.applied)

    def _near(self, r0: int, r1: int, c0: int, c1: int, blocking: bool = False) -> list[Applied]:
        return [
            a
            for a, (br0, br1, bc0, bc1) in zip(self.applied, self.boxes, strict=True)
            if br0 < r1 and r0 < br1 and bc0 < c1 and c0 < bc1 and (a.blocking or not blocking)
        ]

    def lut(self, base: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """The search's weight table: ``base`` and, at code + :data:`RAISED`, its weight x
        the conditional factor."""
        if bool(np.isfinite(base[RAISED:]).any()):
            raise ValueError(f"class codes must be below {RAISED} for the zone overlay")
        out = base.copy()
        out[RAISED:] = base[:RAISED] * self.rule.conditional_factor
        return out

    def apply(self, codes: npt.NDArray[np.uint8], r0: int, c0: int) -> None:
        """Overlay the zones on ``codes``, the classes of the window at pixel ``(r0, c0)``,
        in place."""
        h, w = codes.shape
        near = self._near(r0, r0 + h, c0, c0 + w)
        if not near:
            return
        win = self.grid.window(r0, c0, h, w)
        raised = self.rule.raised_cells(win, near)
        if raised is not None:
            raised &= codes < RAISED
            codes[raised] += RAISED
        codes[self.rule.blocked_cells(win, near)] = BLOCKED

    def reason(self, pixel: tuple[int, int]) -> str | None:
        """Why ``pixel`` (row, col) is blocked by a zone, or None when it is not."""
        r, c = pixel
        near = self._near(r, r + 1, c, c + 1, blocking=True)
        if not near or not self.rule.blocked_cells(self.grid.window(r, c, 1, 1), near)[0, 0]:
            return None
        return self.rule.reason(self.grid, near, pixel)

    def coarse(
        self, coarse: npt.NDArray[np.float64], k: int, strict: bool = False
    ) -> npt.NDArray[np.float64]:
        """The coarse grid of ``k x k`` cells with the cells the blocking zones fill
        impassable (``strict``: every cell they touch, for a corridor that must keep off
        them); the other cells keep their un-raised mean (the coarse grid only guides the
        corridor and drops blocks with no passable pixel: see the module)."""
        out = coarse.copy()
        H, W = self.grid.height, self.grid.width
        for a, (br0, br1, bc0, bc1) in zip(self.applied, self.boxes, strict=True):
            if not a.blocking:
                continue
            rr0, cc0 = max(br0, 0) // k * k, max(bc0, 0) // k * k
            for r0 in range(rr0, min(br1, H), CHUNK_PX):
                for c0 in range(cc0, min(bc1, W), CHUNK_PX):
                    h, w = min(CHUNK_PX, H - r0), min(CHUNK_PX, W - c0)
                    cells = self._blocked_cells(r0, c0, h, w, k, strict)
                    out[r0 // k : r0 // k + cells.shape[0], c0 // k : c0 // k + cells.shape[1]][
                        cells
                    ] = np.inf
        return out

    def _blocked_cells(
        self, r0: int, c0: int, h: int, w: int, k: int, strict: bool
    ) -> npt.NDArray[np.bool_]:
        near = self._near(r0, r0 + h, c0, c0 + w, blocking=True)
        blocked = self.rule.blocked_cells(self.grid.window(r0, c0, h, w), near)
        ch, cw = -(-h // k), -(-w // k)
        pad = np.full((ch * k, cw * k), not strict)  # off the map: neutral for all / any
        pad[:h, :w] = blocked
        cells = pad.reshape(ch, k, cw, k)
        found = np.any(cells, axis=(1, 3)) if strict else np.all(cells, axis=(1, 3))
        return np.asarray(found, dtype=bool)

    def report(self, waypoints: npt.NDArray[np.float64]) -> dict[str, Any]:
        """The receipt's ``zones`` section of the route through ``(row, col)`` waypoints,
        as on a single-file map."""
        return self.rule.report_on(self.grid, self.applied, None, waypoints, self.flight)
