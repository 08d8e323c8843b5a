"""The HYCOM reader on the real extracts, on synthetic files, and on every kind of bad input."""

import shutil

import netCDF4
import numpy as np
import pytest
import xarray as xr

from app.errors import InvalidRequestError, InvalidSourceError
from app.ingest.fields import available_event_variables, default_event_variable, event_field
from app.ingest.hycom import open_hycom

REAL = {  # file: (steps, lat, lon, first time, last time)
    "gulf_of_mexico_2020-11-17_fixed_cur_small.nc": (1, 51, 51, "2020-11-17T11", "2020-11-17T11"),
    "gulf_of_mexico_2020-11-17_fixed_cur.nc": (1, 123, 226, "2020-11-17T11", "2020-11-17T11"),
    "gulf_of_mexico_2020-11-01-10_5h.nc4": (44, 51, 51, "2020-11-01T12", "2020-11-10T11"),
}


def _raw_surface_fill(path) -> np.ndarray:
    """Cells that are fill at depth 0 in any step, straight from the int16 on disk."""
    with netCDF4.Dataset(path) as nc:
        nc.set_auto_maskandscale(False)
        return (nc["water_u"][:, 0] == -30000).any(axis=0) | (nc["water_v"][:, 0] == -30000).any(
            axis=0
        )


@pytest.mark.parametrize("name", REAL)
def test_real_extracts_open(hycom_dir, name):
    steps, n_lat, n_lon, first, last = REAL[name]
    data = open_hycom(hycom_dir / name)
    assert set(data.fields) == {"water_u", "water_v"}
    for values in data.fields.values():
        assert values.shape == (steps, n_lat, n_lon)
        assert values.dtype == np.float32
    assert data.times.dtype == np.dtype("datetime64[s]")
    assert data.times[0] == np.datetime64(first, "s") and data.times[-1] == np.datetime64(last, "s")
    assert data.depth_m == 0.0
    assert data.lat.dtype == data.lon.dtype == np.float64
    assert data.lat[0] == pytest.approx(21.0 if n_lat == 51 else 18.12, abs=1e-5)
    assert data.lon[0] == -98.0 and (np.diff(data.lat) > 0).all() and (np.diff(data.lon) > 0).all()
    # The mask is what the file says: land is fill in every step, the rest is ocean.
    assert np.array_equal(data.ocean, ~_raw_surface_fill(hycom_dir / name))
    assert not data.ocean[0, 0]  # Mexico at 21N (18.12N) 98W
    assert data.ocean[-1, -1]  # open Gulf at 23N 96W (89W)
    assert 0.5 < data.ocean.mean() < 0.9
    for values in data.fields.values():
        assert np.isfinite(values[:, data.ocean]).all()
        assert np.isnan(values[:, ~data.ocean]).all()
        assert np.nanmax(np.abs(values)) < 2.0  # m/s
    assert data.attrs["institution"] == "Naval Oceanographic Office"
    assert default_event_variable(data) == "current_speed"
    assert available_event_variables(data) == ["water_u", "water_v", "current_speed"]


def test_real_series_times_are_rounded_five_hourly(hycom_dir):
    data = open_hycom(hycom_dir / "gulf_of_mexico_2020-11-01-10_5h.nc4")
    assert (np.diff(data.times) == np.timedelta64(5, "h")).all()
    assert np.datetime64("2020-11-01T17:00:00") in data.times  # float hours off by ~1e-10 h


def test_depth_level_selection(hycom_dir):
    path = hycom_dir / "gulf_of_mexico_2020-11-17_fixed_cur_small.nc"
    data = open_hycom(path, depth_index=5)
    assert data.depth_m == 10.0
    with xr.open_dataset(path) as ds:
        expected = ds["water_u"].isel(depth=5).values
    assert np.array_equal(np.isfinite(data.fields["water_u"]), np.isfinite(expected))
    assert np.allclose(data.fields["water_u"], expected, equal_nan=True)
    assert data.ocean.sum() <= open_hycom(path).ocean.sum()  # fewer wet cells at 10 m
    with pytest.raises(InvalidSourceError, match="depth_index 40 is out of range.*40 depth"):
        open_hycom(path, depth_index=40)
    with pytest.raises(InvalidSourceError, match="depth_index -1 is out of range"):
        open_hycom(path, depth_index=-1)


