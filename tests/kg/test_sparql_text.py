"""The lexical look at SPARQL text: forms, datasets, SERVICE, USING, trailing semicolons."""

import pyoxigraph as ox
import pytest

from app.errors import QueryError
from app.kg.sparql_text import query_shape, with_using, without_trailing_semicolon


@pytest.mark.parametrize(
    ("text", "form", "dataset", "service"),
    [
        ("SELECT * WHERE { ?s ?p ?o }", "SELECT", False, False),
        ("prefix ex: <urn:ex:> ask { ex:a ?p ?o }", "ASK", False, False),
        ("CONSTRUCT { ?s ?p ?o } FROM <urn:g> WHERE { ?s ?p ?o }", "CONSTRUCT", True, False),
        ("DESCRIBE <urn:x>", "DESCRIBE", False, False),
        ("SELECT * FROM NAMED <urn:g> { GRAPH ?g { ?s ?p ?o } }", "SELECT", True, False),
        ("SELECT * { SERVICE <urn:s> { ?s ?p ?o } }", "SELECT", False, True),
        # Keywords inside strings, IRIs, comments, variables and prefixed names do not count.
        ('SELECT * { ?s ?p "FROM SERVICE" } # FROM <urn:g>', "SELECT", False, False),
        ("SELECT ?service { ?s <urn:SERVICE> ?service . ?s ex:from ?x }", "SELECT", False, False),
        ("SELECT * { ?s ?p '''a\n{ FROM }''' }", "SELECT", False, False),
    ],
)
def test_query_shape(text, form, dataset, service):
    shape = query_shape(text)
    assert (shape.form, shape.names_dataset, shape.uses_service) == (form, dataset, service)
    assert shape.is_graph == (form in ("CONSTRUCT", "DESCRIBE"))


def test_updates_and_non_queries():
    for update in (
        "PREFIX ex: <urn:ex:> INSERT DATA { ex:a ex:b ex:c }",
        "CLEAR ALL",
        "INSERT DATA { <urn:a> <urn:b> <urn:c> }",
    ):
        with pytest.raises(QueryError, match="reads as an update"):
            query_shape(update)
    # A query form inside braces is no query form: refused here, not sent to a worker.
    for text in ("{ SELECT * { ?s ?p ?o } }", "} SELECT * { ?s ?p ?o }", "", "# nothing"):
        with pytest.raises(QueryError, match="syntax"):
            query_shape(text)


def test_trailing_semicolon_removed_outside_strings_and_comments():
    assert without_trailing_semicolon("CLEAR ALL ;  ") == "CLEAR ALL   "
    assert without_trailing_semicolon("CLEAR ALL ; # done;") == "CLEAR ALL  # done;"
    text = 'INSERT DATA { <urn:a> <urn:b> ";" }'
    assert without_trailing_semicolon(text) == text


def _run(update: str) -> set[str]:
    store = ox.Store()
    store.update(
        "INSERT DATA { GRAPH <urn:g:1> { <urn:a> <urn:p> 1 } "
        "GRAPH <urn:g:2> { <urn:b> <urn:p> 2 } }"
    )
    store.update(update)
    return {
        q.subject.value for q in store.quads_for_pattern(None, None, None, ox.NamedNode("urn:out"))
    }


def test_using_is_inserted_before_each_where():
    update = (
        "INSERT { GRAPH <urn:out> { ?s <urn:q> ?o } } WHERE { ?s <urn:p> ?o } ;\n"
        "DELETE { GRAPH <urn:none> { ?s ?p ?o } } WHERE { ?s ?p ?o }"
    )
    rewritten = with_using(update, ["urn:g:1"], [])
    assert rewritten.count("USING <urn:g:1>") == 2
    assert _run(rewritten) == {"urn:a"}
    assert _run(with_using(update, ["urn:g:1", "urn:g:2"], [])) == {"urn:a", "urn:b"}
    named = "INSERT { GRAPH <urn:out> { ?s <urn:q> ?g } } WHERE { GRAPH ?g { ?s <urn:p> ?o } }"
    assert _run(with_using(named, [], ["urn:g:2"])) == {"urn:b"}
    assert with_using(update, [], []) == update


@pytest.mark.parametrize(
    "update",
    [
        "INSERT { ?s ?p ?o } USING <urn:g:2> WHERE { ?s ?p ?o }",
        "WITH <urn:g:2> DELETE { ?s ?p ?o } WHERE { ?s ?p ?o }",
        "DELETE WHERE { ?s ?p ?o }",
    ],
)
def test_using_parameters_refused_where_the_update_sets_its_own(update):
    with pytest.raises(QueryError):
        with_using(update, ["urn:g:1"], [])
