"""Pathlets cut out of the graph by SPARQL match what the ingest computed."""

import numpy as np
import pytest

from app.errors import NoDataError, NotFoundError
from app.ingest.hycom import open_hycom
from app.ingest.products import IngestOptions, build_products
from app.ingest.rdf import products_to_graphs
from app.kg.pathlets import (
    fetch_pathlet,
    list_frames,
    merge_pathlets,
    region_box,
    resolve_dataset,
    to_planner_input,
)
from app.kg.store import EmbeddedStore
from app.planner import run_planner
from app.planner.models import Agent, Problem
from app.planner.movement import edge_arrays
from tests.conftest import REAL_SERIES

WHOLE = (-90.0, -180.0, 90.0, 180.0)


@pytest.fixture(scope="module")
def ingested(hycom_dir):
    products = build_products(open_hycom(REAL_SERIES), dataset="series", options=IngestOptions())
    store = EmbeddedStore(None)
    store.replace_graphs(products_to_graphs(products))
    return store, products


def test_the_whole_region_gives_back_every_node_edge_and_event(ingested):
    store, products = ingested
    frames = list_frames(store, "series")
    assert [f.index for f in frames] == list(range(44))
    window = frames[3:6]
    pathlet = fetch_pathlet(store, "series", window, WHOLE, 55.6)
    assert len(pathlet.nodes) == len(products.nodes)
    kinds = [kind for _, _, kind in pathlet.nodes.values()]
    assert kinds.count("waypoint") == len(products.clustering.waypoints)
    nodes, planner_frames = to_planner_input(pathlet, window)
    assert [n.kind for n in nodes[: kinds.count("waypoint")]] == ["waypoint"] * kinds.count(
        "waypoint"
    )
    for frame, info in zip(planner_frames, window, strict=True):
        s = info.index
        assert frame.graph.number_of_edges() == 2 * products.segments.a.size
        assert frame.events.shape == (products.events.steps[s].rows.size, 2)
        assert frame.duration_s == pytest.approx(products.durations_s[s])
        # Currents keep their sign: the reverse direction sees the negative.
        a, b, data = next(iter(frame.graph.edges(data=True)))
        assert frame.graph[b][a]["current_along_mps"] == pytest.approx(-data["current_along_mps"])
        assert np.count_nonzero(frame.node_hazard) == np.count_nonzero(products.node_hazard[s] > 0)


def test_frames_as_edge_rows_move_agents_exactly_as_their_digraphs(ingested):
    # The service keeps its prepared frames as rows: the planner must see the same moves.
    store, _ = ingested
    window = list_frames(store, "series")[3:7]
    pathlet = fetch_pathlet(store, "series", window, WHOLE, 55.6)
    nodes, as_graphs = to_planner_input(pathlet, window)
    same_nodes, as_rows = to_planner_input(pathlet, window, as_rows=True)
    assert same_nodes == nodes
    for graph_frame, row_frame in zip(as_graphs, as_rows, strict=True):
        assert row_frame.graph is None and row_frame.edge_rows.shape == (
            graph_frame.graph.number_of_edges(),
            5,
        )
        for speed in (0.5, 1.0, 2.0):
            for got, want in zip(
                edge_arrays(row_frame, len(nodes), speed),
                edge_arrays(graph_frame, len(nodes), speed),
                strict=True,
            ):
                assert np.array_equal(got, want)
        rebuilt = row_frame.movement_graph()
        assert sorted(rebuilt.edges(data=True)) == sorted(graph_frame.graph.edges(data=True))
    agents = [Agent("a", 0, 1.0, 55.6), Agent("b", 5, 1.5, 55.6)]
    plans = [
        run_planner(Problem(nodes=nodes, frames=frames, agents=agents), "waitr")
        for frames in (as_graphs, as_rows)
    ]
    assert [a.nodes for a in plans[0].agents] == [a.nodes for a in plans[1].agents]


def test_a_box_keeps_only_what_lies_inside(ingested):
    store, _ = ingested
    window = list_frames(store, "series")[:2]
    box = region_box(22.0, -97.0, 40.0)
    pathlet = fetch_pathlet(store, "series", window, box, 20.0)
    assert pathlet.nodes
    south, west, north, east = box
    for lat, lon, _ in pathlet.nodes.values():
        assert south <= lat <= north and west <= lon <= east
    for edges in pathlet.edges.values():
        for a, b, *_ in edges:
            assert a in pathlet.nodes and b in pathlet.nodes
    everything = fetch_pathlet(store, "series", window, WHOLE, 20.0)
    assert len(pathlet.nodes) < len(everything.nodes)
    merged = merge_pathlets([pathlet, everything])
    assert merged.nodes == everything.nodes


def test_data_set_resolution(ingested):
    store, _ = ingested
    assert resolve_dataset(store, None) == "series"
    assert resolve_dataset(store, "series") == "series"
    with pytest.raises(NotFoundError):
        resolve_dataset(store, "other")
    with pytest.raises(NoDataError):
        resolve_dataset(EmbeddedStore(None), None)


def test_ted_flags_come_with_the_pathlet(ingested):
    store, products = ingested
    frames = list_frames(store, "series")
    pathlet = fetch_pathlet(store, "series", frames, WHOLE, 55.6)
    waypoints = [iri for iri, (_, _, kind) in sorted(pathlet.nodes.items()) if kind == "waypoint"]
    by_cell = {
        (p.row, p.col): f"https://w3id.org/waitr/id/waypoint/series/r{p.row}c{p.col}"
        for p in products.clustering.waypoints
    }
    assert sorted(by_cell.values()) == waypoints
    flagged_total = 0
    for s in range(2, len(frames)):
        expected = {
            by_cell[(p.row, p.col)]
            for i, p in enumerate(products.clustering.waypoints)
            if products.significant[s - 2, i]
        }
        assert pathlet.significant.get(frames[s].graph, set()) == expected
        flagged_total += len(expected)
    assert flagged_total > 0
