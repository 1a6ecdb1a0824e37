"""A tiny hand-made OSM dataset, written as .osm XML and as Overpass JSON in both styles."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from saferoute.geo import LatLon

# The tiny dataset lives in a 300 m x 300 m square; positions are metres east/north of its SW
# corner. Each way: (tags, points); a relation: (tags, [(role, points), ...]).
LAT0, LON0 = 60.0, 25.0
M_PER_DEG_LAT = 111_412.0
M_PER_DEG_LON = M_PER_DEG_LAT * math.cos(math.radians(LAT0))

Pts = list[tuple[float, float]]


def _square(x0: float, y0: float, x1: float, y1: float) -> Pts:
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]


TINY_WAYS: list[tuple[dict[str, str], Pts]] = [
    ({"highway": "residential"}, [(10, 100), (150, 100), (290, 100)]),
    ({"highway": "primary", "tunnel": "yes", "layer": "-1"}, [(150, 20), (150, 80)]),
    ({"natural": "water"}, _square(200, 200, 260, 260)),
    ({"highway": "footway", "tunnel": "building_passage"}, [(50, 190), (50, 215)]),
    ({"building": "no", "landuse": "grass"}, _square(200, 20, 240, 60)),
    ({"building": "yes", "location": "underground"}, _square(250, 20, 290, 60)),
    ({"highway": "pedestrian", "area": "yes"}, _square(20, 20, 100, 80)),
    ({"building": "kiosk"}, _square(50, 40, 60, 50)),
    ({"highway": "service", "width": "12"}, [(120, 150), (180, 150)]),
    ({"railway": "tram"}, [(10, 280), (290, 280)]),
]
TINY_RELATIONS: list[tuple[dict[str, str], list[tuple[str, Pts]]]] = [
    (
        {"type": "multipolygon", "building": "yes"},
        [
            ("outer", [(20, 200), (80, 200), (80, 260)]),
            ("outer", [(80, 260), (20, 260), (20, 200)]),
            ("inner", _square(40, 220, 60, 240)),
        ],
    )
]
TINY_CORNERS: Pts = [(0, 0), (300, 300)]


def tiny_at(x_m: float, y_m: float) -> LatLon:
    """The position ``x_m`` east and ``y_m`` north of the tiny dataset's SW corner."""
    return LatLon(round(LAT0 + y_m / M_PER_DEG_LAT, 7), round(LON0 + x_m / M_PER_DEG_LON, 7))


@dataclass(frozen=True)
class TinyOsm:
    xml: Path
    json_geom: Path
    json_plain: Path


def write_tiny(folder: Path) -> TinyOsm:
    node_ids: dict[tuple[float, float], int] = {}

    def nid(p: tuple[float, float]) -> int:
        return node_ids.setdefault(p, len(node_ids) + 1)

    for p in TINY_CORNERS:
        nid(p)
    ways = [(i + 1, tags, [nid(p) for p in pts]) for i, (tags, pts) in enumerate(TINY_WAYS)]
    members: list[tuple[int, str, list[int]]] = []  # relation way members: id, role, nodes
    for _, parts in TINY_RELATIONS:
        for role, pts in parts:
            members.append((100 + len(members), role, [nid(p) for p in pts]))
    coords = {i: tiny_at(*p) for p, i in node_ids.items()}

    def geom(ids: list[int]) -> list[dict[str, float]]:
        return [{"lat": coords[i].lat, "lon": coords[i].lon} for i in ids]

    def tag_xml(tags: dict[str, str]) -> str:
        return "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())

    sw, ne = tiny_at(*TINY_CORNERS[0]), tiny_at(*TINY_CORNERS[1])
    xml = [
        '<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6" generator="tests">',
        f'<bounds minlat="{sw.lat}" minlon="{sw.lon}" maxlat="{ne.lat}" maxlon="{ne.lon}"/>',
    ]
    xml += [f'<node id="{i}" version="1" lat="{c.lat}" lon="{c.lon}"/>' for i, c in coords.items()]
    for wid, tags, nds in ways + [(m, {}, nds) for m, _, nds in members]:
        refs = "".join(f'<nd ref="{n}"/>' for n in nds)
        xml.append(f'<way id="{wid}" version="1">{refs}{tag_xml(tags)}</way>')
    for rid, (tags, _) in enumerate(TINY_RELATIONS, start=1):
        refs = "".join(f'<member type="way" ref="{m}" role="{r}"/>' for m, r, _ in members)
        xml.append(f'<relation id="{rid}" version="1">{refs}{tag_xml(tags)}</relation>')
    xml.append("</osm>\n")

    nodes = [{"type": "node", "id": i, "lat": c.lat, "lon": c.lon} for i, c in coords.items()]
    corners = [n for n in nodes if n["id"] <= len(TINY_CORNERS)]
    plain_ways = [{"type": "way", "id": w, "nodes": n, "tags": t} for w, t, n in ways]
    plain_ways += [{"type": "way", "id": m, "nodes": n} for m, _, n in members]
    geom_ways = [
        {"type": "way", "id": w, "nodes": n, "geometry": geom(n), "tags": t} for w, t, n in ways
    ]

    def relations(with_geometry: bool) -> list[dict[str, object]]:
        out = []
        for rid, (tags, _) in enumerate(TINY_RELATIONS, start=1):
            mem = [
                {
                    "type": "way",
                    "ref": m,
                    "role": r,
                    **({"geometry": geom(n)} if with_geometry else {}),
                }
                for m, r, n in members
            ]
            out.append({"type": "relation", "id": rid, "members": mem, "tags": tags})
        return out

    paths = TinyOsm(folder / "tiny.osm", folder / "tiny-geom.json", folder / "tiny-plain.json")
    paths.xml.write_text("\n".join(xml), encoding="utf-8")
    doc_geom = {"version": 0.6, "elements": corners + geom_ways + relations(True)}
    doc_plain = {"version": 0.6, "elements": nodes + plain_ways + relations(False)}
    paths.json_geom.write_text(json.dumps(doc_geom), encoding="utf-8")
    paths.json_plain.write_text(json.dumps(doc_plain), encoding="utf-8")
    return paths
