"""Reading OSM extracts: formats, extents, area assembly, bbox filtering and clear errors."""

from __future__ import annotations

import gzip
import json
from collections import Counter
from pathlib import Path

import pytest
import shapely

from saferoute import osm
from saferoute.errors import DataError, InputError
from saferoute.geo import BBox
from tinyosm import TinyOsm, tiny_at


@pytest.fixture(scope="module")
def helsinki_features(helsinki_pbf: Path) -> list[osm.Feature]:
    return osm.read_features(helsinki_pbf)


def _signature(
    features: list[osm.Feature],
) -> list[tuple[str, str, str, tuple[tuple[str, str], ...]]]:
    """Features as comparable tuples, independent of order and ring start points."""
    return sorted(
        (f.kind, f.osm_id, f.geometry.normalize().wkt, tuple(sorted(f.tags.items())))
        for f in features
    )


def test_formats_are_detected_by_content(
    tiny_osm: TinyOsm, helsinki_pbf: Path, tmp_path: Path
) -> None:
    assert osm.detect_format(helsinki_pbf) == "pbf"
    assert osm.detect_format(tiny_osm.xml) == "xml"
    assert osm.detect_format(tiny_osm.json_geom) == "overpass"
    # A misleading extension does not matter.
    renamed = tmp_path / "really-xml.pbf"
    renamed.write_bytes(tiny_osm.xml.read_bytes())
    assert osm.detect_format(renamed) == "xml"


def test_pbf_extent_is_the_header_box(helsinki_pbf: Path) -> None:
    ext = osm.data_extent(helsinki_pbf)
    assert ext == BBox(60.1641550, 24.9351762, 60.1791130, 24.9534145)


def test_xml_without_bounds_uses_node_bounds(tiny_osm: TinyOsm, tmp_path: Path) -> None:
    text = tiny_osm.xml.read_text(encoding="utf-8")
    no_bounds = tmp_path / "no-bounds.osm"
    no_bounds.write_text(
        "\n".join(x for x in text.splitlines() if "<bounds" not in x), encoding="utf-8"
    )
    sw, ne = tiny_at(0, 0), tiny_at(300, 300)
    expected = BBox(sw.lat, sw.lon, ne.lat, ne.lon)
    assert osm.data_extent(no_bounds) == expected
    assert osm.data_extent(tiny_osm.json_plain) == expected
    assert osm.data_extent(tiny_osm.json_geom) == expected


def test_overpass_json_gives_the_same_features_as_xml(tiny_osm: TinyOsm) -> None:
    xml = _signature(osm.read_features(tiny_osm.xml))
    assert xml == _signature(osm.read_features(tiny_osm.json_geom))
    assert xml == _signature(osm.read_features(tiny_osm.json_plain))


def test_gzipped_xml_and_json_read_the_same(tiny_osm: TinyOsm, tmp_path: Path) -> None:
    for src, name in ((tiny_osm.xml, "tiny.osm.gz"), (tiny_osm.json_plain, "tiny.json.gz")):
        packed = tmp_path / name
        packed.write_bytes(gzip.compress(src.read_bytes()))
        assert _signature(osm.read_features(packed)) == _signature(osm.read_features(src))


def test_multipolygon_building_keeps_its_courtyard(tiny_osm: TinyOsm) -> None:
    for path in (tiny_osm.xml, tiny_osm.json_geom, tiny_osm.json_plain):
        (building,) = [f for f in osm.read_features(path) if f.osm_id == "relation/1"]
        assert building.kind == "area"
        assert building.tags == {"building": "yes"}  # the relation's type tag is dropped
        (poly,) = building.geometry.geoms
        assert len(poly.interiors) == 1
        courtyard = tiny_at(50, 230)
        assert not building.geometry.contains(shapely.Point(courtyard.lon, courtyard.lat))


def test_closed_way_is_line_and_area_open_way_only_line(tiny_osm: TinyOsm) -> None:
    kinds = Counter((f.osm_id, f.kind) for f in osm.read_features(tiny_osm.xml))
    assert kinds[("way/3", "line")] == kinds[("way/3", "area")] == 1  # the pond
    assert kinds[("way/1", "line")] == 1 and kinds[("way/1", "area")] == 0  # a road


