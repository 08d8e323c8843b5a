"""app.land answers as global_land_mask does, point for point, from runs it caches."""

import numpy as np
import pytest

from app import land

# The world mask serves `waitr synth` and the evaluation's plots, not plans: its checks unpack
# the package's 930 MB mask, so they run in `make test`, not in the fast tier.
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def globe():
    """The package itself (its 930 MB mask unpacked for this module only)."""
    import sys

    from global_land_mask import globe

    yield globe
    for name in ("global_land_mask.globe", "global_land_mask"):
        sys.modules.pop(name, None)


def test_random_points_over_the_world_agree(globe):
    rng = np.random.default_rng(7)
    lat, lon = rng.uniform(-90, 90, 100_000), rng.uniform(-180, 180, 100_000)
    assert np.array_equal(land.is_land(lat, lon), globe.is_land(lat, lon))
    assert np.array_equal(land.is_ocean(lat, lon), globe.is_ocean(lat, lon))


def test_every_cell_of_a_coastal_box_agrees(globe):
    # The Gulf of Mexico at the mask's own resolution (1/120 degree), cell centres and edges.
    lat, lon = np.meshgrid(np.arange(18.0, 31.0, 1 / 240), np.arange(-98.0, -80.0, 1 / 240))
    ours = land.is_land(lat, lon)
    assert np.array_equal(ours, globe.is_land(lat, lon))
    assert 0.2 < ours.mean() < 0.8  # both land and water in it


@pytest.mark.parametrize("lat, lon", [(90, 180), (-90, -180), (90, -180), (-90, 180), (0, 0)])
def test_the_world_s_corners_agree(globe, lat, lon):
    assert land.is_land(lat, lon) == globe.is_land(lat, lon)


def test_scalars_give_one_answer():
    assert bool(land.is_land(30.5, -90.0))  # Louisiana
    assert not bool(land.is_land(25.0, -90.0))  # the Gulf


@pytest.mark.parametrize("lat, lon, axis", [(90.5, 0, "latitude"), (0, -180.5, "longitude")])
def test_points_off_the_world_are_refused(lat, lon, axis):
    with pytest.raises(ValueError, match=axis):
        land.is_land(lat, lon)


def test_the_runs_are_cached_and_read_back(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    land._runs.cache_clear()
    try:
        computed = land._runs()
        [cached] = (tmp_path / "waitr").glob("land-runs-*.npz")
        land._runs.cache_clear()
        read = land._runs()
    finally:
        land._runs.cache_clear()
    assert cached.stat().st_size > 1_000_000
    assert np.array_equal(read.keys, computed.keys) and read.keys is not computed.keys
    assert np.array_equal(read.first, computed.first)
    assert read.lat == computed.lat and read.lon == computed.lon


def test_an_unwritable_cache_leaves_the_runs_in_memory(tmp_path, monkeypatch):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocked))
    land._runs.cache_clear()
    try:
        assert bool(land.is_land(30.5, -90.0))
    finally:
        land._runs.cache_clear()
