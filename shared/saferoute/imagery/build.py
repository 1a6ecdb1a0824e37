"""A class map (and the satellite mosaic) from an imagery provider: grid, fetch, stitch,
classify -- the paper's pipeline for its weight map.

The provider's images are Web Mercator; the class map is on the same local grid as the OSM
path (:meth:`saferoute.geo.Grid.for_bbox`), so ``saferoute plan`` and the service use it
unchanged. What map styles draw on top (labels, icons, logos) is found in every styled image
(:func:`saferoute.imagery.classify.overlay_mask`, the provider's crop boxes, boxes repeated in
every image), taken from an overlapping copy where one has it clean, and otherwise masked. The
styled mosaics are resampled onto that grid bilinearly and classified there: a resampled
anti-aliased edge is still a blend, and its nearest colour is the pixel-centre rule; masked
pixels are filled by the classifier's rule and counted, per layer, in
``meta["imagery"]["contamination"]``. A map with more than ``max_contamination`` of a layer
filled is refused (:class:`ContaminatedImageryError`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from saferoute import __version__
from saferoute.classes import CLASS_NAMES, Weights
from saferoute.errors import DataError, InputError
from saferoute.geo import BBox, Grid
from saferoute.imagery import classify, grid
from saferoute.imagery.fetch import Fetcher
from saferoute.imagery.grid import TileGrid, TileRange
from saferoute.imagery.providers import LAYERS, Layer, Provider
from saferoute.imagery.stitch import Image, Mosaic, place_tiles, stitch
from saferoute.mapbuild import DEFAULT_MAX_PIXELS, check_grid
from saferoute.mapfile import ClassMap

DEFAULT_ZOOM = 18
"""The paper's zoom: 0.3 m/px at Helsinki's latitude, 0.6 m/px on the equator."""

OVERLAP_PX = 96
"""Overlap of neighbouring static images [px at scale 1]: 29 m at zoom 18 in Helsinki. With
64 px one overlap in eight had nothing to correlate in the buildings layer of the sample."""
SEARCH_PX = 8
"""Largest correction of a pair searched for [px at scale 1]: twice a few pixels of jitter."""

CLASS_RULES_VERSION = "imagery-classes/2"
"""Names the colour rules of :mod:`saferoute.imagery.classify`; stored in every map."""

ProgressFn = Callable[[float, str], None]

MAX_META_WARNINGS = 50
"""Stitching warnings kept in the map's metadata (all of them are in the result)."""
MAX_MOSAIC_SIDE_PX = 32_000
"""OpenCV's remap reads images below 32 767 px a side."""

_REMAP_STEP_PX = 16
"""Output pixels between exact projections; the mapping is smooth, bilinear in between."""

DEFAULT_MAX_CONTAMINATION = 0.1
"""Largest share of a layer's pixels the classifier may fill before the map is refused: past
it the map says more about the provider's labels than about the ground."""


class ContaminatedImageryError(DataError):
    """Too much of a layer was covered by labels, icons or logos to plan on."""


@dataclass
class ImageryMap:
    cmap: ClassMap
    satellite: npt.NDArray[np.uint8] | None
    """The satellite mosaic on ``cmap.grid``, ``(height, width, 3)`` RGB."""
    mosaics: dict[str, Mosaic] = field(default_factory=dict)
    """Per layer, on the Web Mercator grid (offsets, pair matches, warnings)."""

    @property
    def warnings(self) -> list[str]:
        return [w for m in self.mosaics.values() for w in m.warnings]


