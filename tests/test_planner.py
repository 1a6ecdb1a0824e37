"""The planner is optimal: its costs equal an independent Dijkstra's and skimage's MCP."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from skimage.graph import MCP_Geometric

from saferoute import planner
from saferoute.classes import Weights
from saferoute.errors import InputError, NoRouteError
from saferoute.planner import Landmarks, path_cost, plan
from saferoute.synthetic import city_classes


@pytest.fixture(params=["one way", "both ways"])
def ways(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run the test with the search from the start alone and with both ends at once (which
    ``plan`` uses on maps from :data:`planner.BOTH_WAYS_NODES` pixels: here on any map)."""
    if request.param == "both ways":
        monkeypatch.setattr(planner, "BOTH_WAYS_NODES", 0)
    return str(request.param)


def reference_cost(
    w: np.ndarray, start: tuple[int, int], goal: tuple[int, int], gsd: float
) -> float:
    """Dijkstra by scipy on an explicit graph with the documented step cost."""
    H, W = w.shape
    idx = np.arange(H * W).reshape(H, W)
    rows, cols, vals = [], [], []
    for dr, dc in [(0, 1), (1, 0), (1, 1), (1, -1)]:
        r0, r1 = max(0, -dr), H - max(0, dr)
        c0, c1 = max(0, -dc), W - max(0, dc)
        a = idx[r0:r1, c0:c1]
        b = idx[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
        wa = w[r0:r1, c0:c1]
        wb = w[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
        cost = math.hypot(dr, dc) * gsd * 0.5 * (wa + wb)
        ok = np.isfinite(cost)
        rows += [a[ok], b[ok]]
        cols += [b[ok], a[ok]]
        vals += [cost[ok], cost[ok]]
    graph = coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(H * W, H * W)
    )
    d = dijkstra(graph.tocsr(), indices=idx[start])
    return float(d[idx[goal]])


def assert_optimal(
    w: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    gsd: float = 0.5,
    landmarks: Landmarks | None = None,
) -> None:
    res = plan(w, start, goal, gsd, landmarks)
    ref = reference_cost(w, start, goal, gsd)
    assert abs(res.cost - ref) <= 1e-9 * ref
    # the returned path really has that cost, runs from start to goal, and is 8-connected
    assert tuple(res.path[0]) == start and tuple(res.path[-1]) == goal
    assert abs(path_cost(w, res.path, gsd) - res.cost) <= 1e-9 * max(ref, 1.0)


@pytest.mark.parametrize("seed", range(6))
def test_random_maps_match_dijkstra(seed: int, ways: str) -> None:
    rng = np.random.default_rng(seed)
    H, W = rng.integers(20, 90, size=2)
    w = rng.choice([5.0, 20.0, 100.0], size=(H, W))
    w[rng.random((H, W)) < 0.15] = rng.uniform(1, 300, size=w[rng.random((H, W)) < 0.15].shape)[0]
    pts = [tuple(int(v) for v in (rng.integers(0, H), rng.integers(0, W))) for _ in range(4)]
    lm = Landmarks.build(w, 0.5)
    assert_optimal(w, pts[0], pts[1])
    assert_optimal(w, pts[2], pts[3], landmarks=lm)
    assert_optimal(w, (0, 0), (H - 1, W - 1), landmarks=lm)


@pytest.mark.parametrize("seed", range(8))
def test_maps_with_impassable_pixels_and_wide_weights_match_dijkstra(seed: int, ways: str) -> None:
    """The bucket queue takes nodes of one bucket in any order and re-expands improved ones:
    still scipy's costs, with 20 % impassable pixels and weights spread over 1 to 1e6 (buckets
    wider than the cheapest step), with and without landmarks."""
    rng = np.random.default_rng(100 + seed)
    H, W = (int(v) for v in rng.integers(15, 70, size=2))
    w = rng.choice([5.0, 20.0, 100.0], size=(H, W))
    if seed % 2:
        w *= 10.0 ** rng.integers(0, 6, size=(H, W))
    w[rng.random((H, W)) < 0.2] = np.inf
    passable = np.argwhere(np.isfinite(w))
    lm = Landmarks.build(w, 0.3)
    for _ in range(4):
        a, b = (tuple(int(v) for v in passable[rng.integers(len(passable))]) for _ in range(2))
        ref = reference_cost(w, a, b, 0.3)
        for landmarks in (None, lm):
            if math.isfinite(ref):
                assert_optimal(w, a, b, 0.3, landmarks)
            else:
                with pytest.raises(NoRouteError):
                    plan(w, a, b, 0.3, landmarks)


@pytest.mark.parametrize("seed", range(3))
def test_city_maps_match_dijkstra(seed: int, ways: str) -> None:
    w = Weights().lut()[city_classes(160, 220, seed=seed, block_px=40)]
    lm = Landmarks.build(w, 0.5)
    for start, goal in [((0, 0), (159, 219)), ((40, 200), (150, 10)), ((80, 100), (85, 120))]:
        assert_optimal(w, start, goal)
        assert_optimal(w, start, goal, landmarks=lm)


def test_impassable_cells_are_avoided_and_costs_still_optimal(ways: str) -> None:
    rng = np.random.default_rng(7)
    w = rng.choice([5.0, 20.0, 100.0], size=(60, 60))
    w[10:50, 30] = np.inf  # a wall with gaps at both ends
    lm = Landmarks.build(w, 1.0)
    res = plan(w, (30, 5), (30, 55), 1.0, lm)
    assert np.all(np.isfinite(w[res.path[:, 0], res.path[:, 1]]))
    assert_optimal(w, (30, 5), (30, 55), 1.0, lm)


def test_same_cost_as_skimage_mcp_geometric() -> None:
    w = Weights().lut()[city_classes(300, 300, seed=3, block_px=60)]
    res = plan(w, (5, 5), (290, 280), 1.0)
    costs, _ = MCP_Geometric(w).find_costs([(5, 5)], [(290, 280)])
    assert abs(res.cost - costs[290, 280]) <= 1e-9 * res.cost


def test_symmetric_cost(ways: str) -> None:
    w = Weights().lut()[city_classes(120, 100, seed=4, block_px=40)]
    a = plan(w, (3, 4), (110, 90), 0.5).cost
    b = plan(w, (110, 90), (3, 4), 0.5).cost
    assert abs(a - b) <= 1e-9 * a


def test_landmarks_expand_fewer_nodes_for_the_same_cost() -> None:
    w = Weights().lut()[city_classes(400, 400, seed=5, block_px=60)]
    lm = Landmarks.build(w, 0.5)
    plain = plan(w, (0, 0), (399, 399), 0.5)
    fast = plan(w, (0, 0), (399, 399), 0.5, lm)
    assert abs(plain.cost - fast.cost) <= 1e-9 * plain.cost
    assert fast.expanded < plain.expanded / 3


@pytest.mark.parametrize("wide", [False, True])
def test_landmark_distances_are_exact_dijkstra_costs_rounded_down(wide: bool) -> None:
    """The landmarks' heap-free Dijkstra gives scipy's costs (float32, rounded down), also
    with impassable walls and a weight range so wide that buckets outgrow the cheapest step."""
    rng = np.random.default_rng(13)
    w = rng.choice([5.0, 20.0, 100.0], size=(45, 70))
    w[5:40, 20] = np.inf
    w[rng.random(w.shape) < 0.05] = np.inf
    if wide:
        w[rng.random(w.shape) < 0.1] = 1e7  # 2e6 x the lightest weight
    w[0, 0] = w[0, -1] = w[-1, 0] = w[-1, -1] = 5.0
    lm = Landmarks.build(w, 0.5)
    for i, (r, c) in enumerate(lm.pixels):
        ref = np.array([reference_cost(w, (int(r), int(c)), (0, j), 0.5) for j in range(70)])
        got = lm.dist.reshape(45, 70, -1)[0, :, i].astype(np.float64)
        reach = np.isfinite(ref)
        assert np.array_equal(np.isfinite(got), reach)
        assert np.all(got[reach] <= ref[reach])
        assert np.all(ref[reach] - got[reach] <= 1e-6 * ref[reach])


def test_landmarks_stay_admissible_for_heavier_weights() -> None:
    """Replanning multiplies weights by >= 1; landmarks built on the static map stay exact."""
    rng = np.random.default_rng(11)
    base = Weights().lut()[city_classes(120, 120, seed=6, block_px=40)]
    lm = Landmarks.build(base, 0.5)
    heavier = base * (1 + 50 * (rng.random(base.shape) < 0.05))
    assert_optimal(heavier, (0, 0), (119, 119), 0.5, lm)


@settings(max_examples=40, deadline=None)
@given(
    st.integers(2, 25),
    st.integers(2, 25),
    st.integers(0, 2**32 - 1),
)
def test_property_optimal_on_any_small_map(h: int, w_: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.5, 200.0, size=(h, w_))
    start = (int(rng.integers(0, h)), int(rng.integers(0, w_)))
    goal = (int(rng.integers(0, h)), int(rng.integers(0, w_)))
    default = planner.BOTH_WAYS_NODES
    try:
        for nodes in (default, 0):  # one way, then both ways
            planner.BOTH_WAYS_NODES = nodes
            assert_optimal(w, start, goal, 1.0)
    finally:
        planner.BOTH_WAYS_NODES = default


def test_start_equals_goal(ways: str) -> None:
    w = np.full((5, 5), 20.0)
    res = plan(w, (2, 2), (2, 2))
    assert res.cost == 0.0 and res.path.tolist() == [[2, 2]]


def test_errors_are_clear(ways: str) -> None:
    w = np.full((10, 10), 20.0)
    with pytest.raises(InputError, match="start pixel .* off the 10x10 map"):
        plan(w, (-1, 0), (5, 5))
    with pytest.raises(InputError, match="goal pixel .* off the 10x10 map"):
        plan(w, (0, 0), (5, 10))
    w2 = w.copy()
    w2[5, 5] = np.inf
    with pytest.raises(InputError, match="impassable"):
        plan(w2, (0, 0), (5, 5))
    w2[:, 3] = np.inf
    with pytest.raises(NoRouteError):
        plan(w2, (0, 0), (0, 9))
    with pytest.raises(InputError, match="positive"):
        plan(np.array([[1.0, -np.inf], [1.0, 1.0]]), (0, 0), (1, 1))
    with pytest.raises(InputError, match="all inf"):
        plan(np.full((3, 3), np.inf), (0, 0), (2, 2))
    with pytest.raises(InputError, match="positive"):
        plan(np.zeros((3, 3)), (0, 0), (2, 2))
    with pytest.raises(InputError, match="landmarks were built"):
        plan(w, (0, 0), (9, 9), 1.0, Landmarks.build(np.full((8, 8), 1.0)))


def test_landmark_bound_is_consistent_on_every_step() -> None:
    """The heuristic the search uses (octile x lightest weight, and the float32 landmark bound
    scaled and shifted) never drops by more than a step's cost: h(a) <= cost(a, b) + h(b) for
    every step of the map, so each node is expanded at its best cost (bar in-bucket order)."""
    from saferoute.planner import _DC, _DR, _h

    rng = np.random.default_rng(21)
    w = rng.choice([5.0, 20.0, 100.0], size=(40, 50)) * rng.uniform(1.0, 1.3, size=(40, 50))
    w[rng.random(w.shape) < 0.08] = np.inf
    w[0, 0] = w[0, -1] = w[-1, 0] = w[-1, -1] = 5.0
    gsd = 0.5
    lm = Landmarks.build(w, gsd)
    H, W = w.shape
    w_min = float(w[np.isfinite(w)].min())
    for gr, gc in [(int(r), int(c)) for r, c in np.argwhere(np.isfinite(w))[::397]]:
        lm_goal = lm.dist[gr * W + gc].astype(np.float64)
        h = np.array(
            [
                _h(r, c, gr, gc, gsd * w_min, lm.dist, lm_goal, r * W + c, lm.eps, lm.scale)
                for r in range(H)
                for c in range(W)
            ]
        ).reshape(H, W)
        assert h[gr, gc] <= 0.0
        for d in range(8):
            dr, dc = int(_DR[d]), int(_DC[d])
            a = w[max(0, -dr) : H - max(0, dr), max(0, -dc) : W - max(0, dc)]
            b = w[max(0, dr) : H + min(0, dr), max(0, dc) : W + min(0, dc)]
            ha = h[max(0, -dr) : H - max(0, dr), max(0, -dc) : W - max(0, dc)]
            hb = h[max(0, dr) : H + min(0, dr), max(0, dc) : W + min(0, dc)]
            step = math.hypot(dr, dc) * gsd * 0.5 * (a + b)
            ok = np.isfinite(step) & np.isfinite(hb)
            assert np.all(ha[ok] <= step[ok] + hb[ok] + 1e-9 * np.maximum(1.0, hb[ok]))


def _passable_pairs(
    w: np.ndarray, rng: np.random.Generator, n: int
) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    passable = np.argwhere(np.isfinite(w))
    pick = [tuple(int(v) for v in passable[rng.integers(len(passable))]) for _ in range(2 * n)]
    return [(pick[2 * i], pick[2 * i + 1]) for i in range(n)]  # type: ignore[misc]


@pytest.mark.parametrize("seed", range(12))
def test_both_ways_matches_dijkstra_on_odd_maps(seed: int, ways: str) -> None:
    """From both ends at once: scipy's cost and a real path on maps from 1 pixel to 1 row,
    with impassable pixels that cut off parts (no route: NoRouteError), weights over 1 to 1e6,
    start == goal, with and without landmarks and a length price."""
    rng = np.random.default_rng(300 + seed)
    shapes = [(1, 1), (1, 40), (40, 1), (2, 2), (17, 63), (55, 30)]
    H, W = shapes[seed % len(shapes)]
    w = rng.choice([5.0, 20.0, 100.0], size=(H, W))
    if seed % 3 == 1:
        w *= 10.0 ** rng.integers(0, 6, size=(H, W))
    if H * W > 4:
        w[rng.random((H, W)) < 0.25] = np.inf
        w.flat[rng.integers(H * W)] = 5.0  # at least one passable pixel
    lm = Landmarks.build(w, 0.3)
    pairs = _passable_pairs(w, rng, 5)
    pairs.append((pairs[0][0], pairs[0][0]))
    for a, b in pairs:
        ref = reference_cost(w, a, b, 0.3)
        for landmarks in (None, lm):
            if not math.isfinite(ref):
                with pytest.raises(NoRouteError):
                    plan(w, a, b, 0.3, landmarks)
                continue
            assert_optimal(w, a, b, 0.3, landmarks)
            # a length price lam: the search on w + lam, its bounds raised by lam x octile
            lam = 7.0
            priced = plan(w, a, b, 0.3, landmarks, length_price=lam)
            assert abs(priced.cost - reference_cost(w + lam, a, b, 0.3)) <= 1e-9 * max(ref, 1)


def test_both_ways_on_one_core_stays_exact(monkeypatch: pytest.MonkeyPatch) -> None:
    """With one core the two sides take turns (the other thread inherits this one's CPU set):
    the same costs as scipy's, with a wall that cuts the map but for one gap."""
    monkeypatch.setattr(planner, "BOTH_WAYS_NODES", 0)
    rng = np.random.default_rng(41)
    w = Weights().lut()[city_classes(150, 170, seed=8, block_px=40)]
    w[20:150, 85] = np.inf
    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cpus)})
    try:
        for a, b in [((0, 0), (149, 169)), ((140, 5), (140, 160)), *_passable_pairs(w, rng, 4)]:
            assert_optimal(w, a, b)
    finally:
        os.sched_setaffinity(0, cpus)


