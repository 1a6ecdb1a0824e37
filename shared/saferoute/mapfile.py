"""The class map: a uint8 class raster on a :class:`~saferoute.geo.Grid`, with its weights.

Stored as a Cloud-Optimized GeoTIFF (see :func:`save` / :func:`load`): one uint8 band of
class codes, DEFLATE, 512 px internal tiles, nearest-neighbour overviews, GDAL nodata 0 (the
``nodata`` class). Dataset tags hold what GeoTIFF cannot:

- ``SAFEROUTE_FORMAT`` -- ``saferoute-classmap/1``;
- ``SAFEROUTE_CLASSES`` -- JSON ``{code: name}`` (:data:`~saferoute.classes.CLASS_NAMES`);
- ``SAFEROUTE_WEIGHTS`` -- JSON of :class:`~saferoute.classes.Weights`;
- ``SAFEROUTE_META`` -- JSON provenance (source file, sha256, bbox, gsd, class rules version);
- ``SAFEROUTE_CRS_WKT`` -- the grid's CRS exactly as saferoute wrote it (GDAL's WKT of the
  same CRS differs in wording), so a loaded grid compares equal to the saved one;
- ``SAFEROUTE_LAYERS`` / ``SAFEROUTE_LAYERS_SHA256`` -- only when the map has companion
  layers: JSON ``{name: {unit, meta}}`` in band order, and the sha256 of the layers file.

**Companion layers** (:class:`Layer`: obstacle heights, population, ...) are float32 rasters on
the same grid. GeoTIFF holds one data type per file, so they live beside the class map in
``<stem>.layers.tif`` (:func:`layers_path`): a float32 COG, one band per layer, each band's
description its name, format tag :data:`LAYERS_FORMAT_TAG`, the bands interleaved by band so
that one is decoded alone: :func:`load` checks the file and each band is decoded on its first
use (:attr:`Layer.values`). The class map names the layers and the sidecar's sha256, so a map
is loaded with exactly the layers it was saved with, or refused.
:func:`to_bytes` gives one blob either way: the class COG alone, or a zip of both files.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import tempfile
import threading
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import rasterio
from affine import Affine
from pyproj import CRS
from rasterio.enums import Interleaving
from rasterio.errors import RasterioError
from rasterio.io import MemoryFile

from saferoute.classes import CLASS_NAMES, NODATA, Weights, weight_map
from saferoute.errors import DataError, InputError
from saferoute.geo import Grid

FORMAT_TAG = "saferoute-classmap/1"
RGB_FORMAT_TAG = "saferoute-rgb/1"
"""Format tag of RGB base layers (the satellite mosaic) written by :func:`save_rgb`."""
LAYERS_FORMAT_TAG = "saferoute-layers/1"
"""Format tag of a class map's companion layers file (see :func:`layers_path`)."""
BLOCK_PX = 512
_ZIP_MAGIC = b"PK\x03\x04"
_DECODE_THREADS = "ALL_CPUS"
"""GDAL decodes a file's DEFLATE tiles on this many threads (the layers of a 27 Mpx map:
~2 s on one core)."""


@dataclass(frozen=True)
class Layer:
    """A companion raster on a class map's grid: one float32 value per pixel.

    Names in use: ``obstacles`` (top of the tallest obstacle above ground [m], 0 where there is
    none), ``population`` and its profile parts [people/km^2]. Values are finite; what a
    missing value means is the layer's own rule, written in ``meta``.

    A layer :func:`load` reads is decoded on first use of :attr:`values` (a route on a map
    with population decodes its obstacles first, the population only for the receipt).
    """

    data: npt.NDArray[np.float32] | _Band
    """The values, or where to decode them from (see :attr:`values`)."""
    unit: str
    """Unit of the values, e.g. ``"m"`` or ``"people/km2"``."""
    meta: dict[str, Any] = field(default_factory=dict)
    """Provenance and the rules used (source, defaults applied), JSON values only."""

    @property
    def values(self) -> npt.NDArray[np.float32]:
        """The values, decoded once (by one thread when several ask at once)."""
        data = self.data
        if isinstance(data, _Band):
            with data.lock:
                data = self.data
                if isinstance(data, _Band):
                    data = data.decode()
                    object.__setattr__(self, "data", data)
        return data

    def read(self) -> npt.NDArray[np.float32]:
        """The values for one pass: :attr:`values` once decoded, else decoded for this call
        only and not kept (a reader that needs the layer once, e.g. for its sums per cell,
        and should not hold it in memory afterwards)."""
        data = self.data
        return data.decode() if isinstance(data, _Band) else data

    @property
    def nbytes(self) -> int:
        """Size of the decoded values [B] (without decoding them)."""
        return self.data.nbytes


