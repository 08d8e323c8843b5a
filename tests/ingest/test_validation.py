"""Validation of HYCOM input: one bad file per problem, each with its own clear message or finding.

Unreadable-format problems (missing, empty, truncated, text, Git LFS pointer, corrupt files),
duplicate/decreasing/undecodable times, bad lat/lon values and the load limit are also covered in
test_hycom.py; this file holds the rest, and what is reported rather than refused.
"""

import os

import numpy as np
import pytest
import xarray as xr

from app.errors import InvalidSourceError
from app.ingest.fields import QUALITY_KEYS
from app.ingest.hycom import open_hycom, read_dataset, resample
from app.ingest.synth import write_synthetic

SERIES = "gulf_of_mexico_2020-11-01-10_5h.nc4"
HOURS_2000 = "hours since 2000-01-01 00:00:00"


@pytest.fixture(scope="module")
def reference(hycom_dir):
    """The real 5-hourly extract as the reader gives it."""
    return open_hycom(hycom_dir / SERIES)


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    """A small synthetic GOMu0.04 file with every field (temperature and salinity too)."""
    path = tmp_path_factory.mktemp("validation") / "synth.nc"
    return write_synthetic(path, seed=4, frames=3, lat_range=(24.0, 25.0), lon_range=(-87.0, -86.0))


@pytest.fixture
def synth_ds(synth) -> xr.Dataset:
    """The synthetic file in memory, decoded values, undecoded time, to edit and write back."""
    with xr.open_dataset(synth, decode_times=False) as ds:
        return ds.load()


def _expect(path, pattern: str, **kwargs) -> str:
    """The one-line message of the InvalidSourceError that opening path raises."""
    with pytest.raises(InvalidSourceError, match=pattern) as info:
        open_hycom(path, **kwargs)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    return message


def _floats(ds: xr.Dataset, *names: str) -> xr.Dataset:
    """The data set with these variables written as plain floats (no int16 packing)."""
    for name in names:
        ds[name].encoding = {}
    return ds


def _write(ds: xr.Dataset, path) -> os.PathLike:
    ds.to_netcdf(path)
    return path


def _no_findings(data) -> None:
    assert data.findings == []
    assert data.quality == dict.fromkeys(QUALITY_KEYS, 0)


# --- files ---------------------------------------------------------------------------------


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their permissions")
def test_unreadable_file(tmp_path, hycom_dir):
    path = tmp_path / "locked.nc4"
    path.write_bytes((hycom_dir / SERIES).read_bytes())
    path.chmod(0)
    _expect(path, r"cannot be read \(Permission denied\)")


def test_real_and_synthetic_files_have_no_findings(reference, synth):
    _no_findings(reference)
    _no_findings(open_hycom(synth))


# --- variables and dimensions --------------------------------------------------------------


def test_missing_variables_list_the_aliases_tried(tmp_path, series):
    path = _write(series.drop_vars(["water_u", "water_v"]), tmp_path / "no_currents.nc")
    _expect(
        path,
        "has no eastward current: tried water_u, u; no northward current: tried water_v, v; "
        "variables found: depth, lat, lon, time$",
    )
    path = _write(series.drop_vars("time"), tmp_path / "no_time.nc")
    _expect(path, "has no time axis: tried time, MT; variables found: depth, lat, lon, water_u")


def test_permuted_dims_are_transposed_with_a_note(tmp_path, series, reference):
    path = _write(series.transpose("time", "lat", "lon", "depth"), tmp_path / "depth_last.nc")
    data = open_hycom(path)
    assert data.findings == [
        "transposed water_u from (time, lat, lon, depth)",
        "transposed water_v from (time, lat, lon, depth)",
    ]
    assert data.quality["transposed_variables"] == 2
    for name in ("water_u", "water_v"):
        assert np.array_equal(data.fields[name], reference.fields[name], equal_nan=True)
    surface = series.isel(depth=0, drop=True).transpose("lon", "time", "lat")
    data = open_hycom(_write(surface, tmp_path / "surface.nc"))
    assert "transposed water_v from (lon, time, lat)" in data.findings
    assert np.array_equal(data.fields["water_v"], reference.fields["water_v"], equal_nan=True)