def build_from_imagery(
    provider: Provider,
    bbox: BBox,
    zoom: int,
    *,
    key: str | None = None,
    fetcher: Fetcher | None = None,
    scale: int = 1,
    size_px: int | None = None,
    overlap_px: int = OVERLAP_PX,
    search_px: int = SEARCH_PX,
    gsd_m: float | None = None,
    weights: Weights | None = None,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    satellite: bool = True,
    max_contamination: float = DEFAULT_MAX_CONTAMINATION,
    progress: ProgressFn | None = None,
) -> ImageryMap:
    """Fetch, stitch and classify the provider's layers over ``bbox``.

    Parameters
    ----------
    zoom, scale
        Web Mercator zoom level and the provider's scale (1 or 2; static providers only).
    size_px
        Side of a static image [px at scale 1]; default the provider's largest.
    overlap_px, search_px
        Overlap of neighbours and the largest correction searched for [px at scale 1; both
        grow with ``scale``, as the images do].
    gsd_m
        Ground metres per pixel of the class map; default the imagery's at the bbox centre.
    satellite
        Also fetch the satellite layer and return it on the class map's grid.
    max_contamination
        Largest share (0..1) of a styled layer's pixels that may be masked and filled.

    Raises
    ------
    InputError
        Bad zoom, size, key, limit or a map too large; DataError: the provider refused;
        ContaminatedImageryError: a layer over ``max_contamination``;
        ProviderUnavailableError: it kept failing or kept sending broken images.
    """
    report = progress or _no_progress
    fetcher = fetcher or Fetcher()
    if not 0.0 <= max_contamination <= 1.0:
        raise InputError(f"max contamination must be a share 0..1, got {max_contamination!r}")
    if provider.needs_key and not key:
        raise InputError(
            f"the {provider.name} provider needs an API key: set SAFEROUTE_IMAGERY_KEY"
        )
    layout = _layout(provider, bbox, zoom, scale, size_px, overlap_px, search_px)
    native = grid.gsd_m(bbox.center.lat, zoom, layout.scale)
    out_gsd = round(native, 6) if gsd_m is None else gsd_m
    out_grid = check_grid(Grid.for_bbox(bbox, out_gsd), max_pixels)
    _check_mosaic_size(layout, out_gsd, native, max_pixels, bbox.center.lat)

    names = ["roads", "buildings"] + (["satellite"] if satellite else [])
    total = layout.rows * layout.cols * len(names)
    mosaics: dict[str, Mosaic] = {}
    seconds: dict[str, list[Mosaic]] = {}
    for name in names:
        done = len(mosaics) * layout.rows * layout.cols

        def fetched(n: int, name: str = name, done: int = done) -> None:
            report(0.8 * (done + n) / total, f"fetch {name} ({done + n}/{total})")

        images = _fetch_layer(provider, layout, LAYERS[name], key, fetcher, fetched)
        report(0.8 * (done + layout.rows * layout.cols) / total, f"stitch {name}")
        masks = _masks(images, LAYERS[name], provider) if LAYERS[name].palette else None
        if isinstance(layout, TileGrid):
            mosaics[name] = stitch(images, layout, search_px * layout.scale, name, masks)
        else:
            mosaics[name] = place_tiles(images, layout, masks)
            if mosaics[name].masked.any():
                report(0.8 * (done + layout.rows * layout.cols) / total, f"fetch {name} (z-1)")
                seconds[name] = [
                    place_tiles(tiles, up, _masks(tiles, LAYERS[name], provider))
                    for up in _ancestors(bbox, layout)
                    for tiles in [_fetch_layer(provider, up, LAYERS[name], key, fetcher, _no_count)]
                ]

    report(0.85, "resample")
    world = _WorldMap(out_grid, zoom, layout.scale)
    # a coarser map than the imagery: blur first (about a box of the output pixel), so
    # sampling averages the pixels it stands for instead of picking a few
    ratio = out_gsd / native
    blur = 0.3 * ratio if ratio > 1.25 else 0.0
    on_grid = {name: _resample(m, world, blur) for name, m in mosaics.items()}
    from_other = {name: m.recovered_share for name, m in mosaics.items()}
    for name, others in seconds.items():
        rgb, cov, masked = on_grid[name]
        for other in others:
            rgb2, cov2, masked2 = _resample(other, _WorldMap(out_grid, other.zoom, 1), 0.0)
            use = masked & cov2 & ~masked2
            rgb[use] = rgb2[use]
            masked &= ~use
            from_other[name] += float(use.sum()) / max(int(cov.sum()), 1)
    report(0.92, "classify")
    covered = on_grid["roads"][1] & on_grid["buildings"][1]
    layers = {
        name: classify.classify(
            on_grid[name][0], on_grid[name][2], covered, LAYERS[name], float(out_gsd)
        )
        for name in ("roads", "buildings")
    }
    contamination = {
        name: {
            "filled": round(c.filled_share, 6),
            "unplaced": round(c.unplaced_share, 6),
            "from_other_copy": round(from_other[name], 6),
        }
        for name, c in layers.items()
    }
    _check_contamination(contamination, max_contamination)
    classes = classify.combine(layers["roads"].codes, layers["buildings"].codes, covered)
    meta = {
        "bbox": [bbox.south, bbox.west, bbox.north, bbox.east],
        "extent": None,
        "gsd_m": float(out_gsd),
        "class_rules_version": CLASS_RULES_VERSION,
        "saferoute_version": __version__,
        "source": provider.name,
        "source_format": f"imagery-{provider.kind}",
        "source_url": provider.url_template,
        "attribution": provider.attribution,
        "imagery": {
            "zoom": zoom,
            "scale": layout.scale,
            "native_gsd_m": round(native, 6),
            "images_per_layer": layout.rows * layout.cols,
            "grid": [layout.rows, layout.cols],
            "pairs": {n: len(m.pairs) for n, m in mosaics.items()},
            "fallback_pairs": {
                n: sum(1 for p in m.pairs if not p.confident) for n, m in mosaics.items()
            },
            "warnings": [w for m in mosaics.values() for w in m.warnings][:MAX_META_WARNINGS],
            "contamination": contamination,
            "max_contamination": max_contamination,
            "crop_boxes": [str(b) for b in provider.boxes],
        },
        "class_shares": {
            n: round(float(np.count_nonzero(classes == code) / classes.size), 6)
            for code, n in CLASS_NAMES.items()
        },
    }
    sat = on_grid["satellite"][0] if satellite else None
    report(1.0, "done")
    return ImageryMap(ClassMap(classes, out_grid, weights or Weights(), meta), sat, mosaics)


