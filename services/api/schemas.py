"""Request and response bodies. Requests are strict: coordinates must be JSON numbers
(``false`` or ``"60.1"`` is refused, not read as 0.0 or 60.1) and unknown fields are errors."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from saferoute import sora, timing
from saferoute.classes import Weights
from saferoute.errors import InputError
from saferoute.fence import MAX_BUFFER_M, MIN_BUFFER_M
from saferoute.geo import MAX_GSD_M, MIN_GSD_M, BBox
from saferoute.mission import MAX_ALTITUDE_M, MAX_SPEED_MPS
from saferoute.obstacles import DEFAULT_CLEARANCE_M, DEFAULT_LATERAL_M, MAX_MARGIN_M
from saferoute.population import RiskModel
from services.core.records import SideState
from services.core.settings import Source
from services.core.status import Status

Lat = Annotated[float, Field(strict=True, ge=-90.0, le=90.0, description="latitude [deg]")]
Lon = Annotated[float, Field(strict=True, ge=-180.0, le=180.0, description="longitude [deg]")]
Num = Annotated[float, Field(strict=True)]

HELSINKI_BBOX: dict[str, Any] = {
    "south": 60.1665,
    "west": 24.9365,
    "north": 60.1715,
    "east": 24.9455,
}


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class LatLonIn(Strict):
    lat: Lat
    lon: Lon


class BBoxIn(Strict):
    """WGS84 box [deg]; south < north, west < east (no antimeridian crossing)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [HELSINKI_BBOX]})

    south: Num
    west: Num
    north: Num
    east: Num

    @model_validator(mode="after")
    def _valid_box(self) -> BBoxIn:
        try:
            self.to_bbox()
        except InputError as exc:
            raise ValueError(str(exc)) from None
        return self

    def to_bbox(self) -> BBox:
        return BBox(self.south, self.west, self.north, self.east)


class WeightsIn(Strict):
    """Cost multiplier per ground class (0.01 .. 1e6); omitted classes keep the defaults."""

    safe: Num | None = None
    neutral: Num | None = None
    danger: Num | None = None
    nodata: Num | None = None

    @model_validator(mode="after")
    def _valid_weights(self) -> WeightsIn:
        try:
            self.to_weights()
        except InputError as exc:
            raise ValueError(str(exc)) from None
        return self

    def to_weights(self) -> Weights:
        return Weights(**{k: v for k, v in self.model_dump().items() if v is not None})


class MapRequest(Strict):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [{"bbox": HELSINKI_BBOX, "gsd_m": 1.0, "source": "osm-extracts"}]
        },
    )

    bbox: BBoxIn
    gsd_m: Annotated[float, Field(strict=True, ge=MIN_GSD_M, le=MAX_GSD_M)] | None = Field(
        default=None, description="metres per pixel; default: the server's (1.0)"
    )
    source: Source | None = Field(
        default=None,
        description="osm-extracts, overpass or imagery (the server's provider, when it has "
        "one); default: the server's (osm-extracts)",
    )
    weights: WeightsIn | None = None


class UasIn(Strict):
    """The airframe, for the SORA 2.5 iGRC (defaults: a small multirotor)."""

    dimension_m: Annotated[float, Field(strict=True, gt=0.0, le=100.0)] = Field(
        default=sora.DEFAULT_DIMENSION_M, description="max characteristic dimension [m]"
    )
    max_speed_mps: Annotated[float, Field(strict=True, gt=0.0, le=500.0)] = Field(
        default=sora.DEFAULT_MAX_SPEED_MPS, description="the UA's maximum speed [m/s]"
    )

    def to_uas(self) -> sora.Uas:
        return sora.Uas(self.dimension_m, self.max_speed_mps)


ZoneSetRef = Annotated[str, Field(pattern=r"^zns-[0-9a-f]{32}$", description="a zone_set_id")]
ZoneIdent = Annotated[str, Field(min_length=1, max_length=200, description="a zone's id")]
Margin = Annotated[float, Field(strict=True, ge=0.0, le=MAX_MARGIN_M)]


