"""Hypothesis fuzzing of the readers that take files from outside: OSM (PBF, XML, Overpass
JSON), tracks (our CSV, SUMO FCD XML and CSV, MOTChallenge), homographies and pairs.

Inputs are valid files mutated (truncated, bytes flipped, slices deleted or repeated, junk
inserted) and generated text. A reader must return or raise a ``SafeRouteError`` (a
``DataError`` / ``InputError`` with a message) -- never another exception, never a crash --
and it must finish: the deadline (generous, these inputs are tiny) catches a reader stuck in
a loop.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable
from datetime import timedelta
from pathlib import Path
from typing import Any

import numpy as np
import osmium
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from saferoute import osm, tracks
from saferoute.errors import SafeRouteError
from saferoute.experiment import read_pairs
from tinyosm import TinyOsm, write_tiny

FUZZ = settings(
    max_examples=150,
    deadline=timedelta(seconds=20),
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

TRACKS_CSV = (
    b"track_id,time_s,lat,lon,width_m,kind\n"
    b"p0,0,60.1700000,24.9400000,0.6,pedestrian\n"
    b"p0,1,60.1700126,24.9400000,0.6,pedestrian\n"
    b"c1,0,60.1710000,24.9410000,,car\n"
    b"c1,1,60.1710000,24.9411000,,car\n"
)
FCD_XML = b"""<?xml version="1.0" encoding="UTF-8"?>
<fcd-export>
    <timestep time="0.00">
        <vehicle id="v0" x="24.9400000" y="60.1700000" angle="0" type="DEFAULT_VEHTYPE"/>
        <person id="p0" x="24.9420000" y="60.1720000" type="DEFAULT_PEDTYPE"/>
    </timestep>
    <timestep time="1.00">
        <vehicle id="v0" x="24.9401000" y="60.1700000" type="DEFAULT_VEHTYPE"/>
    </timestep>
