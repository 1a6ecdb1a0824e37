"""Zones on a tiled map: what the per-flight overlay costs, side by side in one process.

A synthetic 1 m/px city map (``saferoute.synthetic.city_classes``, ``--size`` px a side,
1024 px tiles) and 30 random round zones (22 PROHIBITED, 8 CONDITIONAL, 50-250 m radius);
one corner-to-corner route per mode planned with :func:`saferoute.cityroute.plan`, without
and with the zones, alternating, ``--repeat`` times (JIT warm-up excluded). Prints each
run's wall time, the route's cost, the pixels the search held and its stage times, and the
metro route's gap to the exact one under the zones. Take only the ratios: one run, one
machine.

Run::

    python benchmarks/tiledzones.py [--size 4096] [--repeat 2]
"""

from __future__ import annotations

import argparse
import time
from datetime import UTC, datetime

import numpy as np
import shapely

from saferoute import cityroute, tiles
from saferoute.classes import Weights
from saferoute.geo import BBox, Grid, LatLon
from saferoute.mapfile import ClassMap
from saferoute.synthetic import city_classes
from saferoute.zones import Zone, ZoneConstraint
from saferoute.zones.constraint import to_crs
from saferoute.zones.model import Volume


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=4096)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    n = args.size
    box = BBox(60.15, 24.90, 60.15 + n / 111_300, 24.90 + n / (111_300 * 0.4985))
    grid = Grid.for_bbox(box, 1.0)
    H, W = grid.shape
    cmap = ClassMap(city_classes(H, W, seed=7).astype(np.uint8), grid, Weights(), {})
    index, data = tiles.split(cmap, 1024)
    tmap = tiles.TiledMap(index, lambda sha, k: data[sha])
    rng = np.random.default_rng(1)
    found = []
    for i in range(30):
        r, c = rng.uniform(300, H - 300), rng.uniform(300, W - 300)
        x, y = grid.pixel_to_xy(np.array([c]), np.array([r]))
        shape = shapely.Point(float(x[0]), float(y[0])).buffer(float(rng.uniform(50, 250)))
        kind = "PROHIBITED" if i < 22 else "CONDITIONAL"
        volume = Volume(to_crs(shape, grid.crs, inverse=True), 0, 120)
        found.append(Zone(f"Z{i}", f"zone {i}", kind, (volume,)))
    rule = ZoneConstraint(tuple(found))
    ok = np.argwhere(np.isfinite(Weights().lut()[cmap.classes]))
    s, g = ok[np.argmin(ok.sum(1))], ok[np.argmax(ok.sum(1))]
    start = LatLon(*grid.to_latlon(float(s[1]), float(s[0])))
    goal = LatLon(*grid.to_latlon(float(g[1]), float(g[0])))
    departure = datetime(2026, 6, 1, 9, tzinfo=UTC)
    cityroute.plan(tmap, start, goal, 50, 10, departure=departure, zones=rule)  # JIT warm-up
    costs = {}
    for mode in ("exact", "metro"):
        for _ in range(args.repeat):
            for name, zones in (("no zones", None), ("zones", rule)):
                t = time.perf_counter()
                done = cityroute.plan(
                    tmap, start, goal, 50, 10, mode, departure=departure, zones=zones
                )
                wall = time.perf_counter() - t
                costs[mode, name] = done.route.cost
                stages = {k: round(v, 2) for k, v in done.route.seconds.items()}
                print(
                    f"{mode:5} {name:8} {wall:5.2f} s  cost {done.route.cost:9.0f}  "
                    f"held {done.route.loaded_px / 1e6:5.1f} Mpx  {stages}"
                )
    gap = 100 * (costs["metro", "zones"] / costs["exact", "zones"] - 1)
    print(f"metro gap to exact under the zones: {gap:.2f} %")
    gap = 100 * (costs["metro", "no zones"] / costs["exact", "no zones"] - 1)
    print(f"metro gap to exact without zones: {gap:.2f} %")


if __name__ == "__main__":
    main()
