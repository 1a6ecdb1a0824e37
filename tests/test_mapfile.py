"""The class map file: a COG that real readers accept and that loads back bit-identical."""

from __future__ import annotations

import copy
import hashlib
import io
import json
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import rasterio
from affine import Affine

from saferoute import mapbuild, mapfile
from saferoute.classes import CLASS_NAMES, Weights
from saferoute.errors import DataError, InputError
from saferoute.mapfile import ClassMap
from tinyosm import TinyOsm

RIO = Path(sys.executable).with_name("rio")


@pytest.fixture(scope="module")
def helsinki_map(helsinki_pbf: Path) -> ClassMap:
    cmap = mapbuild.build_from_file(helsinki_pbf, gsd_m=0.5)
    cmap.weights = Weights(safe=2, neutral=20, danger=300, nodata=1000)
    return cmap


@pytest.fixture(scope="module")
def helsinki_tif(helsinki_map: ClassMap, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return mapfile.save(helsinki_map, tmp_path_factory.mktemp("cog") / "helsinki.tif")


def _assert_same(a: ClassMap, b: ClassMap) -> None:
    assert b.classes.dtype == np.uint8
    assert np.array_equal(a.classes, b.classes)
    assert a.grid == b.grid
    assert a.weights == b.weights
    assert a.meta == b.meta


def test_round_trip_is_bit_identical(helsinki_map: ClassMap, helsinki_tif: Path) -> None:
    _assert_same(helsinki_map, mapfile.load(helsinki_tif))


def test_tiny_round_trip(tiny_osm: TinyOsm, tmp_path: Path) -> None:
    cmap = mapbuild.build_from_file(tiny_osm.json_plain, gsd_m=0.25)
    _assert_same(cmap, mapfile.load(mapfile.save(cmap, tmp_path / "tiny.tif")))


def test_rio_cogeo_validate_cli_accepts_it(helsinki_tif: Path) -> None:
    done = subprocess.run(
        [str(RIO), "cogeo", "validate", str(helsinki_tif)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert "is a valid cloud optimized GeoTIFF" in done.stdout


def test_validate_cog(helsinki_tif: Path, tmp_path: Path) -> None:
    assert mapfile.validate_cog(helsinki_tif) == (True, [], [])
    # A plain striped GeoTIFF is not a COG.
    plain = tmp_path / "plain.tif"
    with rasterio.open(
        plain,
        "w",
        driver="GTiff",
        width=1024,
        height=1024,
        count=1,
        dtype="uint8",
        crs="EPSG:3067",
        transform=Affine(1, 0, 1000, 0, -1, 2000),
    ) as dst:
        dst.write(np.ones((1, 1024, 1024), dtype=np.uint8))
    valid, errors, _ = mapfile.validate_cog(plain)
    assert not valid and errors


def test_file_layout(helsinki_map: ClassMap, helsinki_tif: Path) -> None:
    with rasterio.open(helsinki_tif) as src:
        assert src.count == 1 and src.dtypes == ("uint8",)
        assert src.nodata == 0
        assert src.compression.name == "deflate"
        assert src.block_shapes == [(512, 512)]
        assert src.overviews(1) == [2, 4]
        assert src.tags(ns="IMAGE_STRUCTURE")["LAYOUT"] == "COG"
        assert src.tags()["OVERVIEW_RESAMPLING"] == "NEAREST"
        assert src.transform == Affine.from_gdal(*helsinki_map.grid.geotransform)
        assert src.crs.to_epsg() is None and "Transverse_Mercator" in src.crs.to_wkt()
        tags = src.tags()
        assert json.loads(tags["SAFEROUTE_CLASSES"]) == {str(k): v for k, v in CLASS_NAMES.items()}
        assert json.loads(tags["SAFEROUTE_META"])["source"] == "Helsinki.osm.pbf"
        # Nearest-neighbour overviews keep class codes; averaging would blend them away.
        overview = src.read(1, out_shape=(src.height // 4, src.width // 4))
        assert set(np.unique(overview)) <= set(CLASS_NAMES)
        counts = np.bincount(overview.ravel(), minlength=4) / overview.size
        full = np.bincount(helsinki_map.classes.ravel(), minlength=4) / helsinki_map.classes.size
        assert np.allclose(counts, full, atol=0.01)


def test_save_replaces_atomically(tiny_osm: TinyOsm, tmp_path: Path) -> None:
    target = tmp_path / "map.tif"
    target.write_bytes(b"old contents")
    cmap = mapbuild.build_from_file(tiny_osm.xml, gsd_m=1.0)
    mapfile.save(cmap, target)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.tif"]  # no temp file left
    assert mapfile.load(target).grid == cmap.grid
    assert target.stat().st_mode & 0o777 == 0o644


def test_save_into_missing_folder_fails_cleanly(tiny_osm: TinyOsm, tmp_path: Path) -> None:
    cmap = mapbuild.build_from_file(tiny_osm.xml, gsd_m=1.0)
    with pytest.raises(DataError, match="cannot write class map"):
        mapfile.save(cmap, tmp_path / "missing" / "map.tif")


def test_meta_must_be_json(tiny_osm: TinyOsm, tmp_path: Path) -> None:
    cmap = mapbuild.build_from_file(tiny_osm.xml, gsd_m=1.0)
    cmap.meta["corner"] = (60.0, 25.0)  # a tuple would load back as a list
    with pytest.raises(InputError, match="JSON values only"):
        mapfile.save(cmap, tmp_path / "map.tif")
    assert not list(tmp_path.iterdir())


def _write_tif(
    path: Path, dtype: str = "uint8", transform: Affine | None = None, tags: bool = True
) -> Path:
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=8,
        height=8,
        count=1,
        dtype=dtype,
        crs="EPSG:3067",
        transform=transform or Affine(0.5, 0, 1000, 0, -0.5, 2000),
    ) as dst:
        dst.write(np.full((1, 8, 8), 2, dtype=dtype))
        if tags:
            dst.update_tags(
                SAFEROUTE_FORMAT=mapfile.FORMAT_TAG,
                SAFEROUTE_CLASSES=json.dumps({str(k): v for k, v in CLASS_NAMES.items()}),
                SAFEROUTE_WEIGHTS=json.dumps(Weights().to_dict()),
                SAFEROUTE_META="{}",
            )
    return path


def test_load_accepts_a_minimal_tagged_geotiff(tmp_path: Path) -> None:
    cmap = mapfile.load(_write_tif(tmp_path / "ok.tif"))
    assert cmap.grid.gsd_m == 0.5 and (cmap.grid.x0, cmap.grid.y0) == (1000, 2000)
    assert np.all(cmap.classes == 2)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"tags": False}, "not a saferoute class map"),
        ({"dtype": "float32"}, "one uint8 band"),
        ({"transform": Affine(0.5, 0.1, 1000, 0, -0.5, 2000)}, "north-up"),
        ({"transform": Affine(0.5, 0, 1000, 0, 0.5, 2000)}, "north-up"),
        ({"transform": Affine(0.5, 0, 1000, 0, -1.0, 2000)}, "square pixels"),
    ],
)
def test_load_refuses_what_is_not_a_class_map(
    tmp_path: Path, kwargs: dict[str, object], message: str
) -> None:
    path = _write_tif(tmp_path / "bad.tif", **kwargs)  # type: ignore[arg-type]
    with pytest.raises(DataError, match=message):
        mapfile.load(path)


