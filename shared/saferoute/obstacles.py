"""Obstacle heights on the map grid, and the clearance envelope no route may enter.

The map's ``obstacles`` layer (:class:`~saferoute.mapfile.Layer`, metres) holds, per pixel, the
top of the tallest obstacle above its ground, 0 where there is none. It is built either

- from OSM (:func:`from_osm`, the rules in ``docs/obstacles.md``): ``height`` (units "45 m",
  "120 ft"), else ``building:levels`` x :data:`LEVEL_M` + the roof, ``building:part`` pieces
  (a building's top is the highest of its parts), towers, masts, chimneys, cranes and power
  towers (nodes get a disc of a documented radius), and :data:`DEFAULT_BUILDING_HEIGHT_M` for
  a building nobody measured; or
- from a surface model (:func:`from_rasters`): ``DSM - DTM`` reprojected onto the grid so
  that no obstacle shrinks; the terrain becomes the ``terrain`` layer.

:class:`ObstacleConstraint` turns the layer into the planner's hard rule (see
:mod:`saferoute.constraints`): a pixel whose obstacle top plus the vertical clearance reaches
above the flight altitude is impassable, and so is every pixel within the lateral margin of it.
Altitudes are metres above the take-off point; with a ``terrain`` layer, obstacle tops are
counted from the take-off point's ground, so rising ground raises them.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import rasterio
import shapely
from affine import Affine
from rasterio.errors import RasterioError
from rasterio.warp import Resampling, reproject

from saferoute import discs, memo
from saferoute.classes import NODATA
from saferoute.constraints import Flight
from saferoute.distance import (
    Near,
    Window,
    covers,
    distance_px,
    distance_within,
    near_pixels,
    window,
)
from saferoute.errors import DataError, InputError
from saferoute.geo import Grid
from saferoute.lines import densify
from saferoute.mapbuild import _fill, _is_building, _number, _to_pixels, underground
from saferoute.mapfile import ClassMap, Layer
from saferoute.osm import Feature

RULES_VERSION = "osm-obstacles/1"
"""Names the OSM height rules below; stored in the layer's meta."""

LEVEL_M = 3.0
"""Height of one storey [m] (``building:levels``, ``roof:levels``)."""
ROOF_M = 3.0
"""Roof on top of the storeys when neither ``roof:height`` nor ``roof:levels`` says [m]."""
DEFAULT_BUILDING_HEIGHT_M = 30.0
"""Top of a building with no height, levels or parts [m]: nine storeys and a roof, taller than
9 in 10 of the Helsinki sample's buildings that do carry levels (see ``docs/obstacles.md``)."""
MAX_HEIGHT_M = 1000.0
"""A height tag above this (or not above 0) is not believed; the next rule applies."""
_BAND_PX = 1 << 20
"""Pixels per band of rows when a whole-map test is made band by band (fits in cache)."""

OBJECTS: dict[str, tuple[float, float]] = {
    "man_made=tower": (30.0, 5.0),
    "man_made=mast": (50.0, 5.0),
    "man_made=chimney": (40.0, 4.0),
    "man_made=crane": (50.0, 30.0),
    "power=tower": (35.0, 6.0),
}
"""Structures that are obstacles whatever else is tagged: ``(height [m] when untagged, radius
[m] of the disc a node stands for)``. A crane node's disc covers the sweep of its jib."""
POINT_RADIUS_M = 3.0
"""Radius of the disc of any other node with a ``height`` (a pole, a statue) [m]."""

WAY_KEYS = frozenset({"building", "building:part", "man_made", "power", "height", "est_height"})
"""Tag keys of the ways and areas read for obstacles."""
NODE_KEYS = frozenset({"man_made", "power", "height", "est_height"})
"""Tag keys of the nodes read for obstacles."""

DEFAULT_CLEARANCE_M = 10.0
"""Vertical distance kept above every obstacle top [m]."""
DEFAULT_LATERAL_M = 5.0
"""Horizontal distance kept from every obstacle too tall to fly over [m]."""
Pixels = tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]
"""Rows and columns of some pixels of the map (``array[pixels]``: their values)."""
Where = Window | Pixels
"""A window of the map or some of its pixels."""
NEAREST_PAD_PX = 64
"""Pad of the first window :func:`nearest_too_tall` looks in around the line [px]."""

_LENGTH = re.compile(r"~?\s*(\d+(?:\.\d+)?)\s*(m|metres?|meters?|ft|feet|')?")
_FEET = re.compile(r"(\d+(?:\.\d+)?)\s*(?:'|ft)\s*(\d+(?:\.\d+)?)\s*(?:\"|in)")


