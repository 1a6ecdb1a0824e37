"""Bounding boxes, the local metric grid of a map, and pixel <-> GPS conversions.

A map's grid lives in a local transverse Mercator projection centred on its bounding box
(WGS84 ellipsoid, scale 1). Unlike UTM it has no grid convergence at the centre, so pixel rows
run east-west as in the paper's north-up images, and the scale error over a city is below
1e-7. The paper's equirectangular formulas are kept as a second implementation
(:func:`equirect_pixel_to_latlon`) to check the first.

Pixel coordinates are continuous ``(col, row)`` with the centre of pixel ``[r, c]`` at
``(c, r)``; rows grow southwards.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import overload

import numpy as np
import numpy.typing as npt
from pyproj import CRS, Transformer

from saferoute.errors import InputError

EARTH_RADIUS_M = 6_371_008.8
"""Mean Earth radius used by the paper's equirectangular formulas [m]."""

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class LatLon:
    """A WGS84 position [deg]."""

    lat: float
    lon: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat) and -90.0 <= self.lat <= 90.0):
            raise InputError(f"latitude must be within -90..90 deg, got {self.lat!r}")
        if not (math.isfinite(self.lon) and -180.0 <= self.lon <= 180.0):
            raise InputError(f"longitude must be within -180..180 deg, got {self.lon!r}")

    @classmethod
    def parse(cls, text: str) -> LatLon:
        """Parse ``"LAT,LON"`` in decimal degrees."""
        parts = text.split(",")
        if len(parts) != 2:
            raise InputError(f"expected LAT,LON in decimal degrees, got {text!r}")
        try:
            lat, lon = (float(p) for p in parts)
        except ValueError:
            raise InputError(f"expected LAT,LON in decimal degrees, got {text!r}") from None
        return cls(lat, lon)


