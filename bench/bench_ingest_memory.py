"""The load limit's estimate against the memory an ingest really takes:
`python bench/bench_ingest_memory.py`.

For grids of several sizes, all ocean and half land, it writes a netCDF file of three float32
fields (water_u, water_v, water_temp: smooth fields plus noise, so that events and hazards are
found as in real data), runs `waitr ingest` on it in a process of its own and reads that
process's peak RSS. Each line gives the estimate against that peak and their ratio: the peak of
the same ingest of a tiny grid (the interpreter, the libraries, the store), measured in the
same run, plus app.ingest.hycom.load_bytes of the grid (what WAITR_MAX_LOAD_BYTES is compared
with); and the peer, the estimate before it (one step of the fields as stored), with its ratio.
The target is a ratio within 1.5x either way. The grid's own measured cost (the peak above the
tiny grid's) and its estimate are there too.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import netCDF4
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from app.ingest.hycom import load_bytes  # noqa: E402

FIELDS = (("water_u", "m/s", 0.0), ("water_v", "m/s", 0.0), ("water_temp", "degC", 25.0))
SPAN_DEG = 10.0  # every grid covers the same box, so its nodes are the same: only cells vary


def write_grid(path: Path, n: int, steps: int, land: bool) -> tuple[int, int]:
    """An n x n grid of `steps` steps (the west half land if asked): (cells, ocean cells)."""
    rng = np.random.default_rng(n + steps)
    with netCDF4.Dataset(path, "w") as ds:
        for name, size in (("time", steps), ("depth", 1), ("lat", n), ("lon", n)):
            ds.createDimension(name, size)
        time_axis = ds.createVariable("time", "f8", ("time",))
        time_axis.units = "hours since 2000-01-01 00:00:00"
        time_axis[:] = 210_000 + 24 * np.arange(steps)
        ds.createVariable("depth", "f8", ("depth",))[:] = [0.0]
        ds.createVariable("lat", "f8", ("lat",))[:] = 20 + SPAN_DEG * np.arange(n) / n
        ds.createVariable("lon", "f8", ("lon",))[:] = -95 + SPAN_DEG * np.arange(n) / n
        y, x = np.mgrid[0:n, 0:n] / n
        for name, units, base in FIELDS:
            dims = ("time", "depth", "lat", "lon")
            var = ds.createVariable(name, "f4", dims, fill_value=np.float32(-30000))
            var.units = units
            for k in range(steps):
                field = base + 0.5 * np.sin(6 * x + k) * np.cos(5 * y - k)
                field = np.ma.masked_array(field + 0.05 * rng.standard_normal((n, n)))
                if land:
                    field[:, : n // 2] = np.ma.masked
                var[k, 0] = field.astype(np.float32)
    ocean = n * n - (n * (n // 2) if land else 0)
    return n * n, ocean


def peak_rss(path: Path, folder: Path) -> tuple[int, float]:
    """Peak RSS in bytes of `waitr ingest path` in a process of its own, and its seconds."""
    env = {
        **os.environ,
        "WAITR_STORE_URL": f"oxigraph:{folder / 'kg'}",
        "WAITR_DATABASE_URL": f"sqlite:///{folder / 'jobs.db'}",
        "WAITR_MAX_LOAD_BYTES": str(1024**4),  # measured, not refused
    }
    # A child of a child of its own, so that RUSAGE_CHILDREN is this ingest's alone.
    probe = (
        "import resource, subprocess, sys; "
        "subprocess.run(sys.argv[1:], check=True, capture_output=True); "
        "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
    )
    started = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", probe, sys.executable, "-m", "app.cli", "ingest", str(path)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=Path(__file__).resolve().parent.parent,
    )
    return int(done.stdout.split()[-1]) * 1024, time.perf_counter() - started


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="*", default=[400, 800, 1200])
    parser.add_argument("--steps", type=int, nargs="*", default=[3, 8])
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="waitr-ingest-memory-") as tmp:
        root = Path(tmp)
        tiny = root / "tiny"
        tiny.mkdir()
        write_grid(tiny / "g.nc", 40, 3, False)
        idle, _ = peak_rss(tiny / "g.nc", tiny)
        print(json.dumps({"bench": "ingest_memory", "baseline_mb": round(idle / 2**20, 1)}))
        ratios = []
        for steps in args.steps:
            for n in args.sizes:
                for land in (False, True):
                    case = root / f"{n}-{steps}-{land}"
                    case.mkdir()
                    cells, ocean = write_grid(case / "g.nc", n, steps, land)
                    peak, seconds = peak_rss(case / "g.nc", case)
                    # What the operator pays: the idle ingest's peak of this run, plus the
                    # grid's estimate; against the ingest's measured peak.
                    estimate = idle + load_bytes(cells, ocean, len(FIELDS), steps)
                    before = idle + cells * len(FIELDS) * 4  # one step of the fields as stored
                    ratios.append(estimate / peak)
                    record = {
                        "bench": "ingest_memory",
                        "grid": f"{n}x{n}",
                        "steps": steps,
                        "land": "west half" if land else "none",
                        "cells": cells,
                        "ocean_cells": ocean,
                        "peak_mb": round(peak / 2**20, 1),
                        "estimate_mb": round(estimate / 2**20, 1),
                        "ratio": round(estimate / peak, 2),
                        "peer_estimate_mb": round(before / 2**20, 1),
                        "peer_ratio": round(before / peak, 2),
                        # The grid's own cost, which the limit is compared with: at small
                        # grids it hides in the idle peak, so only the larger ones say much.
                        "grid_measured_mb": round((peak - idle) / 2**20, 1),
                        "grid_estimate_mb": round((estimate - idle) / 2**20, 1),
                        "seconds": round(seconds, 1),
                    }
                    print(json.dumps(record), flush=True)
        worst = max(max(r, 1 / r) for r in ratios)
        summary = {"bench": "ingest_memory", "summary": True, "worst_factor": round(worst, 2)}
        print(json.dumps({**summary, "target_1_5x": worst <= 1.5}))


if __name__ == "__main__":
    main()
