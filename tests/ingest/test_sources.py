"""open_source on every kind of source: folders and globs, http(s) downloads, OPeNDAP, subsets.

The servers are real and local: http.server and pydap's DAP2 server, each on a free loopback port
in a thread of this process.
"""

import functools
import http.server
import shutil
import socket
import tempfile
import threading
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr

from app.errors import InvalidRequestError, InvalidSourceError
from app.ingest.hycom import LazyField, load_bytes, open_hycom
from app.ingest.jobs import run_ingest
from app.ingest.sources import open_source
from app.kg.store import EmbeddedStore
from tests.conftest import REAL_SERIES, REAL_SMALL
from tests.dap_support import serve_dap
from tests.harness import free_port

STEPS = 44  # of REAL_SERIES
LFS_POINTER = (
    b"version https://git-lfs.github.com/spec/v1\n"
    b"oid sha256:4d7a214614ab2935c943f9e0ff69d22eadbb8f32b1258daaa5e2ca24d17e2393\n"
    b"size 253756\n"
)


def _open_raw(path: Path) -> xr.Dataset:
    """A file in memory, undecoded, with its packing kept in the encoding."""
    with xr.open_dataset(path, engine="netcdf4", decode_times=False) as ds:
        return ds.load()


def _write_steps(ds: xr.Dataset, folder: Path, steps, names) -> list[Path]:
    """Write each step (or list of steps) of ds to folder/name, keeping the int16 packing."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for step, name in zip(steps, names, strict=True):
        path = folder / name
        ds.isel(time=np.atleast_1d(step)).to_netcdf(path, engine="netcdf4")
        paths.append(path)
    return paths


def _stored(path: Path, name: str) -> np.ndarray:
    """A variable's values as stored on disk (int16 for the real extracts)."""
    with netCDF4.Dataset(path) as nc:
        nc.set_auto_maskandscale(False)
        return np.asarray(nc[name][:])


def _assert_same_data(got, want) -> None:
    """Two HycomData hold the same grid, times and values."""
    assert np.array_equal(got.lat, want.lat) and np.array_equal(got.lon, want.lon)
    assert np.array_equal(got.times, want.times)
    assert got.depth_m == want.depth_m
    assert np.array_equal(got.ocean, want.ocean)
    assert set(got.fields) == set(want.fields)
    for name, values in want.fields.items():
        assert np.array_equal(got.fields[name], values, equal_nan=True), name


@pytest.fixture(scope="module")
def series_raw(hycom_dir) -> xr.Dataset:
    """REAL_SERIES in memory, undecoded."""
    return _open_raw(REAL_SERIES)


@pytest.fixture(scope="module")
def series_folder(tmp_path_factory, series_raw) -> Path:
    """REAL_SERIES split into one file per step, whose names are in shuffled (not time) order."""
    folder = tmp_path_factory.mktemp("series") / "steps"
    order = np.random.default_rng(7).permutation(STEPS)
    _write_steps(
        series_raw, folder, range(STEPS), [f"step_{order[i]:02d}.nc4" for i in range(STEPS)]
    )
    return folder


@pytest.fixture(scope="module")
def series_data(hycom_dir):
    """REAL_SERIES opened directly, to compare with."""
    return open_hycom(REAL_SERIES)


# --- folders and glob patterns -----------------------------------------------------------------


def test_split_files_keep_the_packing_and_are_not_in_time_order(series_folder):
    names = sorted(p.name for p in series_folder.iterdir())
    assert len(names) == STEPS
    first_by_name = series_folder / names[0]
    stored = _stored(first_by_name, "water_u")
    assert stored.dtype == np.int16 and stored.shape == (1, 1, 51, 51)
    with netCDF4.Dataset(first_by_name) as nc:
        assert nc["water_u"].scale_factor == np.float32(0.001)
        first_hour = float(nc["time"][0])
    with netCDF4.Dataset(REAL_SERIES) as nc:
        hours = np.asarray(nc["time"][:])
    # The first file by name is not the first step: the folder must be ordered by time.
    assert first_hour in hours and first_hour != hours[0]


