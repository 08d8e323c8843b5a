"""Open and validate HYCOM netCDF output of any supported flavour as HycomData (arrays, or fields
read a time step at a time).

Flavours, told apart by their variable names, all come out with the same names and units:
- GOMu0.04 (the NCSS extracts in /work/shared/data/hycom): `time`, `depth`, `lat`, `lon`,
  int16 packed `water_u`, `water_v`, `water_temp`, `salinity`, `surf_el`.
- GOMl0.04 (experiment 32.5): `MT`, `Depth`, `Latitude` (Mercator-spaced), `Longitude`, float32
  `u`, `v`, `temperature`, `salinity`, `ssh` with fill 1.2676506e30.
- GLBy0.08 (global): GOMu0.04's names, longitudes 0..360 and a `tau` variable whose units
  ("hours since analysis") no calendar decodes.
"""

import dataclasses
import math
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn

import netCDF4
import numpy as np
import xarray as xr

from app.errors import InvalidRequestError, InvalidSourceError
from app.ingest.fields import (
    CURRENT_SPEED,
    FIELD_NAMES,
    QUALITY_KEYS,
    HycomData,
)

# netCDF-C keeps up to 64 MiB of decompressed chunks per variable of an open file by default.
# Read a step at a time, a long source fills that (5 fields: 320 MiB, growing with its steps)
# to no gain, as each pass reads every step once; but a chunk must fit, or every step read
# decompresses it again (a file chunked by whole series). So: the largest chunk, at least 4 MiB.
CHUNK_CACHE_BYTES = 4 * 1024**2
_CHUNK_CACHE_LOCK = threading.Lock()

FLAVOURS = ("GOMu0.04", "GOMl0.04", "GLBy0.08")

# What an ingest holds per cell of its grid beyond the idle process, measured by
# bench/bench_ingest_memory.py (peak RSS of `waitr ingest` on grids of 0.16 to 1.44 M cells, all
# ocean and half land, 3 and 8 steps, fitted on the largest): about 500 bytes per ocean cell
# (the events, hazards and waypoint candidates found there, and a frame's graph as text), 20
# more per ocean cell and step (what each step leaves for the frames after it) and 16 per cell
# whatever it holds (axes, masks, indexes).
INGEST_BYTES_PER_OCEAN_CELL = 500
INGEST_BYTES_PER_OCEAN_CELL_STEP = 20
INGEST_BYTES_PER_CELL = 16
FLOAT64 = 8


class LazyField:
    """One field at one depth as (time, lat, lon), each step read from its source when indexed.

    An integer index gives the step as HycomData holds it (converted, masked, NaN off the
    ocean); a slice or an array of steps gives a LazyField of those steps; np.asarray reads
    every step. Read after HycomData.close(), a file would be opened again: read inside `with`.
    """

    def __init__(
        self,
        source: str | os.PathLike[str],
        name: str,
        var: xr.DataArray,
        orders: tuple[slice | np.ndarray, slice | np.ndarray],
        conversion: tuple[float, float],
        steps: np.ndarray | None = None,
        ocean: np.ndarray | None = None,
    ) -> None:
        self.source, self.name, self.var = source, name, var
        self.orders, self.conversion = orders, conversion
        self.steps = np.arange(var.shape[0]) if steps is None else steps
        self.ocean = ocean  # set once validation has found it; None: nothing masked off it
        self.ndim = 3

    @property
    def shape(self) -> tuple[int, int, int]:
        """(steps, lat, lon)."""
        return (int(self.steps.size), int(self.var.shape[1]), int(self.var.shape[2]))

    def __len__(self) -> int:
        return int(self.steps.size)

    def __getitem__(self, key: object) -> "np.ndarray | LazyField":
        if isinstance(key, int | np.integer):
            values = self.read(int(key))
            _mask(self.name, values)
            if self.ocean is not None:
                values[~self.ocean] = np.nan
            return values
        return LazyField(
            self.source, self.name, self.var, self.orders, self.conversion,
            steps=self.steps[key], ocean=self.ocean,
        )  # fmt: skip

    def __array__(self, dtype: object = None, copy: object = None) -> np.ndarray:
        stacked = np.stack([self[s] for s in range(len(self))])
        return stacked if dtype is None else stacked.astype(dtype)

    def read(self, s: int) -> np.ndarray:
        """Step s on the ascending grid in the normalised units, before any masking."""
        try:
            step = self.var.isel(time=int(self.steps[s])).data  # read here unless dask's
            # One chunk at a time, in this thread: no pool for a single small read.
            values = np.asarray(step.compute(scheduler="synchronous") if is_lazy(step) else step)
        except (OSError, ValueError, RuntimeError, KeyError) as exc:
            problem = f"cannot read {self.name} (truncated or corrupt file?): {_short(exc)}"
            _fail(self.source, problem)
        dtype = values.dtype if np.issubdtype(values.dtype, np.floating) else np.float64
        lat_order, lon_order = self.orders
        # Always a copy: a data set held in memory hands out views of its own arrays, which
        # the conversion and masking below must not change.
        values = np.array(values[lat_order][:, lon_order], dtype=dtype, order="C")
        scale, offset = self.conversion
        if scale != 1.0:
            values *= scale
        if offset != 0.0:
            values += offset
        return values