class MissionRequest(Strict):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "start": {"lat": 60.1680, "lon": 24.9380},
                    "goal": {"lat": 60.1702, "lon": 24.9440},
                    "altitude_m": 50.0,
                    "speed_mps": 8.0,
                }
            ]
        },
    )

    start: LatLonIn
    goal: LatLonIn
    bbox: BBoxIn | None = Field(
        default=None, description="map area; default: start and goal padded and snapped to a grid"
    )
    altitude_m: Annotated[float, Field(strict=True, gt=0.0, le=MAX_ALTITUDE_M)] = Field(
        default=50.0, description="metres above home (MAVLink frame 3, GLOBAL_RELATIVE_ALT)"
    )
    speed_mps: Annotated[float, Field(strict=True, gt=0.0, le=MAX_SPEED_MPS)] = Field(
        default=8.0, description="ground speed [m/s]"
    )
    weights: WeightsIn | None = None
    gsd_m: Annotated[float, Field(strict=True, ge=MIN_GSD_M, le=MAX_GSD_M)] | None = None
    source: Source | None = None
    zones: list[ZoneSetRef] = Field(
        default_factory=list,
        max_length=20,
        description="your zone sets (POST /v1/zones) the route keeps, besides the server's",
    )
    authorisations: list[ZoneIdent] = Field(
        default_factory=list,
        max_length=200,
        description="REQ_AUTHORISATION zones (ids) you hold an authorisation for",
    )
    departure: str | None = Field(
        default=None,
        max_length=64,
        description="take-off time, ISO 8601 with a zone (default: when it is planned); "
        "zone schedules and the population's hour depend on it",
    )
    clearance_m: Margin = Field(
        default=DEFAULT_CLEARANCE_M, description="metres kept above obstacles"
    )
    lateral_m: Margin = Field(
        default=DEFAULT_LATERAL_M, description="metres kept beside obstacles too tall to fly over"
    )
    risk: RiskModel = Field(
        default="classes",
        description="weights: the class map's, people exposed per metre flown, or the "
        "classes scaled by the density",
    )
    uas: UasIn | None = None
    max_igrc: (
        Annotated[int, Field(strict=True, ge=sora.IGRC_RANGE[0], le=sora.IGRC_RANGE[1])] | None
    ) = Field(default=None, description="plan only where the SORA 2.5 iGRC stays at most this")
    max_detour_pct: Annotated[float, Field(strict=True, ge=0.0, le=500.0)] | None = Field(
        default=None, description="the least-risk route at most this % longer than the line"
    )
    alternatives: Annotated[int, Field(strict=True, ge=1, le=5)] = Field(
        default=1, description="up to this many routes on the risk-vs-length front"
    )

    @model_validator(mode="after")
    def _valid_rules(self) -> MissionRequest:
        try:
            self.departure_time()
            uas = (self.uas or UasIn()).to_uas()
            uas.column  # noqa: B018 -- refuses a UA beyond SORA's table
            if self.max_igrc is not None:
                sora.max_density_for(self.max_igrc, uas)
        except InputError as exc:
            raise ValueError(str(exc)) from None
        return self

    def departure_time(self) -> datetime | None:
        return None if self.departure is None else timing.parse_departure(self.departure)


class BatchRequest(Strict):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "missions": [
                        {
                            "start": {"lat": 60.1680, "lon": 24.9380},
                            "goal": {"lat": 60.1702, "lon": 24.9440},
                        },
                        {
                            "start": {"lat": 60.1690, "lon": 24.9400},
                            "goal": {"lat": 60.1670, "lon": 24.9450},
                        },
                    ]
                }
            ]
        },
    )

    missions: list[MissionRequest] = Field(min_length=1)


# ---------------------------------------------------------------------------- responses


class MapAccepted(BaseModel):
    map_id: str
    status: Status
    links: dict[str, str]


class MapView(BaseModel):
    map_id: str
    status: Status
    stage: str | None
    progress: float = Field(ge=0.0, le=1.0)
    error: str | None
    source: str | None
    source_name: str | None
    source_version: str | None
    bbox: list[float] | None
    gsd_m: float | None
    weights: dict[str, float] | None
    metadata: dict[str, Any] | None
    builds: int
    sizes: dict[str, int]
    landmarks: SideState | None = Field(
        default=None,
        description="once finished, the landmark table's state: built in the background "
        "after the map; missions plan without it (exact, slower) until it is ready; absent: "
        "too large for one, or its build failed (landmarks_error)",
    )
    landmarks_progress: float | None = Field(default=None, ge=0.0, le=1.0)
    landmarks_error: str | None = None
    created_at: float | None
    finished_at: float | None
    links: dict[str, str]


class MapGeoref(BaseModel):
    map_id: str
    width: int
    height: int
    gsd_m: float
    bbox: list[float] = Field(description="south, west, north, east [deg] around the grid")
    base_rgb: list[int] = Field(description="the grey that weights.png is drawn over")
    to_pixel: list[float] = Field(
        description="a..f: col = a*lon + b*lat + c, row = d*lon + e*lat + f"
    )
    to_lonlat: list[float] = Field(
        description="a..f: lon = a*col + b*row + c, lat = d*col + e*row + f"
    )
    max_error_m: float = Field(description="largest miss of the affine transforms [m]")


class LegendEntry(BaseModel):
    label: str
    rgba: list[int] = Field(description="red, green, blue, alpha 0-255, as in the picture")


LayerName = Literal["obstacles", "population"]
"""The companion layers a map may have a picture of (``/v1/maps/{id}/layers/<name>.png``)."""