def test_a_folder_opens_as_the_file_it_was_split_from(series_folder, series_data):
    data = open_source(str(series_folder))
    assert data.source == str(series_folder)
    assert data.times.size == STEPS
    _assert_same_data(data, series_data)


def test_a_glob_opens_as_the_file_it_was_split_from(series_folder, series_data):
    pattern = str(series_folder / "step_[0-9]*.nc4")
    data = open_source(pattern)
    assert data.source == pattern
    _assert_same_data(data, series_data)


def test_a_glob_selects_only_the_files_it_matches(series_folder, series_raw):
    # Names step_00..step_09 hold 10 of the 44 steps, at shuffled times.
    data = open_source(str(series_folder / "step_0?.nc4"))
    assert data.times.size == 10
    assert (np.diff(data.times) > np.timedelta64(0, "s")).all()


def test_files_whose_steps_interleave_merge_in_time_order(tmp_path, series_raw, series_data):
    folder = tmp_path / "interleaved"
    _write_steps(series_raw, folder, [range(0, STEPS, 2), range(1, STEPS, 2)], ["a.nc", "b.nc"])
    _assert_same_data(open_source(str(folder)), series_data)


def test_a_folder_with_a_time_subset_reads_only_those_steps(series_folder, series_data):
    data = open_source(str(series_folder), start="2020-11-03T00:00Z", end="2020-11-04T00:00Z")
    want = (series_data.times >= np.datetime64("2020-11-03")) & (
        series_data.times <= np.datetime64("2020-11-04")
    )
    assert np.array_equal(data.times, series_data.times[want])
    assert np.array_equal(
        data.fields["water_u"], series_data.fields["water_u"][want], equal_nan=True
    )


@pytest.fixture
def few_steps(tmp_path, series_raw):
    """A folder of steps 0..2 and a function that adds one edited step file to it."""
    folder = tmp_path / "few"
    _write_steps(series_raw, folder, range(3), [f"s{i}.nc4" for i in range(3)])

    def add(ds: xr.Dataset, name: str = "t-odd.nc4") -> Path:
        path = folder / name
        ds.to_netcdf(path, engine="netcdf4")
        return path

    return folder, add


def test_files_with_different_grids_fail_naming_both(few_steps, series_raw):
    folder, add = few_steps
    step = series_raw.isel(time=[5])
    odd = add(step.assign_coords(lat=step.lat + 0.04))
    with pytest.raises(InvalidSourceError, match="have different lat grids") as caught:
        open_source(str(folder))
    assert str(folder / "s0.nc4") in caught.value.message and str(odd) in caught.value.message


def test_files_with_different_depths_fail_naming_both(few_steps, hycom_dir):
    folder, add = few_steps
    # The 3-D file has the same lat/lon grid as the series but 40 depths.
    odd = add(_open_raw(REAL_SMALL))
    with pytest.raises(InvalidSourceError, match="have different depth grids") as caught:
        open_source(str(folder))
    assert str(odd) in caught.value.message and "40 points" in caught.value.message


def test_a_step_in_two_files_fails_naming_both(few_steps):
    folder, _ = few_steps
    shutil.copy(folder / "s1.nc4", folder / "s1-again.nc4")
    with pytest.raises(
        InvalidSourceError, match="time step 2020-11-01T17:00:00 is in both"
    ) as caught:
        open_source(str(folder))
    assert str(folder / "s1.nc4") in caught.value.message
    assert str(folder / "s1-again.nc4") in caught.value.message


def test_a_file_with_other_variables_fails_naming_it(few_steps, series_raw):
    folder, add = few_steps
    odd = add(series_raw.isel(time=[5]).drop_vars("water_v"))
    with pytest.raises(InvalidSourceError, match="hold different variables") as caught:
        open_source(str(folder))
    assert f"water_v only in {folder / 's0.nc4'}" in caught.value.message
    assert str(odd) in caught.value.message


def test_a_variable_with_other_dims_fails(few_steps, series_raw):
    folder, add = few_steps
    add(series_raw.isel(time=[5], depth=0))
    with pytest.raises(InvalidSourceError, match=r"depth has dims \(depth\) in .* but \(\) in"):
        open_source(str(folder))


