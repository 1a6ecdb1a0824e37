"""``/v1/maps``: class maps in the shared cache."""

from __future__ import annotations

from typing import Annotated, get_args

from fastapi import APIRouter, HTTPException, Path, Query, Response, status

from saferoute import mapfile, population, sora
from saferoute.errors import InputError
from saferoute.export import preview
from saferoute.export.preview import GREY, overlay_png
from saferoute.geo import LatLon, affine_approximation
from saferoute.mapfile import ClassMap
from saferoute.mission import MAX_ALTITUDE_M
from saferoute.obstacles import (
    DEFAULT_CLEARANCE_M,
    DEFAULT_LATERAL_M,
    MAX_MARGIN_M,
    ObstacleConstraint,
)
from saferoute.population import DayType
from services.api import convert
from services.api.deps import BlobsDep, RedisDep, SettingsDep, TenantDep, blob_bytes
from services.api.errors import invalid
from services.api.schemas import (
    LayerName,
    LegendEntry,
    MapAccepted,
    MapGeoref,
    MapLayer,
    MapLayers,
    MapRequest,
    MapView,
)
from services.core import maps, quotas, usage
from services.core.blobs import BlobStore
from services.core.mapcache import CACHE
from services.core.maps import MapState
from services.core.settings import Settings
from services.core.status import FINISHED

router = APIRouter(prefix="/maps", tags=["maps"])

MapId = Annotated[str, Path(pattern=r"^map-[0-9a-f]{32}$", examples=["map-" + "0" * 32])]


def links(map_id: str, source: str | None = None) -> dict[str, str]:
    base = f"/v1/maps/{map_id}"
    out = {
        "self": base,
        "classes_tif": f"{base}/classes.tif",
        "layers_tif": f"{base}/layers.tif",
        "preview_png": f"{base}/preview.png",
        "weights_png": f"{base}/weights.png",
        "georef": f"{base}/georef",
        "layers": f"{base}/layers",
    }
    if source == "imagery":
        out["satellite_tif"] = f"{base}/satellite.tif"
    return out


@router.post("", status_code=status.HTTP_202_ACCEPTED, response_model=MapAccepted)
def create_map(
    req: MapRequest, conn: RedisDep, settings: SettingsDep, tenant: TenantDep
) -> MapAccepted:
    """Build a class map, or find it in the cache (then ``status`` is ``finished`` at once).

    The map id is the content address of (source version, bbox, gsd, class rules, weights):
    identical requests get the same id and share one build. A build this request starts
    counts against the tenant's quotas, and the map towards its stored-bytes quota (429 with
    Retry-After beyond them).
    """
    spec = convert.map_spec(conn, settings, req)
    quotas.admit_map_builds(conn, settings, tenant, [spec.map_id])
    usage.charge_maps(conn, settings, [(tenant, spec)])
    state = maps.ensure(conn, settings, spec)
    return MapAccepted(
        map_id=state.map_id, status=state.status, links=links(state.map_id, spec.source)
    )


def _state(conn: RedisDep, map_id: str) -> MapState:
    state = maps.read(conn, map_id)
    if state is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no map {map_id}")
    return state


@router.get("/{map_id}", response_model=MapView)
def get_map(map_id: MapId, conn: RedisDep) -> MapView:
    """Status (``queued``, ``running``, ``finished``, ``failed``), stage, progress and,
    once built, the map's metadata (grid, source, class shares)."""
    s = _state(conn, map_id)
    spec = s.spec
    return MapView(
        map_id=s.map_id,
        status=s.status,
        stage=s.stage,
        progress=s.progress,
        error=s.error,
        source=spec.source if spec else None,
        source_name=spec.source_name if spec else None,
        source_version=spec.source_version if spec else None,
        bbox=list(spec.bbox) if spec else None,
        gsd_m=spec.gsd_m if spec else None,
        weights=spec.weights if spec else None,
        metadata=s.meta,
        builds=s.builds,
        sizes=s.sizes,
        landmarks=s.landmarks,
        landmarks_progress=s.landmarks_progress,
        landmarks_error=s.landmarks_error,
        created_at=s.created_at,
        finished_at=s.finished_at,
        links=links(s.map_id, spec.source if spec else None),
    )


def _not_tiled(s: MapState) -> None:
    """404 for what a tiled (city-wide) map does not offer: it is held as tiles only."""
    if "tiles" in s.blobs:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND,
            f"map {s.map_id} is a tiled city-wide map (over this server's single-file limit): "
            "its class raster, layers and map pictures are not offered for tiled maps; "
            "its preview.png and its missions' route files are",
        )


def _stored(conn: RedisDep, store: BlobStore, map_id: str, name: str) -> bytes:
    s = _state(conn, map_id)
    if s.status != FINISHED:
        raise HTTPException(status.HTTP_409_CONFLICT, f"map {map_id} is {s.status}, not finished")
    if name != "preview":
        _not_tiled(s)
    digest = s.blobs.get(name)
    if digest is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"map {map_id} has no {name} layer")
    return blob_bytes(store, digest)


