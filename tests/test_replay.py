"""Simulator, dynamic costs, replanning and metrics (the paper's sections 3-5)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from saferoute import mapbuild, traffic
from saferoute.camera import Camera, in_rectangle
from saferoute.classes import NEUTRAL
from saferoute.dynamic import Blobs, DynamicParams, place, raise_weights
from saferoute.errors import InputError, NoRouteError
from saferoute.geo import BBox, Grid, LatLon
from saferoute.mapfile import ClassMap, save
from saferoute.metrics import FlightMetrics
from saferoute.planner import Landmarks, plan
from saferoute.replan import Replanner
from saferoute.replay import ReplayConfig, run_replay
from saferoute.tracks import Tracks, write_csv

REPORT_KEYS = {
    "cg",
    "objects_seen",
    "distinct_objects",
    "histogram_0_10m",
    "min_distance_m",
    "path_length_m",
    "straight_length_m",
    "detour_pct",
    "replans",
}


def test_camera_footprint_matches_the_paper() -> None:
    long_side, short_side = Camera().footprint_m(50.0)
    assert abs(long_side - 114.0) < 0.5
    assert abs(short_side - long_side * 964 / 1288) < 1e-9
    assert abs(Camera().gsd_m(50.0) - 0.0884) < 0.0005


def test_fov_rectangle_follows_the_heading() -> None:
    x = np.array([0.0, 50.0, 0.0, 45.0, 40.0])
    y = np.array([50.0, 0.0, -50.0, 40.0, 40.0])
    north = in_rectangle(x, y, (0.0, 0.0), (0.0, 1.0), 114.0, 85.0)
    east = in_rectangle(x, y, (0.0, 0.0), (1.0, 0.0), 114.0, 85.0)
    # 57 m ahead and behind, 42.5 m to each side
    assert north.tolist() == [True, False, True, False, True]
    assert east.tolist() == [False, True, False, True, True]
    diag = in_rectangle(x, y, (0.0, 0.0), (1.0, 1.0), 114.0, 85.0)
    assert diag.tolist() == [True, True, True, False, True]  # (45, 40) is 60.1 m ahead


PATH = np.array([[0.0, 0.0], [0.0, 200.0]])  # the UAV flies north from the origin at 10 m/s


def test_collision_placement_when_object_and_uav_meet_within_delta() -> None:
    # a car 30 m east of the path at y = 100, driving west at 3 m/s: crosses at t = 10 s;
    # the UAV at 10 m/s gets there at t = 10 s as well.
    b = place(
        np.array([30.0]),
        np.array([100.0]),
        np.array([-3.0]),
        np.array([0.0]),
        np.array([1.8]),
        (0.0, 0.0),
        10.0,
        PATH,
        2.0,
        DynamicParams(),
    )
    assert len(b) == 2 and b.collision.tolist() == [True, False]
    assert abs(b.x[0]) < 1e-9 and abs(b.y[0] - 100.0) < 1e-9  # on the path, where they meet
    d_uav = math.hypot(30, 100)
    assert abs(b.x[1] - (30.0 - 3.0 * d_uav / 10.0)) < 1e-9  # projected: D = V d / V_uav
    assert abs(b.sigma_along[0] - max(3.0 * 2.0, b.sigma_across[0])) < 1e-9
    assert abs(b.sigma_across[0] - (1.5 * 1.8 + 2.0)) < 1e-9


def test_next_placement_when_the_crossing_times_differ() -> None:
    # same car 90 m east: it needs 30 s, the UAV 10 s -> next + projected
    b = place(
        np.array([90.0]),
        np.array([100.0]),
        np.array([-3.0]),
        np.array([0.0]),
        np.array([1.8]),
        (0.0, 0.0),
        10.0,
        PATH,
        2.0,
        DynamicParams(),
    )
    assert b.collision.tolist() == [False, False]
    assert abs(b.x[0] - (90.0 - 3.0 / 2.0)) < 1e-9 and abs(b.y[0] - 100.0) < 1e-9  # D = V / fps


def test_standing_objects_get_one_round_blob() -> None:
    b = place(
        np.array([5.0]),
        np.array([50.0]),
        np.array([0.0]),
        np.array([0.0]),
        np.array([0.6]),
        (0.0, 0.0),
        10.0,
        PATH,
        2.0,
        DynamicParams(),
    )
    assert len(b) == 1 and b.sigma_along[0] == b.sigma_across[0]
    assert (b.x[0], b.y[0]) == (5.0, 50.0)


def test_weights_are_multiplied_never_lowered_and_oriented() -> None:
    w = np.full((200, 200), 20.0)
    w[:, :50] = 5.0
    b = place(
        np.array([50.0]),
        np.array([-50.0]),
        np.array([0.0]),
        np.array([4.0]),
        np.array([1.8]),
        (0.0, -200.0),
        10.0,
        np.array([[60.0, -60.0], [60.0, 60.0]]),
        2.0,
        DynamicParams(gain=50.0),
    )
    # it never meets the path: blobs at the next location (x 50 m, y -48 m: col 99.5, row
    # 95.5 on a grid with x0 = 0, y0 = 0, 0.5 m/px) and the projected one (off this window)
    out = raise_weights(w, b, 0.0, 0.0, (0.0, 0.0, 0.5), 50.0)
    assert np.all(out >= w)
    assert out.max() <= 20.0 * 51.0 + 1e-9 and out.max() > 20.0 * 40
    r, c = np.unravel_index(np.argmax(out / w), w.shape)
    assert b.collision.tolist() == [False, False]
    assert abs(r - 95.5) <= 1.0 and abs(c - 99.5) <= 1.0
    ratio = out / w
    along = ratio[int(r) - 20, int(c)]  # 10 m ahead (north) along the motion
    across = ratio[int(r), int(c) + 20]  # 10 m across
    assert along > across


def test_raised_weights_equal_the_gaussian_product_everywhere() -> None:
    """The raise visits only the columns of each row inside the cut ellipse (q < 18): the
    result equals the formula evaluated with numpy on every pixel, for rotated, elongated
    blobs, blobs off the window and blobs overlapping."""
    rng = np.random.default_rng(3)
    n = 12
    ang = rng.uniform(0, 2 * np.pi, n)
    sa = rng.uniform(0.8, 4.0, n)
    blobs = Blobs(
        rng.uniform(-20, 120, n),
        rng.uniform(-120, 20, n),
        np.sin(ang),
        np.cos(ang),
        sa,
        sa * rng.uniform(1.0, 8.0, n),
        np.zeros(n, dtype=bool),
    )
    w = rng.choice([5.0, 20.0, 100.0], size=(180, 200))
    gsd, gain, col0, row0 = 0.5, 50.0, 7.0, 3.0
    out = raise_weights(w, blobs, col0, row0, (0.0, 0.0, gsd), gain)
    rows, cols = np.mgrid[0:180, 0:200].astype(np.float64)
    ref = w.copy()
    for i in range(n):
        dx = (cols - ((blobs.x[i] / gsd) - 0.5 - col0)) * gsd
        dy = (((-blobs.y[i]) / gsd) - 0.5 - row0 - rows) * gsd
        along = dx * blobs.ux[i] + dy * blobs.uy[i]
        across = dx * blobs.uy[i] - dy * blobs.ux[i]
        q = (across / sa[i]) ** 2 + (along / blobs.sigma_along[i]) ** 2
        ref = np.where(q < 18.0, ref * (1.0 + gain * np.exp(-0.5 * q)), ref)
    assert np.allclose(out, ref, rtol=1e-12, atol=0.0)
    assert np.any(out > w)


def _flat_map(size_m: float = 300.0) -> ClassMap:
    grid = Grid.for_bbox(BBox(60.0, 25.0, 60.0 + size_m / 111_400, 25.0 + size_m / 55_700), 0.5)
    return ClassMap(np.full(grid.shape, NEUTRAL, np.uint8), grid)


def test_replanner_goes_around_and_rejoins_optimally() -> None:
    cmap = _flat_map()
    w = cmap.weight_array()
    H, W = w.shape
    glob = np.stack([np.linspace(H - 10, 10, 600), np.full(600, W / 2)], axis=1)
    lm = Landmarks.build(w, 0.5)
    rp = Replanner(w, 0.5, cmap.grid.x0, cmap.grid.y0, lm, window_m=200.0, gain=50.0)
    uav = (float(glob[50, 0]), float(glob[50, 1]))
    ux, uy = cmap.grid.pixel_to_xy(np.array(glob[180, 1]), np.array(glob[180, 0]))
    blobs = place(
        np.array([float(ux)]),
        np.array([float(uy)]),
        np.array([0.0]),
        np.array([0.0]),
        np.array([1.8]),
        (0.0, 0.0),
        8.0,
        PATH,
        2.0,
        DynamicParams(),
    )
    res = rp.replan(uav, glob, 50, blobs)
    assert res.join_index > 200  # re-joins beyond the obstacle
    np.testing.assert_allclose(res.path[0], uav)
    np.testing.assert_allclose(res.path[-1], glob[-1])
    local = res.local
    np.testing.assert_array_equal(res.path[: len(local)], local)
    np.testing.assert_array_equal(res.path[len(local) :], glob[res.join_index + 1 :])
    d = np.hypot(local[:, 0] - glob[180, 0], local[:, 1] - glob[180, 1]) * 0.5
    assert d.min() > 3.0  # metres from the blob's centre
    # the same window solved without landmarks costs the same
    r0, r1, c0, c1 = rp.window(*uav)
    ww = raise_weights(w[r0:r1, c0:c1], blobs, c0, r0, (cmap.grid.x0, cmap.grid.y0, 0.5), 50.0)
    s = (round(uav[0]) - r0, round(uav[1]) - c0)
    g = (round(glob[res.join_index, 0]) - r0, round(glob[res.join_index, 1]) - c0)
    a = plan(ww, s, g, 0.5)
    sub = Landmarks(
        lm.pixels,
        np.ascontiguousarray(lm.dist.reshape(H, W, -1)[r0:r1, c0:c1]).reshape(-1, lm.dist.shape[1]),
        lm.eps,
        lm.scale,
        ww.shape,
        0.5,
    )
    b = plan(ww, s, g, 0.5, sub)
    assert abs(a.cost - b.cost) <= 1e-9 * a.cost


def test_a_budgeted_replan_far_off_the_path_counts_the_way_back_in_the_budget() -> None:
    """No point ahead is in the window (the UAV was pushed 125 m off the path): the local path
    ends at the window's edge, and the leg from there back to the path counts in the budget.
    Every budget is kept or the replan refused, below the unbudgeted path's length too."""
    cmap = _flat_map()
    w = cmap.weight_array()
    H, W = w.shape
    glob = np.stack([np.linspace(H - 10, 10, 600), np.full(600, W / 2)], axis=1)
    rp = Replanner(w, 0.5, cmap.grid.x0, cmap.grid.y0, None, window_m=200.0, gain=50.0)
    uav = (H / 2, W / 2 - 250.0)
    ox, oy = cmap.grid.pixel_to_xy(np.array(W / 2 - 150.0), np.array(H / 2 + 95.0))
    one = np.array([0.0])
    blobs = place(
        one + float(ox),
        one + float(oy),
        one,
        one,
        one + 1.8,
        (0.0, 0.0),
        8.0,
        PATH,
        2.0,
        DynamicParams(),
    )

    def flown_m(path: np.ndarray) -> float:
        return float(np.hypot(*np.diff(path, axis=0).T).sum()) * 0.5

    free = flown_m(rp.replan(uav, glob, 100, blobs).path)
    kept = 0
    for f in (0.97, 0.985, 0.995, 1.0, 1.01):
        try:
            res = rp.replan(uav, glob, 100, blobs, max_length_m=free * f)
        except NoRouteError:
            continue
        assert flown_m(res.path) <= free * f + 1e-6
        kept += 1
    assert kept >= 3


