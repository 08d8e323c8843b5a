"""Every HYCOM flavour: synthetic files in each layout, read back to the same normalised data.

Also through open_source: subsets and folder merges of each flavour give the same data as GOMu0.04.
"""

from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr

from app.errors import InvalidRequestError, InvalidSourceError
from app.ingest.hycom import (
    FIELD_NAMES,
    FLAVOURS,
    QUALITY_KEYS,
    flavour_of,
    normalise_names,
    open_hycom,
    read_dataset,
)
from app.ingest.products import IngestOptions, build_products
from app.ingest.sources import open_source
from app.ingest.synth import mercator_lat, write_synthetic

# The Florida Straits: the Loop Current's exit at full speed, with Cuba and the Keys as land.
BOX = {"lat_range": (23.0, 25.5), "lon_range": (-83.0, -80.0)}
SCENE = {"seed": 1, "frames": 3, "hours_per_frame": 12.0, "start": "2024-03-01T06:00:00"}
GOML_FILE_NAMES = {"u", "v", "temperature", "salinity", "ssh"}
# Inside BOX in space, the last two of SCENE's three steps in time.
SUBSET = {
    "lat_range": (23.5, 24.5),
    "lon_range": (-82.5, -81.0),
    "start": "2024-03-01T18:00",
    "end": "2024-03-02T06:00",
}
SUBSET_TIMES = ["2024-03-01T18:00:00", "2024-03-02T06:00:00"]


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict:
    """One file of each flavour, of the same scene and box."""
    folder = tmp_path_factory.mktemp("flavours")
    return {
        flavour: write_synthetic(folder / f"{flavour}.nc", flavour=flavour, **SCENE, **BOX)
        for flavour in FLAVOURS
    }


@pytest.fixture(scope="module")
def opened(files) -> dict:
    """Each flavour's file opened by the reader."""
    return {flavour: open_hycom(path) for flavour, path in files.items()}


def _attrs(var: netCDF4.Variable) -> dict:
    return {name: var.getncattr(name) for name in var.ncattrs()}


def _assert_every_other_longitude(glby, gomu) -> None:
    """glby holds gomu's values, exactly, on every other one of gomu's longitudes."""
    cols = np.abs(gomu.lon[None, :] - glby.lon[:, None]).argmin(axis=1)
    assert np.allclose(gomu.lon[cols], glby.lon, atol=1e-3)
    assert np.array_equal(np.diff(cols), np.full(cols.size - 1, 2))
    assert np.allclose(gomu.lat, glby.lat, atol=1e-5)
    assert np.array_equal(glby.times, gomu.times)
    assert np.array_equal(gomu.ocean[:, cols], glby.ocean)
    for name in FIELD_NAMES:
        assert np.array_equal(gomu.fields[name][:, :, cols], glby.fields[name], equal_nan=True)


def _assert_interpolated_in_latitude(goml, gomu) -> None:
    """goml holds gomu's values interpolated linearly to its Mercator latitudes (NaN: land)."""
    assert np.array_equal(gomu.lon, goml.lon)
    assert np.array_equal(goml.times, gomu.times)
    rows = np.clip(np.searchsorted(gomu.lat, goml.lat, side="right") - 1, 0, gomu.lat.size - 2)
    weights = (goml.lat - gomu.lat[rows]) / (gomu.lat[rows + 1] - gomu.lat[rows])
    assert (weights >= 0).all() and (weights <= 1).all()  # gomu's rows bracket every goml row
    for name in FIELD_NAMES:
        below, above = gomu.fields[name][:, rows], gomu.fields[name][:, rows + 1]
        expected = below + weights[None, :, None] * (above - below)
        got = goml.fields[name]
        assert np.array_equal(np.isnan(expected), np.isnan(got)), name
        # GOMu0.04 packs to 0.001; GOMl0.04 stores float32.
        assert np.nanmax(np.abs(expected - got)) < 1.1e-3, name


