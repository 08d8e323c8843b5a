"""Where a data set has water: its grid and the cells its ocean model fills, as the ingest
found them.

The service places agents with this, not with a world map: a position is in the data set's
ocean when the grid cell nearest it is one of the model's ocean cells, on land when that
cell is land (fill), and outside when it lies beyond the grid's outer cells. The mask is kept
in the graph as one JSON literal (axes, and the cells as packed bits, zlib, base64): the full
Gulf's 0.04 degree grid takes about 30 kB.
"""

import base64
import json
import zlib
from dataclasses import dataclass

import numpy as np

FORMAT = 1
OCEAN, LAND, OUTSIDE = "ocean", "land", "outside"


@dataclass(frozen=True)
class WaterMask:
    """A grid's ocean cells: lat and lon ascending (not necessarily evenly spaced)."""

    lat: np.ndarray
    lon: np.ndarray
    ocean: np.ndarray  # bool (lat, lon)

    def __post_init__(self) -> None:
        if self.ocean.shape != (self.lat.size, self.lon.size):
            raise ValueError(
                f"an ocean mask of shape {self.ocean.shape} does not fit a grid of "
                f"{self.lat.size} x {self.lon.size}"
            )
        for name, axis in (("lat", self.lat), ("lon", self.lon)):
            if axis.size == 0 or np.any(np.diff(axis) <= 0):
                raise ValueError(f"the grid's {name} must be non-empty and ascending")

    def where(self, lat: float, lon: float) -> str:
        """OCEAN, LAND or OUTSIDE for one position (degrees)."""
        row, col = _nearest(self.lat, lat), _nearest(self.lon, lon)
        if row is None or col is None:
            return OUTSIDE
        return OCEAN if self.ocean[row, col] else LAND

    def bounds(self) -> tuple[float, float, float, float]:
        """South, north, west and east edges of the grid's outer cells."""
        (south, north), (west, east) = _edges(self.lat), _edges(self.lon)
        return south, north, west, east

    def to_text(self) -> str:
        """The mask as the JSON text the graph keeps."""
        bits = zlib.compress(np.packbits(self.ocean, axis=None).tobytes(), 9)
        return json.dumps(
            {
                "format": FORMAT,
                "lat": self.lat.tolist(),
                "lon": self.lon.tolist(),
                "ocean": base64.b64encode(bits).decode(),
            },
            separators=(",", ":"),
        )

    @classmethod
    def from_text(cls, text: str) -> "WaterMask":
        """A mask read back from its JSON text; ValueError when it is not one."""
        try:
            data = json.loads(text)
            if data.get("format") != FORMAT:
                raise ValueError(f"unknown water mask format {data.get('format')!r}")
            lat = np.array(data["lat"], dtype=float)
            lon = np.array(data["lon"], dtype=float)
            packed = np.frombuffer(zlib.decompress(base64.b64decode(data["ocean"])), np.uint8)
        except (KeyError, TypeError, AttributeError, zlib.error, json.JSONDecodeError) as exc:
            raise ValueError(f"not a water mask: {exc}") from exc
        cells = lat.size * lon.size
        if packed.size != (cells + 7) // 8:
            raise ValueError("the water mask's cells do not fit its grid")
        ocean = np.unpackbits(packed, count=cells).astype(bool).reshape(lat.size, lon.size)
        return cls(lat=lat, lon=lon, ocean=ocean)


def _edges(axis: np.ndarray) -> tuple[float, float]:
    """The outer edges of an axis' first and last cells (half a spacing beyond their centres)."""
    if axis.size == 1:
        # One cell has no spacing: it covers its own centre only.
        return float(axis[0]), float(axis[0])
    return float(axis[0] - (axis[1] - axis[0]) / 2), float(axis[-1] + (axis[-1] - axis[-2]) / 2)


def _nearest(axis: np.ndarray, value: float) -> int | None:
    """The index of the cell centre nearest value, or None beyond the outer cells' edges."""
    low, high = _edges(axis)
    if not low <= value <= high:
        return None
    i = int(np.searchsorted(axis, value))
    if i == 0:
        return 0
    if i == axis.size:
        return axis.size - 1
    # Ties go to the lower cell: the same answer for the same position every time.
    return i - 1 if value - axis[i - 1] <= axis[i] - value else i
