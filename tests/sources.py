"""HYCOM files that tests and benches derive from others (imported by both; no fixtures)."""

from pathlib import Path

import numpy as np
import xarray as xr


def noisy_continuation(
    source: Path,
    out: Path,
    *,
    first_changed: int = 2,
    amplitude: float = 0.3,
    variables: list[str] | None = None,
    seed: int = 7,
) -> Path:
    """source with uniform noise of +-amplitude on its fields (all, or those named) from step
    first_changed on, and one step more (a copy of its last): a continuation that rewrites
    every frame from first_changed on and appends one."""
    rng = np.random.default_rng(seed)
    with xr.open_dataset(source, decode_times=False) as ds:
        ds = ds.load()
    step = float(ds["time"][1] - ds["time"][0])
    extra = ds.isel(time=[-1]).assign_coords(time=ds["time"][-1:] + step)
    ds = xr.concat([ds, extra], dim="time")
    for name, var in ds.data_vars.items():
        if variables is not None and name not in variables:
            continue
        if "time" in var.dims and np.issubdtype(var.dtype, np.floating):
            values = var.values
            later = values[first_changed:]
            noise = rng.uniform(-amplitude, amplitude, later.shape).astype(values.dtype)
            values[first_changed:] = np.where(np.isfinite(later), later + noise, later)
            ds[name].values = values
    ds.to_netcdf(out)
    return out
