"""The paper's experiment: 9 start/goal pairs x speeds x three strategies (its safety metric).

Pairs come from a CSV (``start_lat,start_lon,goal_lat,goal_lon``) or are chosen by this rule,
so that they cross busy roads:

1. traffic density: object-ticks of the timeline counted in 10 m cells;
2. 600 candidate pairs drawn with a fixed seed: both ends on safe or neutral ground at least
   60 m inside the map, 500-1400 m apart;
3. each candidate's score is the density summed along its straight line (every 5 m);
4. the best-scoring candidates are taken in turn, skipping one whose start or goal lies
   within 150 m of an end already taken, until 9 are chosen.

Flights run in 2 processes (forked, sharing the map, its landmarks and the timeline).
"""

from __future__ import annotations

import csv
import json
import multiprocessing as mp
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from saferoute.classes import NEUTRAL, SAFE
from saferoute.errors import DataError, InputError
from saferoute.geo import LatLon
from saferoute.mapfile import ClassMap
from saferoute.planner import Landmarks
from saferoute.replay import STRATEGIES, ReplayConfig, dynamic_route, run_replay
from saferoute.route import plan_route
from saferoute.tracks import Timeline

Pair = tuple[LatLon, LatLon]
Progress = Callable[[float, str], None]


def read_pairs(path: Path) -> list[Pair]:
    """Pairs from a CSV with a header ``start_lat,start_lon,goal_lat,goal_lon``."""
    want = ["start_lat", "start_lon", "goal_lat", "goal_lon"]
    pairs: list[Pair] = []
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = csv.DictReader(f)
            if rows.fieldnames is None or not set(want) <= set(rows.fieldnames):
                raise DataError(f"{path}: the header must have {','.join(want)}")
            for i, row in enumerate(rows, start=2):
                try:
                    v = [float(row[k]) for k in want]
                    pairs.append((LatLon(v[0], v[1]), LatLon(v[2], v[3])))
                except (ValueError, TypeError) as exc:
                    raise DataError(f"{path}: line {i}: {exc}") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read pairs: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise DataError(f"{path}: cannot read pairs: not UTF-8 text") from None
    if not pairs:
        raise DataError(f"{path}: no pairs")
    return pairs


def choose_pairs(cmap: ClassMap, timeline: Timeline, n: int = 9, seed: int = 0) -> list[Pair]:
    """``n`` pairs across busy roads, by the rule in this module's docstring."""
    grid = cmap.grid
    cell = 10.0
    nx, ny = (
        int(np.ceil(grid.width * grid.gsd_m / cell)),
        int(np.ceil(grid.height * grid.gsd_m / cell)),
    )
    cols = timeline._cols  # noqa: SLF001 -- all object-ticks at once
    cx = ((cols["x"] - grid.x0) / cell).astype(int)
    cy = ((grid.y0 - cols["y"]) / cell).astype(int)
    ok = (cx >= 0) & (cx < nx) & (cy >= 0) & (cy < ny)
    density = np.zeros((ny, nx))
    np.add.at(density, (cy[ok], cx[ok]), 1.0)
    rng = np.random.default_rng(seed)
    margin = int(60 / grid.gsd_m)
    H, W = grid.shape
    groundable = np.isin(cmap.classes, (SAFE, NEUTRAL))
    cands: list[tuple[float, npt.NDArray[np.float64], npt.NDArray[np.float64]]] = []
    tries = 0
    while len(cands) < 600 and tries < 200_000:
        tries += 1
        a = rng.uniform([margin, margin], [H - margin, W - margin])
        b = rng.uniform([margin, margin], [H - margin, W - margin])
        length_m = float(np.hypot(*(a - b))) * grid.gsd_m
        if not 500 <= length_m <= 1400:
            continue
        if not (groundable[int(a[0]), int(a[1])] and groundable[int(b[0]), int(b[1])]):
            continue
        k = max(2, int(length_m / 5))
        pts = a + (b - a) * np.linspace(0, 1, k)[:, None]
        score = float(
            density[
                (pts[:, 0] * grid.gsd_m / cell).astype(int),
                (pts[:, 1] * grid.gsd_m / cell).astype(int),
            ].sum()
        )
        cands.append((score, a, b))
    cands.sort(key=lambda c: -c[0])
    chosen: list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]] = []
    sep = 150 / grid.gsd_m
    for _, a, b in cands:
        ends = [e for pair in chosen for e in pair]
        if all(np.hypot(*(a - e)) >= sep and np.hypot(*(b - e)) >= sep for e in ends):
            chosen.append((a, b))
        if len(chosen) == n:
            break
    if len(chosen) < n:
        raise InputError(f"could only choose {len(chosen)} of {n} pairs on this map; give --pairs")
    out: list[Pair] = []
    for a, b in chosen:
        la, lo = grid.to_latlon(a[1], a[0])
        lb, lob = grid.to_latlon(b[1], b[0])
        out.append((LatLon(round(la, 7), round(lo, 7)), LatLon(round(lb, 7), round(lob, 7))))
    return out


