"""Synthetic HYCOM surface output: Loop Current, shedding eddies, moving fronts, noise.

The default file has the schema of the real GOMu0.04 NCSS extracts (see
/work/shared/data/hycom/README.md): int16 packed variables on the real 0.04 degree grid, one depth
level (0 m), land as fill. Sea surface height is built first and the currents are its geostrophic
velocities, so currents, temperature, salinity and elevation stay consistent with each other.

The same scene can be written in the layout of two other flavours: GOMl0.04 (experiment 32.5:
its own names, float32 with fill 1.2676506e30, Mercator-spaced latitudes) and GLBy0.08 (the
global grid: every other longitude, as 0..360, and a `tau` variable).
"""

import math
import numbers
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import netCDF4
import numpy as np
from scipy import ndimage

from app.errors import InvalidRequestError
from app.geo import KM_PER_DEG_LAT
from app.ingest.hycom import FLAVOURS
from app.land import is_ocean

# The full GOMu0.04 grid. HYCOM keeps lat/lon in float32 and serves them widened to float64; the
# synthetic grid reproduces those exact values so that sub-boxes line up with real extracts.
GRID_LAT0 = 18.12
GRID_LON0 = -98.0
GRID_STEP = 0.04
GRID_NLAT = 346
GRID_NLON = 541
# Real longitudes repeat every degree: whole degrees plus these offsets in units of 2**-15 degree
# (read from the real files; they are not the nearest float32 values of -98 + 0.04 j).
_LON_OFFSETS = (
    0, 1310, 2622, 3932, 5244, 6554, 7864, 9176, 10486, 11796, 13108, 14418, 15728,
    17040, 18350, 19660, 20972, 22282, 23592, 24904, 26214, 27524, 28836, 30146, 31458,
)  # fmt: skip

# Named boxes (lat_range, lon_range); "west" is the box of the small real extracts.
REGIONS: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "gulf": ((18.12, 31.92), (-98.0, -76.40)),
    "loop": ((21.0, 28.0), (-90.0, -80.0)),
    "west": ((21.0, 23.0), (-98.0, -96.0)),
}

FILL = np.int16(-30000)
SCALE = np.float32(0.001)
HOURS_EPOCH = np.datetime64("2000-01-01T00:00:00", "s")
GOML_FILL = np.float32(1.2676506e30)
GOML_EPOCH = np.datetime64("1900-12-31T00:00:00", "s")
# GOMl0.04's names of the normalised variables and coordinates.
GOML_NAMES = {
    "time": "MT",
    "depth": "Depth",
    "lat": "Latitude",
    "lon": "Longitude",
    "water_u": "u",
    "water_v": "v",
    "water_temp": "temperature",
    "salinity": "salinity",
    "surf_el": "ssh",
}

G = 9.81
OMEGA = 7.2921e-5

# Sea surface height (m): Gulf water sits at ETA_LOW, warm Loop/eddy water ETA_WARM higher.
ETA_LOW = -0.15
ETA_WARM = 0.55
FRONT_WIDTH_KM = 38.0  # tanh half-width of the Loop Current front: sets its ~1.3 m/s core speed
LOOP_TILT_DEG = 20.0
SHED_RAMP_DAYS = 12.0  # an eddy pinches off (and the loop retreats) over this many days
EDDY_LIFETIME_DAYS = 300.0
EDDY_DECAY_DAYS = 300.0
COAST_DAMP_KM = 8.0  # currents fade within a few cells of land (no flow into the coast)
MAX_SPEED = 3.0

# name: (dims, units, standard_name, long_name, add_offset, NAVO_code)
_VARIABLES = {
    "water_u": (4, "m/s", "eastward_sea_water_velocity", "Eastward Water Velocity", 0.0, 17),
    "water_v": (4, "m/s", "northward_sea_water_velocity", "Northward Water Velocity", 0.0, 18),
    "water_temp": (4, "degC", "sea_water_potential_temperature", "Water Temperature", 20.0, 15),
    "salinity": (4, "psu", "sea_water_salinity", "Salinity", 20.0, 16),
    "surf_el": (3, "m", "sea_surface_elevation", "Water Surface Elevation", 0.0, 32),
}


def grid_lat() -> np.ndarray:
    """Latitudes of the full GOMu0.04 grid (float64 holding the file's float32 values)."""
    exact = GRID_LAT0 + GRID_STEP * np.arange(GRID_NLAT)
    return exact.astype(np.float32).astype(np.float64)