def _class_map(conn: RedisDep, settings: Settings, map_id: str) -> ClassMap:
    """The decoded map: the process's copy (:data:`services.core.mapcache.CACHE`, shared
    with the route files rendered on first request), read from the blob store once."""
    s = _state(conn, map_id)
    if s.status != FINISHED:
        raise HTTPException(status.HTTP_409_CONFLICT, f"map {map_id} is {s.status}, not finished")
    _not_tiled(s)
    loaded = CACHE.get(conn, settings, map_id, landmarks=False)
    if loaded is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"the files of map {map_id} are gone")
    return loaded.cmap


def _blob(
    conn: RedisDep, store: BlobStore, map_id: str, name: str, media_type: str, filename: str
) -> Response:
    return _file(_stored(conn, store, map_id, name), media_type, filename)


def _file(data: bytes, media_type: str, filename: str) -> Response:
    return Response(
        data,
        media_type=media_type,
        headers={"Content-Disposition": f'inline; filename="{filename}"'},
    )


@router.get(
    "/{map_id}/classes.tif",
    response_class=Response,
    responses={200: {"content": {"image/tiff": {}}}},
)
def get_classes(map_id: MapId, conn: RedisDep, store: BlobsDep) -> Response:
    """The class raster as a Cloud-Optimized GeoTIFF (uint8 codes, see docs/classes.md)."""
    media = "image/tiff; application=geotiff; profile=cloud-optimized"
    # a map with companion layers (obstacles, population) is stored as a bundle: its COG
    cog, _ = mapfile.split_bytes(_stored(conn, store, map_id, "classes"))
    return _file(cog, media, f"{map_id}.tif")


@router.get(
    "/{map_id}/layers.tif",
    response_class=Response,
    responses={200: {"content": {"image/tiff": {}}}},
)
def get_layers(map_id: MapId, conn: RedisDep, store: BlobsDep) -> Response:
    """The map's companion layers (obstacle heights [m], population components
    [people/km^2]; float32 bands named by their descriptions), the file ``saferoute map``
    writes beside the class map: save it as ``<name>.layers.tif`` next to ``<name>.tif``.
    404 for a map without layers."""
    _, layers = mapfile.split_bytes(_stored(conn, store, map_id, "classes"))
    if layers is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"map {map_id} has no companion layers")
    return _file(layers, "image/tiff; application=geotiff", f"{map_id}.layers.tif")


@router.get(
    "/{map_id}/preview.png",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}}},
)
def get_preview(map_id: MapId, conn: RedisDep, store: BlobsDep) -> Response:
    """The classes in colour: grey nodata, green safe, beige neutral, red danger."""
    return _blob(conn, store, map_id, "preview", "image/png", f"{map_id}.png")


@router.get(
    "/{map_id}/weights.png",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}}},
)
def get_weights(map_id: MapId, conn: RedisDep, settings: SettingsDep) -> Response:
    """The weight map as a layer for a grey base (RGBA, one pixel per map pixel): danger red,
    safe green, neutral transparent, no data dark. Drawn in map pixels: see ``georef``."""
    data = overlay_png(_class_map(conn, settings, map_id).classes)
    # a map never changes under its content-addressed id
    cache = {"Cache-Control": "private, max-age=86400, immutable"}
    return Response(data, media_type="image/png", headers=cache)


@router.get("/{map_id}/georef", response_model=MapGeoref)
def get_georef(map_id: MapId, conn: RedisDep, settings: SettingsDep) -> MapGeoref:
    """How to draw over the map in its pixels: size, GSD, the grey base colour and affine
    transforms between (lon, lat) and continuous (col, row) (pixel centres at integers)."""
    grid = _class_map(conn, settings, map_id).grid
    fit = affine_approximation(grid)
    bbox = grid.bbox()
    return MapGeoref(
        map_id=map_id,
        width=grid.width,
        height=grid.height,
        gsd_m=grid.gsd_m,
        bbox=[bbox.south, bbox.west, bbox.north, bbox.east],
        base_rgb=list(GREY),
        to_pixel=list(fit.to_pixel),
        to_lonlat=list(fit.to_lonlat),
        max_error_m=fit.max_error_m,
    )


@router.get(
    "/{map_id}/satellite.tif",
    response_class=Response,
    responses={200: {"content": {"image/tiff": {}}}},
)
def get_satellite(map_id: MapId, conn: RedisDep, store: BlobsDep) -> Response:
    """The satellite mosaic of an ``imagery`` map: an RGB COG on the class map's grid."""
    s = _state(conn, map_id)
    if s.spec is not None and s.spec.source != "imagery":
        raise HTTPException(
            status.HTTP_404_NOT_FOUND,
            f"map {map_id} comes from {s.spec.source}: only imagery maps have a satellite layer",
        )
    media = "image/tiff; application=geotiff; profile=cloud-optimized"
    return _blob(conn, store, map_id, "satellite", media, f"{map_id}-satellite.tif")


# ---------------------------------------------------------------------------- layers