</fcd-export>
"""
FCD_CSV = (
    b"timestep_time;vehicle_id;vehicle_x;vehicle_y;vehicle_type\n"
    b"0.00;v0;24.94;60.17;DEFAULT_VEHTYPE\n"
    b"1.00;v0;24.9401;60.17;DEFAULT_VEHTYPE\n"
)
MOT = (
    b"1,1,100,200,20,40,1,-1,-1,-1\n2,1,102,201,20,40,1,-1,-1,-1\n1,2,300,200,10,30,0.9,-1,-1,-1\n"
)
PAIRS = b"start_lat,start_lon,goal_lat,goal_lon\n60.168,24.938,60.1702,24.944\n"


def mutations(seed: bytes) -> st.SearchStrategy[bytes]:
    """``seed`` damaged the ways files get damaged: cut short, bytes flipped, pieces lost,
    repeated or inserted."""
    n = len(seed)
    pos = st.integers(0, max(n - 1, 0))

    def flip(data: bytes, at: list[int], to: list[int]) -> bytes:
        b = bytearray(data)
        for i, v in zip(at, to, strict=False):
            if b:
                b[i % len(b)] = v
        return bytes(b)

    return st.one_of(
        pos.map(lambda i: seed[:i]),
        st.builds(
            flip,
            st.just(seed),
            st.lists(pos, min_size=1, max_size=8),
            st.lists(st.integers(0, 255), min_size=8, max_size=8),
        ),
        st.builds(lambda i, k: seed[:i] + seed[i + k :], pos, st.integers(1, 64)),
        st.builds(lambda i, k: seed[:i] + seed[i : i + k] * 3 + seed[i:], pos, st.integers(1, 64)),
        st.builds(
            lambda i, junk: seed[:i] + junk + seed[i:], pos, st.binary(min_size=1, max_size=32)
        ),
    )


def _json_values() -> st.SearchStrategy[Any]:
    scalars = st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(2**70), 2**70),
        st.floats(allow_nan=False),
        st.text(max_size=10),
    )
    return st.recursive(
        scalars,
        lambda inner: st.one_of(
            st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)
        ),
        max_leaves=20,
    )


def overpass_docs() -> st.SearchStrategy[bytes]:
    """Overpass-like JSON: elements with the right keys and wrong values, or anything."""
    element = st.fixed_dictionaries(
        {"type": st.sampled_from(["node", "way", "relation", "area", 7])},
        optional={
            "id": _json_values(),
            "lat": _json_values(),
            "lon": _json_values(),
            "nodes": _json_values(),
            "geometry": st.one_of(
                st.lists(
                    st.fixed_dictionaries({"lat": _json_values(), "lon": _json_values()}),
                    max_size=5,
                ),
                _json_values(),
            ),
            "members": _json_values(),
            "tags": st.one_of(
                st.dictionaries(
                    st.sampled_from(["highway", "building", "natural"]), st.text(max_size=8)
                ),
                _json_values(),
            ),
        },
    )
    doc = st.one_of(
        st.builds(lambda els: {"version": 0.6, "elements": els}, st.lists(element, max_size=8)),
        _json_values(),
    )
    return doc.map(lambda d: json.dumps(d).encode())


def _survives(read: Callable[[Path], Any], data: bytes, name: str) -> None:
    with tempfile.TemporaryDirectory(prefix="saferoute-fuzz-") as tmp:
        path = Path(tmp) / name
        path.write_bytes(data)
        try:
            read(path)
        except SafeRouteError as exc:
            assert str(exc).strip(), "an error names what is wrong"


@pytest.fixture(scope="module")
def seeds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    """The tiny OSM dataset as XML, Overpass JSON (both styles) and PBF."""
    tiny: TinyOsm = write_tiny(tmp_path_factory.mktemp("fuzz-osm"))
    pbf = tiny.xml.with_suffix(".osm.pbf")
    with osmium.SimpleWriter(str(pbf)) as writer:
        for obj in osmium.FileProcessor(str(tiny.xml)):
            writer.add(obj)
    return {
        "tiny.osm": tiny.xml.read_bytes(),
        "tiny.json": tiny.json_geom.read_bytes(),
        "plain.json": tiny.json_plain.read_bytes(),
        "tiny.osm.pbf": pbf.read_bytes(),
    }


def _read_osm(path: Path) -> None:
    osm.data_extent(path)
    osm.read_extract(path)


@pytest.mark.parametrize("name", ["tiny.osm", "tiny.json", "plain.json", "tiny.osm.pbf"])
def test_damaged_osm_files_are_read_or_refused(seeds: dict[str, bytes], name: str) -> None:
    _read_osm_seed = seeds[name]
    _survives(_read_osm, _read_osm_seed, name)  # the undamaged file reads

    @FUZZ
    @given(data=mutations(_read_osm_seed))
    def fuzz(data: bytes) -> None:
        _survives(_read_osm, data, name)

    fuzz()


@FUZZ
@given(data=overpass_docs())
def test_generated_overpass_json_is_read_or_refused(data: bytes) -> None:
    _survives(_read_osm, data, "gen.json")


@pytest.mark.parametrize(
    ("seed", "name"),
    [(TRACKS_CSV, "tracks.csv"), (FCD_XML, "fcd.xml"), (FCD_CSV, "fcd.csv")],
)
def test_damaged_track_files_are_read_or_refused(seed: bytes, name: str) -> None:
    _survives(tracks.read_tracks, seed, name)

    @FUZZ
    @given(data=mutations(seed))
    def fuzz(data: bytes) -> None:
        _survives(tracks.read_tracks, data, name)

    fuzz()


@FUZZ
@given(
    rows=st.lists(
        st.lists(
            st.one_of(
                st.text(max_size=12),
                st.floats().map(repr),
                st.sampled_from(["nan", "inf", "-1e400", "", "pedestrian", "car", "p0"]),
            ),
            max_size=7,
        ),
        max_size=12,
    ),
)
def test_generated_track_csv_is_read_or_refused(rows: list[list[str]]) -> None:
    header = "track_id,time_s,lat,lon,width_m,kind\n"
    text = header + "\n".join(",".join(r) for r in rows)
    _survives(tracks.read_tracks, text.encode("utf-8", "surrogatepass"), "gen.csv")


@FUZZ
@given(data=mutations(MOT))
def test_damaged_mot_tracks_are_read_or_refused(data: bytes) -> None:
    h = np.array([[1e-5, 0, 24.94], [0, -1e-5, 60.17], [0, 0, 1]])
    _survives(lambda p: tracks.read_mot(p, h, fps=10), data, "mot.txt")


@FUZZ
@given(data=mutations(b"1e-5 0 24.94\n0 -1e-5 60.17\n0 0 1\n"))
def test_damaged_homographies_are_read_or_refused(data: bytes) -> None:
    _survives(tracks.load_homography, data, "h.txt")


@FUZZ
@given(data=mutations(PAIRS))
def test_damaged_pairs_are_read_or_refused(data: bytes) -> None:
    _survives(read_pairs, data, "pairs.csv")
