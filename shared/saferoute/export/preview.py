"""A PNG picture of the route over the class map, for a human to check before take-off.

Colours follow the paper's figures: danger red, safe green, neutral left as the grey base,
no-data dark. Obstacles too tall for the mission's altitude (with the clearance and lateral
margin of its receipt, or the defaults) are shaded purple. The straight line start -> goal
is dashed for comparison, the route is drawn in blue with a white outline, waypoints as
dots. A strip below holds a legend and the receipt's headline numbers. Maps larger than
:data:`MAX_SIDE_PX` are shrunk (keeping the aspect ratio) and small ones enlarged by an
integer factor so lines and text stay legible.
"""

from __future__ import annotations

import io
import math
import unicodedata
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw, ImageFont

from saferoute import memo
from saferoute.classes import DANGER, NEUTRAL, NODATA, SAFE
from saferoute.constraints import Flight
from saferoute.errors import InputError
from saferoute.export._common import summary_lines
from saferoute.fileio import atomic_write
from saferoute.mapfile import ClassMap
from saferoute.mission import Mission
from saferoute.obstacles import DEFAULT_CLEARANCE_M, DEFAULT_LATERAL_M, ObstacleConstraint
from saferoute.sora import DENSITY_BANDS
from saferoute.tiledrules import BLOCKED
from saferoute.zones.model import ZoneShape

RGB = tuple[int, int, int]
Image8 = npt.NDArray[np.uint8]
FloatArray = npt.NDArray[np.float64]

MAX_SIDE_PX = 2000
"""Longest side of the map part of the picture [px]."""
MIN_SIDE_PX = 800
"""Maps shorter than this on their long side are enlarged by an integer factor [px]."""

GREY: RGB = (160, 160, 160)
DANGER_RED: RGB = (215, 48, 39)
SAFE_GREEN: RGB = (26, 152, 80)
SAFE_ALPHA = 0.55
"""Safe ground is green blended over the grey, so it reads as 'better' and not as a layer."""
NODATA_DARK: RGB = (45, 45, 45)
ROUTE_BLUE: RGB = (30, 90, 255)
OUTLINE: RGB = (255, 255, 255)
STRAIGHT_DARK: RGB = (25, 25, 25)
WAYPOINT_NAVY: RGB = (0, 20, 110)
OBSTACLE_PURPLE: RGB = (120, 40, 160)
OBSTACLE_ALPHA = 0.7
"""The envelope of obstacles too tall for the flight: purple over the map, the map showing."""
START_WHITE: RGB = (255, 255, 255)
GOAL_BLACK: RGB = (0, 0, 0)
_EPOCH = datetime(2000, 1, 1, tzinfo=UTC)
"""A departure for the obstacle rule, which does not depend on time."""
_SHIFT = 4
"""Fractional bits of OpenCV drawing coordinates: lines land on sub-pixel positions."""


def _blend(top: RGB, base: RGB, alpha: float) -> RGB:
    r, g, b = (round(alpha * t + (1.0 - alpha) * s) for t, s in zip(top, base, strict=True))
    return (r, g, b)


SAFE_SHOWN = _blend(SAFE_GREEN, GREY, SAFE_ALPHA)


def palette() -> Image8:
    lut = np.empty((256, 3), dtype=np.uint8)
    lut[:] = NODATA_DARK  # unknown codes are shown as no data
    lut[NODATA] = NODATA_DARK
    lut[SAFE] = SAFE_SHOWN
    lut[NEUTRAL] = GREY
    lut[DANGER] = DANGER_RED
    lut[BLOCKED] = OBSTACLE_PURPLE  # a tiled map's baked obstacle envelope
    return lut


def overlay_rgba(classes: npt.NDArray[np.uint8]) -> Image8:
    """The weight map as a layer to lay over a :data:`GREY` base: danger red, safe green at
    :data:`SAFE_ALPHA`, neutral transparent, no data dark (RGBA, one pixel per map pixel).

    Laid over the grey it gives exactly :func:`palette`'s colours, so the dashboard and the
    PNG previews show the same map.
    """
    lut = np.zeros((256, 4), dtype=np.uint8)
    lut[:] = (*NODATA_DARK, 255)  # unknown codes are shown as no data
    lut[SAFE] = (*SAFE_GREEN, round(255 * SAFE_ALPHA))
    lut[NEUTRAL] = (*GREY, 0)
    lut[DANGER] = (*DANGER_RED, 255)
    lut[BLOCKED] = (*OBSTACLE_PURPLE, 255)
    out: Image8 = lut[classes]
    return out