def test_wrong_rank_is_an_error(tmp_path, series):
    members = series.assign(water_u=series["water_u"].expand_dims(member=2))
    _expect(
        _write(members, tmp_path / "members.nc"),
        r"water_u has dims \(member, time, depth, lat, lon\), 5 of them; expected 4 "
        r"\(time, depth, lat, lon\) or 3 \(time, lat, lon\)",
    )
    flat = series.assign(water_v=series["water_v"].isel(time=0, depth=0, drop=True))
    _expect(_write(flat, tmp_path / "flat.nc"), r"water_v has dims \(lat, lon\), 2 of them")
    # A dimension that is none of the axes (lat is still there, on its own dimension).
    other = series.assign(water_u=(("time", "depth", "y", "lon"), series["water_u"].values))
    _expect(
        _write(other, tmp_path / "y.nc"),
        r"water_u has dims \(time, depth, y, lon\); expected .* in any order",
    )


def test_an_optional_field_of_wrong_dims_is_left_out_with_a_note(tmp_path, synth_ds):
    edited = synth_ds.assign(salinity=synth_ds["salinity"].isel(time=0))
    data = open_hycom(_write(edited, tmp_path / "static_salt.nc"))
    assert "salinity" not in data.fields and "water_temp" in data.fields
    assert data.findings == [
        "left out salinity: salinity has dims (depth, lat, lon); expected "
        "(time, depth, lat, lon) or (time, lat, lon), in any order"
    ]


def test_curvilinear_coordinates_are_refused(tmp_path, series):
    lon2, lat2 = np.meshgrid(series["lon"].values, series["lat"].values)
    curvilinear = series.rename({"lat": "Y", "lon": "X"}).drop_vars(["Y", "X"])
    curvilinear["Latitude"] = (("Y", "X"), lat2)
    curvilinear["Longitude"] = (("Y", "X"), lon2)
    _expect(
        _write(curvilinear, tmp_path / "curvilinear.nc"),
        r"lat has dims \(Y, X\); expected a 1-D lat axis \(a rectilinear grid\)",
    )


# --- times ---------------------------------------------------------------------------------


def _with_hours(series: xr.Dataset, hours) -> xr.Dataset:
    series = series.assign_coords(time=("time", np.asarray(hours, dtype=np.float64)))
    series["time"].attrs = {"units": HOURS_2000, "calendar": "gregorian"}
    return series


def test_a_time_gap_is_flagged(tmp_path, series, reference):
    path = _write(series.drop_isel(time=[10, 11]), tmp_path / "gap.nc")
    data = open_hycom(path)
    assert data.times.size == 42
    # 5-hourly from 2020-11-01T12Z: step 12 is 60 h in, after a 15 h gap.
    assert reference.times[12] == np.datetime64("2020-11-04T00:00:00")
    assert data.findings == ["gap of 15 h before 2020-11-04T00:00Z (median step 5 h)"]
    assert data.quality["time_gaps"] == 1


def test_many_gaps_are_counted_and_a_few_listed(tmp_path, series):
    start = float(series["time"].values[0])
    hours = start + np.concatenate([np.arange(30.0), 29.0 + 2.5 * np.arange(1, 15)])
    data = open_hycom(_write(_with_hours(series, hours), tmp_path / "gaps.nc"))
    assert data.quality["time_gaps"] == 14
    assert len(data.findings) == 6
    assert data.findings[0] == "gap of 2.5 h before 2020-11-02T19:30Z (median step 1 h)"
    assert data.findings[-1] == "and 9 more time gaps"


def test_a_single_time_step_is_valid(tmp_path, series, reference):
    data = open_hycom(_write(series.isel(time=[3]), tmp_path / "one.nc"))
    assert data.times.tolist() == [reference.times[3].item()]
    assert np.array_equal(data.fields["water_u"][0], reference.fields["water_u"][3], equal_nan=True)
    _no_findings(data)