def test_plan_searches_large_maps_from_both_ends(monkeypatch: pytest.MonkeyPatch) -> None:
    """From :data:`planner.BOTH_WAYS_NODES` pixels up, ``plan`` runs both ways: MCP's cost,
    fewer expansions than from one end, and a path through the middle that joins up."""
    w = Weights().lut()[city_classes(1100, 1000, seed=9, block_px=80)]
    assert w.size >= planner.BOTH_WAYS_NODES
    start, goal = (3, 4), (1090, 990)
    both = plan(w, start, goal, 0.5)
    costs, _ = MCP_Geometric(w).find_costs([start], [goal])
    assert abs(both.cost - 0.5 * costs[goal]) <= 1e-9 * both.cost
    assert tuple(both.path[0]) == start and tuple(both.path[-1]) == goal
    assert abs(path_cost(w, both.path, 0.5) - both.cost) <= 1e-9 * both.cost
    monkeypatch.setattr(planner, "BOTH_WAYS_NODES", w.size + 1)
    one_way = plan(w, start, goal, 0.5)
    assert abs(one_way.cost - both.cost) <= 1e-9 * both.cost
    assert both.expanded < one_way.expanded


@pytest.mark.parametrize("seed", range(3))
def test_both_ways_at_once_on_larger_maps_match_dijkstra(seed: int, ways: str) -> None:
    """Maps big enough that both sides run at the same time for a while (on small ones one
    side may be done before the other's thread starts): walls with gaps, impassable
    specks, weights over 1 to 1e4, pairs near and far."""
    rng = np.random.default_rng(500 + seed)
    H, W = 420, 380
    w = rng.choice([5.0, 20.0, 100.0], size=(H, W)) * 10.0 ** rng.integers(0, 3, size=(H, W))
    w[rng.random((H, W)) < 0.1] = np.inf
    for c in (90, 200, 310):
        w[: H - 60, c] = np.inf
        w[60:, c + 20] = np.inf
    pairs = [((0, 0), (H - 1, W - 1)), ((H // 2, 5), (H // 2, W - 5)), ((H // 2, 5), (H // 2, 6))]
    for a, b in pairs:
        w[a] = w[b] = 5.0
    lm = Landmarks.build(w, 0.5) if seed == 0 else None
    for a, b in [*pairs, *_passable_pairs(w, rng, 2)]:
        ref = reference_cost(w, a, b, 0.5)
        if math.isfinite(ref):
            assert_optimal(w, a, b, 0.5, lm)
        else:
            with pytest.raises(NoRouteError):
                plan(w, a, b, 0.5, lm)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), slack=st.floats(1.0, 1.6))
def test_a_search_within_reach_is_dijkstra_on_the_ellipse_it_can_reach(
    seed: int, slack: float
) -> None:
    """``reach_m`` confines the search to the pixels a path that long can pass: the octile
    distances to both ends add up to at most the reach. Its cost is scipy's on the map with
    every other pixel made impassable, and its path stays in that ellipse."""
    rng = np.random.default_rng(seed)
    H, W = rng.integers(12, 40, size=2)
    w = rng.choice([1.0, 5.0, 20.0, 100.0, np.inf], size=(H, W), p=[0.25, 0.25, 0.2, 0.2, 0.1])
    s = (int(rng.integers(0, H)), int(rng.integers(0, W)))
    g = (int(rng.integers(0, H)), int(rng.integers(0, W)))
    w[s] = w[g] = 5.0
    gsd = 0.5

    def octile(a: tuple[int, int], rr: np.ndarray, cc: np.ndarray) -> np.ndarray:
        dy, dx = np.abs(rr - a[0]), np.abs(cc - a[1])
        return np.maximum(dy, dx) + (math.sqrt(2) - 1) * np.minimum(dy, dx)

    rr, cc = np.mgrid[:H, :W]
    reach_px = float(octile(s, np.array(g[0]), np.array(g[1]))) * slack
    inside = octile(s, rr, cc) + octile(g, rr, cc) <= reach_px * (1 + 1e-9)
    masked = np.where(inside, w, np.inf)
    ref = reference_cost(masked, s, g, gsd)
    lm = Landmarks.build(w, gsd)  # built on the whole map: still a bound inside the ellipse
    for landmarks, both_ways in [(None, False), (lm, False), (lm, True)]:
        with pytest.MonkeyPatch.context() as mp:
            if both_ways:
                mp.setattr(planner, "BOTH_WAYS_NODES", 0)
            if not math.isfinite(ref):
                with pytest.raises(NoRouteError):
                    plan(w, s, g, gsd, landmarks, reach_m=reach_px * gsd)
                continue
            res = plan(w, s, g, gsd, landmarks, reach_m=reach_px * gsd)
        assert res.cost == pytest.approx(ref, rel=1e-9)
        assert inside[res.path[:, 0], res.path[:, 1]].all()
    if s != g:  # a reach below the ends' own distance is refused before any search
        with pytest.raises(NoRouteError, match="shortest possible"):
            plan(w, s, g, gsd, reach_m=reach_px / slack * gsd * 0.99)
