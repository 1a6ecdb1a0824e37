"""Where map data comes from, and the content address of a map built from it.

``osm-extracts``: a server-side folder of ``.osm.pbf`` files. Mappers publish what they see in
it (name, sha256, data extent) to Redis at start-up, so an API process can pick the extract
covering a bbox and name its version without having the files itself.

``overpass``: a configured Overpass API endpoint. Its data changes under the same URL, so its
version is the URL plus the UTC day: Overpass maps are rebuilt at most once a day.

``imagery``: the server's static-map imagery provider (``SAFEROUTE_IMAGERY_*``). Its version
is the provider's URL, the zoom and the UTC day, like Overpass; the zoom is the coarsest one
fine enough for the map's GSD, up to ``SAFEROUTE_IMAGERY_ZOOM``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from datetime import UTC, datetime
from functools import cached_property, lru_cache
from pathlib import Path
from typing import Any

from redis import Redis

from saferoute import obstacles, population
from saferoute.errors import InputError
from saferoute.geo import BBox, Grid
from saferoute.imagery import build as imagery_build
from saferoute.imagery.grid import zoom_for_gsd
from saferoute.imagery.providers import Provider, get_provider
from saferoute.mapbuild import CLASS_RULES_VERSION, check_grid
from services.core import keys
from services.core.settings import Settings, Source

OSM_LAYERS = (
    f"{obstacles.RULES_VERSION}@{obstacles.DEFAULT_BUILDING_HEIGHT_M:g}m+{population.METHOD}"
)
"""The companion layers of a map built from OSM, as the CLI's ``saferoute map`` builds them:
obstacle heights (untagged buildings at the default height) and the population estimate.
Part of the map's content address: a map built without them (or by other rules) has another
id, so it is never served to a mission that needs them."""


class SourceUnavailableError(RuntimeError):
    """The source exists in principle but cannot be used right now (e.g. no mapper yet)."""


@dataclass(frozen=True)
class ExtractInfo:
    name: str
    sha256: str
    extent: BBox
    size_bytes: int

    def to_json(self) -> str:
        e = self.extent
        return keys.canonical_json(
            {
                "sha256": self.sha256,
                "extent": [e.south, e.west, e.north, e.east],
                "bytes": self.size_bytes,
            }
        )

    @classmethod
    def from_json(cls, name: str, text: str | bytes) -> ExtractInfo:
        d = json.loads(text)
        return cls(name, d["sha256"], BBox(*d["extent"]), int(d["bytes"]))


@dataclass(frozen=True)
class MapSpec:
    """Everything a map's pixels depend on; ``map_id`` is its content address."""

    source: Source
    source_name: str
    """The extract's file name, or the Overpass endpoint."""
    source_version: str
    """``sha256:<hex>`` of the extract, or ``<endpoint>@<UTC day>``."""
    bbox: tuple[float, float, float, float]
    """SOUTH, WEST, NORTH, EAST [deg], rounded to 1e-7 deg."""
    gsd_m: float
    weights: dict[str, float] = field(hash=False)
    class_rules: str = CLASS_RULES_VERSION
    zoom: int | None = None
    """Web Mercator zoom of an ``imagery`` map; ``None`` for the OSM sources."""
    layers: str = ""
    """:data:`OSM_LAYERS`, or empty: no companion layers (imagery, and maps filed before
    layers)."""

    def key(self) -> dict[str, Any]:
        key = {
            "source": self.source,
            "source_version": self.source_version,
            "bbox": list(self.bbox),
            "gsd_m": self.gsd_m,
            "weights": self.weights,
            "class_rules": self.class_rules,
        }
        if self.layers:
            key["layers"] = self.layers
        return key if self.zoom is None else {**key, "zoom": self.zoom}

    @property
    def has_population(self) -> bool:
        return population.METHOD in self.layers

    @cached_property
    def key_json(self) -> str:
        """The canonical JSON of :meth:`key` (computed once per spec: a batch's missions on
        one map share their spec, and each mission's id covers it)."""
        return keys.canonical_json(self.key())

    @cached_property
    def map_id(self) -> str:
        """The content address of the map's key (computed once per spec)."""
        return keys.content_id_of_json("map", self.key_json)

    def bbox_obj(self) -> BBox:
        return BBox(*self.bbox)

    def to_json(self) -> str:
        return self._json

    @cached_property
    def _json(self) -> str:
        return keys.canonical_json({**self.key(), "source_name": self.source_name})

    @classmethod
    def from_json(cls, text: str | bytes) -> MapSpec:
        d = json.loads(text)
        return cls(
            source=d["source"],
            source_name=d["source_name"],
            source_version=d["source_version"],
            bbox=tuple(d["bbox"]),
            gsd_m=float(d["gsd_m"]),
            weights={k: float(v) for k, v in d["weights"].items()},
            class_rules=d["class_rules"],
            zoom=d.get("zoom"),
            layers=d.get("layers", ""),
        )