def _standing_pedestrian(cmap: ClassMap, at: LatLon, seconds: float = 400.0) -> Tracks:
    t = np.arange(0.0, seconds, 1.0)
    return Tracks.from_samples(
        ["p1"] * t.size, t, np.full(t.size, at.lat), np.full(t.size, at.lon), kind="pedestrian"
    )


def test_dynamic_flight_keeps_away_from_a_person_on_the_straight_line() -> None:
    cmap = _flat_map()
    g = cmap.grid
    lat_a, lon_a = g.to_latlon(g.width / 2, g.height - 20.0)
    lat_b, lon_b = g.to_latlon(g.width / 2, 20.0)
    lat_m, lon_m = g.to_latlon(g.width / 2, g.height / 2)
    start, goal = LatLon(lat_a, lon_a), LatLon(lat_b, lon_b)
    tracks = _standing_pedestrian(cmap, LatLon(lat_m, lon_m))
    lm = Landmarks.build(cmap.weight_array(), g.gsd_m)
    reports = {
        s: run_replay(cmap, tracks, start, goal, s, ReplayConfig(speed_mps=8.0), landmarks=lm)
        for s in ("straight", "static", "dynamic")
    }
    for r in reports.values():
        assert set(r) >= REPORT_KEYS
        # never stalls: it reaches the goal, flying at its speed
        assert abs(r["flight_time_s"] * 8.0 - r["path_length_m"]) <= 8.0 * 0.5 + 1e-6
    st, dy = reports["straight"], reports["dynamic"]
    assert st["min_distance_m"] < 0.5 and st["cg"] > 0.5
    assert dy["replans"] > 0 and dy["min_distance_m"] > 4.0
    assert dy["cg"] < st["cg"] / 40
    assert dy["detour_pct"] < 5.0
    assert dy["distinct_objects"] == 1 and dy["objects_seen"] > 10