def parse_height(text: str | None) -> float | None:
    """A height tag in metres: ``45``, ``45 m``, ``45,5``, ``120 ft``, ``12'6"``; ``None`` if
    absent, unreadable or not in (0, :data:`MAX_HEIGHT_M`]."""
    if text is None:
        return None
    s = text.strip().lower().replace(",", ".")
    if m := _LENGTH.fullmatch(s):
        value = float(m.group(1)) * (0.3048 if m.group(2) in ("ft", "feet", "'") else 1.0)
    elif m := _FEET.fullmatch(s):
        value = (float(m.group(1)) + float(m.group(2)) / 12) * 0.3048
    else:
        return None
    return value if 0.0 < value <= MAX_HEIGHT_M else None


def _object(tags: Mapping[str, str]) -> str | None:
    for key in ("man_made", "power"):
        name = f"{key}={tags.get(key)}"
        if name in OBJECTS:
            return name
    return None


def _levels(tags: Mapping[str, str], key: str) -> float | None:
    n = _number(tags.get(key))
    return n if n is not None and 0 < n <= 300 else None


def feature_height(tags: Mapping[str, str], default_building_m: float) -> tuple[float, str] | None:
    """The top of one feature above its ground [m] and the rule that gave it, or ``None`` when
    the feature is no obstacle (see ``docs/obstacles.md``; parts are :func:`from_osm`'s)."""
    if underground(tags):
        return None
    height = parse_height(tags.get("height"))
    rule = "height"
    if height is None:
        height, rule = parse_height(tags.get("est_height")), "est_height"
    building = _is_building(tags)
    if height is None and building and (levels := _levels(tags, "building:levels")):
        # levels count from the ground like height does (building:min_level is inside them)
        roof = parse_height(tags.get("roof:height"))
        if roof is None:
            roof_levels = _levels(tags, "roof:levels")
            roof = ROOF_M if roof_levels is None else roof_levels * LEVEL_M
        height, rule = levels * LEVEL_M + roof, "building:levels"
    if height is None and (obj := _object(tags)):
        height, rule = OBJECTS[obj][0], f"default {obj}"
    if height is None and building:
        height, rule = default_building_m, "default building"
    if height is None:
        return None
    # min_height is the bottom of a floating part: never a gap to fly through, but a top
    # written below it is a mistake, and the part is at least a storey tall
    bottom = parse_height(tags.get("min_height"))
    if bottom is not None and height < bottom + LEVEL_M:
        height, rule = bottom + LEVEL_M, f"{rule}, raised to min_height + a storey"
    return height, rule


def from_osm(
    features: Sequence[Feature],
    grid: Grid,
    default_building_m: float = DEFAULT_BUILDING_HEIGHT_M,
) -> Layer:
    """The ``obstacles`` layer from OSM features (areas and nodes; lines are not obstacles).

    A building outline with no height of its own takes the highest of the ``building:part``
    areas inside it; a pixel holds the highest feature that covers it (shapes grown by half a
    pixel: a pixel an obstacle touches counts).
    """
    check_default(default_building_m)
    tops: list[float] = []
    shapes: list[Any] = []
    radii: list[float] = []
    rules: Counter[str] = Counter()
    outlines: list[int] = []  # indexes of outlines on the default, which parts may replace
    parts: list[tuple[Any, float]] = []
    for f in features:
        if f.kind == "line":
            continue
        measured = "height" in f.tags or "est_height" in f.tags
        if f.kind == "point" and not (_object(f.tags) or measured):
            continue  # a building=entrance node and the like: the outline is the obstacle
        got = feature_height(f.tags, default_building_m)
        if got is None:
            continue
        height, rule = got
        if f.kind == "point":
            obj = _object(f.tags)
            radii.append(OBJECTS[obj][1] if obj else POINT_RADIUS_M)
        else:
            radii.append(0.0)
            if f.tags.get("building:part", "no") != "no" and not rule.startswith("default"):
                parts.append((f.geometry.representative_point(), height))
            elif rule == "default building":
                outlines.append(len(tops))
        tops.append(height)
        shapes.append(f.geometry)
        rules[rule] += 1
    if outlines and parts:
        tree = shapely.STRtree([p for p, _ in parts])
        for i in outlines:
            inside = tree.query(shapes[i], predicate="contains")
            if len(inside):
                tops[i] = max(parts[j][1] for j in inside)
                rules["default building"] -= 1
                rules["highest building:part"] += 1
    values = np.zeros(grid.shape, dtype=np.float32)
    if shapes:
        px = _to_pixels(np.array(shapes, dtype=object), grid)
        r_px = np.array(radii) / grid.gsd_m
        disc = r_px > 0
        px[disc] = shapely.buffer(px[disc], r_px[disc], quad_segs=8)
        margin = 2.0 + float(r_px.max())
        px = shapely.clip_by_rect(px, -margin, -margin, grid.width + margin, grid.height + margin)
        heights = np.array(tops, dtype=np.float32)
        # lowest first: a taller shape painted later wins where they overlap
        for h in np.unique(heights):
            _fill(values, px[heights == h], float(h), shrink_px=0.0)
    meta = {
        "source": "osm",
        "rules_version": RULES_VERSION,
        "level_m": LEVEL_M,
        "roof_m": ROOF_M,
        "default_building_m": float(default_building_m),
        "objects": {k: {"height_m": h, "radius_m": r} for k, (h, r) in OBJECTS.items()},
        "point_radius_m": POINT_RADIUS_M,
        "features_by_rule": {k: v for k, v in sorted(rules.items()) if v},
        "max_m": round(float(values.max()), 2),
    }
    return Layer(values, "m", meta)


