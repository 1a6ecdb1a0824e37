"""A city-wide map's build: above ``max_map_pixels`` a map is stored as tiles, not one blob.

The class raster (1 B/px) and its obstacle layer (4 B/px) are built whole, as for a single
file (:func:`saferoute.mapbuild.build_from_file`, without the population layers, which are
not tiled); the obstacles are then baked into a copy of the classes by strips of rows
(:mod:`saferoute.tiledrules`: every mapped obstacle impassable, grown by
``tiled_obstacle_lateral_m``), the layer dropped, and the classes cut into tiles stored as
blobs (:func:`services.core.tiledmaps.put`). Peak: ~6 B/px (build, then bake). No
COG and no landmark table is made for them; the preview is subsampled from the classes, and
the coarse grid of the city-wide search (16 px cells, 3 MB at 100 Mpx) is stored as blob
``coarse``. Peak memory measured: docs/citywide.md.
"""

from __future__ import annotations

from collections.abc import Callable

from redis import Redis

from saferoute import citywide, tiledrules
from saferoute.mapfile import ClassMap
from services.core import blobs, tiledmaps
from services.core.settings import Settings
from services.mapper.render import preview_png

Report = Callable[..., None]


def wanted(settings: Settings, width: int, height: int) -> bool:
    """Whether a map of this size is built as tiles."""
    return tiledmaps.is_tiled(settings, width * height)


def store(
    conn: Redis, settings: Settings, cmap: ClassMap, report: Report
) -> tuple[ClassMap, dict[str, bytes], dict[str, str | int]]:
    """Bake, tile and store ``cmap``: the tiled map's classes (with its meta), the blobs the
    record still has to name (the preview and the coarse grid, stored with the record) and
    the record's tile fields (the index digest in :data:`services.core.tiledmaps.FIELD`, its
    tiles' bytes in ``bytes_tiles``). ``cmap`` loses its layers (baked in or not tiled).

    The tiles are stored here (each marked fresh by :func:`services.core.blobs.put`, so the
    collection keeps them until the record naming their index is filed).
    """
    report(0.66, "bake obstacles", force=True)
    baked = tiledrules.bake_obstacles(cmap, settings.tiled_obstacle_lateral_m)
    cmap.layers.clear()  # the obstacle layer (4 B/px) is baked in: freed before the tiles
    report(0.75, "tiles", force=True)
    digest = tiledmaps.put(conn, settings, baked, settings.tiled_tile_px)
    store = blobs.store(settings)
    tile_bytes = tiledmaps.stored_bytes(store, digest)
    report(0.85, "coarse grid", force=True)
    # the coarse grid a search starts from, once per map: a mission then reads only the
    # tiles its search loads, not every tile to average them first
    coarse = citywide.coarse_weights(tiledmaps.open_map(store, digest))
    report(0.9, "store", force=True)
    fields: dict[str, str | int] = {tiledmaps.FIELD: digest, "bytes_tiles": tile_bytes}
    data = {"preview": preview_png(baked.classes), "coarse": tiledmaps.coarse_to_bytes(coarse)}
    return baked, data, fields
