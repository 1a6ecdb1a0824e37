"""Reading ED-269 JSON and ED-318 GeoJSON zone files.

Each file is checked against the ``uas-standards`` models (the ones the InterUSS test suites
use) and then turned into :class:`~saferoute.zones.model.Zone`. Real national files are
untidy; what has one clear meaning is accepted with a warning, what is ambiguous is refused
with an error naming the zone and the field:

- accepted, with a warning: schedule times without fractions (``00:00:00Z``) or without a zone
  (the standards fix UTC), ``24:00`` (end of day), lower-case units and references, an
  unclosed polygon ring, a self-intersecting polygon (repaired; the repaired shape covers the
  same ground), ``REQ_AUTHORIZATION`` in ED-269 (ED-318's spelling), a missing ``permanent``,
  ``applicability`` or ``zoneAuthority``, ED-318 ``WGS84`` heights and ``USPACE`` zones (read
  as AMSL and as needing an authorisation), schedule times given by daylight events only (the
  whole day);
- silently: a missing lower limit is the ground, a missing upper limit is unlimited;
- refused: a limit without a unit or reference, an unknown restriction, a circle without a
  radius, coordinates off the globe, a period ending before it starts, a date-time without a
  zone (whose clock?), anything the models reject.

Hostile input is bounded: at most :data:`MAX_BYTES` of JSON, nested at most :data:`MAX_DEPTH`
deep, :data:`MAX_ZONES` zones and :data:`MAX_VERTICES` vertices in all.
"""

from __future__ import annotations

import copy
import json
import math
import re
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from implicitdict import ImplicitDict
from pyproj import Geod
from shapely import MultiPolygon, Polygon, make_valid, unary_union
from uas_standards import eurocae_ed318 as ed318
from uas_standards.eurocae_ed269 import ED269Schema
from uas_standards.eurocae_ed318 import ED318Schema

from saferoute.errors import DataError
from saferoute.zones.model import (
    DAY_S,
    RESTRICTIONS,
    DailyPeriod,
    Period,
    Reference,
    Restriction,
    Volume,
    Zone,
    ZoneSet,
)

MAX_BYTES = 64 * 1024 * 1024
MAX_DEPTH = 32
MAX_ZONES = 20_000
MAX_VERTICES = 2_000_000
CIRCLE_SEGMENTS = 64
"""Vertices of the polygon a circle becomes; it is drawn *around* the circle (the polygon's
edges touch the circle), so the polygon covers all of it."""
FT_M = 0.3048
_MODEL_TIME = re.compile(r"^\d{2}:\d{2}(:\d{2}\.\d+)?(Z|[+-]\d{2}:?\d{2})$")
DAYS = ("MON", "TUE", "WED", "THU", "FRI", "SAT", "SUN")
_TIME = re.compile(r"^(\d{1,2}):(\d{2})(?::(\d{2})(?:\.\d+)?)?\s*(Z|[+-]\d{2}:?\d{2})?$")


_GEOMETRY_MODELS: dict[str, type[ImplicitDict]] = {
    "Point": ed318.Point,
    "Polygon": ed318.Polygon,
    "MultiPolygon": ed318.MultiPolygon,
}


