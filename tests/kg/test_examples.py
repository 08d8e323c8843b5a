"""The analysts' example queries on the demo scenario with a real plan and its reservations."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from rdflib.plugins.sparql.parser import parseQuery

from app.db import make_engine, session_factory, upgrade
from app.kg.examples import EXAMPLE_QUERIES
from app.kg.open_store import open_store
from app.kg.pathlets import resolve_dataset, top_waypoints
from app.kg.sparql_text import query_shape
from app.planning.models import PlanRequest
from app.planning.service import PlanningService
from tests.conftest import REPO, make_settings
from tests.harness import built_once

# Builds the demo store in a process of its own: Oxigraph holds the store's lock until its last
# reference is gone, and the tests copy the folder once the builder has let go of it.
BUILD_DEMO = """
import sys
from pathlib import Path

from app.demo import ensure_demo_data
from app.kg.ontology import ensure_tbox
from app.kg.open_store import open_store
from tests.conftest import make_settings

settings = make_settings(Path(sys.argv[1]))
store = open_store(settings.store_url)
ensure_tbox(store)
ensure_demo_data(store, settings)
store.close()
"""

# The README's two agents: in open water, and far enough apart to get plans of their own.
DEMO_AGENTS = [
    {"id": "auv-1", "position": {"lat": 25.5, "lon": -86.5}, "speed_mps": 1.0},
    {"id": "auv-2", "position": {"lat": 24.5, "lon": -84.0}, "speed_mps": 1.0},
]


def demo_store(tmp_path_factory) -> Path:
    """The folder of a store holding the demo scenario, built once per test run."""

    def build(folder: Path) -> None:
        run = subprocess.run(
            [sys.executable, "-c", BUILD_DEMO, str(folder)],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert run.returncode == 0, run.stderr

    return built_once(tmp_path_factory, "demo-scenario", build) / "kg"


def demo_copy(tmp_path_factory, into: Path) -> Path:
    """A fresh copy of the demo store in into/kg, for a test that writes to it."""
    copy = into / "kg"
    shutil.copytree(demo_store(tmp_path_factory), copy)
    return copy


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """The demo store with one plan of two agents made by the real planning service."""
    folder = tmp_path_factory.mktemp("examples")
    demo_copy(tmp_path_factory, folder)
    settings = make_settings(folder)
    upgrade(settings.database_url)
    engine = make_engine(settings.database_url)
    store = open_store(settings.store_url)
    service = PlanningService(store=store, sessions=session_factory(engine), settings=settings)
    plan = service.create_plan(PlanRequest.model_validate({"agents": DEMO_AGENTS}))
    assert plan.reservations, "the plan should hold its steps"
    yield store, plan
    engine.dispose()
    store.close()


def _rows(store, query: str) -> list[dict]:
    """Rows of a query run as /sparql runs it: the union of all graphs as the default graph."""
    return store.select(query, union_default=True)


def test_titles_are_unique_and_queries_valid_sparql_11():
    titles = [title for title, _ in EXAMPLE_QUERIES]
    assert len(titles) == len(set(titles)) >= 6
    for title, query in EXAMPLE_QUERIES:
        parseQuery(query)  # rdflib's SPARQL 1.1 grammar, stricter than Oxigraph's own
        # No dataset of its own and no SERVICE: the endpoint runs it on the union of graphs.
        shape = query_shape(query)
        assert not (shape.names_dataset or shape.uses_service), title
        assert query.lstrip().startswith("PREFIX waitr: <https://w3id.org/waitr/ont#>"), title


@pytest.mark.parametrize(("title", "query"), EXAMPLE_QUERIES, ids=[t for t, _ in EXAMPLE_QUERIES])
def test_every_example_returns_rows(planned, title, query):
    store, _ = planned
    assert _rows(store, query), f"{title!r} returned no rows on the demo data"


def _query(title: str) -> str:
    return dict(EXAMPLE_QUERIES)[title]


def test_agent_plans_list_each_step_with_its_reservation(planned):
    store, plan = planned
    rows = _rows(store, _query("An agent's plans and reservations"))
    steps = next(a for a in plan.agents if a.agent_id == "auv-1").steps
    assert [r["step"] for r in rows] == list(range(len(steps)))
    assert [r["node"] for r in rows] == [s.waypoint for s in steps]
    held = {r.id for r in plan.reservations if r.agent_id == "auv-1"}
    assert {r["reservation"].rsplit("/", 1)[1] for r in rows} == held
    assert {r["status"] for r in rows} == {"held"}
    assert all(r["plan"].endswith(plan.id) and r["planner"] == "waitr" for r in rows)


def test_ingest_run_lists_its_graphs_and_counts(planned):
    store, _ = planned
    rows = _rows(store, _query("What ingest runs produced"))
    graphs = {r["graph"] for r in rows}
    # The static, temporal and state graphs and one graph per frame, each with its triples.
    kinds = {g.split("/graph/")[1].split("/")[0] for g in graphs}
    assert kinds == {"static", "temporal", "frame", "state"}
    frames = rows[0]["frames"]
    assert sum("/graph/frame/" in g for g in graphs) == frames
    assert all(r["triples"] > 0 for r in rows)
    assert sum(r["triples"] for r in rows) == rows[0]["quads"]


def test_top_waypoints_follow_the_service_ranking(planned):
    store, _ = planned
    rows = _rows(store, _query("Top waypoints"))
    dataset = resolve_dataset(store, None)
    expected = top_waypoints(store, dataset, len(rows))
    assert [(r["lat"], r["lon"]) for r in rows] == [(w["lat"], w["lon"]) for w in expected]
    assert [r["rank"] for r in rows] == list(range(1, len(rows) + 1))


def test_hazards_near_a_waypoint_come_nearest_first(planned):
    store, _ = planned
    rows = _rows(store, _query("Hazards near a waypoint"))
    km = [r["km"] for r in rows]
    assert km == sorted(km) and km[0] >= 0
    assert {r["rank"] for r in rows} == {1}