def test_take_off_outside_the_tracks_clock_is_refused() -> None:
    cmap = _flat_map()
    g = cmap.grid
    lat, lon = g.to_latlon(g.width / 2, g.height / 2)
    tracks = _standing_pedestrian(cmap, LatLon(lat, lon), seconds=100.0)
    s_lat, s_lon = g.to_latlon(g.width / 2, g.height - 20.0)
    e_lat, e_lon = g.to_latlon(g.width / 2, 20.0)
    with pytest.raises(InputError, match="outside the tracks' clock"):
        run_replay(
            cmap,
            tracks,
            LatLon(s_lat, s_lon),
            LatLon(e_lat, e_lon),
            "straight",
            ReplayConfig(t0_s=500.0),
        )
    # a flight that outlives the tracks says how many frames had none
    r = run_replay(
        cmap,
        tracks,
        LatLon(s_lat, s_lon),
        LatLon(e_lat, e_lon),
        "straight",
        ReplayConfig(t0_s=90.0),
    )
    assert r["frames_without_tracks"] > 0


def test_metrics_formulas() -> None:
    m = FlightMetrics(dt_s=0.5)
    m.observe(np.array(["a", "b"]), np.array([0.5, 7.2]))
    m.observe(np.array(["a"]), np.array([12.0]))
    d = m.to_dict()
    assert math.isclose(d["cg"], math.exp(-0.5) + math.exp(-7.2) + math.exp(-12.0), rel_tol=1e-8)
    assert d["objects_seen"] == 3 and d["distinct_objects"] == 2
    assert d["histogram_0_10m"] == [1, 0, 0, 0, 0, 0, 0, 1, 0, 0]
    assert (
        d["min_distance_m"] == 0.5
        and d["time_within_5m_s"] == 0.5
        and d["time_within_10m_s"] == 0.5
    )


