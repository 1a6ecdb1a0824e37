"""Dynamic costs: raising the weight map around moving objects (the paper's local, dynamic path).

For each object seen, oriented 2-D Gaussians are placed on the map:

- ``sigma_across = width_factor x width + margin`` (proportional to the object's width, plus
  a margin so that a pedestrian's 0.6 m still keeps the UAV a few metres away);
- ``sigma_along = max(V_obj x S, sigma_across)`` with ``S`` the safety margin [s];
- rotated to the object's heading and centred at chosen locations:
  where the object's motion ray meets the UAV's path ahead (the *collision* point) and at the
  *projected* location (where the object will be when the UAV reaches its current position)
  when the two arrive within ``Delta`` seconds of each other; otherwise at the *next*
  location (one frame ahead) and the projected one. Objects standing still get one round
  Gaussian where they are.

The map is multiplied, never replaced: ``W' = W x prod_i (1 + A x phi_i)`` with ``phi`` the
Gaussian scaled to peak at 1 and ``A`` the gain. Every factor is >= 1, so ``W' >= W``: static
classes still count, and the landmark heuristic built on the static map stays admissible.

**In proportion** (:func:`threats`): only objects predicted to come close get Gaussians, and
only they trigger a replan. For each object seen, the UAV is flown ahead along its planned path
at its speed and the object along its motion, for ``trigger_horizon_s`` (at most
``horizon_m / V_uav``) in 0.25 s steps. The *predicted approach* is the smallest
``distance - uncertainty - half width`` over that time, the uncertainty
``k x sqrt(s0^2 + (s_v t)^2)`` growing with the time ahead (``s0`` the position error,
``s_v`` the speed error, ``k`` sigmas). An object whose predicted approach stays beyond
``trigger_m`` costs nothing: a car on a parallel street 30 m away, or one that crosses the
path long after the UAV, neither raises the map nor bends the route (a Gaussian there costs
length and buys nothing: ``exp(-15)`` ~ ``3e-7`` of C_g). Defaults chosen by measurement
(README, experiment table).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class DynamicParams:
    gain: float = 50.0
    """A: the weight is multiplied by 1 + A at a Gaussian's peak."""
    safety_s: float = 2.0
    """S: sigma along the motion = speed x S [s]."""
    delta_s: float = 5.0
    """Delta: collision placement when object and UAV reach the crossing within this [s]."""
    width_factor: float = 1.5
    margin_m: float = 2.0
    horizon_m: float = 200.0
    """How far along the path ahead crossings are looked for [m]."""
    trigger_m: float = 6.0
    """An object matters when its predicted approach to the UAV falls under this [m]."""
    trigger_horizon_s: float = 10.0
    """How far ahead approaches are predicted [s] (at most ``horizon_m`` of path): the
    prediction is made again every frame, so a later approach is judged when it is nearer
    and its uncertainty smaller."""
    position_sigma_m: float = 1.0
    """s0: error of an object's position now [m]."""
    speed_sigma_mps: float = 0.3
    """s_v: error of its velocity [m/s]: the predicted position's error grows by this a second."""
    confidence: float = 2.0
    """k: sigmas of the predicted position's error counted against the approach."""
    hold_s: float = 3.0
    """Hysteresis: an object that was a threat keeps its Gaussians in every replan for this
    long after it last was one [s] (while it is in view), so that a replan around one group
    of objects does not lead straight back to another it has just avoided."""
    retrigger_m: float = 1.0
    """Hysteresis: an object the current path was planned around triggers another replan
    only when its predicted approach falls this much below the one the replan accepted [m]..."""
    release_m: float = 12.0
    """Hysteresis: ...and only while their predicted approach stays under this [m] (a car
    that has driven off costs no more length)."""
    always_m: float = 0.0
    """...or below this [m]: inside its uncertainty (a collision not ruled out at ``k``
    sigmas) an object triggers a replan every frame, whatever the last replan accepted."""


@dataclass(frozen=True)
class Blobs:
    """Gaussians to place: centres (x, y) [m], unit direction of motion, sigmas [m]."""

    x: FloatArray
    y: FloatArray
    ux: FloatArray
    uy: FloatArray
    sigma_across: FloatArray
    sigma_along: FloatArray
    collision: npt.NDArray[np.bool_]
    """Whether the blob comes from a predicted collision."""

    def __len__(self) -> int:
        return int(self.x.size)


