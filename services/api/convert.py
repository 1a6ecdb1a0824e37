"""Requests -> specs: defaults filled in, the map source resolved, errors located."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from redis import Redis

from saferoute.classes import Weights
from saferoute.errors import InputError
from saferoute.geo import BBox, LatLon
from services.api.errors import invalid
from services.api.schemas import MapRequest, MissionRequest, UasIn, WeightsIn
from services.core import blobs, quotas, sources, zonesets
from services.core.missions import MissionSpec
from services.core.settings import Settings
from services.core.sources import ExtractInfo, MapSpec


def default_bbox(start: LatLon, goal: LatLon, settings: Settings) -> BBox:
    """Start and goal padded by ``mission_pad_m``, grown outwards to a ``bbox_snap_deg`` grid so
    that missions near each other share one cached map."""
    box = BBox.around([start, goal], settings.mission_pad_m)
    step = settings.bbox_snap_deg
    if not step:
        return box
    return BBox(
        round(max(math.floor(box.south / step) * step, -85.0), 7),
        round(max(math.floor(box.west / step) * step, -180.0), 7),
        round(min(math.ceil(box.north / step) * step, 85.0), 7),
        round(min(math.ceil(box.east / step) * step, 180.0), 7),
    )


def _weights(w: WeightsIn | None) -> dict[str, float]:
    weights: dict[str, float] = (w.to_weights() if w is not None else Weights()).to_dict()
    return weights


def map_spec(
    conn: Redis,
    settings: Settings,
    req: MapRequest,
    loc: Sequence[str | int] = ("body",),
    extracts: list[ExtractInfo] | None = None,
) -> MapSpec:
    try:
        return sources.resolve(
            conn,
            settings,
            req.source or settings.default_source,
            req.bbox.to_bbox(),
            req.gsd_m or settings.default_gsd_m,
            _weights(req.weights),
            extracts=extracts,
        )
    except InputError as exc:
        raise invalid([*loc, "bbox"], str(exc)) from None


RULE_FIELDS = frozenset(
    {
        "zones",
        "authorisations",
        "departure",
        "clearance_m",
        "lateral_m",
        "risk",
        "uas",
        "max_igrc",
        "max_detour_pct",
        "alternatives",
    }
)
"""The request's fields :func:`flight_rules` reads (with the map's population layers)."""


class Specs:
    """Mission specs of one request's missions (one, or a batch's thousands), sharing what
    they have in common: missions asking for the same map get one :class:`MapSpec` (resolved,
    and its id computed, once) and missions with the same rules on the same map one rules
    dict (zone sets looked up once). Errors name the first mission that has them."""

    def __init__(
        self,
        conn: Redis,
        settings: Settings,
        tenant: str,
        extracts: list[ExtractInfo] | None = None,
    ) -> None:
        self.conn, self.settings, self.tenant, self.extracts = conn, settings, tenant, extracts
        self._maps: dict[tuple[Any, ...], MapSpec] = {}
        self._rules: dict[tuple[str, str], dict[str, Any]] = {}

    def spec(self, req: MissionRequest, loc: Sequence[str | int] = ("body",)) -> MissionSpec:
        settings = self.settings
        start = LatLon(req.start.lat, req.start.lon)
        goal = LatLon(req.goal.lat, req.goal.lon)
        source = req.source or settings.default_source
        gsd_m = req.gsd_m or settings.default_gsd_m
        weights = req.weights.model_dump_json() if req.weights is not None else ""
        try:
            bbox = req.bbox.to_bbox() if req.bbox else default_bbox(start, goal, settings)
            key = (source, bbox.south, bbox.west, bbox.north, bbox.east, gsd_m, weights)
            spec = self._maps.get(key)
            if spec is None:
                spec = sources.resolve(
                    self.conn,
                    settings,
                    source,
                    bbox,
                    gsd_m,
                    _weights(req.weights),
                    extracts=self.extracts,
                )
                self._maps[key] = spec
        except InputError as exc:
            raise invalid([*loc, "bbox"], str(exc)) from None
        rules_key = (spec.map_id, req.model_dump_json(include=set(RULE_FIELDS)))
        rules = self._rules.get(rules_key)
        if rules is None:
            rules = flight_rules(self.conn, settings, req, self.tenant, spec, loc)
            self._rules[rules_key] = rules
        return MissionSpec(
            (start.lat, start.lon),
            (goal.lat, goal.lon),
            req.altitude_m,
            req.speed_mps,
            spec,
            self.tenant,
            rules,
        )


def mission_spec(
    conn: Redis,
    settings: Settings,
    req: MissionRequest,
    tenant: str,
    loc: Sequence[str | int] = ("body",),
    extracts: list[ExtractInfo] | None = None,
) -> MissionSpec:
    """The spec of one mission (a batch's: :class:`Specs`)."""
    return Specs(conn, settings, tenant, extracts).spec(req, loc)


def flight_rules(
    conn: Redis,
    settings: Settings,
    req: MissionRequest,
    tenant: str,
    spec: MapSpec,
    loc: Sequence[str | int] = ("body",),
) -> dict[str, Any]:
    """The mission's rules as the worker reads them (:mod:`services.worker.planning`): the
    zone sets by digest (the tenant's, then the server's), and every option with its
    default filled in, so that the mission's id covers them."""
    try:
        refs = zonesets.references(conn, settings, tenant, req.zones)
    except zonesets.UnknownZoneSetError as exc:
        raise invalid([*loc, "zones", exc.index], str(exc)) from None
    if req.authorisations:
        try:
            found = zonesets.zones_of(settings, refs)
            known = {z.identifier for z in found if z.restriction == "REQ_AUTHORISATION"}
        except blobs.BlobMissingError:
            raise invalid(
                [*loc, "zones"], "a zone set's file is gone from the store: upload it again"
            ) from None
        for i, ident in enumerate(req.authorisations):
            if ident not in known:
                raise invalid(
                    [*loc, "authorisations", i],
                    f"authorisation {ident!r} names no REQ_AUTHORISATION zone of the mission's "
                    f"zone sets ({len(known)}: {', '.join(sorted(known)[:10]) or 'none'}"
                    f"{', ...' if len(known) > 10 else ''})",
                )
    if not spec.has_population:
        for field, needed in (("risk", req.risk != "classes"), ("max_igrc", req.max_igrc)):
            if needed:
                raise invalid(
                    [*loc, field],
                    f"source {spec.source!r} maps have no population layers; risk "
                    "people/blend and max_igrc need a map from OSM (osm-extracts, overpass)",
                )
    departure = req.departure_time()
    uas = (req.uas or UasIn()).to_uas()
    return {
        "zones": refs,
        "authorisations": sorted(set(req.authorisations)),
        "departure": departure.isoformat() if departure else None,
        "clearance_m": req.clearance_m,
        "lateral_m": req.lateral_m,
        "risk": req.risk,
        "uas": {"dimension_m": uas.dimension_m, "max_speed_mps": uas.max_speed_mps},
        "max_igrc": req.max_igrc,
        "max_detour_pct": req.max_detour_pct,
        "alternatives": req.alternatives,
    }


def catalogue(
    conn: Redis, settings: Settings, requests: Sequence[MissionRequest]
) -> list[ExtractInfo]:
    """The extracts catalogue, read once for a whole batch (empty when no request needs it)."""
    if any((r.source or settings.default_source) == "osm-extracts" for r in requests):
        return sources.published_extracts(conn)
    return []


def admit(conn: Redis, settings: Settings, tenant: str, specs: Sequence[MissionSpec]) -> None:
    """Count the missions and the map builds they start against the tenant's quotas, or
    refuse them all (:class:`quotas.QuotaError`, a 429) before anything is filed."""
    quotas.admit_map_builds(conn, settings, tenant, [s.map.map_id for s in specs])
    quotas.admit(conn, settings, tenant, "missions", [s.mission_id for s in specs])
