"""Every graph the ingest and the planner write conforms to ontology/shapes.ttl."""

import hashlib
import json

import pyoxigraph as ox
import pytest
from rdflib import Graph

from app.db import make_engine, session_factory, upgrade
from app.ingest.jobs import run_ingest
from app.kg.shacl import validate
from app.kg.store import EmbeddedStore
from app.planning.models import PlanRequest
from app.planning.service import PlanningService
from tests.conftest import REAL_SERIES, REAL_SMALL, make_settings


def graph_of(store: EmbeddedStore, name: str) -> Graph:
    """One named graph of the store as an rdflib Graph."""
    triples = store.query(f"CONSTRUCT {{ ?s ?p ?o }} WHERE {{ GRAPH <{name}> {{ ?s ?p ?o }} }}")
    return Graph().parse(data=triples.serialize(format=ox.RdfFormat.N_TRIPLES), format="nt")


def check_graphs(store: EmbeddedStore, names: list[str]) -> None:
    for name in names:
        conforms, report = validate(graph_of(store, name))
        assert conforms, f"{name}:\n{report[:3000]}"


@pytest.fixture(scope="module")
def store(small_synth, hycom_dir):
    store = EmbeddedStore(None)
    run_ingest(store, str(small_synth), dataset="synth")
    run_ingest(store, str(REAL_SERIES), dataset="series")
    run_ingest(store, str(REAL_SMALL), dataset="single")
    return store


@pytest.mark.slow
def test_static_temporal_and_prov_graphs_conform(store):
    names = [g for g in store.graphs() if "/graph/static/" in g or "/graph/temporal/" in g]
    assert len(names) == 5  # a single time step has no temporal edges, so no temporal graph
    check_graphs(store, names + ["https://w3id.org/waitr/graph/prov"])


@pytest.mark.slow
def test_frame_graphs_conform(store):
    frames = sorted(g for g in store.graphs() if "/graph/frame/" in g)
    synth = [g for g in frames if "/frame/synth/" in g]
    series = [g for g in frames if "/frame/series/" in g]
    single = [g for g in frames if "/frame/single/" in g]
    assert (len(synth), len(series), len(single)) == (6, 44, 1)
    # Every synthetic frame, and a spread of the real ones (first, middle, last).
    check_graphs(store, synth + single + [series[0], series[21], series[-1]])


def test_plan_graphs_conform(tmp_path, small_synth):
    settings = make_settings(tmp_path, store_url="memory:")
    store = EmbeddedStore(None)
    run_ingest(store, str(small_synth), dataset="synth")
    upgrade(settings.database_url)
    service = PlanningService(
        store=store, sessions=session_factory(make_engine(settings.database_url)), settings=settings
    )
    agents = service.default_agents(2)
    agents[0]["id"] = "odd.id~1_-"
    plan = service.create_plan(PlanRequest.model_validate({"agents": agents, "horizon": 3}))
    name = f"https://w3id.org/waitr/graph/plan/{plan.id}"
    check_graphs(store, [name])
    service.delete_plan(plan.id)
    check_graphs(store, [name])
    released = store.select(
        "PREFIX waitr: <https://w3id.org/waitr/ont#> SELECT DISTINCT ?status WHERE "
        f"{{ GRAPH <{name}> {{ ?r a waitr:Reservation ; waitr:status ?status }} }}"
    )
    assert released == [{"status": "released"}]


def test_prov_names_each_source_file_by_its_size_and_sha256(store):
    rows = store.select(
        "PREFIX prov: <http://www.w3.org/ns/prov#> PREFIX w: <https://w3id.org/waitr/ont#> "
        "SELECT ?path ?size ?sha ?params WHERE { ?run a w:IngestRun ; w:ingestParameters ?params ;"
        " prov:used/prov:hadMember ?file . ?file w:sourceFile ?path ; "
        "<http://www.w3.org/ns/dcat#byteSize> ?size ; w:sha256 ?sha }"
    )
    by_path = {str(r["path"]): r for r in rows}
    row = by_path[str(REAL_SERIES)]
    assert int(row["size"]) == REAL_SERIES.stat().st_size
    assert str(row["sha"]) == hashlib.sha256(REAL_SERIES.read_bytes()).hexdigest()
    assert json.loads(str(row["params"]))["event_percentile"] == 95.0
