"""SUMO traffic from the OSM extracts: determinism, realism, the CLI and its errors."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
from pyproj import CRS, Transformer

from saferoute import osm, tracks, traffic
from saferoute.errors import DataError, InputError
from saferoute.geo import BBox, local_crs

SMALL_BBOX = BBox(60.1665, 24.9380, 60.1715, 24.9480)
SMALL = "60.1665,24.9380,60.1715,24.9480"
DURATION, VEHICLES, PEDESTRIANS, SEED = 90, 20, 30, 1


def saferoute(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "saferoute.cli", *args],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )


@pytest.fixture(scope="module")
def run(helsinki_pbf: Path) -> tuple[traffic.TrafficRun, list[tuple[float, str]]]:
    """One real run over a small part of central Helsinki, with its progress reports."""
    stages: list[tuple[float, str]] = []
    got = traffic.simulate(
        helsinki_pbf,
        bbox=SMALL_BBOX,
        duration_s=DURATION,
        vehicles=VEHICLES,
        pedestrians=PEDESTRIANS,
        seed=SEED,
        progress=lambda f, s: stages.append((f, s)),
    )
    return got, stages


@pytest.fixture(scope="module")
def run_csv(
    run: tuple[traffic.TrafficRun, object], tmp_path_factory: pytest.TempPathFactory
) -> Path:
    out = tmp_path_factory.mktemp("traffic") / "lib.csv"
    tracks.write_csv(run[0].tracks, out)
    return out


def test_the_run_has_the_demand_asked_for(run: tuple[traffic.TrafficRun, object]) -> None:
    r = run[0]
    counts = r.tracks.kind_counts()
    assert counts["pedestrian"] == PEDESTRIANS == r.pedestrians_planned
    assert r.vehicles_planned == VEHICLES
    vehicles = len(r.tracks) - counts["pedestrian"]
    assert VEHICLES - 3 <= vehicles <= VEHICLES  # sumo may drop one a class cannot route
    assert r.tracks.time_span() == (0.0, DURATION)
    assert r.network.edges > 300 and r.network.crossings > 20 and r.network.traffic_lights > 5
    # Every sample on the 1 s clock.
    np.testing.assert_array_equal(r.tracks.time_s, np.round(r.tracks.time_s))
    assert set(r.timings_s) == {"extract", "netconvert", "demand", "simulate"}


def test_progress_goes_through_the_stages_in_order(
    run: tuple[traffic.TrafficRun, list[tuple[float, str]]],
) -> None:
    stages = run[1]
    fractions = [f for f, _ in stages]
    assert fractions == sorted(fractions) and fractions[0] >= 0 and fractions[-1] <= 1
    names = list(dict.fromkeys(s for _, s in stages))
    assert names == ["extract", "netconvert", "demand", "simulate"]


def _to_metres(lat: np.ndarray, lon: np.ndarray, crs: CRS) -> tuple[np.ndarray, np.ndarray]:
    tf = Transformer.from_crs(CRS.from_epsg(4326), crs, always_xy=True)
    x, y = tf.transform(lon, lat)
    return np.asarray(x), np.asarray(y)


def test_objects_move_along_osm_roads_and_paths(
    run: tuple[traffic.TrafficRun, object], helsinki_pbf: Path
) -> None:
    t = run[0].tracks
    crs = local_crs(SMALL_BBOX.center)
    ways = [
        f.geometry
        for f in osm.read_extract(helsinki_pbf, SMALL_BBOX, keys=["highway"], margin_m=300).features
        if f.kind == "line"
    ]
    tf = Transformer.from_crs(CRS.from_epsg(4326), crs, always_xy=True)
    lines = shapely.transform(
        np.array(ways, dtype=object), lambda c: np.column_stack(tf.transform(c[:, 0], c[:, 1]))
    )
    tree = shapely.STRtree(lines)
    x, y = _to_metres(t.lat, t.lon, crs)
    points = shapely.points(x, y)
    is_ped = np.array(t.kinds, dtype=object)[t.sample_track] == "pedestrian"

    def share_within(mask: np.ndarray, metres: float) -> float:
        idx = np.flatnonzero(mask)
        near = tree.query(points[idx], predicate="dwithin", distance=metres)[0]
        return np.unique(near).size / idx.size

    assert share_within(~is_ped, 5.0) > 0.9
    assert share_within(is_ped, 10.0) > 0.9
    assert is_ped.sum() > 1000  # pedestrians walk the whole time, not just exist


def test_speeds_are_those_of_a_dense_city_centre(run: tuple[traffic.TrafficRun, object]) -> None:
    speeds = run[0].mean_speeds_mps()
    assert 0.8 < speeds["pedestrian"] < 1.6
    assert 1.0 < speeds["car"] < 12.0
    tl = tracks.Timeline.build(run[0].tracks, 0.5)
    assert tl.n_states > 0
    snap = tl.at(60.0)
    assert len(snap) > 20
    peds = snap.kinds == "pedestrian"
    assert np.all(snap.speed[peds] < 3.0)
    assert np.all(snap.speed < 25.0)
    # Anything moving has a heading, anything still none.
    assert np.array_equal(np.isfinite(snap.heading), snap.speed > 0)


def test_same_seed_same_bytes_through_the_cli(
    run_csv: Path, helsinki_pbf: Path, tmp_path: Path
) -> None:
    out = tmp_path / "cli.csv"
    done = saferoute(
        "traffic", "--osm", str(helsinki_pbf), "--bbox", SMALL,
        "--duration", str(DURATION), "--vehicles", str(VEHICLES),
        "--pedestrians", str(PEDESTRIANS), "--seed", str(SEED), "--out", str(out),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "traffic:" in done.stderr and "100%" in done.stderr  # the progress bar
    assert f"wrote {out}" in done.stderr
    assert out.read_bytes() == run_csv.read_bytes()
    summary = json.loads(done.stdout)
    assert summary["objects_by_kind"]["pedestrian"] == PEDESTRIANS
    assert summary["seed"] == SEED and summary["duration_s"] == DURATION


def test_another_seed_gives_other_traffic(run_csv: Path, helsinki_pbf: Path) -> None:
    other = traffic.simulate(
        helsinki_pbf,
        bbox=SMALL_BBOX,
        duration_s=DURATION,
        vehicles=VEHICLES,
        pedestrians=PEDESTRIANS,
        seed=SEED + 1,
    )
    assert tracks.read_csv(run_csv) != other.tracks


def test_karhula_traffic_is_fast(karhula_pbf: Path) -> None:
    r = traffic.simulate(karhula_pbf, duration_s=120, vehicles=40, pedestrians=10, seed=5)
    speeds = r.mean_speeds_mps()
    assert speeds["car"] > 8.0  # suburban roads and a motorway (about 15 m/s expected)
    assert speeds["pedestrian"] < 2.0


def test_errors_are_clear(helsinki_pbf: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="is outside the extract Helsinki.osm.pbf"):
        traffic.simulate(
            helsinki_pbf, bbox=BBox(61, 24, 62, 25), duration_s=60, vehicles=1, pedestrians=1,
            seed=1,
        )  # fmt: skip
    for kwargs, message in (
        ({"duration_s": 0}, "duration must be"),
        ({"vehicles": -1}, "vehicles must be a whole number"),
        ({"vehicles": 0, "pedestrians": 0}, "at least one vehicle or pedestrian"),
        ({"seed": 1.5}, "seed must be a whole number"),
        ({"step_s": 10}, "step must be between"),
    ):
        args: dict[str, Any] = {"duration_s": 60, "vehicles": 1, "pedestrians": 1, "seed": 1}
        args.update(kwargs)
        with pytest.raises(InputError, match=message):
            traffic.simulate(helsinki_pbf, **args)
    with pytest.raises(InputError, match="vehicle mix kind"):
        traffic.simulate(
            helsinki_pbf, duration_s=60, vehicles=1, pedestrians=0, seed=1,
            vehicle_mix={"pedestrian": 1.0},
        )  # fmt: skip
    # A SUMO tool failing: its error lines are in the message.
    home = traffic.sumo_home()
    with pytest.raises(DataError, match=r"netconvert failed \(exit code 1\):\n.*rror"):
        traffic._tool(
            [str(home / "bin" / "netconvert"), "--osm-files", str(tmp_path / "missing.osm")],
            "netconvert", tmp_path, traffic.sumo_env(home), 60,
        )  # fmt: skip
    # The CLI: exit 2 and the message.
    done = saferoute(
        "traffic", "--osm", str(helsinki_pbf), "--bbox", "61,24,62,25", "--duration", "60",
        "--vehicles", "1", "--pedestrians", "1", "--seed", "1", "--out", str(tmp_path / "x.csv"),
    )  # fmt: skip
    assert done.returncode == 2
    assert "saferoute traffic: error: bbox 61.000000,24.000000,62.000000,25.000000 is outside" in (
        done.stderr
    )
    assert not (tmp_path / "x.csv").exists()


def test_roads_extract_is_complete_and_clipped(helsinki_pbf: Path, tmp_path: Path) -> None:
    out = tmp_path / "roads.osm"
    n = traffic.extract_roads(helsinki_pbf, SMALL_BBOX, out)
    assert n > 100
    ext = osm.read_extract(out)
    lines = [f for f in ext.features if f.kind == "line"]
    assert len(lines) == n and all("highway" in f.tags for f in lines)
    # Ways are complete: some reach outside the bbox, none misses its nodes.
    west = min(f.geometry.bounds[0] for f in lines)
    assert west < SMALL_BBOX.west
    assert math.isfinite(west)
