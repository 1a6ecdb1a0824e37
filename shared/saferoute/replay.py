"""Replay a flight over recorded or simulated traffic (the paper's simulated flights).

Three strategies: ``straight`` (the straight line), ``static`` (the global safe path of
section 2, as the mission's waypoints) and ``dynamic`` (the same path, replanned during the
flight around the objects the camera sees, section 3). Every frame (``1 / fps`` s): the
objects inside the camera footprint are seen and scored (:mod:`saferoute.metrics`); with
``dynamic``, the objects predicted to come close get Gaussians and the path is replanned
locally (:mod:`saferoute.replan`), in proportion and with hysteresis
(:class:`saferoute.dynamic.Engagement`); then the UAV advances ``speed x dt`` along its
current path.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from saferoute.camera import Camera, in_rectangle
from saferoute.dynamic import Blobs, DynamicParams, Engagement, place, predicted_approach
from saferoute.errors import InputError, NoRouteError
from saferoute.geo import LatLon
from saferoute.lines import densify, polyline_length
from saferoute.mapfile import ClassMap
from saferoute.metrics import FlightMetrics
from saferoute.mission import check_altitude, check_speed
from saferoute.planner import Landmarks
from saferoute.replan import Replanner
from saferoute.route import Route, plan_route
from saferoute.tracks import Timeline, Tracks

FloatArray = npt.NDArray[np.float64]
STRATEGIES = ("straight", "static", "dynamic")
Progress = Callable[[float, str], None]


@dataclass(frozen=True)
class ReplayConfig:
    speed_mps: float = 8.0
    altitude_m: float = 50.0
    fps: float = 2.0
    """Simulation clock [frames/s]: also the planning rate."""
    t0_s: float | None = None
    """Take-off time on the tracks' clock (default: their start)."""
    camera: Camera = field(default_factory=Camera)
    dynamic: DynamicParams = field(default_factory=DynamicParams)
    window_m: float = 200.0
    danger_area_s: float = 5.0
    """The danger area is the square the UAV reaches in this many seconds."""
    max_flight_s: float = 3600.0
    max_detour_pct: float | None = None
    """Detour budget over the whole flight: path flown <= (1 + pct/100) x the straight line.

    Without it, the dynamic strategy flies within :meth:`default_budget_pct` of its static
    route (see ``replan_allowance_pts``)."""
    replan_allowance_pts: float | None = 5.0
    """The dynamic strategy's default budget: replans may add at most this many points to the
    static route's detour, and never take the flight past ``detour_cap_pct`` (a static route
    already over the cap is planned again within it). None: no default budget."""
    detour_cap_pct: float = 20.0

    def __post_init__(self) -> None:
        check_speed(self.speed_mps)
        check_altitude(self.altitude_m)
        if self.max_detour_pct is not None and not 0 <= self.max_detour_pct <= 500:
            raise InputError(f"max detour must be 0-500 %, got {self.max_detour_pct!r}")
        if self.replan_allowance_pts is not None and not 0 <= self.replan_allowance_pts <= 500:
            raise InputError(
                f"replan allowance must be 0-500 points, got {self.replan_allowance_pts!r}"
            )
        if not 0 <= self.detour_cap_pct <= 500:
            raise InputError(f"detour cap must be 0-500 %, got {self.detour_cap_pct!r}")
        if not (0.2 <= self.fps <= 60):
            raise InputError(f"fps must be between 0.2 and 60 frames/s, got {self.fps!r}")

    def default_budget_pct(self, static_detour_pct: float) -> float | None:
        """The dynamic strategy's whole-flight budget for a static route of this detour.

        Replanning buys safety with length; the static route already bought most of it (the
        replans' C_g is a few thousandths of the straight line's), so the replans get a fixed
        allowance on top of it, ``min(static + allowance, cap)``, rather than an open
        cheque: unbounded, single replans round a car's elongated Gaussian bought 100-240 m
        each and nothing measurable in C_g (README, experiment).
        """
        if self.max_detour_pct is not None:
            return self.max_detour_pct
        if self.replan_allowance_pts is None:
            return None
        return min(static_detour_pct + self.replan_allowance_pts, self.detour_cap_pct)


