"""Where HYCOM data comes from: a local file, a folder or glob of files, an http(s) URL, OPeNDAP.

Every kind ends in hycom.py's validation: a local file without a subset goes through open_hycom;
everything else is opened lazily with xarray, given the normalised names of hycom.normalise_names
(so every flavour subsets and merges alike), cut to the asked box and time span before anything is
loaded, and handed to read_dataset.
"""

import glob
import os
import re
import tempfile
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, NoReturn

import httpx
import numpy as np
import xarray as xr

from app.errors import InvalidRequestError, InvalidSourceError
from app.ingest.hycom import (
    HycomData,
    LazyField,
    by_step,
    check_classic_size,
    check_file,
    flavour_of,
    normalise_names,
    open_hycom,
    open_netcdf,
    read_dataset,
)
from app.ingest.request import Subset, make_subset

GiB = 1024**3
FOLDER_SUFFIXES = (".nc", ".nc4", ".netcdf")
DAP2_PREFIXES = ("dap2+http://", "dap2+https://")

_GLOB_CHARS = frozenset("*?[")
_DDS_START = re.compile(r"\s*Dataset\s*\{")
# HYCOM's grids are float32: -96.08 is stored as -96.0800018, outside a bound typed as -96.08.
# 1e-4 degree (~10 m) covers float32 rounding anywhere in -360..360, far below any grid spacing.
_DEGREE_SLACK = 1e-4
_PACKING_KEYS = ("dtype", "scale_factor", "add_offset", "_FillValue", "missing_value")
_CHUNK_BYTES = 1024 * 1024
MAX_DDS_BYTES = 1 << 20  # a DDS is a few kilobytes; read no more than this of an answer


@dataclass(frozen=True)
class _Reading:
    """What every kind of source passes on to read_dataset."""

    event_variable: str | None
    depth_index: int
    max_load_bytes: int
    subset: Subset
    lazy: bool = False


def open_source(
    source: str,
    *,
    event_variable: str | None = None,
    depth_index: int = 0,
    max_load_bytes: int = 8 * GiB,
    lat_range: tuple[float, float] | None = None,
    lon_range: tuple[float, float] | None = None,
    start: str | None = None,
    end: str | None = None,
    max_download_bytes: int = 2 * GiB,
    timeout_s: float = 60.0,
    lazy: bool = False,
) -> HycomData:
    """Open any supported HYCOM source, optionally cut to a box and time span, as HycomData.

    source is a netCDF file, a folder of them, a glob pattern, an http(s) URL of a netCDF file,
    or an OPeNDAP URL (`.../dodsC/...`, `dap2+http(s)://...`, or any URL that answers `.dds`).
    lat_range and lon_range are (min, max) degrees, lon in -180..180; start and end are inclusive
    ISO-8601 times. max_download_bytes caps an http(s) download; timeout_s bounds each wait of a
    download and of the OPeNDAP check (netCDF-C reads the OPeNDAP data with its own timeouts).
    lazy: validate every step, but read each when it is used instead of loading them all, so
    memory holds one step (hycom.LazyField); the source stays open until the result is closed.
    """
    source = str(source)
    reading = _Reading(
        event_variable=event_variable,
        depth_index=depth_index,
        max_load_bytes=max_load_bytes,
        subset=make_subset(lat_range=lat_range, lon_range=lon_range, start=start, end=end),
        lazy=lazy,
    )
    if source.startswith(DAP2_PREFIXES):
        return _open_opendap(source, source.removeprefix("dap2+"), reading, timeout_s)
    if source.startswith(("http://", "https://")):
        if "/dodsC/" in source:
            return _open_opendap(source, source, reading, timeout_s)
        return _open_url(source, reading, max_download_bytes, timeout_s)
    path = Path(source)
    try:
        is_dir, exists = path.is_dir(), path.exists()
    except OSError as exc:  # a name too long for the file system, say
        _fail(source, f"cannot be read: {_one_line(exc)}")
    if is_dir or (not exists and _GLOB_CHARS & set(source)):
        return _open_files(source, reading)
    return _open_file(path, source, reading)


# --- local files -------------------------------------------------------------------------------