def predicted_approach(
    x: FloatArray,
    y: FloatArray,
    vx: FloatArray,
    vy: FloatArray,
    width_m: FloatArray,
    path_ahead: FloatArray,
    uav_speed_mps: float,
    params: DynamicParams,
) -> FloatArray:
    """Each object's predicted closest approach to the UAV [m] (see the module docstring).

    ``path_ahead`` is the UAV's planned path from where it is now, in metres ``(x, y)``; the
    UAV flies it at ``uav_speed_mps`` and stops at its end. Negative values: inside the
    uncertainty of a collision.
    """
    if x.size == 0:
        return np.zeros(0)
    seg = np.hypot(*np.diff(path_ahead, axis=0).T) if len(path_ahead) > 1 else np.zeros(0)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    horizon_s = min(params.trigger_horizon_s, params.horizon_m / max(uav_speed_mps, 1e-6))
    t = np.arange(0.0, horizon_s + 1e-9, 0.25)
    s = np.minimum(t * uav_speed_mps, cum[-1])
    ux = np.interp(s, cum, path_ahead[:, 0])
    uy = np.interp(s, cum, path_ahead[:, 1])
    ox = x[:, None] + vx[:, None] * t[None, :]
    oy = y[:, None] + vy[:, None] * t[None, :]
    spread = params.confidence * np.sqrt(
        params.position_sigma_m**2 + (params.speed_sigma_mps * t) ** 2
    )
    gap = np.hypot(ox - ux[None, :], oy - uy[None, :]) - spread[None, :]
    return np.asarray(gap.min(axis=1) - 0.5 * width_m, dtype=np.float64)


def threats(
    x: FloatArray,
    y: FloatArray,
    vx: FloatArray,
    vy: FloatArray,
    width_m: FloatArray,
    path_ahead: FloatArray,
    uav_speed_mps: float,
    params: DynamicParams,
) -> npt.NDArray[np.bool_]:
    """Which objects are predicted to come within ``params.trigger_m`` of the UAV."""
    d = predicted_approach(x, y, vx, vy, width_m, path_ahead, uav_speed_mps, params)
    return np.asarray(d < params.trigger_m, dtype=np.bool_)


class Engagement:
    """The proportionate trigger over one flight, with hysteresis (:class:`DynamicParams`).

    A replan is made for threats (:func:`threats`) the current path was not planned around,
    around which it now comes ``retrigger_m`` closer than the replan accepted, or that are
    predicted inside their uncertainty (``always_m``); it places Gaussians on the threats
    and on every object that was one in the last ``hold_s`` and is predicted within
    ``release_m``. Without
    this, a replan around group A led back near group B (whose Gaussians it no longer had)
    and the next one back near A: flights made 40-60 replans flipping between two paths, each
    flip costing flown length, until the detour budget was spent and the UAV passed people
    at 1-2 m (README, experiment).
    """

    def __init__(self, params: DynamicParams) -> None:
        self.params = params
        self._until: dict[int, float] = {}
        """Object id -> the time until which it stays engaged [s]."""
        self._accepted: dict[int, float] = {}
        """Object id -> its predicted approach on the path last planned around it [m]."""

    def decide(
        self, objects: npt.NDArray[np.int64], approach_m: FloatArray, t_s: float
    ) -> tuple[bool, npt.NDArray[np.bool_]]:
        """Whether to replan now, and which of the objects in view (their indices in the
        tracks, their predicted approaches [m] on the current path) get Gaussians."""
        p = self.params
        threat = approach_m < p.trigger_m
        engaged = np.zeros(len(objects), dtype=np.bool_)
        fire = False
        for k, key in enumerate(objects.tolist()):
            if self._until.get(key, -math.inf) < t_s:
                self._accepted.pop(key, None)  # disengaged: a new threat when it returns
            elif not threat[k] and approach_m[k] < p.release_m:
                engaged[k] = True
            if threat[k]:
                self._until[key] = t_s + p.hold_s
                accepted = self._accepted.get(key)
                if (
                    accepted is None
                    or approach_m[k] < accepted - p.retrigger_m
                    or approach_m[k] < p.always_m
                ):
                    fire = True
        return fire, threat | engaged

    def planned(self, objects: npt.NDArray[np.int64], approach_m: FloatArray) -> None:
        """The replanned path passes these objects at these predicted approaches [m]."""
        for key, a in zip(objects.tolist(), approach_m.tolist(), strict=True):
            self._accepted[key] = a