@dataclass(frozen=True)
class _Band:
    """One band of a layers file held in memory (its bytes, checked against the class map's
    hash when the map was read), decoded on demand."""

    file: bytes
    index: int
    """Band number in the file (from 1)."""
    name: str
    shape: tuple[int, int]
    where: str
    """The file's name, for errors."""
    lock: threading.Lock = field(default_factory=threading.Lock, compare=False, repr=False)

    @property
    def nbytes(self) -> int:
        return self.shape[0] * self.shape[1] * np.dtype(np.float32).itemsize

    def __reduce__(self) -> tuple[type[_Band], tuple[bytes, int, str, tuple[int, int], str]]:
        """Pickled and copied without its lock (a new one comes with the copy)."""
        return (_Band, (self.file, self.index, self.name, self.shape, self.where))

    def decode(self) -> npt.NDArray[np.float32]:
        try:
            with MemoryFile(self.file) as mem, mem.open(num_threads=_DECODE_THREADS) as src:
                values = np.ascontiguousarray(src.read(self.index), dtype=np.float32)
        except RasterioError as exc:
            raise DataError(f"cannot read layer {self.name!r} of {self.where}: {exc}") from None
        try:
            check_layer(self.name, values, self.shape)
        except ValueError as exc:
            raise DataError(f"{self.where}: {exc}") from None
        return values


def check_layer(name: str, values: npt.NDArray[Any], shape: tuple[int, int]) -> None:
    """Raise ValueError unless ``values`` is a layer ``name`` on a grid of ``shape``: float32,
    that shape, finite values."""
    if not name.isidentifier():
        raise ValueError(f"layer names are identifiers (a-z, 0-9, _), got {name!r}")
    if values.dtype != np.float32 or values.shape != shape:
        raise ValueError(
            f"layer {name!r} must be float32 of shape {shape}, got {values.dtype} {values.shape}"
        )
    # NaN makes the minimum NaN, an infinity the minimum or the maximum: two passes without a
    # map-sized temporary (isfinite(v).all() makes one per layer)
    if values.size and not (np.isfinite(values.min()) and np.isfinite(values.max())):
        raise ValueError(f"layer {name!r} holds NaN or infinite values")


@dataclass
class ClassMap:
    """Ground classes per pixel (codes in :mod:`saferoute.classes`) on a geo-registered grid."""

    classes: npt.NDArray[np.uint8]
    grid: Grid
    weights: Weights = field(default_factory=Weights)
    meta: dict[str, Any] = field(default_factory=dict)
    """Provenance: source file, its version or hash, bbox asked for, class rules version."""
    layers: dict[str, Layer] = field(default_factory=dict)
    """Companion rasters on the same grid (obstacle heights, population), by name."""

    def __post_init__(self) -> None:
        if self.classes.dtype != np.uint8 or self.classes.shape != self.grid.shape:
            raise ValueError(
                f"classes must be uint8 of shape {self.grid.shape}, "
                f"got {self.classes.dtype} {self.classes.shape}"
            )
        for name, layer in self.layers.items():
            if isinstance(layer.data, _Band):  # checked when decoded
                if not name.isidentifier() or layer.data.shape != self.grid.shape:
                    raise ValueError(f"layer {name!r} is not on this map's grid")
            else:
                check_layer(name, layer.data, self.grid.shape)

    def weight_array(self) -> npt.NDArray[np.float64]:
        """Per-pixel weights [dimensionless]."""
        return weight_map(self.classes, self.weights)