def check_default(default_building_m: float) -> float:
    if not (math.isfinite(default_building_m) and 0 <= default_building_m <= MAX_HEIGHT_M):
        raise InputError(
            f"--building-height-default must be 0-{MAX_HEIGHT_M:g} m, got {default_building_m!r}"
        )
    return default_building_m


# ---------------------------------------------------------------------------- DSM / DTM


def _on_grid(path: Path, grid: Grid, resampling: Resampling, what: str) -> npt.NDArray[np.float32]:
    """Band 1 of the GeoTIFF at ``path`` on ``grid`` (any CRS), NaN where it has no data."""
    out = np.full(grid.shape, np.nan, dtype=np.float32)
    try:
        with rasterio.open(path) as src:
            if src.crs is None:
                raise InputError(f"{what} {path.name} has no CRS; a georeferenced GeoTIFF needed")
            reproject(
                source=rasterio.band(src, 1),
                destination=out,
                src_nodata=src.nodata,
                dst_transform=Affine.from_gdal(*grid.geotransform),
                dst_crs=rasterio.crs.CRS.from_wkt(grid.crs_wkt),
                dst_nodata=np.nan,
                resampling=resampling,
            )
    except RasterioError as exc:
        raise DataError(f"cannot read {what} {path}: {exc}") from None
    return out


def _grow(values: npt.NDArray[np.float32], op: str) -> npt.NDArray[np.float32]:
    """A 3 x 3 maximum (``"max"``) or minimum: a source pixel that only partly overlaps a map
    pixel still counts there, whatever pixel centre the resampling looked at."""
    kernel = np.ones((3, 3), np.uint8)
    fill = -np.inf if op == "max" else np.inf
    v = np.where(np.isnan(values), fill, values).astype(np.float32)
    out = cv2.dilate(v, kernel) if op == "max" else cv2.erode(v, kernel)
    out[np.isnan(values)] = np.nan  # no data stays no data
    return np.asarray(out, dtype=np.float32)


