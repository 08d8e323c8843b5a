"""Hazard exposure of realised paths, as the comparison scores them, against hand computations.

ALGORITHMS.md: an edge's exposure is the sum over the cells it crosses of severity x km inside
them; a move's exposure is summed along its shortest-time path in the frame the move is made in.
"""

import math
from itertools import pairwise

import netCDF4
import networkx as nx
import numpy as np
import pytest

from app.config import Settings
from app.evaluation import store_scenario
from app.geo import EARTH_RADIUS_KM
from app.ingest.jobs import run_ingest
from app.ingest.products import ingest_options
from app.ingest.synth import write_synthetic
from app.kg.pathlets import list_frames
from app.kg.store import EmbeddedStore
from app.planner.coverage import truth_coverage
from app.planner.evaluate import realised_result
from app.planner.metrics import evaluate
from app.planner.models import Agent, Frame, Problem
from tests.planner.helpers import add_edge, nodes_at

SPEED_MPS = 1.0
DAY_S = 86_400.0
# The western limb of the synthetic Loop Current (seed 3): most edges of this box cross it.
BOX = {"lat_range": (24.0, 25.0), "lon_range": (-89.25, -87.75)}


def episode(nodes, frames, start: int) -> Problem:
    """The comparison's episode: every frame, one agent at start."""
    return Problem(nodes=nodes, frames=frames, agents=[Agent("auv-1", start, SPEED_MPS)])


def realised(problem: Problem, path: list[int]):
    """(per-step exposures, summed exposure) of a realised path, as the comparison scores it."""
    result = realised_result(problem, truth_coverage(problem), [path], "test")
    return result.agents[0], evaluate(problem, result).hazard_exposure


def test_each_move_sums_its_shortest_time_route_in_its_own_frame():
    # Nodes 0, 1, 2 on a line; edges 0-1 and 1-2 of 20 km, and a direct 0-2 of 38 km.
    nodes = nodes_at([0.0, 20.0, 40.0])
    first = nx.DiGraph()
    # Frame 0: a 0.5 m/s current toward 2 through the hazard (0.3 x 10 km on 0-1, 0.15 x 10 km
    # on 1-2) and against the agent on the clear direct edge: the route goes through node 1.
    add_edge(first, 0, 1, 20.0, current=0.5, exposure=0.3 * 10.0)
    add_edge(first, 1, 2, 20.0, current=0.5, exposure=0.15 * 10.0)
    add_edge(first, 0, 2, 38.0, current=-0.5)
    second = nx.DiGraph()
    # Frame 1: still water, so the shorter direct edge is quicker; the hazard has moved onto it
    # (0.1 x 20 km).
    add_edge(second, 0, 1, 20.0, exposure=0.5)
    add_edge(second, 1, 2, 20.0, exposure=0.25)
    add_edge(second, 0, 2, 38.0, exposure=0.1 * 20.0)
    last = nx.DiGraph()
    # Frame 2 ends the episode: no move is made in it, so its exposures must not count.
    for a, b, km in ((0, 1, 20.0), (1, 2, 20.0), (0, 2, 38.0)):
        add_edge(last, a, b, km, exposure=100.0)
    frames = [
        Frame(k, f"2024-01-0{k + 1}T00:00:00Z", DAY_S, g, np.zeros(3), np.zeros((0, 2)))
        for k, g in enumerate((first, second, last))
    ]
    plan, total = realised(episode(nodes, frames, 0), [0, 2, 0])
    assert plan.hazard_exposure == pytest.approx([0.0, 3.0 + 1.5, 2.0])
    assert plan.distance_km == pytest.approx([0.0, 40.0, 38.0])
    assert total == pytest.approx(6.5)