def save(cmap: ClassMap, path: str | Path) -> Path:
    """Write ``cmap`` as a Cloud-Optimized GeoTIFF, atomically (temp file + rename).

    Raises
    ------
    InputError
        ``cmap.meta`` holds values JSON cannot carry unchanged (tuples, NaN, objects).
    DataError
        The file cannot be written.
    """
    path = Path(path)
    tags = _tags(cmap)
    if cmap.layers:
        names = sorted(cmap.layers)
        side = layers_path(path)
        stack = np.stack([cmap.layers[n].values for n in names])
        side_tags = {"SAFEROUTE_FORMAT": LAYERS_FORMAT_TAG, "SAFEROUTE_CRS_WKT": cmap.grid.crs_wkt}
        _write_cog(stack, cmap.grid, side_tags, side, "layers", names)
        tags["SAFEROUTE_LAYERS"] = json.dumps(
            {n: {"unit": cmap.layers[n].unit, "meta": cmap.layers[n].meta} for n in names}
        )
        tags["SAFEROUTE_LAYERS_SHA256"] = _sha256(side)
    # the class map is written last: it names the layers file's hash, so a crash in between
    # leaves the old map (or a map refusing a half-matching sidecar), never a silent mismatch
    return _write_cog(cmap.classes[np.newaxis], cmap.grid, tags, path, "class map")


