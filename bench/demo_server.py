"""`waitr serve --demo` in folders of its own, for the benches that measure a live service."""

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from tests.harness import WaitrServe  # noqa: E402

TOP = (
    "PREFIX waitr: <https://w3id.org/waitr/ont#> SELECT ?lat ?lon WHERE { ?w a waitr:Waypoint ; "
    "waitr:rank ?r ; waitr:lat ?lat ; waitr:lon ?lon } ORDER BY ?r LIMIT 3"
)


@contextmanager
def demo_server(root: Path, start_timeout_s: float = 900) -> Iterator[str]:
    """The base URL of a service on the embedded store and SQLite under root, demo ingested."""
    env = {
        **os.environ,
        "WAITR_STORE_URL": f"oxigraph:{root / 'kg'}",
        "WAITR_DATABASE_URL": f"sqlite:///{root / 'waitr.db'}",
        "WAITR_DEMO_DIR": str(root / "demo"),
        "WAITR_INGEST_UPLOAD_DIR": str(root / "uploads"),
        "WAITR_ACCESS_LOG": "false",
    }
    log = root / "server.log"
    serve = WaitrServe(env, log, args=("--demo",), ready_path="/readyz", timeout_s=start_timeout_s)
    with serve as server:
        yield server.url


def top_agents(url: str, prefix: str = "auv") -> list[dict]:
    """Three agents at the demo's top waypoints."""
    rows = httpx.get(url + "/sparql", params={"query": TOP}).json()["results"]["bindings"]
    return [
        {
            "id": f"{prefix}-{i}",
            "position": {"lat": float(b["lat"]["value"]), "lon": float(b["lon"]["value"])},
            "speed_mps": 1.0,
        }
        for i, b in enumerate(rows)
    ]