def test_event_variables_of_real_data(hycom_dir):
    path = hycom_dir / "gulf_of_mexico_2020-11-01-10_5h.nc4"
    data = open_hycom(path, event_variable="current_speed")
    speed = event_field(data, "current_speed")
    assert speed.shape == (44, 51, 51)
    assert np.allclose(
        speed, np.hypot(data.fields["water_u"], data.fields["water_v"]), equal_nan=True
    )
    assert 0.5 < np.nanmax(speed) < 2.0  # some hazard cells (>= 0.5 m/s)
    assert event_field(data, "water_u") is data.fields["water_u"]
    with pytest.raises(InvalidSourceError, match=r"'water_temp' is not in the file.*current_speed"):
        open_hycom(path, event_variable="water_temp")
    with pytest.raises(InvalidRequestError, match="water_u, water_v, current_speed"):
        event_field(data, "salinity")


def test_synthetic_file_opens(synth_loop):
    data = open_hycom(synth_loop, event_variable="salinity")
    assert list(data.fields) == ["water_u", "water_v", "water_temp", "salinity", "surf_el"]
    assert all(v.shape == (8, 176, 251) for v in data.fields.values())
    assert data.times[0] == np.datetime64("2024-01-01T00:00:00")
    assert data.attrs["synthetic"] == "true"
    assert default_event_variable(data) == "water_temp"
    assert available_event_variables(data)[-1] == "current_speed"
    assert 0.2 < data.ocean.mean() < 0.9
    temp = event_field(data, "water_temp")
    assert np.nanmin(temp) > 0 and np.nanmax(temp) < 36


def test_descending_lat_and_0_360_lon_are_normalised(tmp_path, series, hycom_dir):
    reference = open_hycom(hycom_dir / "gulf_of_mexico_2020-11-01-10_5h.nc4")
    flipped = series.isel(lat=slice(None, None, -1))
    flipped["lon"] = flipped["lon"] + 360.0
    flipped["lon"].attrs = series["lon"].attrs
    flipped.to_netcdf(tmp_path / "flipped.nc")
    data = open_hycom(tmp_path / "flipped.nc")
    assert np.array_equal(data.lat, reference.lat)
    assert np.allclose(data.lon, reference.lon)
    assert np.array_equal(data.ocean, reference.ocean)
    assert np.array_equal(data.fields["water_v"], reference.fields["water_v"], equal_nan=True)


def test_surface_only_variables(tmp_path, series):
    # (time, lat, lon) fields without a depth axis are accepted as the surface.
    series.isel(depth=0, drop=True).to_netcdf(tmp_path / "surface.nc")
    data = open_hycom(tmp_path / "surface.nc")
    assert data.fields["water_u"].shape == (44, 51, 51) and data.depth_m == 0.0
    with pytest.raises(InvalidSourceError, match="no depth axis"):
        open_hycom(tmp_path / "surface.nc", depth_index=1)


def test_load_limit(hycom_dir):
    with pytest.raises(InvalidSourceError, match="more than max_load_bytes"):
        open_hycom(hycom_dir / "gulf_of_mexico_2020-11-01-10_5h.nc4", max_load_bytes=100_000)


# --- bad inputs ------------------------------------------------------------------------------


def _expect(path, pattern: str, **kwargs) -> InvalidSourceError:
    with pytest.raises(InvalidSourceError, match=pattern) as info:
        open_hycom(path, **kwargs)
    message = str(info.value)
    assert str(path) in message and "\n" not in message
    return info.value


def test_missing_file_and_directory(tmp_path):
    _expect(tmp_path / "nope.nc", "file not found")
    _expect(tmp_path, "is a directory")


def test_empty_file(tmp_path):
    (tmp_path / "empty.nc").touch()
    _expect(tmp_path / "empty.nc", r"empty \(0 bytes\)")


