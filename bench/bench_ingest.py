"""Ingest speed and memory at full-Gulf scale; prints one JSON object per line.

    python bench/bench_ingest.py [--frames 12,24,48] [--workdir DIR]

For each frame count, in one run: a synthetic full-Gulf file (346 x 541 cells) is ingested end
to end into an on-disk embedded store, in a process of its own so that its peak memory is its
own; the peer is pyoxigraph's bulk_load of the very quads that ingest wrote (as N-Quads) into a
fresh store: the engine's raw loading rate. Then a live update: one new step appended to the
largest data set. Lines: "ingest" (seconds, quads, quads/s, peak MB), "bulk_load" (the peer),
"ratio" (end to end over raw), "read_lazily" and "read_loaded" (opening and computing alone,
step by step or with every step loaded: the memory they grow above the imports, grown_mb),
"read_memory_ratio", "update" (one frame on top of the others; without_store_open_s is what a
service, whose store is open already, takes), "linearity", "read_memory_growth" (grown_mb of
reading step by step at the first and last frame counts: flat when memory does not grow).
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

# Each measurement runs in a fresh interpreter: ru_maxrss is a process's peak, not a step's.
CHILD = r"""
import json, resource, sys, time
from pathlib import Path
sys.path.insert(0, {repo!r})
import pyoxigraph as ox
kind, source, store_dir = sys.argv[1:4]
if kind == "ingest":
    from app.config import Settings
    from app.ingest.products import ingest_options
    from app.ingest.jobs import run_ingest
    from app.kg.store import EmbeddedStore
    start = time.perf_counter()
    store = EmbeddedStore(store_dir)
    opened = time.perf_counter()
    report = run_ingest(store, source, dataset="gulf", options=ingest_options(Settings()))
    seconds = time.perf_counter() - start
    quads = report.counts["quads"]
    # What a running service, whose store is open already, would take.
    extra = {{"frames_written": report.counts["frames"], "stages": report.seconds,
              "without_store_open_s": time.perf_counter() - opened}}
    if len(sys.argv) > 4:
        store._store.dump(sys.argv[4], format=ox.RdfFormat.N_QUADS)
    store.close()
elif kind in ("read_lazily", "read_loaded"):
    from app.config import Settings
    from app.ingest.products import ingest_options
    from app.ingest.products import build_products
    from app.ingest.sources import open_source
    import dask.array  # imported by the first chunking otherwise: not the data's memory
    baseline = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    start = time.perf_counter()
    with open_source(source, lazy=kind == "read_lazily") as data:
        products = build_products(data, dataset="gulf", options=ingest_options(Settings()))
    seconds = time.perf_counter() - start
    quads = 0
    extra = {{"baseline_mb": baseline, "events": products.events.total}}
else:
    start = time.perf_counter()
    store = ox.Store(store_dir)
    store.bulk_load(path=source, format=ox.RdfFormat.N_QUADS)
    store.flush()
    seconds = time.perf_counter() - start
    quads = len(store)
    extra = {{}}
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({{"seconds": seconds, "quads": quads, "peak_mb": peak, **extra}}))
"""


def emit(record: dict) -> None:
    """One JSON line on stdout."""
    print(json.dumps(record), flush=True)


def child(kind: str, *args: str) -> dict:
    """Run one measurement in a fresh interpreter and return what it printed."""
    code = CHILD.format(repo=str(REPO))
    done = subprocess.run(
        [sys.executable, "-c", code, kind, *args], capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        raise SystemExit(f"{kind} failed: {done.stderr.strip().splitlines()[-1:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


# Files are made in processes of their own too: Linux keeps a process's peak memory across fork
# and exec, so a parent that once held the synthesiser's land mask would lend it to every child.
SYNTH = r"""
import sys
sys.path.insert(0, {repo!r})
from app.ingest.synth import write_synthetic
write_synthetic(sys.argv[1], seed=1, frames=int(sys.argv[2]), hours_per_frame=24.0)
"""

SPLIT = r"""
import sys
import xarray as xr
path, head, tail = sys.argv[1:4]
with xr.open_dataset(path, decode_times=False) as ds:
    data = ds.load()
