"""Risk against distance: the detour budget, the alternatives, the proportionate replanner."""

from __future__ import annotations

import heapq
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from saferoute import bidirectional, cli
from saferoute.classes import NEUTRAL
from saferoute.dynamic import DynamicParams, Engagement, predicted_approach, threats
from saferoute.errors import InputError, NoRouteError
from saferoute.geo import BBox, Grid, LatLon
from saferoute.mapfile import ClassMap, save
from saferoute.planner import path_cost, plan
from saferoute.replay import ReplayConfig, run_replay
from saferoute.route import plan_alternatives, plan_route
from saferoute.synthetic import city_classes
from saferoute.tracks import Tracks
from saferoute.tradeoff import PricedSearch, path_length_m, supported_front, within_length

SQ2 = math.sqrt(2.0)


def brute_budgeted(w: np.ndarray, s: tuple[int, int], g: tuple[int, int], limit: float) -> float:
    """The least cost of a path with length <= limit, exactly: Dijkstra over (pixel, straight
    steps, diagonal steps) states (gsd 1)."""
    H, W = w.shape
    moves = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)]
    best: dict[tuple[int, int, int, int], float] = {(s[0], s[1], 0, 0): 0.0}
    heap = [(0.0, s[0], s[1], 0, 0)]
    while heap:
        c, r, col, a, b = heapq.heappop(heap)
        if (r, col) == g:
            return c
        if c > best.get((r, col, a, b), math.inf):
            continue
        for dr, dc in moves:
            nr, nc = r + dr, col + dc
            if not (0 <= nr < H and 0 <= nc < W) or not np.isfinite(w[nr, nc]):
                continue
            diag = dr != 0 and dc != 0
            na, nb = a + (not diag), b + diag
            if na + SQ2 * nb > limit + 1e-9:
                continue
            step = (SQ2 if diag else 1.0) * 0.5 * (w[r, col] + w[nr, nc])
            key = (nr, nc, na, nb)
            if c + step < best.get(key, math.inf):
                best[key] = c + step
                heapq.heappush(heap, (c + step, nr, nc, na, nb))
    return math.inf


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), slack=st.floats(1.0, 1.35))
def test_budgeted_path_keeps_the_budget_and_the_bound_brackets_the_optimum(
    seed: int, slack: float
) -> None:
    rng = np.random.default_rng(seed)
    w = rng.choice([5.0, 20.0, 100.0, np.inf], size=(7, 8), p=[0.3, 0.3, 0.3, 0.1])
    s, g = (0, 0), (6, 7)
    w[s] = w[g] = 5.0
    try:
        shortest = path_length_m(plan(w + 1e6, s, g, 1.0).path, 1.0)
    except NoRouteError:
        return  # walled off
    limit = shortest * slack
    opt = brute_budgeted(w, s, g, limit)
    # the Lagrangian bisection alone: the bound brackets the optimum, the gap may stay open
    lagr = within_length(w, s, g, 1.0, limit, max_labels=0)
    assert lagr.best.length_m <= limit + 1e-9
    assert lagr.lower_bound <= opt + 1e-6 <= lagr.best.cost + 2e-6
    # with the gap-closing search to a gap of 0: the budgeted optimum itself
    b = within_length(w, s, g, 1.0, limit, gap=0.0)
    assert b.best.length_m <= limit + 1e-9
    assert path_cost(w, b.best.result.path, 1.0) == pytest.approx(b.best.cost)
    assert b.best.cost == pytest.approx(opt, rel=1e-9)
    assert b.gap_pct < 1e-6
    # to the default gap: within 0.5 % of the optimum, and the bound proved brackets it
    d = within_length(w, s, g, 1.0, limit)
    assert d.lower_bound <= opt + 1e-6 <= d.best.cost + 2e-6
    assert d.best.cost <= opt * 1.005 + 1e-9 and d.gap_pct <= 0.5 + 1e-9
    # the budget binds when the least-risk path of all is too long, and only then may it not
    # (a search within reach of the limit tells from the keys it left out)
    free = plan(w, s, g, 1.0)
    if path_length_m(free.path, 1.0) > limit + 1e-9:
        assert lagr.binding
    if not lagr.binding:
        assert lagr.best.cost == pytest.approx(free.cost, rel=1e-9)
    # a price to try first (a replan's previous one) changes nothing the result promises
    hinted = within_length(w, s, g, 1.0, limit, max_labels=0, price=float(rng.uniform(0.1, 500)))
    assert hinted.best.length_m <= limit + 1e-9
    assert hinted.lower_bound <= opt + 1e-6 <= hinted.best.cost + 2e-6
    # a stricter test than the length (a replan's, on the path it flies): what it gives
    # passes it, and the bound is still one for the limit
    strict = (shortest + limit) / 2
    k = within_length(w, s, g, 1.0, limit, max_labels=0, keeps=lambda c: c.length_m <= strict)
    assert k.best.length_m <= strict + 1e-9
    assert k.lower_bound <= opt + 1e-6
    assert k.best.cost >= brute_budgeted(w, s, g, strict) - 1e-6


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), slack=st.floats(1.02, 1.3))
def test_gap_closing_out_of_labels_still_proves_a_bound(seed: int, slack: float) -> None:
    rng = np.random.default_rng(seed)
    w = rng.choice([5.0, 20.0, 100.0], size=(12, 14), p=[0.3, 0.3, 0.4])
    s, g = (0, 0), (11, 13)
    limit = path_length_m(plan(w + 1e6, s, g, 1.0).path, 1.0) * slack
    opt = brute_budgeted(w, s, g, limit)
    b = within_length(w, s, g, 1.0, limit, max_labels=40)
    assert b.best.length_m <= limit + 1e-9
    assert b.lower_bound <= opt + 1e-6 <= b.best.cost + 2e-6


