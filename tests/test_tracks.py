"""Tracks in: CSV, SUMO FCD (real runs), MOTChallenge + homography; resampling and motion."""

from __future__ import annotations

import json
import math
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from saferoute import tracks, traffic
from saferoute.errors import DataError, InputError
from saferoute.geo import BBox, Grid
from saferoute.tracks import Timeline, Tracks

LAT0, LON0 = 60.17, 24.94
M_LAT = 111_412.0  # metres per degree of latitude near 60 deg N
M_LON = M_LAT * math.cos(math.radians(LAT0))
SMALL_BBOX = BBox(60.1665, 24.9380, 60.1715, 24.9480)


def at_m(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """lat, lon of points x m east and y m north of (LAT0, LON0) (flat-earth, < 1e-4 rel)."""
    return LAT0 + y / M_LAT, LON0 + x / M_LON


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def angle_diff_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.asarray(np.degrees(np.abs(np.angle(np.exp(1j * (a - b))))))


# ---------------------------------------------------------------------------- CSV


def test_csv_reads_any_column_order_ignores_extras_and_defaults_widths(tmp_path: Path) -> None:
    p = write(
        tmp_path / "t.csv",
        "# recorded on the bridge\n"
        "Kind,lon,note,lat,time_s,track_id\n"
        "car,24.9400,hello,60.1700,1.0,a\n"
        "car,24.9401,,60.1700,0.0,a\n"  # out of order: sorted by time
        "person,24.9410,x,60.1710,0.5,b\n"
        ",24.9420,x,60.1720,0.5,c\n"
        "\n"
        "Bus,24.9430,x,60.1730,2.0,d\n",
    )
    t = tracks.read_csv(p)
    assert t.ids == ("a", "b", "c", "d")  # by first appearance
    assert t.kinds == ("car", "pedestrian", "unknown", "bus")
    assert list(t.width_m) == [1.8, 0.6, 1.8, 2.55]
    a = t["a"]
    assert list(a.time_s) == [0.0, 1.0]
    assert list(a.lon) == [24.9401, 24.9400]


def test_default_width_table() -> None:
    assert tracks.DEFAULT_WIDTH_M == {
        "pedestrian": 0.6,
        "bicycle": 0.7,
        "motorcycle": 0.9,
        "car": 1.8,
        "van": 2.0,
        "bus": 2.55,
        "truck": 2.55,
        "tram": 2.65,
        "unknown": 1.8,
    }
    assert set(tracks.KINDS) == set(tracks.DEFAULT_WIDTH_M)


def test_csv_width_given_per_row_is_the_tracks_median(tmp_path: Path) -> None:
    p = write(
        tmp_path / "t.csv",
        "track_id,time_s,lat,lon,width_m,kind\n"
        "a,0,60.17,24.94,1.7,car\n"
        "a,1,60.17,24.94,1.9,car\n"
        "a,2,60.17,24.94,,car\n"
        "b,0,60.17,24.94,,truck\n",
    )
    t = tracks.read_csv(p)
    assert t["a"].width_m == pytest.approx(1.8)
    assert t["b"].width_m == 2.55


def test_csv_bad_rows_are_listed_with_line_numbers(tmp_path: Path) -> None:
    p = write(
        tmp_path / "bad.csv",
        "track_id,time_s,lat,lon,width_m,kind\n"  # line 1
        "a,0,60.17,24.94,,car\n"  # 2 fine
        "a,1,abc,24.94,,car\n"  # 3
        "a,2,60.17,200,,car\n"  # 4
        "b,x,60.17,24.94,,car\n"  # 5
        "b,1,60.17,24.94,-1,car\n"  # 6
        "c,1,60.17,24.94,,zeppelin\n"  # 7
        "a,0,60.18,24.95,,car\n"  # 8 duplicate time
        "a,3,60.17,24.94,,bus\n"  # 9 kind differs
        "d,1,60.17\n"  # 10 short
        ",1,60.17,24.94,,car\n"  # 11 empty id
        "e,nan,60.17,24.94,,car\n",  # 12
    )
    with pytest.raises(DataError) as exc:
        tracks.read_csv(p)
    msg = str(exc.value)
    assert "10 bad rows" in msg
    for expected in (
        "line 3: lat 'abc' is not a number",
        "line 4: lon 200.0 is outside -180..180",
        "line 5: time_s 'x' is not a number",
        "line 6: width_m -1.0 is outside 0..30 m",
        "line 7: kind 'zeppelin' is not one of pedestrian",
        "line 8: track 'a' already has a sample at 0 s (line 2)",
        "line 9: kind 'bus' differs from 'car' given for track 'a' on line 2",
        "line 10: 3 columns, expected at least 6",
        "line 11: track_id is empty",
        "line 12: time_s 'nan' is not a finite number",
    ):
        assert expected in msg, (expected, msg)


def test_csv_lists_at_most_ten_problems(tmp_path: Path) -> None:
    rows = "".join(f"a,{i},north,24.94\n" for i in range(25))
    p = write(tmp_path / "bad.csv", "track_id,time_s,lat,lon\n" + rows)
    with pytest.raises(DataError) as exc:
        tracks.read_csv(p)
    msg = str(exc.value)
    assert "25 bad rows" in msg and "line 11:" in msg and "line 12:" not in msg
    assert "... and 15 more" in msg


def test_csv_header_is_required(tmp_path: Path) -> None:
    p = write(tmp_path / "noheader.csv", "a,0,60.17,24.94\n")
    with pytest.raises(DataError, match=r"line 1: the header lacks track_id, time_s, lat, lon"):
        tracks.read_csv(p)
    with pytest.raises(DataError, match="empty file"):
        tracks.read_csv(write(tmp_path / "empty.csv", ""))
    with pytest.raises(DataError, match="no tracks, only a header"):
        tracks.read_csv(write(tmp_path / "h.csv", "track_id,time_s,lat,lon\n"))
    with pytest.raises(DataError, match="No such file"):
        tracks.read_csv(tmp_path / "missing.csv")


def test_csv_limits(tmp_path: Path) -> None:
    rows = "".join(f"a,{i},60.17,24.94\n" for i in range(50))
    p = write(tmp_path / "t.csv", "track_id,time_s,lat,lon\n" + rows)
    assert tracks.read_csv(p, max_rows=50).n_samples == 50
    with pytest.raises(DataError, match="more than 49 rows"):
        tracks.read_csv(p, max_rows=49)
    with pytest.raises(DataError, match="over the limit of 100 bytes"):
        tracks.read_csv(p, max_bytes=100)


def test_csv_round_trip(tmp_path: Path) -> None:
    t = np.arange(0.0, 10.0, 0.5)
    lat, lon = at_m(3.0 * t, -1.0 * t)
    src = Tracks.from_samples(
        ["car,1"] * t.size + ["p"] * t.size,
        np.r_[t, t + 0.25],
        np.r_[lat, lat],
        np.r_[lon, lon + 1e-4],
        kind=["car"] * t.size + ["pedestrian"] * t.size,
        width_m={"car,1": 1.75},
    )
    path = tmp_path / "out.csv"
    tracks.write_csv(src, path)
    assert path.read_text().splitlines()[0] == "track_id,time_s,lat,lon,width_m,kind"
    back = tracks.read_csv(path)
    assert back.ids == src.ids == ("car,1", "p")
    assert back.kinds == src.kinds
    np.testing.assert_allclose(back.width_m, [1.75, 0.6])
    np.testing.assert_array_equal(back.time_s, src.time_s)
    np.testing.assert_allclose(back.lat, src.lat, atol=5e-8)
    np.testing.assert_allclose(back.lon, src.lon, atol=5e-8)
    # read_tracks recognises our CSV.
    assert tracks.read_tracks(path) == back


def test_tracks_container_checks_its_invariants() -> None:
    with pytest.raises(DataError, match="strictly increase"):
        Tracks(["a"], ["car"], [1.8], [0, 2], [1.0, 1.0], [60.0, 60.0], [24.0, 24.0])
    with pytest.raises(DataError, match="ids must be unique"):
        Tracks(["a", "a"], ["car", "car"], [1.8, 1.8], [0, 1, 2], [0, 0], [60, 60], [24, 24])
    with pytest.raises(DataError, match="kind 'plane'"):
        Tracks(["a"], ["plane"], [1.8], [0, 1], [0.0], [60.0], [24.0])
    with pytest.raises(DataError, match="two samples at 1.0 s"):
        Tracks.from_samples(["a", "a"], [1.0, 1.0], [60, 60], [24, 24])
    t = Tracks.from_samples(["b", "a", "b"], [0, 1, 1], [60, 60.1, 60.2], [24, 24, 24])
    assert len(t) == 2 and "a" in t and t.kind_counts() == {"unknown": 2}
    assert t.select([1]).ids == ("a",)
    with pytest.raises(ValueError):
        t.time_s[0] = 5.0  # read-only


# ---------------------------------------------------------------------------- SUMO FCD


FCD_XML = """<?xml version="1.0" encoding="UTF-8"?>
<fcd-export>
    <timestep time="0.00">
        <vehicle id="v0" x="24.9400000" y="60.1700000" angle="0" type="DEFAULT_VEHTYPE"/>
        <vehicle id="b1" x="24.9410000" y="60.1710000" type="bus_line_4"/>
        <vehicle id="m" x="24.9410000" y="60.1710000" type="type7"/>
        <person id="p0" x="24.9420000" y="60.1720000" type="DEFAULT_PEDTYPE"/>
        <person id="v0" x="24.9430000" y="60.1730000" type="walker"/>
    </timestep>
    <timestep time="1.00">
        <vehicle id="v0" x="24.9401000" y="60.1700000" type="DEFAULT_VEHTYPE"/>
        <person id="p0" x="24.9420100" y="60.1720000" type="DEFAULT_PEDTYPE"/>
    </timestep>
</fcd-export>
"""


def test_fcd_xml_kinds_from_elements_and_types(tmp_path: Path) -> None:
    t = tracks.read_fcd(write(tmp_path / "fcd.xml", FCD_XML), types={"type7": "motorbike"})
    assert dict(zip(t.ids, t.kinds, strict=True)) == {
        "b1": "bus",
        "m": "motorcycle",
        "person:p0": "pedestrian",
        "person:v0": "pedestrian",
        "v0": "car",
    }
    assert list(t["v0"].lon) == [24.94, 24.9401]
    assert list(t["person:p0"].time_s) == [0.0, 1.0]
    assert tracks.kind_of_type("DEFAULT_BIKETYPE") == "bicycle"
    assert tracks.kind_of_type("hgv_40t") == "truck"
    assert tracks.kind_of_type("xyz") == "unknown"
    assert tracks.kind_of_type("xyz", person=True) == "pedestrian"


def test_fcd_errors(tmp_path: Path) -> None:
    metres = FCD_XML.replace('x="24.9400000"', 'x="1234.5"')
    with pytest.raises(DataError, match="network metres, not lon/lat.*--fcd-output.geo"):
        tracks.read_fcd(write(tmp_path / "m.xml", metres))
    broken = FCD_XML.replace('y="60.1710000" type="bus', 'y="north" type="bus')
    with pytest.raises(DataError, match=r"line 5: y 'north' is not a number"):
        tracks.read_fcd(write(tmp_path / "b.xml", broken))
    with pytest.raises(DataError, match="broken XML"):
        tracks.read_fcd(write(tmp_path / "cut.xml", FCD_XML[:300]))
    with pytest.raises(DataError, match="not <fcd-export>"):
        tracks.read_fcd(write(tmp_path / "o.xml", "<osm></osm>"))
    with pytest.raises(DataError, match="not SUMO FCD"):
        tracks.read_fcd(write(tmp_path / "x.csv", "a,b\n1,2\n"))


@pytest.fixture(scope="module")
def sumo_run(tmp_path_factory: pytest.TempPathFactory, helsinki_pbf: Path) -> Path:
    """A real 90 s SUMO run over a small part of Helsinki, its files kept."""
    work = tmp_path_factory.mktemp("sumo")
    traffic.simulate(
        helsinki_pbf,
        bbox=SMALL_BBOX,
        duration_s=90,
        vehicles=15,
        pedestrians=25,
        seed=3,
        keep_dir=work,
    )
    return work


def _rerun_sumo(work: Path, fcd: str, *, geo: bool = True, attributes: str | None = None) -> Path:
    """Run sumo again as the pipeline did, over its network and demand, writing ``fcd``."""
    home = traffic.sumo_home()
    routes = [work / "vehicles.typed.xml", work / "persons.rou.xml"]
    cmd = traffic.sumo_command(
        home, work / "area.net.xml", routes, work / fcd, duration_s=90, step_s=1.0, seed=3,
        geo=geo, attributes=attributes,
    )  # fmt: skip
    done = subprocess.run(cmd, cwd=work, env=traffic.sumo_env(home), capture_output=True)
    assert done.returncode == 0, done.stderr.decode()
    return work / fcd


def test_fcd_xml_and_csv_of_one_run_give_the_same_tracks(sumo_run: Path) -> None:
    xml_full = tracks.read_fcd(_rerun_sumo(sumo_run, "full.xml"))
    csv_full = tracks.read_fcd(_rerun_sumo(sumo_run, "full.csv"))
    ours = tracks.read_fcd(sumo_run / "fcd.xml")  # the pipeline's own (fewer attributes)
    assert (sumo_run / "full.csv").read_text().startswith("timestep_time;vehicle_id;")
    for t in (csv_full, ours):
        assert t.ids == xml_full.ids
        assert t.kinds == xml_full.kinds
        np.testing.assert_array_equal(t.offsets, xml_full.offsets)
        np.testing.assert_array_equal(t.time_s, xml_full.time_s)
        np.testing.assert_array_equal(t.lat, xml_full.lat)
        np.testing.assert_array_equal(t.lon, xml_full.lon)
    counts = xml_full.kind_counts()
    assert counts["pedestrian"] == 25
    assert counts.get("car", 0) >= 8
    assert set(counts) <= {"pedestrian", "car", "van", "truck", "bus", "motorcycle", "bicycle"}
    assert xml_full.time_span() == (0.0, 90.0)
    # The CSV holds persons in the vehicle columns; they are told apart by edge vs lane.
    ped = [i for i, k in zip(csv_full.ids, csv_full.kinds, strict=True) if k == "pedestrian"]
    assert all(i.startswith("p") for i in ped)


def test_fcd_in_network_metres_converts_with_the_network(sumo_run: Path) -> None:
    geo = tracks.read_fcd(sumo_run / "fcd.xml")
    metres = _rerun_sumo(sumo_run, "metres.xml", geo=False, attributes="x,y,type")
    with pytest.raises(DataError, match="network metres"):
        tracks.read_fcd(metres)
    back = tracks.read_fcd(metres, net=sumo_run / "area.net.xml")
    assert back.ids == geo.ids
    # Network metres carry 2 decimals: 1 cm.
    np.testing.assert_allclose(back.lat, geo.lat, atol=2e-7)
    np.testing.assert_allclose(back.lon, geo.lon, atol=4e-7)


# ---------------------------------------------------------------------------- MOTChallenge


def _synthetic_mot(tmp_path: Path, grid: Grid) -> tuple[Path, np.ndarray, dict[str, np.ndarray]]:
    """Two objects with known ground positions, seen by a tilted camera (a homography)."""
    # Image -> map pixels: rotation, scale, shear and perspective.
    h = np.array([[0.8, -0.3, 120.0], [0.25, 0.9, 40.0], [2e-4, 1e-4, 1.0]])
    hinv = np.linalg.inv(h)
    frames = np.arange(1, 61)  # 2 s at 30 fps
    t = (frames - 1) / 30.0
    truth: dict[str, np.ndarray] = {}
    lines = []
    for oid, (x0, y0, vx, vy, bw, bh) in {
        "7": (-20.0, 10.0, 8.0, 3.0, 60.0, 40.0),
        "9": (15.0, -5.0, 0.0, -1.3, 12.0, 30.0),
    }.items():
        lat, lon = at_m(x0 + vx * t, y0 + vy * t)
        col, row = grid.to_pixel(lat, lon)
        pts = hinv @ np.vstack([col, row, np.ones_like(col)])
        u, v = pts[0] / pts[2], pts[1] / pts[2]
        truth[oid] = np.vstack([lat, lon])
        for f, uu, vv in zip(frames, u, v, strict=True):
            # MOT: frame,id,left,top,w,h,conf,x,y,z; the ground point is the bottom centre.
            lines.append(f"{f},{oid},{uu - bw / 2:.4f},{vv - bh:.4f},{bw},{bh},1,-1,-1,-1")
    mot = write(tmp_path / "gt.txt", "\n".join(lines) + "\n")
    return mot, h, truth


def test_mot_with_a_homography_to_map_pixels_round_trips(tmp_path: Path) -> None:
    grid = Grid.for_bbox(BBox(60.169, 24.938, 60.171, 24.942), 0.25)
    mot, h, truth = _synthetic_mot(tmp_path, grid)
    np.save(tmp_path / "h.npy", h)
    write(tmp_path / "h.json", json.dumps({"H": h.tolist()}))
    write(tmp_path / "h.txt", "\n".join(" ".join(f"{v:.17g}" for v in r) for r in h))
    for src in (tmp_path / "h.npy", tmp_path / "h.json", tmp_path / "h.txt", h):
        t = tracks.read_mot(mot, src, fps=30, grid=grid, kind="car", t0_s=100.0)
        assert t.ids == ("7", "9") and t.kinds == ("car", "car")
        assert t["7"].time_s[0] == 100.0
        assert t["7"].time_s[-1] == pytest.approx(100.0 + 59 / 30)
        for oid, (lat, lon) in truth.items():
            err_m = np.hypot((t[oid].lat - lat) * M_LAT, (t[oid].lon - lon) * M_LON)
            assert err_m.max() < 0.03, (oid, err_m.max())
    # Speed from the recovered positions.
    tl = Timeline.build(t, 1 / 30)
    s = tl.object_states("7")
    assert np.median(s["speed"]) == pytest.approx(math.hypot(8, 3), rel=0.02)


def test_mot_with_a_homography_to_lon_lat(tmp_path: Path) -> None:
    # Image pixels -> lon/lat directly: 5 cm per pixel, image y down = south.
    h = np.array([[0.05 / M_LON, 0.0, LON0], [0.0, -0.05 / M_LAT, LAT0], [0.0, 0.0, 1.0]])
    mot = write(tmp_path / "m.txt", "1,1,90,180,20,20,0.9\n2,1,95,180,20,20,0.9\n3,1,1,1,2,2,0.1\n")
    t = tracks.read_mot(mot, h, fps=10, kind="pedestrian")
    assert t["1"].time_s.tolist() == [0.0, 0.1, 0.2]
    assert t["1"].lon[0] == pytest.approx(LON0 + 100 * 0.05 / M_LON)
    assert t["1"].lat[0] == pytest.approx(LAT0 - 200 * 0.05 / M_LAT)
    assert t.width_m[0] == 0.6
    assert tracks.read_mot(mot, h, fps=10, min_conf=0.5).n_samples == 2
    with pytest.raises(DataError, match="not lon/lat; pass the map grid"):
        tracks.read_mot(mot, np.eye(3) * 1000, fps=10)


def test_mot_bad_rows_and_homographies(tmp_path: Path) -> None:
    mot = write(
        tmp_path / "m.txt", "1,1,10,10,5,5,1\n1.5,1,10,10,5,5\n2,1,a,10,5,5\n1,1,3,3,3,3\n3,2\n"
    )
    with pytest.raises(DataError) as exc:
        tracks.read_mot(mot, np.eye(3), fps=25, grid=Grid.for_bbox(SMALL_BBOX, 1.0))
    msg = str(exc.value)
    assert "line 2: frame '1.5' is not a whole number" in msg
    assert "line 3: left 'a' is not a number" in msg
    assert "line 4: id 1 already has a box in frame 1 (line 1)" in msg
    assert "line 5: 2 columns" in msg
    with pytest.raises(DataError, match="3x3"):
        tracks.load_homography(write(tmp_path / "h.txt", "1 2 3"))
    with pytest.raises(DataError, match="invertible"):
        tracks.load_homography(np.zeros((3, 3)))
    with pytest.raises(InputError, match="fps"):
        tracks.read_mot(mot, np.eye(3), fps=0)


def test_mot_classes_give_kinds(tmp_path: Path) -> None:
    rows = "1,1,10,10,5,5,1,1,1\n1,2,20,10,5,5,1,3,1\n1,3,30,10,5,5,1,8,1\n"
    grid = Grid.for_bbox(SMALL_BBOX, 1.0)
    t = tracks.read_mot(
        write(tmp_path / "m.txt", rows), np.eye(3), fps=30, grid=grid, classes=tracks.MOT_CLASSES
    )
    assert dict(zip(t.ids, t.kinds, strict=True)) == {"1": "pedestrian", "2": "car"}


# ---------------------------------------------------------------------------- resampling


def test_resample_interpolates_within_each_span_only() -> None:
    src = Tracks.from_samples(
        ["a", "a", "a", "b", "b"],
        [0.3, 1.3, 10.0, 2.0, 2.4],
        [60.0, 60.001, 60.002, 61.0, 61.0],
        [24.0, 24.0, 24.0, 25.0, 25.001],
    )
    r = tracks.resample(src, 0.5)
    a = r["a"]
    assert a.time_s[0] == 0.5 and a.time_s[-1] == 10.0  # no extrapolation before 0.3
    np.testing.assert_allclose(a.lat[:2], [60.0002, 60.0007])
    b = r["b"]
    assert b.time_s.tolist() == [2.0]
    # Gaps longer than max_gap_s are not interpolated across.
    g = tracks.resample(src, 0.5, max_gap_s=5.0)["a"]
    assert g.time_s.tolist() == [0.5, 1.0, 10.0]
    # An explicit clock.
    c = tracks.resample(src, 1.0, t0_s=0.0, t1_s=2.0)
    assert c["a"].time_s.tolist() == [1.0, 2.0] and c["b"].time_s.tolist() == [2.0]


def _ring(dt: float, noise_m: float = 0.0, seed: int = 0) -> tuple[Tracks, float, float]:
    """A cyclist on a 30 m circle (anticlockwise seen from above) at 5 m/s."""
    r, v = 30.0, 5.0
    w = v / r
    t = np.arange(0.0, 60.0, dt)
    rng = np.random.default_rng(seed)
    x = r * np.cos(w * t) + rng.normal(0, noise_m, t.size)
    y = r * np.sin(w * t) + rng.normal(0, noise_m, t.size)
    lat, lon = at_m(x, y)
    return Tracks.from_samples(["c"] * t.size, t, lat, lon, kind="bicycle"), v, w


def test_velocity_and_heading_on_a_straight_line() -> None:
    t = np.arange(0.0, 30.0, 1.0)
    heading = math.radians(120.0)  # east-south-east
    lat, lon = at_m(12.0 * math.sin(heading) * t, 12.0 * math.cos(heading) * t)
    tr = Tracks.from_samples(["a"] * t.size, t, lat, lon, kind="car")
    tl = Timeline.build(tr, 0.1)
    s = tl.object_states("a")
    assert s["t_s"][0] == 0.0 and s["t_s"][-1] == pytest.approx(29.0)
    np.testing.assert_allclose(s["speed"], 12.0, rtol=0.02)
    assert angle_diff_deg(s["heading"], np.full(s["heading"].size, heading)).max() < 2.0
    # Heading convention: 0 north, clockwise; D metres ahead is (x + D sin a, y + D cos a).
    snap = tl.at(10.0)
    k = int(np.flatnonzero(snap.ids == "a")[0])
    ahead_x = snap.x[k] + 12.0 * math.sin(snap.heading[k])
    ahead_y = snap.y[k] + 12.0 * math.cos(snap.heading[k])
    nxt = tl.at(11.0)
    assert math.hypot(ahead_x - nxt.x[0], ahead_y - nxt.y[0]) < 0.3


def test_velocity_and_heading_on_a_circle_with_noise() -> None:
    tr, v, w = _ring(0.1, noise_m=0.03)
    tl = Timeline.build(tr, 0.1)
    s = tl.object_states("c")
    assert np.abs(s["speed"] / v - 1).max() < 0.05
    assert abs(np.median(s["speed"]) / v - 1) < 0.02
    # Anticlockwise motion at angle wt: velocity direction wt + 90 deg (from east) ->
    # heading from north, clockwise = -wt (mod 2 pi).
    expected = np.mod(-w * s["t_s"], 2 * np.pi)
    err = angle_diff_deg(s["heading"], expected)
    assert np.median(err) < 1.0 and err.max() < 5.0
    # Noise-free at 2 Hz source, on a 10 Hz clock: still within 2 %.
    tr2, v, _ = _ring(0.5)
    s2 = Timeline.build(tr2, 0.1).object_states("c")
    np.testing.assert_allclose(s2["speed"], v, rtol=0.02)


def test_standing_still_has_no_heading() -> None:
    t = np.arange(0.0, 20.0, 1.0)
    x = np.where(t < 10, 0.0, (t - 10) * 1.4)  # waits 10 s at a crossing, then walks east
    lat, lon = at_m(x + np.random.default_rng(1).normal(0, 0.01, t.size), np.zeros_like(x))
    tr = Tracks.from_samples(["p"] * t.size, t, lat, lon, kind="pedestrian")
    s = Timeline.build(tr, 0.5).object_states("p")
    waiting = s["t_s"] < 8.5
    assert np.all(np.isnan(s["heading"][waiting]))
    assert np.all(s["speed"][waiting] == 0) and np.all(s["vx"][waiting] == 0)
    walking = s["t_s"] > 12
    np.testing.assert_allclose(s["speed"][walking], 1.4, rtol=0.02)
    assert angle_diff_deg(s["heading"][walking], np.full(walking.sum(), math.pi / 2)).max() < 2


def test_jumps_and_gaps_are_not_interpolated() -> None:
    # A car drives east, is gone 20 s (a teleport), reappears 300 m further.
    t = np.r_[np.arange(0.0, 10.0), np.arange(30.0, 40.0)]
    x = np.r_[np.arange(0.0, 10.0) * 10, 400 + np.arange(10.0) * 10]
    lat, lon = at_m(x, np.zeros_like(x))
    tr = Tracks.from_samples(["v"] * t.size, t, lat, lon, kind="car")
    s = Timeline.build(tr, 1.0).object_states("v")
    assert s["t_s"].tolist() == t.tolist()
    np.testing.assert_allclose(s["speed"], 10.0, rtol=0.02)
    # A pedestrian jumping 40 m in 1 s (faster than any pedestrian): cut there.
    tp = np.arange(0.0, 10.0)
    xp = np.where(tp < 5, tp * 1.2, 40 + tp * 1.2)
    lat, lon = at_m(xp, np.zeros_like(xp))
    ped = Tracks.from_samples(["p"] * tp.size, tp, lat, lon, kind="pedestrian")
    sp = Timeline.build(ped, 0.25).object_states("p")
    assert not np.any((sp["t_s"] > 4) & (sp["t_s"] < 5))
    np.testing.assert_allclose(sp["speed"], 1.2, rtol=0.02)


def test_snapshots_hold_everything_the_simulator_needs() -> None:
    tr, _, _ = _ring(0.5)
    t = np.arange(5.0, 15.0)
    lat, lon = at_m(np.zeros_like(t), 2.0 * t)
    both = Tracks.from_tracks([*tr, *Tracks.from_samples(["n"] * t.size, t, lat, lon, kind="bus")])
    grid = Grid.for_bbox(BBox(60.1695, 24.9394, 60.1705, 24.9406), 0.5)
    tl = Timeline.build(both, 0.2, grid=grid)
    snap = tl.at(10.0)
    assert snap.t_s == pytest.approx(10.0) and len(snap) == 2
    assert snap.ids.tolist() == ["c", "n"]
    assert snap.kinds.tolist() == ["bicycle", "bus"]
    assert snap.width_m.tolist() == [0.7, 2.55]
    col, row = grid.to_pixel(snap.lat, snap.lon)
    assert snap.col is not None and snap.row is not None
    np.testing.assert_allclose(snap.col, col, atol=1e-6)
    np.testing.assert_allclose(snap.row, row, atol=1e-6)
    k = 1  # the bus, heading north at 2 m/s
    assert snap.vy[k] == pytest.approx(2.0, rel=0.02) and abs(snap.vx[k]) < 0.05
    dcol, drow = snap.velocity_px(grid.gsd_m)
    assert drow[k] == pytest.approx(-4.0, rel=0.02)  # rows grow southwards
    assert snap.moving.tolist() == [True, True]
    assert len(tl.at(20.0)) == 1 and len(tl.at(-5.0)) == 0 and len(tl.at(1e6)) == 0
    # Every tick is slices of precomputed arrays: thousands of lookups per second.
    start = time.perf_counter()
    for i in range(5000):
        tl.at(i * 0.01)
    assert time.perf_counter() - start < 1.0