class _Reader:
    """State while one file is read: where we are (for errors) and the warnings."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.warnings: list[str] = []
        self.where = ""
        self.vertices = 0

    def fail(self, field: str, what: str) -> DataError:
        return DataError(f"{self.source}: zone {self.where}, {field}: {what}")

    def warn(self, field: str, what: str) -> None:
        self.warnings.append(f"zone {self.where}, {field}: {what}")


def read_file(path: str | Path) -> ZoneSet:
    """The zones of an ED-269 or ED-318 file.

    Raises
    ------
    DataError
        The file cannot be read, is neither format, or a zone in it is ambiguous or invalid
        (the message names the zone and the field).
    """
    path = Path(path)
    try:
        if path.stat().st_size > MAX_BYTES:
            raise DataError(f"{path}: zone file larger than the {MAX_BYTES:,} bytes accepted")
        data = path.read_bytes()
    except OSError as exc:
        raise DataError(f"cannot read zone file {path}: {exc.strerror or exc}") from None
    return read_bytes(data, path.name)


def read_bytes(data: bytes, source: str = "zones", max_zones: int = MAX_ZONES) -> ZoneSet:
    """:func:`read_file` on the bytes of a file (``source`` names it in messages); at most
    ``max_zones`` zones (a service's own, lower limit)."""
    if len(data) > MAX_BYTES:
        raise DataError(f"{source}: zone file larger than the {MAX_BYTES:,} bytes accepted")
    try:
        doc = json.loads(data)
    except (ValueError, RecursionError) as exc:
        raise DataError(f"{source}: not JSON ({exc.__class__.__name__}: {exc})"[:300]) from None
    _check_depth(doc, source)
    return read_dict(doc, source, max_zones)


def read_dict(doc: Any, source: str = "zones", max_zones: int = MAX_ZONES) -> ZoneSet:
    """:func:`read_file` on an already parsed JSON document."""
    if not isinstance(doc, dict) or not isinstance(doc.get("features"), list):
        raise DataError(
            f"{source}: not a zone file; accepted: ED-269 JSON (an object with 'features', "
            "each with 'identifier', 'restriction', 'geometry': [volumes]) or ED-318 GeoJSON "
            "(a FeatureCollection whose features have 'properties' and 'geometry')"
        )
    features = doc["features"]
    limit = min(max_zones, MAX_ZONES)
    if len(features) > limit:
        raise DataError(f"{source}: {len(features)} zones, more than the {limit} accepted")
    reader = _Reader(source)
    ed318 = doc.get("type") == "FeatureCollection" or any(
        isinstance(f, dict) and "properties" in f for f in features
    )
    zones = _ed318(doc, reader) if ed318 else _ed269(doc, reader)
    return ZoneSet(tuple(zones), "ED-318" if ed318 else "ED-269", source, tuple(reader.warnings))


def _check_depth(doc: Any, source: str) -> None:
    stack = [(doc, 1)]
    while stack:
        value, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise DataError(f"{source}: JSON nested deeper than {MAX_DEPTH} levels")
        if isinstance(value, dict):
            stack.extend((v, depth + 1) for v in value.values())
        elif isinstance(value, list):
            stack.extend((v, depth + 1) for v in value)


def _validate(parse: Callable[[dict[str, Any]], Any], doc: dict[str, Any], r: _Reader) -> Any:
    """``doc`` through a ``uas-standards`` model; its error names the zone."""
    try:
        return parse(doc)
    except Exception as exc:  # the models raise ValueError, KeyError, arrow's ParserError...
        text = str(exc)
        m = re.match(r"At features\[(\d+)\]\.?(\S*): (.*)", text, re.S)
        if m:
            i = int(m.group(1))
            feature = doc["features"][i]
            props = feature.get("properties") if isinstance(feature, dict) else None
            r.where = _ident(props if isinstance(props, dict) else feature, i)
            missing = re.search(r'Required field "(\w+)"', m.group(3))
            field = m.group(2) or (missing.group(1) if missing else "(zone)")
            raise r.fail(field, m.group(3)[:300]) from None
        raise DataError(f"{r.source}: {text[:300]}") from None


def _ident(feature: Any, i: int) -> str:
    if isinstance(feature, dict) and isinstance(feature.get("identifier"), str):
        return repr(feature["identifier"])
    return f"#{i} (no identifier)"


def _features(doc: dict[str, Any], r: _Reader) -> Iterator[tuple[int, dict[str, Any]]]:
    for i, f in enumerate(doc["features"]):
        r.where = f"#{i}"
        if not isinstance(f, dict):
            raise r.fail("(zone)", f"a zone is a JSON object, got {type(f).__name__}")
        yield i, f


# ----------------------------------------------------------------------------------- ED-269


def _ed269(doc: dict[str, Any], r: _Reader) -> list[Zone]:
    doc = copy.deepcopy(doc)
    for i, f in _features(doc, r):
        r.where = _ident(f, i)
        _tidy_restriction(f, "restriction", r)
        for key in ("applicability", "zoneAuthority"):
            if key not in f:
                r.warn(key, "missing; read as an empty list")
                f[key] = []
        for p in f["applicability"] if isinstance(f["applicability"], list) else ():
            if isinstance(p, dict):
                _tidy_period(p, r, permanent=True)
        for v in f.get("geometry") or ():
            if isinstance(v, dict):
                _tidy_volume269(v, r)
    schema = _validate(ED269Schema.from_dict, doc, r)
    zones = []
    for i, (raw, f) in enumerate(zip(doc["features"], schema.features, strict=True)):
        r.where = _ident(raw, i)
        if not f.geometry:
            raise r.fail("geometry", "a zone needs at least one volume")
        volumes = tuple(_volume269(rv, r) for rv in raw["geometry"])
        conditions = f.get("restrictionConditions") or ""
        if isinstance(conditions, list):
            conditions = "; ".join(str(c) for c in conditions)
        zones.append(
            Zone(
                identifier=str(f.identifier),
                name=str(f.get("name") or f.identifier),
                restriction=f.restriction.value,
                volumes=volumes,
                applicability=_applicability(raw["applicability"], r),
                conditions="; ".join(t for t in (conditions, f.get("message") or "") if t),
                source=r.source,
            )
        )
    return zones


def _tidy_restriction(f: dict[str, Any], key: str, r: _Reader) -> None:
    value = f.get(key)
    if not isinstance(value, str):
        return  # the model names the problem
    norm = value.strip().upper()
    if norm == "REQ_AUTHORIZATION" and key == "restriction":
        r.warn(key, "REQ_AUTHORIZATION read as ED-269's REQ_AUTHORISATION")
        norm = "REQ_AUTHORISATION"
    elif norm != value:
        r.warn(key, f"{value!r} read as {norm!r}")
    f[key] = norm


def _tidy_upper(d: dict[str, Any], key: str, r: _Reader) -> None:
    value = d.get(key)
    if isinstance(value, str) and value != value.strip().upper():
        r.warn(key, f"{value!r} read as {value.strip().upper()!r}")
        d[key] = value.strip().upper()


def _tidy_volume269(v: dict[str, Any], r: _Reader) -> None:
    _tidy_upper(v, "uomDimensions", r)
    has_limit = v.get("lowerLimit") is not None or v.get("upperLimit") is not None
    if "uomDimensions" not in v:
        if has_limit:
            raise r.fail("uomDimensions", "limits without a unit (M or FT): refused as ambiguous")
        v["uomDimensions"] = "M"
    for end in ("lower", "upper"):
        key = f"{end}VerticalReference"
        _tidy_upper(v, key, r)
        if v.get(key) is None:
            if v.get(f"{end}Limit") is not None:
                raise r.fail(key, f"a {end} limit without AGL or AMSL: refused as ambiguous")
            v[key] = "AGL"
        elif v[key] == "WGS84":
            r.warn(key, "WGS84 heights read as AMSL (both need the ground elevation)")
            v[key] = "AMSL"
        limit = v.get(f"{end}Limit")
        if limit is not None and (
            isinstance(limit, bool)
            or not isinstance(limit, int | float)
            or not math.isfinite(limit)
        ):
            raise r.fail(f"{end}Limit", f"must be a number, got {limit!r}")
    hp = v.get("horizontalProjection")
    if isinstance(hp, dict) and isinstance(hp.get("type"), str):
        t = hp["type"].strip().lower()
        hp["type"] = {"circle": "Circle", "polygon": "Polygon"}.get(t, hp["type"])


def _limits(lower: Any, upper: Any, unit: str, r: _Reader) -> tuple[float, float]:
    scale = FT_M if unit.upper() == "FT" else 1.0
    lo = 0.0 if lower is None else float(lower) * scale
    hi = math.inf if upper is None else float(upper) * scale
    if hi < lo:
        raise r.fail("upperLimit", f"{upper} is below the lower limit {lower}")
    return lo, hi


def _volume269(v: dict[str, Any], r: _Reader) -> Volume:
    lo, hi = _limits(v.get("lowerLimit"), v.get("upperLimit"), v["uomDimensions"], r)
    hp = v["horizontalProjection"]
    if hp["type"] == "Circle":
        shape = _circle(hp.get("center"), hp.get("radius"), v["uomDimensions"], r)
    else:
        shape = _polygon(hp.get("coordinates"), "horizontalProjection.coordinates", r)
    return Volume(
        shape, lo, hi, _ref(v["lowerVerticalReference"]), _ref(v["upperVerticalReference"])
    )


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _ref(value: str) -> Reference:
    return "AGL" if value == "AGL" else "AMSL"


def _lonlat(p: Any, field: str, r: _Reader) -> tuple[float, float]:
    if (
        not isinstance(p, list | tuple)
        or len(p) < 2
        or not all(isinstance(c, int | float) and not isinstance(c, bool) for c in p[:2])
    ):
        raise r.fail(field, f"a position is [longitude, latitude], got {str(p)[:60]}")
    lon, lat = float(p[0]), float(p[1])
    if not (-180.0 <= lon <= 180.0 and -90.0 <= lat <= 90.0):
        raise r.fail(field, f"position {lon},{lat} is off the globe ([longitude, latitude])")
    return lon, lat


def _circle(center: Any, radius: Any, unit: str, r: _Reader) -> Polygon:
    lon, lat = _lonlat(center, "horizontalProjection.center", r)
    if not (_is_number(radius) and radius > 0):
        raise r.fail("radius", f"a circle needs a radius > 0, got {radius!r}")
    radius_m = float(radius) * (FT_M if unit.upper() == "FT" else 1.0)
    if radius_m > 500_000:
        raise r.fail("radius", f"{radius_m:.0f} m is larger than the 500 km accepted")
    # The polygon's vertices lie on a slightly larger circle, so its edges touch the circle
    # and the polygon covers all of it (geodesic: correct at any latitude).
    out = radius_m / math.cos(math.pi / CIRCLE_SEGMENTS)
    az = [360.0 * k / CIRCLE_SEGMENTS for k in range(CIRCLE_SEGMENTS)]
    lons, lats, _ = Geod(ellps="WGS84").fwd([lon] * len(az), [lat] * len(az), az, [out] * len(az))
    r.vertices += CIRCLE_SEGMENTS
    return Polygon(list(zip(lons, lats, strict=True)))


def _polygon(coords: Any, field: str, r: _Reader) -> Polygon | MultiPolygon:
    if not isinstance(coords, list) or not coords or not all(isinstance(x, list) for x in coords):
        raise r.fail(field, "a polygon is a list of rings of [longitude, latitude]")
    rings = []
    for ring in coords:
        pts = [_lonlat(p, field, r) for p in ring]
        r.vertices += len(pts)
        if r.vertices > MAX_VERTICES:
            raise r.fail(field, f"the file has more than {MAX_VERTICES} vertices")
        if len(pts) >= 2 and pts[0] != pts[-1]:
            r.warn(field, "ring not closed; closed")
            pts.append(pts[0])
        if len(set(pts)) < 3:
            raise r.fail(field, f"a ring needs at least 3 distinct positions, got {len(set(pts))}")
        rings.append(pts)
    shape = Polygon(rings[0], rings[1:])
    if not shape.is_valid:
        r.warn(field, "self-intersecting polygon repaired")
        fixed = make_valid(shape)
        parts = [
            g for g in getattr(fixed, "geoms", [fixed]) if isinstance(g, Polygon | MultiPolygon)
        ]
        shape = unary_union(parts)
        if shape.is_empty:
            raise r.fail(field, "the polygon covers no area")
    return shape


def _time_s(text: Any, field: str, r: _Reader) -> int:
    """Seconds after midnight UTC of an ED-269/ED-318 time."""
    if not isinstance(text, str):
        raise r.fail(field, f"a time is text like 08:00:00Z, got {text!r}")
    m = _TIME.match(text.strip())
    if not m:
        raise r.fail(field, f"{text!r} is not a time like 08:00:00.00Z")
    h, mi, s = int(m.group(1)), int(m.group(2)), int(m.group(3) or 0)
    zone = m.group(4)
    if h == 24 and mi == 0 and s == 0:
        r.warn(field, f"{text!r} read as the end of the day")
        h = 24
    elif not (h < 24 and mi < 60 and s < 60):
        raise r.fail(field, f"{text!r} is not a time of day")
    seconds = h * 3600 + mi * 60 + s
    if zone is not None and not _MODEL_TIME.match(text.strip()) and h != 24:
        r.warn(field, f"{text!r} is not ED-269's HH:MM:SS.ssZ; read as {h:02d}:{mi:02d}:{s:02d}")
    if zone is None:
        r.warn(field, f"{text!r} has no zone; read as UTC, as the standard says")
    elif zone != "Z":
        sign = -1 if zone[0] == "-" else 1
        digits = zone[1:].replace(":", "")
        seconds -= sign * (int(digits[:2]) * 3600 + int(digits[2:]) * 60)
        seconds %= DAY_S
    return seconds


def _tidy_period(p: dict[str, Any], r: _Reader, permanent: bool) -> None:
    """Normalise what the ED-269 model would refuse but has one meaning."""
    if permanent:
        _tidy_upper(p, "permanent", r)
        if "permanent" not in p:
            limited = any(p.get(k) for k in ("startDateTime", "endDateTime", "schedule"))
            p["permanent"] = "NO" if limited else "YES"
            r.warn("permanent", f"missing; read as {p['permanent']}")
    for d in p.get("schedule") or ():
        if not isinstance(d, dict):
            continue
        for key in ("startTime", "endTime"):
            if isinstance(d.get(key), str):
                sec = _time_s(d[key], f"schedule.{key}", r)
                d[f"_{key}_s"] = sec  # the real value (24:00 is the end of the day)
                sec = min(sec, DAY_S - 1)
                # the model's own long form: HH:MM:SS.00Z
                d[key] = f"{sec // 3600:02d}:{sec // 60 % 60:02d}:{sec % 60:02d}.00Z"
        if isinstance(d.get("day"), list):
            d["day"] = [x.strip().upper() if isinstance(x, str) else x for x in d["day"]]


def _datetime(text: Any, field: str, r: _Reader) -> datetime | None:
    if text is None:
        return None
    if not isinstance(text, str):
        raise r.fail(field, f"a date-time is ISO 8601 text, got {text!r}")
    try:
        t = datetime.fromisoformat(text.strip().replace("z", "Z"))
    except ValueError:
        raise r.fail(field, f"{text!r} is not an ISO 8601 date-time") from None
    if t.tzinfo is None:
        raise r.fail(field, f"{text!r} has no time zone: refused as ambiguous (add Z for UTC)")
    return t.astimezone(UTC)


def _days(d: dict[str, Any], r: _Reader) -> frozenset[int]:
    days = d.get("day") or ["ANY"]
    out: set[int] = set()
    for x in days:
        if x == "ANY":
            out.update(range(7))
        elif x in DAYS:
            out.add(DAYS.index(x))
        else:
            raise r.fail("schedule.day", f"{x!r}; accepted: {', '.join(DAYS)}, ANY")
    return frozenset(out)


def _applicability(periods: list[dict[str, Any]], r: _Reader) -> tuple[Period, ...]:
    if not periods:
        r.warn("applicability", "none given; the zone is taken as always active")
        return (Period(),)
    out = []
    for p in periods:
        if p.get("permanent") == "YES":
            out.append(Period())
            continue
        start = _datetime(p.get("startDateTime"), "startDateTime", r)
        end = _datetime(p.get("endDateTime"), "endDateTime", r)
        if start is not None and end is not None and end < start:
            raise r.fail("endDateTime", f"{end.isoformat()} is before the start")
        schedule = []
        for d in p.get("schedule") or ():
            if "_startTime_s" in d and "_endTime_s" in d:
                schedule.append(DailyPeriod(_days(d, r), d["_startTime_s"], d["_endTime_s"]))
            else:
                r.warn("schedule", "times given by daylight events only; the whole day is taken")
                schedule.append(DailyPeriod(_days(d, r)))
        out.append(Period(start, end, tuple(schedule)))
    return tuple(out)


# ----------------------------------------------------------------------------------- ED-318


def _ed318(doc: dict[str, Any], r: _Reader) -> list[Zone]:
    doc = copy.deepcopy(doc)
    doc.setdefault("type", "FeatureCollection")
    if "metadata" not in doc:
        r.where = "(file)"
        r.warn("metadata", "missing; read as empty")
        doc["metadata"] = {}
    for i, f in _features(doc, r):
        props = f.get("properties")
        if not isinstance(props, dict):
            raise r.fail("properties", "every feature needs its zone's properties")
        r.where = _ident(props, i)
        _tidy_restriction(props, "type", r)
        if props.get("type") == "USPACE":
            r.warn("type", "USPACE read as REQ_AUTHORISATION (needs U-space services)")
        if "variant" not in props:
            r.warn("variant", "missing; read as COMMON")
            props["variant"] = "COMMON"
        if "zoneAuthority" not in props:
            r.warn("zoneAuthority", "missing; read as an empty list")
            props["zoneAuthority"] = []
        for p in props.get("limitedApplicability") or ():
            if isinstance(p, dict):
                _tidy_period(p, r, permanent=False)
        for g in _geometries(f.get("geometry"), r):
            layer = g.get("layer")
            if isinstance(layer, dict):
                _tidy_upper(layer, "upperReference", r)
                _tidy_upper(layer, "lowerReference", r)
                if isinstance(layer.get("uom"), str):
                    layer["uom"] = layer["uom"].strip().lower()
    # implicitdict reads the model's geometry union as Optional[Point] (only Points pass), so
    # each geometry is checked against its own model class, the rest of the file as a whole.
    geometries = [f.pop("geometry", None) for f in doc["features"]]
    schema = _validate(ED318Schema.from_dict, doc, r)
    for i, (f, g) in enumerate(zip(doc["features"], geometries, strict=True)):
        f["geometry"] = g
        r.where = _ident(f["properties"], i)
        for part in _geometries(g, r):
            model = _GEOMETRY_MODELS.get(str(part.get("type")))
            if model is not None:
                try:
                    ImplicitDict.parse(part, model)
                except Exception as exc:  # the models raise ValueError, KeyError...
                    raise r.fail("geometry", str(exc)[:300]) from None
    zones = []
    for i, (raw, f) in enumerate(zip(doc["features"], schema.features, strict=True)):
        props = raw["properties"]
        r.where = _ident(props, i)
        p = f.properties
        kind = p.type.value
        restriction: Restriction = (
            "REQ_AUTHORISATION" if kind in ("REQ_AUTHORIZATION", "USPACE") else kind
        )
        assert restriction in RESTRICTIONS
        volumes = tuple(_volume318(g, r) for g in _geometries(raw.get("geometry"), r))
        if not volumes:
            raise r.fail("geometry", "a zone needs at least one Polygon, MultiPolygon or circle")
        zones.append(
            Zone(
                identifier=str(p.identifier),
                name=_text(p.get("name")) or str(p.identifier),
                restriction=restriction,
                volumes=volumes,
                applicability=_applicability(props.get("limitedApplicability") or [], r)
                if props.get("limitedApplicability")
                else (Period(),),
                conditions="; ".join(
                    t for t in (p.get("restrictionConditions") or "", _text(p.get("message"))) if t
                ),
                source=r.source,
            )
        )
    return zones


def _text(items: Any) -> str:
    """The English text of an ED-318 text list, else the first."""
    if not items:
        return ""
    texts = [(i.get("lang"), i.get("text")) for i in items if isinstance(i, dict) and i.get("text")]
    for lang, text in texts:
        if str(lang).lower().startswith("en"):
            return str(text)
    return str(texts[0][1]) if texts else ""


def _geometries(g: Any, r: _Reader) -> list[dict[str, Any]]:
    if g is None:
        raise r.fail("geometry", "missing")
    if not isinstance(g, dict):
        raise r.fail("geometry", "a GeoJSON geometry object")
    if g.get("type") == "GeometryCollection":
        subs = g.get("geometries")
        if not isinstance(subs, list) or not all(isinstance(s, dict) for s in subs):
            raise r.fail("geometry.geometries", "a list of GeoJSON geometries")
        return [s for s in subs]
    return [g]


def _volume318(g: dict[str, Any], r: _Reader) -> Volume:
    layer = g.get("layer")
    if layer is None:
        r.warn("geometry.layer", "missing; the volume is taken from the ground up, unlimited")
        lo, hi, lref, uref = 0.0, math.inf, "AGL", "AGL"
    else:
        for key in ("upper", "lower"):
            v = layer.get(key)
            if v is not None and not _is_number(v):
                raise r.fail(f"geometry.layer.{key}", f"must be a number, got {v!r}")
        lo, hi = _limits(layer.get("lower"), layer.get("upper"), str(layer.get("uom", "m")), r)
        lref, uref = str(layer.get("lowerReference")), str(layer.get("upperReference"))
        for key, ref in (("lowerReference", lref), ("upperReference", uref)):
            if ref == "WGS84":
                r.warn(f"geometry.layer.{key}", "WGS84 heights read as AMSL")
    kind = g.get("type")
    if kind == "Polygon":
        shape: Polygon | MultiPolygon = _polygon(g.get("coordinates"), "geometry.coordinates", r)
    elif kind == "MultiPolygon":
        coords = g.get("coordinates")
        if not isinstance(coords, list) or not coords:
            raise r.fail("geometry.coordinates", "a MultiPolygon is a list of polygons")
        shape = unary_union([_polygon(c, "geometry.coordinates", r) for c in coords])
    elif kind == "Point" and isinstance(g.get("extent"), dict):
        radius = g["extent"].get("radius")
        uom = str(layer.get("uom", "m")) if isinstance(layer, dict) else "m"
        shape = _circle(g.get("coordinates"), radius, uom, r)
    else:
        raise r.fail(
            "geometry.type",
            f"{kind!r}; accepted: Polygon, MultiPolygon, Point with a Circle extent, "
            "GeometryCollection of those",
        )
    return Volume(shape, lo, hi, _ref(lref), _ref(uref))