def grid_lon() -> np.ndarray:
    """Longitudes of the full GOMu0.04 grid (float64, exactly as in the real extracts)."""
    j = np.arange(GRID_NLON)
    offsets = np.asarray(_LON_OFFSETS, dtype=np.float64)[j % 25] / 2.0**15
    return GRID_LON0 + j // 25 + offsets


def write_synthetic(
    path: str | os.PathLike[str],
    *,
    seed: int = 0,
    frames: int = 8,
    hours_per_frame: float = 24.0,
    region: str = "gulf",
    start: str = "2024-01-01T00:00:00",
    lat_range: tuple[float, float] | None = None,
    lon_range: tuple[float, float] | None = None,
    flavour: str = "GOMu0.04",
) -> Path:
    """Write a synthetic HYCOM file of a flavour's layout with `frames` steps; return its path."""
    if not isinstance(flavour, str) or flavour not in FLAVOURS:
        raise InvalidRequestError(f"unknown flavour {flavour!r}; valid: {', '.join(FLAVOURS)}")
    if not _is_int(seed) or seed < 0:
        raise InvalidRequestError(f"seed must be an integer >= 0, got {seed!r}")
    if not _is_int(frames) or frames < 1:
        raise InvalidRequestError(f"frames (time steps) must be an integer >= 1, got {frames!r}")
    seed, frames = int(seed), int(frames)
    if not (math.isfinite(hours_per_frame) and hours_per_frame > 0):
        raise InvalidRequestError(f"hours_per_frame must be > 0, got {hours_per_frame!r}")
    t0 = _parse_start(start)
    lat_idx, lon_idx = _select_box(region, lat_range, lon_range)

    hours = (t0 - HOURS_EPOCH) / np.timedelta64(3600, "s") + hours_per_frame * np.arange(frames)
    days = (hours - hours[0]) / 24.0
    scene = _Scene(seed, t0, float(days[-1]), lat_idx, lon_idx)
    grid = _Grid.of(flavour, scene, lon_idx)

    out = Path(path)
    if not out.parent.is_dir():
        raise InvalidRequestError(f"cannot write {out}: its directory does not exist")
    # Write beside the target and rename, so a crash never leaves a half-written data set.
    tmp = out.with_name(out.name + ".part")
    try:
        with netCDF4.Dataset(tmp, "w", format="NETCDF4") as nc:
            _write_header(nc, flavour, grid, hours, seed, hours_per_frame, region)
            for i, day in enumerate(days):
                for name, values in scene.step(float(day)).items():
                    rank, offset = _VARIABLES[name][0], _VARIABLES[name][4]
                    values = grid.sample(values)
                    if flavour == "GOMl0.04":
                        stored = np.where(grid.ocean, values, GOML_FILL).astype(np.float32)
                    else:
                        stored = _pack(values, offset, grid.ocean)
                    var = nc[GOML_NAMES[name] if flavour == "GOMl0.04" else name]
                    if rank == 4:
                        var[i, 0] = stored
                    else:
                        var[i] = stored
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def mercator_lat(lat_lo: float, lat_hi: float, lon_step: float = GRID_STEP) -> np.ndarray:
    """Latitudes from lat_lo up to lat_hi in equal steps of Mercator y, as on GOMl0.04's grid.

    A Mercator grid keeps cells square: each latitude step is lon_step times cos(latitude).
    """
    lo, hi = np.radians(lat_lo), np.radians(lat_hi)
    y_lo, y_hi = np.log(np.tan(np.pi / 4 + lo / 2)), np.log(np.tan(np.pi / 4 + hi / 2))
    step = np.radians(lon_step)
    count = int(np.floor((y_hi - y_lo) / step + 1e-9)) + 1
    y = y_lo + step * np.arange(count)
    lat = np.degrees(2 * np.arctan(np.exp(y)) - np.pi / 2)
    lat[0] = lat_lo  # exactly, not through the round trip
    return lat


