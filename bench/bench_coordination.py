"""Plans per second and latency of POST /v1/plans over 1, 2 and 4 replicas; JSON lines.

    python bench/bench_coordination.py [--replicas 1,2,4] [--clients 8] [--seconds 20]
                                       [--database-url postgresql+psycopg://...]

The set-up of a multi-replica service: one `oxigraph serve` over the demo graph, one PostgreSQL
database (a fresh `waitr_bench` database on the server of --database-url, dropped at the end)
and N `waitr serve` processes on their own ports. Clients (threads, one httpx client each) send
plans of 3 agents, horizon 6, from random top waypoints, round-robin over the replicas; each
plan that is held (201) is deleted again (not timed) so that the waypoints stay contended but
never run out. While they run, a monitor counts pairs of held reservations of one waypoint whose
intervals overlap (double bookings: must stay 0). Before the clients start, each replica plans
once without holding (untimed: its first plan fills its pathlet cache; first_plan_ms says how
long that took). Lines: "coordination" per replica count (plans/s, p50/p95 ms, status counts,
double bookings), then "scaling" (throughput against one replica, measured in the same run).
"""

import argparse
import json
import os
import random
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import ExitStack
from pathlib import Path

import httpx
import sqlalchemy as sa

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from tests.harness import OxigraphServer, WaitrServe  # noqa: E402

DEMO = r"""
import sys
from app.config import Settings
from app.demo import ensure_demo_data
from app.kg.store import EmbeddedStore
store = EmbeddedStore(sys.argv[1])
ensure_demo_data(store, Settings())
store.close()
"""

TOP = (
    "PREFIX waitr: <https://w3id.org/waitr/ont#> SELECT ?lat ?lon WHERE { "
    "?w a waitr:Waypoint ; waitr:rank ?r ; waitr:lat ?lat ; waitr:lon ?lon } ORDER BY ?r LIMIT 20"
)

OVERLAPS = sa.text(
    "SELECT count(*) FROM reservation a JOIN reservation b ON a.waypoint = b.waypoint "
    "AND a.id < b.id AND a.status = 'held' AND b.status = 'held' "
    'AND a.start < b."end" AND b.start < a."end"'
)


def emit(record: dict) -> None:
    """One JSON line on stdout."""
    print(json.dumps(record), flush=True)


def fresh_database(admin_url: str, name: str) -> str:
    """A new empty database beside admin_url's (dropped first if it exists); its URL."""
    engine = sa.create_engine(admin_url, isolation_level="AUTOCOMMIT")
    with engine.connect() as conn:
        conn.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        conn.execute(sa.text(f'CREATE DATABASE "{name}"'))
    engine.dispose()
    return str(sa.engine.make_url(admin_url).set(database=name).render_as_string(False))


def drop_database(admin_url: str, name: str) -> None:
    """Drop the bench's database."""
    engine = sa.create_engine(admin_url, isolation_level="AUTOCOMMIT")
    with engine.connect() as conn:
        conn.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    engine.dispose()


def warm_up(url: str, tops: list[dict]) -> float:
    """One plan that holds nothing: a replica's first fills its pathlet cache; its ms."""
    agents = [
        {"id": f"warm-{i}", "position": {"lat": p["lat"], "lon": p["lon"]}, "speed_mps": 1.0}
        for i, p in enumerate(tops[:3])
    ]
    began = time.perf_counter()
    r = httpx.post(
        url + "/v1/plans", json={"agents": agents, "horizon": 6, "reserve": False}, timeout=300
    )
    r.raise_for_status()
    return round(1000 * (time.perf_counter() - began), 1)