def test_overpass_plain_way_with_missing_node_keeps_known_runs(tmp_path: Path) -> None:
    doc = {
        "elements": [
            {"type": "node", "id": 1, "lat": 60.0, "lon": 25.0},
            {"type": "node", "id": 2, "lat": 60.0, "lon": 25.001},
            {"type": "node", "id": 4, "lat": 60.001, "lon": 25.002},
            {"type": "node", "id": 5, "lat": 60.001, "lon": 25.003},
            {"type": "way", "id": 9, "nodes": [1, 2, 3, 4, 5], "tags": {"highway": "path"}},
        ]
    }
    path = tmp_path / "cut.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    (way,) = osm.read_features(path)
    assert way.geometry.geom_type == "MultiLineString"
    assert [len(g.coords) for g in way.geometry.geoms] == [2, 2]


def test_helsinki_holds_the_buildings_and_roads_of_the_centre(
    helsinki_features: list[osm.Feature],
) -> None:
    features = helsinki_features
    highways = [f for f in features if f.kind == "line" and "highway" in f.tags]
    buildings = [f for f in features if f.kind == "area" and f.tags.get("building", "no") != "no"]
    assert 2500 <= len(highways) <= 2800  # the extract's description: about 2 650 highway ways
    assert 400 <= len(buildings) <= 600  # the extract's description: about 500 buildings
    names = {f.tags.get("name") for f in buildings}
    assert {"Helsingin päärautatieasema", "Stockmann"} <= names
    primary = {f.tags.get("name") for f in highways if f.tags["highway"] == "primary"}
    assert "Mannerheimintie" in primary


def test_keys_keep_only_features_with_those_tags(helsinki_pbf: Path) -> None:
    features = osm.read_features(helsinki_pbf, keys=["building"])
    assert features and all("building" in f.tags for f in features)


def test_bbox_keeps_nearby_features_and_clips_long_ones(
    helsinki_pbf: Path, helsinki_features: list[osm.Feature]
) -> None:
    bbox = BBox(60.1690, 24.9400, 60.1710, 24.9440)  # around the station square
    everything = helsinki_features
    near = osm.read_features(helsinki_pbf, bbox)
    assert 0 < len(near) < len(everything) / 3
    grown = bbox.padded(osm.MARGIN_M)
    west, south, east, north = shapely.total_bounds([f.geometry for f in near])
    assert grown.west <= west and east <= grown.east
    assert grown.south <= south and north <= grown.north
    # Nothing touching the box is lost.
    box = shapely.box(bbox.west, bbox.south, bbox.east, bbox.north)
    touching = {f.osm_id + f.kind for f in everything if f.geometry.intersects(box)}
    assert touching <= {f.osm_id + f.kind for f in near}


def test_karhula_cut_ways_keep_their_known_parts(karhula_pbf: Path) -> None:
    extract = osm.read_extract(karhula_pbf)
    assert extract.extent == BBox(60.52, 26.9299999, 60.5399999, 26.9699999)
    buildings = [f for f in extract.features if f.kind == "area" and "building" in f.tags]
    assert 2100 <= len(buildings) <= 2250  # about 2 219 (a few cut at the edge)
    assert any(f.tags.get("highway") == "motorway" for f in extract.features)
    assert all(shapely.is_valid(f.geometry) or f.kind == "line" for f in extract.features)


def test_bbox_outside_the_extract_is_refused(helsinki_pbf: Path, tiny_osm: TinyOsm) -> None:
    far = BBox(60.20, 24.90, 60.21, 24.92)
    for path in (helsinki_pbf, tiny_osm.json_geom):
        with pytest.raises(InputError, match="is outside the extract .* which covers"):
            osm.read_extract(path, far)


@pytest.mark.parametrize(
    ("name", "content"),
    [
        ("garbage.osm.pbf", bytes(range(256)) * 20),
        ("empty.pbf", b""),
        ("broken.json", b'{"elements": [1, 2'),
        ("other.json", b'{"type": "FeatureCollection", "features": []}'),
        ("broken.osm", b'<?xml version="1.0"?><osm><node id="1"'),
    ],
)
def test_unreadable_files_raise_data_error(tmp_path: Path, name: str, content: bytes) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(DataError, match=name) as err:
        osm.read_extract(path)
    assert "accepted" in str(err.value)


def test_truncated_pbf_raises_data_error(helsinki_pbf: Path, tmp_path: Path) -> None:
    path = tmp_path / "cut.osm.pbf"
    data = helsinki_pbf.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match="cut.osm.pbf"):
        osm.read_extract(path)


def test_missing_file_raises_data_error(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="nope.osm.pbf.*No such file"):
        osm.data_extent(tmp_path / "nope.osm.pbf")