def _connected(path: np.ndarray, s: tuple[int, int], g: tuple[int, int]) -> bool:
    steps = np.abs(np.diff(path, axis=0))
    return (
        tuple(path[0]) == s
        and tuple(path[-1]) == g
        and bool((steps.max(axis=1) == 1).all())
        and len({tuple(p) for p in path.tolist()}) == len(path)  # no loops
    )


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    slack=st.floats(1.0, 1.4),
    lam=st.floats(0.0, 40.0),
    over=st.floats(1e-6, 1.0),
)
def test_bidirectional_search_finds_the_budgeted_optimum_between_any_two_pixels(
    seed: int, slack: float, lam: float, over: float
) -> None:
    # any ends (the halfway joins meet anywhere), any multiplier (only the pruning changes),
    # any incumbent above the optimum: the optimum itself; at the optimum: nothing, the bound
    rng = np.random.default_rng(seed)
    H, W = (int(x) for x in rng.integers(4, 12, 2))
    w = rng.choice([5.0, 20.0, 100.0, np.inf], size=(H, W), p=[0.3, 0.3, 0.3, 0.1])
    s = (int(rng.integers(0, H)), int(rng.integers(0, W)))
    g = (int(rng.integers(0, H)), int(rng.integers(0, W)))
    if s == g:
        return
    w[s] = w[g] = 5.0
    try:
        shortest = path_length_m(plan(w + 1e6, s, g, 1.0).path, 1.0)
    except NoRouteError:
        return  # walled off
    limit = shortest * slack
    opt = brute_budgeted(w, s, g, limit)
    cl = bidirectional.close_gap(w, s, g, 1.0, limit, lam, opt * (1 + over))
    assert cl.path is not None and _connected(cl.path, s, g)
    assert path_length_m(cl.path, 1.0) <= limit + 1e-9
    assert path_cost(w, cl.path, 1.0) == pytest.approx(opt, rel=1e-9)
    assert cl.cost == pytest.approx(opt, rel=1e-9)
    assert cl.lower_bound == pytest.approx(opt, rel=1e-9)
    at = bidirectional.close_gap(w, s, g, 1.0, limit, lam, opt)
    assert at.path is None and at.lower_bound <= opt * (1 + 1e-9)
    # out of labels: whatever it found keeps the budget, and the bound stays below the optimum
    few = bidirectional.close_gap(w, s, g, 1.0, limit, lam, opt * 2, max_labels=20)
    assert few.lower_bound <= opt * (1 + 1e-9) <= few.cost * (1 + 1e-9)
    if few.path is not None:
        assert _connected(few.path, s, g) and path_length_m(few.path, 1.0) <= limit + 1e-9