def test_bad_replay_input() -> None:
    cmap = _flat_map()
    with pytest.raises(InputError, match="strategy must be one of"):
        run_replay(cmap, Tracks.empty(), LatLon(60.0005, 25.001), LatLon(60.001, 25.002), "zigzag")
    with pytest.raises(InputError, match="speed"):
        ReplayConfig(speed_mps=30)


SMALL = BBox(60.1665, 24.9380, 60.1715, 24.9480)


@pytest.fixture(scope="module")
def real_area(tmp_path_factory: pytest.TempPathFactory, helsinki_pbf: Path) -> tuple[Path, Path]:
    """A small part of central Helsinki: its class map and 3 minutes of SUMO traffic."""
    folder = tmp_path_factory.mktemp("replay")
    run = traffic.simulate(
        helsinki_pbf, bbox=SMALL, duration_s=180, vehicles=40, pedestrians=80, seed=3
    )
    write_csv(run.tracks, folder / "tracks.csv")
    save(mapbuild.build_from_file(helsinki_pbf, bbox=SMALL), folder / "map.tif")
    return folder / "map.tif", folder / "tracks.csv"


def saferoute(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "saferoute.cli", *args],
        capture_output=True,
        text=True,
        timeout=900,
        check=False,
    )


def test_replay_cli_on_real_traffic(real_area: tuple[Path, Path], tmp_path: Path) -> None:
    tif, csv = real_area
    reports = {}
    for strategy in ("straight", "dynamic"):
        out = tmp_path / f"{strategy}.json"
        args = [
            "replay",
            "--map",
            str(tif),
            "--tracks",
            str(csv),
            "--start",
            "60.1670,24.9390",
            "--goal",
            "60.1710,24.9470",
            "--speed",
            "8",
            "--strategy",
            strategy,
            "--t0",
            "20",
            "--out",
            str(out),
        ]
        if strategy == "dynamic":
            args += ["--frames", str(tmp_path / "frames")]
        done = saferoute(*args)
        assert done.returncode == 0, done.stderr
        reports[strategy] = json.loads(out.read_text())
        assert set(reports[strategy]) >= REPORT_KEYS
    assert reports["straight"]["objects_seen"] > 0
    assert reports["dynamic"]["cg"] <= reports["straight"]["cg"]
    assert reports["dynamic"]["frames_without_tracks"] == 0
    assert reports["dynamic"]["replans"] > 0 and reports["dynamic"]["replan_time_median_ms"] > 0
    frames = sorted((tmp_path / "frames").glob("frame_*.png"))
    assert len(frames) == reports["dynamic"]["frames"]
    assert (tmp_path / "frames" / "replay.gif").stat().st_size > 0


