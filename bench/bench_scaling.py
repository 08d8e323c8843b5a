"""How a plan's cost grows with the data set: `python bench/bench_scaling.py [--cases a,b]`.

Data sets, synthesised over the whole Gulf and ingested into an embedded store in process:
- demo: 8 daily steps, the demo's seed, the default 0.25 degree bridge lattice;
- days49: 49 daily steps (48 frames to move through: horizon 48 fits);
- fine: 8 daily steps on a 0.125 degree bridge lattice (about 4x the demo's nodes).
For each, horizons 6, 24 and 48 (those the data reach) and 3, 10 and 50 agents at 1 m/s (on
the top waypoints, then on bridge nodes spread over the data set): a plan request through
PlanningService (the embedded store, SQLite, reserve false so that repeats hold nothing), once
cold (its pathlet and reach tables read and built by it) and then warm (the median of three
more), for WAITR and, as the peer in the same run, greedy. One JSON line per case, with the
nodes, the edges per frame and the process's RSS; a last line checks issue 22's target (a warm
WAITR plan under 1 s at 48 frames, horizon 24, 10 agents).
"""

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from app.config import Settings  # noqa: E402
from app.db import make_engine, session_factory, upgrade  # noqa: E402
from app.ingest.jobs import run_ingest  # noqa: E402
from app.ingest.products import ingest_options  # noqa: E402
from app.ingest.synth import write_synthetic  # noqa: E402
from app.kg.store import EmbeddedStore  # noqa: E402
from app.planning.models import PlanRequest  # noqa: E402
from app.planning.service import PlanningService  # noqa: E402

DATA_SETS = {
    "demo": {"steps": 8, "spacing_deg": 0.25},
    "days49": {"steps": 49, "spacing_deg": 0.25},
    "fine": {"steps": 8, "spacing_deg": 0.125},
}
HORIZONS = (6, 24, 48)
AGENTS = (3, 10, 50)
WARM_REPEATS = 3
PREFIX = "PREFIX waitr: <https://w3id.org/waitr/ont#> "
BRIDGES = PREFIX + (
    "SELECT ?lat ?lon WHERE { ?n a waitr:BridgeNode ; waitr:lat ?lat ; waitr:lon ?lon } ORDER BY ?n"
)
NODES = PREFIX + (
    "SELECT (COUNT(?n) AS ?c) WHERE { ?n a ?k FILTER(?k IN (waitr:Waypoint, waitr:BridgeNode)) }"
)
EDGES = PREFIX + "SELECT (COUNT(?e) AS ?c) WHERE { ?e waitr:source ?a ; waitr:target ?b }"


def rss_mb() -> float:
    """This process's resident set, MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def build(name: str, folder: Path) -> tuple[EmbeddedStore, Settings, float]:
    """The data set's store, the service settings that go with it and the ingest's seconds."""
    spec = DATA_SETS[name]
    settings = Settings(bridge_spacing_deg=spec["spacing_deg"], warm_inputs=False)
    source = write_synthetic(
        folder / f"{name}.nc", seed=7, frames=spec["steps"], hours_per_frame=24.0
    )
    store = EmbeddedStore(str(folder / f"{name}-kg"))
    began = time.perf_counter()
    run_ingest(store, str(source), dataset=name, options=ingest_options(settings))
    return store, settings, time.perf_counter() - began


def agents_of(service: PlanningService, store: EmbeddedStore, count: int) -> list[dict]:
    """count agents: the top waypoints first, then bridge nodes evenly spread."""
    agents = service.default_agents(min(count, 20))
    bridges = store.select(BRIDGES)
    step = max(1, len(bridges) // max(1, count - len(agents)))
    for row in bridges[::step][: count - len(agents)]:
        position = {"lat": float(row["lat"]), "lon": float(row["lon"])}
        agents.append({"id": f"auv-{len(agents) + 1}", "position": position, "speed_mps": 1.0})
    return agents


def timed(service: PlanningService, body: dict) -> float:
    """Seconds of one plan request."""
    began = time.perf_counter()
    service.create_plan(PlanRequest.model_validate(body))
    return time.perf_counter() - began


def main() -> None:
    """Every case of the chosen data sets; JSON lines."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default=",".join(DATA_SETS))
    args = parser.parse_args()
    target = None
    with tempfile.TemporaryDirectory(prefix="bench-scaling-") as tmp:
        for name in args.cases.split(","):
            folder = Path(tmp) / name
            folder.mkdir()
            store, settings, ingest_s = build(name, folder)
            url = f"sqlite:///{folder / 'waitr.db'}"
            upgrade(url)
            service = PlanningService(
                store=store, sessions=session_factory(make_engine(url)), settings=settings
            )
            frames = DATA_SETS[name]["steps"] - 1
            size = {
                "nodes": int(store.select(NODES)[0]["c"]),
                "directed_edges_per_frame": 2 * int(store.select(EDGES)[0]["c"]),
            }
            for horizon in (h for h in HORIZONS if h <= frames):
                for count in AGENTS:
                    agents = agents_of(service, store, count)
                    row = {"data_set": name, "frames": frames, "horizon": horizon}
                    row |= {"agents": count, "ingest_s": round(ingest_s, 1)}
                    for planner in ("waitr", "greedy"):
                        body = {"agents": agents, "horizon": horizon, "planner": planner}
                        body["reserve"] = False
                        cold = timed(service, body)
                        warm = statistics.median(timed(service, body) for _ in range(WARM_REPEATS))
                        row[f"{planner}_cold_s"] = round(cold, 3)
                        row[f"{planner}_warm_s"] = round(warm, 3)
                    ratio = row["waitr_warm_s"] / row["greedy_warm_s"]
                    row |= {"waitr_warm_to_greedy": round(ratio, 2), **size}
                    row["rss_mb"] = round(rss_mb(), 1)
                    print(json.dumps(row), flush=True)
                    if (name, horizon, count) == ("days49", 24, 10):
                        target = row["waitr_warm_s"]
            store.close()
    if target is not None:
        goal = "warm WAITR plan < 1 s at 48 frames, horizon 24, 10 agents"
        print(json.dumps({"target": goal, "waitr_warm_s": target, "met": target < 1.0}))


if __name__ == "__main__":
    main()
