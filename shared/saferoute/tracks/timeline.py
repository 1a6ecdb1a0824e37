"""Tracks on the simulation clock: resampling, velocity, heading, and the :class:`Timeline`."""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from pyproj import CRS, Transformer

from saferoute.errors import InputError
from saferoute.geo import Grid, local_crs
from saferoute.tracks.model import (
    MAX_SPEED_MPS,
    STILL_MPS,
    FloatArray,
    IntArray,
    StrArray,
    Track,
    Tracks,
    normalize_kind,
    read_only,
)

# ---------------------------------------------------------------------------- resampling


def _clock(
    tracks: Tracks, dt_s: float, t0_s: float | None, t1_s: float | None
) -> tuple[float, int]:
    if not (isinstance(dt_s, int | float) and math.isfinite(dt_s) and dt_s > 0):
        raise InputError(f"dt must be a number of seconds > 0, got {dt_s!r}")
    if len(tracks) == 0:
        raise InputError("no tracks to put on a clock")
    lo, hi = tracks.time_span()
    t0 = math.floor(lo / dt_s + 1e-9) * dt_s if t0_s is None else float(t0_s)
    t1 = hi if t1_s is None else float(t1_s)
    if not (math.isfinite(t0) and math.isfinite(t1)) or t1 < t0:
        raise InputError(f"clock end {t1} s is before its start {t0} s")
    n = int(math.floor((t1 - t0) / dt_s + 1e-9)) + 1
    if n > 50_000_000:
        raise InputError(f"{n} clock ticks: use a longer dt or a shorter span")
    return t0, n


def _breaks(
    t: FloatArray, x: FloatArray, y: FloatArray, max_gap_s: float, max_speed: float
) -> npt.NDArray[np.bool_]:
    """Per interval between consecutive samples: is it a gap or a jump?"""
    dt = np.diff(t)
    brk = dt > max_gap_s
    if math.isfinite(max_speed):
        brk |= np.hypot(np.diff(x), np.diff(y)) > max_speed * dt
    return brk


def _ticks_of(
    t: FloatArray, brk: npt.NDArray[np.bool_], t0: float, dt_s: float, n: int
) -> tuple[IntArray, IntArray]:
    """Clock ticks within the samples' span, outside breaks; and each tick's segment."""
    eps = 1e-9 * max(1.0, dt_s)
    k0 = max(0, math.ceil((t[0] - t0) / dt_s - 1e-9))
    k1 = min(n - 1, math.floor((t[-1] - t0) / dt_s + 1e-9))
    if k1 < k0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    k = np.arange(k0, k1 + 1, dtype=np.int64)
    tk = t0 + k * dt_s
    seg = np.zeros(k.size, dtype=np.int64)
    if np.any(brk):
        b = np.flatnonzero(brk)
        b_start, b_end = t[b], t[b + 1]
        j = np.searchsorted(b_start, tk + eps, side="right") - 1
        inside = (
            (j >= 0) & (tk > b_start[np.maximum(j, 0)] + eps) & (tk < b_end[np.maximum(j, 0)] - eps)
        )
        seg = np.searchsorted(b_end, tk + eps, side="right").astype(np.int64)
        k, seg = k[~inside], seg[~inside]
    return k, seg


def resample(
    tracks: Tracks,
    dt_s: float,
    *,
    t0_s: float | None = None,
    t1_s: float | None = None,
    max_gap_s: float = math.inf,
) -> Tracks:
    """Tracks sampled on the clock ``t0_s + k * dt_s`` (``k >= 0``, up to ``t1_s``).

    Positions are interpolated linearly, only within each track's own time span (no
    extrapolation) and not across gaps longer than ``max_gap_s`` between two samples. Default
    ``t0_s`` is the first sample time rounded down to a multiple of ``dt_s``; default ``t1_s``
    the last sample time. Objects with no tick are dropped.
    """
    t0, n = _clock(tracks, dt_s, t0_s, t1_s)
    out: list[Track] = []
    for tr in tracks:
        brk = np.diff(tr.time_s) > max_gap_s
        k, _ = _ticks_of(tr.time_s, brk, t0, dt_s, n)
        if k.size == 0:
            continue
        tk = (t0 + k * dt_s).astype(np.float64)
        out.append(
            Track(
                tr.id,
                tr.kind,
                tr.width_m,
                tk,
                np.interp(tk, tr.time_s, tr.lat),
                np.interp(tk, tr.time_s, tr.lon),
            )
        )
    return Tracks.from_tracks(out)