def test_experiment_cli_writes_results_table_and_plots(
    real_area: tuple[Path, Path], tmp_path: Path
) -> None:
    tif, csv = real_area
    pairs = tmp_path / "pairs.csv"
    pairs.write_text(
        "start_lat,start_lon,goal_lat,goal_lon\n60.1670,24.9390,60.1710,24.9470\n"
        "60.1708,24.9392,60.1672,24.9468\n"
    )
    done = saferoute(
        "experiment",
        "--map",
        str(tif),
        "--tracks",
        str(csv),
        "--pairs",
        str(pairs),
        "--speeds",
        "5,11",
        "--t0",
        "10",
        "--out",
        str(tmp_path / "exp"),
    )
    assert done.returncode == 0, done.stderr
    results = json.loads((tmp_path / "exp" / "results.json").read_text())
    assert len(results["flights"]) == 2 * 2 * 3
    assert set(results["totals"]) == {"straight", "static", "dynamic"}
    table = (tmp_path / "exp" / "table.md").read_text()
    assert "objects seen" in table and "C_g" in table
    for png in ("objects_vs_distance.png", "paths.png"):
        assert (tmp_path / "exp" / png).stat().st_size > 10_000
    bad = saferoute(
        "experiment",
        "--map",
        str(tif),
        "--tracks",
        str(csv),
        "--speeds",
        "5,20",
        "--out",
        str(tmp_path / "x"),
    )
    assert bad.returncode == 2 and "speed" in bad.stderr