def test_a_variable_packed_differently_fails(few_steps, series_raw):
    folder, add = few_steps
    step = series_raw.isel(time=[5]).copy()
    step["water_u"].encoding["scale_factor"] = np.float32(0.01)
    odd = add(step)
    with pytest.raises(InvalidSourceError, match="water_u is stored differently") as caught:
        open_source(str(folder))
    assert "scale_factor 0.001 vs 0.01" in caught.value.message and str(odd) in caught.value.message


def test_other_time_units_fail(few_steps, series_raw):
    folder, add = few_steps
    step = series_raw.isel(time=[5]).copy()
    step["time"] = ("time", step.time.values / 24.0, {"units": "days since 2000-01-01 00:00:00"})
    add(step)
    with pytest.raises(InvalidSourceError, match="have different time units"):
        open_source(str(folder))


def test_an_empty_folder_and_a_pattern_matching_nothing_fail(tmp_path):
    (tmp_path / "notes.txt").write_text("no data here")
    with pytest.raises(InvalidSourceError, match=r"holds no netCDF file \(\*\.nc, \*\.nc4"):
        open_source(str(tmp_path))
    with pytest.raises(InvalidSourceError, match="no file matches this pattern"):
        open_source(str(tmp_path / "*.nc"))


def test_a_bad_file_in_a_folder_is_named(few_steps):
    folder, _ = few_steps
    (folder / "pointer.nc").write_bytes(LFS_POINTER)
    with pytest.raises(InvalidSourceError, match="pointer.nc: is a Git LFS pointer"):
        open_source(str(folder))


def test_a_folder_too_big_to_load_fails_before_loading(series_folder):
    with pytest.raises(InvalidSourceError, match=r"merging 44 files needs 0\.00 GiB, more than"):
        open_source(str(series_folder), max_load_bytes=100_000)


def test_a_depth_index_beyond_the_files_fails(few_steps):
    folder, _ = few_steps
    with pytest.raises(InvalidSourceError, match="depth_index 3 is out of range"):
        open_source(str(folder), depth_index=3)


def test_a_folder_of_3d_files_reads_the_chosen_depth(tmp_path, hycom_dir):
    raw = _open_raw(REAL_SMALL)  # one step, 40 depths
    folder = tmp_path / "levels"
    folder.mkdir()
    raw.to_netcdf(folder / "b.nc", engine="netcdf4")
    later = raw.assign_coords(time=raw.time + 1.0)  # one hour later
    later.to_netcdf(folder / "a.nc", engine="netcdf4")
    data = open_source(str(folder), depth_index=3)
    single = open_hycom(REAL_SMALL, depth_index=3)
    assert data.depth_m == single.depth_m > 0
    assert data.times.size == 2 and data.times[0] == single.times[0]
    for values in data.fields.values():
        assert values.shape == (2, 51, 51)
    assert np.array_equal(data.fields["water_u"][:1], single.fields["water_u"], equal_nan=True)


def test_run_ingest_on_a_folder_matches_one_file(tmp_path, series_raw):
    steps = range(8)
    folder = tmp_path / "eight"
    _write_steps(series_raw, folder, steps, [f"{9 - i}.nc4" for i in steps])
    single = _write_steps(series_raw, tmp_path, [list(steps)], ["eight.nc4"])[0]
    from_folder = run_ingest(EmbeddedStore(None), str(folder), dataset="eight")
    from_file = run_ingest(EmbeddedStore(None), str(single), dataset="eight")
    assert from_folder.source == str(folder)
    assert from_folder.counts["frames"] == 8
    assert from_folder.counts == from_file.counts


# --- http(s) -----------------------------------------------------------------------------------


class _StaticFiles(http.server.SimpleHTTPRequestHandler):
    """Files of one folder; under /stream/ without Content-Length (the end is the close)."""

    def do_GET(self) -> None:
        if not self.path.startswith("/stream/"):
            return super().do_GET()
        path = Path(self.directory) / self.path.removeprefix("/stream/")
        if not path.is_file():
            return self.send_error(404)
        self.send_response(200)
        self.send_header("Content-Type", "application/octet-stream")
        self.end_headers()
        self.wfile.write(path.read_bytes())

    def log_message(self, *args) -> None:
        pass  # keep the test output clean