def test_load_refuses_a_reprojected_map(tmp_path: Path) -> None:
    path = _write_tif(tmp_path / "moved.tif")
    with rasterio.open(path, "r+", IGNORE_COG_LAYOUT_BREAK="YES") as dst:
        dst.update_tags(SAFEROUTE_CRS_WKT=rasterio.crs.CRS.from_epsg(32635).to_wkt())
    with pytest.raises(DataError, match="CRS was changed"):
        mapfile.load(path)


def test_load_refuses_unknown_codes(tmp_path: Path) -> None:
    path = _write_tif(tmp_path / "codes.tif")
    with rasterio.open(path, "r+", IGNORE_COG_LAYOUT_BREAK="YES") as dst:
        dst.write(np.full((1, 8, 8), 7, dtype=np.uint8))
    with pytest.raises(DataError, match=r"unknown class codes \[7\]"):
        mapfile.load(path)
    # one unknown pixel among known ones, below and above the largest known code
    for code in (4, 255):
        data = np.full((1, 8, 8), 2, dtype=np.uint8)
        data[0, 5, 3] = code
        with rasterio.open(path, "r+", IGNORE_COG_LAYOUT_BREAK="YES") as dst:
            dst.write(data)
        with pytest.raises(DataError, match=rf"unknown class codes \[{code}\]"):
            mapfile.load(path)