def is_lazy(values: object) -> bool:
    """True for a dask array (computed on demand), False for anything already in memory."""
    return hasattr(values, "dask")


def by_step(ds: xr.Dataset) -> xr.Dataset:
    """ds with one dask chunk per time step and depth level, so that files merged by
    xr.concat stay lazy (concat loads plain lazy arrays) and a step is read alone."""
    return ds.chunk({dim: 1 for dim in ("time", "depth") if dim in ds.dims})


DIMS_3D = ("time", "depth", "lat", "lon")
DIMS_2D = ("time", "lat", "lon")

# normalised name: (what it is, the names tried for it, in order)
_ALIASES = {
    "time": ("time axis", ("time", "MT")),
    "depth": ("depth axis", ("depth", "Depth")),
    "lat": ("latitude", ("lat", "Latitude")),
    "lon": ("longitude", ("lon", "Longitude")),
    "water_u": ("eastward current", ("water_u", "u")),
    "water_v": ("northward current", ("water_v", "v")),
    "water_temp": ("temperature", ("water_temp", "temperature")),
    "salinity": ("salinity", ("salinity",)),
    "surf_el": ("surface elevation", ("surf_el", "ssh")),
}
_REQUIRED = ("time", "lat", "lon", "water_u", "water_v")
_GOML_NAMES = {"MT", "Depth", "Latitude", "Longitude", "u", "v", "temperature", "ssh"}

# Units spellings seen in HYCOM and CF files, with the (scale, offset) to the normalised units.
_METRES = ("m/s", "m s-1", "m s**-1", "m s^-1", "m.s-1", "m/sec", "meter/sec", "meters/second")
_CENTIMETRES = ("cm/s", "cm s-1", "cm s**-1", "cm s^-1", "cm.s-1", "cm/sec", "centimeters/second")
_CELSIUS = ("degc", "deg_c", "deg c", "degrees_c", "degree_c", "degrees c", "celsius", "c")
_KELVIN = ("k", "kelvin", "degk", "deg_k", "degrees_k")
_SPEED = {**dict.fromkeys(_METRES, (1.0, 0.0)), **dict.fromkeys(_CENTIMETRES, (0.01, 0.0))}
_TEMPERATURE = {**dict.fromkeys(_CELSIUS, (1.0, 0.0)), **dict.fromkeys(_KELVIN, (1.0, -273.15))}
_UNITS = {  # field: (normalised units, the units to suggest, known spellings)
    "water_u": ("m/s", "m/s or cm/s", _SPEED),
    "water_v": ("m/s", "m/s or cm/s", _SPEED),
    "water_temp": ("degC", "degC or K", _TEMPERATURE),
}