def _open_file(path: Path, name: str, reading: _Reading) -> HycomData:
    """One local netCDF file; name is what messages and the result call it."""
    if not reading.subset.given:
        data = open_hycom(
            path,
            event_variable=reading.event_variable,
            depth_index=reading.depth_index,
            max_load_bytes=reading.max_load_bytes,
            lazy=reading.lazy,
        )
    else:
        classic = check_file(path)
        with ExitStack() as stack:
            ds = stack.enter_context(open_netcdf(path, name))
            if classic:
                check_classic_size(path, ds)
            flavour = flavour_of(ds)
            cut = _subset(normalise_names(ds, name), name, reading.subset)
            data = _read(cut, name, reading, reading.depth_index, flavour)
            _hold(data, stack, reading)
    data.source = name
    for values in data.fields.values():
        if isinstance(values, LazyField):
            values.source = name  # a later read error names the source, not a download's file
    return data


def _hold(data: HycomData, stack: ExitStack, reading: _Reading) -> None:
    """Keep what stack holds open until data is closed, when data reads its steps lazily."""
    if reading.lazy:
        data.on_close(stack.pop_all().close)


def _read(
    ds: xr.Dataset, name: str, reading: _Reading, depth_index: int, flavour: str
) -> HycomData:
    """hycom.read_dataset with the reading's options, for a data set of normalised names."""
    return read_dataset(
        ds,
        name,
        event_variable=reading.event_variable,
        depth_index=depth_index,
        max_load_bytes=reading.max_load_bytes,
        flavour=flavour,
        lazy=reading.lazy,
    )


# --- folders and glob patterns -----------------------------------------------------------------


@dataclass
class _Part:
    """One file of a folder or pattern, open lazily with normalised names, and its decoded times."""

    path: Path
    ds: xr.Dataset
    times: np.ndarray


def _open_files(source: str, reading: _Reading) -> HycomData:
    """The netCDF files of a folder or glob pattern, merged along time in time order."""
    paths = netcdf_files(source)
    with ExitStack() as stack:
        opened = []
        for path in paths:
            classic = check_file(path)
            raw = stack.enter_context(open_netcdf(path, str(path)))
            if classic:
                check_classic_size(path, raw)
            opened.append((path, raw))
        # Before normalising: a file that lacks a variable is named beside one that has it.
        for path, raw in opened[1:]:
            _check_same_names(source, opened[0], (path, raw))
        flavour = flavour_of(opened[0][1])
        parts = []
        for path, raw in opened:
            # Chunked by step, the merge stays lazy: concat would load plain arrays.
            ds = by_step(normalise_names(raw, path))
            parts.append(_Part(path, ds, _decoded_times(ds, str(path))))
        for part in parts[1:]:
            _check_same_layout(source, parts[0], part)
        _check_no_shared_steps(source, parts)
        parts.sort(key=lambda part: part.times[0])

        depth_index = reading.depth_index
        first = parts[0].ds
        if "depth" in first.sizes:
            levels = first.sizes["depth"]
            if not 0 <= depth_index < levels:
                _fail(
                    source,
                    f"depth_index {depth_index} is out of range: the files have {levels} depth(s)",
                )
            # concat loads every depth level it is given: keep only the one to be read.
            for part in parts:
                part.ds = part.ds.isel(depth=slice(depth_index, depth_index + 1))
            depth_index = 0

        parts = _subset_parts(source, parts, reading.subset)
        needed = sum(_time_bytes(part.ds) for part in parts)
        if needed > reading.max_load_bytes and not reading.lazy:
            _fail(
                source,
                f"merging {len(parts)} files needs {needed / GiB:.2f} GiB, more than "
                f"max_load_bytes ({reading.max_load_bytes / GiB:.2f} GiB); "
                "use fewer files or a smaller lat_range/lon_range/start/end",
            )
        merged = xr.concat(
            [part.ds for part in parts],
            dim="time",
            data_vars="minimal",
            coords="minimal",
            compat="override",
            join="override",
            combine_attrs="override",
        )
        times = np.concatenate([part.times for part in parts])
        if (np.diff(times) < np.timedelta64(0, "s")).any():
            # Files whose steps interleave (every other step in each, say).
            merged = merged.isel(time=np.argsort(times, kind="stable"))
        data = _read(merged, source, reading, depth_index, flavour)
        _hold(data, stack, reading)
        return data


