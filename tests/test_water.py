"""app.water: a grid's ocean cells, the nearest cell rule at and beyond the grid's edges, and
the text the graph keeps."""

import subprocess
import sys

import numpy as np
import pytest

from app.water import LAND, OCEAN, OUTSIDE, WaterMask

# Uneven latitudes (as a Mercator grid's), three rows by four columns.
LAT = np.array([10.0, 10.5, 11.5])
LON = np.array([-90.0, -89.0, -88.0, -87.0])
OCEAN_CELLS = np.array(
    [
        [True, True, False, True],
        [True, False, False, True],
        [False, False, True, True],
    ]
)
MASK = WaterMask(lat=LAT, lon=LON, ocean=OCEAN_CELLS)


@pytest.mark.parametrize(
    ("lat", "lon", "found"),
    [
        (10.0, -90.0, OCEAN),  # a cell's centre
        (10.0, -88.0, LAND),
        (10.24, -88.51, OCEAN),  # nearer row 0, column 1
        (10.26, -88.49, LAND),  # nearer row 1, column 2
        (11.0, -89.0, LAND),  # half-way between rows 1 and 2: the lower row
        (11.01, -88.0, OCEAN),  # just past half-way: row 2
        (9.75, -90.5, OCEAN),  # the outer edges of the first cell
        (12.0, -86.5, OCEAN),  # and of the last (half the last spacing, 0.5 degrees)
    ],
)
def test_a_position_takes_the_kind_of_its_nearest_cell(lat, lon, found):
    assert MASK.where(lat, lon) == found


@pytest.mark.parametrize(
    ("lat", "lon"), [(9.74, -90.0), (12.01, -88.0), (10.0, -90.51), (10.0, -86.49), (-10.0, 90)]
)
def test_a_position_beyond_the_outer_cells_is_outside(lat, lon):
    assert MASK.where(lat, lon) == OUTSIDE


def test_the_bounds_are_the_outer_cells_edges():
    assert MASK.bounds() == (9.75, 12.0, -90.5, -86.5)


def test_the_text_reads_back_as_the_same_mask():
    again = WaterMask.from_text(MASK.to_text())
    assert np.array_equal(again.lat, LAT) and np.array_equal(again.lon, LON)
    assert np.array_equal(again.ocean, OCEAN_CELLS)


def test_a_gulf_sized_grid_takes_tens_of_kilobytes():
    # The full Gulf at 0.04 degrees, a coast across it.
    lat, lon = np.arange(18.0, 31.96, 0.04), np.arange(-98.0, -76.36, 0.04)
    ocean = (lat[:, None] - 18.0) < 8.0 + 3.0 * np.sin(lon[None, :] / 2.0)
    text = WaterMask(lat, lon, ocean).to_text()
    assert 10_000 < len(text) < 40_000
    assert np.array_equal(WaterMask.from_text(text).ocean, ocean)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("not json", "not a water mask"),
        ('{"format": 2}', "unknown water mask format 2"),
        ('{"format": 1, "lat": [1.0]}', "not a water mask"),
        ('{"format": 1, "lat": [1.0], "lon": [2.0], "ocean": "eJwDAAAAAAE="}', "do not fit"),
    ],
)
def test_text_that_is_not_a_mask_is_refused(text, message):
    with pytest.raises(ValueError, match=message):
        WaterMask.from_text(text)


def test_a_mask_must_fit_an_ascending_grid():
    with pytest.raises(ValueError, match="does not fit a grid of 3 x 4"):
        WaterMask(LAT, LON, OCEAN_CELLS[:2])
    with pytest.raises(ValueError, match="lat must be non-empty and ascending"):
        WaterMask(LAT[::-1], LON, OCEAN_CELLS)


def test_a_one_cell_grid_covers_its_centre_only():
    one = WaterMask(np.array([5.0]), np.array([6.0]), np.array([[True]]))
    assert one.where(5.0, 6.0) == OCEAN
    assert one.where(5.01, 6.0) == OUTSIDE


@pytest.mark.process
def test_the_service_loads_no_world_map():
    # Agents are placed on the data set's own water: neither the world mask nor its runs
    # come into the service's process.
    code = (
        "import sys, app.main; print(sorted({'app.land', 'global_land_mask'} & set(sys.modules)))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"
