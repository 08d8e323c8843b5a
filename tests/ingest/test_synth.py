"""The synthetic HYCOM files: the real extracts' schema, land, determinism and live physics."""

import time

import netCDF4
import numpy as np
import pytest
import xarray as xr

from app.errors import InvalidRequestError
from app.ingest.synth import grid_lat, grid_lon, write_synthetic
from app.land import is_ocean

FIELDS = ["water_u", "water_v", "water_temp", "salinity", "surf_el"]
PACKING = {  # name: (add_offset, units, standard_name, long_name)
    "water_temp": (20.0, "degC", "sea_water_potential_temperature", "Water Temperature"),
    "salinity": (20.0, "psu", "sea_water_salinity", "Salinity"),
    "surf_el": (0.0, "m", "sea_surface_elevation", "Water Surface Elevation"),
}


def _attrs(var: netCDF4.Variable) -> dict:
    return {name: var.getncattr(name) for name in var.ncattrs()}


def _raw(path, name: str) -> np.ndarray:
    """Stored int16 values, (time, lat, lon)."""
    with netCDF4.Dataset(path) as nc:
        nc.set_auto_maskandscale(False)
        values = nc[name][:]
    return values[:, 0] if values.ndim == 4 else values


def test_schema_matches_the_real_time_series(synth_loop, hycom_dir):
    with (
        netCDF4.Dataset(hycom_dir / "gulf_of_mexico_2020-11-01-10_5h.nc4") as real,
        netCDF4.Dataset(synth_loop) as syn,
    ):
        assert syn.data_model == "NETCDF4"
        assert list(syn.dimensions) == ["time", "depth", "lat", "lon"]
        assert len(syn.dimensions["depth"]) == 1
        assert set(real.variables) <= set(syn.variables)
        assert set(syn.variables) == {"time", "depth", "lat", "lon", *FIELDS}
        assert set(real.ncattrs()) <= set(syn.ncattrs())
        assert syn.getncattr("synthetic") == "true"
        assert syn.getncattr("Conventions") == real.getncattr("Conventions")
        for name in ["time", "depth", "lat", "lon"]:
            assert syn[name].dtype == real[name].dtype == np.float64
            assert syn[name].dimensions == (name,)
            assert _attrs(syn[name]) == _attrs(real[name])
        for name in ["water_u", "water_v"]:
            assert syn[name].dimensions == real[name].dimensions == ("time", "depth", "lat", "lon")
            assert syn[name].dtype == np.int16
            assert _attrs(syn[name]) == _attrs(real[name])
            assert syn[name].filters()["shuffle"] and syn[name].filters()["zlib"]
        for name, (offset, units, standard, long_name) in PACKING.items():
            var, attrs = syn[name], _attrs(syn[name])
            dims = ("time", "lat", "lon") if name == "surf_el" else ("time", "depth", "lat", "lon")
            assert var.dimensions == dims
            assert attrs["coordinates"] == " ".join(dims) + " "
            assert var.dtype == np.int16
            assert attrs["add_offset"] == np.float32(offset)
            assert attrs["add_offset"].dtype == attrs["scale_factor"].dtype == np.float32
            assert attrs["scale_factor"] == np.float32(0.001)
            assert attrs["_FillValue"] == attrs["missing_value"] == np.int16(-30000)
            assert attrs["_FillValue"].dtype == attrs["missing_value"].dtype == np.int16
            assert (attrs["units"], attrs["standard_name"], attrs["long_name"]) == (
                units,
                standard,
                long_name,
            )
            assert var.filters()["shuffle"] and var.filters()["zlib"]


def test_decoded_values_time_and_grid(synth_loop):
    with xr.open_dataset(synth_loop) as ds:
        assert ds["water_temp"].encoding["dtype"] == np.int16
        assert ds["time"].encoding["units"] == "hours since 2000-01-01 00:00:00"
        assert ds["time"].encoding["calendar"] == "gregorian"
        assert ds["time"].values[0] == np.datetime64("2024-01-01T00:00:00")
        assert (np.diff(ds["time"].values) == np.timedelta64(24, "h")).all()
        assert ds["depth"].values.tolist() == [0.0]
        assert ds["lat"].dtype == ds["lon"].dtype == np.float64
        assert np.allclose(np.diff(ds["lat"]), 0.04, atol=1e-4)
        assert np.allclose(np.diff(ds["lon"]), 0.04, atol=1e-4)
        assert (ds["lat"].values[0], ds["lat"].values[-1]) == pytest.approx((21.0, 28.0), abs=1e-4)
        assert (ds["lon"].values[0], ds["lon"].values[-1]) == pytest.approx(
            (-90.0, -80.0), abs=1e-4
        )
        speed = np.hypot(ds["water_u"], ds["water_v"])
        assert float(np.abs(ds["water_u"]).max()) <= 3 and float(np.abs(ds["water_v"]).max()) <= 3
        assert 0 <= float(ds["water_temp"].min()) and float(ds["water_temp"].max()) <= 36
        assert 1.0 <= float(speed.max()) <= 2.0  # the Loop Current core
        assert 30 <= float(ds["salinity"].min()) and float(ds["salinity"].max()) <= 37.5


