"""HycomData, what every reader hands to the computations: one data set's fields as arrays
(or as LazyFields that read a step when indexed), with the event variables made from them.

No reader lives here, so that the code that only handles the arrays (the ingest computations,
the data set's state) loads without xarray and netCDF4; app.ingest.hycom reads and validates.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field

import numpy as np

from app.errors import InvalidRequestError

FIELD_NAMES = ("water_u", "water_v", "water_temp", "salinity", "surf_el")
CURRENT_SPEED = "current_speed"

# Counts HycomData.quality always holds (zero when nothing was found).
QUALITY_KEYS = (
    "masked_out_of_bounds",
    "masked_infinite",
    "land_mask_changes",
    "time_gaps",
    "transposed_variables",
    "converted_units",
)


@dataclass
class HycomData:
    """One HYCOM data set at one depth level, as float arrays with NaN for fill and land.

    Arrays of fields are shaped (time, lat, lon); lat and lon are 1-D, ascending (not
    necessarily evenly spaced), lon in -180..180; times are numpy datetime64[s] (UTC), strictly
    increasing. Currents are in m/s, temperature in degC, whatever the file used. Infinite and
    out-of-bounds values are NaN too (see findings); where that hits a current, or a current is
    fill in only some steps, the cell is land in every step. Opened lazily, each field is a
    LazyField, which reads a step from the source when indexed, until close().
    """

    lat: np.ndarray
    lon: np.ndarray
    times: np.ndarray
    depth_m: float
    # "water_u", "water_v" always; "water_temp" etc. when present. Opened lazily, each is an
    # app.ingest.hycom.LazyField, which indexes, slices and converts as an array does.
    fields: dict[str, np.ndarray]
    ocean: np.ndarray  # bool (lat, lon): True where water_u and water_v are valid in every step
    source: str
    attrs: dict[str, object] = field(default_factory=dict)  # the file's global attributes
    flavour: str = "GOMu0.04"
    findings: list[str] = field(default_factory=list)  # what validation noted but let through
    quality: dict[str, int] = field(default_factory=dict)  # counts of QUALITY_KEYS
    # What lazy fields read from (open files, a download), released by close().
    resources: ExitStack | None = field(default=None, repr=False, compare=False)

    def on_close(self, release: Callable[[], object]) -> None:
        """Call release when the data is closed (last registered, first called)."""
        if self.resources is None:
            self.resources = ExitStack()
        self.resources.callback(release)

    def close(self) -> None:
        """Release what lazy fields read from; arrays already read stay usable."""
        if self.resources is not None:
            resources, self.resources = self.resources, None
            resources.close()

    def __enter__(self) -> HycomData:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def available_event_variables(data: HycomData) -> list[str]:
    """Names usable as event variable: the time-varying fields plus current_speed."""
    return [name for name, values in data.fields.items() if values.ndim == 3] + [CURRENT_SPEED]


def default_event_variable(data: HycomData) -> str:
    """The default event variable: water_temp when the data has it, else current_speed."""
    return "water_temp" if "water_temp" in data.fields else CURRENT_SPEED


def event_field(data: HycomData, name: str) -> np.ndarray:
    """Values (time, lat, lon) of an event variable, every step in memory."""
    steps = event_steps(data, name)
    loaded = data.fields.get(name)
    if isinstance(loaded, np.ndarray):
        return loaded
    return np.stack([steps[s] for s in range(len(steps))])


class Steps:
    """2-D time steps made when indexed: len() and an integer index, nothing kept."""

    def __init__(self, count: int, make: Callable[[int], np.ndarray]) -> None:
        self.count, self.make = count, make

    def __len__(self) -> int:
        return self.count

    def __getitem__(self, s: int) -> np.ndarray:
        if not -self.count <= s < self.count:
            raise IndexError(f"step {s} out of range (0..{self.count - 1})")
        return self.make(s % self.count)


def event_steps(data: HycomData, name: str) -> Steps:
    """The steps of an event variable; current_speed is derived from u and v step by step."""
    if name == CURRENT_SPEED:
        u, v = data.fields["water_u"], data.fields["water_v"]
        return Steps(len(u), lambda s: np.hypot(u[s], v[s]))
    if name not in data.fields or data.fields[name].ndim != 3:
        available = ", ".join(available_event_variables(data))
        raise InvalidRequestError(f"unknown event variable {name!r}; available: {available}")
    values = data.fields[name]
    return Steps(len(values), lambda s: values[s])
