"""app.land against global_land_mask itself: `python bench/bench_land.py [--points N]`.

Each line is JSON. In a process of its own per case (so that one's memory is not the
other's): the time to the first answer and the peak RSS of a process that asks one point,
for the package (its mask unpacked at import), for app.land computing its runs (an empty cache
folder) and for app.land reading them from the cache; then, in this process, the time of
--points lookups (random over the Gulf of Mexico) by each, and whether they all agree.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from app import land  # noqa: E402

# One point, asked by a fresh interpreter: what a service pays for its first land check.
FIRST_ANSWER = """
import json, resource, sys, time
started = time.perf_counter()
if sys.argv[1] == "package":
    from global_land_mask import globe as mask
else:
    from app import land as mask
answer = bool(mask.is_land(30.5, -90.0))
print(json.dumps({"seconds": time.perf_counter() - started, "answer": answer,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def first_answer(kind: str, cache: Path) -> dict:
    """Time to the first answer and peak RSS of a fresh process of one kind."""
    env = {**os.environ, "XDG_CACHE_HOME": str(cache), "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-c", FIRST_ANSWER, kind], env=env, capture_output=True, text=True
    )
    if done.returncode != 0:
        raise SystemExit(done.stderr.strip().splitlines()[-1])
    return json.loads(done.stdout)


def main() -> None:
    """Print the JSON lines."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp)
        peer = first_answer("package", cache)
        cold = first_answer("runs", cache)  # computes the runs and caches them
        warm = first_answer("runs", cache)
    for case, measured in (("runs computed", cold), ("runs cached", warm)):
        print(
            json.dumps(
                {
                    "case": f"first answer, {case}",
                    "seconds": round(measured["seconds"], 3),
                    "peer_seconds": round(peer["seconds"], 3),
                    "ratio": round(measured["seconds"] / peer["seconds"], 3),
                    "peak_rss_mb": round(measured["peak_rss_mb"]),
                    "peer_peak_rss_mb": round(peer["peak_rss_mb"]),
                    "same_answer": measured["answer"] == peer["answer"],
                }
            )
        )
    from global_land_mask import globe

    rng = np.random.default_rng(3)
    lat, lon = rng.uniform(18.0, 31.0, args.points), rng.uniform(-98.0, -80.0, args.points)
    land.is_land(0.0, 0.0)  # the runs read before timing
    started = time.perf_counter()
    ours = land.is_land(lat, lon)
    seconds = time.perf_counter() - started
    started = time.perf_counter()
    theirs = globe.is_land(lat, lon)
    peer_seconds = time.perf_counter() - started
    print(
        json.dumps(
            {
                "case": f"{args.points} lookups",
                "seconds": round(seconds, 4),
                "peer_seconds": round(peer_seconds, 4),
                "ratio": round(seconds / peer_seconds, 3),
                "all_agree": bool(np.array_equal(ours, theirs)),
            }
        )
    )


if __name__ == "__main__":
    main()