@dataclass(frozen=True)
class _Grid:
    """The grid a flavour's file is written on, and how the scene's fields reach it."""

    lat: np.ndarray
    lon: np.ndarray
    ocean: np.ndarray  # bool (lat, lon)
    cols: np.ndarray  # the scene column of each written longitude
    rows: np.ndarray | None = None  # for other latitudes: the scene row below each,
    weights: np.ndarray | None = None  # and how far toward the row above it lies (0..1)

    @classmethod
    def of(cls, flavour: str, scene: "_Scene", lon_idx: slice) -> "_Grid":
        """The flavour's grid over the scene's box."""
        every = np.arange(scene.lon.size)
        if flavour == "GOMu0.04":
            return cls(scene.lat, scene.lon, scene.ocean, every)
        if flavour == "GLBy0.08":
            # GLBy0.08 has every other GOMu0.04 longitude (0.08 degree), counted from 98 W.
            cols = every[(lon_idx.start + every) % 2 == 0]
            if cols.size < 2:
                raise InvalidRequestError(
                    "lon_range holds fewer than 2 points of the GLBy0.08 grid (0.08 degree)"
                )
            lon = np.round(scene.lon[cols] + 360.0, 2)
            return cls(np.round(scene.lat, 2), lon, scene.ocean[:, cols], cols)
        lat = mercator_lat(float(scene.lat[0]), float(scene.lat[-1]))
        rows = np.clip(np.searchsorted(scene.lat, lat, side="right") - 1, 0, scene.lat.size - 2)
        below, above = scene.lat[rows], scene.lat[rows + 1]
        weights = np.clip((lat - below) / (above - below), 0.0, 1.0)
        # Interpolated cells are sea only where both scene rows are: no value comes from land.
        ocean = scene.ocean[rows] & scene.ocean[rows + 1]
        return cls(lat, scene.lon, ocean, every, rows, weights)

    def sample(self, values: np.ndarray) -> np.ndarray:
        """A scene field (scene lat, scene lon) on this grid (lat, lon)."""
        values = values[:, self.cols]
        if self.rows is None or self.weights is None:
            return values
        below, above = values[self.rows], values[self.rows + 1]
        return below + self.weights[:, None] * (above - below)


def _is_int(value: object) -> bool:
    """True for integers (numpy's too), not for bools."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _parse_start(start: str) -> np.datetime64:
    """Parse an ISO start time (UTC) to datetime64[s]."""
    text = start.strip().removesuffix("Z")
    try:
        value = np.datetime64(text, "s")
    except ValueError as exc:
        raise InvalidRequestError(f"start is not an ISO date-time: {start!r}") from exc
    if np.isnat(value):
        raise InvalidRequestError(f"start is not an ISO date-time: {start!r}")
    return value


def _select_box(
    region: str,
    lat_range: tuple[float, float] | None,
    lon_range: tuple[float, float] | None,
) -> tuple[slice, slice]:
    """Index slices of the full grid for a named region, overridden by explicit ranges."""
    if region not in REGIONS:
        raise InvalidRequestError(f"unknown region {region!r}; known: {', '.join(REGIONS)}")
    default_lat, default_lon = REGIONS[region]
    lat_slice = _axis_slice("lat", grid_lat(), lat_range or default_lat)
    lon_slice = _axis_slice("lon", grid_lon(), lon_range or default_lon)
    return lat_slice, lon_slice


def _axis_slice(name: str, axis: np.ndarray, bounds: tuple[float, float]) -> slice:
    """Slice of the grid points inside bounds (a little tolerance for the float32 grid)."""
    lo, hi = (float(b) for b in bounds)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise InvalidRequestError(f"{name}_range must be two increasing numbers, got {bounds!r}")
    inside = np.flatnonzero((axis >= lo - 1e-3) & (axis <= hi + 1e-3))
    if inside.size < 2:
        raise InvalidRequestError(
            f"{name}_range {bounds!r} holds fewer than 2 points of the GOMu0.04 grid "
            f"({axis[0]:.2f}..{axis[-1]:.2f})"
        )
    return slice(int(inside[0]), int(inside[-1]) + 1)


@lru_cache(maxsize=1)
def _full_grid_land() -> tuple[np.ndarray, np.ndarray]:
    """Ocean mask and distance to land (km) on the full grid, padded by one cell each side."""
    lon2, lat2 = np.meshgrid(grid_lon(), grid_lat())
    ocean = is_ocean(lat2, lon2)
    # Lakes and lagoons cut off from the sea are land for an ocean model.
    labels, _ = ndimage.label(ocean)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    ocean = labels == np.argmax(sizes)
    spacing = (
        GRID_STEP * KM_PER_DEG_LAT,
        GRID_STEP * KM_PER_DEG_LAT * math.cos(math.radians(25.0)),
    )
    coast_km = ndimage.distance_transform_edt(ocean, sampling=spacing)
    ocean, coast_km = np.pad(ocean, 1, mode="edge"), np.pad(coast_km, 1, mode="edge")
    ocean.flags.writeable = False
    coast_km.flags.writeable = False
    return ocean, coast_km


def _sigmoid(z: np.ndarray) -> np.ndarray:
    """Smooth step from 0 to 1 around z = 0."""
    return 0.5 * (1.0 + np.tanh(z))


def _smoothstep(x: float) -> float:
    """Cubic ramp from 0 (x <= 0) to 1 (x >= 1)."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True)