BUDGETED = "dynamic+budget"
"""The dynamic strategy flown within the detour budget (``--max-detour``)."""


@dataclass(frozen=True)
class _Job:
    pair: int
    speed: float
    strategy: str


_SHARED: dict[str, Any] = {}
_ROUTES = {"dynamic": "dynamic_routes", BUDGETED: "budget_routes"}
"""Which planned routes a strategy flies from (the others: the static ones)."""


def _fly(job: _Job) -> dict[str, Any]:
    s = _SHARED
    start, goal = s["pairs"][job.pair]
    budgeted = job.strategy == BUDGETED
    cfg = replace(
        s["config"],
        speed_mps=job.speed,
        max_detour_pct=s["max_detour_pct"] if budgeted else None,
    )
    report = run_replay(
        s["cmap"],
        s["timeline"],
        start,
        goal,
        "dynamic" if budgeted else job.strategy,
        cfg,
        landmarks=s["landmarks"],
        route=s[_ROUTES.get(job.strategy, "routes")][job.pair],
    )
    report["strategy"] = job.strategy
    report["pair"] = job.pair
    return report


def run_experiment(
    cmap: ClassMap,
    timeline: Timeline,
    pairs: Sequence[Pair],
    speeds: Sequence[float] = (5.0, 8.0, 11.0),
    config: ReplayConfig | None = None,
    landmarks: Landmarks | None = None,
    processes: int = 2,
    progress: Progress | None = None,
    max_detour_pct: float | None = None,
) -> dict[str, Any]:
    """Fly every pair x speed x strategy; the results with per-strategy totals.

    With ``max_detour_pct``, a fourth strategy :data:`BUDGETED` flies the dynamic strategy
    within that detour budget (its static route planned within it too).
    """
    t0 = time.perf_counter()
    cfg = config or ReplayConfig()
    if landmarks is None:
        landmarks = Landmarks.build(cmap.weight_array(), cmap.grid.gsd_m)
    # the static route of a pair does not depend on the speed: plan it once
    routes = [plan_route(cmap, a, b, cfg.altitude_m, cfg.speed_mps, landmarks) for a, b in pairs]
    # the dynamic strategy's own start where the static route is over its default budget
    dynamic_routes = [dynamic_route(cmap, r, cfg, landmarks)[0] for r in routes]
    strategies: tuple[str, ...] = STRATEGIES
    budget_routes = []
    if max_detour_pct is not None:
        strategies = (*STRATEGIES, BUDGETED)
        budget_routes = [
            plan_route(
                cmap, a, b, cfg.altitude_m, cfg.speed_mps, landmarks, max_detour_pct=max_detour_pct
            )
            for a, b in pairs
        ]
    _SHARED.update(
        cmap=cmap,
        timeline=timeline,
        pairs=list(pairs),
        config=cfg,
        landmarks=landmarks,
        routes=routes,
        dynamic_routes=dynamic_routes,
        budget_routes=budget_routes,
        max_detour_pct=max_detour_pct,
    )
    jobs = [_Job(p, float(v), s) for p in range(len(pairs)) for v in speeds for s in strategies]
    flights: list[dict[str, Any]] = []
    if processes > 1:
        with mp.get_context("fork").Pool(processes) as pool:
            for i, rep in enumerate(pool.imap(_fly, jobs)):
                flights.append(rep)
                if progress:
                    progress((i + 1) / len(jobs), "flights")
    else:
        for i, job in enumerate(jobs):
            flights.append(_fly(job))
            if progress:
                progress((i + 1) / len(jobs), "flights")
    _SHARED.clear()
    return {
        "pairs": [{"start": [a.lat, a.lon], "goal": [b.lat, b.lon]} for a, b in pairs],
        "speeds_mps": list(speeds),
        "fps": cfg.fps,
        "max_detour_pct": max_detour_pct,
        "totals": totals(flights),
        "pairs_check": pair_checks(flights),
        "flights": flights,
        "seconds": round(time.perf_counter() - t0, 1),
    }


