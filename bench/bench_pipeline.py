"""Ingest and planning speed on a full-Gulf synthetic file; prints one JSON object per line.

    python bench/bench_pipeline.py [--frames 48] [--workdir DIR]

Peers measured in the same run: rdflib parsing the same frame graph (against Oxigraph loading
it), and the paper's greedy baseline (against WAITR) on the same pathlets.
"""

import argparse
import json
import resource
import tempfile
import time
from pathlib import Path

import pyoxigraph as ox
from rdflib import Graph

from app.config import Settings
from app.db import make_engine, session_factory, upgrade
from app.ingest.jobs import run_ingest
from app.ingest.products import ingest_options
from app.ingest.synth import write_synthetic
from app.kg.pathlets import (
    fetch_pathlet,
    list_frames,
    merge_boxes,
    merge_pathlets,
    region_box,
    to_planner_input,
)
from app.kg.store import EmbeddedStore
from app.planner import run_planner
from app.planner.metrics import evaluate
from app.planner.models import Agent, Problem
from app.planning.inputs import PATHLET_SLACK
from app.planning.models import PlanRequest
from app.planning.service import PlanningService


def emit(**fields) -> None:
    """Print one JSON line."""
    print(json.dumps(fields), flush=True)


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far."""
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)


def bench_ingest(workdir: Path, frames: int) -> EmbeddedStore:
    """Synthesise, ingest, and compare Oxigraph's load of a frame graph with rdflib's parse."""
    path = workdir / f"gulf{frames}.nc"
    start = time.perf_counter()
    write_synthetic(path, seed=1, frames=frames, hours_per_frame=24.0)
    emit(
        bench="synth",
        frames=frames,
        seconds=round(time.perf_counter() - start, 2),
        megabytes=round(path.stat().st_size / 1e6, 1),
    )
    store = EmbeddedStore(str(workdir / "kg"))
    start = time.perf_counter()
    report = run_ingest(store, str(path), dataset="gulf", options=ingest_options(Settings()))
    total = time.perf_counter() - start
    quads = report.counts["quads"]
    emit(
        bench="ingest",
        frames=frames,
        seconds=round(total, 2),
        phases=report.seconds,
        quads=quads,
        quads_per_s=round(quads / total),
        write_quads_per_s=round(quads / report.seconds["write"]),
        counts=report.counts,
        coverage_topk=report.coverage_topk,
        peak_rss_mb=peak_rss_mb(),
    )
    frame = list_frames(store, "gulf")[frames // 2]
    text = store.query(f"CONSTRUCT {{ ?s ?p ?o }} WHERE {{ GRAPH <{frame.graph}> {{ ?s ?p ?o }} }}")
    ntriples = text.serialize(format=ox.RdfFormat.N_TRIPLES)
    scratch = EmbeddedStore(None)
    lines = ntriples.decode().splitlines()
    start = time.perf_counter()
    scratch.replace_graphs({"https://example.org/g": lines})
    oxigraph_s = time.perf_counter() - start
    start = time.perf_counter()
    Graph().parse(data=ntriples, format="nt")
    rdflib_s = time.perf_counter() - start
    emit(
        bench="frame_graph_load",
        triples=len(lines),
        oxigraph_s=round(oxigraph_s, 3),
        rdflib_parse_s=round(rdflib_s, 3),
        rdflib_over_oxigraph=round(rdflib_s / oxigraph_s, 1),
    )
    return store


def bench_planner(store: EmbeddedStore, horizon: int = 6, n_agents: int = 3) -> None:
    """The paper's set-up: agents on the top WPR waypoints, horizon 6, 20 waypoints."""
    settings = Settings()
    tops = store.select(
        "PREFIX waitr: <https://w3id.org/waitr/ont#> SELECT ?lat ?lon WHERE "
        f"{{ ?w a waitr:Waypoint ; waitr:rank ?r ; waitr:lat ?lat ; waitr:lon ?lon }} "
        f"ORDER BY ?r LIMIT {n_agents}"
    )
    window = list_frames(store, "gulf")[: horizon + 1]
    travel_s = sum(f.duration_s for f in window[:-1])
    boxes = merge_boxes(
        [
            region_box(t["lat"], t["lon"], travel_s * PATHLET_SLACK / 1000 + 2 * 0.25 * 111.2)
            for t in tops
        ]
    )
    start = time.perf_counter()
    pathlets = [
        fetch_pathlet(store, "gulf", window, box, settings.observation_radius_km) for box in boxes
    ]
    fetch_s = time.perf_counter() - start
    start = time.perf_counter()
    nodes, frames = to_planner_input(merge_pathlets(pathlets), window)
    convert_s = time.perf_counter() - start
    emit(
        bench="pathlets",
        agents=n_agents,
        horizon=horizon,
        sparql_queries=len(pathlets),
        nodes=len(nodes),
        edges_per_frame=frames[0].graph.number_of_edges(),
        events=int(sum(f.events.shape[0] for f in frames)),
        sparql_s=round(fetch_s, 3),
        networkx_s=round(convert_s, 3),
    )
    index = {n.id: i for i, n in enumerate(nodes)}
    starts = [
        min(
            index,
            key=lambda n: abs(nodes[index[n]].lat - t["lat"]) + abs(nodes[index[n]].lon - t["lon"]),
        )
        for t in tops
    ]
    agents = [Agent(f"auv-{i}", index[s], 1.0) for i, s in enumerate(starts)]
    problem = Problem(nodes=nodes, frames=frames, agents=agents)
    timings = {}
    for name in ("waitr", "greedy", "greedy-reachable"):
        problem.reach_cache.clear()
        start = time.perf_counter()
        result = run_planner(problem, name)
        cold = time.perf_counter() - start
        start = time.perf_counter()
        run_planner(problem, name)
        warm = time.perf_counter() - start
        metrics = evaluate(problem, result)
        timings[name] = (cold, warm, metrics)
    for name, (cold, warm, m) in timings.items():
        emit(
            bench="planner",
            planner=name,
            agents=n_agents,
            horizon=horizon,
            waypoints=20,
            cold_s=round(cold, 3),
            warm_s=round(warm, 3),
            warm_ratio_vs_greedy=round(warm / timings["greedy"][1], 2),
            covered=m.covered,
            total=m.total,
            ecr=round(m.ecr, 4),
            ecr_ratio_vs_greedy=round(m.ecr / timings["greedy"][2].ecr, 3)
            if timings["greedy"][2].ecr
            else None,
        )


def bench_service(store: EmbeddedStore, workdir: Path) -> None:
    """A plan request end to end (pathlets, planner, SQLite holds, plan graph), cold and warm."""
    url = f"sqlite:///{workdir / 'bench.db'}"
    upgrade(url)
    service = PlanningService(
        store=store, sessions=session_factory(make_engine(url)), settings=Settings()
    )
    agents = service.default_agents(3, dataset="gulf")
    for label in ("cold", "warm"):
        request = PlanRequest.model_validate(
            {"agents": agents, "dataset": "gulf", "horizon": 6, "reserve": False}
        )
        start = time.perf_counter()
        service.create_plan(request)
        emit(bench="plan_request", cache=label, seconds=round(time.perf_counter() - start, 3))


def main() -> None:
    """Run every benchmark in a scratch folder."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--workdir", type=Path)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        workdir = args.workdir or Path(scratch)
        workdir.mkdir(parents=True, exist_ok=True)
        store = bench_ingest(workdir, args.frames)
        bench_planner(store)
        bench_service(store, workdir)


if __name__ == "__main__":
    main()