def overlay_png(classes: npt.NDArray[np.uint8]) -> bytes:
    """:func:`overlay_rgba` as PNG bytes."""
    return rgba_png(overlay_rgba(classes))


def obstacles_rgba(envelope: npt.NDArray[np.bool_]) -> Image8:
    """The obstacle envelope as a layer (RGBA, one pixel per map pixel): pixels the flight may
    not enter shaded :data:`OBSTACLE_PURPLE` at :data:`OBSTACLE_ALPHA`, the rest transparent
    (the same shade the PNG preview lays over the map)."""
    out = np.zeros((*envelope.shape, 4), dtype=np.uint8)
    out[envelope] = (*OBSTACLE_PURPLE, round(255 * OBSTACLE_ALPHA))
    return out


POPULATION_RGBA: tuple[tuple[int, int, int, int], ...] = (
    (255, 255, 255, 0),
    (255, 255, 178, 150),
    (254, 204, 92, 175),
    (253, 141, 60, 200),
    (227, 26, 28, 220),
    (128, 0, 38, 235),
)
"""People on the ground by the rows of SORA's Table 2 (:data:`saferoute.sora.BAND_NAMES`):
nobody to speak of transparent, then yellow to dark red as the iGRC row rises."""


def population_rgba(density: npt.NDArray[np.floating[Any]]) -> Image8:
    """People/km^2 as a layer (RGBA, one pixel per map pixel), coloured by the SORA density
    row each pixel falls in (:data:`POPULATION_RGBA`; a density on a row's edge belongs to the
    row above, as in the table)."""
    rows = np.searchsorted(np.asarray(DENSITY_BANDS), np.nan_to_num(density), side="right")
    out: Image8 = np.asarray(POPULATION_RGBA, dtype=np.uint8)[rows]
    return out


def rgba_png(rgba: Image8) -> bytes:
    """An RGBA layer as PNG bytes."""
    buf = io.BytesIO()
    Image.fromarray(rgba).save(buf, format="PNG")
    return buf.getvalue()


def scale_for(height: int, width: int) -> float:
    """Picture pixels per map pixel for a map of ``height`` x ``width`` pixels."""
    long_side = max(height, width)
    if long_side > MAX_SIDE_PX:
        return MAX_SIDE_PX / long_side
    if long_side < MIN_SIDE_PX:
        return float(math.ceil(MIN_SIDE_PX / long_side))
    return 1.0


def map_image(classes: npt.NDArray[np.uint8]) -> tuple[Image8, float, float]:
    """The coloured map and its scale (x, y) in picture pixels per map pixel."""
    h, w = classes.shape
    s = scale_for(h, w)
    out_w, out_h = max(1, round(w * s)), max(1, round(h * s))
    if s < 1.0:
        # Colour a strided copy at about twice the final size, then area-average: thin roads
        # stay visible as a tint, and memory stays bounded for huge maps.
        k = max(1, int(1.0 / (2.0 * s)))
        small = palette()[classes[::k, ::k]]
        rgb = cv2.resize(small, (out_w, out_h), interpolation=cv2.INTER_AREA)
    else:
        rgb = cv2.resize(palette()[classes], (out_w, out_h), interpolation=cv2.INTER_NEAREST)
    return np.ascontiguousarray(rgb, dtype=np.uint8), out_w / w, out_h / h


def _points(cols: FloatArray, rows: FloatArray, sx: float, sy: float) -> npt.NDArray[np.int32]:
    # Map pixel centres sit at integer (col, row); picture pixel i spans [i - 0.5, i + 0.5].
    x = ((cols + 0.5) * sx - 0.5) * (1 << _SHIFT)
    y = ((rows + 0.5) * sy - 0.5) * (1 << _SHIFT)
    return np.stack([np.round(x), np.round(y)], axis=1).astype(np.int32)


