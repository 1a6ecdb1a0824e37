"""Planner benchmark: saferoute vs skimage MCP_Geometric vs pyastar2d, side by side.

Every (map, pair, method) runs in a fresh subprocess so that its peak memory is its own:
``peak extra`` is the high-water mark of resident memory above what the process held once the
map (and, for saferoute+ALT, its landmark table) was loaded. Run::

    python benchmarks/planner.py [--sizes 4000,8000] [--helsinki-gsd 0.25] [--out FILE.md]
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
METHODS = ["mcp", "ours", "ours+alt", "pyastar2d"]


def _rss_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return 0


def _reset_peak() -> None:
    Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM (Linux >= 4.0)


def _load(map_name: str) -> tuple[np.ndarray, float]:
    from saferoute.classes import Weights

    if map_name.startswith("city"):
        from saferoute.synthetic import city_classes

        n = int(map_name[4:])
        return Weights().lut()[city_classes(n, n, seed=0)], 0.5
    from saferoute import mapbuild
    from saferoute.samples import sample_extract

    gsd = float(map_name.split("@")[1])
    cmap = mapbuild.build_from_file(sample_extract("helsinki"), gsd_m=gsd)
    return cmap.weight_array(), gsd


def pairs_for(shape: tuple[int, int]) -> dict[str, tuple[tuple[int, int], tuple[int, int]]]:
    H, W = shape
    return {
        "corner-to-corner": ((2, 2), (H - 3, W - 3)),
        "mid-range": ((H // 4, W // 3), (3 * H // 5, 2 * W // 3)),
    }


def worker(map_name: str, pair: str, method: str) -> dict[str, Any]:
    from saferoute.planner import Landmarks, path_cost, plan

    w, gsd = _load(map_name)
    start, goal = pairs_for(w.shape)[pair]
    plan(w[:64, :64], (0, 0), (63, 63), gsd)  # JIT warm-up, not timed
    if method == "ours+alt":
        Landmarks.build(w[:64, :64], gsd)
    out: dict[str, Any] = {}
    lm = None
    if method == "ours+alt":
        t, cpu = time.perf_counter(), time.process_time()
        lm = Landmarks.build(w, gsd)
        out["landmark_build_s"] = time.perf_counter() - t
        out["landmark_build_cpu_s"] = time.process_time() - cpu  # both threads' CPU time
        out["landmark_table_mb"] = lm.dist.nbytes / 2**20
    base = _rss_kb("VmRSS")
    _reset_peak()
    t, cpu = time.perf_counter(), time.process_time()
    if method == "mcp":
        from skimage.graph import MCP_Geometric

        mcp = MCP_Geometric(w)
        costs, _ = mcp.find_costs([start], [goal])
        path = np.array(mcp.traceback(goal))
        cost = float(costs[goal]) * gsd
        expanded = None
    elif method == "pyastar2d":
        import pyastar2d

        path = pyastar2d.astar_path(w.astype(np.float32), start, goal, allow_diagonal=True)
        cost = path_cost(w, path, gsd)  # its own cost definition differs; ours of its path
        expanded = None
    else:
        res = plan(w, start, goal, gsd, lm)
        path, cost, expanded = res.path, res.cost, res.expanded
    seconds = time.perf_counter() - t
    cpu_s = time.process_time() - cpu
    peak = _rss_kb("VmHWM")
    out.update(
        seconds=seconds,
        cpu_s=cpu_s,
        cost=cost,
        expanded=expanded,
        path_len=len(path),
        peak_extra_mb=(peak - base) / 1024,
        shape=list(w.shape),
    )
    return out


def run(map_name: str, pair: str, method: str) -> dict[str, Any]:
    cmd = [sys.executable, str(HERE), "--worker", map_name, pair, method]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        return {"error": done.stderr.strip().splitlines()[-1] if done.stderr else "failed"}
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--worker", nargs=3)
    ap.add_argument("--sizes", default="4000,8000")
    ap.add_argument("--helsinki-gsd", default="0.25")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(*args.worker)))
        return
    maps = [f"city{s}" for s in args.sizes.split(",") if s] + [
        f"helsinki@{g}" for g in args.helsinki_gsd.split(",") if g
    ]
    lines = [
        "| map | pair | method | time [s] | vs MCP | CPU [s] | vs MCP (CPU) | cost | expanded "
        "| peak extra [MB] | notes |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for map_name in maps:
        for pair in ("corner-to-corner", "mid-range"):
            rows = {m: run(map_name, pair, m) for m in METHODS}
            ref = rows["mcp"]
            for m, r in rows.items():
                if "error" in r:
                    lines.append(f"| {map_name} | {pair} | {m} | error: {r['error']} |||||||")
                    continue
                ratio = ref.get("seconds", float("nan")) / r["seconds"]
                # CPU time: the comparable number on a shared machine (wall time includes
                # waiting for a core)
                cpu_ratio = ref.get("cpu_s", float("nan")) / max(r["cpu_s"], 1e-9)
                same = (
                    abs(r["cost"] - ref["cost"]) <= 1e-9 * ref["cost"] if "cost" in ref else False
                )
                notes = []
                if m != "mcp":
                    notes.append(
                        "same cost"
                        if same
                        else f"cost {100 * (r['cost'] / ref['cost'] - 1):+.2f} %"
                    )
                if "landmark_build_s" in r:
                    notes.append(
                        f"landmarks: {r['landmark_build_s']:.1f} s "
                        f"({r['landmark_build_cpu_s']:.1f} s CPU) once per map, "
                        f"{r['landmark_table_mb']:.0f} MB"
                    )
                shape = "x".join(str(v) for v in r["shape"])
                lines.append(
                    f"| {map_name} ({shape}) | {pair} | {m} | {r['seconds']:.3f} | {ratio:.1f}x | "
                    f"{r['cpu_s']:.3f} | {cpu_ratio:.1f}x | "
                    f"{r['cost']:.1f} | {r['expanded'] if r['expanded'] is not None else '-'} | "
                    f"{r['peak_extra_mb']:.0f} | {'; '.join(notes)} |"
                )
            print("\n".join(lines[-len(rows) :]), flush=True)
    table = "\n".join(lines)
    print("\n" + table)
    if args.out:
        args.out.write_text(table + "\n")


if __name__ == "__main__":
    main()