def netcdf_files(source: str) -> list[Path]:
    """The files a folder (*.nc, *.nc4, *.netcdf) or glob source names, in name order."""
    path = Path(source)
    if path.is_dir():
        found = sorted(
            p for p in path.iterdir() if p.is_file() and p.suffix.lower() in FOLDER_SUFFIXES
        )
        if not found:
            suffixes = ", ".join(f"*{s}" for s in FOLDER_SUFFIXES)
            _fail(source, f"the folder holds no netCDF file ({suffixes})")
        return found
    # Not recursive: "**" would follow symbolic links, into loops or across the filesystem.
    found = sorted(Path(p) for p in glob.glob(source) if Path(p).is_file())
    if not found:
        _fail(source, "no file matches this pattern")
    return found


def _check_same_names(
    source: str, first: tuple[Path, xr.Dataset], other: tuple[Path, xr.Dataset]
) -> None:
    """Fail, naming both files, where two files as opened differ in flavour or variable names."""
    (path_a, a), (path_b, b) = first, other
    pair = f"{path_a} and {path_b}"
    flavour_a, flavour_b = flavour_of(a), flavour_of(b)
    if flavour_a != flavour_b:
        _fail(source, f"{pair} are of different HYCOM flavours ({flavour_a} vs {flavour_b})")
    names_a, names_b = set(map(str, a.variables)), set(map(str, b.variables))
    if names_a != names_b:
        only = [
            f"{', '.join(sorted(names))} only in {path}"
            for names, path in ((names_a - names_b, path_a), (names_b - names_a, path_b))
            if names
        ]
        _fail(source, f"{pair} hold different variables: {'; '.join(only)}")


def _check_same_layout(source: str, first: _Part, other: _Part) -> None:
    """Fail, naming both files, where other differs from first in times, grids, dims or packing.

    Both have the same variables (_check_same_names), here under their normalised names.
    """
    a, b = first.ds, other.ds
    pair = f"{first.path} and {other.path}"
    units_a, units_b = _time_units(a), _time_units(b)
    if units_a != units_b:
        _fail(source, f"{pair} have different time units ({units_a} vs {units_b})")
    for axis in ("lat", "lon", "depth"):
        grid_a, grid_b = _grid(a, axis), _grid(b, axis)
        if grid_a is None and grid_b is None:
            continue
        if grid_a is None or grid_b is None or not np.array_equal(grid_a, grid_b, equal_nan=True):
            _fail(
                source,
                f"{pair} have different {axis} grids "
                f"({_describe_grid(grid_a)} vs {_describe_grid(grid_b)})",
            )
    for name in sorted(map(str, a.variables)):
        if a[name].dims != b[name].dims:
            _fail(
                source,
                f"{name} has dims ({', '.join(map(str, a[name].dims))}) in {first.path} "
                f"but ({', '.join(map(str, b[name].dims))}) in {other.path}",
            )
        if name == "time":
            continue
        for key, value_a, value_b in _packing_differences(a[name], b[name]):
            _fail(source, f"{name} is stored differently in {pair}: {key} {value_a} vs {value_b}")


def _time_units(ds: xr.Dataset) -> str:
    """The time variable's units and calendar, as one comparable text."""
    if "time" not in ds.variables:
        return "no time variable"
    attrs = ds["time"].attrs
    return f"{attrs.get('units')!r}, calendar {attrs.get('calendar', 'standard')!r}"


def _grid(ds: xr.Dataset, axis: str) -> np.ndarray | None:
    """An axis's coordinate values (its length when it has no coordinate), or None."""
    if axis in ds.variables:
        # A scalar (a level picked out) compares as one point; the dims check tells them apart.
        return np.atleast_1d(np.asarray(ds[axis].values, dtype=np.float64))
    if axis in ds.sizes:
        return np.full(ds.sizes[axis], np.nan)
    return None