@dataclass(frozen=True)
class BBox:
    """A WGS84 bounding box [deg], ``south < north`` and ``west < east``."""

    south: float
    west: float
    north: float
    east: float

    def __post_init__(self) -> None:
        for name in ("south", "west", "north", "east"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InputError(f"bbox {name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise InputError(f"bbox {name} must be finite, got {value!r}")
        if not (-85.0 <= self.south <= 85.0 and -85.0 <= self.north <= 85.0):
            raise InputError("bbox latitudes must be within -85..85 deg")
        if not (-180.0 <= self.west <= 180.0 and -180.0 <= self.east <= 180.0):
            raise InputError("bbox longitudes must be within -180..180 deg")
        if self.south >= self.north:
            raise InputError(
                f"bbox is inverted or degenerate: south {self.south} must be < north {self.north}"
                " (order is SOUTH,WEST,NORTH,EAST)"
            )
        if self.west >= self.east:
            raise InputError(
                f"bbox is inverted or degenerate: west {self.west} must be < east {self.east}"
                " (order is SOUTH,WEST,NORTH,EAST; boxes across the antimeridian are not supported)"
            )

    @classmethod
    def parse(cls, text: str) -> BBox:
        """Parse ``"SOUTH,WEST,NORTH,EAST"`` in decimal degrees."""
        parts = text.split(",")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            values = []
        if len(values) != 4:
            raise InputError(
                f"expected bbox SOUTH,WEST,NORTH,EAST in decimal degrees, got {text!r}"
            )
        return cls(*values)

    @property
    def center(self) -> LatLon:
        return LatLon((self.south + self.north) / 2, (self.west + self.east) / 2)

    def contains(self, p: LatLon) -> bool:
        return self.south <= p.lat <= self.north and self.west <= p.lon <= self.east

    def intersection(self, other: BBox) -> BBox | None:
        s, w = max(self.south, other.south), max(self.west, other.west)
        n, e = min(self.north, other.north), min(self.east, other.east)
        return BBox(s, w, n, e) if s < n and w < e else None

    def padded(self, metres: float) -> BBox:
        """The box grown by ``metres`` on every side."""
        dlat = math.degrees(metres / EARTH_RADIUS_M)
        dlon = dlat / max(math.cos(math.radians(self.center.lat)), 1e-6)
        return BBox(
            max(self.south - dlat, -85.0),
            max(self.west - dlon, -180.0),
            min(self.north + dlat, 85.0),
            min(self.east + dlon, 180.0),
        )

    @classmethod
    def around(cls, points: list[LatLon], pad_m: float) -> BBox:
        lats = [p.lat for p in points]
        lons = [p.lon for p in points]
        eps = 1e-6
        return cls(min(lats) - eps, min(lons) - eps, max(lats) + eps, max(lons) + eps).padded(pad_m)


def local_crs(center: LatLon) -> CRS:
    """Transverse Mercator centred on ``center`` (rounded to 1e-6 deg so maps compare equal)."""
    lat0, lon0 = round(center.lat, 6), round(center.lon, 6)
    return CRS.from_proj4(
        f"+proj=tmerc +lat_0={lat0} +lon_0={lon0} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"
    )


@functools.lru_cache(maxsize=256)
def _local_transformer(lat0: float, lon0: float) -> Transformer:
    return Transformer.from_crs(CRS.from_epsg(4326), local_crs(LatLon(lat0, lon0)), always_xy=True)


def local_transformer(center: LatLon) -> Transformer:
    """WGS84 ``(lon, lat)`` -> metres ``(x, y)`` in :func:`local_crs` of ``center``;
    ``direction="INVERSE"`` goes back. Cached (by the CRS's rounded centre): building one takes
    ~50 ms, far more than the transforms a corridor then needs. pyproj's Transformer is
    thread-safe since 3.1."""
    return _local_transformer(round(center.lat, 6), round(center.lon, 6))


def transformer_around(points: Sequence[LatLon]) -> Transformer:
    """:func:`local_transformer` centred near the bounding box of ``points``: its centre
    rounded to 0.01 deg, so the routes over one area share one (building one costs ~10 ms a
    route). For metres around a route (corridors), not a map's grid: a centre up to ~0.6 km
    off changes lengths within 10 km of it by less than 1e-6 (the scale grows as x^2/2R^2)."""
    lats = [p.lat for p in points]
    lons = [p.lon for p in points]
    lat0, lon0 = (min(lats) + max(lats)) / 2, (min(lons) + max(lons)) / 2
    return local_transformer(LatLon(round(lat0, 2), round(lon0, 2)))


MIN_GSD_M = 0.05
MAX_GSD_M = 100.0
"""Ground sampling distances a grid accepts [m/px]."""

MAX_GRID_SPAN_DEG = 10.0
"""The widest box a grid covers, in latitude and in longitude [deg] (a city is < 0.5)."""


@dataclass(frozen=True)
class Grid:
    """The raster grid of a map: a north-up grid of square pixels in a metric CRS.

    ``x0, y0`` is the outer top-left corner of pixel ``[0, 0]`` in CRS metres.
    """

    crs_wkt: str
    x0: float
    y0: float
    gsd_m: float
    width: int
    height: int

    @classmethod
    def for_bbox(cls, bbox: BBox, gsd_m: float) -> Grid:
        """The smallest grid in the local CRS that covers ``bbox`` at ``gsd_m`` metres/pixel."""
        if not (math.isfinite(gsd_m) and MIN_GSD_M <= gsd_m <= MAX_GSD_M):
            raise InputError(
                f"gsd must be between {MIN_GSD_M:g} and {MAX_GSD_M:g} m/px, got {gsd_m!r}"
            )
        span = max(bbox.north - bbox.south, bbox.east - bbox.west)
        if span > MAX_GRID_SPAN_DEG:
            # the grid is a local projection centred on the box: far from its centre it
            # distorts, and half a world away it has no finite coordinates at all
            raise InputError(
                f"bbox spans {span:.4g} deg; a map covers at most {MAX_GRID_SPAN_DEG:g} deg "
                "of latitude and of longitude"
            )
        crs = local_crs(bbox.center)
        fwd = Transformer.from_crs(CRS.from_epsg(4326), crs, always_xy=True)
        lons = np.array(
            [bbox.west, bbox.east, bbox.east, bbox.west, bbox.center.lon, bbox.center.lon]
        )
        lats = np.array([bbox.south, bbox.south, bbox.north, bbox.north, bbox.south, bbox.north])
        xs, ys = fwd.transform(lons, lats)
        x0 = math.floor(float(np.min(xs)) / gsd_m) * gsd_m
        y0 = math.ceil(float(np.max(ys)) / gsd_m) * gsd_m
        width = math.ceil((float(np.max(xs)) - x0) / gsd_m)
        height = math.ceil((y0 - float(np.min(ys))) / gsd_m)
        return cls(crs.to_wkt(), x0, y0, gsd_m, width, height)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    def window(self, r0: int, c0: int, height: int, width: int, step: int = 1) -> Grid:
        """The grid of ``height`` x ``width`` pixels of ``step`` x ``step`` of this one's,
        the first one's top-left corner that of pixel ``[r0, c0]`` (``step`` 1: the pixels
        ``[r0:r0+height, c0:c0+width]`` as a grid of their own)."""
        g = self.gsd_m
        return Grid(self.crs_wkt, self.x0 + c0 * g, self.y0 - r0 * g, g * step, width, height)

    @property
    def geotransform(self) -> tuple[float, float, float, float, float, float]:
        """GDAL geotransform ``(x0, gsd, 0, y0, 0, -gsd)``."""
        return (self.x0, self.gsd_m, 0.0, self.y0, 0.0, -self.gsd_m)

    @cached_property
    def crs(self) -> CRS:
        return CRS.from_wkt(self.crs_wkt)

    @cached_property
    def _to_crs(self) -> Transformer:
        return Transformer.from_crs(CRS.from_epsg(4326), self.crs, always_xy=True)

    @cached_property
    def _to_wgs84(self) -> Transformer:
        return Transformer.from_crs(self.crs, CRS.from_epsg(4326), always_xy=True)

    def xy_to_pixel(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        """CRS metres -> continuous pixel ``(col, row)``."""
        return (x - self.x0) / self.gsd_m - 0.5, (self.y0 - y) / self.gsd_m - 0.5

    def pixel_to_xy(self, col: FloatArray, row: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Continuous pixel ``(col, row)`` -> CRS metres."""
        return self.x0 + (col + 0.5) * self.gsd_m, self.y0 - (row + 0.5) * self.gsd_m

    @overload
    def to_pixel(self, lat: float, lon: float) -> tuple[float, float]: ...
    @overload
    def to_pixel(self, lat: FloatArray, lon: FloatArray) -> tuple[FloatArray, FloatArray]: ...
    def to_pixel(self, lat, lon):  # type: ignore[no-untyped-def]
        """WGS84 [deg] -> continuous pixel ``(col, row)``."""
        x, y = self._to_crs.transform(lon, lat)
        col, row = self.xy_to_pixel(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        if np.ndim(col) == 0:
            return float(col), float(row)
        return col, row

    @overload
    def to_latlon(self, col: float, row: float) -> tuple[float, float]: ...
    @overload
    def to_latlon(self, col: FloatArray, row: FloatArray) -> tuple[FloatArray, FloatArray]: ...
    def to_latlon(self, col, row):  # type: ignore[no-untyped-def]
        """Continuous pixel ``(col, row)`` -> WGS84 ``(lat, lon)`` [deg]."""
        x, y = self.pixel_to_xy(np.asarray(col, dtype=float), np.asarray(row, dtype=float))
        lon, lat = self._to_wgs84.transform(x, y)
        if np.ndim(lat) == 0:
            return float(lat), float(lon)
        return np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)

    def pixel_of(self, p: LatLon, what: str = "point") -> tuple[int, int]:
        """The pixel ``(row, col)`` holding ``p``; a clear error when it is off the map."""
        col, row = self.to_pixel(p.lat, p.lon)
        r, c = round(row), round(col)
        if not (0 <= r < self.height and 0 <= c < self.width):
            lat_s, lon_w = self.to_latlon(-0.5, self.height - 0.5)
            lat_n, lon_e = self.to_latlon(self.width - 0.5, -0.5)
            raise InputError(
                f"{what} {p.lat:.6f},{p.lon:.6f} is off the map, which covers about "
                f"lat {lat_s:.5f}..{lat_n:.5f}, lon {lon_w:.5f}..{lon_e:.5f}"
            )
        return r, c

    def bbox(self) -> BBox:
        """The WGS84 box around the grid."""
        cols = np.array([-0.5, self.width - 0.5, self.width - 0.5, -0.5])
        rows = np.array([-0.5, -0.5, self.height - 0.5, self.height - 0.5])
        lat, lon = self.to_latlon(cols, rows)
        return BBox(float(lat.min()), float(lon.min()), float(lat.max()), float(lon.max()))


@dataclass(frozen=True)
class PixelAffine:
    """Affine stand-ins for a grid's projection, for clients that draw in map pixels (the
    dashboard): ``col = a*lon + b*lat + c``, ``row = d*lon + e*lat + f`` and back.

    Over a city-sized map the local transverse Mercator is affine in (lon, lat) to well under
    a pixel; ``max_error_m`` is the largest miss of either direction at the sample points.
    """

    to_pixel: tuple[float, float, float, float, float, float]
    """(col, row) from (lon, lat) [deg]."""
    to_lonlat: tuple[float, float, float, float, float, float]
    """(lon, lat) [deg] from (col, row)."""
    max_error_m: float


def affine_approximation(grid: Grid, samples: int = 9) -> PixelAffine:
    """Least-squares :class:`PixelAffine` of ``grid`` over ``samples`` x ``samples`` points
    spanning the whole map (pixel edges included)."""
    t = np.linspace(0.0, 1.0, samples)
    mesh_cols, mesh_rows = np.meshgrid(-0.5 + t * grid.width, -0.5 + t * grid.height)
    cols, rows = mesh_cols.ravel(), mesh_rows.ravel()
    lat, lon = grid.to_latlon(cols, rows)
    ones = np.ones_like(cols)
    geo = np.stack([lon, lat, ones], axis=1)
    pix = np.stack([cols, rows, ones], axis=1)
    fwd, *_ = np.linalg.lstsq(geo, pix[:, :2], rcond=None)  # (3, 2): lon, lat, 1 -> col, row
    inv, *_ = np.linalg.lstsq(pix, geo[:, :2], rcond=None)  # (3, 2): col, row, 1 -> lon, lat
    miss_px = np.hypot(*(geo @ fwd - pix[:, :2]).T)
    back_col, back_row = grid.to_pixel((pix @ inv)[:, 1], (pix @ inv)[:, 0])
    miss_back_px = np.hypot(back_col - cols, back_row - rows)
    err = float(max(miss_px.max(), miss_back_px.max())) * grid.gsd_m

    def coeffs(m: npt.NDArray[np.floating]) -> tuple[float, float, float, float, float, float]:
        a, b, c = (float(v) for v in m[:, 0])
        d, e, f = (float(v) for v in m[:, 1])
        return (a, b, c, d, e, f)

    return PixelAffine(coeffs(fwd), coeffs(inv), err)


def equirect_pixel_to_latlon(
    lat1: float, lon1: float, r_m: float, dx: FloatArray, dy: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The paper's pixel -> GPS formulas about the image centre ``(lat1, lon1)`` [deg].

    ``r_m`` is metres per pixel, ``dx, dy`` pixel offsets from the centre (``dy`` down).
    """
    lat2 = lat1 - np.degrees(np.arcsin(r_m * dy / EARTH_RADIUS_M))
    lon2 = lon1 + np.degrees(np.arcsin(r_m * dx / (EARTH_RADIUS_M * math.cos(math.radians(lat1)))))
    return lat2, lon2


def equirect_latlon_to_pixel(
    lat1: float, lon1: float, r_m: float, lat2: FloatArray, lon2: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Inverse of :func:`equirect_pixel_to_latlon`: GPS -> pixel offsets ``(dx, dy)``."""
    dy = -np.sin(np.radians(lat2 - lat1)) * EARTH_RADIUS_M / r_m
    dx = np.sin(np.radians(lon2 - lon1)) * EARTH_RADIUS_M * math.cos(math.radians(lat1)) / r_m
    return dx, dy


def ground_distance_m(a: LatLon, b: LatLon) -> float:
    """Geodesic distance on the WGS84 ellipsoid [m]."""
    from pyproj import Geod

    _, _, dist = Geod(ellps="WGS84").inv(a.lon, a.lat, b.lon, b.lat)
    return float(dist)