# Physical bounds (normalised units); values outside are masked and reported.
_BOUNDS = {
    "water_u": (-3.0, 3.0, "m/s"),
    "water_v": (-3.0, 3.0, "m/s"),
    "water_temp": (0.0, 36.0, "degC"),
    "salinity": (0.0, 45.0, "psu"),
}
# int16 packing rounds to 0.001: a value stored at a bound may decode a hair beyond it.
_BOUND_SLACK = 1e-3
_GAP_FACTOR = 1.5  # a time step longer than this times the median step is a gap
_MAX_GAP_LINES = 5

_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
_NETCDF3_MAGICS = (b"CDF\x01", b"CDF\x02", b"CDF\x05")
_LFS_POINTER = b"version https://git-lfs.github.com/spec/v1"


def open_hycom(
    source: str | os.PathLike[str],
    *,
    event_variable: str | None = None,
    depth_index: int = 0,
    max_load_bytes: int = 8 * 1024**3,
    lazy: bool = False,
) -> HycomData:
    """Open a local HYCOM netCDF file at one depth level, validated, as HycomData.

    lazy: keep the file open and read each time step when it is used (LazyField), so memory
    holds a step, not the file; close() the result when done. Otherwise every step is loaded.
    """
    path = Path(source)
    classic = check_file(path)
    ds = open_netcdf(path, path)
    try:
        if classic:
            check_classic_size(path, ds)
        data = _read(path, ds, event_variable, depth_index, max_load_bytes, flavour_of(ds), lazy)
    except BaseException:
        ds.close()
        raise
    if lazy:
        data.on_close(ds.close)
    else:
        ds.close()
    return data