def _masks(
    images: list[list[Image]], layer: Layer, provider: Provider
) -> list[list[classify.Mask]]:
    """What not to read as ground in each styled image: the overlays found in it, the
    provider's crop boxes and the boxes found at the same place in most images."""
    masks = [[classify.overlay_mask(img, layer) for img in row] for row in images]
    for row_imgs, row in zip(images, masks, strict=True):
        for img, m in zip(row_imgs, row, strict=True):
            for box in provider.boxes:
                m |= box.mask(*img.shape[:2])
    repeated = classify.repeated_boxes([m for row in masks for m in row])
    if repeated.any():
        for row in masks:
            for m in row:
                m |= repeated
    return masks


def _check_contamination(contamination: dict[str, dict[str, float]], limit: float) -> None:
    over = {n: c["filled"] for n, c in contamination.items() if c["filled"] > limit}
    if over:
        what = ", ".join(f"{n} {100 * v:.1f} %" for n, v in over.items())
        raise ContaminatedImageryError(
            f"the imagery is covered by labels, icons or logos the classifier had to fill: "
            f"{what} of the pixels, over the limit of {100 * limit:.1f} %; use a style without "
            "labels, a crop box for the provider's logo (--crop), or raise --max-contamination"
        )


def _layout(
    provider: Provider,
    bbox: BBox,
    zoom: int,
    scale: int,
    size_px: int | None,
    overlap_px: int,
    search_px: int,
) -> TileGrid | TileRange:
    """The images to fetch: a grid of static-map centres, or a range of XYZ tiles."""
    grid.check_zoom(zoom)
    if provider.kind == "xyz":
        if scale != 1:
            raise InputError("xyz tiles have no scale: their size is the provider's tile size")
        return TileRange.cover(bbox, zoom, provider.tile_px)
    size = size_px or provider.max_size_px
    if not 64 <= size <= provider.max_size_px:
        raise InputError(
            f"image size for {provider.name} must be 64..{provider.max_size_px} px, got {size}"
        )
    if not 1 <= search_px <= overlap_px // 4:
        raise InputError(f"search must be 1..{overlap_px // 4} px (overlap / 4), got {search_px}")
    return TileGrid.cover(bbox, zoom, scale, (size, size), provider.crop, overlap_px * scale)


