"""Risk against distance: the detour budget and the alternatives, measured.

1. ``--max-detour 10`` on random pairs 500-1400 m apart over both sample maps (0.5 m/px),
   with the map's landmark table as the service plans: each route's detour, the gap to the
   proved lower bound, the searches and the time it took. Beside it, on the same pairs, the
   Lagrangian bisection alone (no gap-closing search: the gap it leaves) and the peer way of
   bounding a detour, one search at a fixed length price (weighted sum, ``lam`` = the mean
   weight), which keeps some budgets and not others.
2. ``--alternatives 5`` on the demo pair against one route, end to end (planning,
   simplification, receipts), in the same process.

Run: ``python benchmarks/tradeoff.py [--pairs 30] [--areas helsinki,karhula]
[--no-alternatives]``.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from saferoute import mapbuild
from saferoute.classes import NEUTRAL, SAFE
from saferoute.cli import DEMO_GOAL, DEMO_START
from saferoute.geo import LatLon
from saferoute.mapfile import ClassMap
from saferoute.planner import Landmarks, path_cost, plan
from saferoute.route import plan_alternatives, plan_route
from saferoute.samples import sample_extract
from saferoute.tradeoff import path_length_m, within_length


def _pairs(cmap: ClassMap, n: int, seed: int) -> list[tuple[LatLon, LatLon]]:
    rng = np.random.default_rng(seed)
    g = cmap.grid
    ok = np.isin(cmap.classes, (SAFE, NEUTRAL))
    out: list[tuple[LatLon, LatLon]] = []
    while len(out) < n:
        a = rng.uniform([40, 40], [g.height - 40, g.width - 40])
        b = rng.uniform([40, 40], [g.height - 40, g.width - 40])
        if not 500 <= np.hypot(*(a - b)) * g.gsd_m <= 1400:
            continue
        if not (ok[int(a[0]), int(a[1])] and ok[int(b[0]), int(b[1])]):
            continue
        pa, pb = g.to_latlon(a[1], a[0]), g.to_latlon(b[1], b[0])
        out.append((LatLon(*pa), LatLon(*pb)))
    return out


def budget(n: int, areas: list[str], per_pair: bool = False) -> None:
    print(
        "| area | pairs | budget binds | detour max | gap p50 / p95 / max |"
        " Lagrangian alone: gap p50 / p95 / max | searches p50 | labels max |"
        " time p50 / max [s] | fixed price: over budget | fixed price: cost vs ours |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for area in areas:
        cmap = mapbuild.build_from_file(sample_extract(area), gsd_m=0.5)
        w = cmap.weight_array()
        lm = Landmarks.build(w, cmap.grid.gsd_m)  # valid for w + lam: every search uses it
        gaps, lagr, detours, searches, labels, times = [], [], [], [], [], []
        binds, over, ratio = 0, 0, []
        for a, b in _pairs(cmap, n, seed=1):
            t = time.perf_counter()
            r = plan_route(cmap, a, b, landmarks=lm, max_detour_pct=10.0)
            times.append(time.perf_counter() - t)
            sec = r.receipt.to_dict()["detour_budget"]
            gaps.append(sec["gap_pct"])
            searches.append(sec["searches"])
            labels.append(sec["labels"])
            detours.append(r.receipt.detour_pct)
            binds += sec["binding"]
            s, g = cmap.grid.pixel_of(a), cmap.grid.pixel_of(b)
            alone = within_length(w, s, g, cmap.grid.gsd_m, sec["length_limit_m"], lm, max_labels=0)
            lagr.append(alone.gap_pct)
            if per_pair:
                print(
                    f"  {area} pair {len(gaps) - 1}: gap {gaps[-1]:.3f} %, labels"
                    f" {labels[-1]:,}, time {times[-1]:.2f} s",
                    flush=True,
                )
            # the peer way: one search at a fixed length price
            lam = float(np.mean(w[np.isfinite(w)]))
            fixed = plan(w + lam, s, g, cmap.grid.gsd_m, lm)
            straight = r.receipt.straight.length_m
            over += path_length_m(fixed.path, cmap.grid.gsd_m) > 1.10 * straight
            ratio.append(path_cost(w, fixed.path, cmap.grid.gsd_m) / sec["path_cost"])
        print(
            f"| {area} | {n} | {binds} | {max(detours):.2f} % | {_dist(gaps)} | {_dist(lagr)} | "
            f"{int(np.median(searches))} | {max(labels):,} | "
            f"{np.median(times):.2f} / {max(times):.2f} | "
            f"{over} of {n} | {np.median(ratio):.2f}x median |"
        )


def _dist(v: list[float]) -> str:
    a = np.array(v)
    return f"{np.median(a):.3f} / {np.percentile(a, 95):.3f} / {a.max():.3f} %"


def alternatives() -> None:
    cmap = mapbuild.build_from_file(sample_extract("helsinki"), gsd_m=0.5)
    plan_route(cmap, DEMO_START, DEMO_GOAL)  # compile once
    t = time.perf_counter()
    one = plan_route(cmap, DEMO_START, DEMO_GOAL)
    t_one = time.perf_counter() - t
    t = time.perf_counter()
    five = plan_alternatives(cmap, DEMO_START, DEMO_GOAL, 5)
    t_five = time.perf_counter() - t
    print()
    print("| demo pair (Helsinki 0.5 m/px) | time [s] | vs one route | routes |")
    print("|---|---|---|---|")
    print(f"| one route | {t_one:.3f} | 1.0x | 1 |")
    print(f"| --alternatives 5 | {t_five:.3f} | {t_five / t_one:.2f}x | {len(five)} |")
    print()
    print("| rank | detour | risk cost | over danger |")
    print("|---|---|---|---|")
    for r in five:
        d = r.receipt.to_dict()
        print(
            f"| {d['alternative']['rank']} | {d['detour_pct']:+.1f} % | {d['route']['cost']:,.0f} |"
            f" {100 * d['route']['share']['danger']:.1f} % |"
        )
    # the first alternative is the least-risk route (costs summed in another order)
    assert math.isclose(
        one.receipt.optimal_path_cost, five[0].receipt.optimal_path_cost, rel_tol=1e-9
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=30)
    ap.add_argument("--areas", default="helsinki,karhula", help="sample areas, comma-separated")
    ap.add_argument("--no-alternatives", action="store_true", help="the detour budget only")
    ap.add_argument("--per-pair", action="store_true", help="a line per pair as it is done")
    args = ap.parse_args()
    budget(args.pairs, args.areas.split(","), args.per_pair)
    if not args.no_alternatives:
        alternatives()


if __name__ == "__main__":
    main()
