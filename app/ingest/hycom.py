"""Open and validate HYCOM netCDF output into plain arrays (HycomData)."""

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn

import numpy as np
import xarray as xr

from app.errors import InvalidRequestError, InvalidSourceError


@dataclass
class HycomData:
    """One HYCOM data set at one depth level, as float arrays with NaN for fill and land.

    Arrays of fields are shaped (time, lat, lon); lat and lon are 1-D, ascending, lon in
    -180..180; times are numpy datetime64[s] (UTC), strictly increasing.
    """

    lat: np.ndarray
    lon: np.ndarray
    times: np.ndarray
    depth_m: float
    fields: dict[str, np.ndarray]  # "water_u", "water_v" always; "water_temp" etc. when present
    ocean: np.ndarray  # bool (lat, lon): True where no time step is fill
    source: str
    attrs: dict[str, object] = field(default_factory=dict)  # the file's global attributes


FIELD_NAMES = ("water_u", "water_v", "water_temp", "salinity", "surf_el")
CURRENT_SPEED = "current_speed"
DIMS_3D = ("time", "depth", "lat", "lon")
DIMS_2D = ("time", "lat", "lon")

_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
_NETCDF3_MAGICS = (b"CDF\x01", b"CDF\x02", b"CDF\x05")
_LFS_POINTER = b"version https://git-lfs.github.com/spec/v1"
_OLD_HYCOM_NAMES = {"u", "v", "MT", "Latitude", "Longitude", "ssh"}


def open_hycom(
    source: str | os.PathLike[str],
    *,
    event_variable: str | None = None,
    depth_index: int = 0,
    max_load_bytes: int = 8 * 1024**3,
) -> HycomData:
    """Open a local HYCOM netCDF file at one depth level, validated, as HycomData."""
    path = Path(source)
    classic = check_file(path)
    try:
        ds = xr.open_dataset(path, engine="netcdf4", decode_times=False, mask_and_scale=True)
    except (OSError, ValueError, RuntimeError, KeyError) as exc:
        _fail(path, f"cannot be read as netCDF, corrupt? ({_short(exc)})")
    with ds:
        if classic:
            _check_classic_size(path, ds)
        return _read(path, ds, event_variable, depth_index, max_load_bytes)


def read_dataset(
    ds: xr.Dataset,
    source: str,
    *,
    event_variable: str | None = None,
    depth_index: int = 0,
    max_load_bytes: int = 8 * 1024**3,
) -> HycomData:
    """Validate and load a data set opened elsewhere (merged files, OPeNDAP); source names it."""
    return _read(source, ds, event_variable, depth_index, max_load_bytes)


def available_event_variables(data: HycomData) -> list[str]:
    """Names usable as event variable: the time-varying fields plus current_speed."""
    return [name for name, values in data.fields.items() if values.ndim == 3] + [CURRENT_SPEED]


def default_event_variable(data: HycomData) -> str:
    """The default event variable: water_temp when the data has it, else current_speed."""
    return "water_temp" if "water_temp" in data.fields else CURRENT_SPEED


def event_field(data: HycomData, name: str) -> np.ndarray:
    """Values (time, lat, lon) of an event variable; current_speed is derived from u and v."""
    if name == CURRENT_SPEED:
        return np.hypot(data.fields["water_u"], data.fields["water_v"])
    if name not in data.fields or data.fields[name].ndim != 3:
        available = ", ".join(available_event_variables(data))
        raise InvalidRequestError(f"unknown event variable {name!r}; available: {available}")
    return data.fields[name]


def _fail(path: str | Path, problem: str) -> NoReturn:
    """Raise the one error type of this module, naming the file and the problem."""
    raise InvalidSourceError(f"{path}: {problem}", details={"source": str(path)})


