"""Local replanning in a window around the UAV that re-joins the global path.

Each replan cuts a square window (200 m by default) centred on the UAV out of the weight map,
raises it around the objects seen (:mod:`saferoute.dynamic`), and runs the exact A* from the
UAV to the *re-join point*: the last point of the global path, ahead of the UAV's progress,
that still lies inside the window (the goal itself when it is inside). The new path is the
local path followed by the rest of the global path. Progress along the global path never goes
back, so the UAV cannot be sent round in circles, and it always advances along its current
path, so it never stalls.

The heuristic is the landmark (ALT) bound of the whole static map, sliced to the window: it
is admissible for the window's raised weights (they are pointwise heavier than the static
map, and a path confined to the window is no shorter), so the local path is exactly optimal
in its window, and a replan takes milliseconds.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from saferoute.dynamic import Blobs, raise_weights
from saferoute.errors import NoRouteError
from saferoute.lines import densify, polyline_length, simplify
from saferoute.planner import Landmarks, PlanResult, plan
from saferoute.route import SIMPLIFY_TOLERANCE
from saferoute.tradeoff import Candidate, within_length

FloatArray = npt.NDArray[np.float64]
OCTILE_SLACK = math.sqrt(4.0 - 2.0 * math.sqrt(2.0))
"""The largest ratio of an 8-connected pixel path to the straight segment it follows
(octile / Euclidean distance, 1.0824 at 22.5 degrees)."""

REPLAN_GAP = 0.02
REPLAN_SEARCHES = 8
"""A replan within the budget is one frame's work (500 ms at 2 frames/s): at most 8 searches,
stopping within 2 % of the bound, and no gap-closing search (the next frame replans anyway)."""


@dataclass(frozen=True)
class Replan:
    path: FloatArray
    """The new path: continuous (row, col) pixels from the UAV to the goal."""
    local: FloatArray
    """Its first part, from the UAV to the re-join point (1 px spacing)."""
    join_index: int
    """Index in the global path where the local path re-joins it."""
    seconds: float
    expanded: int


class Replanner:
    """Replans around objects on one static map (weights ``(H, W)``, ``gsd_m`` m/px)."""

    def __init__(
        self,
        weights: FloatArray,
        gsd_m: float,
        x0: float,
        y0: float,
        landmarks: Landmarks | None = None,
        window_m: float = 200.0,
        gain: float = 50.0,
    ) -> None:
        self.weights = np.ascontiguousarray(weights, dtype=np.float64)
        self.gsd_m = gsd_m
        self.x0, self.y0 = x0, y0
        self.half = max(8, int(round(window_m / gsd_m / 2)))
        self.gain = gain
        self._lm = landmarks
        self._lm3 = None
        if landmarks is not None:
            self._lm3 = landmarks.dist.reshape(*weights.shape, landmarks.dist.shape[1])
        # the landmark rows of a window are copied here, not into a new array per replan
        self._lm_buf = np.empty(0, dtype=np.float32)
        self._price: float | None = None
        """The length price of the last replan a budget bound: the next one tries it first."""

    def window(self, row: float, col: float) -> tuple[int, int, int, int]:
        H, W = self.weights.shape
        r, c = int(round(row)), int(round(col))
        return (
            max(0, r - self.half),
            min(H, r + self.half),
            max(0, c - self.half),
            min(W, c + self.half),
        )

    def _landmark_rows(
        self, lm3: npt.NDArray[np.float32], r0: int, r1: int, c0: int, c1: int
    ) -> npt.NDArray[np.float32]:
        """The window's landmark distances as a ``(pixels, L)`` table, in a reused buffer."""
        h, w, n = r1 - r0, c1 - c0, lm3.shape[2]
        if self._lm_buf.size < h * w * n:
            self._lm_buf = np.empty((2 * self.half) ** 2 * n, dtype=np.float32)
        out = self._lm_buf[: h * w * n].reshape(h, w, n)
        np.copyto(out, lm3[r0:r1, c0:c1])
        return out.reshape(h * w, n)

    def replan(
        self,
        uav_rc: tuple[float, float],
        global_path: FloatArray,
        progress: int,
        blobs: Blobs,
        max_length_m: float | None = None,
    ) -> Replan:
        """Plan from ``uav_rc`` around ``blobs`` back to ``global_path`` (at index >= progress).

        ``max_length_m`` bounds the whole new path (local part + the rest of the global path):
        the local part is then the least-risk one within what is left
        (:func:`saferoute.tradeoff.within_length`).

        Raises
        ------
        NoRouteError
            No local path keeps the length bound.
        """
        t0 = time.perf_counter()
        r0, r1, c0, c1 = self.window(*uav_rc)
        ahead = global_path[progress:]
        inside = (
            (ahead[:, 0] >= r0)
            & (ahead[:, 0] <= r1 - 1)
            & (ahead[:, 1] >= c0)
            & (ahead[:, 1] <= c1 - 1)
        )
        # the first run of points inside the window; re-join at its last point that no object
        # has raised (re-joining inside a blob would lead the UAV straight to the object)
        # (if the UAV was pushed off it, the path ahead may enter the window further on)
        first_in = int(np.argmax(inside)) if inside.any() else 0
        progress += first_in
        ahead = ahead[first_in:]
        inside = inside[first_in:]
        first_out = int(np.argmin(inside)) if not inside.all() else len(inside)
        w = raise_weights(
            self.weights[r0:r1, c0:c1], blobs, c0, r0, (self.x0, self.y0, self.gsd_m), self.gain
        )
        j = progress
        if first_out > 0:
            run = np.rint(ahead[:first_out]).astype(np.int64)
            rr = np.clip(run[:, 0], r0, r1 - 1) - r0
            cc = np.clip(run[:, 1], c0, c1 - 1) - c0
            calm = np.flatnonzero(w[rr, cc] <= 1.01 * self.weights[rr + r0, cc + c0])
            j = progress + (int(calm[-1]) if calm.size else first_out - 1)
        lm = None
        if self._lm is not None and self._lm3 is not None:
            sub = self._landmark_rows(self._lm3, r0, r1, c0, c1)
            lm = Landmarks(self._lm.pixels, sub, self._lm.eps, self._lm.scale, w.shape, self.gsd_m)
        s = (
            min(max(int(round(uav_rc[0])), r0), r1 - 1) - r0,
            min(max(int(round(uav_rc[1])), c0), c1 - 1) - c0,
        )
        target = global_path[j]
        g = (
            min(max(int(round(target[0])), r0), r1 - 1) - r0,
            min(max(int(round(target[1])), c0), c1 - 1) - c0,
        )
        uav_local = np.array([uav_rc[0] - r0, uav_rc[1] - c0])

        def shaped(res: PlanResult) -> FloatArray:
            local = res.path.astype(np.float64)
            local[0] = uav_local
            # fewer vertices, judged on the raised weights (on the static ones, shortcuts would
            # cut straight back through the objects)
            return local[simplify(local, w, SIMPLIFY_TOLERANCE, 200)]

        if max_length_m is None:
            res = plan(w, s, g, self.gsd_m, lm)
            local = shaped(res)
        else:
            # the path flown: the UAV, the local path from its pixel to the re-join pixel
            # (clipped to the window when no point ahead is in it), then the global path on
            # (or, at the goal, the goal itself in place of its pixel)
            end = np.array([g[0] + r0, g[1] + c0], dtype=np.float64)
            after = global_path[j + 1 :] if j + 1 < len(global_path) else global_path[-1:]
            rest_m = polyline_length(np.vstack([end, after])) * self.gsd_m
            local_max = max_length_m - rest_m  # for the simplified path, from the UAV
            lead_m = math.hypot(uav_local[0] - s[0], uav_local[1] - s[1]) * self.gsd_m
            if local_max <= math.hypot(uav_local[0] - g[0], uav_local[1] - g[1]) * self.gsd_m:
                # not even the straight line fits: refused without a search
                raise NoRouteError("no length left in the detour budget for a local path")

            flown: dict[float, FloatArray] = {}  # simplified paths, by length price

            def keeps(c: Candidate) -> bool:
                # the route flown is the simplified path, up to 8.2 % shorter than the pixel
                # path (the octile / Euclidean ratio at 22.5 degrees), never longer
                if c.length_m + lead_m <= local_max:
                    return True
                if c.length_m > local_max * OCTILE_SLACK:
                    return False
                if c.lam not in flown:
                    flown[c.lam] = shaped(c.result)
                return polyline_length(flown[c.lam]) * self.gsd_m <= local_max

            best = within_length(
                w,
                s,
                g,
                self.gsd_m,
                local_max * OCTILE_SLACK,
                lm,
                gap=REPLAN_GAP,
                max_searches=REPLAN_SEARCHES,
                max_labels=0,
                price=self._price,
                keeps=keeps,
            ).best
            local = flown[best.lam] if best.lam in flown else shaped(best.result)
            res = best.result
            if best.lam > 0:
                self._price = best.lam  # consecutive replans' budgets bind at similar prices
        local = local + np.array([r0, c0], dtype=np.float64)
        # points every pixel, so that checks against the path ahead see every leg's middle
        local = densify(local)
        if j + 1 >= len(global_path):
            local[-1] = global_path[-1]  # the goal itself, not its pixel centre
        path = np.vstack([local, global_path[j + 1 :]])
        return Replan(path, local, j, time.perf_counter() - t0, res.expanded)
