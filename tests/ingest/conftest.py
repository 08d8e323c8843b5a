"""Fixtures of the ingest tests: small synthetic files and an editable copy of a real extract."""

from pathlib import Path

import pytest
import xarray as xr

from app.ingest.synth import write_synthetic

SERIES_NAME = "gulf_of_mexico_2020-11-01-10_5h.nc4"


@pytest.fixture(scope="session")
def synth_loop(tmp_path_factory) -> Path:
    """8 daily steps over the Loop Current box (Yucatan, Cuba and Florida included)."""
    path = tmp_path_factory.mktemp("synth") / "loop.nc"
    return write_synthetic(path, seed=0, frames=8, region="loop")


@pytest.fixture(scope="session")
def synth_west_gulf(tmp_path_factory) -> Path:
    """4 steps 3 days apart over the central Gulf, where the older shed eddy drifts."""
    path = tmp_path_factory.mktemp("synth") / "west.nc"
    box = {"lat_range": (24.0, 27.5), "lon_range": (-93.5, -89.5)}
    return write_synthetic(path, seed=0, frames=4, hours_per_frame=72.0, **box)


@pytest.fixture
def series(hycom_dir) -> xr.Dataset:
    """The real 5-hourly extract in memory, undecoded, to edit and write back as a bad file."""
    with xr.open_dataset(hycom_dir / SERIES_NAME, decode_times=False) as ds:
        return ds.load()