def _short(exc: BaseException) -> str:
    """An exception as one short line (without the file name that netCDF4 appends)."""
    text = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
    text = " ".join(text.split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def check_file(path: Path) -> bool:
    """Reject what is not a complete netCDF/HDF5 file; True for classic (netCDF-3) files."""
    if not path.exists():
        _fail(path, "file not found")
    if path.is_dir():
        _fail(path, "is a directory, not a netCDF file")
    size = path.stat().st_size
    if size == 0:
        _fail(path, "file is empty (0 bytes)")
    try:
        with path.open("rb") as f:
            head = f.read(64)
    except OSError as exc:
        _fail(path, f"cannot be read ({_short(exc)})")
    if head.startswith(_LFS_POINTER):
        _fail(path, "is a Git LFS pointer, not the data (fetch it with 'git lfs pull')")
    if head.startswith(_NETCDF3_MAGICS):
        return True
    if not head.startswith(_HDF5_MAGIC):
        kind = "text" if _looks_like_text(head) else "bytes"
        _fail(path, f"is not a netCDF/HDF5 file (it starts with {kind} {head[:24]!r})")
    expected = _hdf5_end_of_file(head)
    if expected is not None and size < expected:
        _fail(path, f"is truncated: {size} bytes, but its HDF5 superblock says {expected}")
    return False


def _check_classic_size(path: str | Path, ds: xr.Dataset) -> None:
    """Reject a netCDF-3 file smaller than its variables (the library would read zeros)."""
    # A lower bound: the header and padding come on top of the data.
    data = 0
    for var in ds.variables.values():
        itemsize = np.dtype(var.encoding.get("dtype", var.dtype)).itemsize
        data += int(np.prod(var.shape, dtype=np.int64)) * itemsize
    size = path.stat().st_size
    if size < data:
        _fail(path, f"is truncated: {size} bytes, but its variables need at least {data}")


def _looks_like_text(head: bytes) -> bool:
    """True when the bytes decode as UTF-8 without control characters (other than space)."""
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return all(ch.isprintable() or ch in "\t\r\n" for ch in text)


def _hdf5_end_of_file(head: bytes) -> int | None:
    """The file size an HDF5 superblock at offset 0 announces (None when unknown)."""
    version = head[8]
    if version in (0, 1):
        width = head[13]
        base_at = 24 if version == 0 else 28
    elif version in (2, 3):
        width = head[9]
        base_at = 12
    else:
        return None
    if width not in (4, 8) or len(head) < base_at + 3 * width:
        return None
    base = int.from_bytes(head[base_at : base_at + width], "little")
    # The superblock lists base, (free-space or extension), then end-of-file address.
    eof_at = base_at + 2 * width
    eof = int.from_bytes(head[eof_at : eof_at + width], "little")
    undefined = 2 ** (8 * width) - 1
    if undefined in (base, eof):
        return None
    return base + eof


def _read(
    path: str | Path,
    ds: xr.Dataset,
    event_variable: str | None,
    depth_index: int,
    max_load_bytes: int,
) -> HycomData:
    """Validate an open data set and load the chosen depth level of its fields."""
    found = sorted(str(name) for name in ds.variables)
    missing = [name for name in ("water_u", "water_v") if name not in ds.variables]
    if missing:
        hint = ""
        if _OLD_HYCOM_NAMES & set(found):
            hint = " (this looks like an older GOMl0.04 file, whose names are not supported)"
        _fail(path, f"has no {' or '.join(missing)}; variables found: {', '.join(found)}{hint}")

    wanted = [name for name in FIELD_NAMES if name in ds.variables]
    if event_variable is not None and event_variable != CURRENT_SPEED:
        if event_variable not in ds.variables:
            available = [n for n in ds.data_vars if _usable(ds[n])] + [CURRENT_SPEED]
            _fail(
                path,
                f"event variable {event_variable!r} is not in the file; "
                f"available: {', '.join(str(n) for n in available)}",
            )
        if event_variable not in wanted:
            wanted.append(event_variable)
    required = {"water_u", "water_v"} | ({event_variable} if event_variable else set())
    for name in list(wanted):
        if not _usable(ds[name]):
            if name in required:
                _fail(
                    path,
                    f"{name} has dims ({', '.join(map(str, ds[name].dims))}); "
                    f"expected ({', '.join(DIMS_3D)}) or ({', '.join(DIMS_2D)})",
                )
            wanted.remove(name)  # an optional field of another shape: leave it out

    times = _times(path, ds)
    lat, lat_order = _axis(path, ds, "lat", -90.0, 90.0)
    lon, lon_order = _axis(path, ds, "lon", -180.0, 360.0)
    depth_m = _depth(path, ds, depth_index)

    cells = times.size * lat.size * lon.size
    needed = sum(cells * np.dtype(ds[name].dtype).itemsize for name in wanted)
    if needed > max_load_bytes:
        _fail(
            path,
            f"loading {', '.join(wanted)} at one depth needs {needed / 1024**3:.2f} GiB, more than "
            f"max_load_bytes ({max_load_bytes / 1024**3:.2f} GiB); use a smaller extract",
        )

    fields: dict[str, np.ndarray] = {}
    for name in wanted:
        var = ds[name]
        if "depth" in var.dims:
            var = var.isel(depth=depth_index)
        try:
            values = np.asarray(var.values)
        except (OSError, ValueError, RuntimeError, KeyError) as exc:
            _fail(path, f"cannot read {name} (truncated or corrupt file?): {_short(exc)}")
        if not np.issubdtype(values.dtype, np.floating):
            values = values.astype(np.float64)
        values = np.ascontiguousarray(values[:, lat_order][:, :, lon_order])
        values[~np.isfinite(values)] = np.nan
        fields[name] = values

    ocean = np.isfinite(fields["water_u"]).all(axis=0) & np.isfinite(fields["water_v"]).all(axis=0)
    if not ocean.any():
        _fail(path, "has no ocean cell: water_u/water_v are fill somewhere in every cell")
    for values in fields.values():
        values[:, ~ocean] = np.nan  # a cell that is fill in any step is land everywhere

    return HycomData(
        lat=lat,
        lon=lon,
        times=times,
        depth_m=depth_m,
        fields=fields,
        ocean=ocean,
        source=str(path),
        attrs={str(k): _plain(v) for k, v in ds.attrs.items()},
    )


def _usable(var: xr.DataArray) -> bool:
    """True for a (time, depth, lat, lon) or (time, lat, lon) variable."""
    return var.dims in (DIMS_3D, DIMS_2D)


def _times(path: str | Path, ds: xr.Dataset) -> np.ndarray:
    """Decoded times as datetime64[s] (rounded to the second), checked strictly increasing."""
    if "time" not in ds.variables or ds["time"].dims != ("time",):
        _fail(path, "has no 1-D time coordinate")
    raw = ds["time"].variable
    if raw.size == 0:
        _fail(path, "has no time steps")
    units, calendar = raw.attrs.get("units"), raw.attrs.get("calendar", "standard")
    try:
        decoded = xr.decode_cf(xr.Dataset({"time": raw})).time.values
        if not np.issubdtype(decoded.dtype, np.datetime64):
            raise ValueError("not convertible to datetime64")
        ns = decoded.astype("datetime64[ns]").astype(np.int64)
    except (ValueError, TypeError, OverflowError):
        _fail(path, f"times cannot be decoded (units {units!r}, calendar {calendar!r})")
    if np.isnat(decoded).any():
        _fail(path, "has missing (NaT) times")
    # HYCOM's float hours are off by ~1e-10 h; round half up to whole seconds.
    times = ((ns + 500_000_000) // 1_000_000_000).astype("datetime64[s]")
    steps = np.diff(times)
    if (steps <= np.timedelta64(0, "s")).any():
        bad = int(np.flatnonzero(steps <= np.timedelta64(0, "s"))[0])
        kind = "duplicate" if steps[bad] == np.timedelta64(0, "s") else "decreasing"
        _fail(path, f"has {kind} times: step {bad + 1} ({times[bad + 1]}) after {times[bad]}")
    return times


def _axis(
    path: str | Path, ds: xr.Dataset, name: str, lo: float, hi: float
) -> tuple[np.ndarray, slice]:
    """A 1-D coordinate as float64, ascending, with the slice that orders the data the same way."""
    if name not in ds.variables or ds[name].dims != (name,):
        _fail(path, f"has no 1-D {name} coordinate")
    values = np.asarray(ds[name].values, dtype=np.float64)
    if values.size == 0:
        _fail(path, f"has an empty {name} axis")
    if not np.isfinite(values).all() or values.min() < lo or values.max() > hi:
        _fail(path, f"{name} values are missing or outside {lo:g}..{hi:g}")
    steps = np.diff(values)
    if (steps > 0).all():
        order = slice(None)
    elif (steps < 0).all():
        order = slice(None, None, -1)
    else:
        _fail(path, f"{name} is not strictly monotonic")
    values = values[order]
    if name == "lon" and values.max() > 180.0:
        values = np.where(values > 180.0, values - 360.0, values)
        if not (np.diff(values) > 0).all():
            _fail(path, "lon crosses 180 degrees east, which is not supported")
    return values, order


def _depth(path: str | Path, ds: xr.Dataset, depth_index: int) -> float:
    """Depth (m) of the selected level; files without a depth axis are surface fields."""
    levels = ds.sizes.get("depth")
    if levels is None:
        if depth_index != 0:
            _fail(path, f"depth_index {depth_index} is out of range: the file has no depth axis")
        return 0.0
    if not 0 <= depth_index < levels:
        _fail(path, f"depth_index {depth_index} is out of range: the file has {levels} depth(s)")
    if "depth" not in ds.variables:
        return float("nan")
    return float(ds["depth"].values[depth_index])


def _plain(value: object) -> object:
    """A netCDF attribute as a plain Python value (numbers, strings, lists)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def resample(data: HycomData, hours: float) -> HycomData:
    """Every step nearest to start + n * hours (n = 0, 1, ...): coarser frames, same values.

    HYCOM archives come hourly or every few hours; the planners want frames long enough for an
    AUV to move between nodes (ALGORITHMS.md: 24 h by default).
    """
    if not hours > 0:
        raise InvalidRequestError(f"frame hours must be > 0, got {hours!r}")
    elapsed = (data.times - data.times[0]).astype("timedelta64[s]").astype(float) / 3600.0
    targets = np.arange(0.0, elapsed[-1] + 1e-9, hours)
    picked = np.unique(np.abs(elapsed[None, :] - targets[:, None]).argmin(axis=1))
    return HycomData(
        lat=data.lat,
        lon=data.lon,
        times=data.times[picked],
        depth_m=data.depth_m,
        fields={name: values[picked] for name, values in data.fields.items()},
        ocean=data.ocean,
        source=data.source,
        attrs=data.attrs,
    )