def _within(values: np.ndarray, bounds: tuple[float, float]) -> np.ndarray:
    """The values inside bounds, with the float32 slack a subset allows."""
    low, high = bounds
    return values[(values >= low - 1e-4) & (values <= high + 1e-4)]


def _assert_same_data(got, want) -> None:
    """Two HycomData hold the same flavour, grid, times and values."""
    assert got.flavour == want.flavour
    assert np.array_equal(got.lat, want.lat) and np.array_equal(got.lon, want.lon)
    assert np.array_equal(got.times, want.times)
    assert np.array_equal(got.ocean, want.ocean)
    assert list(got.fields) == list(want.fields)
    for name, values in want.fields.items():
        assert np.array_equal(got.fields[name], values, equal_nan=True), name


def _split_steps(path: Path, flavour: str, folder: Path) -> list[Path]:
    """One file per step of a flavour's file, in its own layout, named against time order."""
    folder.mkdir()
    time_axis = "MT" if flavour == "GOMl0.04" else "time"
    # Undecoded: GLBy0.08's tau cannot be decoded, and the files keep their stored times.
    with xr.open_dataset(path, decode_times=False) as ds:
        steps = ds.sizes[time_axis]
        paths = [folder / f"step{steps - i}.nc" for i in range(steps)]
        for i, out in enumerate(paths):
            ds.isel({time_axis: [i]}).to_netcdf(out)
    return paths


def test_gomu_layout_is_the_real_one(files):
    with netCDF4.Dataset(files["GOMu0.04"]) as nc:
        assert list(nc.dimensions) == ["time", "depth", "lat", "lon"]
        assert set(nc.variables) == {"time", "depth", "lat", "lon", *FIELD_NAMES}
        assert nc["water_u"].dtype == np.int16 and nc["water_u"].getncattr("_FillValue") == -30000


def test_goml_layout(files):
    with netCDF4.Dataset(files["GOMl0.04"]) as nc:
        assert list(nc.dimensions) == ["MT", "Depth", "Latitude", "Longitude"]
        assert set(nc.variables) == {"MT", "Depth", "Latitude", "Longitude", *GOML_FILE_NAMES}
        assert nc["MT"].getncattr("units") == "days since 1900-12-31 00:00:00"
        assert nc["ssh"].dimensions == ("MT", "Latitude", "Longitude")
        for name in GOML_FILE_NAMES:
            var = nc[name]
            assert var.dtype == np.float32
            assert var.getncattr("_FillValue") == np.float32(1.2676506e30)
            assert "scale_factor" not in var.ncattrs()
        nc.set_auto_maskandscale(False)
        lat = nc["Latitude"][:]
        land = nc["u"][0, 0] == np.float32(1.2676506e30)
        # Mercator spacing: each step is 0.04 degree of longitude times cos(latitude).
        steps = np.diff(lat)
        assert steps.max() - steps.min() > 5e-4  # not uniform
        mid = np.radians((lat[1:] + lat[:-1]) / 2)
        assert np.allclose(steps, 0.04 * np.cos(mid), rtol=1e-4)
        assert lat[0] == 23.0 and lat[-1] <= 25.5
        assert land.any() and not land.all()
        assert (nc["temperature"][:, 0][:, land] == np.float32(1.2676506e30)).all()


def test_glby_layout(files):
    with netCDF4.Dataset(files["GLBy0.08"]) as nc:
        assert list(nc.dimensions) == ["time", "depth", "lat", "lon"]
        assert set(nc.variables) == {"time", "tau", "depth", "lat", "lon", *FIELD_NAMES}
        lon = nc["lon"][:]
        assert 277.0 <= lon.min() and lon.max() <= 280.0  # 83 W .. 80 W as degrees east
        assert np.allclose(np.diff(lon), 0.08)
        assert np.allclose(np.diff(nc["lat"][:]), 0.04)
        assert nc["tau"].getncattr("units") == "hours since analysis"
        assert nc["tau"][:].tolist() == [0.0, 12.0, 24.0]
        assert nc["water_temp"].dtype == np.int16
        assert nc["water_temp"].getncattr("add_offset") == np.float32(20.0)