def layers_path(path: str | Path) -> Path:
    """Where the companion layers of the class map at ``path`` live: ``<stem>.layers.tif``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.layers.tif")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def save_rgb(
    rgb: npt.NDArray[np.uint8], grid: Grid, path: str | Path, meta: dict[str, Any]
) -> Path:
    """Write an RGB image on ``grid`` (a satellite mosaic) as a Cloud-Optimized GeoTIFF.

    ``rgb`` is ``(height, width, 3)``; ``meta`` goes into ``SAFEROUTE_META``, the format tag
    is :data:`RGB_FORMAT_TAG`. JPEG-compressed (a photo), bilinear overviews.

    Raises
    ------
    InputError
        ``rgb`` does not fit ``grid``, or ``meta`` holds non-JSON values.
    DataError
        The file cannot be written.
    """
    if rgb.dtype != np.uint8 or rgb.shape != (*grid.shape, 3):
        raise InputError(f"an RGB image on this grid is uint8 {(*grid.shape, 3)}, got {rgb.shape}")
    tags = {
        "SAFEROUTE_FORMAT": RGB_FORMAT_TAG,
        "SAFEROUTE_META": _meta_json(meta),
        "SAFEROUTE_CRS_WKT": grid.crs_wkt,
    }
    return _write_cog(np.moveaxis(rgb, 2, 0), grid, tags, Path(path), "RGB image")


def _write_cog(
    bands: npt.NDArray[np.uint8] | npt.NDArray[np.float32],
    grid: Grid,
    tags: dict[str, str],
    path: Path,
    what: str,
    descriptions: list[str] | None = None,
) -> Path:
    """``bands`` ``(count, height, width)`` on ``grid`` as a COG, atomically (temp + rename).

    uint8: one band is a class raster (DEFLATE, nodata 0, nearest overviews), three are RGB
    (JPEG, bilinear overviews). float32: companion layers (DEFLATE, band-interleaved so that a
    band is decoded alone, no predictor: the layers are mostly runs of equal values, which
    DEFLATE packs as well without it and decodes 2.4x faster; no nodata, nearest overviews),
    each band described by its name.
    """
    layers = bands.dtype == np.float32
    rgb = not layers and bands.shape[0] == 3
    profile: dict[str, Any] = {
        "driver": "GTiff",
        "dtype": str(bands.dtype),
        "count": bands.shape[0],
        "width": grid.width,
        "height": grid.height,
        "crs": rasterio.crs.CRS.from_wkt(grid.crs_wkt),
        "transform": Affine.from_gdal(*grid.geotransform),
    }
    if rgb:
        profile["photometric"] = "RGB"
    elif not layers:
        profile["nodata"] = NODATA
    cog = {
        "driver": "GTiff",
        "tiled": True,
        "blockxsize": BLOCK_PX,
        "blockysize": BLOCK_PX,
        "compress": "JPEG" if rgb else "DEFLATE",
        # the layers band by band: a band is read alone (the obstacles for a route, the
        # population for its receipt)
        "interleave": "band" if layers else "pixel",
    }
    if rgb:
        cog.update({"photometric": "YCbCr", "quality": 90})
    tmp: Path | None = None
    try:
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
        tmp = Path(name)
        from rio_cogeo.cogeo import cog_translate  # only writers need it (~0.2 s to import)

        with MemoryFile() as mem:
            with mem.open(**profile) as dst:
                dst.write(bands)
                dst.update_tags(**tags)
                for i, name in enumerate(descriptions or []):
                    dst.set_band_description(i + 1, name)
            with mem.open() as src:
                cog_translate(
                    src,
                    tmp,
                    cog,
                    overview_resampling="bilinear" if rgb else "nearest",
                    in_memory=True,
                    quiet=True,
                )
        # mkstemp makes the file private; give it the mode a plain open() would have had.
        os.chmod(tmp, path.stat().st_mode & 0o777 if path.exists() else 0o644)
        os.replace(tmp, path)
        tmp = None
    except (OSError, RasterioError) as exc:
        raise DataError(f"cannot write {what} {path}: {exc}") from None
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                tmp.unlink()
    return path


def load(path: str | Path) -> ClassMap:
    """Read a class map written by :func:`save`; the result equals the saved one.

    Raises
    ------
    DataError
        The file is unreadable or not a saferoute class map.
    """
    return _read(Path(path), None)


def _read(path: Path, shown: str | None) -> ClassMap:
    """:func:`load`; ``shown``: what errors of layers decoded later call the file (its path
    when None)."""
    try:
        with rasterio.open(path, num_threads=_DECODE_THREADS) as src:
            tags = src.tags()
            if tags.get("SAFEROUTE_FORMAT") != FORMAT_TAG:
                raise DataError(
                    f"{path} is not a saferoute class map (no SAFEROUTE_FORMAT={FORMAT_TAG} "
                    "tag); build one with saferoute from an OSM extract"
                )
            if src.count != 1 or src.dtypes[0] != "uint8":
                raise DataError(
                    f"{path}: a class map has one uint8 band, got {src.count} band(s) of "
                    f"{src.dtypes[0]}"
                )
            grid = _grid(src, tags.get("SAFEROUTE_CRS_WKT"), path)
            classes = src.read(1)
    except RasterioError as exc:
        raise DataError(f"cannot read class map {path}: {exc}") from None
    _check_classes(tags, classes, path)
    weights = Weights.from_dict(_json_tag(tags, "SAFEROUTE_WEIGHTS", path))
    meta = _json_tag(tags, "SAFEROUTE_META", path)
    layers = _load_layers(tags, grid, path, shown) if "SAFEROUTE_LAYERS" in tags else {}
    return ClassMap(np.ascontiguousarray(classes, dtype=np.uint8), grid, weights, meta, layers)


def _load_layers(
    tags: dict[str, str], grid: Grid, path: Path, shown: str | None
) -> dict[str, Layer]:
    spec = _json_tag(tags, "SAFEROUTE_LAYERS", path)
    side = layers_path(path)
    if not side.is_file():
        raise DataError(
            f"{path} has companion layers {sorted(spec)} but {side.name} is missing beside it; "
            "copy both files together"
        )
    try:
        file = side.read_bytes()  # held: the bands are decoded from these checked bytes
    except OSError as exc:
        raise DataError(f"cannot read layers file {side}: {exc}") from None
    if hashlib.sha256(file).hexdigest() != tags.get("SAFEROUTE_LAYERS_SHA256"):
        raise DataError(
            f"{side} is not the layers file {path.name} was saved with (sha256 differs); "
            "copy both files together or rebuild the map"
        )
    names = list(spec)
    try:
        with MemoryFile(file) as mem, mem.open(num_threads=_DECODE_THREADS) as src:
            if src.tags().get("SAFEROUTE_FORMAT") != LAYERS_FORMAT_TAG or src.count != len(names):
                raise DataError(f"{side}: not the saferoute layers file of {path.name}")
            if list(src.descriptions) != names or src.dtypes[0] != "float32":
                raise DataError(f"{side}: bands {src.descriptions} do not match {names}")
            if _grid(src, tags.get("SAFEROUTE_CRS_WKT"), side) != grid:
                raise DataError(f"{side}: its grid differs from {path.name}'s")
            # files written before the layers were band-interleaved: a band's tiles hold
            # every band, so all are decoded at once, now
            now = src.interleaving == Interleaving.pixel and len(names) > 1
            every = src.read() if now else None
    except RasterioError as exc:
        raise DataError(f"cannot read layers file {side}: {exc}") from None
    data: list[npt.NDArray[np.float32] | _Band] = [
        np.ascontiguousarray(every[i], dtype=np.float32)
        if every is not None
        else _Band(file, i + 1, n, grid.shape, str(side) if shown is None else shown)
        for i, n in enumerate(names)
    ]
    try:
        return {n: Layer(data[i], spec[n]["unit"], spec[n]["meta"]) for i, n in enumerate(names)}
    except (KeyError, TypeError):
        raise DataError(f"{path}: the SAFEROUTE_LAYERS tag is malformed") from None


def to_bytes(cmap: ClassMap) -> bytes:
    """``cmap`` as one blob (for blob stores): the COG :func:`save` writes, or, when the map has
    companion layers, an uncompressed zip of ``map.tif`` and ``map.layers.tif``."""
    with tempfile.TemporaryDirectory(prefix="saferoute-map-") as tmp:
        path = save(cmap, Path(tmp) / "map.tif")
        if not cmap.layers:
            return path.read_bytes()
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
            for part in (path, layers_path(path)):
                # a fixed date, not the file's: the same map is the same bytes (content
                # addressed blob stores rely on it)
                z.writestr(
                    zipfile.ZipInfo(part.name, date_time=(1980, 1, 1, 0, 0, 0)), part.read_bytes()
                )
        return buf.getvalue()


def split_bytes(data: bytes) -> tuple[bytes, bytes | None]:
    """The class COG and the companion layers file (None: none) of :func:`to_bytes`'s bytes.

    Raises
    ------
    DataError
        A bundle that is not a saferoute map bundle.
    """
    if data[:4] != _ZIP_MAGIC:
        return data, None
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            return z.read("map.tif"), z.read(layers_path(Path("map.tif")).name)
    except (zipfile.BadZipFile, KeyError) as exc:
        raise DataError(f"<bytes>: not a saferoute map bundle ({exc})") from None


def from_bytes(data: bytes) -> ClassMap:
    """The class map in ``data``, bytes written by :func:`to_bytes` or read from a file.

    Raises
    ------
    DataError
        The bytes are not a saferoute class map.
    """
    cog, layers = split_bytes(data)
    with tempfile.TemporaryDirectory(prefix="saferoute-map-") as tmp:
        path = Path(tmp) / "map.tif"
        path.write_bytes(cog)
        if layers is not None:
            layers_path(path).write_bytes(layers)
        try:
            return _read(path, "<bytes>")
        except DataError as exc:
            # the temporary file is ours, not the caller's: name the bytes instead
            raise DataError(str(exc).replace(str(path), "<bytes>")) from None


def validate_cog(path: str | Path) -> tuple[bool, list[str], list[str]]:
    """Whether ``path`` is a valid Cloud-Optimized GeoTIFF: ``(valid, errors, warnings)``."""
    from rio_cogeo.cogeo import cog_validate

    try:
        valid, errors, warnings = cog_validate(str(path), quiet=True)
    except RasterioError as exc:
        raise DataError(f"cannot read {path}: {exc}") from None
    return bool(valid), list(errors), list(warnings)


def _meta_json(meta: dict[str, Any]) -> str:
    try:
        text = json.dumps(meta, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise InputError(f"class map meta must hold JSON values only: {exc}") from None
    if json.loads(text) != meta:
        raise InputError(
            "class map meta must hold JSON values only (dict with str keys, list, str, number, "
            "bool, None); tuples and non-str keys would not load back equal"
        )
    return text


def _tags(cmap: ClassMap) -> dict[str, str]:
    meta = _meta_json(cmap.meta)
    return {
        "SAFEROUTE_FORMAT": FORMAT_TAG,
        "SAFEROUTE_CLASSES": json.dumps({str(k): v for k, v in CLASS_NAMES.items()}),
        "SAFEROUTE_WEIGHTS": json.dumps(cmap.weights.to_dict(), sort_keys=True),
        "SAFEROUTE_META": meta,
        "SAFEROUTE_CRS_WKT": cmap.grid.crs_wkt,
    }


def _grid(src: Any, crs_wkt: str | None, path: Path) -> Grid:
    t: Affine = src.transform
    if t.b != 0 or t.d != 0 or t.a <= 0 or t.e >= 0:
        raise DataError(
            f"{path}: a class map is north-up (no rotation, rows southwards), got {t!r}"
        )
    if not math.isclose(t.a, -t.e, rel_tol=1e-12):
        raise DataError(f"{path}: a class map has square pixels, got {t.a} x {-t.e} m")
    if src.crs is None:
        raise DataError(f"{path}: a class map needs a CRS, the file has none")
    file_wkt: str = src.crs.to_wkt()
    if crs_wkt is None:
        crs_wkt = file_wkt
    elif not CRS.from_wkt(crs_wkt).equals(CRS.from_wkt(file_wkt), ignore_axis_order=True):
        raise DataError(
            f"{path}: its CRS was changed after saferoute wrote it (SAFEROUTE_CRS_WKT differs); "
            "rebuild the map instead of reprojecting it"
        )
    return Grid(crs_wkt, t.c, t.f, t.a, src.width, src.height)


def _check_classes(tags: dict[str, str], classes: npt.NDArray[Any], path: Path) -> None:
    stored = _json_tag(tags, "SAFEROUTE_CLASSES", path)
    if stored != {str(k): v for k, v in CLASS_NAMES.items()}:
        raise DataError(f"{path}: its class table {stored} is not saferoute's {CLASS_NAMES}")
    # the codes are 0..n-1: a raster whose largest code is one of them holds no other (one
    # pass; np.unique sorts the whole raster, ~0.4 s at 27 Mpx)
    codes_0_to_n = sorted(CLASS_NAMES) == list(range(len(CLASS_NAMES)))
    if codes_0_to_n and classes.size and int(classes.max()) < len(CLASS_NAMES):
        return
    unknown = np.setdiff1d(np.unique(classes), list(CLASS_NAMES))
    if unknown.size:
        raise DataError(
            f"{path}: pixels hold unknown class codes {unknown.tolist()}; "
            f"accepted: {sorted(CLASS_NAMES)}"
        )


def _json_tag(tags: dict[str, str], key: str, path: Path) -> Any:
    if key not in tags:
        raise DataError(f"{path}: the {key} tag is missing; not a complete saferoute class map")
    try:
        return json.loads(tags[key])
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}: the {key} tag is not valid JSON ({exc})") from None