class MapLayer(BaseModel):
    name: LayerName
    url: str = Field(description="the layer's picture; its query parameters are listed")
    unit: str
    parameters: dict[str, str] = Field(description="query parameter -> what it sets")
    hourly: bool = Field(description="population: whether the hour changes the picture")
    legend: list[LegendEntry]
    source: dict[str, Any] = Field(description="where the layer comes from (its metadata)")


class MapLayers(BaseModel):
    map_id: str
    layers: list[MapLayer] = Field(description="the layers this map has (none: built without)")


class MissionAccepted(BaseModel):
    mission_id: str
    map_id: str
    status: Status
    created: bool = Field(description="false when the same mission already existed")
    links: dict[str, str]


class MissionSummary(BaseModel):
    mission_id: str
    status: Status
    stage: str | None
    progress: float
    error: str | None
    map_id: str | None
    created_at: float | None
    finished_at: float | None


class Alternative(BaseModel):
    index: int = Field(description="0: the recommended (primary) route")
    receipt: dict[str, Any]
    links: dict[str, str] = Field(description="format (geojson, kml, plan, ...) -> its file")


class MissionView(MissionSummary):
    request: dict[str, Any] | None
    receipt: dict[str, Any] | None
    started_at: float | None
    links: dict[str, str]
    alternatives: list[Alternative] = Field(
        default_factory=list,
        description="every route planned (index 0 the primary), once finished; one entry "
        "when the request asked for one",
    )
    chosen: int = Field(
        default=0, description="the route served as route.<format> and uploaded (POST choice)"
    )


class ChoiceRequest(Strict):
    alternative: Annotated[int, Field(strict=True, ge=0)]


class MissionList(BaseModel):
    items: list[MissionSummary]
    next_cursor: str | None


class BatchAccepted(BaseModel):
    batch_id: str
    mission_ids: list[str]
    created: int = Field(description="missions that did not exist before")


class BatchView(BaseModel):
    batch_id: str
    status: Status
    total: int
    counts: dict[str, int] = Field(description="missions queued, running, finished, failed")
    progress: float = Field(ge=0.0, le=1.0, description="share of the missions that ended")
    created_at: float | None
    started_at: float | None
    finished_at: float | None
    missions: list[MissionSummary] = Field(description="the page asked for with ?missions=N")
    next_cursor: int | None


class ReplayAccepted(BaseModel):
    replay_id: str
    mission_id: str
    status: Status
    created: bool


class ReplayView(BaseModel):
    replay_id: str
    mission_id: str
    status: Status
    stage: str | None
    progress: float
    error: str | None
    request: dict[str, Any]
    metrics: dict[str, Any] | None
    created_at: float | None
    finished_at: float | None


class ZoneSetAccepted(BaseModel):
    zone_set_id: str
    summary: dict[str, Any] = Field(
        description="counts by restriction, active now, bbox [S, W, N, E], warnings"
    )
    links: dict[str, str]


class ZoneSetView(ZoneSetAccepted):
    features: dict[str, Any] = Field(description="the zones as a GeoJSON FeatureCollection")


class Health(BaseModel):
    status: Literal["ok"]


class Ready(BaseModel):
    ready: bool
    redis: bool
    workers: dict[str, int]
    detail: str | None = None


class UploadRequest(Strict):
    vehicle: Annotated[
        str,
        Field(
            pattern=r"^[a-z0-9][a-z0-9_-]{0,31}$",
            description="a vehicle named in the server's settings (GET /v1/vehicles)",
        ),
    ]
    fence: Annotated[bool, Field(strict=True)] = True
    """Also upload the geofence corridor (inclusion polygon, mission_type FENCE)."""
    fence_buffer_m: Annotated[float, Field(strict=True, ge=MIN_BUFFER_M, le=MAX_BUFFER_M)] = 20.0
    """Half-width of the corridor around the route [m]."""


class UploadAccepted(BaseModel):
    upload_id: str
    mission_id: str
    vehicle: str
    status: Status
    created: bool
    links: dict[str, str]


class JobView(BaseModel):
    """A request that is one job: its status, and its result once finished."""

    status: Status
    stage: str | None
    progress: float
    error: str | None
    request: dict[str, Any]
    result: dict[str, Any] | None
    created_at: float | None
    finished_at: float | None


class UploadView(JobView):
    upload_id: str
    """``result``: the vehicle (ids, autopilot), items uploaded and verified by read-back."""


class VehicleList(BaseModel):
    vehicles: list[str]


class CheckAccepted(BaseModel):
    check_id: str
    map_id: str
    status: Status
    created: bool
    links: dict[str, str]


class CheckView(JobView):
    check_id: str
    """``result``: legs (cost, length, share per class), riskiest legs, totals, limit
    violations, and the least-risk route between the same home and goal with the saving."""
