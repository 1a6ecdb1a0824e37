"""The geofence corridor: an inclusion polygon a buffer's width around the route.

The route is buffered in a local transverse Mercator projection (metres), so the corridor is
the same width everywhere, then simplified by a tenth of the width: the boundary stays between
0.9 and 1.1 x ``buffer_m`` from the route, with far fewer vertices than the round buffer
(autopilots keep fence vertices in a small storage).
"""

from __future__ import annotations

from collections.abc import Sequence

from pyproj import CRS, Transformer
from shapely import LineString, Polygon

from saferoute.errors import InputError
from saferoute.geo import LatLon, local_crs

DEFAULT_BUFFER_M = 20.0
MIN_BUFFER_M = 5.0
MAX_BUFFER_M = 1000.0


def check_buffer(buffer_m: float) -> float:
    if not (isinstance(buffer_m, int | float) and MIN_BUFFER_M <= buffer_m <= MAX_BUFFER_M):
        raise InputError(
            f"the geofence buffer must be {MIN_BUFFER_M:g} to {MAX_BUFFER_M:g} m, got {buffer_m!r}"
        )
    return float(buffer_m)


def corridor(route: Sequence[LatLon], buffer_m: float = DEFAULT_BUFFER_M) -> list[LatLon]:
    """The inclusion polygon around ``route``, counter-clockwise, ring not closed.

    Parameters
    ----------
    route
        The route's waypoints, in flight order (at least 2).
    buffer_m
        Half-width of the corridor [m], 5 to 1000.
    """
    check_buffer(buffer_m)
    if len(route) < 2:
        raise InputError(
            f"a geofence corridor needs a route of at least 2 points, got {len(route)}"
        )
    lats = [p.lat for p in route]
    lons = [p.lon for p in route]
    centre = LatLon((min(lats) + max(lats)) / 2, (min(lons) + max(lons)) / 2)
    crs = local_crs(centre)
    wgs84 = CRS.from_epsg(4326)
    forward = Transformer.from_crs(wgs84, crs, always_xy=True)
    back = Transformer.from_crs(crs, wgs84, always_xy=True)
    x, y = forward.transform(lons, lats)
    line = LineString(list(zip(x, y, strict=True)))
    shape = line.buffer(buffer_m, quad_segs=4).simplify(buffer_m / 10)
    if not isinstance(shape, Polygon):  # a buffer of a line is one polygon; be explicit
        raise InputError("the route's corridor is not a single polygon")
    ring = shape.exterior
    if not ring.is_ccw:
        ring = ring.reverse()
    xs, ys = ring.xy
    lon, lat = back.transform(list(xs)[:-1], list(ys)[:-1])
    return [LatLon(round(a, 7), round(o, 7)) for a, o in zip(lat, lon, strict=True)]
