"""Planner speed on a synthetic lattice (JSON lines): `python bench/bench_planner_lattice.py`.

A synthetic lattice like the service's default graph: about 3,500 nodes 0.25 degree apart with
8-neighbour edges (about 28 km), 24 h frames, 1 m/s agents (86 km per frame), about 5,000 events
per frame, 3 agents, T = 6. Prints the time of each planner with a cold and a warm reach_cache.
"""

import json
import time

import networkx as nx
import numpy as np

from app.planner.greedy import plan_greedy, plan_greedy_reachable
from app.planner.metrics import evaluate
from app.planner.models import Agent, Frame, Node, Problem
from app.planner.movement import build_reach_table
from app.planner.waitr import plan_waitr

SPACING_DEG = 0.25
NX, NY = 70, 50  # 3,500 nodes over 17.5 x 12.5 degrees
HORIZON = 6
EVENTS_PER_FRAME = 5_000


def _haversine_km(lat1, lon1, lat2, lon2):
    la1, lo1, la2, lo2 = map(np.radians, (lat1, lon1, lat2, lon2))
    h = np.sin((la2 - la1) / 2) ** 2 + np.cos(la1) * np.cos(la2) * np.sin((lo2 - lo1) / 2) ** 2
    return 2 * 6371.0088 * np.arcsin(np.sqrt(h))


def build_problem(seed: int = 0) -> Problem:
    """The synthetic problem (near the equator so that 0.25 degree is about 28 km both ways)."""
    rng = np.random.default_rng(seed)
    lat = -6.0 + SPACING_DEG * np.arange(NY)
    lon = -90.0 + SPACING_DEG * np.arange(NX)
    grid_lat, grid_lon = np.meshgrid(lat, lon, indexing="ij")
    nodes = [
        Node(f"n{i}", float(a), float(b), "waypoint" if i % 50 == 0 else "bridge")
        for i, (a, b) in enumerate(zip(grid_lat.ravel(), grid_lon.ravel(), strict=True))
    ]
    n = len(nodes)
    ys, xs = np.divmod(np.arange(n), NX)
    pairs = []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ok = (ys + dy < NY) & (xs + dx >= 0) & (xs + dx < NX)
        pairs.append(np.column_stack((np.flatnonzero(ok), ((ys + dy) * NX + xs + dx)[ok])))
    pairs = np.concatenate(pairs)
    la, lo = grid_lat.ravel(), grid_lon.ravel()
    km = _haversine_km(la[pairs[:, 0]], lo[pairs[:, 0]], la[pairs[:, 1]], lo[pairs[:, 1]])
    frames = []
    centres = rng.uniform((lat[0], lon[0]), (lat[-1], lon[-1]), size=(25, 2))
    for k in range(HORIZON + 1):
        current = rng.normal(0.0, 0.25, len(pairs))
        exposure = np.where(rng.random(len(pairs)) < 0.05, rng.uniform(0, 10, len(pairs)), 0.0)
        g = nx.DiGraph()
        g.add_nodes_from(range(n))
        for (a, b), d, c, x in zip(pairs.tolist(), km, current, exposure, strict=True):
            g.add_edge(a, b, distance_km=d, hazard_exposure=x, current_along_mps=c)
            g.add_edge(b, a, distance_km=d, hazard_exposure=x, current_along_mps=-c)
        centres = centres + rng.normal(0, 0.3, centres.shape)  # drifting blobs
        blob = centres[rng.integers(len(centres), size=EVENTS_PER_FRAME)]
        events = blob + rng.normal(0, 0.5, blob.shape)
        hazard = np.where(rng.random(n) < 0.05, rng.uniform(0, 1, n), 0.0)
        frames.append(Frame(k, f"2024-01-{k + 1:02d}T00:00:00Z", 86_400.0, g, hazard, events))
    agents = [Agent(f"auv{i}", int(s), 1.0) for i, s in enumerate((500, 1750, 3000))]
    return Problem(nodes, frames, agents)


def _timed(fn, *args, **kwargs):
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - start


def _best_of(repeats: int, fn, problem: Problem, *, cold: bool, **kwargs) -> float:
    # The minimum of a few runs: other processes on a shared machine only ever add time.
    times = []
    for _ in range(repeats):
        if cold:
            problem.reach_cache.clear()
        times.append(_timed(fn, problem, **kwargs)[1])
    return min(times)


def main(repeats: int = 3) -> None:
    """Build the problem and print one JSON line per measurement (best of a few runs)."""
    problem, built = _timed(build_problem)
    n = len(problem.nodes)
    tables = [
        min(_timed(build_reach_table, f, n, 1.0)[1] for _ in range(repeats)) for f in problem.frames
    ]
    table = build_reach_table(problem.frames[0], n, 1.0)
    print(
        json.dumps(
            {
                "bench": "lattice_reach_table",
                "nodes": n,
                "edges_per_frame": problem.frames[0].graph.number_of_edges(),
                "ms_min": round(1000 * min(tables), 1),
                "ms_max": round(1000 * max(tables), 1),
                "reachable_per_source": round(len(table.targets) / n, 1),
            }
        )
    )
    runs = (
        ("waitr", plan_waitr, {}),
        ("waitr-x3", plan_waitr, {"iterations": 3}),
        ("greedy", plan_greedy, {}),
        ("greedy-reachable", plan_greedy_reachable, {}),
    )
    results = {}
    for name, planner, kwargs in runs:
        cold = _best_of(repeats, planner, problem, cold=True, **kwargs)
        warm = _best_of(repeats, planner, problem, cold=False, **kwargs)
        m = evaluate(problem, planner(problem, **kwargs))
        results[name] = (cold, warm, m)
    greedy_warm = results["greedy"][1]
    for name, (cold, warm, m) in results.items():
        print(
            json.dumps(
                {
                    "bench": "lattice_planner",
                    "planner": name,
                    "agents": len(problem.agents),
                    "horizon": HORIZON,
                    "cold_ms": round(1000 * cold, 1),
                    "warm_ms": round(1000 * warm, 1),
                    "warm_ratio_vs_greedy": round(warm / greedy_warm, 3),
                    "covered": m.covered,
                    "total": m.total,
                    "ecr": round(m.ecr, 4),
                }
            )
        )


if __name__ == "__main__":
    main()