LAYERS: tuple[str, ...] = get_args(LayerName)
_IMMUTABLE = {"Cache-Control": "private, max-age=86400, immutable"}
"""A layer's picture depends on the map (content-addressed) and the query only."""


def _population_legend() -> list[LegendEntry]:
    return [
        LegendEntry(label=f"{name} {population.UNIT}", rgba=list(rgba))
        for name, rgba in zip(sora.BAND_NAMES, preview.POPULATION_RGBA, strict=True)
    ]


@router.get("/{map_id}/layers", response_model=MapLayers)
def list_layers(map_id: MapId, conn: RedisDep, settings: SettingsDep) -> MapLayers:
    """The companion layers of the map that can be drawn over it (``obstacles``,
    ``population``), each with its picture's URL, query parameters and legend."""
    cmap = _class_map(conn, settings, map_id)
    base = f"/v1/maps/{map_id}/layers"
    out = []
    if "obstacles" in cmap.layers:
        alpha = round(255 * preview.OBSTACLE_ALPHA)
        out.append(
            MapLayer(
                name="obstacles",
                url=f"{base}/obstacles.png",
                unit="m",
                parameters={
                    "altitude_m": "flight altitude above take-off [m]",
                    "clearance_m": f"vertical clearance [m], default {DEFAULT_CLEARANCE_M:g}",
                    "lateral_m": f"lateral margin [m], default {DEFAULT_LATERAL_M:g}",
                    "start_lat, start_lon": "take-off point (with a terrain layer: tops are "
                    "counted from its ground; default: each obstacle's own ground)",
                },
                hourly=False,
                legend=[
                    LegendEntry(
                        label="too tall for the flight (with clearance and lateral margin)",
                        rgba=[*preview.OBSTACLE_PURPLE, alpha],
                    )
                ],
                source=dict(cmap.layers["obstacles"].meta),
            )
        )
    if population.has_population(cmap):
        out.append(
            MapLayer(
                name="population",
                url=f"{base}/population.png",
                unit=population.UNIT,
                parameters={
                    "hour": "local hour 0-23 (the map's time zone)",
                    "day": f"day type, one of {', '.join(population.DAY_TYPES)}",
                },
                hourly=population.is_hourly(cmap),
                legend=_population_legend(),
                source=population.source(cmap),
            )
        )
    return MapLayers(map_id=map_id, layers=out)


def _layer_map(conn: RedisDep, settings: Settings, map_id: str, name: str) -> ClassMap:
    if name not in LAYERS:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND,
            f"no layer {name!r}: the layers are {', '.join(LAYERS)}",
        )
    cmap = _class_map(conn, settings, map_id)
    have = population.has_population(cmap) if name == "population" else name in cmap.layers
    if not have:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND,
            f"map {map_id} has no {name} layer (it was built without one; see its /layers)",
        )
    return cmap


@router.get(
    "/{map_id}/layers/{name}.png",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}}},
)
def get_layer_png(
    map_id: MapId,
    name: str,
    conn: RedisDep,
    settings: SettingsDep,
    hour: Annotated[int, Query(ge=0, le=23)] = 12,
    day: DayType = "weekday",
    altitude_m: Annotated[float, Query(gt=0, le=MAX_ALTITUDE_M)] = 50.0,
    clearance_m: Annotated[float, Query(ge=0, le=MAX_MARGIN_M)] = DEFAULT_CLEARANCE_M,
    lateral_m: Annotated[float, Query(ge=0, le=MAX_MARGIN_M)] = DEFAULT_LATERAL_M,
    start_lat: Annotated[float | None, Query(ge=-90, le=90)] = None,
    start_lon: Annotated[float | None, Query(ge=-180, le=180)] = None,
) -> Response:
    """A layer as a picture to lay over the map, in map pixels like ``weights.png`` (RGBA,
    one pixel per map pixel, see ``georef``).

    ``population``: people/km^2 at a local ``hour`` on a ``day`` type, coloured by the rows of
    SORA's Table 2 (legend in ``/layers``). ``obstacles``: the pixels a flight at
    ``altitude_m`` may not enter -- obstacle top + ``clearance_m`` above the altitude, grown
    by ``lateral_m`` -- the planner's own rule.
    """
    cmap = _layer_map(conn, settings, map_id, name)
    if name == "population":
        rgba = preview.population_rgba(population.density_at(cmap, day, hour))
    else:
        if (start_lat is None) != (start_lon is None):
            raise invalid(("query", "start_lat"), "give start_lat and start_lon together")
        start = None
        if start_lat is not None and start_lon is not None:
            try:
                start = cmap.grid.pixel_of(LatLon(start_lat, start_lon), "start")
            except InputError as exc:
                raise invalid(("query", "start_lat"), str(exc)) from None
        rule = ObstacleConstraint(clearance_m, lateral_m)
        envelope = rule.envelope_at(cmap, altitude_m, start)
        assert envelope is not None  # the layer is there
        rgba = preview.obstacles_rgba(envelope)
    return Response(preview.rgba_png(rgba), media_type="image/png", headers=_IMMUTABLE)