def test_load_unreadable_files(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.tif"
    garbage.write_bytes(b"II*\x00" + bytes(range(256)) * 4)
    with pytest.raises(DataError, match="garbage.tif"):
        mapfile.load(garbage)
    with pytest.raises(DataError, match="missing.tif"):
        mapfile.load(tmp_path / "missing.tif")


def _with_layers(cmap: ClassMap) -> ClassMap:
    rng = np.random.default_rng(7)
    h, w = cmap.grid.shape
    heights = np.zeros((h, w), np.float32)
    heights[10:20, 30:45] = 39.5
    pop = rng.gamma(1.0, 800.0, size=(h, w)).astype(np.float32)
    return ClassMap(
        cmap.classes,
        cmap.grid,
        cmap.weights,
        cmap.meta,
        {
            "obstacles": mapfile.Layer(heights, "m", {"source": "test"}),
            "population": mapfile.Layer(pop, "people/km2", {"hour": [3, 12]}),
        },
    )


def test_companion_layers_round_trip_file_and_bytes(tiny_osm: TinyOsm, tmp_path: Path) -> None:
    cmap = _with_layers(mapbuild.build_from_file(tiny_osm.json_plain, gsd_m=0.25))
    path = mapfile.save(cmap, tmp_path / "tiny.tif")
    assert mapfile.layers_path(path) == tmp_path / "tiny.layers.tif"
    for back in (mapfile.load(path), mapfile.from_bytes(mapfile.to_bytes(cmap))):
        _assert_same(cmap, back)
        assert sorted(back.layers) == ["obstacles", "population"]
        for name, layer in cmap.layers.items():
            assert np.array_equal(back.layers[name].values, layer.values)
            assert back.layers[name].unit == layer.unit
            assert back.layers[name].meta == layer.meta
    valid, errors, _ = mapfile.validate_cog(mapfile.layers_path(path))
    assert valid, errors
    # a map without layers is still one plain COG blob
    plain = mapbuild.build_from_file(tiny_osm.json_plain, gsd_m=0.25)
    assert mapfile.to_bytes(plain)[:2] in (b"II", b"MM")


def test_layers_are_decoded_band_by_band_on_first_use(tiny_osm: TinyOsm, tmp_path: Path) -> None:
    cmap = _with_layers(mapbuild.build_from_file(tiny_osm.json_plain, gsd_m=0.25))
    path = mapfile.save(cmap, tmp_path / "tiny.tif")
    with rasterio.open(mapfile.layers_path(path)) as src:
        assert src.interleaving == rasterio.enums.Interleaving.band  # a band is read alone
    back = mapfile.load(path)
    assert not any(isinstance(layer.data, np.ndarray) for layer in back.layers.values())
    size = cmap.layers["population"].values.nbytes
    assert back.layers["population"].nbytes == size  # counted before it is decoded
    obstacles = back.layers["obstacles"].values
    assert np.array_equal(obstacles, cmap.layers["obstacles"].values)
    assert back.layers["obstacles"].values is obstacles  # decoded once
    assert not isinstance(back.layers["population"].data, np.ndarray)  # still not decoded
    assert np.array_equal(back.layers["population"].values, cmap.layers["population"].values)
    assert back.layers["population"].nbytes == size


def _rewrite_layers(path: Path, bands: np.ndarray, **options: object) -> None:
    """Write ``path``'s layers file again with ``bands`` and GTiff ``options``, and name its
    new hash in the class map (as a file of another version, or a damaged one, would be)."""
    side = mapfile.layers_path(path)
    with rasterio.open(side) as src:
        profile, tags, names = src.profile, src.tags(), src.descriptions
    profile.update(options)
    with rasterio.open(side, "w", **profile) as dst:
        dst.write(bands)
        dst.update_tags(**tags)
        for i, name in enumerate(names):
            dst.set_band_description(i + 1, name)
    with rasterio.open(path, "r+", IGNORE_COG_LAYOUT_BREAK="YES") as dst:
        dst.update_tags(SAFEROUTE_LAYERS_SHA256=hashlib.sha256(side.read_bytes()).hexdigest())


def test_pixel_interleaved_layers_files_still_load(tiny_osm: TinyOsm, tmp_path: Path) -> None:
    """Maps saved before the layers were band-interleaved (DEFLATE, floating-point predictor,
    bands interleaved by pixel) load with the same values, all decoded at once."""
    cmap = _with_layers(mapbuild.build_from_file(tiny_osm.json_plain, gsd_m=0.25))
    path = mapfile.save(cmap, tmp_path / "old.tif")
    stack = np.stack([cmap.layers[n].values for n in sorted(cmap.layers)])
    _rewrite_layers(path, stack, interleave="pixel", predictor=3, compress="deflate")
    back = mapfile.load(path)
    for name, layer in cmap.layers.items():
        assert isinstance(back.layers[name].data, np.ndarray)
        assert np.array_equal(back.layers[name].values, layer.values)


def test_a_layer_decoded_to_nan_is_refused_by_name(tiny_osm: TinyOsm, tmp_path: Path) -> None:
    cmap = _with_layers(mapbuild.build_from_file(tiny_osm.json_plain, gsd_m=0.25))
    path = mapfile.save(cmap, tmp_path / "nan.tif")
    stack = np.stack([cmap.layers[n].values for n in sorted(cmap.layers)])
    stack[1, 3, 4] = np.nan  # "population", second in band order
    _rewrite_layers(path, stack)
    back = mapfile.load(path)  # the header is checked; the bands on first use
    assert np.array_equal(back.layers["obstacles"].values, cmap.layers["obstacles"].values)
    with pytest.raises(DataError, match="nan.layers.tif.*'population' holds NaN"):
        _ = back.layers["population"].values
    # from a blob, the error names the bytes, not a temporary file
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("map.tif", path.read_bytes())
        z.writestr("map.layers.tif", mapfile.layers_path(path).read_bytes())
    blob = mapfile.from_bytes(buf.getvalue())
    with pytest.raises(DataError, match=r"^<bytes>: layer 'population' holds NaN"):
        _ = blob.layers["population"].values


def test_a_map_with_layers_not_decoded_yet_pickles(tiny_osm: TinyOsm, tmp_path: Path) -> None:
    cmap = _with_layers(mapbuild.build_from_file(tiny_osm.json_plain, gsd_m=0.25))
    back = mapfile.load(mapfile.save(cmap, tmp_path / "p.tif"))
    for copied in (pickle.loads(pickle.dumps(back)), copy.deepcopy(back)):
        assert not isinstance(copied.layers["population"].data, np.ndarray)
        assert np.array_equal(copied.layers["population"].values, cmap.layers["population"].values)


def test_a_missing_or_foreign_layers_file_is_refused(tiny_osm: TinyOsm, tmp_path: Path) -> None:
    cmap = _with_layers(mapbuild.build_from_file(tiny_osm.json_plain, gsd_m=0.25))
    path = mapfile.save(cmap, tmp_path / "a.tif")
    other = _with_layers(mapbuild.build_from_file(tiny_osm.json_plain, gsd_m=0.25))
    other.layers["obstacles"].values[0, 0] = 1.0
    mapfile.save(other, tmp_path / "b.tif")
    (tmp_path / "b.layers.tif").replace(mapfile.layers_path(path))
    with pytest.raises(DataError, match="sha256 differs"):
        mapfile.load(path)
    mapfile.layers_path(path).unlink()
    with pytest.raises(DataError, match="missing beside it"):
        mapfile.load(path)


def test_layers_must_fit_the_grid(tiny_osm: TinyOsm) -> None:
    cmap = mapbuild.build_from_file(tiny_osm.json_plain, gsd_m=0.25)
    bad = np.zeros((3, 3), np.float32)
    with pytest.raises(ValueError, match="float32 of shape"):
        ClassMap(cmap.classes, cmap.grid, layers={"obstacles": mapfile.Layer(bad, "m")})
    for bad_value in (np.nan, np.inf, -np.inf):  # one pixel is enough
        values = np.zeros(cmap.grid.shape, np.float32)
        values[cmap.grid.height // 2, 1] = bad_value
        with pytest.raises(ValueError, match="NaN"):
            ClassMap(cmap.classes, cmap.grid, layers={"obstacles": mapfile.Layer(values, "m")})