def test_bad_time_steps_name_the_steps(tmp_path, series):
    hours = series["time"].values.copy()
    hours[10] = hours[9]
    _expect(
        _write(_with_hours(series, hours), tmp_path / "dup.nc"),
        r"has duplicate times: step 10 \(2020-11-03T09:00Z\) after 2020-11-03T09:00Z$",
    )
    hours = series["time"].values.copy()
    hours[20] = hours[18]
    _expect(
        _write(_with_hours(series, hours), tmp_path / "back.nc"),
        r"has decreasing times: step 20 \(2020-11-05T06:00Z\) after 2020-11-05T11:00Z",
    )
    series["time"].attrs["units"] = "hours since the storm"
    _expect(_write(series, tmp_path / "storm.nc"), "times cannot be decoded.*the storm")


# --- lat/lon -------------------------------------------------------------------------------


def _with_axis(series: xr.Dataset, axis: str, values) -> xr.Dataset:
    return series.assign_coords({axis: (axis, np.asarray(values, dtype=np.float64))})


def test_lat_lon_out_of_range_or_not_monotonic(tmp_path, series):
    lat, lon = series["lat"].values, series["lon"].values
    _expect(
        _write(_with_axis(series, "lat", lat + 70), tmp_path / "north.nc"),
        r"lat values outside -90..90 \(found 91..93\)",
    )
    _expect(
        _write(_with_axis(series, "lon", lon - 100), tmp_path / "west.nc"),
        r"lon values outside -180..360 \(found -198..-196\)",
    )
    bumpy = lat.copy()
    bumpy[20] = bumpy[18]
    _expect(
        _write(_with_axis(series, "lat", bumpy), tmp_path / "bumpy.nc"),
        r"lat is not strictly monotonic: 21.76 then 21.72 at index 20",
    )


def test_uneven_but_monotonic_latitudes_are_accepted(tmp_path, series):
    lat = series["lat"].values
    uneven = lat[0] + (lat - lat[0]) ** 1.1
    data = open_hycom(_write(_with_axis(series, "lat", uneven), tmp_path / "uneven.nc"))
    assert np.allclose(data.lat, uneven)


def test_longitudes_across_180_east_or_repeated_are_refused(tmp_path, series):
    across = 179.0 + 0.04 * np.arange(series.sizes["lon"])
    _expect(
        _write(_with_axis(series, "lon", across), tmp_path / "across.nc"),
        "lon crosses 180 degrees east without going round the globe",
    )
    circle = np.linspace(0.0, 360.0, series.sizes["lon"])
    _expect(
        _write(_with_axis(series, "lon", circle), tmp_path / "circle.nc"),
        r"lon repeats a longitude once 0..360 is read as -180..180",
    )


# --- units and packing ---------------------------------------------------------------------


def test_kelvin_and_centimetres_per_second_are_converted(tmp_path, synth, synth_ds):
    expected = open_hycom(synth)
    edited = _floats(synth_ds, "water_temp", "water_u")
    edited["water_temp"] = edited["water_temp"] + 273.15
    edited["water_temp"].attrs["units"] = "K"
    edited["water_u"] = edited["water_u"] * 100.0
    edited["water_u"].attrs["units"] = "cm s-1"
    data = open_hycom(_write(edited, tmp_path / "units.nc"))
    assert data.findings == [
        "converted water_u from cm s-1 to m/s",
        "converted water_temp from K to degC",
    ]
    assert data.quality["converted_units"] == 2
    assert np.allclose(
        data.fields["water_temp"], expected.fields["water_temp"], atol=1e-4, equal_nan=True
    )
    assert np.allclose(
        data.fields["water_u"], expected.fields["water_u"], atol=1e-6, equal_nan=True
    )
    assert np.array_equal(data.ocean, expected.ocean)


