"""Latency of the GeoJSON feature endpoints on the demo data set; one JSON object per line.

    python bench/bench_features.py [--workdir DIR] [--repeat 5]

A live server over DIR/kg answers over HTTP; at its start it ingests the demo scenario of
`waitr serve --demo` (the whole Gulf, 8 daily frames, ~0.7 M quads) if the store is empty.
The frame measured is the one with the most events. The
peer of each endpoint is the same data fetched by its raw SPARQL query through the same
server's /sparql (SPARQL JSON results), measured in the same run: ratio = ms / peer_ms.
The plans' peer is the JSON form of the same plan.
"""

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx

from app.config import Settings
from app.demo import DEMO_DATASET
from app.kg import queries
from app.kg.namespace import graph_iri, iri
from app.main import create_app

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from tests.harness import LiveServer  # noqa: E402

BOX = (24.0, -88.0, 26.5, -86.0)  # south, west, north, east: a 2 x 2.5 degree pathlet


def emit(**fields) -> None:
    """Print one JSON line."""
    print(json.dumps(fields), flush=True)


def timed(repeat: int, call) -> tuple[float, httpx.Response]:
    """The median ms of repeat calls (after one warm-up), and the last response."""
    response = call()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        response = call()
        times.append((time.perf_counter() - start) * 1000)
        assert response.status_code in (200, 201), response.text[:500]
    return statistics.median(times), response


def main() -> None:
    """Ingest the demo if needed, then time each endpoint and its SPARQL peer."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", type=Path, default=None)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="bench-features-"))
    workdir.mkdir(parents=True, exist_ok=True)
    settings = Settings(
        store_url=f"oxigraph:{workdir / 'kg'}",
        database_url=f"sqlite:///{workdir / 'waitr.db'}",
        demo_dir=str(workdir / "demo"),
        # The server's start ingests the demo scenario into an empty store, as `make serve`.
        demo=True,
    )
    start = time.perf_counter()
    with LiveServer(create_app(settings)) as server:
        emit(bench="server_start", seconds=round(time.perf_counter() - start, 1))
        with httpx.Client(base_url=server.url, timeout=300) as client:
            bench_endpoints(client, settings, args.repeat)
            bench_plans(client, args.repeat)


def bench_endpoints(client: httpx.Client, settings: Settings, repeat: int) -> None:
    """Each features endpoint against the raw SPARQL that answers it, through /sparql."""
    frames = client.get("/v1/frames", params={"dataset": DEMO_DATASET}).json()["features"]
    busiest = max(frames, key=lambda f: f["properties"]["events"])["properties"]
    base = settings.base_iri
    peers = {
        "datasets": queries.dataset_features(),
        "frames": queries.frame_features(iri("dataset", DEMO_DATASET, base=base)),
        "hazards": queries.hazard_features(busiest["graph"]),
        "events": queries.event_features(busiest["graph"]),
        "pathlet": queries.pathlet(
            graph_iri("static", DEMO_DATASET, base=base),
            graph_iri("temporal", DEMO_DATASET, base=base),
            [busiest["graph"]],
            BOX,
            BOX,
        ),
    }
    south, west, north, east = BOX
    frame = {"frame": busiest["index"]}
    requests = {
        "datasets": ("/v1/datasets", {}),
        "frames": ("/v1/frames", {}),
        "hazards": ("/v1/hazards", frame),
        "events": ("/v1/events", frame),
        "pathlet": ("/v1/pathlet", {**frame, "bbox": f"{west},{south},{east},{north}"}),
    }
    for name, (path, params) in requests.items():
        ms, response = timed(repeat, lambda p=path, q=params: client.get(p, params=q))
        peer_ms, peer = timed(
            repeat,
            lambda q=peers[name]: client.post(
                "/sparql",
                content=q,
                headers={
                    "Content-Type": "application/sparql-query",
                    "Accept": "application/sparql-results+json",
                },
            ),
        )
        emit(
            endpoint=f"GET {path}",
            rows=len(response.json()["features"]),
            ms=round(ms, 1),
            bytes=len(response.content),
            peer="raw SPARQL via /sparql",
            peer_rows=len(peer.json()["results"]["bindings"]),
            peer_ms=round(peer_ms, 1),
            ratio=round(ms / peer_ms, 2),
        )


def bench_plans(client: httpx.Client, repeat: int) -> None:
    """A plan as GeoJSON against the same plan as JSON (GET), and POST of both forms."""
    body = {
        "agents": [
            {"id": f"auv-{i}", "position": {"lat": 25.0 + i, "lon": -87.0}, "speed_mps": 1.0}
            for i in range(3)
        ],
        "horizon": 4,
        "reserve": False,
    }
    geo = {"Accept": "application/geo+json"}
    post_ms, made = timed(repeat, lambda: client.post("/v1/plans", json=body, headers=geo))
    post_json_ms, _ = timed(repeat, lambda: client.post("/v1/plans", json=body))
    emit(
        endpoint="POST /v1/plans (geo+json)",
        rows=len(made.json()["features"]),
        ms=round(post_ms, 1),
        peer="POST /v1/plans (json)",
        peer_ms=round(post_json_ms, 1),
        ratio=round(post_ms / post_json_ms, 2),
    )
    path = made.headers["location"]
    get_ms, got = timed(repeat, lambda: client.get(path, headers=geo))
    json_ms, _ = timed(repeat, lambda: client.get(path))
    emit(
        endpoint="GET /v1/plans/{id} (geo+json)",
        rows=len(got.json()["features"]),
        ms=round(get_ms, 1),
        peer="GET /v1/plans/{id} (json)",
        peer_ms=round(json_ms, 1),
        ratio=round(get_ms / json_ms, 2),
    )


if __name__ == "__main__":
    main()