n = data.sizes["time"]
for part, steps in ((head, slice(0, n - 1)), (tail, slice(n - 1, n))):
    piece = data.isel(time=steps)
    for var in piece.variables.values():
        keep = ("dtype", "scale_factor", "add_offset", "_FillValue", "missing_value")
        var.encoding = {k: v for k, v in var.encoding.items() if k in keep}
    piece.to_netcdf(part)
"""


def synthesise(path: Path, frames: int) -> None:
    """A synthetic full-Gulf file of frames daily steps, unless it exists."""
    if not path.exists():
        subprocess.run(
            [sys.executable, "-c", SYNTH.format(repo=str(REPO)), str(path), str(frames)],
            check=True,
        )


def split_last(path: Path, head: Path, tail: Path) -> None:
    """The file without its last step, and its last step alone (a continuation of the first)."""
    subprocess.run([sys.executable, "-c", SPLIT, str(path), str(head), str(tail)], check=True)


def main() -> None:
    """Measure ingest at each frame count, the raw engine peer, and a one-frame update."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", default="12,24,48")
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args()
    counts = [int(x) for x in args.frames.split(",")]
    root = args.workdir or Path(tempfile.mkdtemp(prefix="bench-ingest-"))
    root.mkdir(parents=True, exist_ok=True)

    rates, memory = {}, {}
    for frames in counts:
        source = root / f"gulf{frames}.nc"
        synthesise(source, frames)
        dump = root / f"gulf{frames}.nq"
        run = child("ingest", str(source), str(root / f"kg{frames}-{time.time_ns()}"), str(dump))
        rate = run["quads"] / run["seconds"]
        rates[frames] = run["seconds"]
        emit({"bench": "ingest", "frames": frames, **_rounded(run), "quads_per_s": round(rate)})
        raw = child("bulk_load", str(dump), str(root / f"bulk{frames}-{time.time_ns()}"))
        raw_rate = raw["quads"] / raw["seconds"]
        emit(
            {
                "bench": "bulk_load",
                "frames": frames,
                **_rounded(raw),
                "quads_per_s": round(raw_rate),
            }
        )
        emit(
            {"bench": "ratio", "frames": frames, "ingest_over_bulk_load": round(rate / raw_rate, 3)}
        )
        dump.unlink()
        # Reading and computing alone (no store): step by step against every step loaded.
        grown = {}
        for kind in ("read_lazily", "read_loaded"):
            run = child(kind, str(source), "")
            grown[kind] = run["peak_mb"] - run["baseline_mb"]
            emit({"bench": kind, "frames": frames, **_rounded(run), "grown_mb": grown[kind]})
        memory[frames] = grown["read_lazily"]
        emit(
            {
                "bench": "read_memory_ratio",
                "frames": frames,
                "lazily_over_loaded": round(grown["read_lazily"] / grown["read_loaded"], 3)
                if grown["read_loaded"] > 0
                else None,
            }
        )
    if len(counts) > 1:
        first, last = counts[0], counts[-1]
        emit(
            {
                "bench": "linearity",
                "frames": [first, last],
                "seconds_ratio": round(rates[last] / rates[first], 2),
                "frames_ratio": round(last / first, 2),
            }
        )
        emit(
            {
                "bench": "read_memory_growth",
                "frames": [first, last],
                "grown_mb": [round(memory[first], 1), round(memory[last], 1)],
            }
        )
    # A live update: the largest file less its last step, then that step on top of it.
    frames = counts[-1] + 1
    whole = root / f"gulf{frames}.nc"
    synthesise(whole, frames)
    head, tail = root / f"head{frames}.nc", root / f"tail{frames}.nc"
    split_last(whole, head, tail)
    store_dir = str(root / f"update-{time.time_ns()}")
    child("ingest", str(head), store_dir)
    update = child("ingest", str(tail), store_dir)
    emit({"bench": "update", "frames_before": frames - 1, **_rounded(update)})


def _rounded(run: dict) -> dict:
    """A child's figures, rounded for reading."""
    return {
        k: round(v, 3) if isinstance(v, float) else v for k, v in run.items() if k != "stages"
    } | ({"stages": run["stages"]} if "stages" in run else {})


if __name__ == "__main__":
    main()