def _dashed(img: Image8, p0: FloatArray, p1: FloatArray, color: RGB, thick: int) -> None:
    """A dashed line from ``p0`` to ``p1`` (shifted picture coordinates)."""
    d = p1 - p0
    length = float(np.hypot(d[0], d[1]))
    dash = 5.0 * thick * (1 << _SHIFT)
    t = 0.0
    while t < length:
        a = p0 + d * (t / length)
        b = p0 + d * (min(t + dash, length) / length)
        cv2.line(
            img, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), color, thick, cv2.LINE_AA, _SHIFT
        )
        t += 2.0 * dash


def _route_pixels(
    cmap: ClassMap, mission: Mission, pixel_path: npt.NDArray[np.generic] | None
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``(cols, rows)`` of the route line and of the waypoints, in map pixels."""
    lats = np.array([p.lat for p in mission.waypoints])
    lons = np.array([p.lon for p in mission.waypoints])
    wp_cols, wp_rows = cmap.grid.to_pixel(lats, lons)
    if pixel_path is None:
        return wp_cols, wp_rows, wp_cols, wp_rows
    path = np.asarray(pixel_path, dtype=float)
    if path.ndim != 2 or path.shape[1] != 2 or len(path) < 2:
        raise InputError(
            f"pixel_path must be an (N, 2) array of (row, col), N >= 2, got {path.shape}"
        )
    return path[:, 1], path[:, 0], wp_cols, wp_rows


def _draw_route(
    img: Image8,
    cmap: ClassMap,
    mission: Mission,
    pixel_path: npt.NDArray[np.generic] | None,
    sx: float,
    sy: float,
) -> None:
    cols, rows, wp_cols, wp_rows = _route_pixels(cmap, mission, pixel_path)
    thick = max(2, round(max(img.shape[:2]) / 350))
    line = _points(cols, rows, sx, sy)
    wps = _points(wp_cols, wp_rows, sx, sy)

    _dashed(img, wps[0].astype(float), wps[-1].astype(float), STRAIGHT_DARK, max(1, thick // 2 + 1))
    cv2.polylines(img, [line], False, OUTLINE, thick + 4, cv2.LINE_AA, _SHIFT)
    cv2.polylines(img, [line], False, ROUTE_BLUE, thick, cv2.LINE_AA, _SHIFT)
    _markers(img, wps, thick)


def _markers(img: Image8, wps: npt.NDArray[np.int32], thick: int) -> None:
    """Waypoint dots, a white circle at the start and a black square at the goal."""
    aa, ring = cv2.LINE_AA, 2 << _SHIFT
    r = (thick + 3) << _SHIFT
    for x, y in wps[1:-1]:
        cv2.circle(img, (int(x), int(y)), r, OUTLINE, -1, aa, _SHIFT)
        cv2.circle(img, (int(x), int(y)), r - ring, WAYPOINT_NAVY, -1, aa, _SHIFT)
    big = 2 * r
    x, y = (int(v) for v in wps[0])
    cv2.circle(img, (x, y), big, GOAL_BLACK, -1, aa, _SHIFT)
    cv2.circle(img, (x, y), big - ring, START_WHITE, -1, aa, _SHIFT)
    x, y = (int(v) for v in wps[-1])
    for half, color in ((big, START_WHITE), (big - ring, GOAL_BLACK)):
        cv2.rectangle(img, (x - half, y - half), (x + half, y + half), color, -1, aa, _SHIFT)


ZONE_RGB: dict[str, RGB] = {
    "PROHIBITED": (150, 0, 170),
    "REQ_AUTHORISATION": (255, 128, 0),
    "CONDITIONAL": (230, 200, 0),
    "NO_RESTRICTION": (0, 160, 210),
}
"""UAS zones by restriction: outlined, filled translucent, labelled with id and restriction."""
ZONE_ALPHA = 0.35


def _draw_zones(
    img: Image8, cmap: ClassMap, zones: Sequence[ZoneShape], sx: float, sy: float
) -> Image8:
    """``img`` with ``zones`` drawn under the route (fills blended, then outlines, labels)."""
    if not zones:
        return img
    thick = max(2, round(max(img.shape[:2]) / 500))
    polygons = []
    for z in zones:
        color = ZONE_RGB[z.properties["restriction"]]
        for poly in getattr(z.shape, "geoms", [z.shape]):
            rings = [poly.exterior, *poly.interiors]
            pts = []
            for ring in rings:
                lon, lat = np.asarray(ring.xy[0]), np.asarray(ring.xy[1])
                cols, rows = cmap.grid.to_pixel(lat, lon)
                pts.append(_points(cols, rows, sx, sy))
            polygons.append((pts, color))
    fill = img.copy()
    for pts, color in polygons:
        cv2.fillPoly(fill, pts, color, cv2.LINE_AA, _SHIFT)
    out = cv2.addWeighted(fill, ZONE_ALPHA, img, 1.0 - ZONE_ALPHA, 0.0)
    for pts, color in polygons:
        cv2.polylines(out, pts, True, color, thick, cv2.LINE_AA, _SHIFT)
    size = max(12, min(28, img.shape[1] // 70))
    font, unicode_ok = _font(size)
    picture = Image.fromarray(out)
    draw = ImageDraw.Draw(picture)
    h, w = img.shape[:2]
    for z in zones:
        p = z.properties
        label = f"{p['id']} {p['restriction']}" + (" (advisory)" if p.get("advisory") else "")
        label = label if unicode_ok else _ascii(label)
        c = z.shape.representative_point()
        col, row = cmap.grid.to_pixel(c.y, c.x)
        x = min(max(((col + 0.5) * sx), 2.0), w - 2.0)
        y = min(max(((row + 0.5) * sy), 2.0), h - 2.0)
        draw.text(
            (x, y),
            label,
            fill=ZONE_RGB[p["restriction"]],
            font=font,
            anchor="mm",
            stroke_width=2,
            stroke_fill=(255, 255, 255),
        )
    return np.asarray(picture, dtype=np.uint8).copy()


def _font(size: int) -> tuple[ImageFont.FreeTypeFont | ImageFont.ImageFont, bool]:
    """A font of ``size`` px and whether it covers more than ASCII.

    Pillow's built-in font has ASCII glyphs only, so names such as "Töölö" need a system font;
    DejaVu Sans is on most Linux systems and Pillow finds it under /usr/share/fonts.
    """
    try:
        return ImageFont.truetype("DejaVuSans.ttf", size), True
    except OSError:
        return ImageFont.load_default(size=size), False


def _ascii(text: str) -> str:
    """``text`` with accents dropped and other non-ASCII characters as ``?``."""
    folded = unicodedata.normalize("NFKD", text)
    return (
        "".join(c for c in folded if not unicodedata.combining(c))
        .encode("ascii", "replace")
        .decode()
    )


_LEGEND: tuple[tuple[str, RGB], ...] = (
    ("danger", DANGER_RED),
    ("neutral", GREY),
    ("safe", SAFE_SHOWN),
    ("no data", NODATA_DARK),
    ("too tall", OBSTACLE_PURPLE),
    ("route", ROUTE_BLUE),
    ("straight line", STRAIGHT_DARK),
    ("start", START_WHITE),
    ("goal", GOAL_BLACK),
)


def _caption(width: int, mission: Mission, zones: Sequence[ZoneShape] = ()) -> Image8:
    """A white strip ``width`` px wide: legend swatches, then the summary lines."""
    size = max(14, min(32, width // 55))
    font, unicode_ok = _font(size)
    pad, gap = size // 2, size
    lines = summary_lines(mission)
    if not unicode_ok:
        lines = [_ascii(t) for t in lines]

    # Lay the legend out in rows that fit the width (a narrow map wraps it).
    rows: list[list[tuple[str, RGB, int]]] = [[]]
    x = pad
    probe = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    shown = {z.properties["restriction"] for z in zones}
    legend = [*_LEGEND, *((f"{r} zone", ZONE_RGB[r]) for r in ZONE_RGB if r in shown)]
    for label, color in legend:
        w = size + pad // 2 + round(probe.textlength(label, font=font)) + gap
        if rows[-1] and x + w > width - pad:
            rows.append([])
            x = pad
        rows[-1].append((label, color, x))
        x += w
    line_h = round(size * 1.4)
    height = pad + line_h * (len(rows) + len(lines)) + pad
    strip = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(strip)
    y = pad
    for row in rows:
        for label, color, x0 in row:
            draw.rectangle((x0, y, x0 + size, y + size), fill=color, outline=(0, 0, 0))
            draw.text((x0 + size + pad // 2, y), label, fill=(0, 0, 0), font=font)
        y += line_h
    for text in lines:
        draw.text((pad, y), text, fill=(0, 0, 0), font=font)
        y += line_h
    return np.asarray(strip, dtype=np.uint8)


def obstacle_envelope(cmap: ClassMap, mission: Mission) -> npt.NDArray[np.bool_] | None:
    """Map pixels the mission may not fly over or near: the obstacle rule's envelope at its
    altitude, with the margins its receipt names (``None``: the map knows no obstacles)."""
    section = mission.receipt.get("obstacles")
    section = section if isinstance(section, dict) else {}
    rule = ObstacleConstraint(
        float(section.get("clearance_m", DEFAULT_CLEARANCE_M)),
        float(section.get("lateral_m", DEFAULT_LATERAL_M)),
    )
    home = mission.waypoints[0]
    flight = Flight(home, mission.waypoints[-1], mission.altitude_m, mission.speed_mps, _EPOCH)
    return rule.envelope(cmap, flight)


def _base(cmap: ClassMap, mission: Mission) -> tuple[Image8, float, float]:
    """The coloured map with the obstacles too tall for the mission shaded: the same for
    every mission at one altitude on one map, so kept (:func:`saferoute.memo.derived`); a
    copy to draw on."""
    env = obstacle_envelope(cmap, mission)
    sources = (cmap.classes,) if env is None else (cmap.classes, env)

    def compute() -> tuple[Image8, float, float]:
        img, sx, sy = map_image(cmap.classes)
        _shade_obstacles(img, env)
        img.setflags(write=False)
        return img, sx, sy

    img, sx, sy = memo.derived(sources, ("preview base",), compute)
    return img.copy(), sx, sy


def _shade_obstacles(img: Image8, env: npt.NDArray[np.bool_] | None) -> None:
    if env is None or not env.any():
        return
    shade = cv2.resize(
        env.astype(np.float32), (img.shape[1], img.shape[0]), interpolation=cv2.INTER_AREA
    )[..., None]
    purple = np.array(OBSTACLE_PURPLE, np.float32)
    mixed = img * (1 - OBSTACLE_ALPHA * shade) + purple * (OBSTACLE_ALPHA * shade)
    img[:] = np.round(mixed).astype(np.uint8)


def render(
    mission: Mission,
    cmap: ClassMap,
    pixel_path: npt.NDArray[np.generic] | None = None,
    zones: Sequence[ZoneShape] = (),
) -> Image8:
    """The preview as an RGB array ``(H, W, 3)``: the map on top, the caption strip below.

    Parameters
    ----------
    mission
        The mission; its waypoints are drawn as dots, the first and last as start and goal.
    cmap
        The class map under the route.
    pixel_path
        Optional ``(N, 2)`` array of map pixels ``(row, col)`` to draw as the route (the
        planner's path); by default the polyline through the waypoints.
    zones
        UAS zones to draw under the route, coloured by restriction and labelled.
    """
    img, sx, sy = _base(cmap, mission)
    img = _draw_zones(img, cmap, zones, sx, sy)
    _draw_route(img, cmap, mission, pixel_path, sx, sy)
    return np.vstack([img, _caption(img.shape[1], mission, zones)])


def to_bytes(
    mission: Mission,
    cmap: ClassMap,
    pixel_path: npt.NDArray[np.generic] | None = None,
    zones: Sequence[ZoneShape] = (),
) -> bytes:
    """The preview as PNG bytes (see :func:`render`)."""
    buf = io.BytesIO()
    Image.fromarray(render(mission, cmap, pixel_path, zones)).save(buf, format="PNG")
    return buf.getvalue()


def write(
    mission: Mission,
    path: Path,
    cmap: ClassMap,
    pixel_path: npt.NDArray[np.generic] | None = None,
    zones: Sequence[ZoneShape] = (),
) -> None:
    """Write the preview as a PNG file, atomically."""
    atomic_write(path, to_bytes(mission, cmap, pixel_path, zones))
