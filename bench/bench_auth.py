"""What keys and the request log cost a request (JSON lines), against an open, silent service.

    python bench/bench_auth.py [--requests N] [--rounds R]

Four `waitr serve` subprocesses on an empty store and SQLite database of their own each:
`open` (no key, WAITR_ACCESS_LOG=false: the peer), `open+log` (the request log on), `keyed`
(a planner key, the log on, lookups remembered for 5 s) and `keyed-uncached`
(WAITR_AUTH_CACHE_S=0: a database lookup per request). One client sends each server, in turn,
its share of --requests per round: GET /v1/reservations?limit=1 (a FastAPI route with a database
read) and POST /sparql `ASK {}` (the SPARQL lane). Lines: p50/p95 per server and request, and
p50 over the peer's.
"""

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from app import auth  # noqa: E402
from app.db import make_engine, session_factory, upgrade  # noqa: E402
from tests.harness import WaitrServe  # noqa: E402

SERVERS = {
    "open": {"WAITR_ACCESS_LOG": "false"},
    "open+log": {},
    "keyed": {},
    "keyed-uncached": {"WAITR_AUTH_CACHE_S": "0"},
}
REQUESTS = {
    "reservations": ("GET", "/v1/reservations?limit=1", {}),
    "sparql_ask": (
        "POST",
        "/sparql",
        {"content": "ASK {}", "headers": {"content-type": "application/sparql-query"}},
    ),
}


def start(name: str, folder: Path) -> tuple[WaitrServe, str, dict]:
    """One server: the running service, its URL and the headers its clients send."""
    folder.mkdir()
    database_url = f"sqlite:///{folder / 'waitr.db'}"
    headers = {}
    if name.startswith("keyed"):
        upgrade(database_url)
        engine = make_engine(database_url)
        with session_factory(engine)() as session:
            key = auth.create_key(session=session, role="planner", name="bench")[1]
        engine.dispose()
        headers = {"Authorization": f"Bearer {key}"}
    env = {
        "PATH": "/usr/bin:/bin",
        "WAITR_DATABASE_URL": database_url,
        "WAITR_STORE_URL": f"oxigraph:{folder / 'kg'}",
        "WAITR_LOG_LEVEL": "INFO",
        **SERVERS[name],
    }
    server = WaitrServe(env, folder / "server.log", ready_path="/readyz", timeout_s=120).start()
    return server, server.url, headers


def timed(client: httpx.Client, url: str, headers: dict, request, count: int) -> list[float]:
    """Seconds of count requests, one after the other; each must answer 200."""
    method, path, extra = request
    seconds = []
    for _ in range(count):
        began = time.perf_counter()
        r = client.request(
            method,
            url + path,
            headers={**headers, **extra.get("headers", {})},
            content=extra.get("content"),
        )
        seconds.append(time.perf_counter() - began)
        if r.status_code != 200:
            raise RuntimeError(f"{method} {path}: {r.status_code} {r.text[:200]}")
    return seconds


def main() -> None:
    """Start the servers, take turns, print the lines."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=2000, help="per server and request")
    parser.add_argument("--rounds", type=int, default=4)
    args = parser.parse_args()
    share = max(1, args.requests // args.rounds)
    with tempfile.TemporaryDirectory(prefix="bench-auth-") as scratch:
        servers = {name: start(name, Path(scratch) / name) for name in SERVERS}
        try:
            seconds = {(s, q): [] for s in SERVERS for q in REQUESTS}
            with httpx.Client(timeout=30) as client:
                for _, url, headers in servers.values():  # warm-up: connections, first reads
                    for request in REQUESTS.values():
                        timed(client, url, headers, request, 20)
                for _ in range(args.rounds):
                    for name, (_, url, headers) in servers.items():
                        for q, request in REQUESTS.items():
                            seconds[name, q] += timed(client, url, headers, request, share)
        finally:
            for server, _, _ in servers.values():
                server.stop()
    for q in REQUESTS:
        peer = statistics.median(seconds["open", q])
        for name in SERVERS:
            values = sorted(seconds[name, q])
            p50 = statistics.median(values)
            record = {
                "bench": "auth",
                "server": name,
                "request": q,
                "requests": len(values),
                "p50_ms": round(p50 * 1000, 3),
                "p95_ms": round(values[int(0.95 * (len(values) - 1))] * 1000, 3),
                "p50_over_open": round(p50 / peer, 3),
            }
            print(json.dumps(record), flush=True)


if __name__ == "__main__":
    main()
