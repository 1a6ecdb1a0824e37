"""Fetching the map data of a bbox from an Overpass API endpoint, as Overpass JSON."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import httpx

from saferoute.errors import DataError
from saferoute.geo import BBox
from saferoute.mapbuild import CLASS_KEYS
from saferoute.osm import MARGIN_M
from services.core.settings import Settings


class OverpassUnavailableError(RuntimeError):
    """The endpoint failed in a way worth retrying (timeout, 429, 5xx, runtime error)."""


def query(bbox: BBox, timeout_s: float) -> str:
    """Overpass QL for every way and relation that the class rules look at, with geometry.

    The box is grown by the margin the library keeps around a bbox, so roads centred just
    outside it still paint their full width.
    """
    b = bbox.padded(MARGIN_M)
    box = f"({b.south:.7f},{b.west:.7f},{b.north:.7f},{b.east:.7f})"
    parts = "".join(f'way["{k}"]{box};relation["{k}"]{box};' for k in sorted(CLASS_KEYS))
    return f"[out:json][timeout:{int(timeout_s)}];({parts});out geom;"


def fetch(
    settings: Settings,
    bbox: BBox,
    folder: Path,
    progress: Callable[[float, str], None] | None = None,
) -> Path:
    """Download the bbox's data to ``folder/overpass.json``.

    Raises
    ------
    DataError
        The endpoint refused the query (4xx) or sent something that is not Overpass JSON.
    OverpassUnavailableError
        Timeout, rate limit, server error or an Overpass runtime error: retry later.
    """
    assert settings.overpass_url
    out = folder / "overpass.json"
    size = 0
    try:
        with httpx.stream(
            "POST",
            settings.overpass_url,
            data={"data": query(bbox, settings.overpass_timeout_s)},
            timeout=httpx.Timeout(settings.overpass_timeout_s + 30, connect=10),
            headers={"User-Agent": "saferoute-mapper"},
        ) as response:
            if response.status_code == 429 or response.status_code >= 500:
                raise OverpassUnavailableError(
                    f"Overpass endpoint answered {response.status_code}; will retry"
                )
            if response.status_code != 200:
                raise DataError(
                    f"Overpass endpoint refused the query: HTTP {response.status_code} "
                    f"{response.read()[:300]!r}"
                )
            with out.open("wb") as f:
                for chunk in response.iter_bytes(1 << 20):
                    size += len(chunk)
                    if size > settings.overpass_max_bytes:
                        raise DataError(
                            f"Overpass answer exceeds {settings.overpass_max_bytes:,} bytes; "
                            "use a smaller bbox"
                        )
                    f.write(chunk)
                    if progress:
                        progress(0.02, f"download ({size // 1024} KiB)")
    except httpx.TimeoutException as exc:
        raise OverpassUnavailableError(f"Overpass endpoint timed out: {exc}") from None
    except httpx.TransportError as exc:
        raise OverpassUnavailableError(f"Overpass endpoint unreachable: {exc}") from None
    _check_remark(out)
    return out


def _check_remark(path: Path) -> None:
    """Overpass reports a query that ran out of time or memory in ``remark``, with HTTP 200
    and partial data: such an answer must not become a cached map."""
    try:
        doc = json.loads(path.read_bytes())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"the Overpass endpoint did not send JSON: {exc}") from None
    remark = doc.get("remark") if isinstance(doc, dict) else None
    if isinstance(remark, str) and "error" in remark.lower():
        raise OverpassUnavailableError(f"Overpass runtime error: {remark[:300]}")