def open_netcdf(path: Path, name: str | os.PathLike[str]) -> xr.Dataset:
    """A local netCDF file opened lazily: packing applied on read, times left undecoded, a
    chunk cache per variable that holds its largest chunk; name is what errors call it."""
    cache = max(CHUNK_CACHE_BYTES, _largest_chunk_bytes(path) * 5 // 4)
    # The cache is set for the files opened while it is set: set, open, set back.
    with _CHUNK_CACHE_LOCK:
        default = netCDF4.get_chunk_cache()
        netCDF4.set_chunk_cache(cache)
        try:
            # Times are decoded one variable at a time: GLBy0.08's `tau` breaks whole-file
            # decoding.
            return xr.open_dataset(
                path,
                engine="netcdf4",
                decode_times=False,
                decode_timedelta=False,
                mask_and_scale=True,
            )
        except (OSError, ValueError, RuntimeError, KeyError) as exc:
            _fail(name, f"cannot be read as netCDF, corrupt? ({_short(exc)})")
        finally:
            netCDF4.set_chunk_cache(*default)


def _largest_chunk_bytes(path: Path) -> int:
    """Bytes of the largest chunk of any variable in a netCDF file (0: none, or unreadable)."""
    try:
        with netCDF4.Dataset(path) as nc:
            sizes = [
                math.prod(var.chunking()) * np.dtype(var.dtype).itemsize
                for var in nc.variables.values()
                if isinstance(var.chunking(), list)
            ]
    except (OSError, ValueError, RuntimeError, TypeError):
        return 0  # opening it again tells what is wrong
    return max(sizes, default=0)


def read_dataset(
    ds: xr.Dataset,
    source: str,
    *,
    event_variable: str | None = None,
    depth_index: int = 0,
    max_load_bytes: int = 8 * 1024**3,
    flavour: str | None = None,
    lazy: bool = False,
) -> HycomData:
    """Validate and load a data set opened elsewhere (merged files, OPeNDAP); source names it.

    ds may be in any flavour's names or already normalised (normalise_names). Normalised
    names no longer tell GOMl0.04 from GOMu0.04, so pass the flavour_of the data set as it was
    opened; None means find it from ds's names. lazy: fields read a step at a time from ds,
    which must then stay open while they are used.
    """
    if flavour is not None and flavour not in FLAVOURS:
        raise InvalidRequestError(f"unknown flavour {flavour!r}; valid: {', '.join(FLAVOURS)}")
    found = flavour_of(ds) if flavour is None else flavour
    return _read(source, ds, event_variable, depth_index, max_load_bytes, found, lazy)


def normalise_names(ds: xr.Dataset, source: str | os.PathLike[str]) -> xr.Dataset:
    """Rename any flavour's variables and dimensions to GOMu0.04's, lazily; source names ds."""
    renames = _renames(source, ds)
    ds = ds.rename(renames) if renames else ds
    # A coordinate on a dimension of another name (Latitude(Y)): the dimension takes its name.
    for name in ("time", "depth", "lat", "lon"):
        if name in ds.variables and ds[name].ndim == 1 and name not in ds.dims:
            ds = ds.swap_dims({ds[name].dims[0]: name})
    for name in ("lat", "lon"):
        if ds[name].ndim != 1:
            dims = ", ".join(map(str, ds[name].dims))
            _fail(
                source,
                f"{name} has dims ({dims}); expected a 1-D {name} axis (a rectilinear grid)",
            )
    return ds


def flavour_of(ds: xr.Dataset) -> str:
    """Which HYCOM flavour a data set's own names say (ask before normalise_names renames them)."""
    renamed = {present for present, name in _aliases_found(ds).items() if present != name}
    if renamed & _GOML_NAMES:
        return "GOMl0.04"
    return "GLBy0.08" if "tau" in ds.variables else "GOMu0.04"


def _fail(path: str | os.PathLike[str], problem: str) -> NoReturn:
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
        # Its bytes are not quoted: the message reaches API users, and the file may be anything.
        _fail(path, f"is not a netCDF/HDF5 file (it starts with {kind}, not a netCDF signature)")
    expected = _hdf5_end_of_file(head)
    if expected is not None and size < expected:
        _fail(path, f"is truncated: {size} bytes, but its HDF5 superblock says {expected}")
    return False


def check_classic_size(path: str | os.PathLike[str], ds: xr.Dataset) -> None:
    """Reject a netCDF-3 file smaller than its variables (the library would read zeros)."""
    # A lower bound: the header and padding come on top of the data.
    data = 0
    for var in ds.variables.values():
        itemsize = np.dtype(var.encoding.get("dtype", var.dtype)).itemsize
        data += int(np.prod(var.shape, dtype=np.int64)) * itemsize
    size = Path(path).stat().st_size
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


@dataclass
class _Report:
    """Findings (one readable line each) and their counts, gathered while reading."""

    findings: list[str] = field(default_factory=list)
    quality: dict[str, int] = field(default_factory=lambda: dict.fromkeys(QUALITY_KEYS, 0))

    def add(self, line: str, key: str | None = None, count: int = 0) -> None:
        """Note a finding, adding count to quality[key] when a key is given."""
        if key is not None:
            self.quality[key] += count
        self.findings.append(line)


def _read(
    path: str | Path,
    ds: xr.Dataset,
    event_variable: str | None,
    depth_index: int,
    max_load_bytes: int,
    flavour: str,
    lazy: bool = False,
) -> HycomData:
    """Validate an open data set of a flavour, one time step at a time, at the chosen depth.

    lazy: the fields stay LazyFields reading ds; otherwise every step is loaded into arrays.
    """
    report = _Report()
    # A data set opened elsewhere may still be packed (mask_and_scale=False); unpack it here.
    ds = xr.decode_cf(ds, decode_times=False, decode_timedelta=False)
    # Not chunked here: xarray reads a step of a file alone, without dask's few ms a read.
    ds = normalise_names(ds, path)

    variables = _select_fields(path, ds, event_variable, report)
    conversions = {name: _conversion(path, name, var, report) for name, var in variables.items()}
    times = _times(path, ds, report)
    lat, lat_order = _axis(path, ds, "lat", -90.0, 90.0)
    lon, lon_order = _axis(path, ds, "lon", -180.0, 360.0)
    depth_m = _depth(path, ds, depth_index)

    cells = lat.size * lon.size
    loaded = 0 if lazy else sum(cells * times.size * FLOAT64 for _ in variables)
    # Before any field is read: what the grid needs even if it were all land.
    _check_load(path, cells, None, len(variables), times.size, loaded, max_load_bytes)

    fields = {
        name: LazyField(
            path,
            name,
            var.isel(depth=depth_index) if "depth" in var.dims else var,
            (lat_order, lon_order),
            conversions[name],
        )
        for name, var in variables.items()
    }
    ocean = _scan(path, fields, times, report)
    # The scan is cheap (a step at a time); what follows grows with the ocean it found.
    ocean_cells = int(ocean.sum())
    _check_load(path, cells, ocean_cells, len(variables), times.size, loaded, max_load_bytes)
    for lazy_field in fields.values():
        lazy_field.ocean = ocean

    return HycomData(
        lat=lat,
        lon=lon,
        times=times,
        depth_m=depth_m,
        fields=fields if lazy else {name: np.asarray(f) for name, f in fields.items()},
        ocean=ocean,
        source=str(path),
        attrs={str(k): _plain(v) for k, v in ds.attrs.items()},
        flavour=flavour,
        findings=report.findings,
        quality=report.quality,
    )


def load_bytes(
    cells: int, ocean_cells: int | None, fields: int, steps: int, loaded: int = 0
) -> int:
    """The memory an ingest of a grid needs beyond the idle process, by the measured costs
    (bench/bench_ingest_memory.py); with ocean_cells None, the least any grid of that size
    needs (all land). loaded: bytes of fields held whole (a source read all at once)."""
    scan = cells * fields * FLOAT64  # a step of each field, as float64, while it is checked
    per_ocean_cell = INGEST_BYTES_PER_OCEAN_CELL + steps * INGEST_BYTES_PER_OCEAN_CELL_STEP
    ocean = 0 if ocean_cells is None else ocean_cells * per_ocean_cell
    return cells * INGEST_BYTES_PER_CELL + scan + ocean + loaded


def _check_load(
    path: str | Path,
    cells: int,
    ocean_cells: int | None,
    fields: int,
    steps: int,
    loaded: int,
    max_load_bytes: int,
) -> None:
    """Refuse a source whose ingest would need more than max_load_bytes."""
    needed = load_bytes(cells, ocean_cells, fields, steps, loaded)
    if needed <= max_load_bytes:
        return
    what = f"{cells:,} cells" + ("" if ocean_cells is None else f", {ocean_cells:,} of them ocean")
    _fail(
        path,
        f"its grid ({what}) needs about {needed / 1024**3:.2f} GiB to ingest, more than "
        f"max_load_bytes ({max_load_bytes / 1024**3:.2f} GiB); use a smaller extract "
        "(lat_range/lon_range)",
    )


def _scan(
    path: str | Path, fields: dict[str, LazyField], times: np.ndarray, report: _Report
) -> np.ndarray:
    """Read every step once: the checks of fill, infinite and out-of-bounds values; the ocean.

    Refuses a step with no current anywhere, and a source with no cell of current in every
    step. Cells that are fill only sometimes are reported; the ocean is where water_u and
    water_v are valid (finite, within bounds) in every step.
    """
    ever_fill = always_fill = ocean = None
    empty_steps, first_empty = 0, None
    masked = {name: dict.fromkeys(("infinite", "above", "below"), 0) for name in fields}
    for s in range(times.size):
        step = {name: f.read(s) for name, f in fields.items()}
        fill_u, fill_v = np.isnan(step["water_u"]), np.isnan(step["water_v"])
        fill = fill_u | fill_v
        if fill.all():
            empty_steps += 1
            if first_empty is None:
                first_empty = (s, bool(fill_u.all()), bool(fill_v.all()))
        ever_fill = fill if ever_fill is None else ever_fill | fill
        always_fill = fill if always_fill is None else always_fill & fill
        for name, values in step.items():
            for kind, count in _mask(name, values).items():
                masked[name][kind] += count
        valid = np.isfinite(step["water_u"]) & np.isfinite(step["water_v"])
        ocean = valid if ocean is None else ocean & valid

    if empty_steps == times.size:
        _fail(path, "has no ocean cell: water_u/water_v are fill somewhere in every cell")
    if first_empty is not None:
        s, no_u, no_v = first_empty
        names = [n for n, empty in (("water_u", no_u), ("water_v", no_v)) if empty]
        if names:
            verb = "has" if len(names) == 1 else "have"
            what = f"{' and '.join(names)} {verb} no value in any cell"
        else:
            what = "no cell has both water_u and water_v"
        _fail(
            path,
            f"time step {s} ({_iso(times[s])}) is all fill: {what}; "
            "drop that step or repair the file",
        )
    changes = int((ever_fill & ~always_fill).sum())
    if changes:
        report.add(
            f"land mask changes over time in {_count(changes, 'cell')} (fill in some steps, "
            "not all): treated as land in every step",
            "land_mask_changes",
            changes,
        )
    for name, counts in masked.items():
        if counts["infinite"]:
            line = f"{_count(counts['infinite'], name + ' value')} infinite, masked"
            report.add(line, "masked_infinite", counts["infinite"])
        if name in _BOUNDS:
            lo, hi, units = _BOUNDS[name]
            for side, limit in (("above", hi), ("below", lo)):
                if counts[side]:
                    values = _count(counts[side], name + " value")
                    line = f"{values} {side} {limit:g} {units} masked"
                    report.add(line, "masked_out_of_bounds", counts[side])
    if not ocean.any():
        _fail(path, "has no ocean cell: water_u/water_v are fill somewhere in every cell")
    return ocean


def _mask(name: str, values: np.ndarray) -> dict[str, int]:
    """Set infinite values, and values outside the field's physical bounds, to NaN; counts."""
    infinite = np.isinf(values)
    counts = {"infinite": int(infinite.sum()), "above": 0, "below": 0}
    if counts["infinite"]:
        values[infinite] = np.nan
    if name in _BOUNDS:
        lo, hi, _ = _BOUNDS[name]
        for side, outside in (
            ("above", values > hi + _BOUND_SLACK),
            ("below", values < lo - _BOUND_SLACK),
        ):
            counts[side] = int(outside.sum())
            if counts[side]:
                values[outside] = np.nan
    return counts


def _aliases_found(ds: xr.Dataset) -> dict[str, str]:
    """{name in ds: normalised name} for each alias ds holds, the first tried winning."""
    found = {}
    by_lower = {str(v).lower(): v for v in ds.variables}
    for name, (_, aliases) in _ALIASES.items():
        present = next((alias for alias in aliases if alias in ds.variables), None)
        if present is None:
            # The same names in another case: CF files often write latitude, longitude.
            present = next((by_lower[a.lower()] for a in aliases if a.lower() in by_lower), None)
        if present is not None:
            found[present] = name
    return found


def _renames(path: str | os.PathLike[str], ds: xr.Dataset) -> dict[str, str]:
    """The renames that normalise ds's names; fails naming every required name it lacks."""
    found = _aliases_found(ds)
    missing = [
        f"no {_ALIASES[name][0]}: tried {', '.join(_ALIASES[name][1])}"
        for name in _REQUIRED
        if name not in found.values()
    ]
    if missing:
        names = ", ".join(sorted(str(name) for name in ds.variables))
        _fail(path, f"has {'; '.join(missing)}; variables found: {names}")
    return {present: name for present, name in found.items() if present != name}


def _standard_dims(dims: tuple) -> tuple[str, ...] | None:
    """The standard order of a field's dims when they are one, in any order; else None."""
    for standard in (DIMS_3D, DIMS_2D):
        if sorted(map(str, dims)) == sorted(standard):
            return standard
    return None


def _describe_dims(name: str, dims: tuple) -> str:
    """Why a field's dims are refused, as one line."""
    listed = ", ".join(map(str, dims))
    if len(dims) not in (3, 4):
        return (
            f"{name} has dims ({listed}), {len(dims)} of them; expected 4 "
            f"({', '.join(DIMS_3D)}) or 3 ({', '.join(DIMS_2D)})"
        )
    return (
        f"{name} has dims ({listed}); expected ({', '.join(DIMS_3D)}) or "
        f"({', '.join(DIMS_2D)}), in any order"
    )


def _select_fields(
    path: str | Path, ds: xr.Dataset, event_variable: str | None, report: _Report
) -> dict[str, xr.DataArray]:
    """The fields to load, lazily, in standard dimension order, checked for dims and packing."""
    wanted = [name for name in FIELD_NAMES if name in ds.variables]
    if event_variable is not None and event_variable != CURRENT_SPEED:
        if event_variable not in ds.variables:
            usable = [str(n) for n in ds.data_vars if _standard_dims(ds[n].dims)]
            _fail(
                path,
                f"event variable {event_variable!r} is not in the file; "
                f"available: {', '.join(usable + [CURRENT_SPEED])}",
            )
        if event_variable not in wanted:
            wanted.append(event_variable)
    required = {"water_u", "water_v"} | ({event_variable} if event_variable else set())

    variables = {}
    for name in wanted:
        var = ds[name]
        standard = _standard_dims(var.dims)
        if standard is None:
            if name in required:
                _fail(path, _describe_dims(name, var.dims))
            report.add(f"left out {name}: {_describe_dims(name, var.dims)}")
            continue
        _check_packing(path, name, var)
        if var.dims != standard:
            dims = ", ".join(map(str, var.dims))
            report.add(f"transposed {name} from ({dims})", "transposed_variables", 1)
            var = var.transpose(*standard)
        variables[name] = var
    return variables


def _check_packing(path: str | Path, name: str, var: xr.DataArray) -> None:
    """Refuse integers stored without scale_factor/add_offset: their units cannot be known."""
    stored = np.dtype(var.encoding.get("dtype", var.dtype))
    packed = "scale_factor" in var.encoding or "add_offset" in var.encoding
    if stored.kind in "iu" and not packed:
        _fail(
            path,
            f"{name} is stored as {stored} without scale_factor or add_offset, so the units of "
            "its values cannot be known; add the packing attributes or store floats",
        )


def _conversion(
    path: str | Path, name: str, var: xr.DataArray, report: _Report
) -> tuple[float, float]:
    """(scale, offset) that bring a field to m/s or degC, from its units attribute."""
    if name not in _UNITS:
        return 1.0, 0.0
    target, accepted, spellings = _UNITS[name]
    units = var.attrs.get("units")
    if units is None or not str(units).strip():
        report.add(f"{name} has no units attribute; read as {target}")
        return 1.0, 0.0
    key = " ".join(str(units).split()).lower().replace("°", "deg")
    if key not in spellings:
        _fail(
            path,
            f"{name} has units {units!r}, which cannot be converted to {target}; "
            f"use {accepted} (any usual spelling)",
        )
    scale, offset = spellings[key]
    if (scale, offset) != (1.0, 0.0):
        report.add(f"converted {name} from {units} to {target}", "converted_units", 1)
    return scale, offset


def _count(count: int, noun: str) -> str:
    """A count with its noun, plural when it is not 1: "1 value", "3 values"."""
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"


def _iso(t: np.datetime64) -> str:
    """A UTC time as ISO 8601 to the minute (to the second when it has seconds)."""
    minute = t.astype("datetime64[m]")
    return f"{minute if minute == t else t.astype('datetime64[s]')}Z"


def _hours(seconds: float) -> str:
    """A duration in hours, without trailing zeros."""
    return f"{seconds / 3600.0:.6g} h"


def _times(path: str | Path, ds: xr.Dataset, report: _Report) -> np.ndarray:
    """Decoded times as datetime64[s] (rounded to the second), strictly increasing; gaps noted."""
    if ds["time"].dims != ("time",):
        _fail(path, f"time has dims ({', '.join(map(str, ds['time'].dims))}); expected (time)")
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
    steps = np.diff(times).astype(np.int64)
    if (steps <= 0).any():
        bad = int(np.flatnonzero(steps <= 0)[0])
        kind = "duplicate" if steps[bad] == 0 else "decreasing"
        _fail(
            path,
            f"has {kind} times: step {bad + 1} ({_iso(times[bad + 1])}) after {_iso(times[bad])}",
        )
    if steps.size:
        median = float(np.median(steps))
        gaps = np.flatnonzero(steps > _GAP_FACTOR * median)
        report.quality["time_gaps"] += int(gaps.size)
        for at in gaps[:_MAX_GAP_LINES]:
            report.add(
                f"gap of {_hours(steps[at])} before {_iso(times[at + 1])} "
                f"(median step {_hours(median)})"
            )
        if gaps.size > _MAX_GAP_LINES:
            report.add(f"and {_count(int(gaps.size) - _MAX_GAP_LINES, 'more time gap')}")
    return times


def _axis(
    path: str | Path, ds: xr.Dataset, name: str, lo: float, hi: float
) -> tuple[np.ndarray, slice | np.ndarray]:
    """A 1-D coordinate as float64, ascending, with the index that orders the data the same way.

    Longitudes 0..360 come back in -180..180, reordered to ascend. The spacing may vary
    (GOMl0.04 latitudes are Mercator-spaced): only strict monotony is required.
    """
    values = np.asarray(ds[name].values, dtype=np.float64)
    if values.size == 0:
        _fail(path, f"has an empty {name} axis")
    if not np.isfinite(values).all():
        _fail(path, f"{name} values are missing (NaN or infinite)")
    if values.min() < lo or values.max() > hi:
        _fail(
            path,
            f"{name} values outside {lo:g}..{hi:g} (found {values.min():g}..{values.max():g})",
        )
    steps = np.diff(values)
    order: slice | np.ndarray
    if (steps > 0).all():
        order = slice(None)
    elif (steps < 0).all():
        order = slice(None, None, -1)
    else:
        wrong = steps <= 0 if steps[0] > 0 else steps >= 0
        at = int(np.flatnonzero(wrong)[0]) + 1
        _fail(
            path,
            f"{name} is not strictly monotonic: {values[at - 1]:g} then {values[at]:g} "
            f"at index {at}",
        )
    values = values[order]
    if name == "lon" and values.max() > 180.0:
        wrapped = np.where(values > 180.0, values - 360.0, values)
        wrap_order = np.argsort(wrapped, kind="stable")
        wrapped = wrapped[wrap_order]
        new_steps = np.diff(wrapped)
        if (new_steps <= 0).any():
            _fail(path, "lon repeats a longitude once 0..360 is read as -180..180 (0 and 360?)")
        # A box across 180 E leaves a hole in -180..180; a global axis does not.
        if new_steps.size and new_steps.max() > 2.0 * np.abs(steps).max():
            _fail(path, "lon crosses 180 degrees east without going round the globe; unsupported")
        order = np.arange(values.size)[order][wrap_order]
        values = wrapped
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


def resample(data: HycomData, hours: float, anchor: np.datetime64 | None = None) -> HycomData:
    """Every step nearest to anchor + n * hours: coarser frames, same values.

    HYCOM archives come hourly or every few hours; the planners want frames long enough for an
    AUV to move between nodes (ALGORITHMS.md: 24 h by default). anchor defaults to the first
    step; a source that continues a data set gives one of its times, so that the new frames
    keep the data set's spacing. Findings and quality counts are those of the full data set.
    """
    if not hours > 0:
        raise InvalidRequestError(f"frame hours must be > 0, got {hours!r}")
    start = data.times[0] if anchor is None else anchor
    elapsed = (data.times - start).astype("timedelta64[s]").astype(float) / 3600.0
    first = math.ceil(elapsed[0] / hours - 1e-9) * hours
    targets = np.arange(first, elapsed[-1] + 1e-9, hours)
    if targets.size == 0:
        raise InvalidSourceError(
            f"{data.source}: no step lies on the data set's frames (every {hours:g} h from "
            f"{str(start)[:16]}Z); give a source that reaches the next one"
        )
    picked = np.unique(np.abs(elapsed[None, :] - targets[:, None]).argmin(axis=1))
    return dataclasses.replace(
        data,
        times=data.times[picked],
        fields={name: values[picked] for name, values in data.fields.items()},
        findings=list(data.findings),
        quality=dict(data.quality),
    )