# ---------------------------------------------------------------------------- motion


def estimate_velocity(
    x: FloatArray, y: FloatArray, dt_s: float, *, smooth_s: float = 1.0
) -> tuple[FloatArray, FloatArray]:
    """Velocity [m/s] of a uniformly sampled path (metres, sample spacing ``dt_s``).

    A Savitzky-Golay derivative (local quadratic fit) over a centred window of about
    ``smooth_s`` seconds (at least 3 samples, at most the path's length); its slope at the
    centre is the least-squares slope over the window, which averages out position noise. A
    path of 2 samples gets the constant finite difference, of 1 sample zero velocity.
    """
    m = x.size
    if m < 2:
        return np.zeros(m), np.zeros(m)
    if m == 2:
        vx = np.full(2, (x[1] - x[0]) / dt_s)
        vy = np.full(2, (y[1] - y[0]) / dt_s)
        return vx, vy
    w = max(3, int(round(smooth_s / dt_s)) + 1)
    w += 1 - w % 2
    if w > m:
        w = m if m % 2 else m - 1
    order = min(2, w - 1)
    # imported here: scipy.signal costs ~1 s to import, and every command (``saferoute plan``
    # too) imports this module through the CLI, while only track smoothing needs it
    from scipy.signal import savgol_filter

    vx = savgol_filter(x, w, order, deriv=1, delta=dt_s, mode="interp")
    vy = savgol_filter(y, w, order, deriv=1, delta=dt_s, mode="interp")
    return np.asarray(vx, dtype=np.float64), np.asarray(vy, dtype=np.float64)


def heading_of(vx: FloatArray, vy: FloatArray, *, still_mps: float = STILL_MPS) -> FloatArray:
    """Heading [rad] of velocity ``(vx east, vy north)``: 0 north, clockwise, in
    ``[0, 2 pi)``; NaN where the speed is below ``still_mps``."""
    h = np.mod(np.arctan2(vx, vy), 2 * np.pi)
    return np.where(np.hypot(vx, vy) < still_mps, np.nan, h)


@dataclass(frozen=True)
class Snapshot:
    """The objects present at one clock tick, one entry per object (parallel arrays).

    ``obj`` indexes the timeline's :class:`Tracks`; ``x, y`` are metres (east, north) in the
    timeline's frame (the grid's CRS when it was built with a grid); ``col, row`` are the
    grid's continuous pixels (``None`` without a grid). Velocity ``(vx, vy)`` [m/s] east and
    north; ``heading`` [rad] 0 north, clockwise, NaN for objects standing still (whose speed
    and velocity are 0). Arrays are read-only views.
    """

    t_s: float
    tick: int
    obj: IntArray
    lat: FloatArray
    lon: FloatArray
    x: FloatArray
    y: FloatArray
    vx: FloatArray
    vy: FloatArray
    speed: FloatArray
    heading: FloatArray
    width_m: FloatArray
    col: FloatArray | None
    row: FloatArray | None
    _ids: StrArray
    _kinds: StrArray

    def __len__(self) -> int:
        return int(self.obj.size)

    @property
    def ids(self) -> StrArray:
        """Object ids (an object array of str)."""
        return self._ids[self.obj]

    @property
    def kinds(self) -> StrArray:
        return self._kinds[self.obj]

    @property
    def moving(self) -> npt.NDArray[np.bool_]:
        """Objects with a heading (not standing still)."""
        return np.isfinite(self.heading)

    def velocity_px(self, gsd_m: float) -> tuple[FloatArray, FloatArray]:
        """Velocity in map pixels per second ``(dcol/dt, drow/dt)`` (rows grow southwards)."""
        return self.vx / gsd_m, -self.vy / gsd_m