def from_rasters(
    grid: Grid,
    classes: npt.NDArray[np.uint8],
    dsm: Path | None,
    dtm: Path | None,
    osm: Layer,
) -> dict[str, Layer]:
    """The ``obstacles`` layer from a surface model, and with ``dtm`` the ``terrain`` layer.

    ``dsm`` alone is read as heights above ground (a normalised DSM); with ``dtm`` the heights
    are ``DSM - DTM`` (DSM resampled by maximum, DTM by minimum, each grown by a pixel, so no
    obstacle shrinks). Where the DSM has no data the OSM heights ``osm`` stay. ``dtm`` alone
    keeps the OSM heights and adds the terrain. ``terrain`` is the DTM's elevation [m, its
    vertical datum], bilinear.

    Raises
    ------
    InputError
        A DSM alone that holds elevations, not heights; a DTM that does not cover the map.
    DataError
        A file rasterio cannot read.
    """
    data = classes != NODATA
    layers: dict[str, Layer] = {}
    meta: dict[str, Any] = {}
    ground = None
    if dtm is not None:
        terrain = _on_grid(dtm, grid, Resampling.bilinear, "DTM")
        covered = float(np.mean(np.isfinite(terrain[data]))) if data.any() else 1.0
        if covered < 1.0:
            raise InputError(
                f"DTM {dtm.name} covers {100 * covered:.1f} % of the map; the terrain must be "
                "known everywhere a route may fly: give a DTM covering the whole bbox"
            )
        terrain = np.where(np.isfinite(terrain), terrain, np.nanmin(terrain)).astype(np.float32)
        layers["terrain"] = Layer(terrain, "m", {"source": dtm.name, "resampling": "bilinear"})
        ground = _grow(_on_grid(dtm, grid, Resampling.min, "DTM"), "min")
        meta["dtm"] = dtm.name
    if dsm is None:
        layers["obstacles"] = osm
        return layers
    surface = _grow(_on_grid(dsm, grid, Resampling.max, "DSM"), "max")
    if ground is None:
        known = surface[np.isfinite(surface) & data]
        if known.size and float(np.percentile(known, 1)) > 5.0:
            raise InputError(
                f"DSM {dsm.name} looks like elevations, not heights above ground (its lowest "
                f"1 % is at {float(np.percentile(known, 1)):.1f} m): give --dtm DTM.tif too, "
                "or a normalised DSM"
            )
        heights = surface
    else:
        heights = surface - np.where(np.isfinite(ground), ground, np.nanmin(ground))
    has = np.isfinite(heights)
    coverage = float(np.mean(has[data])) if data.any() else 1.0
    if coverage == 0.0:
        raise InputError(
            f"DSM {dsm.name} has no data on this map (does it cover the bbox, in its CRS?)"
        )
    values = np.where(has, np.clip(heights, 0.0, MAX_HEIGHT_M), osm.values).astype(np.float32)
    meta.update(
        {
            "source": "dsm",
            "dsm": dsm.name,
            "heights": "DSM - DTM" if dtm is not None else "DSM read as heights above ground",
            "resampling": "DSM maximum, DTM minimum, each grown by one pixel",
            "dsm_coverage": round(coverage, 6),
            "elsewhere": "OSM heights" if coverage < 1.0 else None,
            "osm": osm.meta,
            "max_m": round(float(values.max()), 2),
        }
    )
    layers["obstacles"] = Layer(values, "m", meta)
    return layers


@dataclass(frozen=True)
class ObstacleSource:
    """What ``saferoute map`` records as obstacles (a :class:`~saferoute.mapbuild.LayerSource`):
    OSM heights with ``default_building_m``, or a DSM (and DTM) when given."""

    default_building_m: float = DEFAULT_BUILDING_HEIGHT_M
    dsm: Path | None = None
    dtm: Path | None = None
    keys: frozenset[str] = field(default=WAY_KEYS, init=False)
    node_keys: frozenset[str] = field(default=NODE_KEYS, init=False)

    def __post_init__(self) -> None:
        check_default(self.default_building_m)
        for what, path in (("DSM", self.dsm), ("DTM", self.dtm)):
            if path is not None and not Path(path).is_file():
                raise InputError(f"{what} {path}: no such file (a GeoTIFF is needed)")

    def build(self, features: Sequence[Feature], cmap: ClassMap) -> dict[str, Layer]:
        osm = from_osm(features, cmap.grid, self.default_building_m)
        if self.dsm is None and self.dtm is None:
            return {"obstacles": osm}
        return from_rasters(cmap.grid, cmap.classes, self.dsm, self.dtm, osm)


# ---------------------------------------------------------------------------- the envelope


MAX_MARGIN_M = 500.0
"""The largest clearance or lateral margin [m] a flight may ask for."""


def check_margins(clearance_m: float, lateral_m: float) -> None:
    for name, v in (("--clearance-m", clearance_m), ("--lateral-m", lateral_m)):
        if not (math.isfinite(v) and 0 <= v <= MAX_MARGIN_M):
            raise InputError(f"{name} must be 0-{MAX_MARGIN_M:g} m, got {v!r}")


def tops(
    cmap: ClassMap,
    start: tuple[int, int] | None,
    window: Where = (slice(None), slice(None)),
) -> npt.NDArray[np.float64] | None:
    """Obstacle tops above the take-off point's ground [m] (``None``: no obstacles layer), on
    the whole map, a ``window`` of it or some pixels (their rows and columns).

    With a ``terrain`` layer the ground's rise from the take-off pixel ``start`` is added: a
    flight at a fixed altitude above take-off has less room over rising ground. ``start``
    ``None``: altitudes above the terrain (terrain following), the heights themselves.
    """
    layer = cmap.layers.get("obstacles")
    if layer is None:
        return None
    top = layer.values[window].astype(np.float64)
    terrain = cmap.layers.get("terrain")
    if terrain is not None and start is not None:
        top += terrain.values[window] - float(terrain.values[start])
    return top


