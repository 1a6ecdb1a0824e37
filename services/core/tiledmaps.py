"""City-wide class maps in the blob store: one blob per tile and one for the index.

A tile's blob digest is the sha256 the tile index names (:mod:`saferoute.tiles`), so the
index *is* the list of blobs to fetch, identical tiles are stored once, and a worker reads
only the tiles its search touches: each one memory-mapped from the blob's local file (with
S3, the local cache file it is downloaded into once per host), shared by every process on
the host through the page cache.

A record names a tiled map by its index's digest in field :data:`FIELD`. The tiles' digests
are written only inside the index blob, so the blob collection
(:mod:`services.core.blobgc`) reads the index of every tiled map a record names
(:func:`tile_digests`) and keeps its tiles with it.
"""

from __future__ import annotations

import io

import numpy as np
import numpy.typing as npt
from redis import Redis

from saferoute import citywide, tiles
from saferoute.mapfile import ClassMap
from services.core import blobs, keys
from services.core.blobs import BlobStore
from services.core.settings import Settings

FIELD = "blob_tiles"
"""The field of a record (a map's) that names a tiled map: its index blob's digest."""
COARSE_FIELD = "blob_coarse"
"""The field naming its coarse grid (``.npy``, :func:`coarse_to_bytes`)."""


def is_tiled(settings: Settings, pixels: int) -> bool:
    """Whether a map of this size is stored as tiles (above the single-blob cap)."""
    return pixels > settings.max_map_pixels


def put(conn: Redis, settings: Settings, cmap: ClassMap, tile_px: int = tiles.TILE_PX) -> str:
    """Store ``cmap`` as tile blobs and an index blob (:func:`services.core.blobs.put`: each
    marked fresh, so a collection keeps them until the record naming the index is filed);
    the index's digest, for the record's :data:`FIELD`."""
    index, data = tiles.split(cmap, tile_px)
    stored = blobs.put(conn, settings, data)
    if any(stored[sha] != sha for sha in data):  # the store's digest is the tile's hash
        raise RuntimeError("the blob store filed a tile under another digest")
    return blobs.put(conn, settings, {"index": index.to_json()})["index"]


def tile_digests(store: BlobStore, index_digest: str) -> tuple[str, ...]:
    """The digests of the tiles of the tiled map whose index blob is ``index_digest``.

    Raises
    ------
    blobs.BlobMissingError, ValueError
        The index is not stored, or is not a tile index (``saferoute.errors.DataError``), or
        ``index_digest`` is not a digest.
    blobs.BlobStoreUnavailableError
        The store cannot be reached.
    """
    return _index(store, index_digest).tiles


def stored_bytes(store: BlobStore, index_digest: str) -> int:
    """The bytes of the tiled map's distinct tiles (each stored once)."""
    index = _index(store, index_digest)
    seen: dict[str, int] = {}
    for k, sha in enumerate(index.tiles):
        if sha not in seen:
            h, w = index.tile_shape(*divmod(k, index.tile_cols))
            seen[sha] = h * w
    return sum(seen.values())


def _index(store: BlobStore, index_digest: str) -> tiles.TileIndex:
    return tiles.TileIndex.from_json(store.get(index_digest), f"tile index {index_digest}")


def open_map(store: BlobStore, index_digest: str) -> tiles.TiledMap:
    """The tiled map whose index blob is ``index_digest``; tiles are fetched when read."""
    index = _index(store, index_digest)

    def fetch(sha: str, n: int) -> npt.NDArray[np.uint8]:
        return np.memmap(store.path(sha), dtype=np.uint8, mode="r", shape=(n,))

    return tiles.TiledMap(index, fetch)


def coarse_to_bytes(coarse: npt.NDArray[np.float64]) -> bytes:
    """The coarse grid (:func:`saferoute.citywide.coarse_weights`) as ``.npy`` bytes."""
    buf = io.BytesIO()
    np.save(buf, coarse, allow_pickle=False)
    return buf.getvalue()


def open_finished(conn: Redis, settings: Settings, map_id: str) -> tiles.TiledMap | None:
    """The tiled map of finished map ``map_id`` (``None``: not finished, or not tiled)."""
    row: list[bytes | None] = conn.hmget(  # type: ignore[assignment]
        keys.map_record(map_id), ["status", FIELD]
    )
    status, digest = row
    if status != b"finished" or digest is None:
        return None
    return open_map(blobs.store(settings), digest.decode())


def precomputed(
    conn: Redis, settings: Settings, map_id: str, tmap: tiles.TiledMap
) -> citywide.Precomputed | None:
    """The map's stored coarse grid as the search's precomputed data (None: not stored)."""
    digest = conn.hget(keys.map_record(map_id), COARSE_FIELD)
    if digest is None:
        return None
    coarse = np.load(blobs.store(settings).path(digest.decode()), allow_pickle=False)  # type: ignore[union-attr]
    k = citywide.CELL_PX
    h, w = tmap.shape
    if coarse.shape != (-(-h // k), -(-w // k)):
        raise ValueError(f"the coarse grid of map {map_id} is not this map's")
    return citywide.Precomputed(k, coarse)
