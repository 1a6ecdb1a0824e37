"""Building class maps from OSM: the rules, the pixels a user would check, limits and errors."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
import scipy.ndimage
import shapely

from saferoute import mapbuild, osm
from saferoute.classes import DANGER, NEUTRAL, NODATA, SAFE, Weights
from saferoute.errors import InputError
from saferoute.geo import BBox, Grid, LatLon
from saferoute.mapfile import ClassMap
from tinyosm import TinyOsm, tiny_at


@pytest.fixture(scope="module")
def helsinki_extract(helsinki_pbf: Path) -> osm.Extract:
    return osm.read_extract(helsinki_pbf, keys=mapbuild.CLASS_KEYS)


@pytest.fixture(scope="module")
def helsinki_map(helsinki_pbf: Path) -> ClassMap:
    return mapbuild.build_from_file(helsinki_pbf, gsd_m=0.5)


def _class_at(cmap: ClassMap, p: LatLon) -> int:
    r, c = cmap.grid.pixel_of(p)
    return int(cmap.classes[r, c])


def _classes_at(cmap: ClassMap, lonlat: npt.NDArray[np.float64]) -> npt.NDArray[np.uint8]:
    col, row = cmap.grid.to_pixel(lonlat[:, 1], lonlat[:, 0])
    r, c = np.round(row).astype(int), np.round(col).astype(int)
    ok = (r >= 0) & (r < cmap.grid.height) & (c >= 0) & (c < cmap.grid.width)
    return cmap.classes[r[ok], c[ok]]


def _centreline_points(
    features: list[osm.Feature], step_deg: float = 2e-5
) -> npt.NDArray[np.float64]:
    """Points every ~1-2 m along the features' lines, as ``(lon, lat)`` rows."""
    lines = shapely.get_parts([f.geometry for f in features])
    pts = [
        shapely.get_coordinates(
            shapely.line_interpolate_point(ln, np.arange(0, ln.length, step_deg))
        )
        for ln in lines
    ]
    return np.concatenate(pts) if pts else np.empty((0, 2))


def _width_m(f: osm.Feature) -> float:
    rule = mapbuild.classify(f)
    return rule.width_m or 0.0 if rule else 0.0


def _painted(extract: osm.Extract, layers: set[str]) -> list[osm.Feature]:
    rules = [(f, mapbuild.classify(f)) for f in extract.features]
    return [f for f, r in rules if r is not None and r.layer in layers]


# ---------------------------------------------------------------------------- the tiny dataset

TINY_EXPECTED = [
    ((30, 230), SAFE, "multipolygon building"),
    ((50, 230), NEUTRAL, "its courtyard (inner ring)"),
    ((150, 100), DANGER, "residential road centreline"),
    ((150, 103), DANGER, "3 m off a 8 m wide road"),
    ((150, 106), NEUTRAL, "6 m off a 8 m wide road"),
    ((150, 50), NEUTRAL, "road in a tunnel"),
    ((230, 230), SAFE, "pond"),
    ((50, 205), DANGER, "footway through a building passage"),
    ((53, 205), SAFE, "building beside the passage"),
    ((220, 40), NEUTRAL, "building=no"),
    ((270, 40), NEUTRAL, "underground building"),
    ((30, 30), DANGER, "pedestrian area"),
    ((55, 45), SAFE, "kiosk on the pedestrian area"),
    ((150, 155), DANGER, "5 m off a road tagged width=12"),
    ((150, 157), NEUTRAL, "7 m off a road tagged width=12"),
    ((150, 280), DANGER, "tram line"),
    ((150, 283), NEUTRAL, "3 m off a tram line"),
]


@pytest.mark.parametrize("gsd_m", [0.5, 0.25])
def test_tiny_dataset_pixels(tiny_osm: TinyOsm, gsd_m: float) -> None:
    cmap = mapbuild.build_from_file(tiny_osm.xml, gsd_m=gsd_m)
    got = {what: _class_at(cmap, tiny_at(*xy)) for xy, _, what in TINY_EXPECTED}
    assert got == {what: code for _, code, what in TINY_EXPECTED}


