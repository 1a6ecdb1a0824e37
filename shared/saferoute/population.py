"""People on the ground by time of day: the population layers of a map and the risk weights.

A map's population is stored as companion layers (:class:`~saferoute.mapfile.Layer`,
people/km^2) in one of two forms, documented in ``docs/population.md``:

- **from a raster** (GHS-POP, WorldPop, a national grid; any CRS): one layer ``population``,
  resampled by area so the people the raster puts on the map's ground are all there; it holds
  no time of day, so every hour sees the same density;
- **estimated from OSM**: one layer per component, ``population_residents``,
  ``population_workers``, ``population_visitors``, ``population_street``, each the density
  when that component is complete (factor 1). The density at a time is the weighted sum
  ``sum_k factor_k(day type, local hour) * layer_k`` with the factors of :data:`PROFILES`.

Local time: departures are UTC; the profiles are local hours, in the map's time zone (looked
up offline from the map's centre when the layers are built, kept in each layer's ``meta``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any, Literal
from zoneinfo import ZoneInfo

import cv2
import numpy as np
import numpy.typing as npt
import rasterio
import shapely
from pyproj import Transformer
from rasterio.errors import RasterioError
from rasterio.warp import Resampling, reproject, transform_bounds
from rasterio.windows import Window, from_bounds

from saferoute.classes import NODATA
from saferoute.errors import DataError, InputError
from saferoute.geo import BBox, Grid
from saferoute.mapbuild import CLASS_KEYS, _fill, _to_pixels, classify
from saferoute.mapfile import ClassMap, Layer
from saferoute.osm import Feature, read_features

UNIT = "people/km2"
RASTER_LAYER = "population"
COMPONENTS = ("residents", "workers", "visitors", "street")
DayType = Literal["weekday", "saturday", "sunday"]
DAY_TYPES: tuple[DayType, ...] = ("weekday", "saturday", "sunday")
RiskModel = Literal["classes", "people", "blend"]
RISK_MODELS: tuple[RiskModel, ...] = ("classes", "people", "blend")


def layer_name(component: str) -> str:
    return f"population_{component}"


# ---------------------------------------------------------------------------- coefficients

FT2 = 0.09290304
"""One square foot [m^2]."""

FLOOR_M2_PER_PERSON: dict[str, float] = {
    # Statistics Finland, Dwellings and housing conditions 2016: 40.3 m^2 of dwelling floor
    # per person (whole country; Uusimaa 36.8); divided by 0.8 for walls, stairs and
    # common areas in a footprint x levels gross area (the 0.8 is a judgement)
    "residential": 40.3 / 0.8,
    # 10 CFR 434.513, Table 513.2.a (US DOE energy code prototypes), ft^2 per person
    "office": 275 * FT2,
    "retail": 300 * FT2,
    "school": 75 * FT2,
    "hotel": 250 * FT2,
    "restaurant": 100 * FT2,
    "assembly": 50 * FT2,
    "health": 200 * FT2,
    "warehouse": 15_000 * FT2,
    # judgement: between an office and a warehouse
    "industrial": 100.0,
}
"""Gross floor area per person at full occupancy [m^2], by building use."""

USE_COMPONENT: dict[str, str] = {
    "residential": "residents",
    "hotel": "residents",
    "health": "residents",
    "office": "workers",
    "school": "workers",
    "industrial": "workers",
    "warehouse": "workers",
    "retail": "visitors",
    "restaurant": "visitors",
    "assembly": "visitors",
}
"""Whose daily profile a use follows (a hospital's and a hotel's people stay the night)."""

UNKNOWN_USE_SPLIT = {"residential": 0.5, "office": 0.5}
"""``building=yes`` (use not mapped): half homes, half offices -- a judgement for city
centres, where most untagged buildings are mixed blocks."""


def _uses(table: dict[str, str | None]) -> dict[str, str | None]:
    """``{"a b c": use}`` -> ``{"a": use, "b": use, "c": use}``."""
    return {word: use for words, use in table.items() for word in words.split()}


_BUILDING_USE = _uses(
    {
        "residential apartments house detached semidetached_house terrace dormitory bungalow "
        "cabin farm houseboat static_caravan": "residential",
        "office commercial government civic public bank": "office",
        "retail supermarket kiosk mall department_store shop": "retail",
        "school kindergarten university college": "school",
        "hotel hostel": "hotel",
        "hospital clinic": "health",
        "church cathedral chapel mosque synagogue temple religious theatre cinema stadium "
        "sports_hall sports_centre museum library train_station transportation": "assembly",
        "industrial manufacture factory": "industrial",
        "warehouse storage_tank hangar": "warehouse",
        "garage garages carport shed roof hut service transformer_tower parking bunker "
        "greenhouse barn stable cowshed sty toilets bridge ruins construction": None,
    }
)
"""``building=*`` values -> use; ``None``: nobody is there (garages, sheds, roofs)."""

_AMENITY_USE = _uses(
    {
        "school kindergarten university college": "school",
        "restaurant cafe fast_food bar pub food_court nightclub": "restaurant",
        "hospital clinic nursing_home": "health",
        "place_of_worship theatre cinema library arts_centre community_centre": "assembly",
        "townhall bank courthouse police": "office",
    }
)
"""``amenity=*`` of a ``building=yes`` -> use."""

DEFAULT_LEVELS: dict[str, float] = {"residential_small": 1.5, "default": 2.0}
"""Levels when neither ``building:levels`` nor ``height`` is mapped (judgement): 1.5 for a
house, 2 for anything else."""
_SMALL_HOMES = frozenset(_uses({"house detached semidetached_house bungalow cabin farm": None}))
LEVEL_HEIGHT_M = 3.0
"""``height=*`` / 3 m gives the levels when ``building:levels`` is missing."""

STREET_PER_M2: dict[str, float] = {"pedestrian": 0.02, "road": 0.005, "parking": 0.002}
"""People per m^2 on open ground at the street profile's peak (all judgements): pedestrian
streets, squares, platforms and marketplaces one person per 50 m^2; roads (their full width,
sidewalks included) one per 200 m^2; surface car parks one per 500 m^2."""
_PEDESTRIAN_HIGHWAYS = frozenset(
    _uses({"pedestrian footway living_street steps platform path cycleway corridor": None})
)

POPULATION_KEYS = CLASS_KEYS | {
    "building:levels",
    "height",
    "shop",
    "office",
    "tourism",
    "healthcare",
    "parking",
    "building:use",
}
"""Tag keys the estimate reads (the class map's and the building use and size tags)."""


# ---------------------------------------------------------------------------- profiles


# fmt: off
PROFILES: dict[str, dict[DayType, tuple[float, ...]]] = {
    "residents": {
        "weekday": (
            0.95, 0.95, 0.95, 0.95, 0.95, 0.95, 0.95, 0.85, 0.60, 0.45, 0.45, 0.45,  # 00-11
            0.45, 0.45, 0.45, 0.45, 0.55, 0.70, 0.80, 0.80, 0.80, 0.90, 0.95, 0.95,  # 12-23
        ),
        "saturday": (
            0.95, 0.95, 0.95, 0.95, 0.95, 0.95, 0.95, 0.95, 0.95, 0.75, 0.75, 0.60,  # 00-11
            0.60, 0.60, 0.60, 0.60, 0.60, 0.60, 0.75, 0.75, 0.75, 0.90, 0.90, 0.90,  # 12-23
        ),
        "sunday": (
            0.95, 0.95, 0.95, 0.95, 0.95, 0.95, 0.95, 0.95, 0.95, 0.95, 0.75, 0.75,  # 00-11
            0.65, 0.65, 0.65, 0.65, 0.65, 0.65, 0.80, 0.80, 0.80, 0.95, 0.95, 0.95,  # 12-23
        ),
    },
    "workers": {
        "weekday": (
            0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.10, 0.30, 0.75, 0.95, 0.95, 0.95,  # 00-11
            0.85, 0.95, 0.95, 0.95, 0.70, 0.40, 0.20, 0.10, 0.10, 0.10, 0.05, 0.05,  # 12-23
        ),
        "saturday": (
            0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.15, 0.15, 0.15,  # 00-11
            0.15, 0.15, 0.15, 0.15, 0.15, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05,  # 12-23
        ),
        "sunday": (
            0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.10, 0.10,  # 00-11
            0.10, 0.10, 0.10, 0.10, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05,  # 12-23
        ),
    },
    "visitors": {
        "weekday": (
            0.02, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02, 0.05, 0.10, 0.20, 0.35, 0.50,  # 00-11
            0.70, 0.60, 0.50, 0.55, 0.65, 0.75, 0.70, 0.50, 0.35, 0.20, 0.10, 0.05,  # 12-23
        ),
        "saturday": (
            0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.20, 0.45, 0.65,  # 00-11
            0.80, 0.80, 0.80, 0.80, 0.65, 0.65, 0.50, 0.50, 0.35, 0.35, 0.20, 0.20,  # 12-23
        ),
        "sunday": (
            0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.10, 0.10,  # 00-11
            0.45, 0.45, 0.50, 0.50, 0.50, 0.30, 0.30, 0.15, 0.15, 0.05, 0.05, 0.05,  # 12-23
        ),
    },
    "street": {
        "weekday": (
            0.03, 0.03, 0.03, 0.03, 0.03, 0.03, 0.10, 0.35, 0.60, 0.40, 0.40, 0.50,  # 00-11
            0.70, 0.60, 0.50, 0.60, 0.85, 1.00, 0.75, 0.50, 0.40, 0.30, 0.20, 0.10,  # 12-23
        ),
        "saturday": (
            0.10, 0.10, 0.10, 0.10, 0.03, 0.03, 0.03, 0.03, 0.10, 0.10, 0.40, 0.40,  # 00-11
            0.70, 0.80, 0.80, 0.80, 0.60, 0.60, 0.60, 0.45, 0.45, 0.45, 0.30, 0.30,  # 12-23
        ),
        "sunday": (
            0.15, 0.15, 0.15, 0.15, 0.03, 0.03, 0.03, 0.03, 0.03, 0.10, 0.10, 0.30,  # 00-11
            0.30, 0.55, 0.55, 0.55, 0.45, 0.45, 0.45, 0.25, 0.25, 0.25, 0.08, 0.08,  # 12-23
        ),
    },
}
# fmt: on
"""Share of each component present, by day type and local hour (0-23). Judgements, shaped
after the hourly curves of the Helsinki 24-hour mobile-phone population (Bergroth et al.
2022) and the occupancy schedules of building energy codes (ASHRAE 90.1 / 10 CFR 434); see
``docs/population.md``."""


def day_type(local: datetime) -> DayType:
    wd = local.weekday()
    return "saturday" if wd == 5 else "sunday" if wd == 6 else "weekday"


# ---------------------------------------------------------------------------- time


def timezone_at(grid: Grid) -> str:
    """The IANA time zone at the grid's centre (offline lookup); ``UTC`` at sea."""
    import tzfpy  # imported here: only building a map needs the zone polygons

    c = grid.bbox().center
    name: str = tzfpy.get_tz(c.lon, c.lat) or "UTC"
    return name


def has_population(cmap: ClassMap) -> bool:
    return RASTER_LAYER in cmap.layers or all(layer_name(c) in cmap.layers for c in COMPONENTS)


def layers_of(cmap: ClassMap) -> dict[str, Layer]:
    """The population layers by component (or ``population`` for a raster), not decoded."""
    if RASTER_LAYER in cmap.layers:
        return {RASTER_LAYER: cmap.layers[RASTER_LAYER]}
    names = {c: layer_name(c) for c in COMPONENTS}
    if not all(n in cmap.layers for n in names.values()):
        raise InputError(
            "this map has no population layers; build it again with saferoute map (an OSM "
            "map gets the OSM estimate) or with --population FILE.tif"
        )
    return {c: cmap.layers[n] for c, n in names.items()}


def local_time(cmap: ClassMap, when: datetime) -> datetime:
    """``when`` (aware) in the map's time zone."""
    tz = next(iter(layers_of(cmap).values())).meta.get("timezone", "UTC")
    return when.astimezone(ZoneInfo(str(tz)))


def factors(cmap: ClassMap, when: datetime) -> dict[str, float]:
    """The weight of each population layer of ``cmap`` at ``when``."""
    local = local_time(cmap, when)
    return factors_at(cmap, day_type(local), local.hour)


def factors_at(cmap: ClassMap, day: DayType, hour: int) -> dict[str, float]:
    """The weight of each population layer of ``cmap`` on a ``day`` type at a local
    ``hour`` (0-23); a raster's one layer weighs 1 at every hour."""
    if day not in DAY_TYPES or not (isinstance(hour, int) and 0 <= hour <= 23):
        raise InputError(
            f"a day type of {', '.join(DAY_TYPES)} and an hour 0-23 are needed, got "
            f"{day!r} {hour!r}"
        )
    layers = layers_of(cmap)
    if RASTER_LAYER in layers:
        return {RASTER_LAYER: 1.0}
    return {c: PROFILES[c][day][hour] for c in layers}


def is_hourly(cmap: ClassMap) -> bool:
    """Whether the map's population changes with the hour (the OSM estimate does, a raster
    does not)."""
    return RASTER_LAYER not in layers_of(cmap)


def combine(
    parts: Mapping[str, npt.NDArray[np.floating[Any]]], weights: Mapping[str, float]
) -> npt.NDArray[np.float64]:
    """``sum_k weights[k] * parts[k]`` (the density at one time, from per-layer arrays)."""
    out: npt.NDArray[np.float64] | None = None
    for k, w in weights.items():
        term = parts[k].astype(np.float64) * w
        out = term if out is None else out + term
    assert out is not None
    return out


def density(cmap: ClassMap, when: datetime) -> npt.NDArray[np.float64]:
    """People/km^2 per pixel at ``when``."""
    return combine(layer_parts(cmap), factors(cmap, when))


def density_at(cmap: ClassMap, day: DayType, hour: int) -> npt.NDArray[np.float64]:
    """People/km^2 per pixel on a ``day`` type at a local ``hour`` (see :func:`factors_at`)."""
    return combine(layer_parts(cmap), factors_at(cmap, day, hour))


def layer_parts(cmap: ClassMap) -> dict[str, npt.NDArray[np.float32]]:
    """The population layers by component (or ``population`` for a raster)."""
    return {k: v.values for k, v in layers_of(cmap).items()}


def source(cmap: ClassMap) -> dict[str, Any]:
    """Where the map's population comes from (for receipts)."""
    layers = layers_of(cmap)
    meta = next(iter(layers.values())).meta
    keys = ("source", "timezone", "method", "map_share_covered")
    out: dict[str, Any] = {k: meta[k] for k in keys if k in meta}
    if out.get("map_share_covered", 1.0) < 0.999:
        out["note"] = (
            f"the raster covers {100 * out['map_share_covered']:.1f} % of the map; the rest "
            "counts as nobody (give a raster that covers the whole map)"
        )
    return out


# ---------------------------------------------------------------------------- raster


MAX_RASTER_CELLS = 25_000_000
"""Most raster cells read under one map (a 50 km map at 10 m cells)."""


def from_raster(path: str | Path, grid: Grid, *, is_density: bool = False) -> dict[str, Layer]:
    """The ``population`` layer on ``grid`` from a raster of people per cell (or per km^2).

    The raster's cells are turned into densities over their true ground area (measured in
    the grid's local metric CRS, so geographic rasters like WorldPop are right at any
    latitude), resampled onto the grid by area (GDAL's overlap-weighted average) and stored
    as people/km^2: the people the raster places on the map's ground are all on the map.
    Nodata and negative cells count as nobody; the share of the map the raster's valid cells
    cover is kept in ``meta`` (``map_share_covered``) and said in receipts.

    Raises
    ------
    DataError
        The file cannot be read as a georeferenced raster, or misses the map.
    """
    path = Path(path)
    try:
        with rasterio.open(path) as src:
            if src.crs is None:
                raise DataError(f"{path.name} has no CRS; a population raster is georeferenced")
            bounds = grid.bbox()
            box = transform_bounds(
                "EPSG:4326",
                src.crs,
                bounds.west,
                bounds.south,
                bounds.east,
                bounds.north,
                densify_pts=21,
            )
            win = from_bounds(*box, transform=src.transform)
            win = _whole_cells(win, src.height, src.width)
            if win is None:
                raise DataError(
                    f"{path.name} does not cover the map ({_fmt(bounds)}); its bounds are "
                    f"{tuple(round(v, 6) for v in src.bounds)} in {src.crs}"
                )
            if win.width * win.height > MAX_RASTER_CELLS:
                raise DataError(
                    f"{path.name}: the part under the map is {win.width} x {win.height} cells, "
                    f"more than {MAX_RASTER_CELLS:,}; population rasters are 30 m to 1 km "
                    "cells (GHS-POP 100 m, WorldPop 3 arc-seconds): use a coarser raster"
                )
            read = src.read(1, window=win, masked=True)
            valid = ~np.ma.getmaskarray(read)
            data = read.astype(np.float64).filled(0.0)
            transform = src.window_transform(win)
            src_crs = src.crs
    except RasterioError as exc:
        raise DataError(
            f"cannot read {path.name} as a population raster (GeoTIFF or any GDAL raster of "
            f"people per cell): {exc}"
        ) from None
    data[~np.isfinite(data) | (data < 0)] = 0.0
    if is_density:
        per_m2 = data / 1e6
        people_in = float("nan")
    else:
        area = _cell_areas_m2(transform, data.shape, src_crs, grid)
        per_m2 = np.where(area > 0, data / np.where(area > 0, area, 1.0), 0.0)
        people_in = float(data.sum())
    out, covered = (np.zeros(grid.shape, dtype=np.float64) for _ in range(2))
    for band, dst in ((per_m2, out), (valid.astype(np.float64), covered)):
        reproject(
            band,
            dst,
            src_transform=transform,
            src_crs=src_crs,
            dst_transform=rasterio.Affine(*_gdal_to_affine(grid)),
            dst_crs=grid.crs_wkt,
            resampling=Resampling.average,
            src_nodata=None,
            dst_nodata=0.0,
        )
    values = (out * 1e6).astype(np.float32)
    meta = {
        "source": path.name,
        "method": "raster density" if is_density else "raster people per cell",
        "people_on_map": round(float(out.sum()) * grid.gsd_m**2, 1),
        "people_in_window": None if math.isnan(people_in) else round(people_in, 1),
        "map_share_covered": round(float(np.mean(covered > 0.5)), 4),
        "timezone": timezone_at(grid),
    }
    return {RASTER_LAYER: Layer(values, UNIT, meta)}


def _fmt(b: BBox) -> str:
    return f"{b.south:.5f},{b.west:.5f},{b.north:.5f},{b.east:.5f}"


def _whole_cells(win: Window, height: int, width: int) -> Window | None:
    """``win`` grown to whole cells plus one around, clipped to the raster."""
    c0 = max(math.floor(win.col_off) - 1, 0)
    r0 = max(math.floor(win.row_off) - 1, 0)
    c1 = min(math.ceil(win.col_off + win.width) + 1, width)
    r1 = min(math.ceil(win.row_off + win.height) + 1, height)
    if c1 <= c0 or r1 <= r0:
        return None
    return Window(c0, r0, c1 - c0, r1 - r0)


def _gdal_to_affine(grid: Grid) -> tuple[float, float, float, float, float, float]:
    x0, a, b, y0, d, e = grid.geotransform
    return (a, b, x0, d, e, y0)


def _cell_areas_m2(
    transform: rasterio.Affine, shape: tuple[int, ...], crs: Any, grid: Grid
) -> npt.NDArray[np.float64]:
    """Ground area of each raster cell [m^2]: its corners in the grid's local metric CRS."""
    h, w = shape
    cols, rows = np.meshgrid(np.arange(w + 1), np.arange(h + 1))
    t = transform
    xs = t.a * cols + t.b * rows + t.c
    ys = t.d * cols + t.e * rows + t.f
    to_local = Transformer.from_crs(crs, grid.crs, always_xy=True)
    lx, ly = to_local.transform(np.asarray(xs), np.asarray(ys))
    lx, ly = np.asarray(lx), np.asarray(ly)
    # shoelace over the quadrilateral (r, c) (r, c+1) (r+1, c+1) (r+1, c)
    x = [lx[:-1, :-1], lx[:-1, 1:], lx[1:, 1:], lx[1:, :-1]]
    y = [ly[:-1, :-1], ly[:-1, 1:], ly[1:, 1:], ly[1:, :-1]]
    s = sum(x[i] * y[(i + 1) % 4] - x[(i + 1) % 4] * y[i] for i in range(4))
    area: npt.NDArray[np.float64] = np.abs(np.asarray(s, dtype=np.float64)) / 2
    return np.where(np.isfinite(area), area, 0.0)


# ---------------------------------------------------------------------------- OSM estimate


@dataclass(frozen=True)
class Occupancy:
    """One feature's contribution: people/km^2 over its footprint, by component."""

    component: str
    per_km2: float


def occupancy(feature: Feature) -> list[Occupancy]:
    """What one OSM feature adds to the population layers (at each component's peak)."""
    rule = classify(feature)
    if rule is None or rule.code is None:
        return []  # not mapped on the ground (underground, indoor) or not a mapped thing
    t = feature.tags
    if rule.layer == "building":
        return _building(t)
    if rule.layer == "danger_area":
        kind = "parking" if t.get("amenity") == "parking" else "pedestrian"
        return [Occupancy("street", STREET_PER_M2[kind] * 1e6)]
    if rule.layer in ("road", "rail", "platform"):
        ped = rule.layer == "platform" or t.get("highway") in _PEDESTRIAN_HIGHWAYS
        return [Occupancy("street", STREET_PER_M2["pedestrian" if ped else "road"] * 1e6)]
    return []


def building_use(tags: Mapping[str, str]) -> dict[str, float]:
    """``{use: share}`` of a building from its tags (``{}``: nobody lives or works there)."""
    value = tags.get("building") or tags.get("building:part") or "yes"
    if value in ("yes", "part"):
        for key, table in (("amenity", _AMENITY_USE), ("building:use", _BUILDING_USE)):
            use = table.get(tags.get(key, ""))
            if use:
                return {use: 1.0}
        if "shop" in tags:
            return {"retail": 1.0}
        if "office" in tags:
            return {"office": 1.0}
        if tags.get("tourism") in ("hotel", "hostel", "guest_house"):
            return {"hotel": 1.0}
        if "healthcare" in tags:
            return {"health": 1.0}
        return dict(UNKNOWN_USE_SPLIT)
    if value not in _BUILDING_USE:
        return dict(UNKNOWN_USE_SPLIT)
    use = _BUILDING_USE[value]
    return {} if use is None else {use: 1.0}


def building_levels(tags: Mapping[str, str]) -> float:
    """Levels above ground: ``building:levels``, else ``height`` / 3 m, else a default."""
    for key, scale in (("building:levels", 1.0), ("height", 1.0 / LEVEL_HEIGHT_M)):
        text = tags.get(key, "").strip().lower().removesuffix("m").strip().replace(",", ".")
        try:
            v = float(text) * scale
        except ValueError:
            continue
        if math.isfinite(v) and 0 < v <= 200:
            return max(v, 1.0)
    if (tags.get("building") or "") in _SMALL_HOMES:
        return DEFAULT_LEVELS["residential_small"]
    return DEFAULT_LEVELS["default"]


def _building(tags: Mapping[str, str]) -> list[Occupancy]:
    levels = building_levels(tags)
    out: dict[str, float] = {}
    for use, share in building_use(tags).items():
        comp = USE_COMPONENT[use]
        out[comp] = out.get(comp, 0.0) + share * levels / FLOOR_M2_PER_PERSON[use] * 1e6
    return [Occupancy(c, v) for c, v in out.items()]


def estimate_layers(features: Sequence[Feature], cmap: ClassMap) -> dict[str, Layer]:
    """The four component layers on ``cmap``'s grid estimated from OSM ``features`` (WGS84).

    Each feature is painted with its people/km^2 over its footprint (a building: levels /
    floor area per person; a street: its full width, as on the class map) by the
    pixel-centre rule; where features overlap the denser one counts (a building part over
    its outline). Nobody is placed where the map has no data.
    """
    grid = cmap.grid
    items = [(f, occ) for f in features for occ in occupancy(f)]
    geoms = _to_pixels(np.array([f.geometry for f, _ in items], dtype=object), grid)
    widths = np.array([_line_width_px(f, grid) for f, _ in items], dtype=float)
    is_line = widths > 0
    # a line is its full width (_fill's half-pixel shrink cancels OpenCV's growth)
    geoms[is_line] = shapely.buffer(geoms[is_line], widths[is_line] / 2, quad_segs=4)
    geoms = shapely.clip_by_rect(geoms, -2.0, -2.0, grid.width + 2.0, grid.height + 2.0)
    comp = np.array([o.component for _, o in items], dtype=object)
    value = np.array([o.per_km2 for _, o in items], dtype=float)
    tz = timezone_at(grid)
    layers: dict[str, Layer] = {}
    for name in COMPONENTS:
        canvas = np.zeros(grid.shape, dtype=np.float32)
        mine = comp == name
        for v in np.unique(value[mine]):  # ascending: the denser is painted last and wins
            _fill(canvas, geoms[mine & (value == v)], float(v))
        canvas[cmap.classes == NODATA] = 0.0
        people = float(canvas.sum(dtype=np.float64)) * grid.gsd_m**2 / 1e6
        layers[layer_name(name)] = Layer(
            canvas,
            UNIT,
            {
                "source": "OSM estimate",
                "method": METHOD,
                "component": name,
                "people_at_peak": round(people, 1),
                "timezone": tz,
            },
        )
    return layers


METHOD = "osm-population/1"
"""Names the estimate's rules and coefficients; stored in each layer."""


def _line_width_px(f: Feature, grid: Grid) -> float:
    """Full width of a line feature's street [px], 0 for areas."""
    if f.kind != "line":
        return 0.0
    rule = classify(f)
    width = rule.width_m if rule is not None and rule.width_m else 1.0
    return max(width / grid.gsd_m, 1.0)


def estimate_from_file(path: str | Path, cmap: ClassMap) -> dict[str, Layer]:
    """:func:`estimate_layers` of the OSM file at ``path`` (the features near the map)."""
    return estimate_layers(read_features(path, cmap.grid.bbox(), keys=POPULATION_KEYS), cmap)


# ---------------------------------------------------------------------------- risk weights

PERSON_WIDTH_M = 0.6
"""Added to the UA's dimension for the width of ground a fall can hit people in [m]."""
FLOOR_DENSITY = 5.0
"""Density [people/km^2] below which ground counts as this (the first SORA row's edge), so
empty ground still costs its length."""
BLEND_REF_DENSITY = 5_000.0
"""``--risk blend``: a class weight doubles at this density [people/km^2]."""


def risk_weights(
    cmap: ClassMap,
    model: RiskModel,
    when: datetime,
    *,
    dimension_m: float = 1.0,
    smooth_m: float = 0.0,
) -> npt.NDArray[np.float64]:
    """The weight map the planner runs on under a risk model.

    - ``classes``: the map's class weights (the paper's);
    - ``people``: expected people exposed per km flown, ``rho * (dimension + 0.6 m) * 1000``
      with ``rho`` the density [people/m^2] at ``when`` averaged over a square of side
      ``smooth_m`` (where a fall from the flight lands), at least :data:`FLOOR_DENSITY`;
      where the map has no data, the map's highest density;
    - ``blend``: class weight x (1 + rho / :data:`BLEND_REF_DENSITY`): the classes say how
      exposed people on that ground are (a roof shelters, a street does not), the density
      how many there are.
    """
    if model == "classes":
        return cmap.weight_array()
    if model not in RISK_MODELS:
        raise InputError(f"risk model must be one of {', '.join(RISK_MODELS)}, got {model!r}")
    rho = density(cmap, when)
    k = int(round(smooth_m / cmap.grid.gsd_m))
    if k > 1:
        rho = np.asarray(cv2.blur(rho, (k, k), borderType=cv2.BORDER_REPLICATE), np.float64)
    if model == "people":
        # ground the map has no data for counts as its densest: unknown is not empty
        rho = np.where(cmap.classes == NODATA, float(rho.max()), np.maximum(rho, FLOOR_DENSITY))
        return rho / 1e6 * (dimension_m + PERSON_WIDTH_M) * 1000.0
    return cmap.weight_array() * (1.0 + rho / BLEND_REF_DENSITY)