class _Modes:
    """Travelling plane waves whose sum is a smooth random field that changes with time."""

    kx: np.ndarray  # rad/km
    ky: np.ndarray
    omega: np.ndarray  # rad/day
    phase: np.ndarray
    amp: np.ndarray
    mod_freq: np.ndarray  # rad/day of the slow amplitude modulation
    mod_phase: np.ndarray

    @classmethod
    def draw(
        cls,
        rng: np.random.Generator,
        n: int,
        wavelength_km: tuple[float, float],
        drift_km_day: tuple[float, float],
        rms: float,
    ) -> "_Modes":
        """Random modes drifting west (like Rossby waves) with the given total RMS."""
        k = 2 * np.pi / rng.uniform(*wavelength_km, n)
        angle = rng.uniform(0, 2 * np.pi, n)
        kx, ky = k * np.cos(angle), k * np.sin(angle)
        cx, cy = -rng.uniform(*drift_km_day, n), rng.normal(0.0, 1.5, n)
        amp = rng.uniform(0.5, 1.0, n)
        amp *= rms / math.sqrt(np.sum(amp**2) / 2)
        return cls(
            kx=kx,
            ky=ky,
            omega=kx * cx + ky * cy,
            phase=rng.uniform(0, 2 * np.pi, n),
            amp=amp,
            mod_freq=2 * np.pi / rng.uniform(20.0, 60.0, n),
            mod_phase=rng.uniform(0, 2 * np.pi, n),
        )

    def field(self, x_km: np.ndarray, y_km: np.ndarray, day: float) -> np.ndarray:
        """Value on the (y, x) grid at a time; separable: cos(a + b) = cos a cos b - sin a sin b."""
        weight = self.amp * (0.8 + 0.2 * np.cos(self.mod_freq * day + self.mod_phase))
        along_x = np.outer(x_km, self.kx)
        along_y = np.outer(y_km, self.ky) + self.phase - self.omega * day
        y_part = np.concatenate([np.cos(along_y) * weight, np.sin(along_y) * weight], axis=1)
        x_part = np.concatenate([np.cos(along_x), -np.sin(along_x)], axis=1)
        # einsum, not BLAS: threaded BLAS is slower on a busy machine for so small a product.
        return np.einsum("yk,xk->yx", y_part, x_part)


@dataclass(frozen=True)
class _Eddy:
    """A warm-core ring shed from the tip of the Loop Current, drifting west-southwest."""

    birth_day: float
    lon: float
    lat: float
    speed_km_day: float
    heading: float  # radians, counter-clockwise from east
    radius_km: float
    amp: float  # fraction of the Loop's warm-water anomaly

    def shape(self, lon: np.ndarray, lat: np.ndarray, day: float) -> np.ndarray | None:
        """Warm-water fraction of the eddy at a time (None before it forms or after it dies)."""
        age = day - self.birth_day
        if not -SHED_RAMP_DAYS / 2 < age < EDDY_LIFETIME_DAYS:
            return None
        strength = (
            self.amp
            * _smoothstep((age + SHED_RAMP_DAYS / 2) / SHED_RAMP_DAYS)
            * math.exp(-max(age, 0.0) / EDDY_DECAY_DAYS)
            * (1.0 - _smoothstep((age - EDDY_LIFETIME_DAYS + 60.0) / 60.0))
        )
        travelled = self.speed_km_day * max(age, 0.0)
        lat_c = self.lat + travelled * math.sin(self.heading) / KM_PER_DEG_LAT
        lon_c = self.lon + travelled * math.cos(self.heading) / (
            KM_PER_DEG_LAT * math.cos(math.radians(lat_c))
        )
        dx = (lon - lon_c) * KM_PER_DEG_LAT * np.cos(np.radians(lat))
        dy = (lat - lat_c) * KM_PER_DEG_LAT
        return strength * np.exp(-(dx**2 + dy**2) / (2 * self.radius_km**2))