def test_truncated_copy_of_a_real_file(tmp_path, hycom_dir):
    data = (hycom_dir / "gulf_of_mexico_2020-11-01-10_5h.nc4").read_bytes()
    for size in (len(data) // 2, len(data) - 1, 4096, 100):
        path = tmp_path / f"cut{size}.nc4"
        path.write_bytes(data[:size])
        _expect(path, "truncated")


def test_truncated_netcdf3_file(tmp_path, series):
    series.to_netcdf(tmp_path / "full.nc", format="NETCDF3_CLASSIC")
    data = (tmp_path / "full.nc").read_bytes()
    (tmp_path / "cut.nc").write_bytes(data[: len(data) // 2])
    assert open_hycom(tmp_path / "full.nc").fields["water_u"].shape == (44, 51, 51)
    _expect(tmp_path / "cut.nc", "truncated")


def test_text_and_lfs_pointer(tmp_path):
    (tmp_path / "notes.nc").write_text("lat,lon,u\n21.0,-98.0,0.1\n")
    _expect(tmp_path / "notes.nc", "not a netCDF/HDF5 file.*text")
    (tmp_path / "noise.nc").write_bytes(bytes(range(200, 256)) * 4)
    _expect(tmp_path / "noise.nc", "not a netCDF/HDF5 file")
    (tmp_path / "lfs.nc4").write_text(
        "version https://git-lfs.github.com/spec/v1\n"
        "oid sha256:4d7a214614ab2935c943f9e0ff69d22eadbb8f32b1258daaa5e2ca24d17e2393\n"
        "size 253756\n"
    )
    _expect(tmp_path / "lfs.nc4", "Git LFS pointer")


def test_corrupt_hdf5_body(tmp_path, hycom_dir):
    data = bytearray((hycom_dir / "gulf_of_mexico_2020-11-01-10_5h.nc4").read_bytes())
    data[200:4000] = bytes(3800)
    (tmp_path / "corrupt.nc4").write_bytes(bytes(data))
    _expect(tmp_path / "corrupt.nc4", "cannot|truncated|corrupt")


def test_missing_currents_name_the_aliases_tried_and_what_was_found(tmp_path, series, hycom_dir):
    series.drop_vars("water_u").to_netcdf(tmp_path / "no_u.nc")
    _expect(
        tmp_path / "no_u.nc",
        "has no eastward current: tried water_u, u; "
        "variables found: depth, lat, lon, time, water_v",
    )
    # GOMl0.04's names are read (they were refused before the flavours were supported).
    series.rename({"water_u": "u", "water_v": "v"}).to_netcdf(tmp_path / "old.nc")
    data = open_hycom(tmp_path / "old.nc")
    reference = open_hycom(hycom_dir / "gulf_of_mexico_2020-11-01-10_5h.nc4")
    assert data.flavour == "GOMl0.04" and set(data.fields) == {"water_u", "water_v"}
    assert np.array_equal(data.fields["water_u"], reference.fields["water_u"], equal_nan=True)


def test_wrong_dims(tmp_path, series, hycom_dir):
    # A permutation of the standard dims is transposed, and noted.
    series.transpose("time", "depth", "lon", "lat").to_netcdf(tmp_path / "swapped.nc")
    data = open_hycom(tmp_path / "swapped.nc")
    reference = open_hycom(hycom_dir / "gulf_of_mexico_2020-11-01-10_5h.nc4")
    assert np.array_equal(data.fields["water_v"], reference.fields["water_v"], equal_nan=True)
    assert "transposed water_u from (time, depth, lon, lat)" in data.findings
    series.isel(time=0).to_netcdf(tmp_path / "no_time.nc")
    _expect(tmp_path / "no_time.nc", r"water_u has dims \(depth, lat, lon\)")


def test_event_variable_with_wrong_dims(tmp_path, series):
    series["bathymetry"] = series["water_u"].isel(time=0, depth=0, drop=True)
    series.to_netcdf(tmp_path / "bathy.nc")
    data = open_hycom(tmp_path / "bathy.nc")
    assert "bathymetry" not in data.fields
    _expect(tmp_path / "bathy.nc", r"bathymetry has dims \(lat, lon\)", event_variable="bathymetry")


def _with_times(tmp_path, series, name: str, values, **attrs):
    series = series.assign_coords(time=("time", np.asarray(values, dtype=np.float64)))
    series["time"].attrs = {"units": "hours since 2000-01-01 00:00:00", "calendar": "gregorian"}
    series["time"].attrs.update(attrs)
    series.to_netcdf(tmp_path / name)
    return tmp_path / name


def test_bad_times(tmp_path, series):
    hours = series["time"].values.copy()
    duplicate = hours.copy()
    duplicate[10] = duplicate[9]
    _expect(_with_times(tmp_path, series, "dup.nc", duplicate), "duplicate times: step 10")
    _expect(_with_times(tmp_path, series, "desc.nc", hours[::-1]), "decreasing times: step 1")
    shuffled = hours.copy()
    shuffled[[3, 4]] = shuffled[[4, 3]]
    _expect(_with_times(tmp_path, series, "swap.nc", shuffled), "decreasing times")
    _expect(
        _with_times(tmp_path, series, "units.nc", hours, units="furlongs since Tuesday"),
        "times cannot be decoded.*furlongs since Tuesday",
    )
    _expect(_with_times(tmp_path, series, "nounits.nc", hours, units=""), "times cannot be decoded")
    nan = hours.copy()
    nan[5] = np.nan
    _expect(_with_times(tmp_path, series, "nat.nc", nan), "missing")
    # Float hours a hair off the full hour still come out on the second.
    close = hours + 1e-9
    data = open_hycom(_with_times(tmp_path, series, "close.nc", close))
    assert data.times[1] == np.datetime64("2020-11-01T17:00:00")


def _with_coord(tmp_path, series, name: str, axis: str, values):
    changed = series.assign_coords({axis: (axis, np.asarray(values, dtype=np.float64))})
    changed.to_netcdf(tmp_path / name)
    return tmp_path / name


def test_bad_lat_lon(tmp_path, series):
    lat, lon = series["lat"].values, series["lon"].values
    swapped = lat.copy()
    swapped[[7, 8]] = swapped[[8, 7]]
    _expect(_with_coord(tmp_path, series, "lat_swap.nc", "lat", swapped), "lat is not strictly")
    repeated = lon.copy()
    repeated[3] = repeated[2]
    _expect(_with_coord(tmp_path, series, "lon_rep.nc", "lon", repeated), "lon is not strictly")
    _expect(_with_coord(tmp_path, series, "lat_far.nc", "lat", lat + 80), "lat values .* -90..90")
    _expect(_with_coord(tmp_path, series, "lon_far.nc", "lon", lon + 500), "lon values .*-180..360")
    holes = lat.copy()
    holes[0] = np.nan
    _expect(_with_coord(tmp_path, series, "lat_nan.nc", "lat", holes), "lat values are missing")
    series.drop_vars("lat").to_netcdf(tmp_path / "no_lat.nc")
    _expect(tmp_path / "no_lat.nc", "has no latitude: tried lat, Latitude")


def test_axis_names_match_in_any_case(tmp_path, series):
    renamed = series.rename({"lat": "latitude", "lon": "LONGITUDE"})
    renamed.to_netcdf(tmp_path / "cased.nc")
    data = open_hycom(tmp_path / "cased.nc")
    assert np.array_equal(data.lat, series["lat"].values)
    assert np.array_equal(data.lon, series["lon"].values)


def test_all_land(tmp_path, series):
    series["water_u"][:] = np.nan
    series.to_netcdf(tmp_path / "land.nc")
    _expect(tmp_path / "land.nc", "no ocean cell")


def test_a_copy_keeps_working(tmp_path, hycom_dir):
    # The path is only read: a copy under another name opens the same.
    copy = tmp_path / "copy.nc"
    shutil.copy(hycom_dir / "gulf_of_mexico_2020-11-17_fixed_cur_small.nc", copy)
    assert open_hycom(str(copy)).source == str(copy)