@dataclass
class Frame:
    """What one frame of a replay shows (for pictures)."""

    t_s: float
    uav_rc: tuple[float, float]
    heading: tuple[float, float]
    path_rc: FloatArray
    objects_rc: FloatArray
    velocity_rc: FloatArray
    in_fov: npt.NDArray[np.bool_]
    blobs: Blobs | None
    replanned: bool


def _advance(
    path: FloatArray, seg: int, pos: FloatArray, dist: float
) -> tuple[int, FloatArray, float]:
    """Move ``dist`` along ``path`` from ``pos`` on segment ``seg``: (segment, position, moved)."""
    moved = 0.0
    while dist > 1e-12 and seg < len(path) - 1:
        nxt = path[seg + 1]
        gap = float(np.hypot(*(nxt - pos)))
        if gap <= dist:
            pos, dist, moved, seg = nxt.copy(), dist - gap, moved + gap, seg + 1
        else:
            pos = pos + (nxt - pos) * (dist / gap)
            moved += dist
            dist = 0.0
    return seg, pos, moved


def dynamic_route(
    cmap: ClassMap, route: Route, cfg: ReplayConfig, landmarks: Landmarks | None = None
) -> tuple[Route, float | None]:
    """The route the dynamic strategy starts from, and its whole-flight budget [%].

    The static ``route`` itself, unless it is longer than the budget
    (:meth:`ReplayConfig.default_budget_pct`): then the least-risk route within the budget
    (or, if none fits, the static route with no allowance for replans).
    """
    wp = route.waypoint_pixels
    straight_px = max(float(np.hypot(*(wp[-1] - wp[0]))), 1e-9)
    static_pct = 100 * (polyline_length(wp) / straight_px - 1)
    budget_pct = cfg.default_budget_pct(static_pct)
    if budget_pct is None or static_pct <= budget_pct:
        return route, budget_pct
    m = route.mission
    try:
        capped = plan_route(
            cmap,
            m.waypoints[0],
            m.waypoints[-1],
            cfg.altitude_m,
            cfg.speed_mps,
            landmarks,
            max_detour_pct=budget_pct,
        )
    except NoRouteError:
        return route, static_pct
    return capped, budget_pct


