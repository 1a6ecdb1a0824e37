"""Planner benchmark: saferoute vs skimage MCP_Geometric vs pyastar2d, side by side.

Every (map, pair, method) runs in a fresh subprocess so that its peak memory is its own:
``peak extra`` is the high-water mark of resident memory above what the process held once the
map (and, for saferoute+ALT, its landmark table) was loaded. Run::

    python benchmarks/planner.py [--sizes 4000,8000] [--helsinki-gsd 0.25] [--out FILE.md]
        [--methods ours,ours one way,ours+alt,pyastar2d]

``ours`` is ``plan`` as shipped (from both ends at once on maps from 1 Mpx), ``ours one way``
the same search from the start alone.

``--oneshot`` measures the whole command instead, side by side in one run: ``saferoute plan``
on a Helsinki map file, corner to corner (a process from start to exit: imports, loading the
map and its layers, the flight's rules, the search, the receipt, the files), against a process
that loads the same file's class raster (rasterio, the map's weights) and runs skimage's
``MCP_Geometric`` with its traceback; alternating, ``--repeat`` times::

    python benchmarks/planner.py --oneshot [--helsinki-gsd 0.25] [--repeat 3] [--map-dir DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve()
METHODS = ["mcp", "ours", "ours one way", "ours+alt", "pyastar2d"]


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
        if method == "ours one way":  # the search from the start alone, for comparison
            from saferoute import planner

            planner.BOTH_WAYS_NODES = w.size + 1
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


ONESHOT_DEPARTURE = "2026-06-01T08:30:00Z"


def peer_oneshot(map_path: str, r0: str, c0: str, r1: str, c1: str) -> dict[str, Any]:
    """The peer of ``saferoute plan``: the map file's classes, their weights, MCP_Geometric."""
    import rasterio
    from skimage.graph import MCP_Geometric

    from saferoute.classes import Weights

    with rasterio.open(map_path) as src:
        classes = src.read(1)
        weights = Weights.from_dict(json.loads(src.tags()["SAFEROUTE_WEIGHTS"]))
        gsd = float(src.transform.a)
    w = weights.lut()[classes]
    start, goal = (int(r0), int(c0)), (int(r1), int(c1))
    mcp = MCP_Geometric(w)
    costs, _ = mcp.find_costs([start], [goal])
    path = np.array(mcp.traceback(goal))
    return {"cost": float(costs[goal]) * gsd, "path_len": len(path)}


def _installed_env(folder: Path) -> dict[str, str]:
    """The environment of the timed processes: Python's bytecode cached (under ``folder``, never
    beside another checkout's sources), as an installed package has it. Without it (e.g.
    PYTHONDONTWRITEBYTECODE set) each run compiles saferoute's modules again: ~0.5 s of CPU."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(folder / "pycache")
    return env


def _timed(cmd: list[str], env: dict[str, str] | None = None) -> tuple[str, dict[str, float]]:
    """Run ``cmd``: its stdout, wall time, CPU time (user + sys, all threads), peak RSS."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        t = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, text=True, env=env)
        timer = threading.Timer(3600.0, proc.kill)  # bounded: an hour at most
        timer.start()
        try:
            _, status, ru = os.wait4(proc.pid, 0)  # this child's own resource usage
        finally:
            timer.cancel()
        wall = time.perf_counter() - t
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        if proc.returncode != 0:
            raise SystemExit(f"{cmd[2:4]} failed: {err.read()[-2000:]}")
        m = {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime, "rss_mb": ru.ru_maxrss / 1024}
        return out.read(), m