def test_no_route_within_a_budget_below_the_shortest_path() -> None:
    w = np.full((10, 10), 20.0)
    with pytest.raises(NoRouteError, match="shortest passable path is 9 m"):
        within_length(w, (0, 0), (0, 9), 1.0, 8.0)


@pytest.fixture(scope="module")
def city() -> ClassMap:
    grid = Grid.for_bbox(BBox(60.1650, 24.9360, 60.1720, 24.9480), 1.0)
    return ClassMap(city_classes(*grid.shape, seed=5), grid)


START, GOAL = LatLon(60.1655, 24.9370), LatLon(60.1712, 24.9470)


def test_detour_budget_on_a_city_map(city: ClassMap) -> None:
    free = plan_route(city, START, GOAL)
    assert free.receipt.detour_pct > 10.0  # the budget binds here
    route = plan_route(city, START, GOAL, max_detour_pct=10.0)
    sec = route.receipt.to_dict()["detour_budget"]
    assert route.receipt.detour_pct <= 10.0
    assert sec["binding"] and sec["lower_bound"] <= sec["path_cost"]
    assert sec["gap_pct"] < 2.0
    assert route.receipt.optimal_path_cost >= free.receipt.optimal_path_cost
    with pytest.raises(InputError, match="percentage from 0 to 500"):
        plan_route(city, START, GOAL, max_detour_pct=-1.0)


def test_alternatives_are_distinct_non_dominated_and_lead_with_the_least_risk(
    city: ClassMap,
) -> None:
    routes = plan_alternatives(city, START, GOAL, 5)
    assert 2 <= len(routes) <= 5
    best = plan_route(city, START, GOAL)
    assert routes[0].receipt.optimal_path_cost == pytest.approx(best.receipt.optimal_path_cost)
    pts = [(r.receipt.optimal_path_cost, path_length_m(r.pixel_path, 1.0)) for r in routes]
    assert len(set(pts)) == len(pts)
    for i, (c1, l1) in enumerate(pts):
        for j, (c2, l2) in enumerate(pts):
            if i != j:
                assert not (c2 <= c1 and l2 <= l1), "a route is dominated by another"
    assert [r.receipt.to_dict()["alternative"]["rank"] for r in routes] == list(
        range(1, len(routes) + 1)
    )
    # with a budget, every alternative keeps it
    budgeted = plan_alternatives(city, START, GOAL, 5, max_detour_pct=12.0)
    assert all(r.receipt.detour_pct <= 12.0 for r in budgeted)


def test_supported_front_k1_is_the_least_risk_path() -> None:
    w = np.random.default_rng(1).choice([5.0, 100.0], size=(20, 20))
    (only,) = supported_front(w, (0, 0), (19, 19), 1.0, 1)
    assert only.cost == pytest.approx(plan(w, (0, 0), (19, 19), 1.0).cost)


