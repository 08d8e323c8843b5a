"""What request metrics cost a request (JSON lines): the same app with and without them.

    python bench/bench_metrics.py [--requests N] [--rounds R]

Two apps from create_app, both with the request log's line off (WAITR_ACCESS_LOG=false), so
that only the metrics differ: `metrics` as served, and `bare`, whose RequestLog is built
without its Metrics (the peer). Each is called in this process as an ASGI app, with no server
and no socket in between, so the figure is the middleware's own share of a request, as large
as it can look: GET /healthz (a routed request, the route template read from the scope) and
GET /no/such/path (a 404: the template looked for among the routes, then "unmatched"). Rounds
take turns between the apps. Lines: requests/s of each app and request and metrics over bare;
then one request_finished call alone, and one scrape (render) of the registry as it is after
the run.
"""

import argparse
import asyncio
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from app.api.middleware import RequestLog  # noqa: E402
from app.config import Settings  # noqa: E402
from app.main import create_app  # noqa: E402
from app.metrics import Metrics  # noqa: E402

PATHS = {"healthz": ("/healthz", 200), "unmatched": ("/no/such/path", 404)}


def make_app(folder: Path, with_metrics: bool):
    """The service's app; without metrics its RequestLog gets none (before its first call)."""
    settings = Settings(
        store_url="memory:", database_url=f"sqlite:///{folder / 'waitr.db'}", access_log=False
    )
    app = create_app(settings)
    if not with_metrics:
        for entry in app.user_middleware:
            if entry.cls is RequestLog:
                entry.kwargs["metrics"] = None
    return app


async def drive(app, path: str, status: int, count: int) -> float:
    """Seconds for count GETs of path straight into the ASGI app; each must answer status."""
    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "GET",
        "scheme": "http",
        "path": path,
        "raw_path": path.encode(),
        "query_string": b"",
        "root_path": "",
        "headers": [(b"host", b"bench")],
        "client": ("127.0.0.1", 40000),
        "server": ("127.0.0.1", 8000),
    }
    seen = []

    async def receive():
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(message):
        if message["type"] == "http.response.start":
            seen.append(message["status"])

    began = time.perf_counter()
    for _ in range(count):
        await app(dict(scope), receive, send)
    seconds = time.perf_counter() - began
    if set(seen) != {status}:
        raise RuntimeError(f"GET {path}: statuses {sorted(set(seen))}, expected {status}")
    return seconds


def one_call_us(calls: int) -> float:
    """Microseconds of one request_finished (a counter and a histogram) on a fresh registry."""
    metrics = Metrics(process=False)
    began = time.perf_counter()
    for i in range(calls):
        metrics.request_finished(method="GET", route="/healthz", status=200, seconds=i * 1e-6)
    return (time.perf_counter() - began) / calls * 1e6


async def run(args) -> None:
    """Take turns between the apps, then print the lines."""
    share = max(1, args.requests // args.rounds)
    with tempfile.TemporaryDirectory(prefix="bench-metrics-") as scratch:
        apps = {
            "bare": make_app(Path(scratch), with_metrics=False),
            "metrics": make_app(Path(scratch), with_metrics=True),
        }
        rates = {(a, p): [] for a in apps for p in PATHS}
        for app in apps.values():  # warm-up: builds the middleware stacks
            for path, status in PATHS.values():
                await drive(app, path, status, 200)
        for _ in range(args.rounds):
            for name, app in apps.items():
                for p, (path, status) in PATHS.items():
                    rates[name, p].append(share / await drive(app, path, status, share))
        for p in PATHS:
            bare = statistics.median(rates["bare", p])
            for name in apps:
                rate = statistics.median(rates[name, p])
                record = {
                    "bench": "metrics",
                    "app": name,
                    "request": p,
                    "requests": share * args.rounds,
                    "requests_per_s": round(rate, 1),
                    "us_per_request": round(1e6 / rate, 2),
                    "metrics_over_bare": round(rate / bare, 3),
                }
                print(json.dumps(record), flush=True)
        print(json.dumps({"bench": "metrics", "call": "request_finished",
                          "us_per_call": round(one_call_us(50_000), 3)}), flush=True)  # fmt: skip
        registry = apps["metrics"].state.metrics
        began = time.perf_counter()
        body = registry.render()
        record = {
            "bench": "metrics",
            "call": "render",
            "ms": round((time.perf_counter() - began) * 1000, 3),
            "bytes": len(body),
        }
        print(json.dumps(record), flush=True)


def main() -> None:
    """Parse the arguments and run."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=20_000, help="per app and request")
    parser.add_argument("--rounds", type=int, default=40)
    asyncio.run(run(parser.parse_args()))


if __name__ == "__main__":
    main()