def test_glby_breaks_whole_file_time_decoding_but_opens(files, opened):
    with pytest.raises(ValueError, match="hours since analysis"):
        xr.open_dataset(files["GLBy0.08"])
    assert opened["GLBy0.08"].times[0] == np.datetime64("2024-03-01T06:00:00")


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_each_flavour_opens_normalised(opened, flavour):
    data = opened[flavour]
    assert data.flavour == flavour
    assert list(data.fields) == list(FIELD_NAMES)
    assert data.times.tolist() == opened["GOMu0.04"].times.tolist()
    assert data.times[-1] == np.datetime64("2024-03-02T06:00:00")
    assert data.depth_m == 0.0
    assert (np.diff(data.lat) > 0).all() and (np.diff(data.lon) > 0).all()
    assert -180.0 <= data.lon[0] and data.lon[-1] <= 180.0
    assert data.lon[0] == pytest.approx(-83.0, abs=0.081)  # GLBy0.08 starts at 82.96 W
    assert data.lon[-1] == pytest.approx(-80.0, abs=0.081)
    assert 0.7 < data.ocean.mean() < 0.99
    for values in data.fields.values():
        assert values.shape == (3, data.lat.size, data.lon.size)
        assert np.isfinite(values[:, data.ocean]).all()
        assert np.isnan(values[:, ~data.ocean]).all()
    # Units: m/s (the Florida Current peaks above 1 m/s) and degC (winter Gulf water).
    speed = np.hypot(data.fields["water_u"], data.fields["water_v"])
    assert 1.0 < np.nanmax(speed) < 2.5
    assert 18.0 < np.nanmin(data.fields["water_temp"]) < np.nanmax(data.fields["water_temp"]) < 30
    assert data.findings == []
    assert data.quality == dict.fromkeys(QUALITY_KEYS, 0)


def test_glby_values_are_gomu_values_on_every_other_longitude(opened):
    _assert_every_other_longitude(opened["GLBy0.08"], opened["GOMu0.04"])


def test_goml_values_are_gomu_values_on_mercator_latitudes(opened):
    gomu, goml = opened["GOMu0.04"], opened["GOMl0.04"]
    assert goml.lat.size > gomu.lat.size  # Mercator steps are shorter than 0.04 degree here
    _assert_interpolated_in_latitude(goml, gomu)


def test_read_dataset_accepts_each_flavour_opened_elsewhere(files, opened):
    for flavour, path in files.items():
        with xr.open_dataset(path, decode_times=False) as ds:
            data = read_dataset(ds, str(path))
        assert data.flavour == flavour
        for name in FIELD_NAMES:
            assert np.array_equal(data.fields[name], opened[flavour].fields[name], equal_nan=True)


def test_goml_missing_variable_names_the_aliases(tmp_path, files):
    with xr.open_dataset(files["GOMl0.04"], decode_times=False) as ds:
        ds.drop_vars(["v", "Latitude"]).to_netcdf(tmp_path / "no_v.nc")
    message = (
        "has no latitude: tried lat, Latitude; no northward current: tried water_v, v; "
        "variables found: Depth, Longitude, MT, salinity, ssh, temperature, u"
    )
    with pytest.raises(InvalidSourceError) as info:
        open_hycom(tmp_path / "no_v.nc")
    assert message in str(info.value)
    # A subset looks for the same names, so it fails the same way (not on a missing "lat").
    with pytest.raises(InvalidSourceError) as info:
        open_source(str(tmp_path / "no_v.nc"), lat_range=(23.5, 24.5))
    assert message in str(info.value)


def test_coordinates_on_dimensions_of_other_names(tmp_path, files, opened):
    # Latitude(Y), Longitude(X), fields (MT, Depth, Y, X): the axes take the coordinates' names.
    with xr.open_dataset(files["GOMl0.04"], decode_times=False) as ds:
        ds.swap_dims({"Latitude": "Y", "Longitude": "X"}).to_netcdf(tmp_path / "yx.nc")
    data = open_hycom(tmp_path / "yx.nc")
    assert np.array_equal(data.lat, opened["GOMl0.04"].lat)
    expected = opened["GOMl0.04"].fields["surf_el"]
    assert np.array_equal(data.fields["surf_el"], expected, equal_nan=True)