def run_replay(  # noqa: PLR0913, PLR0915
    cmap: ClassMap,
    tracks: Tracks | Timeline,
    start: LatLon,
    goal: LatLon,
    strategy: str = "dynamic",
    config: ReplayConfig | None = None,
    *,
    landmarks: Landmarks | None = None,
    route: Route | None = None,
    progress: Progress | None = None,
    on_frame: Callable[[Frame], None] | None = None,
) -> dict[str, Any]:
    """Fly one replay; returns the report (metrics, the path flown, the settings).

    ``route`` is the static route from ``start`` to ``goal`` when it is already planned.
    """
    cfg = config or ReplayConfig()
    if strategy not in STRATEGIES:
        raise InputError(f"strategy must be one of {', '.join(STRATEGIES)}, got {strategy!r}")
    grid = cmap.grid
    gsd = grid.gsd_m
    dt = 1.0 / cfg.fps
    timeline = tracks if isinstance(tracks, Timeline) else Timeline.build(tracks, dt, grid=grid)
    if timeline.grid is None or timeline.grid != grid:
        raise InputError("the timeline must be built on the map's grid")
    if abs(timeline.dt_s - dt) > 1e-9:
        raise InputError(f"the timeline's clock ({timeline.dt_s} s) differs from 1/fps ({dt} s)")
    grid.pixel_of(start, "start")
    grid.pixel_of(goal, "goal")
    s_col, s_row = grid.to_pixel(start.lat, start.lon)
    g_col, g_row = grid.to_pixel(goal.lat, goal.lon)
    weights = cmap.weight_array()
    budget_pct = None
    if strategy == "straight":
        flown = np.array([[s_row, s_col], [g_row, g_col]])
    else:
        if route is None:
            route = plan_route(
                cmap,
                start,
                goal,
                cfg.altitude_m,
                cfg.speed_mps,
                landmarks,
                max_detour_pct=cfg.max_detour_pct,
            )
        if strategy == "dynamic":
            route, budget_pct = dynamic_route(cmap, route, cfg, landmarks)
        flown = route.waypoint_pixels.copy()
    global_path = densify(flown)
    path = global_path.copy()
    gidx = np.arange(len(path))  # for each vertex of the current path: global index reached
    replanner = None
    engagement = Engagement(cfg.dynamic)
    if strategy == "dynamic":
        replanner = Replanner(
            weights, gsd, grid.x0, grid.y0, landmarks, cfg.window_m, cfg.dynamic.gain
        )

    def to_xy(rc: FloatArray) -> FloatArray:
        x, y = grid.pixel_to_xy(rc[..., 1], rc[..., 0])
        return np.stack([x, y], axis=-1)

    fov_long, fov_short = cfg.camera.footprint_m(cfg.altitude_m)
    danger_side = 2.0 * cfg.speed_mps * cfg.danger_area_s
    metrics = FlightMetrics(dt_s=dt)
    s_xy, g_xy = to_xy(np.array([s_row, s_col])), to_xy(np.array([g_row, g_col]))
    metrics.straight_length_m = float(np.hypot(*(g_xy - s_xy)))
    budget_m = None if budget_pct is None else (1 + budget_pct / 100) * metrics.straight_length_m
    t = timeline.t0_s if cfg.t0_s is None else cfg.t0_s
    t_start = t
    seg, pos = 0, path[0].copy()
    step_px = cfg.speed_mps * dt / gsd
    in_danger = 0
    predicted = 0
    trajectory = [pos.copy()]
    last_heading = (0.0, 1.0)
    if not (timeline.t0_s - 1e-9 <= t <= timeline.t1_s + 1e-9):
        raise InputError(
            f"take-off time {t:g} s is outside the tracks' clock "
            f"({timeline.t0_s:g}..{timeline.t1_s:g} s)"
        )
    without_tracks = 0
    est_total = max(1, int(metrics.straight_length_m * 1.5 / (cfg.speed_mps * dt)))
    while True:
        snap = timeline.at(t)
        nxt_i = min(seg + 1, len(path) - 1)
        head_rc = path[nxt_i] - pos
        heading = (float(head_rc[1]), float(-head_rc[0]))  # east, north
        if heading == (0.0, 0.0):  # at the goal: keep facing the way it flew
            heading = last_heading
        last_heading = heading
        if t > timeline.t1_s + 1e-9:
            without_tracks += 1
        uav_xy = to_xy(pos)
        fov = in_rectangle(snap.x, snap.y, (uav_xy[0], uav_xy[1]), heading, fov_long, fov_short)
        dist = np.hypot(snap.x[fov] - uav_xy[0], snap.y[fov] - uav_xy[1])
        metrics.observe(snap.ids[fov], dist)
        in_danger += int(
            in_rectangle(
                snap.x[fov], snap.y[fov], (uav_xy[0], uav_xy[1]), heading, danger_side, danger_side
            ).sum()
        )
        blobs = None
        replanned = False
        if replanner is not None and fov.any():
            ahead_xy = to_xy(np.vstack([pos[None, :], path[seg + 1 :]]))
            # in proportion: only objects predicted to come close count, with hysteresis
            # (dynamic.threats, dynamic.Engagement)
            seen = np.flatnonzero(fov)
            approach = predicted_approach(
                snap.x[seen],
                snap.y[seen],
                snap.vx[seen],
                snap.vy[seen],
                snap.width_m[seen],
                ahead_xy,
                cfg.speed_mps,
                cfg.dynamic,
            )
            fire, shaped = engagement.decide(snap.obj[seen], approach, t)
            near = seen[shaped]
            if fire:
                blobs = place(
                    snap.x[near],
                    snap.y[near],
                    snap.vx[near],
                    snap.vy[near],
                    snap.width_m[near],
                    (uav_xy[0], uav_xy[1]),
                    cfg.speed_mps,
                    ahead_xy,
                    cfg.fps,
                    cfg.dynamic,
                )
                predicted += int(blobs.collision.sum())
                progress_i = int(gidx[nxt_i])
                remaining_px = polyline_length(np.vstack([pos[None, :], path[seg + 1 :]]))
                allowance_m = None if budget_m is None else budget_m - metrics.path_length_m
                try:
                    rp = replanner.replan(
                        (float(pos[0]), float(pos[1])),
                        global_path,
                        progress_i,
                        blobs,
                        max_length_m=allowance_m,
                    )
                except NoRouteError:
                    rp = None  # no way round within the budget: keep the path
                    metrics.replans_refused += 1
                if rp is not None:
                    metrics.replans += 1
                    metrics.replan_times_s.append(rp.seconds)
                    metrics.replan_detours_m.append((polyline_length(rp.path) - remaining_px) * gsd)
                    local = rp.local
                    path = rp.path
                    gidx = np.concatenate(
                        [
                            np.full(len(local), rp.join_index),
                            np.arange(rp.join_index + 1, len(global_path)),
                        ]
                    )
                    seg, pos = 0, path[0].copy()
                    replanned = True
                    engagement.planned(
                        snap.obj[near],
                        predicted_approach(
                            snap.x[near],
                            snap.y[near],
                            snap.vx[near],
                            snap.vy[near],
                            snap.width_m[near],
                            to_xy(path),
                            cfg.speed_mps,
                            cfg.dynamic,
                        ),
                    )
        if on_frame is not None:
            vc, vr = snap.velocity_px(gsd)
            on_frame(
                Frame(
                    t,
                    (float(pos[0]), float(pos[1])),
                    heading,
                    path[seg:].copy(),
                    np.stack([snap.row, snap.col], axis=-1)
                    if snap.row is not None and snap.col is not None
                    else np.zeros((0, 2)),
                    np.stack([vr, vc], axis=-1),
                    fov,
                    blobs,
                    replanned,
                )
            )
        if seg >= len(path) - 1:
            break
        seg, pos, moved = _advance(path, seg, pos, step_px)
        metrics.path_length_m += moved * gsd
        trajectory.append(pos.copy())
        t += dt
        metrics.flight_time_s = t - t_start
        if progress is not None and metrics.frames % 20 == 0:
            progress(min(0.99, metrics.frames / est_total), "flying")
        if metrics.flight_time_s > cfg.max_flight_s:
            raise InputError(f"the flight did not reach the goal within {cfg.max_flight_s:g} s")
    if progress is not None:
        progress(1.0, "done")
    report = metrics.to_dict()
    traj = np.array(trajectory)
    lat, lon = grid.to_latlon(traj[:, 1], traj[:, 0])
    report.update(
        strategy=strategy,
        objects_in_danger_area=in_danger,
        frames_without_tracks=without_tracks,
        replan_times_ms=[round(1e3 * v, 3) for v in metrics.replan_times_s],
        collisions_predicted=predicted,
        detour_budget_pct=None if budget_pct is None else round(budget_pct, 3),
        start={"lat": start.lat, "lon": start.lon},
        goal={"lat": goal.lat, "lon": goal.lon},
        t0_s=t_start,
        path=[[round(float(a), 7), round(float(o), 7)] for a, o in zip(lat, lon, strict=True)],
        settings={k: v for k, v in asdict(cfg).items() if k not in ("camera", "dynamic")}
        | {"camera": asdict(cfg.camera), "dynamic": asdict(cfg.dynamic)},
    )
    return report