@pytest.mark.parametrize("lazy", [False, True], ids=["loaded", "lazy"])
def test_a_data_set_held_in_memory_is_converted_once_and_left_as_it_was(synth, synth_ds, lazy):
    expected = open_hycom(synth)
    edited = _floats(synth_ds, "water_temp", "water_u").load()
    edited["water_temp"] = edited["water_temp"] + 273.15
    edited["water_temp"].attrs["units"] = "K"
    edited["water_u"] = edited["water_u"] * 100.0
    edited["water_u"].attrs["units"] = "cm s-1"
    before = edited.copy(deep=True)
    data = read_dataset(edited, "in memory", lazy=lazy)
    for _ in range(2):  # read twice: the same values each time
        temp = np.asarray(data.fields["water_temp"])
        assert np.allclose(temp, expected.fields["water_temp"], atol=1e-4, equal_nan=True)
        u = np.asarray(data.fields["water_u"])
        assert np.allclose(u, expected.fields["water_u"], atol=1e-6, equal_nan=True)
    assert edited.identical(before)


def test_unknown_units_are_an_error(tmp_path, series, synth_ds):
    series["water_v"].attrs["units"] = "knots"
    _expect(
        _write(series, tmp_path / "knots.nc"),
        r"water_v has units 'knots', which cannot be converted to m/s; use m/s or cm/s",
    )
    synth_ds["water_temp"].attrs["units"] = "degF"
    _expect(
        _write(synth_ds, tmp_path / "degF.nc"),
        "water_temp has units 'degF'.* to degC; use degC or K",
    )


def test_missing_units_are_read_as_standard_with_a_note(tmp_path, series, reference):
    del series["water_u"].attrs["units"]
    data = open_hycom(_write(series, tmp_path / "no_units.nc"))
    assert data.findings == ["water_u has no units attribute; read as m/s"]
    assert np.array_equal(data.fields["water_u"], reference.fields["water_u"], equal_nan=True)


def test_integers_without_packing_are_an_error(tmp_path, series):
    raw = (series["water_u"] * 1000).fillna(-30000).astype(np.int16)
    series["water_u"] = raw
    series["water_u"].encoding = {"_FillValue": np.int16(-30000)}
    _expect(
        _write(series, tmp_path / "unpacked.nc"),
        "water_u is stored as int16 without scale_factor or add_offset, so the units of its "
        "values cannot be known",
    )
    series["water_u"].encoding = {}
    _expect(_write(series, tmp_path / "no_fill.nc"), "water_u is stored as int16 without")


def test_packed_data_opened_elsewhere_without_decoding_is_unpacked(hycom_dir, reference):
    with xr.open_dataset(hycom_dir / SERIES, mask_and_scale=False, decode_times=False) as ds:
        assert ds["water_u"].dtype == np.int16
        data = read_dataset(ds, "raw")
    assert np.array_equal(data.fields["water_u"], reference.fields["water_u"], equal_nan=True)
    assert np.array_equal(data.ocean, reference.ocean)


# --- values --------------------------------------------------------------------------------


def test_fill_nan_and_infinities_are_masked(tmp_path, series, reference):
    ocean = np.argwhere(reference.ocean)
    (r1, c1), (r2, c2), (r3, c3) = ocean[0], ocean[10], ocean[20]
    edited = _floats(series, "water_u", "water_v")
    u = edited["water_u"].values
    u[5, 0, r1, c1] = np.inf
    u[6, 0, r1, c1] = -np.inf
    u[7, 0, r2, c2] = -999.0  # this file's own fill value
    edited["water_v"].values[8, 0, r3, c3] = np.nan
    edited["water_u"].encoding = {"_FillValue": np.float32(-999.0)}
    data = open_hycom(_write(edited, tmp_path / "holes.nc"))
    assert data.quality["masked_infinite"] == 2
    assert "2 water_u values infinite, masked" in data.findings
    # The fill and the NaN are fill in one step only: the land mask changed there.
    assert data.quality["land_mask_changes"] == 2
    assert data.quality["masked_out_of_bounds"] == 0  # -999 was read as fill, not as a value
    for row, col in [(r1, c1), (r2, c2), (r3, c3)]:
        assert not data.ocean[row, col]
        assert np.isnan(data.fields["water_u"][:, row, col]).all()
    assert data.ocean.sum() == reference.ocean.sum() - 3


