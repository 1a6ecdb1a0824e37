"""Decoded maps (class map + landmarks) kept in a process's memory, least recently used first out.

Maps are content addressed and never change under their id, so a cached copy is never stale.
Workers run their jobs in their own process (:mod:`services.core.runner`), so a map is decoded
once per worker and every later job on it finds it here (the last
``SAFEROUTE_WORKER_MAP_CACHE`` maps). The API keeps one too, for its map pictures and the
files it renders on first request (:mod:`services.core.routefiles`), bounded by the decoded
bytes it holds (``SAFEROUTE_API_MAP_CACHE_MB``: 1 byte a pixel of classes and 4 per
companion layer, ~21 with the obstacles and the population's parts); it asks for the class
map only (``landmarks=False``): it never plans, and with an object store reading the table
would download it. The landmark table -- 32 bytes a pixel, the bulk of a map -- is not even
read by a worker: it is memory-mapped from the blob's local file
(:func:`services.core.blobs.landmarks_from_file`), so every process on a host shares the page
cache's one copy, and it is not counted in the bound. A map is ready before its table
(built in the background, :mod:`services.mapper.landmarks`): a map kept while its table is
queued or building is looked up again on the next request for it with landmarks (one
round trip, no decoding) and gets its table once it is attached.

The API serves requests on threads: the cache's book-keeping is under a lock, and a map is
decoded by one thread at a time (the others asking for it wait and find it kept), so a burst
of first requests for a new map decodes it once, not once per request.
"""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from dataclasses import dataclass

from redis import Redis

from saferoute import mapfile
from saferoute.mapfile import ClassMap
from saferoute.planner import Landmarks
from services.core import blobs, keys
from services.core.settings import Settings

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LoadedMap:
    cmap: ClassMap
    landmarks: Landmarks | None


@dataclass(frozen=True)
class _Entry:
    loaded: LoadedMap
    with_landmarks: bool
    """Whether the landmarks were read (``loaded.landmarks`` is None also for a map without)."""
    nbytes: int
    table_final: bool = True
    """Whether the map's table can no longer appear: read, or ``absent`` for good. False
    while it is queued or building in the background (:mod:`services.mapper.landmarks`)."""


def decoded_bytes(cmap: ClassMap) -> int:
    """What a decoded class map holds in memory [bytes]: its classes and companion layers
    (those not decoded yet counted at their decoded size)."""
    return int(cmap.classes.nbytes + sum(layer.nbytes for layer in cmap.layers.values()))


class MapCache:
    def __init__(self, size: int | None, max_bytes: int | None = None) -> None:
        self.size = size
        """Maps kept at most (None: no bound; 0: none)."""
        self.max_bytes = max_bytes
        """Decoded bytes (:func:`decoded_bytes`) kept at most (None: no bound); a larger map
        is decoded for its caller and not kept."""
        self._maps: OrderedDict[str, _Entry] = OrderedDict()
        self._lock = threading.Lock()
        self._loading: dict[str, threading.Lock] = {}

    def get(
        self, conn: Redis, settings: Settings, map_id: str, *, landmarks: bool = True
    ) -> LoadedMap | None:
        """The map, from memory or the blob store; ``None`` when it is not (or no longer)
        stored. ``landmarks=False``: the class map only (``landmarks`` may then be None
        although the map has some).

        Raises :class:`~services.core.blobs.BlobStoreUnavailableError` while the object
        store is away."""
        hit = self._hit(map_id, landmarks)
        if hit is not None:
            return hit
        with self._lock:
            flight = self._loading.setdefault(map_id, threading.Lock())
        with flight:
            hit = self._hit(map_id, landmarks)  # decoded meanwhile by the thread we waited for
            if hit is not None:
                return hit
            try:
                return self._load(conn, settings, map_id, landmarks)
            finally:
                with self._lock:
                    self._loading.pop(map_id, None)

    def _hit(self, map_id: str, landmarks: bool) -> LoadedMap | None:
        with self._lock:
            entry = self._maps.get(map_id)
            if entry is None or (landmarks and not (entry.with_landmarks and entry.table_final)):
                return None
            self._maps.move_to_end(map_id)
            return entry.loaded

    def _load(
        self, conn: Redis, settings: Settings, map_id: str, landmarks: bool
    ) -> LoadedMap | None:
        row: list[bytes | None] = conn.hmget(  # type: ignore[assignment]
            keys.map_record(map_id), ["status", "blob_classes", "blob_landmarks", "landmarks"]
        )
        status, classes, lm, table_state = row
        if status != b"finished" or classes is None:
            return None
        # kept without its landmarks (by the API), or before its table was built: the same
        # class map, not decoded again
        with self._lock:
            known = self._maps.get(map_id)
        store = blobs.store(settings)
        try:
            if known is not None:
                cmap, nbytes = known.loaded.cmap, known.nbytes
            else:
                cmap = mapfile.from_bytes(store.get(classes.decode()))
                nbytes = decoded_bytes(cmap)
            table = blobs.landmarks_from_file(store.path(lm.decode())) if landmarks and lm else None
        except blobs.BlobMissingError as exc:
            log.warning("map %s: %s", map_id, exc)
            return None
        final = table is not None or table_state not in (b"queued", b"building")
        loaded = LoadedMap(cmap, table)
        self._keep(map_id, _Entry(loaded, landmarks, nbytes, final))
        return loaded

    def _keep(self, map_id: str, entry: _Entry) -> None:
        with self._lock:
            self._maps.pop(map_id, None)
            if self.size == 0 or (self.max_bytes is not None and entry.nbytes > self.max_bytes):
                return
            self._maps[map_id] = entry
            while (self.size is not None and len(self._maps) > self.size) or (
                self.max_bytes is not None and self._bytes() > self.max_bytes
            ):
                self._maps.popitem(last=False)

    def kept_bytes(self) -> int:
        """The decoded bytes kept [bytes]."""
        with self._lock:
            return self._bytes()

    def _bytes(self) -> int:
        return sum(e.nbytes for e in self._maps.values())

    def clear(self) -> None:
        with self._lock:
            self._maps.clear()

    def __contains__(self, map_id: str) -> bool:
        with self._lock:
            return map_id in self._maps


CACHE = MapCache(4)
"""The process's cache: a worker sets its size from ``worker_map_cache`` when it starts, the
API its byte bound from ``api_map_cache_mb`` (:func:`for_api`)."""


def for_api(settings: Settings) -> None:
    """Bound :data:`CACHE` as the API's: by the decoded bytes it keeps, not a number of maps."""
    CACHE.size = None
    CACHE.max_bytes = settings.api_map_cache_mb * 1024 * 1024