def test_grid_is_the_real_one(tmp_path, hycom_dir):
    lat, lon = grid_lat(), grid_lon()
    assert lat.size == 346 and lon.size == 541
    assert (lat[0], lat[-1], lon[0], lon[-1]) == pytest.approx((18.12, 31.92, -98.0, -76.40), 1e-6)
    with netCDF4.Dataset(hycom_dir / "gulf_of_mexico_2020-11-17_fixed_cur.nc") as real:
        # Bit for bit: a synthetic sub-box lines up with real extracts.
        assert np.array_equal(real["lat"][:], lat[:123])
        assert np.array_equal(real["lon"][:], lon[:226])
    path = write_synthetic(tmp_path / "west.nc", frames=2, region="west")
    with (
        netCDF4.Dataset(hycom_dir / "gulf_of_mexico_2020-11-17_fixed_cur_small.nc") as real,
        netCDF4.Dataset(path) as syn,
    ):
        assert np.array_equal(real["lat"][:], syn["lat"][:])
        assert np.array_equal(real["lon"][:], syn["lon"][:])


def test_land_is_fill_in_every_step_and_variable(synth_loop):
    with netCDF4.Dataset(synth_loop) as nc:
        lon2, lat2 = np.meshgrid(nc["lon"][:], nc["lat"][:])
    land = ~is_ocean(lat2, lon2)
    fill = _raw(synth_loop, "water_u") == -30000
    assert land.any() and (~fill).any()
    assert (fill == fill[0]).all()  # the same cells in every step
    assert fill[0][land].all()  # every land cell is fill (lakes may be too)
    assert fill[0].mean() < land.mean() + 0.01
    for name in FIELDS:
        assert np.array_equal(_raw(synth_loop, name) == -30000, fill), name


def test_same_arguments_same_bytes(tmp_path):
    box = {"lat_range": (24.0, 26.0), "lon_range": (-88.0, -85.0)}
    first = write_synthetic(tmp_path / "a.nc", seed=5, frames=3, **box)
    time.sleep(1.1)  # HDF5 object timestamps, if any were written, would now differ
    second = write_synthetic(tmp_path / "b.nc", seed=5, frames=3, **box)
    other = write_synthetic(tmp_path / "c.nc", seed=6, frames=3, **box)
    assert first.read_bytes() == second.read_bytes()
    assert not np.array_equal(_raw(first, "water_temp"), _raw(other, "water_temp"))
    assert not (tmp_path / "a.nc.part").exists()


@pytest.mark.parametrize("flavour", ["GOMl0.04", "GLBy0.08"])
def test_every_flavour_is_deterministic(tmp_path, flavour):
    box = {"lat_range": (24.0, 25.0), "lon_range": (-88.0, -87.0), "flavour": flavour}
    first = write_synthetic(tmp_path / "a.nc", seed=5, frames=2, **box)
    second = write_synthetic(tmp_path / "b.nc", seed=5, frames=2, **box)
    assert first.read_bytes() == second.read_bytes()
    with netCDF4.Dataset(first) as nc:
        assert f"flavour={flavour}" in nc.getncattr("history")
        assert nc.getncattr("source") == f"synthetic HYCOM {flavour}-like fields (app.ingest.synth)"


def test_the_old_eddy_drifts_west(synth_west_gulf):
    with xr.open_dataset(synth_west_gulf) as ds:
        elevation = ds["surf_el"].values
        lon = ds["lon"].values
    centres = [lon[np.unravel_index(np.nanargmax(step), step.shape)[1]] for step in elevation]
    assert all(np.diff(centres) < 0), centres
    # 9 days at 3-5 km/day is 27-45 km, about 0.3-0.5 degree of longitude at 25.5 N.
    assert 0.25 <= centres[0] - centres[-1] <= 0.6, centres


def test_events_move_between_frames(synth_loop):
    with xr.open_dataset(synth_loop) as ds:
        change = np.abs(np.diff(ds["water_temp"].values[:, 0], axis=0))
    threshold = np.nanpercentile(change, 95)
    first, last = change[0] >= threshold, change[-1] >= threshold
    assert first.sum() > 100 and last.sum() > 100
    overlap = (first & last).sum() / (first | last).sum()
    assert overlap < 0.3, overlap


def test_bad_arguments_are_refused(tmp_path):
    target = tmp_path / "x.nc"
    for kwargs in [
        {"frames": 0},
        {"hours_per_frame": 0.0},
        {"region": "pacific"},
        {"start": "yesterday"},
        {"lat_range": (40.0, 45.0)},
        {"lon_range": (-80.0, -90.0)},
        {"seed": -1},
        {"frames": 2.5},
        {"flavour": "GOMx0.04"},
    ]:
        with pytest.raises(InvalidRequestError):
            write_synthetic(target, **kwargs)
    with pytest.raises(InvalidRequestError, match="fewer than 2 points of the GLBy0.08 grid"):
        # Two GOMu0.04 longitudes, 97.96 W and 97.92 W, of which GLBy0.08 has only the second.
        write_synthetic(target, flavour="GLBy0.08", lon_range=(-97.96, -97.92))
    with pytest.raises(InvalidRequestError, match="directory does not exist"):
        write_synthetic(tmp_path / "missing" / "x.nc")
    assert not target.exists()