def _first_crossing(
    px: float, py: float, vx: float, vy: float, path: FloatArray, cum: FloatArray
) -> tuple[float, float] | None:
    """(time for the object [s], path distance for the UAV [m]) to the first point where the
    ray ``p + t v`` (t >= 0) meets the polyline ``path`` (metres), or None."""
    a = path[:-1]
    d = path[1:] - a
    # solve p + t v = a + s d for (t, s) per segment
    den = vx * d[:, 1] - vy * d[:, 0]
    ok = np.abs(den) > 1e-12
    if not ok.any():
        return None
    rx, ry = a[:, 0] - px, a[:, 1] - py
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (rx * d[:, 1] - ry * d[:, 0]) / den
        s = (rx * vy - ry * vx) / den
    hit = ok & (t >= 0) & (s >= 0) & (s <= 1)
    if not hit.any():
        return None
    i = int(np.flatnonzero(hit)[0])
    seg_len = float(np.hypot(d[i, 0], d[i, 1]))
    return float(t[i]), float(cum[i] + s[i] * seg_len)


def place(
    x: FloatArray,
    y: FloatArray,
    vx: FloatArray,
    vy: FloatArray,
    width_m: FloatArray,
    uav_xy: tuple[float, float],
    uav_speed_mps: float,
    path_ahead: FloatArray,
    fps: float,
    params: DynamicParams,
) -> Blobs:
    """Where to put each object's Gaussians (the paper's local, dynamic path)."""
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path_ahead, axis=0).T))])
    keep = cum <= params.horizon_m
    keep[: min(2, keep.size)] = True
    path = path_ahead[keep] if keep.sum() >= 2 else path_ahead[:2]
    cum = cum[: len(path)]
    out: dict[str, list[float]] = {k: [] for k in ("x", "y", "ux", "uy", "sa", "sl", "col")}

    def add(cx: float, cy: float, ux: float, uy: float, sa: float, sl: float, col: bool) -> None:
        for k, v in zip(out, (cx, cy, ux, uy, sa, sl, float(col)), strict=True):
            out[k].append(v)

    for i in range(x.size):
        speed = math.hypot(vx[i], vy[i])
        sa = params.width_factor * float(width_m[i]) + params.margin_m
        if speed == 0.0:
            add(float(x[i]), float(y[i]), 0.0, 1.0, sa, sa, False)
            continue
        ux, uy = vx[i] / speed, vy[i] / speed
        sl = max(speed * params.safety_s, sa)
        d_uav = math.hypot(x[i] - uav_xy[0], y[i] - uav_xy[1])
        lead = d_uav / max(uav_speed_mps, 1e-6)  # projected: D = V_obj x d_uav_obj / V_uav
        proj = (x[i] + vx[i] * lead, y[i] + vy[i] * lead)
        hit = _first_crossing(float(x[i]), float(y[i]), float(vx[i]), float(vy[i]), path, cum)
        if hit is not None and abs(hit[0] - hit[1] / max(uav_speed_mps, 1e-6)) < params.delta_s:
            add(x[i] + vx[i] * hit[0], y[i] + vy[i] * hit[0], ux, uy, sa, sl, True)
        else:  # next location: D = V_obj / fps
            add(x[i] + vx[i] / fps, y[i] + vy[i] / fps, ux, uy, sa, sl, False)
        add(proj[0], proj[1], ux, uy, sa, sl, False)
    arr = {k: np.asarray(v, dtype=np.float64) for k, v in out.items()}
    return Blobs(arr["x"], arr["y"], arr["ux"], arr["uy"], arr["sa"], arr["sl"], arr["col"] > 0)


