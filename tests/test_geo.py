"""Pixel <-> GPS: the map projection round-trips, and agrees with the paper's formulas."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from saferoute.errors import InputError
from saferoute.geo import (
    BBox,
    Grid,
    LatLon,
    equirect_latlon_to_pixel,
    equirect_pixel_to_latlon,
    ground_distance_m,
)

HELSINKI = BBox(60.1642, 24.9352, 60.1791, 24.9534)


@st.composite
def grids_and_pixels(draw: st.DrawFn) -> tuple[Grid, float, float]:
    lat = draw(st.floats(-80, 80))
    lon = draw(st.floats(-179, 178))
    size = draw(st.floats(0.002, 0.05))
    gsd = draw(st.sampled_from([0.1, 0.25, 0.5, 1.0, 5.0]))
    grid = Grid.for_bbox(BBox(lat, lon, lat + size, lon + size), gsd)
    col = draw(st.floats(-0.5, grid.width - 0.5))
    row = draw(st.floats(-0.5, grid.height - 0.5))
    return grid, col, row


@settings(max_examples=300, deadline=None)
@given(grids_and_pixels())
def test_pixel_gps_pixel_round_trip_under_a_hundredth_of_a_pixel(
    case: tuple[Grid, float, float],
) -> None:
    grid, col, row = case
    lat, lon = grid.to_latlon(col, row)
    col2, row2 = grid.to_pixel(lat, lon)
    assert abs(col2 - col) < 0.01 and abs(row2 - row) < 0.01


def test_grid_covers_the_bbox_and_is_north_up() -> None:
    grid = Grid.for_bbox(HELSINKI, 0.5)
    b = grid.bbox()
    assert b.south <= HELSINKI.south and b.north >= HELSINKI.north
    assert b.west <= HELSINKI.west and b.east >= HELSINKI.east
    # ~1.0 x 1.65 km at 0.5 m/px
    assert 1950 < grid.width < 2100 and 3250 < grid.height < 3400
    # a column of pixels runs due north: same longitude top and bottom at the centre column
    c = (grid.width - 1) / 2
    lat_top, lon_top = grid.to_latlon(c, 0.0)
    lat_bot, lon_bot = grid.to_latlon(c, grid.height - 1.0)
    assert abs(lon_top - lon_bot) < 1e-7 and lat_top > lat_bot


def test_equirectangular_agrees_with_the_projection_over_2_km() -> None:
    """The paper's formulas about the centre vs our transverse Mercator: report the gap."""
    box = BBox(60.160, 24.930, 60.178, 24.966)  # ~2 x 2 km
    grid = Grid.for_bbox(box, 0.5)
    c0, r0 = (grid.width - 1) / 2, (grid.height - 1) / 2
    lat1, lon1 = grid.to_latlon(c0, r0)
    cols, rows = np.meshgrid(
        np.linspace(0, grid.width - 1, 21), np.linspace(0, grid.height - 1, 21)
    )
    lat, lon = grid.to_latlon(cols.ravel(), rows.ravel())
    lat2, lon2 = equirect_pixel_to_latlon(lat1, lon1, 0.5, cols.ravel() - c0, rows.ravel() - r0)
    gaps = [
        ground_distance_m(LatLon(a, b), LatLon(c, d))
        for a, b, c, d in zip(lat, lon, lat2, lon2, strict=True)
    ]
    worst = max(gaps)
    print(
        "equirectangular vs transverse Mercator over 2 km: "
        f"max {worst:.3f} m, mean {np.mean(gaps):.3f} m"
    )
    # The paper's sphere (mean radius) is 0.2-0.4 % off the ellipsoid's radii of curvature at
    # 60 N, so the gap grows linearly from the centre: ~4 m at the corners 1.4 km out.
    far = max(
        ground_distance_m(LatLon(lat1, lon1), LatLon(a, b)) for a, b in zip(lat, lon, strict=True)
    )
    assert worst < 0.005 * far
    assert worst > 0.0005 * far  # and it is really the formula's error, not zero by accident
    dx, dy = equirect_latlon_to_pixel(lat1, lon1, 0.5, lat2, lon2)
    assert np.allclose(dx, cols.ravel() - c0, atol=1e-6) and np.allclose(
        dy, rows.ravel() - r0, atol=1e-6
    )


def test_pixel_of_names_the_map_extent_when_off_the_map() -> None:
    grid = Grid.for_bbox(HELSINKI, 0.5)
    assert grid.pixel_of(LatLon(60.17, 24.94))
    with pytest.raises(InputError, match="start 60.200000,24.940000 is off the map, which covers"):
        grid.pixel_of(LatLon(60.2, 24.94), "start")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("60.18,24.93,60.16,24.95", "inverted or degenerate: south"),
        ("60.16,24.95,60.18,24.93", "inverted or degenerate: west"),
        ("60.16,24.93,60.16,24.95", "degenerate"),
        ("60.16,24.93,60.18", "SOUTH,WEST,NORTH,EAST"),
        ("a,b,c,d", "SOUTH,WEST,NORTH,EAST"),
        ("60.16,24.93,nan,24.95", "finite"),
        ("95,24.93,96,24.95", "latitudes"),
    ],
)
def test_bad_bbox(text: str, message: str) -> None:
    with pytest.raises(InputError, match=message):
        BBox.parse(text)


def test_bad_latlon() -> None:
    with pytest.raises(InputError, match="LAT,LON"):
        LatLon.parse("60.1")
    with pytest.raises(InputError, match="latitude"):
        LatLon.parse("91,24")


def test_a_window_is_the_same_ground_as_its_pixels() -> None:
    grid = Grid.for_bbox(BBox(60.1650, 24.9360, 60.1720, 24.9480), 0.5)
    win = grid.window(37, 81, 20, 30)
    assert win.shape == (20, 30) and win.gsd_m == grid.gsd_m and win.crs_wkt == grid.crs_wkt
    for r, c in ((0, 0), (19, 29), (5, 11)):  # pixel centres coincide
        assert win.pixel_to_xy(np.array(c), np.array(r)) == pytest.approx(
            grid.pixel_to_xy(np.array(c + 81), np.array(r + 37))
        )
    coarse = grid.window(10, 20, 4, 6, step=8)  # 8 x 8 pixels each, from pixel [10, 20]
    assert coarse.shape == (4, 6) and coarse.gsd_m == 8 * grid.gsd_m
    corner = grid.window(10, 20, 1, 1)
    assert (coarse.x0, coarse.y0) == (corner.x0, corner.y0)
    # its last pixel ends where the 8 x 8 block of fine pixels [34:42, 60:68] ends
    assert coarse.pixel_to_xy(np.array(5.5), np.array(3.5)) == pytest.approx(
        grid.pixel_to_xy(np.array(67.5), np.array(41.5))
    )