def _tops(cmap: ClassMap, start: tuple[int, int] | None, window: Where) -> npt.NDArray[np.float64]:
    top = tops(cmap, start, window)
    assert top is not None, "the caller checked the map has an obstacles layer"
    return top


@dataclass(frozen=True)
class ObstacleConstraint:
    """Keep ``clearance_m`` above and ``lateral_m`` beside every obstacle (key ``obstacles``).

    Impassable: every pixel within ``lateral_m`` (a disc) of a pixel whose obstacle top plus
    ``clearance_m`` is above the flight altitude. A map without an ``obstacles`` layer blocks
    nothing, and its receipt section says the obstacles are not known.
    """

    clearance_m: float = DEFAULT_CLEARANCE_M
    lateral_m: float = DEFAULT_LATERAL_M
    key: str = "obstacles"

    def __post_init__(self) -> None:
        check_margins(self.clearance_m, self.lateral_m)

    def too_tall(self, cmap: ClassMap, flight: Flight) -> npt.NDArray[np.bool_] | None:
        """Pixels whose obstacle is too tall to fly over (``None``: no obstacles layer)."""
        return self.too_tall_at(cmap, flight.altitude_m, cmap.grid.pixel_of(flight.start, "start"))

    def too_tall_at(
        self, cmap: ClassMap, altitude_m: float, start: tuple[int, int] | None
    ) -> npt.NDArray[np.bool_] | None:
        """:meth:`too_tall` for a flight at ``altitude_m`` above the take-off pixel ``start``
        (``None``: above the ground everywhere, see :func:`tops`)."""
        if "obstacles" not in cmap.layers:
            return None
        # by bands of rows: the same comparison without a float64 copy of the whole map
        H, W = cmap.grid.shape
        rows = max(1, _BAND_PX // W)
        out = np.empty((H, W), dtype=bool)
        for r0 in range(0, H, rows):
            top = tops(cmap, start, (slice(r0, r0 + rows), slice(None)))
            assert top is not None
            np.greater(top + self.clearance_m, altitude_m, out=out[r0 : r0 + rows])
        return out

    def envelope(self, cmap: ClassMap, flight: Flight) -> npt.NDArray[np.bool_] | None:
        """The impassable pixels: :meth:`too_tall` grown by the lateral margin."""
        return self.envelope_at(cmap, flight.altitude_m, cmap.grid.pixel_of(flight.start, "start"))

    def envelope_at(
        self, cmap: ClassMap, altitude_m: float, start: tuple[int, int] | None
    ) -> npt.NDArray[np.bool_] | None:
        """:meth:`envelope` at ``altitude_m`` above ``start`` (see :meth:`too_tall_at`);
        read-only, kept per map and parameters (:func:`saferoute.memo.derived`)."""
        layer = cmap.layers.get("obstacles")
        if layer is None:
            return None
        terrain = cmap.layers.get("terrain")
        # without terrain the envelope is the same from every take-off pixel
        sources = (layer.values,) if terrain is None else (layer.values, terrain.values)
        origin = None if terrain is None else start
        key = ("obstacle envelope", altitude_m, self.clearance_m, self.lateral_m, origin)

        def compute() -> npt.NDArray[np.bool_] | None:
            tall = self.too_tall_at(cmap, altitude_m, start)
            if tall is None or not tall.any():
                return tall
            gsd = cmap.grid.gsd_m

            def rule(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
                out: npt.NDArray[np.bool_] = distance_px(mask) * gsd <= self.lateral_m
                return out

            if not discs.stamping_pays(tall, self.lateral_m / gsd):
                return rule(tall)
            # the disc the rule makes, stamped at the tall pixels: the same pixels as the
            # rule on the whole map (a distance transform of it, ~1.5 s at 27 Mpx)
            return discs.grow(tall, discs.disc_from_distance(self.lateral_m / gsd, rule))

        return memo.derived(sources, key, compute)

    def apply(
        self, cmap: ClassMap, weights: npt.NDArray[np.float64], flight: Flight
    ) -> npt.NDArray[np.float64]:
        env = self.envelope(cmap, flight)
        if env is None or not env.any():
            return weights
        return np.where(env, np.inf, weights)

    def blocked(self, cmap: ClassMap, pixel: tuple[int, int], flight: Flight) -> str | None:
        r = math.ceil(self.lateral_m / cmap.grid.gsd_m)
        r0, c0 = max(pixel[0] - r, 0), max(pixel[1] - r, 0)
        window = (slice(r0, pixel[0] + r + 1), slice(c0, pixel[1] + r + 1))
        win = tops(cmap, cmap.grid.pixel_of(flight.start, "start"), window)
        if win is None:
            return None
        rows, cols = np.mgrid[r0 : r0 + win.shape[0], c0 : c0 + win.shape[1]]
        near = np.hypot(rows - pixel[0], cols - pixel[1]) * cmap.grid.gsd_m <= self.lateral_m
        tall = near & (win + self.clearance_m > flight.altitude_m)
        if not tall.any():
            return None
        h = float(win[tall].max())
        return (
            f"within {self.lateral_m:g} m of an obstacle {h:.1f} m tall, which needs an altitude "
            f"of at least {h + self.clearance_m:.1f} m (flight at {flight.altitude_m:g} m, "
            f"clearance {self.clearance_m:g} m)"
        )

    def report(
        self, cmap: ClassMap, waypoints: npt.NDArray[np.float64], flight: Flight
    ) -> dict[str, Any]:
        base: dict[str, Any] = {
            "altitude_m": flight.altitude_m,
            "clearance_m": self.clearance_m,
            "lateral_m": self.lateral_m,
        }
        layer = cmap.layers.get("obstacles")
        if layer is None:
            return {
                "known": False,
                **base,
                "note": "the map has no obstacles layer: obstacle clearance was NOT checked; "
                "build the map again with saferoute map",
            }
        start = cmap.grid.pixel_of(flight.start, "start")
        return {
            "known": True,
            "source": layer.meta.get("source"),
            **base,
            **clearance(
                cmap, waypoints, flight.altitude_m, self.clearance_m, self.lateral_m, start
            ),
        }


def _where(cmap: ClassMap, rc: tuple[int, int]) -> list[float]:
    lat, lon = cmap.grid.to_latlon(float(rc[1]), float(rc[0]))
    return [round(lat, 7), round(lon, 7)]


def corridor(
    shape: tuple[int, int], points: npt.NDArray[np.float64], lateral_px: float
) -> npt.NDArray[np.bool_]:
    """Pixels within ``lateral_px`` of a pixel a polyline of continuous ``(row, col)`` points
    crosses: the same pixel-centre distances the envelope is made of."""
    line = np.zeros(shape, bool)
    line[_line_pixels(shape, points)] = True
    return distance_within(line, lateral_px) <= lateral_px


def _line_pixels(
    shape: tuple[int, int], points: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Rows and columns of the pixels of ``shape`` a polyline of ``(row, col)`` points crosses
    (its points a quarter pixel apart, rounded)."""
    pts = np.rint(densify(np.asarray(points, dtype=np.float64), 0.25)).astype(np.int64)
    ok = (pts[:, 0] >= 0) & (pts[:, 0] < shape[0]) & (pts[:, 1] >= 0) & (pts[:, 1] < shape[1])
    return pts[ok, 0], pts[ok, 1]


def _line_band(shape: tuple[int, int], pixels: Pixels, limit: float) -> Near:
    """The pixels of ``shape`` within ``limit`` of the line's ``pixels`` (row-major) and their
    distances [px] to them (exact: the whole map's distances, :mod:`saferoute.distance`)."""
    rows, cols = pixels
    box = (int(rows.min()), int(rows.max())), (int(cols.min()), int(cols.max()))
    win = window(*box, math.ceil(limit), shape)  # holds every pixel within limit of the line
    line = np.zeros((win[0].stop - win[0].start, win[1].stop - win[1].start), bool)
    line[rows - win[0].start, cols - win[1].start] = True
    r, c, d = near_pixels(line, limit)
    return r + win[0].start, c + win[1].start, d


def nearest_too_tall(
    top: Callable[[Where], npt.NDArray[np.float64]],
    shape: tuple[int, int],
    points: npt.NDArray[np.float64],
    limit_m: float,
    pad_px: float = NEAREST_PAD_PX,
    first: tuple[Near, npt.NDArray[np.float64]] | None = None,
    everywhere: Callable[[], Pixels] | None = None,
) -> tuple[tuple[int, int], float] | None:
    """The pixel whose obstacle ``top`` is above ``limit_m`` nearest to a polyline of
    ``(row, col)`` points (the first in row-major order among equals) and its distance [px]
    from the line's pixels; ``None`` when no pixel is that tall, or the line is off the map.

    ``top(where)`` gives the tops on a window of the map or at some pixels; ``everywhere()``
    the rows and columns of every pixel above ``limit_m``, row-major (default: from ``top``).
    First the pixels within ``pad_px + 1`` of the line are measured (``first``: those pixels,
    their distances and tops, when the caller has them; :mod:`saferoute.distance`: the whole
    map's exact distances). Every other pixel is farther from the line, so a nearest pixel
    found closer than that is the whole map's. Else, when the window ``pad_px`` around the
    line is the whole map, the whole map is measured; when it is not, the too-tall pixels are
    few near the line: each one that may be nearer than the nearest found (or than one
    known) is measured to every pixel of the line.
    """
    pixels = _line_pixels(shape, points)
    if not len(pixels[0]):
        return None
    pad = math.floor(pad_px)
    if first is None:
        band = _line_band(shape, pixels, pad + 1)
        tops_b = top((band[0], band[1]))
    else:
        band, tops_b = first
    rows, cols, dist = band
    tall = tops_b > limit_m
    best = math.inf
    if tall.any():
        masked = np.where(tall, dist, np.inf)
        i = int(np.argmin(masked))
        best = float(masked[i])
        if best < pad + 1:
            return (int(rows[i]), int(cols[i])), best
    whole = (slice(0, shape[0]), slice(0, shape[1]))
    if everywhere is None:
        t_rows, t_cols = np.nonzero(top(whole) > limit_m)
    else:
        t_rows, t_cols = everywhere()
    if not len(t_rows):
        return None
    box = (int(pixels[0].min()), int(pixels[0].max())), (int(pixels[1].min()), int(pixels[1].max()))
    if covers(window(*box, pad, shape), shape):
        # the line spans the map: every too-tall pixel may be far, measure the whole map
        line = np.zeros(shape, bool)
        line[pixels] = True
        d = distance_px(line)[t_rows, t_cols]
        i = int(np.argmin(d))  # t_rows, t_cols are row-major: the first of equals
        return (int(t_rows[i]), int(t_cols[i])), float(d[i])
    return _nearest_of(pixels, t_rows, t_cols, best)


def _nearest_of(
    pixels: tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]],
    rows: npt.NDArray[np.int64],
    cols: npt.NDArray[np.int64],
    bound: float,
) -> tuple[tuple[int, int], float] | None:
    """The first (row-major) of the pixels ``rows, cols`` (row-major) nearest to the line's
    ``pixels``, and its distance, exactly as :func:`saferoute.distance.distance_px` gives it;
    ``bound``: a distance one of them is known to be within (``inf``: none known)."""
    if not len(rows):
        return None
    lr, lc = pixels
    # a pixel farther from the line's box than the bound (Chebyshev) cannot be the nearest
    off = np.maximum(
        np.maximum(np.maximum(lr.min() - rows, rows - lr.max()), 0),
        np.maximum(np.maximum(lc.min() - cols, cols - lc.max()), 0),
    )
    if not math.isfinite(bound):
        i = int(np.argmin(off))  # a pixel, and its distance: within that
        bound = math.sqrt(int(np.min((lr - rows[i]) ** 2 + (lc - cols[i]) ** 2)))
    near = off <= bound
    rows, cols = rows[near], cols[near]
    from scipy.spatial import cKDTree  # rarely needed; scipy.spatial: ~0.3 s to import

    line = np.column_stack([lr, lc]).astype(np.float64)
    # integer coordinates: the squared distances are exact, their square roots those of
    # distance_px; np.argmin takes the first of equals, in row-major order
    d, _ = cKDTree(line).query(np.column_stack([rows, cols]).astype(np.float64))
    i = int(np.argmin(d))
    return (int(rows[i]), int(cols[i])), float(d[i])


def _too_tall_pixels(
    cmap: ClassMap, start: tuple[int, int] | None, altitude_m: float, clearance_m: float
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Rows and columns (row-major) of the pixels whose obstacle top plus ``clearance_m`` is
    above ``altitude_m`` (see :func:`tops`); kept per map and parameters
    (:func:`saferoute.memo.derived`)."""
    layer = cmap.layers["obstacles"]
    terrain = cmap.layers.get("terrain")
    sources = (layer.values,) if terrain is None else (layer.values, terrain.values)
    origin = None if terrain is None else start
    whole = (slice(0, cmap.grid.shape[0]), slice(0, cmap.grid.shape[1]))

    def compute() -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        rows, cols = np.nonzero(_tops(cmap, start, whole) + clearance_m > altitude_m)
        return rows.astype(np.int64), cols.astype(np.int64)

    key = ("too tall pixels", altitude_m, clearance_m, origin)
    return memo.derived(sources, key, compute)


def clearance(
    cmap: ClassMap,
    points: npt.NDArray[np.float64],
    altitude_m: float,
    clearance_m: float,
    lateral_m: float,
    start: tuple[int, int] | None,
) -> dict[str, Any]:
    """What a polyline of ``(row, col)`` points at ``altitude_m`` keeps from the obstacles.

    ``start`` is the take-off pixel (``None``: the altitude is above the terrain, see
    :func:`tops`). ``min_clearance_m``: the altitude minus the highest obstacle top in the
    corridor of ``lateral_m`` around it; ``highest``: that obstacle; ``nearest_too_tall``: the
    closest obstacle too tall to fly over with ``clearance_m`` (distance from the line [m]).
    Only the line's surroundings are measured, with the whole map's exact distances.
    """
    if "obstacles" not in cmap.layers:
        raise InputError("the map has no obstacles layer; build it again with saferoute map")
    heights = cmap.layers["obstacles"].values
    shape, gsd = cmap.grid.shape, cmap.grid.gsd_m
    lateral_px = lateral_m / gsd
    pixels = _line_pixels(shape, points)
    if not len(pixels[0]):
        raise InputError("the line whose obstacle clearance is asked for is off the map")
    # one band of pixels holds the corridor and is the nearest too-tall obstacle's first look
    pad = max(NEAREST_PAD_PX, math.ceil(lateral_px) + 2)
    band = _line_band(shape, pixels, pad + 1)
    rows, cols, dist = band
    top_b = _tops(cmap, start, (rows, cols))
    inside = dist <= lateral_px
    i = int(np.argmax(np.where(inside, top_b, -np.inf)))  # row-major: the first of equals
    h_rc = (int(rows[i]), int(cols[i]))
    out: dict[str, Any] = {
        "min_clearance_m": round(altitude_m - float(top_b[i]), 2),
        "highest": {
            "top_m": round(float(top_b[i]), 2),
            "height_m": round(float(heights[h_rc]), 2),
            "at": _where(cmap, h_rc),
        },
    }
    out["nearest_too_tall"] = None
    found = nearest_too_tall(
        lambda w: _tops(cmap, start, w) + clearance_m,
        shape,
        points,
        altitude_m,
        pad,
        (band, top_b + clearance_m),
        lambda: _too_tall_pixels(cmap, start, altitude_m, clearance_m),
    )
    if found is not None:
        t_rc, dist_px = found
        at_px = (slice(t_rc[0], t_rc[0] + 1), slice(t_rc[1], t_rc[1] + 1))
        out["nearest_too_tall"] = {
            "distance_m": round(dist_px * gsd, 1),
            "top_m": round(float(_tops(cmap, start, at_px)[0, 0]), 2),
            "height_m": round(float(heights[t_rc]), 2),
            "at": _where(cmap, t_rc),
        }
    terrain = cmap.layers.get("terrain")
    if start is None:
        pass
    elif terrain is None:
        out["terrain"] = {
            "known": False,
            "note": "no terrain model (DTM): clearances assume the ground is as high as at "
            "take-off everywhere; on rising ground they are smaller",
        }
    else:
        rise = terrain.values[rows, cols] - float(terrain.values[start])
        k = int(np.argmax(np.where(inside, rise, -np.inf)))
        max_rise = float(rise[k])
        at = _where(cmap, (int(rows[k]), int(cols[k])))
        warnings = []
        if max_rise >= clearance_m:
            warnings.append(
                f"the ground under the route rises {max_rise:.1f} m above the take-off point at "
                f"{at[0]:.6f},{at[1]:.6f}: flying {altitude_m:g} m above take-off, the vehicle "
                f"is only {altitude_m - max_rise:.1f} m above the ground there (obstacle tops "
                "are counted from the take-off ground, so the clearance holds)"
            )
        out["terrain"] = {
            "known": True,
            "max_rise_m": round(max_rise, 2),
            "at": at,
            "warnings": warnings,
        }
    return out