def test_overpass_json_gives_the_identical_raster(tiny_osm: TinyOsm) -> None:
    ref = mapbuild.build_from_file(tiny_osm.xml)
    for path in (tiny_osm.json_geom, tiny_osm.json_plain):
        cmap = mapbuild.build_from_file(path)
        assert cmap.grid == ref.grid
        assert np.array_equal(cmap.classes, ref.classes)


def test_meta_records_provenance(tiny_osm: TinyOsm) -> None:
    cmap = mapbuild.build_from_file(tiny_osm.xml, gsd_m=1.0)
    meta = cmap.meta
    assert meta["source"] == "tiny.osm"
    assert meta["source_format"] == "xml"
    assert meta["source_sha256"] == hashlib.sha256(tiny_osm.xml.read_bytes()).hexdigest()
    assert meta["gsd_m"] == 1.0
    assert meta["class_rules_version"] == mapbuild.CLASS_RULES_VERSION
    assert meta["features"] == {
        "building": 2,
        "danger_area": 1,
        "rail": 1,
        "road": 3,
        "underground": 2,
        "water": 1,
    }
    assert meta["features_by_class"] == {"danger": 5, "not painted": 2, "safe": 3}
    assert sum(meta["class_shares"].values()) == pytest.approx(1.0, abs=1e-5)


def test_progress_reports_every_stage_in_order(tiny_osm: TinyOsm) -> None:
    seen: list[tuple[float, str]] = []
    mapbuild.build_from_file(tiny_osm.xml, progress=lambda f, s: seen.append((f, s)))
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions) and fractions[0] == 0.0 and fractions[-1] == 1.0
    stages = {s for _, s in seen}
    assert {
        "read",
        "project",
        "rasterize buildings",
        "rasterize water",
        "rasterize roads",
    } <= stages


def test_weights_are_kept(tiny_osm: TinyOsm) -> None:
    cmap = mapbuild.build_from_file(tiny_osm.xml, weights=Weights(safe=1, neutral=10, danger=500))
    assert cmap.weights.danger == 500
    assert cmap.weight_array()[cmap.grid.pixel_of(tiny_at(150, 100))] == 500


# ---------------------------------------------------------------------------- rules


@pytest.mark.parametrize(
    ("kind", "tags", "layer"),
    [
        ("area", {"building": "yes"}, "building"),
        ("area", {"building:part": "yes"}, "building"),
        ("area", {"building": "no"}, None),
        ("area", {"building": "yes", "layer": "-1"}, "underground"),
        ("area", {"natural": "water"}, "water"),
        ("area", {"waterway": "riverbank"}, "water"),
        ("area", {"landuse": "reservoir"}, "water"),
        ("area", {"natural": "wetland"}, None),
        ("area", {"leisure": "park"}, None),
        ("area", {"place": "square"}, "danger_area"),
        ("area", {"area:highway": "primary"}, "danger_area"),
        ("area", {"railway": "platform"}, "danger_area"),
        ("area", {"amenity": "parking"}, "danger_area"),
        ("area", {"amenity": "parking", "parking": "underground"}, None),
        ("area", {"highway": "footway"}, None),  # a closed footway loop is a line
        ("line", {"highway": "footway"}, "road"),
        ("line", {"highway": "primary", "tunnel": "yes"}, "underground"),
        ("line", {"highway": "primary", "tunnel": "culvert"}, "underground"),
        ("line", {"highway": "footway", "layer": "-1"}, "underground"),
        ("line", {"highway": "footway", "level": "-2;-1"}, "underground"),
        ("line", {"highway": "footway", "tunnel": "building_passage"}, "road"),
        ("line", {"highway": "footway", "covered": "yes"}, "road"),
        ("line", {"highway": "footway", "bridge": "yes", "layer": "1"}, "road"),
        ("line", {"highway": "corridor"}, "indoor"),
        ("line", {"highway": "footway", "indoor": "yes"}, "indoor"),
        ("line", {"highway": "proposed"}, None),
        ("line", {"highway": "pedestrian", "area": "yes"}, None),  # its area paints it
        ("line", {"railway": "tram"}, "rail"),
        ("line", {"railway": "rail"}, None),
        ("line", {"railway": "platform"}, "platform"),
    ],
)
def test_classify(kind: osm.Kind, tags: dict[str, str], layer: str | None) -> None:
    geom = shapely.LineString([(0, 0), (1, 0)])
    rule = mapbuild.classify(osm.Feature(kind, tags, geom, "way/1"))
    assert (rule.layer if rule else None) == layer


