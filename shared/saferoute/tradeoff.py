"""Risk against distance: the least-risk path within a length budget, and the choice between
risk and length as a few routes on the Pareto front.

Every path here is a planner path (8-connected pixels) with two numbers: its *risk* cost
``C`` (the planner's step cost on the weights) and its *length* ``L`` [m]. Adding a constant
``lam`` to every weight adds ``lam x L`` to every path's cost (a step's cost is its length x the
mean of two weights), so one exact search on ``w + lam`` finds the path minimising
``C + lam L``. Both methods below are built from such searches, so each result is exactly
optimal for its own trade-off, and the landmark table of ``w`` stays admissible (``w + lam``
is nowhere lighter).

- :func:`within_length` (the detour budget): the least-risk path with ``L <= limit`` by
  Lagrangian relaxation of the length, bisecting ``lam``. Every search gives a lower bound on
  the budgeted optimum, ``C(p_lam) + lam (L(p_lam) - limit)`` (weak duality); the result
  reports the best bound found and the gap to it. The gap is the price of the method: a path
  that is optimal for the budget but lies inside the front's convex hull cannot be found by
  any ``lam``; the bound says how far it could be at most.
- :func:`supported_front`: the *supported* points of the risk-vs-length front (the minimisers
  of ``C + lam L`` for some ``lam >= 0``), found by splitting the segment between two known
  points at the ``lam`` orthogonal to it (Aneja and Nair's method for bicriteria problems);
  two searches run at once on two threads (the search releases the GIL).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from saferoute import bidirectional
from saferoute.errors import InputError, NoRouteError
from saferoute.planner import SQRT2, Landmarks, PlanResult, path_cost, plan, weight_range

FloatArray = npt.NDArray[np.float64]
Pixel = tuple[int, int]

BUDGET_GAP = 0.005
""":func:`within_length` stops bisecting once the best path is within 0.5 % of the bound, and
the gap-closing search looks for paths at least that much cheaper."""
MAX_SEARCHES = 24
"""At most this many exact searches for one budgeted path."""


def path_length_m(path: npt.NDArray[np.int64], gsd_m: float) -> float:
    """Length of a pixel path [m] (steps of 1 or sqrt 2 pixels)."""
    if len(path) < 2:
        return 0.0
    d = np.abs(np.diff(path, axis=0)).sum(axis=1)
    return float(np.where(d == 2, SQRT2, 1.0).sum() * gsd_m)


@dataclass(frozen=True)
class Candidate:
    """One path of the trade-off, from an exact search on ``w + lam``."""

    result: PlanResult
    lam: float
    """The length price: weight added to every pixel for this search."""
    cost: float
    """Risk cost ``C`` on the weights without ``lam``."""
    length_m: float


POTENTIAL_NODES = 1 << 20
"""Maps from this many pixels (1 Mpx) reuse the first search's potential
(:class:`PricedSearch`). On a 27 Mpx city map it cut the later searches' expansions 2.5-8.5x;
in 0.16 Mpx replanning windows computing it for every pixel cost more than it saved (budgeted
replans in replays: p95 25 ms without it, 38 ms with it, same risk)."""


class PricedSearch:
    """Exact searches on ``w + lam`` between two pixels, each price searched once.

    On maps of :data:`POTENTIAL_NODES` pixels and more, the first search at ``lam = 0`` keeps
    its potential (costs from the start, exact where it settled them); every later search
    runs from the goal back to the start with that potential plus ``lam`` x the distance as
    its heuristic, a far tighter bound than the landmarks alone (the path is reversed; costs
    are symmetric). Every result is kept
    (:attr:`found`), so that budgets tried one after another between the same two pixels
    (:func:`within_length` with ``search``) share their searches. ``reach_m``: only paths of
    at most this length are searched (:func:`saferoute.planner.plan`), none by default."""

    def __init__(
        self,
        w: FloatArray,
        start: Pixel,
        goal: Pixel,
        gsd_m: float,
        landmarks: Landmarks | None,
        reach_m: float | None = None,
    ) -> None:
        self.w, self.start, self.goal, self.gsd_m, self.landmarks = w, start, goal, gsd_m, landmarks
        self.reach_m = reach_m
        self.range = weight_range(w)  # checked once for every price
        self.potential: FloatArray | None = None
        self.found: dict[float, Candidate] = {}
        """The candidates found so far, by length price."""
        self.searches = 0
        """Searches made (a price asked again is not searched again)."""

    def __call__(self, lam: float) -> Candidate:
        return self.many([lam])[0]

    def many(self, lams: list[float], pool: ThreadPoolExecutor | None = None) -> list[Candidate]:
        """The candidates for these prices; those not yet searched are searched at once on
        ``pool`` and this thread (the search releases the GIL), or one after another. A
        search sees the potential as it was when its round began, so the results do not
        depend on which thread ends first."""
        new = [lam for lam in dict.fromkeys(lams) if lam not in self.found]
        if pool is None or len(new) < 2:
            for lam in new:
                self._keep(lam, self._search(lam, self.potential))
        else:
            pot = self.potential
            later = [pool.submit(self._search, lam, pot) for lam in new[1:]]
            first = self._search(new[0], pot)
            for lam, r in zip(new, [first] + [f.result() for f in later], strict=True):
                self._keep(lam, r)
        return [self.found[lam] for lam in lams]

    def _keep(self, lam: float, r: PlanResult) -> None:
        if lam == 0 and r.potential is not None:
            self.potential = r.potential
            r = replace(r, potential=None)
        w, gsd = self.w, self.gsd_m
        self.found[lam] = Candidate(r, lam, path_cost(w, r.path, gsd), path_length_m(r.path, gsd))
        self.searches += 1

    def _search(self, lam: float, potential: FloatArray | None) -> PlanResult:
        w, gsd, reach, known = self.w, self.gsd_m, self.reach_m, self.range
        if lam == 0 or potential is None:
            return plan(
                w,
                self.start,
                self.goal,
                gsd,
                self.landmarks,
                length_price=lam,
                keep_potential=lam == 0 and w.size >= POTENTIAL_NODES,
                reach_m=reach,
                known_range=known,
            )
        back = plan(
            w,
            self.goal,
            self.start,
            gsd,
            self.landmarks,
            length_price=lam,
            potential=potential,
            reach_m=reach,
            known_range=known,
        )
        return replace(back, path=back.path[::-1].copy())


@contextmanager
def _helpers(threads: int) -> Iterator[ThreadPoolExecutor | None]:
    """Threads beside this one for :meth:`PricedSearch.many` (None: this thread alone)."""
    if threads < 2:
        yield None
        return
    with ThreadPoolExecutor(max_workers=threads - 1) as pool:
        yield pool


def _length_price(w: FloatArray) -> float:
    """A ``lam`` so large that length dominates risk (the shortest path, risk breaking ties)."""
    finite = w[np.isfinite(w)]
    return float(finite.max()) * 1e3


@dataclass(frozen=True)
class Budgeted:
    """The least-risk path found within a length limit, and how close to optimal it is."""

    best: Candidate
    limit_m: float
    lower_bound: float
    """No path of length <= ``limit_m`` costs less than this (Lagrangian bound, raised by the
    gap-closing search)."""
    searches: int
    labels: int = 0
    """Labels the gap-closing search created (0: it did not run)."""

    @property
    def gap_pct(self) -> float:
        """How much more ``best`` costs than the bound, at most what it loses to the optimum."""
        lb = self.lower_bound
        return 100.0 * (self.best.cost - lb) / lb if lb > 0 else 0.0

    @property
    def binding(self) -> bool:
        """Whether the budget changed the route (the least-risk path was too long): a length
        price was needed, or the least-risk path within reach of the limit may not be the
        least-risk path of all (:attr:`PlanResult.cut`)."""
        r = self.best.result
        return self.best.lam > 0 or r.cut < r.cost


def within_length(  # noqa: PLR0913
    w: FloatArray,
    start: Pixel,
    goal: Pixel,
    gsd_m: float,
    limit_m: float,
    landmarks: Landmarks | None = None,
    *,
    gap: float = BUDGET_GAP,
    max_searches: int = MAX_SEARCHES,
    max_labels: int | None = None,
    search: PricedSearch | None = None,
    price: float | None = None,
    keeps: Callable[[Candidate], bool] | None = None,
) -> Budgeted:
    """The least-risk path from ``start`` to ``goal`` whose length is at most ``limit_m``.

    Lagrangian bisection until the best path is within ``gap`` of the bound (or after
    ``max_searches`` searches), then, if more is left, the gap-closing search of
    :mod:`saferoute.bidirectional` down to ``gap`` (0: exact) with up to ``max_labels`` labels
    (0: none). ``search``: the searches of an earlier budget between the same two pixels
    on the same ``w``, reused (their paths bound and bracket this budget too). ``price``: a
    length price to try first when the least-risk path is too long (the one that bound a
    similar budget: a replan's previous one), instead of growing from the mean weight.
    ``keeps``: whether a path keeps the budget (by default, its length is at most ``limit_m``);
    a stricter test (a replan's, on the simplified path it would fly) picks the paths that
    pass it, while the bound stays the one for ``limit_m``.

    Raises
    ------
    NoRouteError
        Even the shortest passable path is longer than ``limit_m`` (its length is named).
    """
    if not (math.isfinite(limit_m) and limit_m > 0):
        raise InputError(f"the length limit must be a positive number of metres, got {limit_m}")
    if search is None:
        # no path within the budget leaves the ellipse it can reach: the searches stay in it
        solve = PricedSearch(w, start, goal, gsd_m, landmarks, reach_m=limit_m)
    elif search.w is w and search.start == start and search.goal == goal:
        if search.reach_m is not None and search.reach_m < limit_m:
            raise InputError(
                f"the search given reaches {search.reach_m:.0f} m, less than the budget's"
                f" {limit_m:.0f} m"
            )
        solve = search
    else:
        raise InputError("the search given is for another map or other ends")
    if keeps is None:

        def keeps(c: Candidate) -> bool:
            return c.length_m <= limit_m

    before = solve.searches
    best, bound, bound_lam = _bisect(solve, limit_m, keeps, price, gap, max_searches)
    labels = 0
    if max_labels is None:
        max_labels = bidirectional.MAX_LABELS
    if max_labels > 0 and best.cost - bound > max(gap, 1e-9) * bound:
        t0 = time.perf_counter()
        cl = bidirectional.close_gap(
            w, start, goal, gsd_m, limit_m, bound_lam, best.cost, max_labels, gap
        )
        labels = cl.labels
        bound = max(bound, cl.lower_bound)
        if cl.path is not None:
            r = PlanResult(cl.path, cl.cost, cl.labels, time.perf_counter() - t0)
            closed = Candidate(
                r, best.lam, path_cost(w, cl.path, gsd_m), path_length_m(cl.path, gsd_m)
            )
            if keeps(closed):
                best = closed
    return Budgeted(best, limit_m, min(bound, best.cost), max(1, solve.searches - before), labels)


def _bisect(  # noqa: PLR0912, PLR0913, PLR0915
    solve: PricedSearch,
    limit_m: float,
    keeps: Callable[[Candidate], bool],
    price: float | None,
    gap: float,
    max_searches: int,
) -> tuple[Candidate, float, float]:
    """:func:`within_length`'s Lagrangian bisection: the best path that keeps the budget, the
    bound and the price that gave it."""
    w, start, goal, gsd_m = solve.w, solve.start, solve.goal, solve.gsd_m
    before = solve.searches
    top = _length_price(w)

    def too_long() -> NoRouteError:
        # the shortest passable path, out of reach too, to name its length
        shortest = PricedSearch(w, start, goal, gsd_m, solve.landmarks)(top)
        if shortest.length_m <= limit_m:  # (a stricter ``keeps`` than the length)
            return NoRouteError(
                f"no route keeps the budget: even the shortest passable path"
                f" ({shortest.length_m:.0f} m) fails its test"
            )
        return NoRouteError(
            f"no route is short enough: the shortest passable path is {shortest.length_m:.0f} m,"
            f" the budget allows {limit_m:.0f} m"
        )

    def lower(c: Candidate) -> float:  # weak duality: no path within the limit costs less
        return c.cost + c.lam * (c.length_m - limit_m)

    try:
        c0 = solve(0.0)
    except NoRouteError:
        if solve.reach_m is None:
            raise
        raise too_long() from None
    if keeps(c0):
        return c0, c0.cost, 0.0
    # what earlier budgets found between the same ends bounds and brackets this one too
    known = list(solve.found.values())
    bound, bound_lam = max((lower(c), c.lam) for c in known)
    fits = [c for c in known if keeps(c)]
    best: Candidate | None = min(fits, key=lambda c: c.cost) if fits else None
    c_short = min(fits, key=lambda c: c.lam) if fits else None
    # the bracket's long end: the dearest too-long path below the cheapest fitting one
    c_long = max(
        (c for c in known if not keeps(c) and (c_short is None or c.lam < c_short.lam)),
        key=lambda c: c.lam,
    )
    lo = c_long.lam
    if c_short is not None:
        hi = c_short.lam
    elif price is not None and price > lo:
        hi = price
    else:  # the min-risk path's mean weight, or 4x the dearest price known to be too low
        hi = 4.0 * lo if lo > 0 else max(c0.cost / c0.length_m, 1e-12)
    # x4 once, then straight to the shortest path (an infeasible budget costs 4 searches,
    # not a dozen)
    ladder = sorted({min(hi, top), min(4.0 * hi, top), top})
    while best is None:
        if not ladder:
            raise too_long()
        try:
            c = solve(ladder.pop(0))
        except NoRouteError:  # (only out of reach: the least-risk path is within it)
            raise too_long() from None
        if lower(c) > bound:
            bound, bound_lam = lower(c), c.lam
        if keeps(c):
            best = c_short = c
        else:
            c_long = c
    # the bracket: the last too-long path (price lo) and the last fitting one (price hi);
    # the next price is where their two lines C + lam L cross, the best bound the two allow
    # (Handler and Zang): a search there either finds a point below both lines, which
    # narrows the bracket, or proves that the bound is the Lagrangian dual's optimum
    long_c, short_c = c_long, c_short
    assert short_c is not None
    lo, hi = long_c.lam, short_c.lam
    steps = 0  # prices tried (a price already searched for another budget costs nothing)
    while (
        solve.searches - before < max_searches
        and steps < 2 * max_searches
        and best.cost - bound > gap * bound
        and hi - lo > 1e-9 * hi
    ):
        if long_c.length_m <= short_c.length_m:
            break  # (a stricter ``keeps`` than the length) no crossing to search at
        mid = (short_c.cost - long_c.cost) / (long_c.length_m - short_c.length_m)
        if not lo < mid < hi:
            # the lines cross at a price already searched (a tie, up to rounding): the
            # bound there is the best the two allow, the dual optimum
            break
        c = solve(mid)
        steps += 1
        if lower(c) > bound:
            bound, bound_lam = lower(c), c.lam
        line = short_c.cost + mid * short_c.length_m
        if c.cost + mid * c.length_m >= line * (1 - 1e-12):
            break  # nothing below the crossing: the bound is the dual optimum
        if keeps(c):
            hi, short_c = c.lam, c
            if c.cost < best.cost:
                best = c
        else:
            lo, long_c = c.lam, c
    return best, bound, bound_lam


def supported_front(
    w: FloatArray,
    start: Pixel,
    goal: Pixel,
    gsd_m: float,
    k: int,
    landmarks: Landmarks | None = None,
    threads: int = 2,
) -> list[Candidate]:
    """Up to ``k`` distinct paths on the risk-vs-length front, least risk first.

    The first is the least-risk path, the second (when ``k >= 2``) the shortest path (risk
    breaking ties), the others supported points between them, the widest gap split first.
    Each is strictly better than the others for some length price ``lam``, so no path in the
    list is dominated by another (longer *and* riskier).
    """
    if not (isinstance(k, int) and 1 <= k <= 10):
        raise InputError(f"alternatives must be a whole number from 1 to 10, got {k!r}")
    solve = PricedSearch(w, start, goal, gsd_m, landmarks)
    if k == 1:
        return [solve(0.0)]
    with _helpers(threads) as pool:
        a, b = solve.many([0.0, _length_price(w)], pool)
        if b.length_m >= a.length_m or b.cost <= a.cost:
            return [a]  # one path is both the shortest and the least risky
        points = [a, b]
        segments = [(a, b)]
        while len(points) < k and segments:
            segments.sort(key=lambda ab: ab[1].cost - ab[0].cost, reverse=True)
            batch = segments[: max(1, min(threads, k - len(points)))]
            segments = segments[len(batch) :]
            lams = [(q.cost - p.cost) / (p.length_m - q.length_m) for p, q in batch]
            for (p, q), lam, c in zip(batch, lams, solve.many(lams, pool), strict=True):
                here = c.cost + lam * c.length_m
                line = p.cost + lam * p.length_m
                if here < line * (1 - 1e-9) and p.length_m > c.length_m > q.length_m:
                    points.append(c)
                    segments += [(p, c), (c, q)]
    return sorted(points, key=lambda c: c.cost)
