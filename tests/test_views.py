"""What the dashboard draws, from the library: the weight layer, the pixel <-> WGS84 affine
stand-in, and the replay frames in map pixels."""

from __future__ import annotations

import io
import json

import numpy as np
from PIL import Image

from saferoute.classes import DANGER, NEUTRAL, NODATA, SAFE
from saferoute.export.preview import GREY, OBSTACLE_PURPLE, overlay_png, overlay_rgba, palette
from saferoute.frames import FrameLog
from saferoute.geo import BBox, Grid, LatLon, affine_approximation
from saferoute.mapfile import ClassMap
from saferoute.planner import Landmarks
from saferoute.replay import ReplayConfig, run_replay
from saferoute.tiledrules import BLOCKED
from saferoute.tracks import Tracks


def test_overlay_over_the_grey_base_is_the_preview_palette() -> None:
    classes = np.array([[NODATA, SAFE], [NEUTRAL, DANGER], [BLOCKED, BLOCKED]], dtype=np.uint8)
    rgba = overlay_rgba(classes)
    assert tuple(rgba[2, 0]) == (*OBSTACLE_PURPLE, 255)  # a tiled map's baked obstacles
    assert rgba[1, 0, 3] == 0  # neutral: transparent
    assert rgba[1, 1, 3] == 255 and tuple(rgba[1, 1, :3]) == (215, 48, 39)  # danger: red
    assert tuple(rgba[0, 1, :3]) == (26, 152, 80) and 0 < rgba[0, 1, 3] < 255  # safe: green
    a = rgba[..., 3:].astype(float) / 255.0
    over_grey = a * rgba[..., :3] + (1.0 - a) * np.array(GREY, dtype=float)
    assert np.abs(over_grey - palette()[classes]).max() <= 1.0
    png = Image.open(io.BytesIO(overlay_png(classes)))
    assert png.mode == "RGBA" and png.size == (2, 3)
    np.testing.assert_array_equal(np.asarray(png), rgba)


def test_affine_stand_in_matches_the_projection_on_a_city_map() -> None:
    bbox = BBox(60.1665, 24.9365, 60.1715, 24.9455)  # 500 m x 560 m of Helsinki
    grid = Grid.for_bbox(bbox, 1.0)
    fit = affine_approximation(grid)
    assert fit.max_error_m < 0.05  # centimetres over the whole map
    a, b, c, d, e, f = fit.to_pixel
    p = LatLon(60.1690, 24.9410)
    col, row = grid.to_pixel(p.lat, p.lon)
    assert abs(a * p.lon + b * p.lat + c - col) < 0.05
    assert abs(d * p.lon + e * p.lat + f - row) < 0.05
    a, b, c, d, e, f = fit.to_lonlat
    lat, lon = grid.to_latlon(col, row)
    assert abs(a * col + b * row + c - lon) < 1e-6 and abs(d * col + e * row + f - lat) < 1e-6
    # a country-sized map is not affine: the reported error says so
    wide = affine_approximation(Grid.for_bbox(BBox(59.0, 22.0, 63.0, 30.0), 100.0))
    assert wide.max_error_m > 100.0


def test_frame_log_holds_every_frame_in_map_pixels() -> None:
    grid = Grid.for_bbox(BBox(60.0, 25.0, 60.0 + 300 / 111_400, 25.0 + 300 / 55_700), 0.5)
    cmap = ClassMap(np.full(grid.shape, NEUTRAL, np.uint8), grid)
    start = LatLon(*grid.to_latlon(grid.width / 2, grid.height - 20.0))
    goal = LatLon(*grid.to_latlon(grid.width / 2, 20.0))
    person = LatLon(*grid.to_latlon(grid.width / 2, grid.height / 2))
    t = np.arange(0.0, 400.0, 1.0)
    tracks = Tracks.from_samples(
        ["p1"] * t.size, t, np.full(t.size, person.lat), np.full(t.size, person.lon)
    )
    cfg = ReplayConfig(speed_mps=8.0)
    log = FrameLog.for_config(grid, cfg)
    lm = Landmarks.build(cmap.weight_array(), grid.gsd_m)
    report = run_replay(cmap, tracks, start, goal, "dynamic", cfg, landmarks=lm, on_frame=log)
    doc = json.loads(json.dumps(log.to_dict(), allow_nan=False))
    frames = doc["frames"]
    assert len(frames) == report["frames"] and report["replans"] > 0
    assert [f["t_s"] for f in frames] == sorted(f["t_s"] for f in frames)
    # the path is stored on the first frame and on every replan, nowhere else
    with_path = [i for i, f in enumerate(frames) if "path" in f]
    replanned = [i for i, f in enumerate(frames) if f["replanned"]]
    assert (
        with_path == [0, *[i for i in replanned if i != 0]] and len(replanned) == report["replans"]
    )
    # the footprint is the camera's, in pixels, around the UAV; the danger square is 80 m
    long_m, short_m = cfg.camera.footprint_m(cfg.altitude_m)
    f0 = frames[0]
    fov = np.array(f0["fov"])
    sides = np.hypot(*(fov - np.roll(fov, 1, axis=0)).T) * grid.gsd_m
    np.testing.assert_allclose(sorted(sides), sorted([long_m, long_m, short_m, short_m]), 0.01)
    np.testing.assert_allclose(fov.mean(axis=0), f0["uav"], atol=0.02)
    danger = np.array(f0["danger"])
    np.testing.assert_allclose(np.hypot(*(danger[0] - danger[1])) * grid.gsd_m, 80.0, 0.01)
    # the person: seen when the camera is over it, never listed once it is 120 m away
    r, c = grid.to_pixel(person.lat, person.lon)[::-1]
    seen = [f for f in frames if any(o[4] == 1.0 for o in f["objects"])]
    assert seen and all(np.hypot(*(np.array(o[:2]) - (r, c))) < 1.0 for o in seen[0]["objects"])
    far = [f for f in frames if np.hypot(f["uav"][0] - r, f["uav"][1] - c) * 0.5 > 121.0]
    assert far and all(f["objects"] == [] for f in far)
    assert any(f["blobs"] for f in frames)
    end = grid.to_pixel(goal.lat, goal.lon)[::-1]
    np.testing.assert_allclose(frames[-1]["uav"], end, atol=0.6)