def test_pedestrian_multipolygon_is_an_area_without_area_yes() -> None:
    square = shapely.MultiPolygon([shapely.box(0, 0, 1, 1)])
    rel = osm.Feature("area", {"highway": "pedestrian"}, square, "relation/7")
    way = osm.Feature("area", {"highway": "pedestrian"}, square, "way/7")
    assert mapbuild.classify(rel) == mapbuild.Rule("danger_area", DANGER)
    assert mapbuild.classify(way) is None


@pytest.mark.parametrize(
    ("tags", "width_m"),
    [
        ({"highway": "primary"}, 16.0),
        ({"highway": "footway"}, 3.0),
        ({"highway": "no_such_value"}, mapbuild.DEFAULT_ROAD_WIDTH_M),
        ({"highway": "primary", "width": "7.5"}, 7.5),
        ({"highway": "primary", "width": "7,5 m"}, 7.5),
        ({"highway": "primary", "width": "10'"}, 3.048),
        ({"highway": "primary", "width": "wide"}, 16.0),
        ({"highway": "primary", "width": "0"}, 16.0),
        ({"highway": "residential", "lanes": "2"}, 2 * 3.3 + 3.0),
        ({"highway": "residential", "lanes": "2", "width": "5"}, 5.0),
        ({"highway": "construction", "construction": "secondary"}, 13.0),
    ],
)
def test_road_width(tags: dict[str, str], width_m: float) -> None:
    assert mapbuild.road_width_m(tags) == pytest.approx(width_m)


def test_line_width_on_the_raster_matches_the_table() -> None:
    # A 16 m primary road across a 100 m square at 0.25 m/px: 64 px wide, not 63 or 65.
    bbox = BBox(60.0, 25.0, 60.0009, 25.0018)
    mid = (bbox.south + bbox.north) / 2
    road = shapely.LineString([(24.99, mid), (25.01, mid)])
    cmap = mapbuild.build_class_map(
        [osm.Feature("line", {"highway": "primary"}, road, "way/1")], bbox, 0.25
    )
    widths = (cmap.classes == DANGER).sum(axis=0)
    assert np.all(np.abs(widths - 64) <= 1)
    assert np.median(widths) == 64


@pytest.mark.parametrize("width", ["0.3", "1"])
def test_thin_diagonal_path_cannot_be_crossed_diagonally(width: str) -> None:
    bbox = BBox(60.0, 25.0, 60.0009, 25.0018)  # about 100 m x 100 m
    path = shapely.LineString([(24.9999, 59.99995), (25.0019, 60.00095)])  # corner to corner
    feature = osm.Feature("line", {"highway": "path", "width": width}, path, "way/1")
    cmap = mapbuild.build_class_map([feature], bbox, 0.5)
    free = cmap.classes != DANGER
    _, sides = scipy.ndimage.label(free, structure=np.ones((3, 3)))  # 8-connected moves
    assert sides == 2


# ---------------------------------------------------------------------------- real Helsinki


def test_helsinki_class_shares(helsinki_map: ClassMap) -> None:
    shares = helsinki_map.meta["class_shares"]
    assert helsinki_map.grid.shape == (3334, 2026)  # 1.0 x 1.65 km at 0.5 m/px
    # buildings are said to cover about 32 %; the union of building polygons is 29.8 % and
    # roads over buildings take a little of it back.
    assert 0.26 <= shares["safe"] <= 0.33
    assert 0.25 <= shares["danger"] <= 0.35
    assert shares["nodata"] < 0.002  # only the sliver between extract box and pixel grid