class _QuietHTTPServer(http.server.ThreadingHTTPServer):
    """A threading HTTP server that does not print the client hanging up (the cap tests do)."""

    def handle_error(self, request, client_address) -> None:
        pass


@pytest.fixture(scope="module")
def http_url(tmp_path_factory, hycom_dir):
    """A static HTTP server on a free loopback port, serving the real extracts and a pointer."""
    root = tmp_path_factory.mktemp("www")
    for path in (REAL_SMALL, REAL_SERIES):
        shutil.copy(path, root / path.name)
    (root / "pointer.nc").write_bytes(LFS_POINTER)
    handler = functools.partial(_StaticFiles, directory=str(root))
    server = _QuietHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_port}"
    server.shutdown()
    thread.join(timeout=10)


@pytest.fixture
def temp_dir(tmp_path, monkeypatch) -> Path:
    """Where downloads go during the test (so the test can see what is left behind)."""
    folder = tmp_path / "downloads"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


@pytest.mark.parametrize("path", [REAL_SMALL, REAL_SERIES], ids=["small", "series"])
def test_a_download_equals_the_local_file(http_url, temp_dir, path):
    url = f"{http_url}/{path.name}"
    data = open_source(url)
    assert data.source == url
    _assert_same_data(data, open_hycom(path))
    assert list(temp_dir.iterdir()) == []


def test_a_download_without_content_length_is_read_to_its_end(http_url, temp_dir):
    data = open_source(f"{http_url}/stream/{REAL_SMALL.name}")
    _assert_same_data(data, open_hycom(REAL_SMALL))


def test_a_missing_url_fails_with_its_status(http_url, temp_dir):
    with pytest.raises(InvalidSourceError, match=r"answered HTTP 404 \(Not Found\), not 200"):
        open_source(f"{http_url}/nothere.nc")
    assert list(temp_dir.iterdir()) == []


def test_a_file_over_the_cap_is_refused_and_nothing_is_left(http_url, temp_dir):
    with pytest.raises(InvalidSourceError, match=r"over max_download_bytes \(100000 bytes\)"):
        open_source(f"{http_url}/{REAL_SMALL.name}", max_download_bytes=100_000)
    assert list(temp_dir.iterdir()) == []


def test_a_stream_past_the_cap_is_stopped_and_nothing_is_left(http_url, temp_dir):
    url = f"{http_url}/stream/{REAL_SMALL.name}"
    with pytest.raises(InvalidSourceError, match=r"more than max_download_bytes \(100000 bytes\)"):
        open_source(url, max_download_bytes=100_000)
    assert list(temp_dir.iterdir()) == []


def test_a_text_body_fails_as_the_url_not_the_temporary_file(http_url, temp_dir):
    url = f"{http_url}/pointer.nc"
    with pytest.raises(InvalidSourceError, match="is a Git LFS pointer") as caught:
        open_source(url)
    assert caught.value.message.startswith(f"{url}: ")
    assert "waitr-download" not in caught.value.message
    assert list(temp_dir.iterdir()) == []


def test_a_refused_connection_fails_clearly(temp_dir):
    url = f"http://127.0.0.1:{free_port()}/data.nc"
    with pytest.raises(InvalidSourceError, match="cannot connect .*; is the server up"):
        open_source(url)
    assert list(temp_dir.iterdir()) == []


def test_a_server_that_never_answers_times_out(temp_dir):
    with socket.socket() as silent:  # accepts connections (the kernel does) but never answers
        silent.bind(("127.0.0.1", 0))
        silent.listen(1)
        url = f"http://127.0.0.1:{silent.getsockname()[1]}/data.nc"
        with pytest.raises(InvalidSourceError, match=r"no answer within 0\.3 s \(timeout\)"):
            open_source(url, timeout_s=0.3)
    assert list(temp_dir.iterdir()) == []


def test_a_download_can_be_subset(http_url, temp_dir):
    data = open_source(f"{http_url}/{REAL_SERIES.name}", lat_range=(22.0, 23.0), end="2020-11-02")
    assert data.fields["water_u"].shape == (3, 26, 51)


