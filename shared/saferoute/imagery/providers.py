"""Imagery providers: the built-in table, their layer styles and the URLs they are asked.

A provider gives three layers of the same area (the paper's geo-registered weight map):

- ``roads`` -- a map styled to show roads only, black on white;
- ``buildings`` -- a map styled to show buildings (red) and water (blue) only, on white;
- ``satellite`` -- the photo, kept as the base layer of pictures; not classified.

Two kinds: ``static`` is the Google Static Maps API (``center``, ``zoom``, ``size``, ``scale``,
``maptype``, ``style``, ``key``), any base URL speaking it (a proxy, a test server);
``xyz`` is a tile server of the user's own with one URL template
``.../{layer}/{z}/{x}/{y}.png`` (optionally ``{key}``) that renders the layers in the same
colours. The API key never goes into a cache file name, a map's metadata or a log line.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal
from urllib.parse import urlencode, urlsplit

from saferoute.classes import DANGER, NEUTRAL, SAFE
from saferoute.errors import InputError
from saferoute.geo import LatLon
from saferoute.imagery.grid import Box, Crop

Kind = Literal["static", "xyz"]
RGB = tuple[int, int, int]

WHITE: RGB = (255, 255, 255)
ROAD: RGB = (0, 0, 0)
BUILDING: RGB = (255, 0, 0)
WATER: RGB = (0, 0, 255)


@dataclass(frozen=True)
class Layer:
    """One styled layer: its name, extra query parameters and colour -> class table."""

    name: str
    params: tuple[tuple[str, str], ...]
    palette: tuple[tuple[str, RGB, int], ...] = ()
    """``(what, colour, class code)``; empty for the satellite photo."""


_NO_LABELS = ("style", "feature:all|element:labels|visibility:off")
_ALL_WHITE = ("style", "feature:all|element:geometry|color:0xffffff")

LAYERS: dict[str, Layer] = {
    "roads": Layer(
        "roads",
        (
            ("maptype", "roadmap"),
            _NO_LABELS,
            _ALL_WHITE,
            ("style", "feature:road|element:geometry|color:0x000000"),
        ),
        (("ground", WHITE, NEUTRAL), ("road", ROAD, DANGER)),
    ),
    "buildings": Layer(
        "buildings",
        (
            ("maptype", "roadmap"),
            _NO_LABELS,
            _ALL_WHITE,
            ("style", "feature:landscape.man_made|element:geometry|color:0xff0000"),
            ("style", "feature:water|element:geometry|color:0x0000ff"),
        ),
        (("ground", WHITE, NEUTRAL), ("building", BUILDING, SAFE), ("water", WATER, SAFE)),
    ),
    "satellite": Layer("satellite", (("maptype", "satellite"),)),
}
"""The three layers, styled with the Static Maps style syntax (``feature|element|rule``)."""


@dataclass(frozen=True)
class Provider:
    name: str
    kind: Kind
    url_template: str
    """``static``: the endpoint; ``xyz``: a template with ``{layer} {z} {x} {y}`` [``{key}``]."""
    needs_key: bool
    attribution: str
    max_size_px: int = 640
    """Largest image side of ``static`` providers [px at scale 1]."""
    crop: Crop = Crop()
    """Logo and attribution margins cut from every ``static`` image [px at scale 1]."""
    tile_px: int = 256
    boxes: tuple[Box, ...] = ()
    """Logo and attribution boxes masked in every ``xyz`` tile (the xyz crop)."""

    def static_url(
        self,
        center: LatLon,
        zoom: int,
        size: tuple[int, int],
        scale: int,
        layer: Layer,
        key: str | None,
    ) -> tuple[str, str]:
        """``(url, url without the key)`` of one static image."""
        params: list[tuple[str, str]] = [
            ("center", f"{center.lat:.7f},{center.lon:.7f}"),
            ("zoom", str(zoom)),
            ("size", f"{size[0]}x{size[1]}"),
            ("scale", str(scale)),
            *layer.params,
        ]
        public = f"{self.url_template}?{urlencode(params)}"
        return (f"{public}&{urlencode({'key': key})}" if key else public), public

    def tile_url(self, zoom: int, x: int, y: int, layer: Layer, key: str | None) -> tuple[str, str]:
        """``(url, url without the key)`` of one XYZ tile."""
        fields = {"layer": layer.name, "z": zoom, "x": x, "y": y}
        return (
            self.url_template.format(**fields, key=key or ""),
            self.url_template.format(**fields, key="KEY"),
        )


def _checked(p: Provider) -> Provider:
    if urlsplit(p.url_template).scheme not in ("http", "https"):
        raise InputError(f"imagery URL must be http(s), got {p.url_template!r}")
    if p.kind == "xyz":
        missing = [f for f in ("{layer}", "{z}", "{x}", "{y}") if f not in p.url_template]
        if missing:
            raise InputError(
                f"an xyz URL template needs {', '.join(missing)}, e.g. "
                f"https://tiles.example.org/{{layer}}/{{z}}/{{x}}/{{y}}.png; got {p.url_template!r}"
            )
        try:
            p.tile_url(1, 0, 0, LAYERS["roads"], "k")
        except (KeyError, IndexError, ValueError) as exc:
            raise InputError(
                f"xyz URL template {p.url_template!r} has an unknown field {exc}; "
                "accepted: {layer} {z} {x} {y} {key}"
            ) from None
    elif "{" in p.url_template:
        raise InputError(
            f"a static-map URL is the endpoint itself (parameters are added), got "
            f"{p.url_template!r}"
        )
    return p


PROVIDERS: dict[str, Provider] = {
    "google-static": Provider(
        "google-static",
        "static",
        "https://maps.googleapis.com/maps/api/staticmap",
        needs_key=True,
        attribution="Map data and imagery (c) Google",
        max_size_px=640,
        # the Google logo (bottom left) and the data credits (bottom right)
        crop=Crop(bottom=30),
    ),
    "xyz": Provider(
        "xyz",
        "xyz",
        "",
        needs_key=False,
        attribution="",
    ),
}
"""Built-in providers; ``xyz`` has no default URL: give ``url_template``."""


def get_provider(
    name: str,
    url_template: str | None = None,
    attribution: str | None = None,
    boxes: tuple[Box, ...] = (),
) -> Provider:
    """The named provider, at ``url_template`` when given, with the crop ``boxes`` (xyz).

    Raises
    ------
    InputError
        Unknown name, a URL template that is missing or malformed, or boxes for a static
        provider (its crop is a margin, cut off).
    """
    base = PROVIDERS.get(name)
    if base is None:
        raise InputError(
            f"unknown imagery provider {name!r}; accepted: {', '.join(sorted(PROVIDERS))}"
        )
    if not (url_template or base.url_template):
        raise InputError(
            f"the {name} provider needs a URL template (--url-template), e.g. "
            "https://tiles.example.org/{layer}/{z}/{x}/{y}.png"
        )
    provider = _checked(replace(base, url_template=url_template) if url_template else base)
    if boxes:
        if provider.kind != "xyz":
            raise InputError(
                f"crop boxes are for xyz tiles; {name} images are cropped by a margin ({base.crop})"
            )
        provider = replace(provider, boxes=tuple(boxes))
    if attribution:
        provider = replace(provider, attribution=attribution)
    if not provider.attribution:
        host = urlsplit(provider.url_template).hostname or "the tile server"
        provider = replace(provider, attribution=f"imagery from {host}")
    return provider
