"""Shared fixtures: the bundled real extracts and a tiny hand-made OSM dataset."""

from __future__ import annotations

from pathlib import Path

import pytest

from saferoute.samples import sample_extract
from tinyosm import TinyOsm, write_tiny


@pytest.fixture(scope="session")
def tiny_osm(tmp_path_factory: pytest.TempPathFactory) -> TinyOsm:
    """The tiny dataset as .osm XML and as Overpass JSON in both styles."""
    return write_tiny(tmp_path_factory.mktemp("tiny-osm"))


@pytest.fixture(scope="session")
def helsinki_pbf() -> Path:
    return sample_extract("helsinki")


@pytest.fixture(scope="session")
def karhula_pbf() -> Path:
    return sample_extract("karhula")