# --- OPeNDAP -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dap_url(tmp_path_factory, hycom_dir):
    """A pydap DAP2 server on a free loopback port, serving the real extracts: its base URL."""
    root = tmp_path_factory.mktemp("dap")
    for path in (REAL_SMALL, REAL_SERIES):
        shutil.copy(path, root / path.name)
    with serve_dap(root) as url:
        yield url


def _sliced(path: Path, lat_range, lon_range, start, end) -> dict[str, np.ndarray]:
    """water_u/water_v at depth 0 of a local file, cut by xarray, with hycom's land rule."""
    with xr.open_dataset(path, engine="netcdf4") as ds:
        ds = ds.isel(depth=0).sel(
            lat=slice(*lat_range), lon=slice(*lon_range), time=slice(start, end)
        )
        fields = {name: ds[name].values for name in ("water_u", "water_v")}
        times = ds.time.values
    ocean = np.isfinite(fields["water_u"]).all(axis=0) & np.isfinite(fields["water_v"]).all(axis=0)
    for values in fields.values():
        values[:, ~ocean] = np.nan
    return {"times": times, **fields}


BOX = {"lat_range": (21.5, 22.7), "lon_range": (-97.3, -96.1)}
SPAN = {"start": "2020-11-03T00:00", "end": "2020-11-05T12:00"}


