"""The analyst engine on both kinds of embedded store: worker processes over snapshots."""

import pytest

from app.errors import QueryError, TooManyRowsError
from app.kg.analyst import LocalAnalyst, QueryJob
from app.kg.store import EmbeddedStore

INSERT = (
    "INSERT DATA { GRAPH <urn:g> { "
    + " ".join(f"<urn:s:{i}> <urn:p> {i} ." for i in range(50))
    + " } }"
)


@pytest.fixture(params=["memory", "disk"])
def analyst(request, tmp_path):
    store = EmbeddedStore(None if request.param == "memory" else str(tmp_path / "kg"))
    store.update(INSERT)
    engine = LocalAnalyst(store, workers=1, folder=str(tmp_path / "analyst"))
    yield store, engine
    engine.close()


def test_queries_see_every_write(analyst):
    store, engine = analyst
    count = QueryJob("SELECT (COUNT(*) AS ?n) WHERE { ?s <urn:p> ?o }", "tsv")
    assert engine.run(count).body.split() == [b"?n", b"50"]
    store.update("INSERT DATA { <urn:s:new> <urn:p> 1 }")
    assert engine.run(count).body.split() == [b"?n", b"51"]


def test_formats_limits_and_errors(analyst):
    _, engine = analyst
    rows = engine.run(QueryJob("SELECT ?s WHERE { ?s <urn:p> ?o }", "csv", max_rows=50))
    assert rows.rows == 50 and rows.body.count(b"\r\n") == 51
    with pytest.raises(TooManyRowsError):
        engine.run(QueryJob("SELECT ?s WHERE { ?s <urn:p> ?o }", "json", max_rows=49))
    graph = engine.run(QueryJob("CONSTRUCT WHERE { ?s <urn:p> ?o }", "ntriples", form="CONSTRUCT"))
    assert graph.rows == 50 and graph.body.count(b"\n") == 50
    with pytest.raises(QueryError):
        engine.run(QueryJob("SELECT ?s WHERE {", "json"))