class _Scene:
    """Every random choice of one synthetic data set, and its fields at any time."""

    def __init__(
        self, seed: int, start: np.datetime64, end_day: float, lat_idx: slice, lon_idx: slice
    ) -> None:
        self.seed = seed
        self.lat = grid_lat()[lat_idx]
        self.lon = grid_lon()[lon_idx]
        # Work on the box plus one cell each side, so that centred differences reach its edges.
        lat_p = np.concatenate([self.lat[:1] - GRID_STEP, self.lat, self.lat[-1:] + GRID_STEP])
        lon_p = np.concatenate([self.lon[:1] - GRID_STEP, self.lon, self.lon[-1:] + GRID_STEP])
        self.lon2, self.lat2 = np.meshgrid(lon_p, lat_p)
        ocean_p, coast_p = _full_grid_land()
        rows = slice(lat_idx.start, lat_idx.stop + 2)
        cols = slice(lon_idx.start, lon_idx.stop + 2)
        self.ocean = ocean_p[rows, cols][1:-1, 1:-1]
        self.coast_km = coast_p[rows, cols]
        year_start = start.astype("datetime64[Y]").astype("datetime64[s]")
        self.start_doy = float((start - year_start) / np.timedelta64(86400, "s"))

        rng = np.random.default_rng([seed, 0])
        self.shed_period = rng.uniform(80.0, 100.0)
        self.first_shed = rng.uniform(3.0, 8.0)
        # (relative amplitude, lobes, rad/day, phase): meanders of ~150-450 km along the front
        self.meanders = [
            (0.04, 3, rng.uniform(0.08, 0.14), rng.uniform(0, 2 * np.pi)),
            (0.03, 7, rng.uniform(0.35, 0.5), rng.uniform(0, 2 * np.pi)),
        ]
        self.plume_phase = rng.uniform(0, 2 * np.pi)
        self.ssh_modes = _Modes.draw(
            np.random.default_rng([seed, 1]), 24, (150, 500), (2, 6), 0.035
        )
        self.temp_modes = _Modes.draw(np.random.default_rng([seed, 2]), 24, (150, 450), (1, 4), 0.3)
        self.cold_fronts = self._draw_cold_fronts(np.random.default_rng([seed, 3]), end_day)
        self._eddies: dict[int, _Eddy] = {}

        self.x_km = (lon_p + 86.0) * KM_PER_DEG_LAT * math.cos(math.radians(25.0))
        self.y_km = (lat_p - 25.0) * KM_PER_DEG_LAT
        self.cos_lat = np.cos(np.radians(self.lat2))
        self.coriolis = 2 * OMEGA * np.sin(np.radians(self.lat2))
        self.shelf = np.exp(-self.coast_km / 60.0)
        self.fresh_coast = 0.8 * self.shelf * _sigmoid((self.lat2 - 27.5) * 2.0)
        self.static_warm = self._static_warm()
        self.plumes = 6.0 * self._blob(-89.6, 28.9, 90.0, 35.0) + 3.5 * self._blob(
            -91.8, 29.3, 60.0, 30.0
        )

    def _static_warm(self) -> np.ndarray:
        """Warm-water fraction of the Caribbean, the Florida Straits and the Gulf Stream side."""
        lon, lat, w = self.lon2, self.lat2, FRONT_WIDTH_KM
        km_lon = KM_PER_DEG_LAT * self.cos_lat
        # The Yucatan Current narrows and speeds up toward the channel, not off Belize.
        w_yucatan = w * (1.0 + 0.5 * np.maximum(21.0 - lat, 0.0))
        caribbean = _sigmoid((22.0 - lat) * KM_PER_DEG_LAT / w) * _sigmoid(
            (lon + 87.2) * km_lon / w_yucatan
        )
        straits = _sigmoid((23.95 - lat) * KM_PER_DEG_LAT / w) * _sigmoid((lon + 84.0) * km_lon / w)
        # The Gulf Stream leaves the coast north of Cape Canaveral.
        edge = -79.75 + 0.25 * np.maximum(lat - 27.5, 0.0)
        atlantic = _sigmoid((lon - edge) * km_lon / w)
        return 1.0 - (1.0 - caribbean) * (1.0 - straits) * (1.0 - atlantic)

    def _draw_cold_fronts(
        self, rng: np.random.Generator, end_day: float
    ) -> list[tuple[float, float, float]]:
        """Winter cold-air outbreaks as (day, strength, centre lon), every 5-11 days."""
        # Drawn in sequence from their own stream, so a longer run shares a shorter one's fronts.
        fronts, day = [], rng.uniform(1.0, 6.0)
        while day <= end_day:
            winter = min(max((0.3 - self._season(day)) / 1.3, 0.0), 1.0)
            strength, lon = rng.uniform(0.6, 1.4) * winter, rng.uniform(-97.0, -83.0)
            fronts.append((day, strength, lon))
            day += rng.uniform(5.0, 11.0)
        return fronts

    def _season(self, day: float) -> float:
        """+1 in mid-August (warmest Gulf), -1 in mid-February."""
        return math.cos(2 * np.pi * (self.start_doy + day - 227.0) / 365.25)

    def _eddy(self, k: int) -> _Eddy:
        """The k-th eddy (k may be negative: eddies shed before the run started)."""
        if k not in self._eddies:
            rng = np.random.default_rng([self.seed, 4, k + 10_000])
            self._eddies[k] = _Eddy(
                birth_day=self.first_shed + k * self.shed_period,
                lon=-87.4 + rng.uniform(-0.3, 0.3),
                lat=26.4 + rng.uniform(-0.2, 0.2),
                speed_km_day=rng.uniform(3.5, 5.0),
                heading=math.radians(rng.uniform(190.0, 205.0)),
                radius_km=rng.uniform(50.0, 62.0),
                amp=rng.uniform(0.8, 0.95),
            )
        return self._eddies[k]

    def _loop(self, day: float) -> np.ndarray:
        """Warm-water fraction of the Loop Current, which grows north and retreats when it sheds."""
        age = (day - self.first_shed) % self.shed_period
        if age < SHED_RAMP_DAYS:
            extension = 1.0 - _smoothstep(age / SHED_RAMP_DAYS)
        else:
            extension = _smoothstep((age - SHED_RAMP_DAYS) / (self.shed_period - SHED_RAMP_DAYS))
        lon_c, lat_c = -86.0 - 0.35 * extension, 23.9 + 0.5 * extension
        rx, ry = 200.0 + 30.0 * extension, 235.0 + 80.0 * extension
        dx = (self.lon2 - lon_c) * KM_PER_DEG_LAT * self.cos_lat
        dy = (self.lat2 - lat_c) * KM_PER_DEG_LAT
        # The loop leans north-north-west, toward where it sheds its eddies.
        tilt = math.radians(LOOP_TILT_DEG)
        sx = (dx * math.cos(tilt) + dy * math.sin(tilt)) / rx
        sy = (dy * math.cos(tilt) - dx * math.sin(tilt)) / ry
        # Frontal meanders travel clockwise, downstream along the loop.
        angle = np.arctan2(sy, sx)
        edge = 1.0
        for amp, lobes, omega, phase in self.meanders:
            edge = edge + amp * np.sin(lobes * angle + omega * day + phase)
        inside_km = (edge - np.hypot(sx, sy)) * math.sqrt(rx * ry)
        return _sigmoid(inside_km / FRONT_WIDTH_KM)

    def _warm_fraction(self, day: float) -> np.ndarray:
        """1 in Loop/eddy/Caribbean water, 0 in Gulf water, smooth across the fronts."""
        cold = (1.0 - self.static_warm) * (1.0 - self._loop(day))
        first = math.ceil((day - EDDY_LIFETIME_DAYS - self.first_shed) / self.shed_period)
        last = math.floor((day + SHED_RAMP_DAYS - self.first_shed) / self.shed_period)
        for k in range(first, last + 1):
            shape = self._eddy(k).shape(self.lon2, self.lat2, day)
            if shape is not None:
                cold *= 1.0 - shape
        return 1.0 - cold

    def _front_effects(self, day: float) -> tuple[np.ndarray, np.ndarray]:
        """Cooling (degC) and wind strength (0..1) of recent cold fronts on the northern Gulf."""
        cooling = np.zeros_like(self.lat2)
        wind = np.zeros_like(self.lat2)
        north = _sigmoid((self.lat2 - 27.0) * KM_PER_DEG_LAT / 80.0) * (0.4 + 0.6 * self.shelf)
        for front_day, strength, lon_c in self.cold_fronts:
            since = day - front_day
            if since <= 0:
                break  # the fronts are in time order
            if since > 40.0 or strength == 0.0:
                continue
            footprint = strength * north * np.exp(-(((self.lon2 - lon_c) / 5.0) ** 2))
            cooling += footprint * (1 - math.exp(-since / 0.8)) * math.exp(-since / 6.0)
            wind += footprint * math.exp(-(((since - 0.7) / 0.5) ** 2))
        return cooling, wind

    def step(self, day: float) -> dict[str, np.ndarray]:
        """Every field on the box at `day` days after the start, float64 (lat, lon)."""
        lat, season = self.lat2, self._season(day)
        warm = self._warm_fraction(day)
        ssh_noise = self.ssh_modes.field(self.x_km, self.y_km, day)
        eta = ETA_LOW + ETA_WARM * warm + ssh_noise + 0.04 * season

        # Geostrophy: the flow follows the elevation contours, high elevation on its right.
        radius_m = KM_PER_DEG_LAT * 1000.0 * 180.0 / np.pi
        dy_m = np.gradient(np.radians(lat), axis=0) * radius_m
        dx_m = np.gradient(np.radians(self.lon2), axis=1) * radius_m * self.cos_lat
        u = -G / self.coriolis * np.gradient(eta, axis=0) / dy_m
        v = G / self.coriolis * np.gradient(eta, axis=1) / dx_m

        cooling, wind = self._front_effects(day)
        # A norther pushes surface water to the right of the wind: toward the south-west.
        u -= 0.12 * wind
        v -= 0.12 * wind
        damp = 1.0 - np.exp(-self.coast_km / COAST_DAMP_KM)
        u, v = u * damp, v * damp

        gulf_temp = 27.0 + 1.6 * season - (0.45 - 0.4 * season) * np.maximum(lat - 21.0, 0.0)
        gulf_temp += 1.5 * season * self.shelf  # shallow shelves follow the air: colder in winter
        warm_temp = 27.6 + 1.2 * season - 0.25 * np.maximum(lat - 24.0, 0.0)
        temp_noise = self.temp_modes.field(self.x_km, self.y_km, day)
        temp = gulf_temp + (warm_temp - gulf_temp) * warm + 8.0 * ssh_noise + temp_noise - cooling

        # Loop water is salty; the Mississippi and Atchafalaya plumes spread west along the coast.
        discharge = 0.8 + 0.2 * math.sin(2 * np.pi * day / 30.0 + self.plume_phase)
        salt = 36.0 + 0.35 * warm + 0.05 * temp_noise - self.fresh_coast - discharge * self.plumes

        inner = (slice(1, -1), slice(1, -1))
        return {
            "water_u": np.clip(u, -MAX_SPEED, MAX_SPEED)[inner],
            "water_v": np.clip(v, -MAX_SPEED, MAX_SPEED)[inner],
            "water_temp": np.clip(temp, 0.0, 36.0)[inner],
            "salinity": np.clip(salt, 0.0, 40.0)[inner],
            "surf_el": np.clip(eta, -3.0, 3.0)[inner],
        }

    def _blob(self, lon_c: float, lat_c: float, x_km: float, y_km: float) -> np.ndarray:
        """Gaussian bump of height 1 around a point, with standard deviations (km) in x and y."""
        dx = (self.lon2 - lon_c) * KM_PER_DEG_LAT * self.cos_lat / x_km
        dy = (self.lat2 - lat_c) * KM_PER_DEG_LAT / y_km
        return np.exp(-(dx**2 + dy**2) / 2)