def test_opendap_with_a_subset_gives_the_local_slice(dap_url):
    url = f"{dap_url}/thredds/dodsC/{REAL_SERIES.name}"
    data = open_source(url, **BOX, **SPAN)
    want = _sliced(REAL_SERIES, BOX["lat_range"], BOX["lon_range"], SPAN["start"], SPAN["end"])
    assert data.source == url
    assert want["water_u"].shape == (12, 30, 30)
    # The local times are floats a hair off the hour: round half up to the second, as hycom.py.
    ns = want["times"].astype("datetime64[ns]").astype(np.int64)
    rounded = ((ns + 500_000_000) // 1_000_000_000).astype("datetime64[s]")
    assert np.array_equal(data.times, rounded)
    for name in ("water_u", "water_v"):
        assert np.array_equal(data.fields[name], want[name], equal_nan=True), name
    assert np.isfinite(data.fields["water_u"]).any()


def test_a_dap2_prefix_opens_the_whole_data_set(dap_url):
    data = open_source(f"dap2+{dap_url}/thredds/dodsC/{REAL_SMALL.name}")
    _assert_same_data(data, open_hycom(REAL_SMALL))


def test_a_url_that_answers_dds_is_read_as_opendap(dap_url, temp_dir):
    url = f"{dap_url}/hyrax/{REAL_SERIES.name}"
    data = open_source(url, lat_range=(22.0, 23.0))
    assert data.source == url
    assert data.fields["water_u"].shape == (STEPS, 26, 51)
    whole = open_hycom(REAL_SERIES)
    assert np.array_equal(data.fields["water_v"], whole.fields["water_v"][:, 25:], equal_nan=True)
    assert list(temp_dir.iterdir()) == []


def test_opendap_that_is_not_a_data_set_fails(dap_url):
    with pytest.raises(
        InvalidSourceError, match=r"is not an OPeNDAP \(DAP2\) data set: .*HTTP 404"
    ):
        open_source(f"{dap_url}/thredds/dodsC/missing.nc")


def test_an_unreachable_opendap_server_fails(dap_url):
    url = f"dap2+http://127.0.0.1:{free_port()}/thredds/dodsC/x.nc"
    with pytest.raises(InvalidSourceError, match="cannot connect to the OPeNDAP server"):
        open_source(url)


def test_an_opendap_subset_outside_the_data_fails(dap_url):
    url = f"{dap_url}/thredds/dodsC/{REAL_SERIES.name}"
    with pytest.raises(InvalidRequestError, match="selects no time step"):
        open_source(url, start="2021-01-01")


# --- subsetting a local file -------------------------------------------------------------------


def test_a_local_subset_matches_an_xarray_slice(hycom_dir):
    data = open_source(str(REAL_SERIES), **BOX, **SPAN)
    want = _sliced(REAL_SERIES, BOX["lat_range"], BOX["lon_range"], SPAN["start"], SPAN["end"])
    assert data.source == str(REAL_SERIES)
    assert data.fields["water_u"].shape == want["water_u"].shape == (12, 30, 30)
    for name in ("water_u", "water_v"):
        assert np.array_equal(data.fields[name], want[name], equal_nan=True), name
    whole = open_hycom(REAL_SERIES)
    assert np.array_equal(data.lat, whole.lat[(whole.lat >= 21.5) & (whole.lat <= 22.7)])
    assert data.lon[0] == pytest.approx(-97.28) and data.lon[-1] == pytest.approx(-96.12)


def test_times_with_an_offset_are_taken_in_utc(hycom_dir):
    data = open_source(str(REAL_SERIES), start="2020-11-03T05:00+01:00", end="2020-11-03T10:00+01")
    assert list(data.times.astype(str)) == ["2020-11-03T04:00:00", "2020-11-03T09:00:00"]


def test_bounds_on_grid_points_are_inclusive(hycom_dir):
    # The grid is float32 (22.88 is 22.8799992...): bounds on grid points still hold them.
    data = open_source(str(REAL_SMALL), lat_range=(22.88, 22.96), lon_range=(-96.08, -96.04))
    assert data.fields["water_u"].shape == (1, 3, 2)


def test_a_file_with_0_to_360_longitudes_takes_ranges_in_180s(tmp_path, hycom_dir):
    raw = _open_raw(REAL_SMALL)
    shifted = tmp_path / "east.nc"
    raw.assign_coords(lon=raw.lon + 360.0).to_netcdf(shifted, engine="netcdf4")
    box = {"lat_range": (21.5, 22.5), "lon_range": (-97.5, -96.5)}
    data = open_source(str(shifted), **box)
    want = open_source(str(REAL_SMALL), **box)
    _assert_same_data(data, want)
    assert data.lon.min() >= -97.5 - 1e-4 and data.lon.max() <= -96.5 + 1e-4


def test_a_0_to_360_selection_across_greenwich_is_west_to_east(tmp_path, hycom_dir):
    raw = _open_raw(REAL_SMALL)
    # The same cells relabelled 359.00..359.96, 0.00..1.00 and stored in 0..360 order.
    lon = (np.arange(51) * 0.04 - 1.0) % 360.0
    order = np.argsort(lon)
    greenwich = tmp_path / "greenwich.nc"
    raw.isel(lon=order).assign_coords(lon=lon[order]).to_netcdf(greenwich, engine="netcdf4")
    data = open_source(str(greenwich), lon_range=(-0.5, 0.5))
    assert np.allclose(data.lon, np.arange(-0.48, 0.49, 0.04))
    whole = open_hycom(REAL_SMALL)
    # -0.48 .. 0.48 are the original columns 13 .. 37.
    assert np.array_equal(
        data.fields["water_u"], whole.fields["water_u"][:, :, 13:38], equal_nan=True
    )


@pytest.mark.parametrize(
    ("ranges", "message"),
    [
        ({"lat_range": (30.0, 31.0)}, r"lat_range \(30, 31\) selects no grid cell; .*lat 21\.\.23"),
        ({"lon_range": (-90.0, -89.0)}, r"lon_range \(-90, -89\) selects no grid cell"),
        ({"start": "2021-01-01"}, "selects no time step; the data covers 2020-11-01T12:00:00"),
        ({"lat_range": (22.0, 21.0)}, r"lat_range \(22, 21\) must hold min <= max"),
        ({"lon_range": (170.0, 190.0)}, r"within -180\.\.180 degrees"),
        ({"lat_range": "north"}, "must be a \\(min, max\\) pair"),
        ({"start": "yesterday"}, "start 'yesterday' is not an ISO-8601 time"),
        ({"start": "2020-11-05", "end": "2020-11-02"}, "start 2020-11-05 is after end 2020-11-02"),
    ],
)
def test_bad_or_empty_subsets_fail_clearly(hycom_dir, ranges, message):
    with pytest.raises(InvalidRequestError, match=message):
        open_source(str(REAL_SERIES), **ranges)


def test_a_subset_of_a_bad_local_file_fails_as_the_file(tmp_path):
    pointer = tmp_path / "pointer.nc"
    pointer.write_bytes(LFS_POINTER)
    with pytest.raises(InvalidSourceError, match="is a Git LFS pointer"):
        open_source(str(pointer), lat_range=(21.0, 22.0))


def test_a_truncated_netcdf3_file_fails_as_truncated_in_a_subset_and_a_folder(tmp_path, series_raw):
    full = tmp_path / "full.nc"
    series_raw.to_netcdf(full, format="NETCDF3_CLASSIC")
    folder = tmp_path / "cut"
    folder.mkdir()
    cut = folder / "cut.nc"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    assert open_source(str(full), lat_range=(22.0, 23.0)).fields["water_u"].shape == (44, 26, 51)
    # netCDF-3 has no checksum: without the size check the missing half would read as zeros.
    for source, subset in ((cut, {"lat_range": (22.0, 23.0)}), (folder, {})):
        with pytest.raises(InvalidSourceError, match=r"cut\.nc: is truncated: \d+ bytes, but its"):
            open_source(str(source), **subset)


# --- lazy reading (every kind of source) -------------------------------------------------------


def _source_of(kind: str, series_folder: Path, http_url: str, dap_url: str) -> tuple[str, dict]:
    """A source of each kind over REAL_SERIES, and the options that open it."""
    return {
        "file": (str(REAL_SERIES), {}),
        "subset": (str(REAL_SERIES), {"lat_range": (21.5, 22.5), "start": "2020-11-03T00:00"}),
        "folder": (str(series_folder), {}),
        "glob": (str(series_folder / "step_1*.nc4"), {}),
        "http": (f"{http_url}/{REAL_SERIES.name}", {}),
        "opendap": (f"{dap_url}/thredds/dodsC/{REAL_SERIES.name}", {"lon_range": (-97.5, -96.5)}),
    }[kind]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["file", "subset", "folder", "glob", "http", "opendap"])