def test_plan_cli_alternatives_and_budget(city: ClassMap, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    m = save(city, tmp_path / "city.tif")
    gj, kml = tmp_path / "r.geojson", tmp_path / "r.kml"
    argv = ["plan", "--map", str(m), "--start", "60.1655,24.9370", "--goal", "60.1712,24.9470"]
    assert cli.main([*argv, "--alternatives", "3", "--out", str(gj), "--out", str(kml)]) == 0
    receipts = json.loads(capsys.readouterr().out)
    assert isinstance(receipts, list) and 2 <= len(receipts) <= 3
    feats = json.loads(gj.read_text())["features"]
    alts = [f for f in feats if f["properties"]["kind"] == "alternative"]
    assert len(alts) == len(receipts) - 1
    assert kml.read_text().count("<name>alternative ") == len(alts)
    assert cli.main([*argv, "--max-detour", "10", "--out", str(gj)]) == 0
    receipt = json.loads(capsys.readouterr().out)
    assert receipt["detour_pct"] <= 10.0 and receipt["detour_budget"]["max_detour_pct"] == 10.0


PATH = np.array([[0.0, 0.0], [0.0, 200.0]])  # the UAV flies north at 8 m/s


def test_predicted_approach_ignores_objects_that_never_come_near() -> None:
    p = DynamicParams()
    # a car 30 m east driving north alongside; one crossing 60 m ahead a minute later; one
    # heading straight for the path where the UAV will be
    x = np.array([30.0, 60.0, 40.0])
    y = np.array([0.0, 100.0, 80.0])
    vx = np.array([0.0, -0.5, -4.0])
    vy = np.array([8.0, 0.0, 0.0])
    width = np.array([1.8, 1.8, 1.8])
    d = predicted_approach(x, y, vx, vy, width, PATH, 8.0, p)
    assert d[0] > 20.0 and d[1] > 20.0 and d[2] < 2.0
    assert threats(x, y, vx, vy, width, PATH, 8.0, p).tolist() == [False, False, True]


def _flat_map(size_m: float = 300.0) -> ClassMap:
    grid = Grid.for_bbox(BBox(60.0, 25.0, 60.0 + size_m / 111_400, 25.0 + size_m / 55_700), 0.5)
    return ClassMap(np.full(grid.shape, NEUTRAL, np.uint8), grid)


def _walker(
    cmap: ClassMap, col: float, row: float, v_east: float, seconds: float = 400.0
) -> Tracks:
    t = np.arange(0.0, seconds, 0.5)
    x0, y0 = cmap.grid.pixel_to_xy(np.array(col), np.array(row))
    lat, lon = cmap.grid.to_latlon(
        *cmap.grid.xy_to_pixel(float(x0) + v_east * (t - 19.0), np.full(t.size, float(y0)))
    )
    return Tracks.from_samples(["p1"] * t.size, t, lat, lon, kind="pedestrian")


def test_replanner_fires_only_for_objects_on_a_collision_course() -> None:
    cmap = _flat_map()
    g = cmap.grid
    a = LatLon(*g.to_latlon(g.width / 2, g.height - 20.0))
    b = LatLon(*g.to_latlon(g.width / 2, 20.0))
    cfg = ReplayConfig(speed_mps=8.0, t0_s=0.0)
    # a pedestrian walking east across the UAV's line so that both reach the crossing together
    # (the UAV covers the ~145 m to the middle in ~18-19 s)
    crossing = _walker(cmap, g.width / 2, g.height / 2, 1.2)
    hit = run_replay(cmap, crossing, a, b, "dynamic", cfg)
    straight = run_replay(cmap, crossing, a, b, "straight", cfg)
    assert hit["replans"] > 0 and hit["min_distance_m"] > straight["min_distance_m"] + 3.0
    assert len(hit["replan_detours_m"]) == hit["replans"]
    # the same pedestrian walking east 40 m beside the line never comes near: no replan
    beside = _walker(cmap, g.width / 2 + 80.0 + 1.2 * 19 / 0.5, g.height / 2, 1.2)
    calm = run_replay(cmap, beside, a, b, "dynamic", cfg)
    assert calm["replans"] == 0 and calm["detour_pct"] < 0.5


def test_replay_budget_bounds_the_whole_flight() -> None:
    cmap = _flat_map()
    g = cmap.grid
    a = LatLon(*g.to_latlon(g.width / 2, g.height - 20.0))
    b = LatLon(*g.to_latlon(g.width / 2, 20.0))
    crossing = _walker(cmap, g.width / 2, g.height / 2, 1.2)
    cfg = ReplayConfig(speed_mps=8.0, t0_s=0.0, max_detour_pct=1.0)
    r = run_replay(cmap, crossing, a, b, "dynamic", cfg)
    assert r["detour_pct"] <= 1.0 + 0.5  # the budget, plus half a frame of flight


def test_dynamic_default_budget_is_the_static_detour_plus_the_allowance_under_the_cap() -> None:
    cfg = ReplayConfig()
    assert cfg.default_budget_pct(3.0) == pytest.approx(8.0)
    assert cfg.default_budget_pct(17.0) == pytest.approx(20.0)
    assert cfg.default_budget_pct(31.0) == pytest.approx(20.0)
    assert ReplayConfig(max_detour_pct=12.0).default_budget_pct(3.0) == 12.0
    assert ReplayConfig(replan_allowance_pts=None).default_budget_pct(3.0) is None
    with pytest.raises(InputError, match="replan allowance"):
        ReplayConfig(replan_allowance_pts=-1.0)


def test_dynamic_flight_keeps_its_default_budget_and_starts_within_the_cap(
    city: ClassMap,
) -> None:
    # the static route detours > 20 % here: the dynamic strategy flies the capped route, and
    # a walker on its way makes it replan within what the budget leaves
    static = plan_route(city, START, GOAL)
    cfg = ReplayConfig(speed_mps=8.0, t0_s=0.0, detour_cap_pct=10.0)
    assert static.receipt.detour_pct > 10.0
    mid = static.waypoint_pixels[len(static.waypoint_pixels) // 2]
    walker = _walker(city, float(mid[1]) - 30.0, float(mid[0]), 1.2, seconds=600.0)
    free = run_replay(city, walker, START, GOAL, "dynamic", replace(cfg, replan_allowance_pts=None))
    capped = run_replay(city, walker, START, GOAL, "dynamic", cfg)
    assert free["detour_budget_pct"] is None and free["detour_pct"] > 10.0
    assert capped["detour_budget_pct"] == pytest.approx(10.0)
    assert capped["detour_pct"] <= 10.0 + 0.5  # the budget, plus half a frame of flight


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), lam=st.floats(0.0, 200.0))
def test_potential_and_length_price_keep_the_search_exact(seed: int, lam: float) -> None:
    rng = np.random.default_rng(seed)
    w = rng.choice([5.0, 20.0, 100.0, np.inf], size=(30, 34), p=[0.3, 0.3, 0.3, 0.1])
    s, g = (0, 0), (29, 33)
    w[s] = w[g] = 5.0
    try:
        first = plan(w, s, g, 0.5, keep_potential=True)
    except NoRouteError:
        return
    assert first.potential is not None
    plain = plan(w + lam, g, s, 0.5)
    tight = plan(w, g, s, 0.5, length_price=lam, potential=first.potential)
    assert tight.cost == pytest.approx(plain.cost, rel=1e-12)
    # the potential never makes the search wider, up to ties: nodes on f = the optimum are
    # expanded or not by the queue's order, and the label-correcting bucket queue may expand a
    # node again when its cost improves (0.1-2 % of expansions, planner docstring); seed 50,
    # lam 169 expands 389 against 365
    assert tight.expanded <= plain.expanded * 1.1 + 10
    # the potential is a lower bound of the cost from the start everywhere
    exact = np.array(
        [
            plan(w, s, (r, c), 0.5).cost if np.isfinite(w[r, c]) else np.inf
            for r in range(0, 30, 7)
            for c in range(0, 34, 5)
        ]
    )
    pot = first.potential.reshape(w.shape)[0:30:7, 0:34:5].ravel()
    reach = np.isfinite(exact)
    assert np.all(pot[reach] <= exact[reach] + 1e-9)


