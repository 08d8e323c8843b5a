"""The embedded store: atomic graph replacement, versions, errors."""

import pytest

from app.errors import QueryError, StoreError
from app.kg.store import EmbeddedStore

G1 = "https://w3id.org/waitr/graph/test/one"
G2 = "https://w3id.org/waitr/graph/test/two"


def _line(s: int, value: int) -> str:
    return f'<http://example.org/s{s}> <http://example.org/p> "{value}" .'


def _content(store: EmbeddedStore) -> set:
    return {str(q) for q in store._store}


@pytest.fixture(params=["memory", "disk"])
def store(request, tmp_path):
    return EmbeddedStore(str(tmp_path / "kg") if request.param == "disk" else None)


def test_replace_writes_then_replaces_whole_graphs(store):
    store.replace_graphs({G1: [_line(1, 1), _line(2, 2)], G2: [_line(3, 3)]})
    assert set(store.graphs()) >= {G1, G2}
    v1 = store.version()
    store.replace_graphs({G1: [_line(9, 9)]})
    rows = store.select(f"SELECT ?s WHERE {{ GRAPH <{G1}> {{ ?s ?p ?o }} }}")
    assert [r["s"] for r in rows] == ["http://example.org/s9"]
    assert len(store.select(f"SELECT ?s WHERE {{ GRAPH <{G2}> {{ ?s ?p ?o }} }}")) == 1
    assert store.version() > v1


def test_a_failed_write_leaves_the_store_exactly_as_it_was(store):
    store.replace_graphs({G1: [_line(1, 1)]})
    before = _content(store)
    version = store.version()
    bad = [_line(2, 2), "<http://example.org/broken> <http://example.org/p> ."]
    with pytest.raises((StoreError, QueryError)):
        store.replace_graphs({G1: bad})  # replacing an existing graph: the update path
    with pytest.raises((StoreError, QueryError)):
        store.replace_graphs({G2: bad})  # a new graph: the load path
    assert _content(store) == before
    assert store.version() == version


def test_drop_and_append_in_the_same_transaction(store):
    store.replace_graphs({G1: [_line(1, 1)], G2: [_line(2, 2)]})
    store.replace_graphs({}, drop=[G2], append={G1: [_line(3, 3)]})
    assert G2 not in store.graphs()
    assert len(store.select(f"SELECT ?s WHERE {{ GRAPH <{G1}> {{ ?s ?p ?o }} }}")) == 2


def test_writes_that_cannot_change_planning_keep_the_version(store):
    store.replace_graphs({G1: [_line(1, 1)]})
    version = store.version()
    store.replace_graphs({G2: [_line(2, 2)]}, bump_version=False)
    assert store.version() == version


def test_select_returns_python_values_and_the_union_is_the_default_graph(store):
    xsd = "http://www.w3.org/2001/XMLSchema#"
    a = "<http://example.org/a>"
    lines = [
        f'{a} <http://example.org/n> "3"^^<{xsd}integer> .',
        f'{a} <http://example.org/x> "2.5"^^<{xsd}double> .',
        f'{a} <http://example.org/b> "true"^^<{xsd}boolean> .',
    ]
    store.replace_graphs({G1: lines})
    rows = store.select(
        "SELECT ?n ?x ?b WHERE { ?a <http://example.org/n> ?n ; <http://example.org/x> ?x ; "
        "<http://example.org/b> ?b }"
    )
    assert rows == [{"n": 3, "x": 2.5, "b": True}]


def test_syntax_errors_are_query_errors(store):
    with pytest.raises(QueryError):
        store.query("SELECT WHERE {")
