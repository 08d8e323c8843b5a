"""Whether points are on land, by global_land_mask's 1 km world mask kept as runs.

The package holds its mask as 21600 x 43200 booleans (930 MB, 3 s to unpack) for as long as
it is imported. Along each row land and water alternate in runs, 0.8 million edges in all, so
this keeps each row's first cell and the columns where it flips (6 MB) and answers a point
with one binary search. The runs are computed once from the package's file and kept in the
user's cache folder ($XDG_CACHE_HOME/waitr, else ~/.cache/waitr); where that cannot be
written, in this process only. Answers are the package's, point for point (tests/test_land.py).
"""

import importlib.metadata
import importlib.util
import logging
import os
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

log = logging.getLogger("waitr.land")

MASK_FILE = "globe_combined_mask_compressed.npz"
# A flip's key is row * COLUMNS_KEY + column: one sorted array for every row's flips.
COLUMNS_KEY = 1 << 16
# Rows unpacked at a time while the runs are computed (a few MB of booleans each).
BUILD_ROWS = 512
FORMAT = 1


@dataclass(frozen=True)
class _Axis:
    """How the package maps degrees to an index on one axis of its mask."""

    first: float
    step: float
    low: float
    high: float
    name: str
    limit: float

    def index(self, degrees) -> np.ndarray:
        """The mask index of each value, as global_land_mask computes it (clamped, truncated)."""
        values = np.array(degrees, dtype=float)
        if np.any(values > self.limit) or np.any(values < -self.limit):
            raise ValueError(f"{self.name} must be within [-{self.limit:g}, {self.limit:g}]")
        values = np.clip(values, self.low, self.high)
        return ((values - self.first) / self.step).astype(int)


@dataclass(frozen=True)
class _Runs:
    """The mask as runs: each row's first cell (ocean or not) and its flips' sorted keys."""

    first: np.ndarray
    starts: np.ndarray
    keys: np.ndarray
    lat: _Axis
    lon: _Axis


def is_ocean(lat, lon):
    """Whether each point (degrees, broadcast) is in the ocean; lakes count as land."""
    runs = _runs()
    rows, cols = np.broadcast_arrays(runs.lat.index(lat), runs.lon.index(lon))
    # Flips before the column: an odd count means the cell differs from the row's first.
    before = np.searchsorted(runs.keys, rows * COLUMNS_KEY + cols, side="left") - runs.starts[rows]
    return runs.first[rows] ^ (before % 2 == 1)


def is_land(lat, lon):
    """Whether each point (degrees, broadcast) is on land (lakes included)."""
    return ~is_ocean(lat, lon)


@lru_cache(maxsize=1)
def _runs() -> _Runs:
    """The runs, from the cache folder or computed (and cached) from the package's mask."""
    source = _mask_path()
    version = importlib.metadata.version("global-land-mask")
    cached = _cache_dir() / f"land-runs-{FORMAT}-{version}-{source.stat().st_size}.npz"
    try:
        with np.load(cached) as saved:
            return _from_arrays(dict(saved))
    except (OSError, ValueError, KeyError):
        pass
    arrays = _compute(source)
    try:
        cached.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=cached.parent, suffix=".npz", delete=False) as out:
            np.savez(out, **arrays)
        os.chmod(out.name, 0o644)
        # Whole or absent: another process may read it meanwhile.
        os.replace(out.name, cached)
    except OSError as exc:
        log.info("land mask runs kept in memory only (%s)", exc)
    return _from_arrays(arrays)


def _compute(source: Path) -> dict[str, np.ndarray]:
    """The runs of the package's mask, a band of rows at a time."""
    with np.load(source) as saved:
        mask, lat, lon = saved["mask"], saved["lat"], saved["lon"]
    keys = []
    for top in range(0, mask.shape[0], BUILD_ROWS):
        band = mask[top : top + BUILD_ROWS]
        rows, cols = np.nonzero(band[:, 1:] != band[:, :-1])
        keys.append((rows + top).astype(np.int64) * COLUMNS_KEY + cols)
    keys = np.concatenate(keys)
    counts = np.bincount(keys // COLUMNS_KEY, minlength=mask.shape[0])
    axes = [lat[0], lat[1] - lat[0], lat.min(), lat.max(), lon[0], lon[1] - lon[0]]
    return {
        "first": mask[:, 0].copy(),
        "starts": np.concatenate(([0], np.cumsum(counts))).astype(np.int64),
        "keys": keys,
        "axes": np.array([*axes, lon.min(), lon.max()], dtype=float),
    }


def _from_arrays(arrays: dict[str, np.ndarray]) -> _Runs:
    """The runs from their arrays (computed, or read back from the cache)."""
    lat0, dlat, lat_lo, lat_hi, lon0, dlon, lon_lo, lon_hi = (float(v) for v in arrays["axes"])
    return _Runs(
        first=arrays["first"].astype(bool),
        starts=arrays["starts"],
        keys=arrays["keys"],
        lat=_Axis(lat0, dlat, lat_lo, lat_hi, "latitude", 90.0),
        lon=_Axis(lon0, dlon, lon_lo, lon_hi, "longitude", 180.0),
    )


def _mask_path() -> Path:
    """The package's mask file, found without importing the package (which unpacks it)."""
    spec = importlib.util.find_spec("global_land_mask")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("global-land-mask is not installed")
    return Path(next(iter(spec.submodule_search_locations))) / MASK_FILE


def _cache_dir() -> Path:
    """Where computed runs are kept between processes."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "waitr"