def test_engagement_fires_for_new_threats_and_again_only_when_they_come_closer() -> None:
    p = DynamicParams(trigger_m=6.0, hold_s=3.0, retrigger_m=1.0, release_m=12.0)
    e = Engagement(p)
    objs = np.array([7, 9])
    fire, shaped = e.decide(objs, np.array([2.0, 20.0]), 0.0)
    assert fire and shaped.tolist() == [True, False]  # 9 is far: no Gaussian
    e.planned(objs[shaped], np.array([4.0]))  # the new path passes 7 at 4 m
    # still 4 m, or 3.5 m: what the replan accepted (within retrigger_m): no new replan
    assert e.decide(objs, np.array([4.0, 20.0]), 0.5)[0] is False
    assert e.decide(objs, np.array([3.5, 20.0]), 1.0)[0] is False
    # 2.5 m: more than retrigger_m closer than accepted: replan
    assert e.decide(objs, np.array([2.5, 20.0]), 1.5)[0] is True
    # 7 no longer a threat but engaged (hold_s): it keeps its Gaussian when 9 fires
    fire, shaped = e.decide(objs, np.array([8.0, 1.0]), 2.0)
    assert fire and shaped.tolist() == [True, True]
    # ... but not once it is predicted to pass beyond release_m
    assert e.decide(objs, np.array([15.0, 1.0]), 2.5)[1].tolist() == [False, True]
    # inside its uncertainty (below always_m = 0) an accepted object fires every frame
    e.planned(objs, np.array([-3.0, 1.0]))
    assert e.decide(objs, np.array([-3.0, 1.0]), 3.0)[0] is True
    # past hold_s without being a threat: 7 is disengaged, a new threat when it returns
    assert e.decide(objs, np.array([9.0, 20.0]), 7.0)[1].tolist() == [False, False]
    e.planned(np.array([7]), np.array([4.0]))
    assert e.decide(objs, np.array([30.0, 30.0]), 20.0)[0] is False
    assert e.decide(objs, np.array([4.0, 30.0]), 21.0)[0] is True