def test_building_pixels_match_building_area(helsinki_extract: osm.Extract) -> None:
    """The raster's building share equals the polygons' exact share (pixel-centre rule)."""
    extent = helsinki_extract.extent
    buildings = _painted(helsinki_extract, {"building"})
    cmap = mapbuild.build_class_map(buildings, extent, 0.5, extent=extent)
    grid = Grid.for_bbox(extent, 0.5)
    to_xy = grid._to_crs
    box = shapely.box(extent.west, extent.south, extent.east, extent.north)
    union = shapely.union_all([f.geometry for f in buildings]).intersection(box)
    area = shapely.transform(union, lambda c: np.column_stack(to_xy.transform(c[:, 0], c[:, 1])))
    extent_m2 = shapely.transform(
        box, lambda c: np.column_stack(to_xy.transform(c[:, 0], c[:, 1]))
    ).area
    exact = area.area / extent_m2
    raster = np.count_nonzero(cmap.classes == SAFE) / np.count_nonzero(cmap.classes != NODATA)
    assert exact == pytest.approx(0.2976, abs=0.001)
    assert raster == pytest.approx(exact, abs=0.002)


@pytest.mark.parametrize(
    ("name", "lat", "lon"),
    [
        ("Helsinki Central Station", 60.17162, 24.94059),
        ("Stockmann", 60.16830, 24.94208),
        ("Oodi library", 60.17394, 24.93804),
        ("Postitalo", 60.17155, 24.93801),
    ],
)
def test_helsinki_landmark_buildings_are_safe(
    helsinki_map: ClassMap, name: str, lat: float, lon: float
) -> None:
    assert _class_at(helsinki_map, LatLon(lat, lon)) == SAFE, name


def test_mannerheimintie_is_danger(helsinki_map: ClassMap, helsinki_extract: osm.Extract) -> None:
    ways = [
        f
        for f in _painted(helsinki_extract, {"road"})
        if f.tags.get("name") == "Mannerheimintie" and f.tags["highway"] == "primary"
    ]
    assert len(ways) >= 20
    classes = _classes_at(helsinki_map, _centreline_points(ways))
    assert classes.size > 500 and np.all(classes == DANGER)


def test_every_painted_centreline_is_danger_even_over_buildings(
    helsinki_map: ClassMap, helsinki_extract: osm.Extract
) -> None:
    lines = _painted(helsinki_extract, {"road", "rail", "platform"})
    # 1-px lines (a sidewalk tagged est_width=0.5) are drawn 4-connected, so a point on them
    # may round to the pixel beside; the thin-line test below covers those.
    lines = [f for f in lines if _width_m(f) >= 1.0]
    pts = _centreline_points(lines)
    classes = _classes_at(helsinki_map, pts)
    inside = classes != NODATA
    assert np.all(classes[inside] == DANGER)
    # Roads win over buildings: plenty of those points lie on buildings (passages, bridges).
    buildings = shapely.union_all([f.geometry for f in _painted(helsinki_extract, {"building"})])
    on_buildings = shapely.contains_xy(buildings, pts[:, 0], pts[:, 1])
    assert on_buildings.sum() > 100


def test_underground_ways_are_not_danger(
    helsinki_map: ClassMap, helsinki_extract: osm.Extract
) -> None:
    hidden = [f for f in _painted(helsinki_extract, {"underground", "indoor"}) if f.kind == "line"]
    pts = _centreline_points(hidden)
    # Keep points at least 15 m away from anything painted danger.
    danger = [
        f.geometry for f in _painted(helsinki_extract, {"road", "rail", "platform", "danger_area"})
    ]
    near = shapely.union_all(shapely.buffer(danger, 15 / 55_000))  # ~15 m in lon, more in lat
    far = pts[~shapely.contains_xy(near, pts[:, 0], pts[:, 1])]
    classes = _classes_at(helsinki_map, far)
    assert classes.size > 100
    assert not np.any(classes == DANGER)