def test_values_out_of_physical_bounds_are_masked_and_counted(tmp_path, series, reference):
    ocean = np.argwhere(reference.ocean)
    u, v = series["water_u"].values, series["water_v"].values
    for row, col in ocean[:3]:
        u[2, 0, row, col] = 3.5
    for row, col in ocean[3:5]:
        v[4, 0, row, col] = -4.0
    u[9, 0, ocean[5][0], ocean[5][1]] = 2.99  # strong, but within bounds
    data = open_hycom(_write(series, tmp_path / "spikes.nc"))
    assert data.findings == [
        "3 water_u values above 3 m/s masked",
        "2 water_v values below -3 m/s masked",
    ]
    assert data.quality["masked_out_of_bounds"] == 5
    assert data.ocean.sum() == reference.ocean.sum() - 5  # a bad current makes its cell land
    assert data.fields["water_u"][9, ocean[5][0], ocean[5][1]] == pytest.approx(2.99)


def test_temperature_and_salinity_out_of_bounds(tmp_path, synth, synth_ds):
    expected = open_hycom(synth)
    ocean = np.argwhere(expected.ocean)
    temp, salt = synth_ds["water_temp"].values, synth_ds["salinity"].values
    (r0, c0), (r1, c1), (r2, c2) = ocean[0], ocean[1], ocean[2]
    temp[1, 0, r0, c0] = 40.0
    salt[0, 0, r1, c1] = 46.0
    salt[2, 0, r2, c2] = -1.0
    data = open_hycom(_write(synth_ds, tmp_path / "hot_salty.nc"))
    assert data.findings == [
        "1 water_temp value above 36 degC masked",
        "1 salinity value above 45 psu masked",
        "1 salinity value below 0 psu masked",
    ]
    assert data.quality["masked_out_of_bounds"] == 3
    # Only that step's value goes: the cell stays sea, its currents untouched.
    assert np.array_equal(data.ocean, expected.ocean)
    assert np.isnan(data.fields["water_temp"][1, r0, c0])
    assert np.isfinite(data.fields["water_temp"][[0, 2], r0, c0]).all()
    assert np.isnan(data.fields["salinity"][0, r1, c1]) and np.isnan(
        data.fields["salinity"][2, r2, c2]
    )


def test_a_land_mask_that_changes_over_time_is_reported(tmp_path, series, reference):
    cells = np.argwhere(reference.ocean)[::100][:12]
    for row, col in cells:
        series["water_u"].values[3:6, 0, row, col] = np.nan  # written back as the -30000 fill
    data = open_hycom(_write(series, tmp_path / "drying.nc"))
    assert data.quality["land_mask_changes"] == 12
    assert data.findings == [
        "land mask changes over time in 12 cells (fill in some steps, not all): "
        "treated as land in every step"
    ]
    for row, col in cells:
        assert not data.ocean[row, col]
        assert np.isnan(data.fields["water_v"][:, row, col]).all()
    assert data.ocean.sum() == reference.ocean.sum() - 12


def test_an_all_fill_time_step_is_an_error(tmp_path, series):
    series["water_u"].values[7] = np.nan
    _expect(
        _write(series, tmp_path / "blank_u.nc"),
        r"time step 7 \(2020-11-02T23:00Z\) is all fill: water_u has no value in any cell",
    )
    series["water_v"].values[7] = np.nan
    _expect(
        _write(series, tmp_path / "blank.nc"),
        r"time step 7 \(2020-11-02T23:00Z\) is all fill: water_u and water_v have no value",
    )


def test_resample_carries_findings_and_quality(tmp_path, series):
    data = open_hycom(_write(series.drop_isel(time=[10, 11]), tmp_path / "gap.nc"))
    daily = resample(data, 24.0)
    assert daily.times.size < data.times.size
    assert daily.findings == data.findings and daily.findings is not data.findings
    assert daily.quality == data.quality and daily.quality["time_gaps"] == 1
    assert daily.flavour == data.flavour == "GOMu0.04"