@nb.njit(cache=True)
def _raise(
    out: FloatArray,
    cols: FloatArray,
    rows: FloatArray,
    ux: FloatArray,
    uy: FloatArray,
    sa: FloatArray,
    sl: FloatArray,
    gsd: float,
    gain: float,
) -> None:
    H, W = out.shape
    for i in range(cols.size):
        # the bounding box of the ellipse phi = 1.2e-4 (q = 18, 4.24 sigma), rotated [px]
        ex = 4.25 * math.sqrt((sa[i] * uy[i]) ** 2 + (sl[i] * ux[i]) ** 2) / gsd
        ey = 4.25 * math.sqrt((sa[i] * ux[i]) ** 2 + (sl[i] * uy[i]) ** 2) / gsd
        c_lo, c_hi = max(0, int(cols[i] - ex)), min(W, int(cols[i] + ex) + 2)
        r_lo, r_hi = max(0, int(rows[i] - ey)), min(H, int(rows[i] + ey) + 2)
        ia, il = 1.0 / (sa[i] * sa[i]), 1.0 / (sl[i] * sl[i])
        # along a row, q(dx) = a dx^2 + b dx + c0: only the columns where q < 18 (a rotated,
        # elongated ellipse fills a small part of its bounding box), one pixel of slack
        a = uy[i] * uy[i] * ia + ux[i] * ux[i] * il
        # exp(-q/2) along the row by two running products, not an exp per pixel: q is
        # quadratic in dx, so the ratio of neighbours' factors changes by exp(-a gsd^2) a
        # step; both restart from q itself every 32 columns (rounding would build up over
        # thousands of columns to 1e-11)
        k = math.exp(-a * gsd * gsd)
        for r in range(r_lo, r_hi):
            dy = (rows[i] - r) * gsd  # metres north
            b = 2.0 * dy * ux[i] * uy[i] * (il - ia)
            c0 = dy * dy * (ux[i] * ux[i] * ia + uy[i] * uy[i] * il)
            disc = b * b - 4.0 * a * (c0 - 18.5)  # 18.5: slack for rounding
            if disc < 0.0:
                continue
            root = math.sqrt(disc)
            lo = cols[i] + (-b - root) / (2.0 * a) / gsd
            hi = cols[i] + (-b + root) / (2.0 * a) / gsd
            c_start = max(c_lo, int(math.floor(lo)) - 1)
            c_end = min(c_hi, int(math.ceil(hi)) + 2)
            e = ratio = 0.0
            for c in range(c_start, c_end):
                dx = (c - cols[i]) * gsd  # metres east
                along = dx * ux[i] + dy * uy[i]
                across = dx * uy[i] - dy * ux[i]
                q = across * across * ia + along * along * il
                if (c - c_start) % 32 == 0:
                    nxt_along, nxt_across = along + gsd * ux[i], across + gsd * uy[i]
                    q_next = nxt_across * nxt_across * ia + nxt_along * nxt_along * il
                    e = math.exp(-0.5 * q)
                    ratio = math.exp(-0.5 * (q_next - q))
                if q < 18.0:  # beyond, phi < 1.2e-4: the factor is 1 to 0.6 %
                    out[r, c] *= 1.0 + gain * e
                e *= ratio
                ratio *= k


def raise_weights(
    weights: FloatArray,
    blobs: Blobs,
    col0: float,
    row0: float,
    pixel_of_xy: tuple[float, float, float],
    gain: float,
) -> FloatArray:
    """``weights`` (a window) multiplied by ``prod (1 + gain x phi)`` for every blob.

    ``pixel_of_xy = (x0, y0, gsd)`` maps metres to the full map's continuous pixels
    (``col = (x - x0)/gsd - 0.5``); ``col0, row0`` is the window's top-left pixel. Each
    Gaussian is cut where phi < 1.2e-4 (4.24 sigma).
    """
    out = np.array(weights, dtype=np.float64, copy=True, order="C")
    x0, y0, gsd = pixel_of_xy
    cols = (blobs.x - x0) / gsd - 0.5 - col0
    rows = (y0 - blobs.y) / gsd - 0.5 - row0
    _raise(out, cols, rows, blobs.ux, blobs.uy, blobs.sigma_across, blobs.sigma_along, gsd, gain)
    return out