class Timeline:
    """Tracks on a fixed simulation clock, with smoothed velocity and heading per tick.

    Build with :meth:`build`; read with :meth:`at` (by time) or :meth:`snapshot` (by tick).
    All arrays are computed once: every per-tick query is O(1) slicing.
    """

    def __init__(
        self,
        tracks: Tracks,
        t0_s: float,
        dt_s: float,
        n_ticks: int,
        tick_offsets: IntArray,
        columns: Mapping[str, npt.NDArray[Any]],
        crs: CRS,
        grid: Grid | None,
        still_mps: float,
    ) -> None:
        self.tracks = tracks
        self.t0_s = t0_s
        self.dt_s = dt_s
        self.n_ticks = n_ticks
        self.tick_offsets = tick_offsets
        self.crs = crs
        self.grid = grid
        self.still_mps = still_mps
        self._cols = {k: read_only(v) for k, v in columns.items()}
        self._ids: StrArray = np.array(tracks.ids, dtype=object)
        self._kinds: StrArray = np.array(tracks.kinds, dtype=object)
        self._empty = self._make_snapshot(0, 0, 0, math.nan)

    @classmethod
    def build(
        cls,
        tracks: Tracks,
        dt_s: float,
        *,
        grid: Grid | None = None,
        t0_s: float | None = None,
        t1_s: float | None = None,
        smooth_s: float = 1.0,
        still_mps: float = STILL_MPS,
        max_gap_s: float = 5.0,
        max_speed_mps: Mapping[str, float] | float | None = None,
    ) -> Timeline:
        """Resample ``tracks`` onto the clock ``t0_s + k * dt_s`` and estimate motion.

        Parameters
        ----------
        grid
            The map grid: positions are then in its CRS metres and its pixels too; without
            it, a transverse Mercator centred on the tracks.
        t0_s, t1_s
            The clock's span (defaults as in :func:`resample`).
        smooth_s
            The velocity smoothing window [s] (:func:`estimate_velocity`).
        still_mps
            Objects slower than this [m/s] stand still: speed 0, heading NaN.
        max_gap_s, max_speed_mps
            A track is cut where two samples are more than ``max_gap_s`` apart or where it
            moves faster than ``max_speed_mps`` between them (per kind; default
            :data:`MAX_SPEED_MPS`): no ticks inside the gap, and smoothing stays on each side.
        """
        if not (math.isfinite(smooth_s) and smooth_s >= 0):
            raise InputError(f"smooth_s must be a number of seconds >= 0, got {smooth_s!r}")
        if not (math.isfinite(still_mps) and still_mps >= 0):
            raise InputError(f"still_mps must be >= 0 m/s, got {still_mps!r}")
        t0, n = _clock(tracks, dt_s, t0_s, t1_s)
        crs = grid.crs if grid is not None else local_crs(tracks.extent().center)
        tf = Transformer.from_crs(CRS.from_epsg(4326), crs, always_xy=True)
        ax, ay = tf.transform(tracks.lon, tracks.lat)
        all_x, all_y = np.asarray(ax, dtype=np.float64), np.asarray(ay, dtype=np.float64)
        speeds = dict(MAX_SPEED_MPS)
        if isinstance(max_speed_mps, int | float):
            speeds = {k: float(max_speed_mps) for k in speeds}
        elif max_speed_mps is not None:
            speeds.update({normalize_kind(k): float(v) for k, v in max_speed_mps.items()})

        parts: dict[str, list[npt.NDArray[Any]]] = {
            k: [] for k in ("tick", "obj", "lat", "lon", "x", "y", "vx", "vy")
        }
        for i, tr in enumerate(tracks):
            s = slice(int(tracks.offsets[i]), int(tracks.offsets[i + 1]))
            x, y = all_x[s], all_y[s]
            brk = _breaks(tr.time_s, x, y, max_gap_s, speeds[tr.kind])
            k, seg = _ticks_of(tr.time_s, brk, t0, dt_s, n)
            if k.size == 0:
                continue
            tk = t0 + k * dt_s
            xs, ys = np.interp(tk, tr.time_s, x), np.interp(tk, tr.time_s, y)
            vx, vy = np.zeros(k.size), np.zeros(k.size)
            # Runs of consecutive ticks within one segment.
            cut = np.flatnonzero((np.diff(k) != 1) | (np.diff(seg) != 0)) + 1
            for a, b in zip(np.r_[0, cut], np.r_[cut, k.size], strict=True):
                vx[a:b], vy[a:b] = estimate_velocity(xs[a:b], ys[a:b], dt_s, smooth_s=smooth_s)
            parts["tick"].append(k)
            parts["obj"].append(np.full(k.size, i, dtype=np.int64))
            parts["lat"].append(np.interp(tk, tr.time_s, tr.lat))
            parts["lon"].append(np.interp(tk, tr.time_s, tr.lon))
            parts["x"].append(xs)
            parts["y"].append(ys)
            parts["vx"].append(vx)
            parts["vy"].append(vy)
        if parts["tick"]:
            cols = {k: np.concatenate(v) for k, v in parts.items()}
        else:
            cols = {
                k: np.zeros(0, dtype=np.int64 if k in ("tick", "obj") else np.float64)
                for k in parts
            }
        order = np.argsort(cols["tick"], kind="stable")
        cols = {k: v[order] for k, v in cols.items()}
        speed = np.hypot(cols["vx"], cols["vy"])
        still = speed < still_mps
        cols["vx"][still] = 0.0
        cols["vy"][still] = 0.0
        speed[still] = 0.0
        cols["speed"] = speed
        cols["heading"] = heading_of(cols["vx"], cols["vy"], still_mps=max(still_mps, 1e-12))
        cols["width_m"] = tracks.width_m[cols["obj"]]
        if grid is not None:
            cols["col"], cols["row"] = grid.xy_to_pixel(cols["x"], cols["y"])
        tick_offsets = np.searchsorted(cols["tick"], np.arange(n + 1), side="left")
        return cls(tracks, t0, float(dt_s), n, tick_offsets, cols, crs, grid, still_mps)

    @property
    def times(self) -> FloatArray:
        """Clock tick times [s]."""
        out: FloatArray = self.t0_s + np.arange(self.n_ticks, dtype=np.float64) * self.dt_s
        return out

    @property
    def t1_s(self) -> float:
        return self.t0_s + (self.n_ticks - 1) * self.dt_s

    @property
    def n_states(self) -> int:
        """Object-ticks held."""
        return int(self._cols["tick"].size)

    def tick_of(self, t_s: float) -> int | None:
        """The tick nearest to ``t_s`` or ``None`` outside the clock."""
        k = round((t_s - self.t0_s) / self.dt_s)
        return k if 0 <= k < self.n_ticks else None

    def at(self, t_s: float) -> Snapshot:
        """The objects present at the tick nearest to ``t_s`` (empty outside the clock)."""
        k = self.tick_of(t_s)
        return self._empty if k is None else self.snapshot(k)

    def snapshot(self, tick: int) -> Snapshot:
        if not 0 <= tick < self.n_ticks:
            raise IndexError(f"tick {tick} outside 0..{self.n_ticks - 1}")
        a, b = int(self.tick_offsets[tick]), int(self.tick_offsets[tick + 1])
        return self._make_snapshot(tick, a, b, self.t0_s + tick * self.dt_s)

    def _make_snapshot(self, tick: int, a: int, b: int, t: float) -> Snapshot:
        c = self._cols
        has_px = "col" in c
        return Snapshot(
            t,
            tick,
            c["obj"][a:b],
            c["lat"][a:b],
            c["lon"][a:b],
            c["x"][a:b],
            c["y"][a:b],
            c["vx"][a:b],
            c["vy"][a:b],
            c["speed"][a:b],
            c["heading"][a:b],
            c["width_m"][a:b],
            c["col"][a:b] if has_px else None,
            c["row"][a:b] if has_px else None,
            self._ids,
            self._kinds,
        )

    def __iter__(self) -> Iterator[Snapshot]:
        for k in range(self.n_ticks):
            yield self.snapshot(k)

    def object_states(self, track: int | str) -> Mapping[str, npt.NDArray[Any]]:
        """All ticks of one object: arrays ``tick, t_s, x, y, vx, vy, speed, heading``..."""
        i = self.tracks.index_of(track) if isinstance(track, str) else int(track)
        sel = self._cols["obj"] == i
        out = {k: v[sel] for k, v in self._cols.items()}
        out["t_s"] = self.t0_s + out["tick"] * self.dt_s
        return out

    def to_xy(self, lat: FloatArray, lon: FloatArray) -> tuple[FloatArray, FloatArray]:
        """WGS84 -> the timeline's metres."""
        tf = Transformer.from_crs(CRS.from_epsg(4326), self.crs, always_xy=True)
        x, y = tf.transform(lon, lat)
        return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
