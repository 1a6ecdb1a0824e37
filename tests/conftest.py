"""Shared fixtures: the bundled real extracts, a tiny hand-made OSM dataset and a fake
static-map imagery provider drawing the Helsinki extract."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from fakeprovider import KEY, FakeProvider, Renderer, serve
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


@pytest.fixture(scope="session")
def fake_imagery_server(helsinki_pbf: Path) -> Iterator[FakeProvider]:
    provider, server = serve(Renderer(helsinki_pbf), KEY)
    yield provider
    server.shutdown()
    server.server_close()


@pytest.fixture
def fake_imagery(fake_imagery_server: FakeProvider) -> Iterator[FakeProvider]:
    """The fake provider with a clean log and no injected failures."""
    fake_imagery_server.reset()
    yield fake_imagery_server
    fake_imagery_server.reset()
