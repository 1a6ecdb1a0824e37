"""Decoded maps (class map + landmarks) kept in a process's memory, least recently used first out.

Maps are content addressed and never change under their id, so a cached copy is never stale.
Workers run their jobs in their own process (:mod:`services.core.runner`), so a map is decoded
once per worker and every later job on it finds it here; the API keeps one too, for the files
it renders on first request (:mod:`services.core.routefiles`). The landmark table -- 32 bytes
a pixel, the bulk of a map -- is not even read: it is memory-mapped from the blob's local file
(:func:`services.core.blobs.landmarks_from_file`), so every process on a host shares the page
cache's one copy.
"""

from __future__ import annotations

import logging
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


class MapCache:
    def __init__(self, size: int) -> None:
        self.size = size
        self._maps: OrderedDict[str, LoadedMap] = OrderedDict()

    def get(self, conn: Redis, settings: Settings, map_id: str) -> LoadedMap | None:
        """The map, from memory or the blob store; ``None`` when it is not (or no longer)
        stored."""
        if map_id in self._maps:
            self._maps.move_to_end(map_id)
            return self._maps[map_id]
        row: list[bytes | None] = conn.hmget(  # type: ignore[assignment]
            keys.map_record(map_id), ["status", "blob_classes", "blob_landmarks"]
        )
        status, classes, lm = row
        if status != b"finished" or classes is None:
            return None
        store = blobs.store(settings)
        try:
            cmap = mapfile.from_bytes(store.get(classes.decode()))
            landmarks = blobs.landmarks_from_file(store.path(lm.decode())) if lm else None
        except blobs.BlobMissingError as exc:
            log.warning("map %s: %s", map_id, exc)
            return None
        loaded = LoadedMap(cmap, landmarks)
        if self.size:
            self._maps[map_id] = loaded
            while len(self._maps) > self.size:
                self._maps.popitem(last=False)
        return loaded

    def __contains__(self, map_id: str) -> bool:
        return map_id in self._maps


CACHE = MapCache(4)
"""The process's cache; its size is set from the settings when the worker starts."""