def _describe_grid(values: np.ndarray | None) -> str:
    """A grid in a few words: its size and span."""
    if values is None:
        return "none"
    if values.size == 0 or not np.isfinite(values).all():
        return f"{values.size} points"
    return f"{values.size} points {values[0]:g}..{values[-1]:g}"


def _packing_differences(a: xr.DataArray, b: xr.DataArray) -> Iterator[tuple[str, str, str]]:
    """(what, value in a, value in b) for each way the two store their values differently."""
    if a.attrs.get("units") != b.attrs.get("units"):
        yield "units", repr(a.attrs.get("units")), repr(b.attrs.get("units"))
    for key in _PACKING_KEYS:
        value_a, value_b = a.encoding.get(key), b.encoding.get(key)
        if key == "dtype":
            value_a, value_b = (str(v) if v is not None else None for v in (value_a, value_b))
        if not _same_value(value_a, value_b):
            yield key, _plain(value_a), _plain(value_b)


def _same_value(a: object, b: object) -> bool:
    """Equal attribute values, None only equal to None, NaN equal to NaN."""
    if a is None or b is None:
        return a is b
    left, right = np.asarray(a), np.asarray(b)
    if left.dtype.kind in "fc" and right.dtype.kind in "fc":
        return left.shape == right.shape and bool(np.array_equal(left, right, equal_nan=True))
    return left.shape == right.shape and bool(np.array_equal(left, right))


def _plain(value: object) -> str:
    """A value as short text for a message."""
    if value is None:
        return "none"
    if isinstance(value, np.generic):
        value = value.item()
    return f"{value:g}" if isinstance(value, float) else str(value)


def _check_no_shared_steps(source: str, parts: list[_Part]) -> None:
    """Fail, naming both files, when one time step is in two files."""
    times = np.concatenate([part.times for part in parts])
    owners = np.concatenate([np.full(part.times.size, i) for i, part in enumerate(parts)])
    order = np.argsort(times, kind="stable")
    times, owners = times[order], owners[order]
    same = np.flatnonzero(times[1:] == times[:-1])
    if same.size:
        i = int(same[0])
        first, second = parts[owners[i]].path, parts[owners[i + 1]].path
        where = f"both {first} and {second}" if first != second else f"{first} twice"
        _fail(source, f"time step {times[i]} is in {where}; remove one of them")


def _subset_parts(source: str, parts: list[_Part], subset: Subset) -> list[_Part]:
    """The parts cut to the subset; parts without a wanted step are left out."""
    if not subset.given:
        return parts
    space = _space_indexers(parts[0].ds, source, subset)
    kept = []
    for part in parts:
        indexers = dict(space)
        if subset.has_time:
            picked = _time_picks(part.times, subset)
            if picked.size == 0:
                continue
            indexers["time"] = _as_indexer(picked)
        part.ds = _cut(part.ds, indexers)
        part.times = part.times[indexers.get("time", slice(None))]
        kept.append(part)
    if not kept:
        first, last = parts[0].times[0], max(part.times[-1] for part in parts)
        _no_time_step(source, subset, first, last)
    return kept


def _time_bytes(ds: xr.Dataset) -> int:
    """Bytes that loading the time-varying variables of a data set takes."""
    return sum(
        int(np.prod(var.shape, dtype=np.int64)) * var.dtype.itemsize
        for var in ds.variables.values()
        if "time" in var.dims
    )


# --- subsetting (all kinds) --------------------------------------------------------------------


def _subset(ds: xr.Dataset, name: str, subset: Subset) -> xr.Dataset:
    """The data set cut to the subset, still lazy: nothing but coordinates is read."""
    indexers = _space_indexers(ds, name, subset)
    if subset.has_time:
        times = _decoded_times(ds, name)
        picked = _time_picks(times, subset)
        if picked.size == 0:
            _no_time_step(name, subset, times[0], times[-1])
        indexers["time"] = _as_indexer(picked)
    return _cut(ds, indexers)