def _fetch_layer(
    provider: Provider,
    layout: TileGrid | TileRange,
    layer: Layer,
    key: str | None,
    fetcher: Fetcher,
    fetched: Callable[[int], None],
) -> list[list[Image]]:
    """The layer's images, ``[row][col]``, cropped; ``fetched(n)`` after the n-th."""
    images: list[list[Image]] = []
    for r in range(layout.rows):
        images.append([])
        for c in range(layout.cols):
            images[-1].append(_fetch_one(provider, layout, layer, r, c, key, fetcher))
            fetched(r * layout.cols + c + 1)
    return images


def _no_progress(fraction: float, stage: str) -> None:
    pass


def _no_count(n: int) -> None:
    pass


ANCESTOR_LEVELS = 2
"""Coarser zooms fetched as other copies of masked xyz pixels."""


def _ancestors(bbox: BBox, layout: TileRange) -> list[TileRange]:
    """XYZ tiles have one copy of each pixel at a zoom: the tiles one and two zooms up are the
    other copies (a tile's corner box is a corner of its parent's for one tile in four, of
    its grandparent's for one in sixteen), at half and a quarter of the resolution."""
    return [
        TileRange.cover(bbox, layout.zoom - k, layout.tile_px)
        for k in range(1, ANCESTOR_LEVELS + 1)
        if layout.zoom - k >= 1
    ]


def _check_mosaic_size(
    layout: TileGrid | TileRange, out_gsd: float, native: float, max_pixels: int, lat: float
) -> None:
    """Refuse imagery far finer than the map asked for: it would be fetched (and paid for)
    only to be averaged away, and its mosaics would not fit in memory."""
    if isinstance(layout, TileGrid):
        (uw, uh), (sx, sy) = layout.usable_px, layout.step_px
        width, height = (layout.cols - 1) * sx + uw, (layout.rows - 1) * sy + uh
    else:
        width, height = layout.cols * layout.tile_px, layout.rows * layout.tile_px
    if max(width, height) > MAX_MOSAIC_SIDE_PX or width * height > 4 * max_pixels:
        scale = layout.scale
        better = grid.zoom_for_gsd(lat, out_gsd, scale, layout.zoom)
        raise InputError(
            f"zoom {layout.zoom} is {native:.3f} m/px, a {width} x {height} px mosaic for a map "
            f"at {out_gsd} m/px; use zoom {better} or a smaller bbox"
        )


def _fetch_one(
    provider: Provider,
    layout: TileGrid | TileRange,
    layer: Layer,
    r: int,
    c: int,
    key: str | None,
    fetcher: Fetcher,
) -> Image:
    if isinstance(layout, TileGrid):
        url, public = provider.static_url(
            layout.center(r, c), layout.zoom, layout.size, layout.scale, layer, key
        )
        what = f"image ({r}, {c}) of {layer.name}"
        return layout.cropped(fetcher.get(url, public, _decoder(public), what))
    x, y = layout.x0 + c, layout.y0 + r
    url, public = provider.tile_url(layout.zoom, x, y, layer, key)
    tile = fetcher.get(url, public, _decoder(public), f"tile {layout.zoom}/{x}/{y} of {layer.name}")
    if tile.shape[:2] != (layout.tile_px, layout.tile_px):
        raise DataError(
            f"{public}: tile is {tile.shape[1]}x{tile.shape[0]} px, expected {layout.tile_px}"
        )
    return tile


