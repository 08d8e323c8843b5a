"""Updates with patterns are rehearsed on a copy of the store, which is stopped at the deadline."""

import time

import pytest

from app.errors import QueryError, QueryTimeoutError
from app.kg.namespace import graph_iri
from app.kg.store import ONTOLOGY_DIR, EmbeddedStore
from tests.api.test_update_deadline import HEAVY


@pytest.fixture(params=["disk", "memory"])
def store(request, tmp_path):
    store = EmbeddedStore(str(tmp_path / "kg") if request.param == "disk" else None)
    store.load_turtle(ONTOLOGY_DIR / "waitr.ttl", graph_iri("tbox"))
    return store


def test_an_update_past_its_deadline_changes_nothing_and_frees_the_lock(store, tmp_path):
    before, version = len(store), store.version()
    started = time.monotonic()
    with pytest.raises(QueryTimeoutError, match="1 s deadline"):
        store.update(HEAVY, timeout_s=1)
    assert time.monotonic() - started < 4
    assert len(store) == before and store.version() == version
    assert not store._write_lock.locked()
    # The copy is removed with the worker.
    assert sorted(p.name for p in tmp_path.iterdir()) == (["kg"] if store.path else [])


def test_an_update_that_ends_in_time_is_applied_once(store):
    classes = store.select(
        "SELECT (COUNT(*) AS ?n) WHERE { GRAPH ?g { ?c a <http://www.w3.org/2002/07/owl#Class> } }"
    )[0]["n"]
    store.update(
        "INSERT { GRAPH <urn:classes> { ?c <urn:seen> true } } "
        "WHERE { GRAPH ?g { ?c a <http://www.w3.org/2002/07/owl#Class> } }",
        timeout_s=30,
    )
    counted = store.select("SELECT (COUNT(*) AS ?n) WHERE { GRAPH <urn:classes> { ?s ?p ?o } }")
    assert counted[0]["n"] == classes > 0


def test_a_bad_update_with_patterns_is_a_query_error(store):
    before = len(store)
    with pytest.raises(QueryError, match="syntax error"):
        store.update("DELETE { ?s ?p ?o } WHERE { ?s ?p ", timeout_s=30)
    assert len(store) == before