def oneshot(  # noqa: PLR0915
    gsd: float, repeat: int, map_dir: Path | None, outs: list[str], before: str | None = None
) -> list[str]:
    """``saferoute plan`` end to end vs load + MCP_Geometric, alternating; the table's lines.

    ``before``: another interpreter (an older checkout's) whose ``saferoute plan`` runs too,
    whose optimal cost must equal ours (the rest of the receipt too, unless the two found
    different paths of that cost)."""
    from saferoute import mapfile
    from saferoute.samples import sample_extract

    folder = map_dir or Path(tempfile.gettempdir()) / "saferoute-bench"
    folder.mkdir(parents=True, exist_ok=True)
    map_path = folder / f"helsinki-{gsd:g}-layers.tif"
    if not map_path.exists():  # by `saferoute map`: obstacles and population layers
        print(f"building {map_path} ...", file=sys.stderr, flush=True)
        build = [sys.executable, "-m", "saferoute.cli", "map", "--osm"]
        build += [str(sample_extract("helsinki")), "--gsd", f"{gsd:g}", "--out", str(map_path)]
        # in a process of its own: a child's peak RSS starts at its parent's (fork)
        subprocess.run(build, check=True, timeout=3600, capture_output=True)
    cmap = mapfile.load(map_path)
    H, W = cmap.grid.shape
    (r0, c0), (r1, c1) = pairs_for((H, W))["corner-to-corner"]
    ends = []
    for r, c in ((r0, c0), (r1, c1)):
        lat, lon = cmap.grid.to_latlon(float(c), float(r))
        ends.append(f"{float(lat):.8f},{float(lon):.8f}")
    del cmap
    ours = [sys.executable, "-m", "saferoute.cli", "plan", "--map", str(map_path)]
    ours += ["--start", ends[0], "--goal", ends[1], "--departure", ONESHOT_DEPARTURE]
    for ext in outs:
        ours += ["--out", str(folder / f"route{ext}")]
    cmds = {"saferoute plan": ours}
    if before is not None:
        cmds["saferoute plan (before)"] = [before, *ours[1:]]
    peer = [sys.executable, str(HERE), "--worker-peer", str(map_path)]
    peer += [str(v) for v in (r0, c0, r1, c1)]
    lines = [
        f"helsinki@{gsd:g} ({H}x{W}), corner to corner, outputs {' '.join(outs)}",
        "| run | method | wall [s] | CPU [s] | peak RSS [MB] | cost | vs load+MCP (wall) | (CPU) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    cmds["load + MCP"] = peer
    env = _installed_env(folder)
    # warm-up, not timed: numba's cache, Python's bytecode, the page cache
    for cmd in cmds.values():
        subprocess.run(cmd, capture_output=True, check=True, timeout=3600, env=env)
    ratios: list[tuple[float, float]] = []
    for i in range(repeat):
        got: dict[str, dict[str, Any]] = {}
        receipts = []
        for name, cmd in cmds.items():
            stdout, m = _timed(cmd, env)
            if name.startswith("saferoute plan"):  # the receipt (JSON over several lines)
                receipt = json.loads(stdout)
                m["cost"] = receipt["optimal_path_cost"]
                receipt.pop("planning_time_s")
                receipt.pop("expanded_nodes")  # one way or both: other counts, same optimum
                receipts.append(receipt)
            else:
                m["cost"] = json.loads(stdout.strip().splitlines()[-1])["cost"]
            got[name] = m
        if any(r["optimal_path_cost"] != receipts[0]["optimal_path_cost"] for r in receipts):
            raise SystemExit("the optimal costs of before and now differ")
        if any(r != receipts[0] for r in receipts):  # another path of the same cost (ties)
            print("receipts differ beyond the optimal cost (another optimal path)", flush=True)
        ref = got["load + MCP"]
        ratios.append(
            (
                ref["wall_s"] / got["saferoute plan"]["wall_s"],
                ref["cpu_s"] / got["saferoute plan"]["cpu_s"],
            )
        )
        for name, m in got.items():
            lines.append(
                f"| {i + 1} | {name} | {m['wall_s']:.2f} | {m['cpu_s']:.2f} | "
                f"{m['rss_mb']:.0f} | {m['cost']:.1f} | {ref['wall_s'] / m['wall_s']:.2f}x | "
                f"{ref['cpu_s'] / m['cpu_s']:.2f}x |"
            )
        print("\n".join(lines[-len(got) :]), flush=True)
    wall = statistics.median(r[0] for r in ratios)
    cpu = statistics.median(r[1] for r in ratios)
    lines.append(
        f"\nmedian ratio: {wall:.2f}x wall, {cpu:.2f}x CPU (load average {_load_average()})"
    )
    return lines


def _load_average() -> str:
    return " ".join(f"{v:.1f}" for v in os.getloadavg())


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
    ap.add_argument("--oneshot", action="store_true", help="saferoute plan end to end vs MCP")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--map-dir", type=Path, help="--oneshot: where the map file is built/kept")
    ap.add_argument(
        "--outputs", default=".plan", help="--oneshot: the plan's files, e.g. .plan,.kml,.png"
    )
    ap.add_argument(
        "--before", help="--oneshot: also run this interpreter's saferoute plan (e.g. main's)"
    )
    ap.add_argument("--worker-peer", nargs=5)
    ap.add_argument("--methods", default=",".join(METHODS), help=f"some of {METHODS}")
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(*args.worker)))
        return
    if args.worker_peer:
        print(json.dumps(peer_oneshot(*args.worker_peer)))
        return
    if args.oneshot:
        outs = [e for e in args.outputs.split(",") if e]
        lines = oneshot(float(args.helsinki_gsd), args.repeat, args.map_dir, outs, args.before)
        print("\n" + "\n".join(lines))
        if args.out:
            args.out.write_text("\n".join(lines) + "\n")
        return
    methods = [m for m in args.methods.split(",") if m and m != "mcp"]
    if unknown := set(methods) - set(METHODS):
        raise SystemExit(f"unknown --methods {sorted(unknown)}; known: {METHODS}")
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
            rows = {m: run(map_name, pair, m) for m in ["mcp", *methods]}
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