def round_bbox(b: BBox) -> tuple[float, float, float, float]:
    return (round(b.south, 7), round(b.west, 7), round(b.north, 7), round(b.east, 7))


def check_size(bbox: BBox, gsd_m: float, max_pixels: int) -> tuple[int, int]:
    """The map's ``(width, height)`` [px]; an :class:`InputError` naming a coarser GSD if it is
    over the server's limit (the library's check, :func:`saferoute.mapbuild.check_grid`)."""
    grid = check_grid(
        _grid(round_bbox(bbox), gsd_m), max_pixels, limit="is over this server's limit of"
    )
    return grid.width, grid.height


def max_pixels(settings: Settings, source: str) -> int:
    """The largest map of ``source`` this server builds [px]: OSM maps above
    ``max_map_pixels`` are tiled (up to ``max_tiled_map_pixels``), imagery maps are not."""
    if source == "imagery":
        return settings.max_map_pixels
    return max(settings.max_map_pixels, settings.max_tiled_map_pixels)


@lru_cache(maxsize=4096)
def _grid(box: tuple[float, float, float, float], gsd_m: float) -> Grid:
    # building the grid's projection costs ~20 ms; a batch names the same box 1000s of times
    return Grid.for_bbox(BBox(*box), gsd_m)


# ---------------------------------------------------------------------------- osm-extracts


_SHA_CACHE: dict[tuple[str, int, int], str] = {}


def file_sha256(path: Path) -> str:
    """sha256 of a file, remembered per (path, size, mtime) so rescans are cheap."""
    st = path.stat()
    cache_key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    if cache_key not in _SHA_CACHE:
        digest = hashlib.sha256()
        with path.open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
        _SHA_CACHE[cache_key] = digest.hexdigest()
    return _SHA_CACHE[cache_key]


def scan_extracts(folder: Path) -> list[ExtractInfo]:
    """The ``.osm.pbf`` files in ``folder`` with their versions and data extents."""
    from saferoute.osm import data_extent

    out = []
    for path in sorted(folder.glob("*.osm.pbf")):
        if path.is_file():
            out.append(
                ExtractInfo(path.name, file_sha256(path), data_extent(path), path.stat().st_size)
            )
    return out


def publish_extracts(conn: Redis, extracts: list[ExtractInfo]) -> None:
    """Replace the catalogue (every mapper is meant to see the same, shared folder)."""
    with conn.pipeline(transaction=True) as pipe:
        pipe.delete(keys.SOURCES_OSM_EXTRACTS)
        if extracts:
            pipe.hset(keys.SOURCES_OSM_EXTRACTS, mapping={e.name: e.to_json() for e in extracts})
        pipe.execute()


def published_extracts(conn: Redis) -> list[ExtractInfo]:
    raw: dict[bytes, bytes] = conn.hgetall(keys.SOURCES_OSM_EXTRACTS)  # type: ignore[assignment]
    return sorted(
        (ExtractInfo.from_json(k.decode(), v) for k, v in raw.items()), key=lambda e: e.name
    )


def _area(b: BBox) -> float:
    return float((b.north - b.south) * (b.east - b.west))