def test_global_longitudes_0_360_are_reordered_to_ascend(tmp_path):
    lon = np.arange(0.0, 360.0, 2.0)
    lat = np.array([-10.0, 0.0, 10.0])
    eastward = np.broadcast_to(np.where(lon > 180, lon - 360, lon) / 1000.0, (2, 1, 3, lon.size))
    current = {"units": "m/s"}
    ds = xr.Dataset(
        {
            "water_u": (("time", "depth", "lat", "lon"), eastward.astype(np.float32), current),
            "water_v": (("time", "depth", "lat", "lon"), np.zeros_like(eastward), current),
            "tau": ("time", [0.0, 3.0], {"units": "hours since analysis"}),
        },
        coords={
            "time": ("time", [0.0, 3.0], {"units": "hours since 2024-01-01 00:00:00"}),
            "depth": ("depth", [0.0]),
            "lat": ("lat", lat),
            "lon": ("lon", lon),
        },
    )
    ds.to_netcdf(tmp_path / "global.nc")
    data = open_hycom(tmp_path / "global.nc")
    assert data.flavour == "GLBy0.08"
    assert data.lon[0] == -178.0 and data.lon[-1] == 180.0
    assert (np.diff(data.lon) == 2.0).all()
    # Each value moved with its longitude.
    assert np.allclose(data.fields["water_u"][1, 2], data.lon / 1000.0)


def test_a_wrong_flavour_is_refused(tmp_path):
    for flavour in ["GOMu", "glby0.08", None]:
        with pytest.raises(InvalidRequestError, match="valid: GOMu0.04, GOMl0.04, GLBy0.08"):
            write_synthetic(tmp_path / "x.nc", flavour=flavour)
    assert not (tmp_path / "x.nc").exists()


def test_mercator_latitudes():
    lat = mercator_lat(18.0, 32.0)
    assert lat[0] == 18.0 and lat[-1] <= 32.0 < lat[-1] + 0.04
    y = np.log(np.tan(np.pi / 4 + np.radians(lat) / 2))
    assert np.allclose(np.diff(y), np.radians(0.04))


# --- normalised names ---------------------------------------------------------------------------


def test_normalise_names_gives_every_flavour_gomu_names_and_dims(files):
    with xr.open_dataset(files["GOMu0.04"], decode_times=False) as gomu:
        names = {str(name): gomu[name].dims for name in gomu.variables}
    for flavour, path in files.items():
        with xr.open_dataset(path, decode_times=False) as ds:
            assert flavour_of(ds) == flavour
            normalised = normalise_names(ds, str(path))
            got = {str(name): normalised[name].dims for name in normalised.variables}
            extra = {"tau": ("time",)} if flavour == "GLBy0.08" else {}
            assert got == {**names, **extra}, flavour
            assert normalise_names(normalised, str(path)).identical(normalised)


def test_read_dataset_takes_the_flavour_of_a_normalised_data_set(files, opened):
    with xr.open_dataset(files["GOMl0.04"], decode_times=False) as ds:
        normalised = normalise_names(ds, "goml")
        data = read_dataset(normalised, "goml", flavour=flavour_of(ds))
        with pytest.raises(InvalidRequestError, match="unknown flavour 'GOMl'; valid: GOMu0.04"):
            read_dataset(normalised, "goml", flavour="GOMl")
    _assert_same_data(data, opened["GOMl0.04"])


# --- through open_source: subsets and folders ---------------------------------------------------


