"""Tiled class maps: a city-wide class raster as content-addressed tiles and an index.

A 10 km x 10 km map at 1 m/px is 100 Mpx; read whole it is 100 MB of classes and 800 MB of
float64 weights, and a planner that needs one corridor of it should not pay for the rest. A
tiled map is

- tiles of ``tile_px x tile_px`` uint8 class codes (the map's right and bottom edge tiles are
  smaller), each stored as its raw bytes under its sha256, so identical tiles (a sea, a park)
  are stored once and a store can be anything that maps a hash to bytes: a directory, the
  service's blob store;
- an index (JSON, :data:`FORMAT_TAG`): the grid, the class weights, the provenance and the
  tiles' hashes, row-major.

A directory store keeps ``index.json`` and ``tiles/<sha256>``; its tiles are memory-mapped,
so a reader pages in only the tiles it reads. Every tile is checked against its hash when it
is read. Companion layers are not tiled: a map's obstacles are baked into its classes first
(:mod:`saferoute.tiledrules`), and a map that still has layers is refused with a clear error.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from saferoute.classes import CLASS_NAMES, Weights
from saferoute.errors import DataError, InputError
from saferoute.geo import Grid
from saferoute.mapfile import ClassMap

FORMAT_TAG = "saferoute-tiles/1"
TILE_PX = 1024
"""Default tile side [px]: 1 MiB of classes, a multiple of every block size the planner uses."""
INDEX_NAME = "index.json"
MAX_INDEX_BYTES = 64 << 20
"""An index larger than this is refused before it is parsed (a 1 Gpx map's is ~70 kB)."""
MAX_PIXELS = 2_000_000_000
"""Largest tiled map (45 km x 45 km at 1 m/px); an index naming a larger grid is refused."""
_HEX = frozenset("0123456789abcdef")

Fetch = Callable[[str, int], bytes | npt.NDArray[np.uint8]]
"""``fetch(sha256, n_bytes)``: a tile's bytes (or a read-only uint8 view of them)."""


@dataclass(frozen=True)
class TileIndex:
    """What a tiled map is, without its pixels."""

    grid: Grid
    weights: Weights
    meta: dict[str, Any]
    tile_px: int
    tiles: tuple[str, ...]
    """sha256 of each tile's raw bytes, row-major (tile row 0 is the map's top)."""

    @property
    def tile_rows(self) -> int:
        return math.ceil(self.grid.height / self.tile_px)

    @property
    def tile_cols(self) -> int:
        return math.ceil(self.grid.width / self.tile_px)

    def tile_shape(self, i: int, j: int) -> tuple[int, int]:
        """Shape of tile ``(i, j)``: ``tile_px`` square except on the right and bottom edges."""
        t = self.tile_px
        return min(t, self.grid.height - i * t), min(t, self.grid.width - j * t)

    def to_json(self) -> bytes:
        g = self.grid
        doc = {
            "format": FORMAT_TAG,
            "grid": {
                "crs_wkt": g.crs_wkt,
                "x0": g.x0,
                "y0": g.y0,
                "gsd_m": g.gsd_m,
                "width": g.width,
                "height": g.height,
            },
            "weights": self.weights.to_dict(),
            "classes": {str(k): v for k, v in CLASS_NAMES.items()},
            "meta": self.meta,
            "tile_px": self.tile_px,
            "tiles": list(self.tiles),
        }
        return json.dumps(doc, sort_keys=True, allow_nan=False).encode()

    @classmethod
    def from_json(cls, data: bytes, where: str = "tile index") -> TileIndex:
        """Parse and check an index; :class:`DataError` naming what is wrong otherwise."""
        if len(data) > MAX_INDEX_BYTES:
            raise DataError(f"{where}: {len(data)} bytes, an index holds at most {MAX_INDEX_BYTES}")
        try:
            doc = json.loads(data)
            if not isinstance(doc, dict) or doc.get("format") != FORMAT_TAG:
                raise DataError(f"{where} is not a saferoute tile index (format {FORMAT_TAG})")
            if doc.get("classes") != {str(k): v for k, v in CLASS_NAMES.items()}:
                raise DataError(f"{where}: its class table is not saferoute's {CLASS_NAMES}")
            g = doc["grid"]
            grid = Grid(
                str(g["crs_wkt"]),
                float(g["x0"]),
                float(g["y0"]),
                float(g["gsd_m"]),
                int(g["width"]),
                int(g["height"]),
            )
            index = cls(
                grid,
                Weights.from_dict(doc["weights"]),
                dict(doc["meta"]),
                int(doc["tile_px"]),
                tuple(str(t) for t in doc["tiles"]),
            )
        except (ValueError, KeyError, TypeError) as exc:
            if isinstance(exc, DataError):
                raise
            raise DataError(f"{where} is not a valid saferoute tile index: {exc}") from None
        index._check(where)
        return index

    def _check(self, where: str) -> None:
        if not (16 <= self.tile_px <= 8192):
            raise DataError(f"{where}: tile_px must be 16..8192, got {self.tile_px}")
        if self.grid.width < 1 or self.grid.height < 1:
            raise DataError(f"{where}: the grid is empty ({self.grid.height}x{self.grid.width})")
        if self.grid.width * self.grid.height > MAX_PIXELS:
            raise DataError(
                f"{where}: a {self.grid.height}x{self.grid.width} grid; a tiled map holds at most"
                f" {MAX_PIXELS} pixels"
            )
        n = self.tile_rows * self.tile_cols
        if len(self.tiles) != n:
            raise DataError(f"{where}: {len(self.tiles)} tile hashes for {n} tiles")
        bad = [t for t in self.tiles if len(t) != 64 or not set(t) <= _HEX]
        if bad:
            raise DataError(f"{where}: tile hashes are 64 hex digits, got {bad[0]!r}")


def split(cmap: ClassMap, tile_px: int = TILE_PX) -> tuple[TileIndex, dict[str, bytes]]:
    """The tiles of ``cmap`` (by sha256, each once) and their index."""
    if cmap.layers:
        raise InputError(
            f"a tiled map holds the class raster only; this map has layers {sorted(cmap.layers)}"
            " (bake its obstacles in first, saferoute.tiledrules.bake_obstacles as `saferoute"
            " tile` does, or plan it as a single-file map)"
        )
    if not (16 <= tile_px <= 8192):
        raise InputError(f"tile_px must be 16..8192, got {tile_px}")
    H, W = cmap.classes.shape
    blobs: dict[str, bytes] = {}
    hashes = []
    for r in range(0, H, tile_px):
        for c in range(0, W, tile_px):
            data = np.ascontiguousarray(cmap.classes[r : r + tile_px, c : c + tile_px]).tobytes()
            sha = hashlib.sha256(data).hexdigest()
            blobs.setdefault(sha, data)
            hashes.append(sha)
    return TileIndex(cmap.grid, cmap.weights, dict(cmap.meta), tile_px, tuple(hashes)), blobs


@dataclass(frozen=True)
class TiledMap:
    """A tiled class map read tile by tile through ``fetch``; tiles are read when asked for."""

    index: TileIndex
    fetch: Fetch

    @property
    def shape(self) -> tuple[int, int]:
        return self.index.grid.shape

    @property
    def grid(self) -> Grid:
        return self.index.grid

    @property
    def weights(self) -> Weights:
        return self.index.weights

    def tile(self, i: int, j: int) -> npt.NDArray[np.uint8]:
        """Tile ``(i, j)``'s classes, checked against its hash (read-only, maybe mapped)."""
        h, w = self.index.tile_shape(i, j)
        sha = self.index.tiles[i * self.index.tile_cols + j]
        raw = self.fetch(sha, h * w)
        buf = np.frombuffer(raw, dtype=np.uint8) if isinstance(raw, bytes) else raw
        if buf.size != h * w or hashlib.sha256(buf.data).hexdigest() != sha:
            raise DataError(
                f"tile ({i}, {j}) of the tiled map does not match its hash {sha[:12]}...: "
                "the store is damaged; build the tiles again"
            )
        return buf.reshape(h, w)

    def window(self, r0: int, r1: int, c0: int, c1: int) -> npt.NDArray[np.uint8]:
        """Classes of rows ``r0:r1``, columns ``c0:c1`` (clipped to the map), reading only
        the tiles that overlap them."""
        H, W = self.shape
        r0, r1, c0, c1 = max(r0, 0), min(r1, H), max(c0, 0), min(c1, W)
        out = np.empty((max(r1 - r0, 0), max(c1 - c0, 0)), dtype=np.uint8)
        t = self.index.tile_px
        for i in range(r0 // t, (r1 - 1) // t + 1 if r1 > r0 else 0):
            for j in range(c0 // t, (c1 - 1) // t + 1 if c1 > c0 else 0):
                tile = self.tile(i, j)
                ar0, ar1 = max(r0, i * t), min(r1, i * t + tile.shape[0])
                ac0, ac1 = max(c0, j * t), min(c1, j * t + tile.shape[1])
                out[ar0 - r0 : ar1 - r0, ac0 - c0 : ac1 - c0] = tile[
                    ar0 - i * t : ar1 - i * t, ac0 - j * t : ac1 - j * t
                ]
        return out

    def overview(self, r0: int, r1: int, c0: int, c1: int, max_px: int) -> tuple[ClassMap, int]:
        """Rows ``r0:r1`` and columns ``c0:c1`` (clipped to the map) as a class map of at
        most ``max_px`` pixels: every ``step``-th pixel, read tile by tile (never more than
        one tile besides the result in memory); the map and its ``step``."""
        H, W = self.shape
        r0, r1, c0, c1 = max(r0, 0), min(r1, H), max(c0, 0), min(c1, W)
        if r1 <= r0 or c1 <= c0:
            raise InputError(f"the window rows {r0}:{r1}, columns {c0}:{c1} is empty")
        step = max(1, math.ceil(math.sqrt((r1 - r0) * (c1 - c0) / max(max_px, 1))))
        rows = np.arange(r0, r1, step)
        cols = np.arange(c0, c1, step)
        out = np.empty((len(rows), len(cols)), dtype=np.uint8)
        t = self.index.tile_px
        for i in range(r0 // t, (r1 - 1) // t + 1):
            ri = np.nonzero((rows >= i * t) & (rows < (i + 1) * t))[0]
            if not len(ri):
                continue
            for j in range(c0 // t, (c1 - 1) // t + 1):
                cj = np.nonzero((cols >= j * t) & (cols < (j + 1) * t))[0]
                if len(cj):
                    tile = self.tile(i, j)
                    out[np.ix_(ri, cj)] = tile[np.ix_(rows[ri] - i * t, cols[cj] - j * t)]
        grid = self.grid.window(r0, c0, len(rows), len(cols), step)
        return ClassMap(out, grid, self.weights, dict(self.index.meta)), step

    def to_classmap(self) -> ClassMap:
        """The whole map in memory (small maps, tests)."""
        H, W = self.shape
        return ClassMap(self.window(0, H, 0, W), self.grid, self.weights, dict(self.index.meta))


def save(cmap: ClassMap, directory: str | Path, tile_px: int = TILE_PX) -> Path:
    """Write ``cmap`` as a tiled map into ``directory`` (tiles first, the index last and
    atomically, so a crash never leaves an index naming missing tiles)."""
    root = Path(directory)
    index, blobs = split(cmap, tile_px)
    try:
        (root / "tiles").mkdir(parents=True, exist_ok=True)
        for sha, data in blobs.items():
            path = root / "tiles" / sha
            if not path.exists():
                _write_atomic(path, data)
        _write_atomic(root / INDEX_NAME, index.to_json())
    except OSError as exc:
        raise DataError(f"cannot write the tiled map into {root}: {exc}") from None
    return root


def _write_atomic(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def is_tiled(path: str | Path) -> bool:
    """Whether ``path`` is a tiled map directory (holds an ``index.json``)."""
    return (Path(path) / INDEX_NAME).is_file()


def open_dir(directory: str | Path) -> TiledMap:
    """The tiled map in ``directory`` (written by :func:`save`); tiles are memory-mapped."""
    root = Path(directory)
    try:
        data = (root / INDEX_NAME).read_bytes()
    except OSError as exc:
        raise DataError(f"{root} is not a tiled map directory ({INDEX_NAME}: {exc})") from None
    index = TileIndex.from_json(data, str(root / INDEX_NAME))

    def fetch(sha: str, n: int) -> npt.NDArray[np.uint8]:
        path = root / "tiles" / sha
        try:
            if path.stat().st_size != n:
                raise DataError(f"tile {path} holds {path.stat().st_size} bytes, not {n}")
            return np.memmap(path, dtype=np.uint8, mode="r", shape=(n,))
        except OSError as exc:
            raise DataError(f"cannot read tile {path}: {exc}") from None

    return TiledMap(index, fetch)
