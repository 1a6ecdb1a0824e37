"""Writers for the files a user takes to their tools, chosen by file extension.

========== ===================================================== ============================
extension  format                                                module
========== ===================================================== ============================
.geojson   GeoJSON (RFC 7946) route + waypoints                   :mod:`.geojson`
.kml       KML 2.2 route + waypoints (Google Earth, Mission Pl.)  :mod:`.kml`
.waypoints ``QGC WPL 110`` text mission (Mission Planner)         :mod:`.waypoints_file`
.plan      QGroundControl plan (JSON)                             :mod:`.qgc_plan`
.png       preview over the class map (needs the map)             :mod:`.preview`
.oi.json   ASTM F3548-21 operational intent (4D volumes, UTM)     :mod:`.intent`
.fb.json   Flight Blender flight declaration (the same volumes)   :mod:`.flight_blender`
.kmz       DJI WPML mission (DJI Pilot 2, FlightHub 2)            :mod:`.wpml`
========== ===================================================== ============================

Altitudes are metres above home (MAVLink frame 3; WPML ``relativeToStartPoint``) except in the
UTM files, which F3548 wants in metres above the WGS84 ellipsoid (see :mod:`.intent`). Every
file is written atomically; :func:`to_bytes` renders any format to memory for the API to serve.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from saferoute.errors import InputError
from saferoute.export import (
    flight_blender,
    geojson,
    intent,
    kml,
    preview,
    qgc_plan,
    waypoints_file,
    wpml,
)
from saferoute.export.intent import IntentOptions
from saferoute.fence import FencePolygon
from saferoute.fileio import atomic_write
from saferoute.mapfile import ClassMap
from saferoute.mission import Mission
from saferoute.zones.model import ZoneShape

MEDIA_TYPES: dict[str, str] = {
    ".geojson": "application/geo+json",
    ".kml": "application/vnd.google-earth.kml+xml",
    ".waypoints": "text/plain; charset=utf-8",
    ".plan": "application/json",
    ".png": "image/png",
    ".oi.json": "application/json",
    ".fb.json": "application/json",
    ".kmz": "application/vnd.google-earth.kmz",
}
"""Each format with the media type it is served as: the one list of formats."""
FORMATS: tuple[str, ...] = tuple(MEDIA_TYPES)
"""Accepted file extensions, lower case (``.oi.json`` and ``.fb.json`` are two-part), in
:data:`MEDIA_TYPES`' order (the CLI, the worker and the API's ``route.<format>`` downloads all
take theirs from here)."""
UTM_FORMATS = frozenset({".oi.json", ".fb.json"})
"""The formats built from the 4D volumes of :mod:`.intent` (they take :class:`IntentOptions`)."""

__all__ = [
    "FORMATS",
    "MEDIA_TYPES",
    "UTM_FORMATS",
    "IntentOptions",
    "check_path",
    "format_of",
    "media_type",
    "to_bytes",
    "write",
]


def format_of(name: str) -> str | None:
    """The format (in :data:`FORMATS`) a file name ends with, case-insensitive, or None."""
    lower = name.lower()
    matches = [ext for ext in FORMATS if lower.endswith(ext)]
    return max(matches, key=len) if matches else None


def media_type(ext: str) -> str:
    """The media type of format ``ext`` (``application/octet-stream`` if none is declared)."""
    return MEDIA_TYPES.get(ext, "application/octet-stream")


def check_path(path: Path, with_map: bool = False) -> str:
    """The format (extension, lower case) of output ``path``; checks it before any work.

    Parameters
    ----------
    path
        Target file.
    with_map
        Whether a class map will be available (a ``.png`` preview needs one).

    Raises
    ------
    InputError
        Unknown extension, ``.png`` without a map, or a folder that does not exist.
    """
    path = Path(path)
    ext = format_of(path.name)
    if ext is None:
        given = path.suffix.lower() or "(no extension)"
        raise InputError(
            f"{path.name}: unknown output format {given!r}; accepted: {', '.join(FORMATS)}"
        )
    if ext == ".png" and not with_map:
        raise InputError(f"{path.name}: a .png preview needs the class map (cmap)")
    if not path.parent.is_dir():
        raise InputError(f"{path}: folder {path.parent} does not exist")
    return ext


def to_bytes(
    mission: Mission,
    fmt: str,
    cmap: ClassMap | None = None,
    pixel_path: npt.NDArray[np.generic] | None = None,
    *,
    fence: Sequence[FencePolygon] = (),
    utm: IntentOptions | None = None,
    alternatives: Sequence[Mission] = (),
    zones: Sequence[ZoneShape] = (),
) -> bytes:
    """``mission`` in format ``fmt`` (an extension of :data:`FORMATS`, e.g. ``".kmz"``).

    Parameters
    ----------
    mission
        The mission to render.
    fmt
        The format, lower case, with its dot.
    cmap
        The class map, required for ``.png`` and unused otherwise.
    pixel_path
        Optional ``(N, 2)`` planner path of map pixels ``(row, col)``, drawn by ``.png``.
    fence
        Geofence polygons; only ``.plan`` carries a geofence.
    utm
        How the UTM formats (:data:`UTM_FORMATS`) build their volumes; default
        :class:`IntentOptions` (the default fence buffer, take-off elevation assumed 0).
    alternatives
        Other routes between the same ends (``plan --alternatives``); GeoJSON and KML carry
        them as separate features after the mission's own, the other formats hold one mission.
    zones
        UAS zones that apply to the flight, drawn by ``.geojson``, ``.kml`` and ``.png``
        (a ``.plan`` carries the blocking ones as exclusion polygons in ``fence``).

    Raises
    ------
    InputError
        Unknown format, or ``.png`` without ``cmap``.
    """
    if fmt == ".geojson":
        return geojson.to_string(mission, alternatives, zones).encode()
    if fmt == ".kml":
        return kml.to_bytes(mission, alternatives, zones)
    if fmt == ".waypoints":
        return waypoints_file.to_string(mission).encode()
    if fmt == ".plan":
        return qgc_plan.to_string(mission, fence).encode()
    if fmt == ".png":
        if cmap is None:
            raise InputError("a .png preview needs the class map (cmap)")
        return preview.to_bytes(mission, cmap, pixel_path, zones)
    if fmt == ".oi.json":
        return intent.to_string(mission, utm).encode()
    if fmt == ".fb.json":
        return flight_blender.to_string(mission, utm).encode()
    if fmt == ".kmz":
        return wpml.to_bytes(mission)
    raise InputError(f"unknown output format {fmt!r}; accepted: {', '.join(FORMATS)}")


def write(
    mission: Mission,
    path: Path,
    cmap: ClassMap | None = None,
    pixel_path: npt.NDArray[np.generic] | None = None,
    *,
    fence: Sequence[FencePolygon] = (),
    utm: IntentOptions | None = None,
    alternatives: Sequence[Mission] = (),
    zones: Sequence[ZoneShape] = (),
) -> None:
    """Write ``mission`` to ``path`` in the format its name ends with (see :data:`FORMATS`).

    ``path``'s extension (case-insensitive) picks the format; the other parameters are those
    of :func:`to_bytes`.

    Raises
    ------
    InputError
        Unknown extension, ``.png`` without ``cmap``, or a missing folder.
    """
    path = Path(path)
    ext = check_path(path, with_map=cmap is not None)
    atomic_write(
        path,
        to_bytes(
            mission,
            ext,
            cmap,
            pixel_path,
            fence=fence,
            utm=utm,
            alternatives=alternatives,
            zones=zones,
        ),
    )
