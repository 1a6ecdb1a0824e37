"""The flight's rules from its options: one place that turns what a pilot asks for (margins,
zones, authorisations, a ground risk class, a risk model) into the planner's constraints and
weights. The CLI (``plan``, ``check``) and the HTTP service's worker both call it, so each rule
is built the same way wherever a route is planned.

- obstacles: always (:class:`~saferoute.obstacles.ObstacleConstraint`; a map without an
  obstacle layer has nothing to keep off);
- zones: the zones given (already read: files, OSM advisory zones, a service's zone sets),
  and the authorisations held (:class:`~saferoute.ZoneConstraint`);
- ground risk: when the map has population layers (:class:`~saferoute.groundrisk.GroundRisk`;
  ``max_igrc`` makes the ground above that class impassable), and the weights of the risk
  model (:func:`saferoute.population.risk_weights`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime

import numpy as np
import numpy.typing as npt

from saferoute import obstacles, population, sora
from saferoute.constraints import Constraint
from saferoute.errors import InputError
from saferoute.fence import DEFAULT_BUFFER_M
from saferoute.groundrisk import DEFAULT_CELL_M, GroundRisk
from saferoute.mapfile import ClassMap
from saferoute.population import RiskModel
from saferoute.zones import DEFAULT_MARGIN_M, Zone, ZoneConstraint
from saferoute.zones.constraint import DEFAULT_CONDITIONAL_FACTOR, DEFAULT_WINDOW_FACTOR


@dataclass(frozen=True)
class RuleOptions:
    """What a flight's rules depend on besides the map and the route's ends."""

    clearance_m: float = obstacles.DEFAULT_CLEARANCE_M
    """Kept above obstacles [m]."""
    lateral_m: float = obstacles.DEFAULT_LATERAL_M
    """Kept beside obstacles too tall to fly over [m]."""
    zones: tuple[Zone, ...] = ()
    authorisations: frozenset[str] = frozenset()
    """REQ_AUTHORISATION zones (ids) the operator holds an authorisation for."""
    zone_margin_m: float = DEFAULT_MARGIN_M
    conditional_factor: float = DEFAULT_CONDITIONAL_FACTOR
    window_factor: float = DEFAULT_WINDOW_FACTOR
    risk: RiskModel = "classes"
    max_igrc: int | None = None
    uas: sora.Uas = field(default_factory=sora.Uas)
    ground_risk_buffer_m: float | None = None
    """``None``: the 1:1 rule (as wide as the altitude)."""
    assessment_cell_m: float = DEFAULT_CELL_M

    def __post_init__(self) -> None:
        obstacles.check_margins(self.clearance_m, self.lateral_m)
        if self.risk not in population.RISK_MODELS:
            raise InputError(
                f"risk model must be one of {', '.join(population.RISK_MODELS)}, got {self.risk!r}"
            )
        if self.max_igrc is not None:
            sora.max_density_for(self.max_igrc, self.uas)  # validates it

    @property
    def needs_population(self) -> bool:
        """Whether these options need a map with population layers."""
        return self.max_igrc is not None or self.risk != "classes"


@dataclass(frozen=True)
class FlightRules:
    """The planner's inputs for one flight: its constraints and the weight map."""

    constraints: tuple[Constraint, ...]
    weights: npt.NDArray[np.float64] | None
    """``None``: the map's class weights."""
    zone_rule: ZoneConstraint | None
    """The zone rule among ``constraints``, for the files (zones drawn, ``.plan`` exclusions)."""
    risk: RiskModel = "classes"

    @property
    def keeps_landmarks(self) -> bool:
        """Whether landmarks built on the class weights stay valid lower bounds: the weights
        are the classes' or pointwise above them (``blend``); not under ``people``."""
        return self.weights is None or self.risk != "people"


def obstacle_rule(opts: RuleOptions) -> obstacles.ObstacleConstraint:
    return obstacles.ObstacleConstraint(opts.clearance_m, opts.lateral_m)


def zone_rule(opts: RuleOptions) -> ZoneConstraint | None:
    """The zone rule (none without zones or authorisations)."""
    if not opts.zones and not opts.authorisations:
        return None
    return ZoneConstraint(
        opts.zones,
        opts.authorisations,
        margin_m=opts.zone_margin_m,
        conditional_factor=opts.conditional_factor,
        window_factor=opts.window_factor,
    )


def ground_risk(
    opts: RuleOptions,
    cmap: ClassMap,
    corridor_m: float = DEFAULT_BUFFER_M,
    map_name: str = "the map",
    *,
    planning: bool = True,
) -> GroundRisk | None:
    """The ground-risk constraint (None: the map has no population layers, and the options
    need none). ``planning=False`` (a check): no maximum class, the receipt only.

    Raises
    ------
    InputError
        The options need population layers (``risk`` people/blend, ``max_igrc``) and the map
        has none.
    """
    if not population.has_population(cmap):
        if planning and opts.needs_population:
            raise InputError(
                f"{map_name} has no population layers (--risk people|blend and "
                "--max-igrc need them); build it again with saferoute map"
            )
        return None
    return GroundRisk(
        opts.uas,
        corridor_m,
        opts.ground_risk_buffer_m,
        opts.assessment_cell_m,
        opts.max_igrc if planning else None,
        opts.risk if planning else "classes",
    )


def for_flight(
    opts: RuleOptions,
    cmap: ClassMap,
    altitude_m: float,
    departure: datetime,
    corridor_m: float = DEFAULT_BUFFER_M,
    map_name: str = "the map",
) -> FlightRules:
    """Every rule of a flight at ``altitude_m`` taking off at ``departure``, in the order the
    receipt lists them: obstacles, zones, ground risk; and the weights of the risk model.

    Raises
    ------
    InputError
        See :func:`ground_risk`.
    """
    zone = zone_rule(opts)
    rules: list[Constraint] = [obstacle_rule(opts), *([zone] if zone is not None else [])]
    ground = ground_risk(opts, cmap, corridor_m, map_name)
    if ground is None:
        return FlightRules(tuple(rules), None, zone)
    weights = population.risk_weights(
        cmap,
        opts.risk,
        departure,
        dimension_m=opts.uas.dimension_m,
        smooth_m=altitude_m if opts.ground_risk_buffer_m is None else opts.ground_risk_buffer_m,
    )
    return FlightRules((*rules, ground), weights, zone, opts.risk)