def severity_km(step: int, a, b, grid) -> float:
    """Sum over the cells the straight segment a -> b crosses of severity x km inside them."""
    lat, lon, severity = grid
    # Where the segment crosses a cell edge (half-way between grid points): between two
    # crossings it lies in one cell, the one nearest its midpoint.
    cuts = [0.0, 1.0]
    for axis, p, q in ((lat, a.lat, b.lat), (lon, a.lon, b.lon)):
        if q != p:
            edges = (axis[1:] + axis[:-1]) / 2
            t = (edges - p) / (q - p)
            cuts += t[(t > 0) & (t < 1)].tolist()
    cuts = np.unique(cuts)
    mid = (cuts[1:] + cuts[:-1]) / 2
    rows = np.abs(lat[None, :] - (a.lat + (b.lat - a.lat) * mid)[:, None]).argmin(axis=1)
    cols = np.abs(lon[None, :] - (a.lon + (b.lon - a.lon) * mid)[:, None]).argmin(axis=1)
    return float(np.sum(severity[step, rows, cols] * np.diff(cuts)) * haversine_km(a, b))


def haversine_km(a, b) -> float:
    """Great-circle km between two nodes."""
    p, q = math.radians(a.lat), math.radians(b.lat)
    h = (
        math.sin((q - p) / 2) ** 2
        + math.cos(p) * math.cos(q) * math.sin(math.radians(b.lon - a.lon) / 2) ** 2
    )
    return 2 * EARTH_RADIUS_KM * math.asin(math.sqrt(h))


def quickest_routes(frame: Frame, source: int) -> dict[int, list[int]]:
    """Shortest-time routes from source to every node reachable within the frame, by networkx."""

    def seconds(u, v, d):
        ground = SPEED_MPS + d["current_along_mps"]
        return d["distance_km"] * 1000.0 / ground if ground > 0 else None

    _, routes = nx.single_source_dijkstra(
        frame.movement_graph(), source, cutoff=frame.duration_s, weight=seconds
    )
    return routes


@pytest.fixture(scope="module")
def loop_current(tmp_path_factory):
    """The comparison's whole-region scenario of a small synthetic box, and the file's grid."""
    path = write_synthetic(tmp_path_factory.mktemp("hazard") / "loop.nc", seed=3, frames=3, **BOX)
    settings = Settings()
    store = EmbeddedStore(None, base_iri=settings.base_iri)
    run_ingest(store, str(path), dataset="loop", options=ingest_options(settings))
    scenario = store_scenario(
        store,
        "loop",
        list_frames(store, "loop"),
        agents=1,
        radius_km=settings.observation_radius_km,
        waypoints=settings.waypoints,
        settings=settings,
    )
    with netCDF4.Dataset(path) as nc:
        u = nc["water_u"][:, 0].filled(np.nan)
        v = nc["water_v"][:, 0].filled(np.nan)
        speed = np.nan_to_num(np.hypot(u, v))
        v_h = settings.hazard_speed_mps
        severity = np.where(speed >= v_h, np.clip((speed - v_h) / v_h, 0.0, 1.0), 0.0)
        grid = (np.asarray(nc["lat"][:], float), np.asarray(nc["lon"][:], float), severity)
    return scenario, grid


def test_a_realised_path_of_the_comparison_is_severity_times_km_along_its_moves(loop_current):
    scenario, grid = loop_current
    problem = episode(scenario.nodes, scenario.frames, scenario.starts[0])
    path, expected = [scenario.starts[0]], [0.0]
    # Each move goes where, within the frame's reach, its route is most exposed by hand.
    for k, frame in enumerate(scenario.frames[:-1]):
        exposure = {
            j: sum(
                severity_km(k, scenario.nodes[a], scenario.nodes[b], grid)
                for a, b in pairwise(route)
            )
            for j, route in quickest_routes(frame, path[-1]).items()
        }
        path.append(max(exposure, key=exposure.get))
        expected.append(exposure[path[-1]])
    assert min(expected[1:]) > 1.0, "the moves should cross the current's hazard cells"
    plan, total = realised(problem, path)
    # The graph's edge exposures sample each segment every 2 km or less: close to the exact
    # km inside each 4 km cell (within 1% here), not equal to it. The neighbouring frames'
    # exposures differ by 4-8%; the first test checks the frame exactly.
    assert plan.hazard_exposure == pytest.approx(expected, rel=0.05)
    assert total == pytest.approx(sum(expected), rel=0.03)
