"""City-wide class maps in the blob store: one blob per tile and one for the index.

A tile's blob digest is the sha256 the tile index names (:mod:`saferoute.tiles`), so the
index *is* the list of blobs to fetch, identical tiles are stored once, and a worker reads
only the tiles its search touches: each one memory-mapped from the blob's local file (with
S3, the local cache file it is downloaded into once per host), shared by every process on
the host through the page cache.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from saferoute import tiles
from saferoute.mapfile import ClassMap
from services.core.blobs import BlobStore
from services.core.settings import Settings


def is_tiled(settings: Settings, pixels: int) -> bool:
    """Whether a map of this size is stored as tiles (above the single-blob cap)."""
    return pixels > settings.max_map_pixels


def put(store: BlobStore, cmap: ClassMap, tile_px: int = tiles.TILE_PX) -> str:
    """Store ``cmap`` as tile blobs and an index blob; the index's digest."""
    index, blobs = tiles.split(cmap, tile_px)
    for sha, data in blobs.items():
        if store.put(data) != sha:  # the store's digest is the tile's hash, by construction
            raise RuntimeError(f"the blob store filed tile {sha} under another digest")
    return store.put(index.to_json())


def open_map(store: BlobStore, index_digest: str) -> tiles.TiledMap:
    """The tiled map whose index blob is ``index_digest``; tiles are fetched when read."""
    index = tiles.TileIndex.from_json(store.get(index_digest), f"tile index {index_digest}")

    def fetch(sha: str, n: int) -> npt.NDArray[np.uint8]:
        return np.memmap(store.path(sha), dtype=np.uint8, mode="r", shape=(n,))

    return tiles.TiledMap(index, fetch)
