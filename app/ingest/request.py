"""What an ingest request names, checked before any source is opened: the box and time span to
keep (Subset) and the data set's name. Light on purpose: the /v1/ingest routes check a request
with it at once, while the readers (xarray, netCDF4) load only when a job runs.
"""

from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from app.errors import InvalidRequestError


@dataclass(frozen=True)
class Subset:
    """The optional box and time span to keep: (min, max) degrees and inclusive datetime64[s]."""

    lat_range: tuple[float, float] | None = None
    lon_range: tuple[float, float] | None = None
    start: np.datetime64 | None = None
    end: np.datetime64 | None = None

    @property
    def given(self) -> bool:
        """True when any range is set."""
        return any(v is not None for v in (self.lat_range, self.lon_range, self.start, self.end))

    @property
    def has_time(self) -> bool:
        """True when start or end is set."""
        return self.start is not None or self.end is not None


def make_subset(
    *,
    lat_range: tuple[float, float] | None = None,
    lon_range: tuple[float, float] | None = None,
    start: str | None = None,
    end: str | None = None,
) -> Subset:
    """Check the optional ranges and return them as a Subset (InvalidRequestError when bad)."""
    start_at = _parse_time("start", start)
    end_at = _parse_time("end", end)
    if start_at is not None and end_at is not None and start_at > end_at:
        raise InvalidRequestError(f"start {start} is after end {end}; give start <= end")
    return Subset(
        lat_range=_parse_range("lat_range", lat_range, -90.0, 90.0),
        lon_range=_parse_range("lon_range", lon_range, -180.0, 180.0),
        start=start_at,
        end=end_at,
    )


def _parse_range(
    name: str, value: tuple[float, float] | None, lo: float, hi: float
) -> tuple[float, float] | None:
    """A (min, max) pair of finite degrees within lo..hi, or None."""
    if value is None:
        return None
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        raise InvalidRequestError(
            f"{name} must be a (min, max) pair of degrees, got {value!r}"
        ) from None
    if not (np.isfinite(low) and np.isfinite(high) and lo <= low <= high <= hi):
        raise InvalidRequestError(
            f"{name} ({low:g}, {high:g}) must hold min <= max, both within {lo:g}..{hi:g} degrees"
        )
    return low, high


def _parse_time(name: str, value: str | None) -> np.datetime64 | None:
    """An ISO-8601 time (naive means UTC) as datetime64[s], or None."""
    if value is None:
        return None
    try:
        moment = datetime.fromisoformat(str(value))
    except ValueError:
        raise InvalidRequestError(
            f"{name} {value!r} is not an ISO-8601 time; write e.g. 2020-11-01T12:00Z"
        ) from None
    if moment.tzinfo is not None:
        moment = moment.astimezone(UTC).replace(tzinfo=None)
    return np.datetime64(moment, "s")


def default_dataset_name(source: str) -> str:
    """A data-set name from a file name: its stem with unsafe characters replaced."""
    stem = Path(source).name.split(".")[0] or "dataset"
    # ASCII only: the name goes into IRIs, and check_name takes nothing else.
    cleaned = "".join(ch if ch.isascii() and (ch.isalnum() or ch in "_.-") else "-" for ch in stem)
    return cleaned.strip("-_.")[:64] or "dataset"