@pytest.mark.slow
def test_helsinki_at_quarter_metre(helsinki_pbf: Path, helsinki_map: ClassMap) -> None:
    fine = mapbuild.build_from_file(helsinki_pbf, gsd_m=0.25)
    assert fine.grid.shape == (6668, 4052)
    for name, share in helsinki_map.meta["class_shares"].items():
        assert fine.meta["class_shares"][name] == pytest.approx(share, abs=0.003)


def test_karhula_builds(karhula_pbf: Path) -> None:
    cmap = mapbuild.build_from_file(karhula_pbf, gsd_m=1.0)
    shares = cmap.meta["class_shares"]
    assert 0.05 <= shares["safe"] <= 0.09  # the extract's description: buildings cover 7 %
    assert cmap.meta["features"]["road"] > 300
    # The motorway through Karhula is danger along its whole length.
    extract = osm.read_extract(karhula_pbf, keys=mapbuild.CLASS_KEYS)
    motorway = [f for f in _painted(extract, {"road"}) if f.tags["highway"] == "motorway"]
    classes = _classes_at(cmap, _centreline_points(motorway))
    assert classes.size > 100 and np.all(classes[classes != NODATA] == DANGER)


# ---------------------------------------------------------------------------- bbox and limits


def test_bbox_partly_outside_the_extract_is_nodata_there(helsinki_pbf: Path) -> None:
    # The extract's east edge is lon 24.9534145; ask for 200 m more.
    bbox = BBox(60.1700, 24.9500, 60.1720, 24.9570)
    cmap = mapbuild.build_from_file(helsinki_pbf, bbox, gsd_m=1.0)
    assert _class_at(cmap, LatLon(60.1710, 24.9560)) == NODATA
    assert _class_at(cmap, LatLon(60.1710, 24.9510)) != NODATA
    col_edge, _ = cmap.grid.to_pixel(60.1710, 24.9534145)
    nodata_cols = np.flatnonzero((cmap.classes == NODATA).all(axis=0))
    assert abs(nodata_cols.min() - col_edge) <= 1


def test_bbox_outside_the_extract(helsinki_pbf: Path) -> None:
    with pytest.raises(InputError, match=r"bbox 60\.2.* is outside the extract Helsinki\.osm\.pbf"):
        mapbuild.build_from_file(helsinki_pbf, BBox(60.20, 24.90, 60.21, 24.92))


@pytest.mark.parametrize("text", ["60.18,24.94,60.17,24.95", "60.17,24.95,60.18,24.94"])
def test_inverted_bbox(text: str) -> None:
    with pytest.raises(InputError, match="inverted or degenerate"):
        BBox.parse(text)


def test_degenerate_bbox() -> None:
    with pytest.raises(InputError, match="inverted or degenerate"):
        BBox.parse("60.17,24.94,60.17,24.95")


def test_pixel_limit(helsinki_pbf: Path) -> None:
    with pytest.raises(
        InputError, match=r"4052 x 6668 = 27,018,736 pixels exceeds the limit of 1,000,000"
    ) as err:
        mapbuild.build_from_file(helsinki_pbf, gsd_m=0.25, max_pixels=1_000_000)
    assert "gsd of at least" in str(err.value) and "smaller bbox" in str(err.value)
    # The default limit (64 M px) refuses the whole extract at 0.1 m/px (169 M px).
    with pytest.raises(InputError, match="exceeds the limit of 64,000,000"):
        mapbuild.build_from_file(helsinki_pbf, gsd_m=0.1)


def test_suggested_gsd_fits_the_limit(helsinki_pbf: Path) -> None:
    with pytest.raises(InputError) as err:
        mapbuild.build_from_file(helsinki_pbf, gsd_m=0.25, max_pixels=2_000_000)
    suggested = float(str(err.value).split("gsd of at least ")[1].split(" ")[0])
    grid = Grid.for_bbox(osm.data_extent(helsinki_pbf), suggested)
    assert grid.width * grid.height <= 2_000_000
