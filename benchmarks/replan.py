"""Replanning benchmark: one replan in a 200 m x 200 m window at 0.5 m/px (target <= 20 ms).

On the Helsinki sample map, 60 UAV positions along the static route; around each, 20 objects
(cars and pedestrians, random speeds and headings) in the camera footprint. Each replan is
timed in full (weights raised, landmark slice, A*, simplification) with saferoute's ALT
replanner, with the same replanner within a whole-flight detour budget that leaves 1 % of the
rest of the route to spend (the budgeted replan: Lagrangian searches in the window), with the
replanner without landmarks, and, for the A* alone on the same raised window, with skimage's
MCP_Geometric. Run: ``python benchmarks/replan.py``.

``--replays`` instead replays 8 flights of the dynamic strategy (``saferoute replay``) through
3 minutes of dense SUMO traffic (160 vehicles, 320 pedestrians) over 550 m x 550 m of central
Helsinki, and gives the replans' times from the reports (``replan_times_ms``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from skimage.graph import MCP_Geometric

from saferoute import mapbuild, traffic
from saferoute.dynamic import DynamicParams, place, raise_weights
from saferoute.errors import NoRouteError
from saferoute.geo import BBox, LatLon
from saferoute.mapfile import save
from saferoute.planner import Landmarks
from saferoute.replan import Replanner
from saferoute.replay import densify
from saferoute.route import plan_route
from saferoute.samples import sample_extract
from saferoute.tracks import write_csv

AREA = BBox(60.1665, 24.9380, 60.1715, 24.9480)
FLIGHTS = [  # start, goal, departure [s into the traffic]
    ("60.1670,24.9390", "60.1710,24.9470", 20),
    ("60.1710,24.9385", "60.1668,24.9475", 40),
    ("60.1690,24.9382", "60.1692,24.9478", 60),
    ("60.1670,24.9390", "60.1710,24.9470", 60),
    ("60.1710,24.9385", "60.1668,24.9475", 90),
    ("60.1712,24.9470", "60.1668,24.9392", 30),
    ("60.1668,24.9475", "60.1710,24.9385", 100),
    ("60.1692,24.9478", "60.1690,24.9382", 20),
]


def replays() -> None:
    pbf = sample_extract("helsinki")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        run = traffic.simulate(
            pbf, bbox=AREA, duration_s=180, vehicles=160, pedestrians=320, seed=3
        )
        write_csv(run.tracks, d / "tracks.csv")
        save(mapbuild.build_from_file(pbf, bbox=AREA), d / "map.tif")
        times: list[float] = []
        for i, (start, goal, t0) in enumerate(FLIGHTS):
            out = d / f"replay{i}.json"
            cmd = [sys.executable, "-m", "saferoute.cli", "replay", "--map", str(d / "map.tif")]
            cmd += ["--tracks", str(d / "tracks.csv"), "--start", start, "--goal", goal]
            cmd += ["--speed", "8", "--strategy", "dynamic", "--t0", str(t0), "--out", str(out)]
            subprocess.run(cmd, check=True, capture_output=True)
            report = json.loads(out.read_text())
            times += report["replan_times_ms"]
            print(f"flight {i}: {len(report['replan_times_ms'])} replans", flush=True)
    a = np.array(times)
    print(
        f"{a.size} replans: median {np.median(a):.1f} ms, p95 {np.percentile(a, 95):.1f} ms, "
        f"max {a.max():.1f} ms"
    )


def main() -> None:
    cmap = mapbuild.build_from_file(sample_extract("helsinki"), gsd_m=0.5)
    g = cmap.grid
    w = cmap.weight_array()
    t = time.perf_counter()
    lm = Landmarks.build(w, g.gsd_m)
    build_s = time.perf_counter() - t
    route = plan_route(cmap, LatLon(60.16620, 24.93780), LatLon(60.17720, 24.95150), landmarks=lm)
    glob = densify(route.waypoint_pixels)
    rng = np.random.default_rng(0)
    params = DynamicParams()
    with_lm = Replanner(w, g.gsd_m, g.x0, g.y0, lm, 200.0, params.gain)
    without = Replanner(w, g.gsd_m, g.x0, g.y0, None, 200.0, params.gain)
    times: dict[str, list[float]] = {
        "saferoute ALT": [],
        "saferoute ALT, 1 % budget left": [],
        "saferoute no landmarks": [],
        "MCP_Geometric (A* only)": [],
    }
    # CPU time of this thread as well: on a shared machine the wall time includes waiting for
    # a core, the CPU time (almost) does not
    cpu: dict[str, list[float]] = {name: [] for name in times}
    expanded: dict[str, list[int]] = {
        "saferoute ALT": [],
        "saferoute ALT, 1 % budget left": [],
        "saferoute no landmarks": [],
    }
    ahead_m = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(glob, axis=0).T))]) * g.gsd_m
    with_lm.replan(
        (float(glob[10, 0]), float(glob[10, 1])),
        glob,
        10,
        place(
            np.zeros(0),
            np.zeros(0),
            np.zeros(0),
            np.zeros(0),
            np.zeros(0),
            (0, 0),
            8,
            np.zeros((2, 2)),
            2,
            params,
        ),
    )
    refused = 0
    for k in np.linspace(20, len(glob) - 400, 60).astype(int):
        uav = (float(glob[k, 0]), float(glob[k, 1]))
        ux, uy = g.pixel_to_xy(np.array(uav[1]), np.array(uav[0]))
        n = 20
        x = float(ux) + rng.uniform(-40, 40, n)
        y = float(uy) + rng.uniform(-55, 55, n)
        speed = rng.choice([0.0, 1.3, 5.0, 10.0], n)
        ang = rng.uniform(0, 2 * np.pi, n)
        vx, vy = speed * np.sin(ang), speed * np.cos(ang)
        width = np.where(speed > 2, 1.8, 0.6)
        ahead = np.stack(g.pixel_to_xy(glob[k:, 1], glob[k:, 0]), axis=1)
        blobs = place(x, y, vx, vy, width, (float(ux), float(uy)), 8.0, ahead, 2.0, params)
        for name, rp in (("saferoute ALT", with_lm), ("saferoute no landmarks", without)):
            c = time.thread_time()
            res = rp.replan(uav, glob, k, blobs)
            cpu[name].append(time.thread_time() - c)
            times[name].append(res.seconds)
            expanded[name].append(res.expanded)
        # within a whole-flight budget with 1 % of the rest of the route left to spend (a
        # refused replan is timed too: the budget check is part of the replan)
        name = "saferoute ALT, 1 % budget left"
        left = 1.01 * float(ahead_m[-1] - ahead_m[k])
        t, c = time.perf_counter(), time.thread_time()
        try:
            res = with_lm.replan(uav, glob, k, blobs, max_length_m=left)
            expanded[name].append(res.expanded)
        except NoRouteError:
            refused += 1
        cpu[name].append(time.thread_time() - c)
        times[name].append(time.perf_counter() - t)
        r0, r1, c0, c1 = with_lm.window(*uav)
        ww = raise_weights(w[r0:r1, c0:c1], blobs, c0, r0, (g.x0, g.y0, g.gsd_m), params.gain)
        j = min(k + 200, len(glob) - 1)
        s = (round(uav[0]) - r0, round(uav[1]) - c0)
        e = (
            int(np.clip(round(glob[j, 0]) - r0, 0, r1 - r0 - 1)),
            int(np.clip(round(glob[j, 1]) - c0, 0, c1 - c0 - 1)),
        )
        t, c = time.perf_counter(), time.thread_time()
        MCP_Geometric(ww).find_costs([s], [e])
        cpu["MCP_Geometric (A* only)"].append(time.thread_time() - c)
        times["MCP_Geometric (A* only)"].append(time.perf_counter() - t)
    ref = float(np.median(times["MCP_Geometric (A* only)"]))
    print(f"landmarks for the whole map: {build_s:.1f} s once ({lm.dist.nbytes / 2**20:.0f} MB)")
    ref_cpu = float(np.median(cpu["MCP_Geometric (A* only)"]))
    print(
        "| replanner | median [ms] | p95 [ms] | max [ms] | CPU median [ms] | CPU p95 [ms] "
        "| median expanded | vs MCP | vs MCP (CPU) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, ts in times.items():
        a = np.array(ts) * 1e3
        b = np.array(cpu[name]) * 1e3
        ex = f"{int(np.median(expanded[name])):,}" if expanded.get(name) else "-"
        print(
            f"| {name} | {np.median(a):.1f} | {np.percentile(a, 95):.1f} | {a.max():.1f} | "
            f"{np.median(b):.1f} | {np.percentile(b, 95):.1f} | "
            f"{ex} | {ref / np.median(ts):.1f}x | {ref_cpu / np.median(b / 1e3):.1f}x |"
        )

    print(f"(budgeted: {refused} of {len(times['saferoute ALT'])} replans refused)")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--replays", action="store_true", help="replans inside replays instead")
    replays() if ap.parse_args().replays else main()