def _pack(values: np.ndarray, offset: float, ocean: np.ndarray) -> np.ndarray:
    """HYCOM int16 packing; land and non-finite values become the fill value."""
    scale = float(SCALE)
    packed = np.round((values - offset) / scale)
    packed = np.where(ocean & np.isfinite(packed), packed, FILL)
    return packed.astype(np.int16)


def _write_header(
    nc: netCDF4.Dataset,
    flavour: str,
    grid: _Grid,
    hours: np.ndarray,
    seed: int,
    hours_per_frame: float,
    region: str,
) -> None:
    """Dimensions, coordinates, variables and attributes as in the flavour's real files."""
    nc.setncatts(
        {
            "classification_level": "UNCLASSIFIED",
            "distribution_statement": "Synthetic data, not HYCOM output. Distribution unlimited.",
            "downgrade_date": "not applicable",
            "classification_authority": "not applicable",
            "institution": "WAITR-KG synthetic data generator",
            "source": f"synthetic HYCOM {flavour}-like fields (app.ingest.synth)",
            # No dates here: the same arguments must give the same bytes.
            "history": (
                f"app.ingest.synth.write_synthetic seed={seed} time_steps={len(hours)} "
                f"hours_per_frame={hours_per_frame:g} region={region} flavour={flavour}"
            ),
            "field_type": "instantaneous",
            "Conventions": "CF-1.6 NAVO_netcdf_v1.1",
            "History": "Original Dataset = synthetic (app.ingest.synth); never translated",
            "synthetic": "true",
            "comment": (
                "Synthetic surface fields: Loop Current, shedding warm-core eddies drifting west, "
                "winter cold fronts, travelling mesoscale noise; currents are geostrophic with "
                "surf_el. Land from global-land-mask."
            ),
            "geospatial_lat_min": float(grid.lat[0]),
            "geospatial_lat_max": float(grid.lat[-1]),
            "geospatial_lon_min": float(grid.lon[0]),
            "geospatial_lon_max": float(grid.lon[-1]),
        }
    )
    goml = flavour == "GOMl0.04"
    coords = _goml_coordinates(grid, hours) if goml else _navo_coordinates(grid, hours)
    for name, (values, _) in coords.items():
        nc.createDimension(name, len(values))
    for name, (values, attrs) in coords.items():
        var = nc.createVariable(name, "f8", (name,))
        var.setncatts(attrs)
        var[:] = values
    if flavour == "GLBy0.08":
        # Forecast hours since the analysis, here the first step; no calendar decodes its units.
        analysis = HOURS_EPOCH + np.timedelta64(round(float(hours[0]) * 3600), "s")
        tau = nc.createVariable("tau", "f8", ("time",))
        tau.setncatts(
            {
                "long_name": "Tau",
                "units": "hours since analysis",
                "time_origin": str(analysis).replace("T", " "),
                "NAVO_code": np.int32(56),
            }
        )
        tau[:] = hours - hours[0]

    dims_4d = tuple(coords)  # (time, depth, lat, lon) by the flavour's names
    ny, nx = grid.lat.size, grid.lon.size
    for name, (rank, units, standard, long_name, offset, code) in _VARIABLES.items():
        dims = dims_4d if rank == 4 else (dims_4d[0], *dims_4d[2:])
        chunks = (1, 1, ny, nx) if rank == 4 else (1, ny, nx)
        var = nc.createVariable(
            GOML_NAMES[name] if goml else name,
            "f4" if goml else "i2",
            dims,
            zlib=True,
            complevel=5,
            shuffle=True,
            chunksizes=chunks,
            fill_value=GOML_FILL if goml else FILL,
        )
        # Packing and fill are done by the writer: netCDF4 must store the values as given.
        var.set_auto_maskandscale(False)
        if goml:
            var.setncatts({"long_name": long_name, "standard_name": standard, "units": units})
            continue
        var.setncatts(
            {
                "long_name": long_name,
                "standard_name": standard,
                "units": units,
                "missing_value": FILL,
                "scale_factor": SCALE,
                "add_offset": np.float32(offset),
                "NAVO_code": np.int32(code),
                "coordinates": " ".join(dims) + " ",
            }
        )


