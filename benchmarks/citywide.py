"""City-wide benchmark: 10 km routes on a 100 Mpx tiled map, metro mode on 400 Mpx.

Synthetic city maps (``saferoute.synthetic.city_classes``) at 1 m/px, stored as tiled maps.
Every (map, pair, method) runs in a fresh subprocess, so its peak resident memory (``VmHWM``,
the whole process: interpreter, tiles read, search) and its time (opening the tiled map to
the route, JIT warm-up excluded) are its own. Methods:

- ``exact``: saferoute's exact mode, no precomputed data (the coarse grid is computed first);
- ``exact+pre``: exact with the map's precomputed data (coarse grid + corner landmarks);
- ``metro`` / ``metro+pre``: the hierarchical mode (not exact), gap measured against exact;
- ``mcp``: skimage ``MCP_Geometric`` on the whole map's weights (the peer; same cost model).

Run::

    python benchmarks/citywide.py [--size 10000] [--metro-size 20000] [--dir out/bench-city]
        [--no-mcp] [--fresh] [--out FILE.md]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve()


def _hwm_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def pairs_for(n: int) -> dict[str, tuple[tuple[int, int], tuple[int, int]]]:
    """Pairs about 10 km apart on an ``n x n`` map at 1 m/px (``n`` >= 10000)."""
    d = round(n * 0.7071 * 0.9998)  # a diagonal of 0.7 n: 10 km at n = 10000
    o = (n - d) // 2
    return {
        "diagonal": ((o, o), (o + d, o + d)),
        "anti-diagonal": ((o, o + d), (o + d, o)),
        "across": ((n // 2, 0), (n // 2, n - 1)),
    }


def build(n: int, root: Path) -> Path:
    """The ``n x n`` synthetic city as a tiled map in ``root`` (kept between runs)."""
    from saferoute import tiles
    from saferoute.geo import Grid
    from saferoute.mapfile import ClassMap
    from saferoute.synthetic import city_classes

    out = root / f"city{n}"
    if tiles.is_tiled(out):
        return out
    classes = city_classes(n, n, seed=7)
    grid = Grid('LOCAL_CS["synthetic city, 1 m/px"]', 0.0, float(n), 1.0, n, n)
    tiles.save(ClassMap(classes, grid, meta={"synthetic": {"seed": 7}}), out)
    return out


def worker(method: str, map_dir: str, pre_dir: str, pair: str) -> dict[str, Any]:
    from saferoute import citywide, tiles

    tiny = Path(map_dir).parent / "warmup"
    if not tiles.is_tiled(tiny):  # JIT warm-up (numba caches on disk too), not timed
        from saferoute.geo import Grid
        from saferoute.mapfile import ClassMap

        grid = Grid('LOCAL_CS["w"]', 0.0, 64.0, 1.0, 64, 64)
        tiles.save(ClassMap(np.full((64, 64), 2, np.uint8), grid), tiny, 32)
    warm = tiles.open_dir(tiny)
    citywide.plan_city(warm, (0, 0), (63, 63), "exact", cell_px=16, margin_cells=1)
    t, cpu = time.perf_counter(), time.process_time()
    if method == "precompute":
        tmap = tiles.open_dir(map_dir)
        citywide.precompute(tmap, pre_dir, landmarks=pair == "landmarks")
        return {
            "seconds": time.perf_counter() - t,
            "cpu_s": time.process_time() - cpu,
            "peak_mb": _hwm_mb(),
        }
    tmap = tiles.open_dir(map_dir)
    n = tmap.shape[0]
    start, goal = pairs_for(n)[pair]
    if method == "mcp":
        from skimage.graph import MCP_Geometric

        w = tmap.weights.lut()[tmap.window(0, n, 0, n)]
        mcp = MCP_Geometric(w)
        costs, _ = mcp.find_costs([start], [goal])
        cost = float(costs[goal]) * tmap.grid.gsd_m
        return {
            "seconds": time.perf_counter() - t,
            "cpu_s": time.process_time() - cpu,
            "peak_mb": _hwm_mb(),
            "cost": cost,
        }
    mode, _, with_pre = method.partition("+")
    pre = citywide.load_precomputed(tmap, pre_dir) if with_pre else None
    r = citywide.plan_city(tmap, start, goal, mode, pre=pre)  # type: ignore[arg-type]
    return {
        "seconds": time.perf_counter() - t,
        "cpu_s": time.process_time() - cpu,
        "peak_mb": _hwm_mb(),
        "cost": r.cost,
        "expanded": r.expanded,
        "loaded_px": r.loaded_px,
        "stages": r.seconds,
        "length_px": len(r.path),
    }


def run(*argv: str) -> dict[str, Any]:
    cmd = [sys.executable, str(HERE), "--worker", *argv]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        return {"error": (done.stderr.strip().splitlines() or ["failed"])[-1]}
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--worker", nargs=4)
    ap.add_argument("--size", type=int, default=10000)
    ap.add_argument("--metro-size", type=int, default=20000)
    ap.add_argument("--dir", type=Path, default=Path("out/bench-city"))
    ap.add_argument("--no-mcp", action="store_true")
    ap.add_argument("--fresh", action="store_true", help="precompute again (else kept)")
    ap.add_argument("--pairs", default="diagonal,anti-diagonal,across")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(*args.worker)))
        return
    args.dir.mkdir(parents=True, exist_ok=True)
    lines = [
        "| map | pair | method | wall [s] | CPU [s] | vs MCP (CPU) | peak RSS [MB] | cost |"
        " gap to exact | pixels held | expanded |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def row(name: str, pair: str, method: str, r: dict[str, Any], ref: dict[str, Any]) -> None:
        if "error" in r:
            lines.append(f"| {name} | {pair} | {method} | error: {r['error']} ||||||||")
        else:
            vs = f"{ref['cpu_s'] / r['cpu_s']:.1f}x" if "cpu_s" in ref else "-"
            gap = "-"
            if "cost" in r and "cost" in ref and method != "exact":
                gap = f"{100 * (r['cost'] - ref['cost']) / ref['cost']:+.3f} %"
            cost = f"{r['cost']:.1f}" if "cost" in r else "-"
            lines.append(
                f"| {name} | {pair} | {method} | {r['seconds']:.2f} | {r['cpu_s']:.2f} | {vs} |"
                f" {r['peak_mb']:.0f} |"
                f" {cost} | {gap} | {r.get('loaded_px', '-')} | {r.get('expanded', '-')} |"
            )
        print(lines[-1], flush=True)

    for n, methods in (
        (args.size, ["exact", "exact+pre", "metro", "metro+pre"]),
        (args.metro_size, ["metro", "metro+pre"]),
    ):
        t = time.perf_counter()
        map_dir = build(n, args.dir)
        name = f"city {n}x{n} ({n * n / 1e6:.0f} Mpx)"
        print(f"{name}: tiled map ready in {time.perf_counter() - t:.1f} s", flush=True)
        pre_dir = args.dir / f"city{n}-pre"
        what = "landmarks" if "exact+pre" in methods else "coarse"
        if args.fresh or not (pre_dir / "precomputed.json").is_file():
            pre = run("precompute", str(map_dir), str(pre_dir), what)
            row(name, "-", f"precompute ({what})", pre, {})
        for pair in args.pairs.split(","):
            res = {m: run(m, str(map_dir), str(pre_dir), pair) for m in methods}
            exact = res.get("exact", {})
            peer = {}
            if n == args.size and not args.no_mcp and pair == args.pairs.split(",")[0]:
                peer = run("mcp", str(map_dir), str(pre_dir), pair)
                row(name, pair, "mcp (skimage)", peer, {})
            for m, r in res.items():
                ref = {"cpu_s": peer["cpu_s"]} if "cpu_s" in peer else {}
                if "cost" in exact:
                    ref["cost"] = exact["cost"]
                row(name, pair, m, r, ref)
            if "cost" in peer and "cost" in exact:
                same = abs(peer["cost"] - exact["cost"]) <= 1e-9 * exact["cost"]
                print(f"  exact vs MCP cost: {'same' if same else 'DIFFERENT'}", flush=True)
    table = "\n".join(lines)
    print("\n" + table)
    if args.out:
        args.out.write_text(table + "\n")


if __name__ == "__main__":
    main()