def test_a_glby_subset_is_the_gomu_subset_on_every_other_longitude(files, opened):
    glby = open_source(str(files["GLBy0.08"]), **SUBSET)
    gomu = open_source(str(files["GOMu0.04"]), **SUBSET)
    assert glby.flavour == "GLBy0.08" and gomu.flavour == "GOMu0.04"
    assert glby.times.astype(str).tolist() == SUBSET_TIMES
    # The subset keeps every cell of the box, and no other (its 0..360 longitudes as -180..180).
    whole = opened["GLBy0.08"]
    assert np.array_equal(glby.lat, _within(whole.lat, SUBSET["lat_range"]))
    assert np.array_equal(glby.lon, _within(whole.lon, SUBSET["lon_range"]))
    assert glby.lon.size == 19
    _assert_every_other_longitude(glby, gomu)


def test_a_goml_subset_is_the_gomu_subset_interpolated(files, opened):
    goml = open_source(str(files["GOMl0.04"]), **SUBSET)
    assert goml.flavour == "GOMl0.04"
    assert goml.times.astype(str).tolist() == SUBSET_TIMES
    whole = opened["GOMl0.04"]
    assert np.array_equal(goml.lat, _within(whole.lat, SUBSET["lat_range"]))
    assert np.array_equal(goml.lon, _within(whole.lon, SUBSET["lon_range"]))
    assert goml.lat.size == 27
    # A Mercator row may lie between the box's first GOMu0.04 row and the one before it (and
    # likewise at the top): one GOMu0.04 row more on each side brackets every GOMl0.04 row.
    low, high = SUBSET["lat_range"]
    gomu = open_source(str(files["GOMu0.04"]), **{**SUBSET, "lat_range": (low - 0.04, high + 0.04)})
    _assert_interpolated_in_latitude(goml, gomu)


@pytest.mark.parametrize("subset", [{}, SUBSET], ids=["whole", "subset"])
@pytest.mark.parametrize("flavour", FLAVOURS)
def test_a_folder_of_steps_merges_in_each_flavour(tmp_path, files, flavour, subset):
    steps = _split_steps(files[flavour], flavour, tmp_path / "steps")
    with netCDF4.Dataset(steps[0]) as nc:  # still in its flavour's layout
        assert ("MT" in nc.dimensions) == (flavour == "GOMl0.04")
        assert ("tau" in nc.variables) == (flavour == "GLBy0.08")
    data = open_source(str(tmp_path / "steps"), **subset)
    assert data.times.size == (2 if subset else 3)
    _assert_same_data(data, open_source(str(files[flavour]), **subset))


def test_a_folder_of_two_flavours_fails_naming_both(tmp_path, files):
    goml = _split_steps(files["GOMl0.04"], "GOMl0.04", tmp_path / "goml")[0]
    gomu = _split_steps(files["GOMu0.04"], "GOMu0.04", tmp_path / "gomu")[1]
    folder = tmp_path / "mixed"
    folder.mkdir()
    goml.rename(folder / "a.nc")
    gomu.rename(folder / "b.nc")
    with pytest.raises(
        InvalidSourceError, match=r"are of different HYCOM flavours \(GOMl0\.04 vs GOMu0\.04\)"
    ) as caught:
        open_source(str(folder))
    assert str(folder / "a.nc") in caught.value.message
    assert str(folder / "b.nc") in caught.value.message


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_each_flavour_builds_a_network_of_distinct_nodes(tmp_path, flavour):
    # This box once gave GOMl0.04 the same waypoint three times (a zero-length segment, NaN
    # directions): float32 longitudes made the disc sums count cells the picks did not remove.
    path = write_synthetic(
        tmp_path / "box.nc", seed=3, frames=6, flavour=flavour,
        lat_range=(24.0, 28.0), lon_range=(-90.0, -84.0),
    )  # fmt: skip
    with open_source(str(path), lazy=True) as data:
        products = build_products(data, dataset="box", options=IngestOptions())
    cells = list(zip(products.nodes.rows, products.nodes.cols, strict=True))
    assert len(cells) == len(set(cells))
    picks = products.clustering.waypoints
    assert sum(p.covered_events for p in picks) == products.clustering.total_events
    assert np.isfinite(products.segments.current_along_mps).all()
