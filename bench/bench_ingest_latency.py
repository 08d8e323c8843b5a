"""Plan latency through a replacing ingest: `python bench/bench_ingest_latency.py`.

`waitr serve --demo` (the embedded store and SQLite, in folders of their own) ingests the demo
week at start. Then a continuation that changes every frame from step 3 on (uniform noise of
+-1.5 degC added to water_temp) and appends one step is posted to POST /v1/ingest: its frames
are rewritten, about 2 M quads. Meanwhile `--clients` threads keep planning (3 agents from the
top waypoints, holding; each held plan is released again, untimed). Lines: each phase's
latency (before the ingest, the peer measured in the same run; during it; after it), the
during-ingest curve in buckets of `--bucket-s`, and a summary: p95 during the ingest against
the 2 s target, its ratio to the peer, the 5xx count and whether the ingest job's heartbeat
advanced while it ran.
"""

import argparse
import json
import statistics
import sys
import tempfile
import threading
import time
from datetime import datetime
from pathlib import Path

import httpx
import numpy as np

BENCH = Path(__file__).resolve().parent
sys.path[:0] = [str(BENCH), str(BENCH.parent)]

from demo_server import demo_server, top_agents  # noqa: E402

from tests.sources import noisy_continuation  # noqa: E402


def percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def summary(samples: list[tuple[float, float, int]]) -> dict:
    ms = [s[1] * 1000 for s in samples]
    statuses: dict[str, int] = {}
    for s in samples:
        statuses[str(s[2])] = statuses.get(str(s[2]), 0) + 1
    return {
        "plans": len(samples),
        "p50_ms": round(statistics.median(ms), 1) if ms else None,
        "p95_ms": round(percentile(ms, 95), 1) if ms else None,
        "max_ms": round(max(ms), 1) if ms else None,
        "statuses": statuses,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--before-s", type=float, default=20.0)
    parser.add_argument("--after-s", type=float, default=60.0)
    parser.add_argument("--bucket-s", type=float, default=10.0)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="waitr-ingest-latency-") as tmp:
        root = Path(tmp)
        with demo_server(root) as url:
            agents = top_agents(url)
            source = noisy_continuation(
                root / "demo" / "gulf-demo.nc",
                root / "continued.nc",
                first_changed=3,
                amplitude=1.5,
                variables=["water_temp"],
                seed=0,
            )
            samples: list[tuple[float, float, int]] = []
            stop = threading.Event()

            def client(n: int) -> None:
                with httpx.Client(timeout=600) as http:
                    ids = [{**a, "id": f"{a['id']}-{n}"} for a in agents]
                    while not stop.is_set():
                        started = time.monotonic()
                        r = http.post(url + "/v1/plans", json={"agents": ids, "horizon": 6})
                        samples.append((started, time.monotonic() - started, r.status_code))
                        if r.status_code == 201:
                            http.delete(f"{url}/v1/plans/{r.json()['id']}")

            threads = [threading.Thread(target=client, args=(n,)) for n in range(args.clients)]
            for t in threads:
                t.start()
            time.sleep(args.before_s)
            began = time.monotonic()
            job = httpx.post(
                url + "/v1/ingest", json={"source": str(source), "dataset": "gulf-demo"}
            ).json()
            beats = []
            while True:
                state = httpx.get(f"{url}/v1/ingest/{job['id']}", timeout=60).json()
                beats.append(state["updated_at"])
                if state["status"] in ("succeeded", "failed"):
                    break
                time.sleep(1.0)
            ended = time.monotonic()
            time.sleep(args.after_s)
            stop.set()
            for t in threads:
                t.join()
    phases = {
        "before": [s for s in samples if s[0] < began],
        "during": [s for s in samples if began <= s[0] < ended],
        "after": [s for s in samples if s[0] >= ended],
    }
    for name, chosen in phases.items():
        print(json.dumps({"bench": "ingest_latency", "phase": name, **summary(chosen)}))
    for start in np.arange(began, ended, args.bucket_s):
        bucket = [s for s in phases["during"] if start <= s[0] < start + args.bucket_s]
        record = {"bench": "ingest_latency", "curve_s": round(start - began), **summary(bucket)}
        print(json.dumps(record))
    during, before = summary(phases["during"]), summary(phases["before"])
    stamps = sorted({datetime.fromisoformat(b.replace("Z", "+00:00")) for b in beats if b})
    print(
        json.dumps(
            {
                "bench": "ingest_latency",
                "summary": True,
                "ingest": state["status"],
                "ingest_s": round(ended - began, 1),
                "p95_during_ms": during["p95_ms"],
                "p95_before_ms": before["p95_ms"],
                "ratio_to_peer": round(during["p95_ms"] / before["p95_ms"], 2)
                if during["p95_ms"] and before["p95_ms"]
                else None,
                "server_errors": sum(1 for s in phases["during"] if s[2] >= 500),
                "heartbeats_seen": len(stamps),
                "target_p95_2s": bool(during["p95_ms"] and during["p95_ms"] < 2000),
            }
        )
    )


if __name__ == "__main__":
    main()