def load(urls: list[str], tops: list[dict], clients: int, seconds: float, engine) -> dict:
    """Clients posting plans for seconds; latencies, statuses, and the double bookings seen."""
    latencies: list[float] = []
    statuses: dict[str, int] = {}
    lock = threading.Lock()
    stop_at = time.monotonic() + seconds
    worst = [0]

    def client(k: int) -> None:
        rng = random.Random(k)
        with httpx.Client(timeout=60) as http:
            n = 0
            while time.monotonic() < stop_at:
                url = urls[(k + n) % len(urls)]
                n += 1
                agents = [
                    {
                        "id": f"c{k}-{n}-{i}",
                        "position": {"lat": p["lat"], "lon": p["lon"]},
                        "speed_mps": 1.0,
                    }
                    for i, p in enumerate(rng.sample(tops, 3))
                ]
                began = time.perf_counter()
                r = http.post(url + "/v1/plans", json={"agents": agents, "horizon": 6})
                took = time.perf_counter() - began
                with lock:
                    latencies.append(took)
                    statuses[str(r.status_code)] = statuses.get(str(r.status_code), 0) + 1
                if r.status_code == 201:
                    http.delete(f"{url}/v1/plans/{r.json()['id']}")

    def monitor() -> None:
        with engine.connect() as conn:
            while time.monotonic() < stop_at:
                worst[0] = max(worst[0], int(conn.execute(OVERLAPS).scalar_one()))
                conn.commit()
                time.sleep(0.2)

    threads = [threading.Thread(target=client, args=(k,)) for k in range(clients)]
    threads.append(threading.Thread(target=monitor))
    began = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    elapsed = time.monotonic() - began
    ordered = sorted(latencies)
    return {
        "requests": len(latencies),
        "statuses": statuses,
        "plans_per_s": round(statuses.get("201", 0) / elapsed, 2),
        "p50_ms": round(1000 * statistics.median(ordered), 1),
        "p95_ms": round(1000 * ordered[int(0.95 * (len(ordered) - 1))], 1),
        "double_bookings": worst[0],
    }


def main() -> None:
    """Measure each replica count in one run, against one replica."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replicas", default="1,2,4")
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument(
        "--database-url",
        default=os.environ.get(
            "WAITR_TEST_DATABASE_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
        ),
    )
    args = parser.parse_args()
    counts = [int(x) for x in args.replicas.split(",")]
    root = Path(tempfile.mkdtemp(prefix="bench-coordination-"))
    name = "waitr_bench"
    try:
        subprocess.run([sys.executable, "-c", DEMO, str(root / "kg")], check=True, cwd=REPO)
        with ExitStack() as stack:
            oxigraph = stack.enter_context(OxigraphServer(root / "kg"))
            rates = {}
            for replicas in counts:
                database = fresh_database(args.database_url, name)
                engine = sa.create_engine(database)
                stack.callback(engine.dispose)
                env = {
                    **os.environ,
                    "WAITR_STORE_URL": oxigraph.url,
                    "WAITR_DATABASE_URL": database,
                }
                servers = [
                    WaitrServe(env, root / f"replica-{replicas}-{i}.log", timeout_s=120)
                    for i in range(replicas)
                ]
                for server in servers:
                    stack.callback(server.stop)
                    server.start()
                urls = [server.url for server in servers]
                got = httpx.get(urls[0] + "/sparql", params={"query": TOP}, timeout=60).json()
                tops = [
                    {"lat": float(b["lat"]["value"]), "lon": float(b["lon"]["value"])}
                    for b in got["results"]["bindings"]
                ]
                try:
                    cold = [warm_up(url, tops) for url in urls]
                    result = load(urls, tops, args.clients, args.seconds, engine)
                    result["first_plan_ms"] = cold
                finally:
                    for server in servers:
                        server.stop()
                    engine.dispose()
                rates[replicas] = result["plans_per_s"]
                emit({"bench": "coordination", "replicas": replicas, "clients": args.clients,
                      **result})  # fmt: skip
            first = counts[0]
            emit(
                {
                    "bench": "scaling",
                    "replicas": counts,
                    "plans_per_s": [rates[c] for c in counts],
                    "over_first": [
                        round(rates[c] / rates[first], 2) if rates[first] else None for c in counts
                    ],
                }
            )
    finally:
        drop_database(args.database_url, name)
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