def pick_extract(extracts: list[ExtractInfo], bbox: BBox) -> ExtractInfo:
    """The smallest extract containing ``bbox``; else the one overlapping it most.

    Raises
    ------
    InputError
        No extract overlaps ``bbox``.
    """
    containing = [
        e
        for e in extracts
        if e.extent.south <= bbox.south
        and e.extent.west <= bbox.west
        and e.extent.north >= bbox.north
        and e.extent.east >= bbox.east
    ]
    if containing:
        return min(containing, key=lambda e: (_area(e.extent), e.name))
    overlaps = [(e, e.extent.intersection(bbox)) for e in extracts]
    scored = [(_area(i), e) for e, i in overlaps if i is not None]
    if not scored:
        have = "; ".join(
            f"{e.name}: lat {e.extent.south:.4f}..{e.extent.north:.4f}, "
            f"lon {e.extent.west:.4f}..{e.extent.east:.4f}"
            for e in extracts
        )
        raise InputError(
            f"no OSM extract on this server covers the bbox "
            f"{bbox.south},{bbox.west},{bbox.north},{bbox.east}; available: {have or 'none'}"
        )
    return max(scored, key=lambda t: (t[0], t[1].name))[1]


# ---------------------------------------------------------------------------- resolving


def resolve(
    conn: Redis,
    settings: Settings,
    source: Source,
    bbox: BBox,
    gsd_m: float,
    weights: dict[str, float],
    *,
    extracts: list[ExtractInfo] | None = None,
    today: str | None = None,
) -> MapSpec:
    """The spec (and so the map id) of a map request.

    Raises
    ------
    InputError
        Too many pixels, no extract covers the bbox, or the source is not configured.
    SourceUnavailableError
        No mapper has published the extracts catalogue yet.
    """
    check_size(bbox, gsd_m, max_pixels(settings, source))
    box = round_bbox(bbox)
    if source == "osm-extracts":
        catalogue = extracts if extracts is not None else published_extracts(conn)
        if not catalogue:
            raise SourceUnavailableError(
                "no osm-extracts catalogue in Redis yet: a mapper publishes it when it starts"
            )
        pick = pick_extract(catalogue, bbox)
        return MapSpec(
            source, pick.name, f"sha256:{pick.sha256}", box, gsd_m, weights, layers=OSM_LAYERS
        )
    day = today or datetime.now(UTC).strftime("%Y-%m-%d")
    if source == "imagery":
        provider = imagery_provider(settings)
        zoom = zoom_for_gsd(bbox.center.lat, gsd_m, settings.imagery_scale, settings.imagery_zoom)
        url = provider.url_template
        return MapSpec(
            source,
            f"{provider.name} {url}",
            f"{url}@z{zoom}@{day}",
            box,
            gsd_m,
            weights,
            imagery_build.CLASS_RULES_VERSION,
            zoom,
        )
    if not settings.overpass_url:
        raise InputError(
            "source 'overpass' is not configured on this server (SAFEROUTE_OVERPASS_URL); "
            f"accepted here: {_configured(settings)}"
        )
    url = settings.overpass_url
    return MapSpec(source, url, f"{url}@{day}", box, gsd_m, weights, layers=OSM_LAYERS)


def imagery_provider(settings: Settings) -> Provider:
    """The server's imagery provider.

    Raises
    ------
    InputError
        The ``imagery`` source is not configured here.
    """
    if settings.imagery_provider is None:
        raise InputError(
            "source 'imagery' is not configured on this server (SAFEROUTE_IMAGERY_PROVIDER); "
            f"accepted here: {_configured(settings)}"
        )
    return get_provider(
        settings.imagery_provider, settings.imagery_url_template, settings.imagery_attribution
    )


def _configured(settings: Settings) -> str:
    """The sources this server serves, for error messages."""
    on = ["osm-extracts"]
    on += ["overpass"] if settings.overpass_url else []
    on += ["imagery"] if settings.imagery_provider else []
    return ", ".join(on)