def _space_indexers(ds: xr.Dataset, name: str, subset: Subset) -> dict[str, slice | np.ndarray]:
    """isel indexers of lat and lon for the subset's box."""
    indexers: dict[str, slice | np.ndarray] = {}
    if subset.lat_range is not None:
        lat = _coordinate(ds, name, "lat")
        low, high = subset.lat_range
        picked = np.flatnonzero(_between(lat, low, high))
        if picked.size == 0:
            _no_cell(name, "lat", subset.lat_range, lat)
        indexers["lat"] = _as_indexer(picked)
    if subset.lon_range is not None:
        lon = _coordinate(ds, name, "lon")
        low, high = subset.lon_range
        if np.nanmax(lon) <= 180.0:
            picked = np.flatnonzero(_between(lon, low, high))
        else:
            # A 0..360 grid: select on its longitudes in -180..180, west to east.
            east = np.where(lon > 180.0, lon - 360.0, lon)
            picked = np.flatnonzero(_between(east, low, high))
            picked = picked[np.argsort(east[picked], kind="stable")]
        if picked.size == 0:
            _no_cell(name, "lon", subset.lon_range, lon)
        indexers["lon"] = _as_indexer(picked)
    return indexers


def _cut(ds: xr.Dataset, indexers: dict[str, slice | np.ndarray]) -> xr.Dataset:
    """ds.isel(indexers); a 0..360 selection across 0 degrees gets its -180..180 longitudes."""
    if not indexers:
        return ds
    ds = ds.isel(indexers)
    if isinstance(indexers.get("lon"), np.ndarray):
        # Picked west to east across 0 degrees: stored 350..359, 0..10, which hycom.py would
        # reject as not monotonic; the same cells labelled -10..10 are.
        lon = np.asarray(ds["lon"].values, dtype=np.float64)
        east = np.where(lon > 180.0, lon - 360.0, lon)
        if (np.diff(east) > 0).all() and not (np.diff(lon) > 0).all():
            ds = ds.assign_coords(lon=("lon", east, ds["lon"].attrs))
    return ds


def _coordinate(ds: xr.Dataset, name: str, axis: str) -> np.ndarray:
    """A 1-D coordinate's values as float64."""
    if axis not in ds.variables or ds[axis].dims != (axis,):
        _fail(name, f"has no 1-D {axis} coordinate to subset")
    return np.asarray(ds[axis].values, dtype=np.float64)


def _between(values: np.ndarray, low: float, high: float) -> np.ndarray:
    """Values within low..high, inclusive, with float32 slack."""
    return (values >= low - _DEGREE_SLACK) & (values <= high + _DEGREE_SLACK)


def _time_picks(times: np.ndarray, subset: Subset) -> np.ndarray:
    """Indices of the steps within start..end."""
    keep = np.ones(times.size, dtype=bool)
    if subset.start is not None:
        keep &= times >= subset.start
    if subset.end is not None:
        keep &= times <= subset.end
    return np.flatnonzero(keep)


def _as_indexer(picked: np.ndarray) -> slice | np.ndarray:
    """A slice for consecutive indices (one read, one OPeNDAP hyperslab), else the array."""
    if picked.size and (np.diff(picked) == 1).all():
        return slice(int(picked[0]), int(picked[-1]) + 1)
    return picked


def _no_cell(name: str, axis: str, wanted: tuple[float, float], values: np.ndarray) -> NoReturn:
    """Say that a range misses the grid, and what the grid covers."""
    low, high = wanted
    raise InvalidRequestError(
        f"{name}: {axis}_range ({low:g}, {high:g}) selects no grid cell; the data covers "
        f"{axis} {np.nanmin(values):g}..{np.nanmax(values):g}",
        details={"source": name},
    )


def _no_time_step(name: str, subset: Subset, first: np.datetime64, last: np.datetime64) -> NoReturn:
    """Say that start..end misses every step, and what the data covers."""
    span = f"{subset.start or '...'} .. {subset.end or '...'}"
    raise InvalidRequestError(
        f"{name}: start/end {span} selects no time step; the data covers {first} .. {last}",
        details={"source": name},
    )


