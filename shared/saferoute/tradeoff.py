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
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from saferoute import bidirectional
from saferoute.errors import InputError, NoRouteError
from saferoute.planner import SQRT2, Landmarks, PlanResult, path_cost, plan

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


class PricedSearch:
    """Exact searches on ``w + lam`` between two pixels, each price searched once.

    The first search at ``lam = 0`` keeps its potential (costs from the start, exact where it
    settled them); every later search runs from the goal back to the start with that
    potential plus ``lam`` x the distance as its heuristic, a far tighter bound than the
    landmarks alone (the path is reversed; costs are symmetric). Every result is kept
    (:attr:`found`), so that budgets tried one after another between the same two pixels
    (:func:`within_length` with ``search``) share their searches."""

    def __init__(
        self,
        w: FloatArray,
        start: Pixel,
        goal: Pixel,
        gsd_m: float,
        landmarks: Landmarks | None,
    ) -> None:
        self.w, self.start, self.goal, self.gsd_m, self.landmarks = w, start, goal, gsd_m, landmarks
        self.potential: FloatArray | None = None
        self.found: dict[float, Candidate] = {}
        """The candidates found so far, by length price."""
        self.searches = 0
        """Searches made (a price asked again is not searched again)."""

    def __call__(self, lam: float) -> Candidate:
        known = self.found.get(lam)
        if known is not None:
            return known
        w, gsd = self.w, self.gsd_m
        if lam == 0:
            r = plan(w, self.start, self.goal, gsd, self.landmarks, keep_potential=True)
            self.potential = r.potential
            r = replace(r, potential=None)
        elif self.potential is None:
            r = plan(w + lam, self.start, self.goal, gsd, self.landmarks, length_price=lam)
        else:
            back = plan(
                w + lam,
                self.goal,
                self.start,
                gsd,
                self.landmarks,
                length_price=lam,
                potential=self.potential,
            )
            r = replace(back, path=back.path[::-1].copy())
        c = Candidate(r, lam, path_cost(w, r.path, gsd), path_length_m(r.path, gsd))
        self.found[lam] = c
        self.searches += 1
        return c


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
        """Whether the budget changed the route (the least-risk path was too long)."""
        return self.best.lam > 0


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
) -> Budgeted:
    """The least-risk path from ``start`` to ``goal`` whose length is at most ``limit_m``.

    Lagrangian bisection until the best path is within ``gap`` of the bound (or after
    ``max_searches`` searches), then, if more is left, the gap-closing search of
    :mod:`saferoute.bidirectional` down to ``gap`` (0: exact) with up to ``max_labels`` labels
    (0: none). ``search``: the searches of an earlier budget between the same two pixels
    on the same ``w``, reused (their paths bound and bracket this budget too).

    Raises
    ------
    NoRouteError
        Even the shortest passable path is longer than ``limit_m`` (its length is named).
    """
    if not (math.isfinite(limit_m) and limit_m > 0):
        raise InputError(f"the length limit must be a positive number of metres, got {limit_m}")
    if search is None:
        solve = PricedSearch(w, start, goal, gsd_m, landmarks)
    elif search.w is w and search.start == start and search.goal == goal:
        solve = search
    else:
        raise InputError("the search given is for another map or other ends")
    before = solve.searches
    c0 = solve(0.0)
    if c0.length_m <= limit_m:
        return Budgeted(c0, limit_m, c0.cost, max(1, solve.searches - before))
    # what earlier budgets found between the same ends bounds and brackets this one too
    known = list(solve.found.values())
    bound, bound_lam = max((c.cost + c.lam * (c.length_m - limit_m), c.lam) for c in known)
    fits = [c for c in known if c.length_m <= limit_m]
    best: Candidate | None = min(fits, key=lambda c: c.cost) if fits else None
    lo, hi = 0.0, max(c0.cost / c0.length_m, 1e-12)  # the min-risk path's mean weight
    c_long, c_short = c0, best
    if best is not None:
        c_short = min(fits, key=lambda c: c.lam)
        c_long = max(
            (c for c in known if c.length_m > limit_m and c.lam < c_short.lam),
            key=lambda c: c.lam,
        )
        lo, hi = c_long.lam, c_short.lam
    top = _length_price(w)
    grown = 0
    while best is None:
        c = solve(hi)
        grown += 1
        if c.cost + c.lam * (c.length_m - limit_m) > bound:
            bound, bound_lam = c.cost + c.lam * (c.length_m - limit_m), c.lam
        if c.length_m <= limit_m:
            best = c_short = c
        elif hi >= top:
            raise NoRouteError(
                f"no route is short enough: the shortest passable path is {c.length_m:.0f} m, "
                f"the budget allows {limit_m:.0f} m"
            )
        else:
            # x4 twice, then straight to the shortest path (an infeasible budget costs 4
            # searches, not a dozen)
            lo, hi, c_long = hi, (hi * 4.0 if grown < 2 else top), c
    # the bracket: the last too-long path (price lo) and the last fitting one (price hi);
    # the next price is where their two lines C + lam L cross, the best bound the two allow
    # (Handler and Zang): a search there either finds a point below both lines, which
    # narrows the bracket, or proves that the bound is the Lagrangian dual's optimum
    long_c, short_c = c_long, c_short
    assert short_c is not None
    steps = 0  # prices tried (a price already searched for another budget costs nothing)
    while (
        solve.searches - before < max_searches
        and steps < 2 * max_searches
        and best.cost - bound > gap * bound
        and hi - lo > 1e-9 * hi
    ):
        mid = (short_c.cost - long_c.cost) / (long_c.length_m - short_c.length_m)
        if not lo < mid < hi:
            # the lines cross at a price already searched (a tie, up to rounding): the
            # bound there is the best the two allow, the dual optimum
            break
        c = solve(mid)
        steps += 1
        if c.cost + c.lam * (c.length_m - limit_m) > bound:
            bound, bound_lam = c.cost + c.lam * (c.length_m - limit_m), c.lam
        line = short_c.cost + mid * short_c.length_m
        if c.cost + mid * c.length_m >= line * (1 - 1e-12):
            break  # nothing below the crossing: the bound is the dual optimum
        if c.length_m <= limit_m:
            hi, short_c = c.lam, c
            if c.cost < best.cost:
                best = c
        else:
            lo, long_c = c.lam, c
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
            best = Candidate(
                r, best.lam, path_cost(w, cl.path, gsd_m), path_length_m(cl.path, gsd_m)
            )
    return Budgeted(best, limit_m, min(bound, best.cost), solve.searches - before, labels)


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
    with ThreadPoolExecutor(max_workers=max(1, threads)) as pool:
        if k == 1:
            return [solve(0.0)]
        a, b = pool.map(solve, [0.0, _length_price(w)])
        if b.length_m >= a.length_m or b.cost <= a.cost:
            return [a]  # one path is both the shortest and the least risky
        points = [a, b]
        segments = [(a, b)]
        while len(points) < k and segments:
            segments.sort(key=lambda ab: ab[1].cost - ab[0].cost, reverse=True)
            batch = segments[: min(threads, k - len(points))]
            segments = segments[len(batch) :]
            lams = [(q.cost - p.cost) / (p.length_m - q.length_m) for p, q in batch]
            for (p, q), lam, c in zip(batch, lams, pool.map(solve, lams), strict=True):
                here = c.cost + lam * c.length_m
                line = p.cost + lam * p.length_m
                if here < line * (1 - 1e-9) and p.length_m > c.length_m > q.length_m:
                    points.append(c)
                    segments += [(p, c), (c, q)]
    return sorted(points, key=lambda c: c.cost)