def totals(flights: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for s in (*STRATEGIES, BUDGETED):
        fl = [f for f in flights if f["strategy"] == s]
        if not fl:
            continue
        straight = sum(f["straight_length_m"] for f in fl)
        flown = sum(f["path_length_m"] for f in fl)
        times = [t for f in fl for t in f["replan_times_ms"]]
        out[s] = {
            "objects_seen": sum(f["objects_seen"] for f in fl),
            "cg": round(sum(f["cg"] for f in fl), 9),
            "histogram_0_10m": [sum(f["histogram_0_10m"][i] for f in fl) for i in range(10)],
            "min_distance_m": min(
                (f["min_distance_m"] for f in fl if f["min_distance_m"] is not None), default=None
            ),
            "time_within_5m_s": round(sum(f["time_within_5m_s"] for f in fl), 1),
            "path_length_m": round(flown, 1),
            "detour_pct": round(100 * (flown - straight) / straight, 2) if straight else 0.0,
            "flight_time_s": round(sum(f["flight_time_s"] for f in fl), 1),
            "replans": sum(f["replans"] for f in fl),
            "replan_detour_m": round(sum(sum(f.get("replan_detours_m", [])) for f in fl), 1),
            "replan_time_median_ms": round(float(np.median(times)), 2) if times else None,
            "replan_time_p95_ms": round(float(np.percentile(times, 95)), 2) if times else None,
        }
    return out


def pair_checks(flights: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per flight (pair x speed), the dynamic detour against the static one's and 20 %.

    ``worst_excess_points``: the largest ``dynamic - static`` detour in percentage points;
    ``worst_dynamic_pct``: the largest dynamic detour. Budgeted flights likewise.
    """
    by: dict[tuple[int, float], dict[str, float]] = {}
    for f in flights:
        by.setdefault((f["pair"], f["settings"]["speed_mps"]), {})[f["strategy"]] = f["detour_pct"]
    out: dict[str, Any] = {}
    for s in ("dynamic", BUDGETED):
        rows = [(d[s], d["static"]) for d in by.values() if s in d and "static" in d]
        if rows:
            out[s] = {
                "worst_excess_points": round(max(a - b for a, b in rows), 2),
                "worst_detour_pct": round(max(a for a, _ in rows), 2),
                "flights_over_static_plus_5": sum(a > b + 5 for a, b in rows),
                "flights_over_20_pct": sum(a > 20 for a, _ in rows),
                "flights": len(rows),
            }
    return out


def _ratio(a: float, b: float) -> str:
    if b <= 0:
        return "inf"
    r = a / b
    return f"{r:,.0f}x" if r >= 100 else f"{r:.3g}x"


def table_markdown(results: dict[str, Any], title: str) -> str:
    """The paper's layout: objects seen and C_g per strategy, plus what they cost."""
    t = results["totals"]
    cols = [s for s in (*STRATEGIES, BUDGETED) if s in t]
    lines = [f"| {title} | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    lines.append("| objects seen | " + " | ".join(f"{t[s]['objects_seen']:,}" for s in cols) + " |")
    lines.append("| C_g | " + " | ".join(f"{t[s]['cg']:.3g}" for s in cols) + " |")
    lines.append(
        "| time with an object < 5 m [s] | "
        + " | ".join(f"{t[s]['time_within_5m_s']:.1f}" for s in cols)
        + " |"
    )
    lines.append(
        "| detour vs straight | " + " | ".join(f"{t[s]['detour_pct']:+.1f} %" for s in cols) + " |"
    )
    if "straight" in t and t["straight"]["cg"] > 0:
        ratios = [_ratio(t["straight"]["cg"], t[s]["cg"]) for s in cols]
        lines.append("| C_g straight / strategy | " + " | ".join(ratios) + " |")
    return "\n".join(lines) + "\n"


def write_outputs(results: dict[str, Any], cmap: ClassMap, out: Path, title: str) -> list[Path]:
    """``results.json``, ``table.md``, ``objects_vs_distance.png``, ``paths.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from saferoute.export.preview import map_image

    out.mkdir(parents=True, exist_ok=True)
    paths = [
        out / "results.json",
        out / "table.md",
        out / "objects_vs_distance.png",
        out / "paths.png",
    ]
    paths[0].write_text(json.dumps(results, indent=1) + "\n")
    paths[1].write_text(table_markdown(results, title))
    colours = {
        "straight": "#222222",
        "static": "#1f5fff",
        "dynamic": "#e08a00",
        BUDGETED: "#9b30d9",
    }

    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    for s, tot in results["totals"].items():
        ax.plot(np.arange(10) + 0.5, tot["histogram_0_10m"], marker="o", label=s, color=colours[s])
    ax.set_xlabel("distance UAV - object [m]")
    ax.set_ylabel("objects seen (object-frames)")
    ax.set_title(f"{title}: objects by distance, all flights")
    ax.set_xticks(range(11))
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(paths[2])
    plt.close(fig)

    img, sx, sy = map_image(cmap.classes)
    fig, ax = plt.subplots(figsize=(7, 7 * img.shape[0] / img.shape[1]), dpi=130)
    ax.imshow(img)
    speed = results["speeds_mps"][len(results["speeds_mps"]) // 2]
    for f in results["flights"]:
        if f["settings"]["speed_mps"] != speed:
            continue
        lat = np.array([p[0] for p in f["path"]])
        lon = np.array([p[1] for p in f["path"]])
        c, r = cmap.grid.to_pixel(lat, lon)
        ax.plot(
            (c + 0.5) * sx - 0.5,
            (r + 0.5) * sy - 0.5,
            color=colours[f["strategy"]],
            lw=1.2,
            ls="--" if f["strategy"] == "straight" else "-",
            label=f["strategy"] if f["pair"] == 0 else None,
        )
    ax.set_axis_off()
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(f"{title}: paths flown at {speed:g} m/s")
    fig.tight_layout()
    fig.savefig(paths[3])
    plt.close(fig)
    return paths