def _decoded_times(ds: xr.Dataset, name: str) -> np.ndarray:
    """The time axis decoded alone (a `tau` variable can break whole-data-set decoding), in s."""
    if "time" not in ds.variables or ds["time"].dims != ("time",) or ds["time"].size == 0:
        _fail(name, "has no 1-D time coordinate with steps")
    raw = ds["time"].variable
    try:
        decoded = xr.decode_cf(xr.Dataset({"time": raw})).time.values
        ns = decoded.astype("datetime64[ns]").astype(np.int64)
    except (ValueError, TypeError, OverflowError):
        units = raw.attrs.get("units")
        _fail(name, f"times cannot be decoded (units {units!r})")
    if np.isnat(decoded).any():
        _fail(name, "has missing (NaT) times")
    # Round half up to whole seconds, as hycom.py does (HYCOM's float hours are off by ~1e-10 h).
    return ((ns + 500_000_000) // 1_000_000_000).astype("datetime64[s]")


# --- http(s) downloads -------------------------------------------------------------------------


def _open_url(url: str, reading: _Reading, max_download_bytes: int, timeout_s: float) -> HycomData:
    """A netCDF file downloaded to a temporary file; a URL that answers .dds is read as OPeNDAP."""
    handle, temp_name = tempfile.mkstemp(prefix="waitr-download-", suffix=".nc")
    temp = Path(temp_name)
    kept = False
    try:
        with os.fdopen(handle, "wb") as out:
            status = _download(url, out, max_download_bytes, timeout_s)
        if status != 200:
            if _answers_dds(url, timeout_s):
                return _open_opendap(url, url, reading, timeout_s)
            reason = httpx.codes.get_reason_phrase(status)
            _fail(url, f"the server answered HTTP {status} ({reason or 'unknown status'}), not 200")
        try:
            check_file(temp)
        except InvalidSourceError as exc:
            if _answers_dds(url, timeout_s):
                return _open_opendap(url, url, reading, timeout_s)
            raise _renamed(exc, temp, url) from None
        with _named_as(temp, url):
            data = _open_file(temp, url, reading)
        if reading.lazy:
            data.on_close(lambda: temp.unlink(missing_ok=True))
            kept = True
        return data
    finally:
        if not kept:
            temp.unlink(missing_ok=True)


def _download(url: str, out: BinaryIO, max_bytes: int, timeout_s: float) -> int:
    """Stream the body of a 200 answer into out, at most max_bytes; the HTTP status."""
    try:
        with httpx.stream("GET", url, timeout=timeout_s, follow_redirects=True) as response:
            if response.status_code != 200:
                return response.status_code
            length = response.headers.get("content-length", "")
            if length.isdigit() and int(length) > max_bytes:
                _fail(url, f"is {int(length)} bytes, over max_download_bytes ({max_bytes} bytes)")
            received = 0
            for chunk in response.iter_bytes(_CHUNK_BYTES):
                received += len(chunk)
                if received > max_bytes:
                    _fail(url, f"sent more than max_download_bytes ({max_bytes} bytes); stopped")
                out.write(chunk)
            return 200
    except httpx.TimeoutException:
        _fail(url, f"no answer within {timeout_s:g} s (timeout); is the server up and reachable?")
    except httpx.ConnectError as exc:
        _fail(url, f"cannot connect ({_one_line(exc)}); is the server up and the URL right?")
    except httpx.HTTPError as exc:
        _fail(url, f"download failed ({_one_line(exc)})")


@contextmanager
def _named_as(temp: Path, url: str) -> Iterator[None]:
    """Report errors about the temporary file as errors about the URL."""
    try:
        yield
    except InvalidSourceError as exc:
        raise _renamed(exc, temp, url) from None


def _renamed(exc: InvalidSourceError, temp: Path, url: str) -> InvalidSourceError:
    """The same error, naming the URL instead of the temporary file."""
    return InvalidSourceError(exc.message.replace(str(temp), url), details={"source": url})


# --- OPeNDAP -----------------------------------------------------------------------------------


def _open_opendap(source: str, url: str, reading: _Reading, timeout_s: float) -> HycomData:
    """A DAP2 data set opened lazily over the network; only the subset's hyperslabs are read."""
    _fetch_dds(source, url, timeout_s)
    # The fragment tells netCDF-C which protocol to speak instead of letting it guess.
    address = url if "#" in url else url + "#mode=dap2"
    try:
        ds = xr.open_dataset(address, engine="netcdf4", decode_times=False, mask_and_scale=True)
    except (OSError, ValueError, RuntimeError, KeyError) as exc:
        _fail(source, f"cannot be opened as an OPeNDAP (DAP2) data set ({_one_line(exc)})")
    with ExitStack() as stack:
        stack.enter_context(ds)
        flavour = flavour_of(ds)
        cut = _subset(normalise_names(ds, source), source, reading.subset)
        if reading.lazy:
            # Read lazily over the network, every pass of an ingest would fetch its steps
            # again: fetch them once, a step at a time, and read them from disk.
            cut = _spooled(cut, source, stack)
        data = _read(cut, source, reading, reading.depth_index, flavour)
        _hold(data, stack, reading)
        return data


def _spooled(ds: xr.Dataset, source: str, stack: ExitStack) -> xr.Dataset:
    """ds copied into a temporary netCDF file one time step at a time, opened from there; the
    file goes when stack closes."""
    handle, name = tempfile.mkstemp(prefix="waitr-opendap-", suffix=".nc")
    os.close(handle)
    spool = Path(name)
    stack.callback(spool.unlink, missing_ok=True)
    try:
        # One dask chunk a step: written as each is fetched, never the whole subset at once.
        by_step(ds).to_netcdf(spool, engine="netcdf4")
    except (OSError, ValueError, RuntimeError, KeyError) as exc:
        _fail(source, f"reading the OPeNDAP data failed ({_one_line(exc)})")
    return stack.enter_context(open_netcdf(spool, source))


def _dds_url(url: str) -> str:
    """The URL of a DAP2 data set's structure (its DDS)."""
    parsed = httpx.URL(url)
    return str(parsed.copy_with(path=parsed.path + ".dds", fragment=None))


def _get_small(url: str, timeout_s: float) -> tuple[int, str]:
    """(status, text) of a GET whose body is read up to MAX_DDS_BYTES only.

    A DDS is a few kilobytes; whatever else a server sends must not fill the service's memory.
    """
    with httpx.stream("GET", url, timeout=timeout_s, follow_redirects=True) as response:
        body = bytearray()
        for chunk in response.iter_bytes():
            body += chunk
            if len(body) >= MAX_DDS_BYTES:
                break
        return response.status_code, bytes(body[:MAX_DDS_BYTES]).decode("utf-8", "replace")


def _fetch_dds(source: str, url: str, timeout_s: float) -> str:
    """The data set's DDS; clear errors when the server is down or the URL is not DAP2."""
    dds_url = _dds_url(url)
    try:
        status, text = _get_small(dds_url, timeout_s)
    except httpx.TimeoutException:
        _fail(source, f"the OPeNDAP server gave no answer within {timeout_s:g} s (timeout)")
    except httpx.ConnectError as exc:
        _fail(source, f"cannot connect to the OPeNDAP server ({_one_line(exc)}); is it up?")
    except httpx.HTTPError as exc:
        _fail(source, f"cannot reach the OPeNDAP server ({_one_line(exc)})")
    if status != 200:
        _fail(source, f"is not an OPeNDAP (DAP2) data set: {dds_url} answered HTTP {status}")
    if not _DDS_START.match(text):
        _fail(source, f"is not an OPeNDAP (DAP2) data set: {dds_url} does not answer a DDS")
    return text


def _answers_dds(url: str, timeout_s: float) -> bool:
    """True when URL + ".dds" answers a DAP2 DDS (the URL is an OPeNDAP data set)."""
    try:
        status, text = _get_small(_dds_url(url), timeout_s)
    except httpx.HTTPError:
        return False
    return status == 200 and bool(_DDS_START.match(text))


# --- messages ----------------------------------------------------------------------------------


def _fail(name: str | Path, problem: str) -> NoReturn:
    """Raise InvalidSourceError naming the source and the problem."""
    raise InvalidSourceError(f"{name}: {problem}", details={"source": str(name)})


def _one_line(exc: BaseException) -> str:
    """An exception as one short line."""
    text = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
    text = " ".join(text.split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."