def _decoder(public_url: str) -> Callable[[bytes], Image]:
    def decode(body: bytes) -> Image:
        if not _complete(body):
            raise DataError(f"truncated image ({len(body)} bytes, no end marker)")
        bgr = cv2.imdecode(np.frombuffer(body, dtype=np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DataError(f"not an image ({len(body)} bytes, starting {body[:40]!r})")
        return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)

    return decode


def _complete(body: bytes) -> bool:
    """False for a JPEG without its end marker or a PNG without its IEND chunk: OpenCV
    decodes a cut image without a word, the missing rows grey."""
    if body.startswith(b"\xff\xd8"):
        return body.rstrip(b"\x00\r\n ").endswith(b"\xff\xd9")
    if body.startswith(b"\x89PNG"):
        return b"IEND" in body[-16:]
    return True


class _WorldMap:
    """World pixel ``(x, y)`` of every output pixel centre, exact on a lattice every
    ``_REMAP_STEP_PX`` pixels (the mapping is smooth) and bilinear in between."""

    def __init__(self, out: Grid, zoom: int, scale: int) -> None:
        h, w = out.shape
        self.rows = np.append(np.arange(0, h, _REMAP_STEP_PX), h - 1).astype(float)
        self.cols = np.append(np.arange(0, w, _REMAP_STEP_PX), w - 1).astype(float)
        cc, rr = np.meshgrid(self.cols, self.rows)
        lat, lon = out.to_latlon(cc.ravel(), rr.ravel())
        wx, wy = grid.to_world(lat, lon, zoom, scale)
        self.x = wx.reshape(cc.shape)
        self.y = wy.reshape(cc.shape)
        # lattice coordinates of every output row and column
        self.ri = np.interp(np.arange(h), self.rows, np.arange(len(self.rows))).astype(np.float32)
        self.ci = np.interp(np.arange(w), self.cols, np.arange(len(self.cols))).astype(np.float32)

    def relative_to(
        self, origin: tuple[int, int]
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        """Maps for ``cv2.remap`` into an image whose top-left corner is world ``origin``.

        The origin is taken off in float64 first: world pixels at zoom 18 are ~1e8, far past
        float32's 24 bits.
        """
        h, w = len(self.ri), len(self.ci)
        cols = np.broadcast_to(self.ci[np.newaxis, :], (h, w))
        rows = np.broadcast_to(self.ri[:, np.newaxis], (h, w))
        out = []
        for lattice, o in ((self.x, origin[0]), (self.y, origin[1])):
            # a pixel's centre is at +0.5 in world pixels, at +0 in remap's coordinates
            rel = (lattice - o - 0.5).astype(np.float32)
            out.append(np.asarray(cv2.remap(rel, cols, rows, cv2.INTER_LINEAR), dtype=np.float32))
        return out[0], out[1]


def _resample(
    mosaic: Mosaic, world: _WorldMap, blur_px: float
) -> tuple[Image, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """The mosaic on the output grid (bilinear, after a Gaussian blur of ``blur_px`` mosaic
    pixels when > 0), which output pixels it covers, and which are masked: any a masked
    mosaic pixel contributes to (its colour is in the blend)."""
    mx, my = world.relative_to(mosaic.origin)
    src = cv2.GaussianBlur(mosaic.image, (0, 0), blur_px) if blur_px > 0 else mosaic.image
    rgb = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    covered = cv2.remap(mosaic.covered.astype(np.uint8), mx, my, cv2.INTER_NEAREST, borderValue=0)
    m = mosaic.masked.astype(np.float32)
    if blur_px > 0:
        m = np.asarray(cv2.GaussianBlur(m, (0, 0), blur_px), dtype=np.float32)
    masked = np.asarray(cv2.remap(m, mx, my, cv2.INTER_LINEAR, borderValue=0) > 1e-3, dtype=bool)
    return np.asarray(rgb, dtype=np.uint8), np.asarray(covered, dtype=bool), masked