def test_hysteresis_stops_replanning_every_frame_round_a_walker_beside_the_path() -> None:
    cmap = _flat_map()
    g = cmap.grid
    a = LatLon(*g.to_latlon(g.width / 2, g.height - 20.0))
    b = LatLon(*g.to_latlon(g.width / 2, 20.0))
    # a pedestrian walking north 2.5 m east of the line, whom the UAV overtakes
    t = np.arange(0.0, 120.0, 0.5)
    x0, y0 = g.pixel_to_xy(np.array(g.width / 2 + 5.0), np.array(g.height / 2 + 60.0))
    lat, lon = g.to_latlon(*g.xy_to_pixel(np.full(t.size, float(x0)), float(y0) + 1.4 * t))
    walker = Tracks.from_samples(["p1"] * t.size, t, lat, lon, kind="pedestrian")
    cfg = ReplayConfig(speed_mps=8.0, t0_s=0.0, replan_allowance_pts=None)
    every = replace(cfg, dynamic=DynamicParams(hold_s=0.0, retrigger_m=-math.inf))
    old = run_replay(cmap, walker, a, b, "dynamic", every)
    new = run_replay(cmap, walker, a, b, "dynamic", cfg)
    assert old["replans"] >= 4  # the trigger fired again and again on the same walker
    assert 1 <= new["replans"] <= old["replans"] // 2
    assert new["min_distance_m"] >= 4.0 and new["detour_pct"] <= old["detour_pct"] + 0.5


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), slack=st.floats(1.02, 1.3))
def test_a_second_budget_reuses_the_first_ones_searches_and_stays_bracketed(
    seed: int, slack: float
) -> None:
    rng = np.random.default_rng(seed)
    w = rng.choice([5.0, 20.0, 100.0], size=(12, 14), p=[0.3, 0.3, 0.4])
    s, g = (0, 0), (11, 13)
    strict = path_length_m(plan(w + 1e6, s, g, 1.0).path, 1.0) * slack
    search = PricedSearch(w, s, g, 1.0, None)
    within_length(w, s, g, 1.0, strict * 1.08, max_labels=0, search=search)
    again = within_length(w, s, g, 1.0, strict, max_labels=0, search=search)
    fresh = within_length(
        w, s, g, 1.0, strict, max_labels=0, search=PricedSearch(w, s, g, 1.0, None)
    )
    opt = brute_budgeted(w, s, g, strict)
    assert again.best.length_m <= strict + 1e-9
    assert again.lower_bound <= opt + 1e-6 <= again.best.cost + 2e-6
    assert again.searches <= fresh.searches
    with pytest.raises(InputError, match="another map or other ends"):
        within_length(w, s, (10, 13), 1.0, strict, search=search)


def test_a_budget_that_only_the_reach_keeps_still_binds() -> None:
    """The least-risk path of all (cost 581) takes a cheap corridor far off the straight line,
    out of reach of a 60 m budget; the least-risk path within reach fits at price 0: the
    budget changed the route all the same."""
    w = np.full((61, 61), 10.0)
    s, g = (30, 5), (30, 55)
    w[:, 28:33] = 1000.0  # a risky band across the straight line
    w[0:4, :] = 1.0  # the cheap corridor
    w[24:27, 28:33] = 30.0  # a gap in the band near the line
    free = plan(w, s, g, 1.0)
    assert path_length_m(free.path, 1.0) > 60.0
    b = within_length(w, s, g, 1.0, 60.0, max_labels=0)
    assert b.best.lam == 0 and b.best.length_m <= 60.0 and b.best.cost > free.cost
    assert b.binding