def _navo_coordinates(grid: _Grid, hours: np.ndarray) -> dict[str, tuple[np.ndarray, dict]]:
    """time, depth, lat, lon as NAVO serves GOMu0.04 and GLBy0.08: values and attributes."""
    return {
        "time": (hours, {
            "long_name": "Valid Time",
            "units": "hours since 2000-01-01 00:00:00",
            "time_origin": "2000-01-01 00:00:00",
            "calendar": "gregorian",
            "axis": "T",
            "NAVO_code": np.int32(13),
            "_CoordinateAxisType": "Time",
        }),
        "depth": (np.zeros(1), {
            "long_name": "Depth",
            "standard_name": "depth",
            "units": "m",
            "positive": "down",
            "axis": "Z",
            "NAVO_code": np.int32(5),
            "_CoordinateAxisType": "Height",
            "_CoordinateZisPositive": "down",
        }),
        "lat": (grid.lat, {
            "long_name": "Latitude",
            "standard_name": "latitude",
            "units": "degrees_north",
            "point_spacing": "even",
            "axis": "Y",
            "NAVO_code": np.int32(1),
            "_CoordinateAxisType": "Lat",
        }),
        "lon": (grid.lon, {
            "long_name": "Longitude",
            "standard_name": "longitude",
            "units": "degrees_east",
            "point_spacing": "even",
            "axis": "X",
            "NAVO_code": np.int32(2),
            "_CoordinateAxisType": "Lon",
        }),
    }  # fmt: skip


def _goml_coordinates(grid: _Grid, hours: np.ndarray) -> dict[str, tuple[np.ndarray, dict]]:
    """MT, Depth, Latitude, Longitude as in GOMl0.04 experiment 32.5: values and attributes."""
    epoch_days = (HOURS_EPOCH - GOML_EPOCH) / np.timedelta64(86400, "s")
    return {
        "MT": (epoch_days + hours / 24.0, {
            "long_name": "time",
            "units": "days since 1900-12-31 00:00:00",
            "calendar": "standard",
            "axis": "T",
        }),
        "Depth": (np.zeros(1), {
            "long_name": "Depth",
            "standard_name": "depth",
            "units": "m",
            "positive": "down",
            "axis": "Z",
        }),
        "Latitude": (grid.lat, {
            "long_name": "Latitude",
            "standard_name": "latitude",
            "units": "degrees_north",
            "point_spacing": "uneven",
            "axis": "Y",
        }),
        "Longitude": (grid.lon, {
            "long_name": "Longitude",
            "standard_name": "longitude",
            "units": "degrees_east",
            "point_spacing": "even",
            "modulo": "360 degrees",
            "axis": "X",
        }),
    }  # fmt: skip