def test_a_lazy_source_reads_the_same_steps_and_is_released_on_close(
    kind, series_folder, http_url, dap_url, temp_dir
):
    source, options = _source_of(kind, series_folder, http_url, dap_url)
    loaded = open_source(source, **options)
    with open_source(source, lazy=True, **options) as data:
        assert all(isinstance(values, LazyField) for values in data.fields.values())
        assert data.findings == loaded.findings and data.quality == loaded.quality
        # Each step on its own, then all of them: the arrays the loaded source holds.
        u = data.fields["water_u"]
        assert u[len(u) - 1].shape == loaded.fields["water_u"][-1].shape
        assert np.array_equal(u[3], loaded.fields["water_u"][3], equal_nan=True)
        _assert_same_data(data, loaded)
        if kind in ("http", "opendap"):
            # The download, or the OPeNDAP steps fetched once: read from while open.
            assert len(list(temp_dir.iterdir())) == 1
    if kind in ("http", "opendap"):
        assert list(temp_dir.iterdir()) == []
    assert data.resources is None


def test_lazy_steps_can_be_picked_and_stay_lazy(series_folder):
    with open_source(str(series_folder), lazy=True) as data:
        picked = data.fields["water_v"][np.array([0, 10, 43])]
        assert isinstance(picked, LazyField) and picked.shape == (3, 51, 51)
        whole = open_source(str(series_folder)).fields["water_v"]
        assert np.array_equal(np.asarray(picked), whole[[0, 10, 43]], equal_nan=True)


def test_the_load_limit_of_a_lazy_source_counts_one_step(series_folder):
    with open_source(str(series_folder), lazy=True) as data:
        cells, ocean, fields = data.ocean.size, int(data.ocean.sum()), len(data.fields)
        steps = len(data.times)
    need = load_bytes(cells, ocean, fields, steps)
    with open_source(str(series_folder), lazy=True, max_load_bytes=need):
        pass
    with pytest.raises(InvalidSourceError, match=rf"\({cells:,} cells, {ocean:,} of them ocean\)"):
        open_source(str(series_folder), lazy=True, max_load_bytes=need - 1)
    # Loaded whole, its 44 steps count too.
    with pytest.raises(InvalidSourceError, match="more than max_load_bytes"):
        open_source(str(series_folder), max_load_bytes=need)
