"""The store contract on both stores, and RemoteStore's own behaviour over `oxigraph serve`."""

import threading

import httpx
import pyoxigraph as ox
import pytest

from app.errors import (
    InvalidRequestError,
    NotFoundError,
    QueryError,
    QueryTimeoutError,
    StoreError,
)
from app.ingest.jobs import run_ingest
from app.kg.ontology import ensure_tbox
from app.kg.open_store import open_store
from app.kg.pathlets import fetch_pathlet, list_datasets, list_frames
from app.kg.remote import RemoteStore
from app.kg.results import is_graph_result, serialize
from app.kg.store import EmbeddedStore
from tests.harness import OxigraphServer, free_port

pytestmark = pytest.mark.process

G1 = "https://w3id.org/waitr/graph/test/one"
G2 = "https://w3id.org/waitr/graph/test/two"
XSD = "http://www.w3.org/2001/XMLSchema#"
EX = "http://example.org/"
WHOLE = (-90.0, -180.0, 90.0, 180.0)


def _line(s: int, value: int, p: str = "p") -> str:
    return f'<{EX}s{s}> <{EX}{p}> "{value}"^^<{XSD}integer> .'


def _rows(results) -> set[tuple]:
    """Solutions as a set of tuples of N-Triples terms, in variable order."""
    names = [v.value for v in results.variables]
    return {tuple(str(s[n]) if s[n] is not None else None for n in names) for s in results}


@pytest.fixture
def remote(remote_url):
    store = RemoteStore(remote_url)
    yield store
    store.close()


@pytest.fixture(params=["embedded", "remote"])
def store(request, remote_url):
    """Each contract test on both stores."""
    made = EmbeddedStore(None) if request.param == "embedded" else RemoteStore(remote_url)
    yield made
    made.close()


@pytest.fixture
def both(remote):
    """An embedded and a remote store holding the same graphs."""
    embedded = EmbeddedStore(None)
    graphs = {
        G1: [_line(1, 1), _line(2, 2), f'<{EX}s1> <{EX}label> "one"@en .'],
        G2: [_line(3, 3), f"<{EX}s3> <{EX}knows> <{EX}s1> .", f"<{EX}s4> <{EX}knows> _:b1 ."],
    }
    for s in (embedded, remote):
        s.replace_graphs(graphs)
    return embedded, remote


# Reading: the same Python types and the same answers as pyoxigraph


def test_select_ask_and_construct_give_pyoxigraph_types_and_the_same_answers(both):
    embedded, remote = both
    select = (
        f'SELECT ?s ?o WHERE {{ ?s ?p ?o FILTER(isLiteral(?o) && STRSTARTS(STR(?s), "{EX}")) }}'
    )
    answers = [s.query(select) for s in both]
    assert all(isinstance(a, ox.QuerySolutions) for a in answers)
    assert [v.value for v in answers[1].variables] == ["s", "o"]
    assert _rows(answers[0]) == _rows(answers[1])

    for s in both:
        yes = s.query(f"ASK {{ <{EX}s1> ?p ?o }}")
        assert isinstance(yes, ox.QueryBoolean) and bool(yes) and not is_graph_result(yes)
        assert serialize(yes, "json")[0] == b'{"head":{},"boolean":true}'

    construct = f"CONSTRUCT {{ ?s <{EX}q> ?o }} WHERE {{ ?s <{EX}p> ?o }}"
    remote_triples = remote.query(construct)
    assert is_graph_result(remote_triples)
    triples = list(remote_triples)
    assert triples and all(isinstance(t, ox.Triple) for t in triples)
    assert {str(t) for t in triples} == {str(t) for t in embedded.query(construct)}
    for fmt in ("turtle", "ntriples", "xml", "jsonld"):
        body, media = serialize(remote.query(construct), fmt)
        expected = serialize(embedded.query(construct), fmt)[1]
        assert media == expected
        parsed = ox.parse(body, ox.RdfFormat.from_media_type(media), base_iri=EX)
        assert len(list(parsed)) == len(triples)
    assert serialize(remote.query(select), "csv")[1] == "text/csv"


def test_blank_nodes_and_language_tags_come_back_intact(both):
    for s in both:
        rows = s.select(
            f"SELECT ?o ?label WHERE {{ <{EX}s4> <{EX}knows> ?o . "
            f"OPTIONAL {{ <{EX}s1> <{EX}label> ?label }} }}"
        )
        assert rows[0]["label"] == "one"
    remote_o = next(iter(both[1].query(f"SELECT ?o WHERE {{ <{EX}s4> ?p ?o }}")))["o"]
    assert isinstance(remote_o, ox.BlankNode)


def test_the_union_is_the_default_graph_unless_graphs_are_named(both):
    count = "SELECT (COUNT(*) AS ?n) WHERE { ?s ?p ?o }"
    for s in both:
        assert s.select(count)[0]["n"] == 7  # six lines and the version
        assert s.select(count, union_default=False)[0]["n"] == 0
        assert s.select(count, union_default=False, default_graph=ox.NamedNode(G1))[0]["n"] == 3
        both_graphs = [ox.NamedNode(G1), ox.NamedNode(G2)]
        assert s.select(count, union_default=False, default_graph=both_graphs)[0]["n"] == 6
        named = "SELECT DISTINCT ?g WHERE { GRAPH ?g { ?s ?p ?o } }"
        rows = s.select(named, union_default=False, named_graphs=[ox.NamedNode(G2)])
        assert rows == [{"g": G2}]
    # As pyoxigraph: the union or a default graph, not both.
    with pytest.raises(ValueError):
        both[1].query(count, default_graph=ox.NamedNode(G1))


def test_select_gives_python_values(store):
    a = f"<{EX}a>"
    store.replace_graphs(
        {
            G1: [
                f'{a} <{EX}n> "3"^^<{XSD}integer> .',
                f'{a} <{EX}x> "2.5"^^<{XSD}double> .',
                f'{a} <{EX}b> "true"^^<{XSD}boolean> .',
            ]
        }
    )
    rows = store.select(
        f"SELECT ?n ?x ?b ?none WHERE {{ ?a <{EX}n> ?n ; <{EX}x> ?x ; "
        f"<{EX}b> ?b OPTIONAL {{ ?a <{EX}nothing> ?none }} }}"
    )
    assert rows == [{"n": 3, "x": 2.5, "b": True}]


def test_select_lexical_reads_tsv_like_the_embedded_store(both):
    query = (
        f"SELECT ?s ?v ?label WHERE {{ ?s <{EX}p> ?v "
        f"OPTIONAL {{ ?s <{EX}label> ?label }} }} ORDER BY ?v"
    )
    embedded, remote = (list(s.select_lexical(query)) for s in both)
    assert (
        remote
        == embedded
        == [
            [f"{EX}s1", "1", "one"],
            [f"{EX}s2", "2", None],
            [f"{EX}s3", "3", None],
        ]
    )
    assert list(both[1].select_lexical("SELECT ?s WHERE { ?s <http://nothing> ?o }")) == []


def test_graphs_len_and_the_ontology(store):
    assert store.graphs() == [] and len(store) == 0
    store.replace_graphs({G1: [_line(1, 1)], G2: [_line(2, 2)]})
    assert store.graphs() == sorted([G1, G2, store.meta_graph])
    assert len(store) == 3
    ensure_tbox(store)
    assert "https://w3id.org/waitr/graph/tbox" in store.graphs()
    assert len(store) > 100


# Writing: atomic replacement and the version


def test_replace_drop_append_and_versions(store):
    store.replace_graphs({G1: [_line(1, 1), _line(2, 2)], G2: [_line(3, 3)]})
    v1 = store.version()
    assert v1 > 0
    store.replace_graphs({G1: [_line(9, 9)]})
    rows = store.select(f"SELECT ?s WHERE {{ GRAPH <{G1}> {{ ?s ?p ?o }} }}")
    assert [r["s"] for r in rows] == [f"{EX}s9"]
    v2 = store.version()
    assert v2 > v1
    store.replace_graphs({}, drop=[G2], append={G1: [_line(4, 4)]})
    assert G2 not in store.graphs()
    assert len(store.select(f"SELECT ?s WHERE {{ GRAPH <{G1}> {{ ?s ?p ?o }} }}")) == 2
    v3 = store.version()
    assert v3 > v2
    assert store.replace_graphs({G2: [_line(5, 5)]}, bump_version=False) == 1
    assert store.version() == v3
    store.update(f"INSERT DATA {{ GRAPH <{G2}> {{ {_line(6, 6)} }} }} ;")
    assert store.version() > v3


def test_a_failed_write_leaves_the_store_as_it_was(store):
    store.replace_graphs({G1: [_line(1, 1)]})
    before = len(store), store.version(), store.graphs()
    bad = [_line(2, 2), f"<{EX}broken> <{EX}p> ."]
    with pytest.raises((StoreError, QueryError)):
        store.replace_graphs({G1: bad})
    with pytest.raises((StoreError, QueryError)):
        store.replace_graphs({G2: bad})
    assert (len(store), store.version(), store.graphs()) == before


def test_a_reader_polling_during_replacements_never_sees_a_mix(remote):
    """Two graphs rewritten together, 2,000 triples each: a reader sees one generation only."""
    size = 2000

    def generation(k: int) -> dict[str, list[str]]:
        return {g: [_line(i, k, p=f"p{j}") for i in range(size)] for j, g in enumerate((G1, G2))}

    remote.replace_graphs(generation(0))
    seen, problems, done = set(), [], threading.Event()
    query = (
        f"SELECT ?v (COUNT(*) AS ?n) WHERE {{ {{ GRAPH <{G1}> {{ ?s ?p ?v }} }} UNION "
        f"{{ GRAPH <{G2}> {{ ?s ?p ?v }} }} }} GROUP BY ?v"
    )

    def read() -> None:
        reader = RemoteStore(remote.query_url.removesuffix("/query"))
        while not done.is_set():
            rows = reader.select(query)
            seen.update(r["v"] for r in rows)
            if len(rows) != 1 or rows[0]["n"] != 2 * size:
                problems.append(rows)
        reader.close()

    thread = threading.Thread(target=read)
    thread.start()
    try:
        for k in range(1, 16):
            remote.replace_graphs(generation(k))
    finally:
        done.set()
        thread.join()
    assert problems == []
    assert len(seen) > 1  # the reader did run during the writes


def test_versions_are_shared_by_every_client_of_the_server(remote):
    other = RemoteStore(remote.query_url.removesuffix("/query"))
    remote.replace_graphs({G1: [_line(1, 1)]})
    assert other.version() == remote.version() > 0
    other.update(f"INSERT DATA {{ GRAPH <{G1}> {{ {_line(2, 2)} }} }}")
    assert remote.version() == other.version()
    # The meta graph holds the version as owl:versionInfo, the highest one counting.
    rows = remote.select(
        f"SELECT ?v WHERE {{ GRAPH <{remote.meta_graph}> "
        "{ ?s <http://www.w3.org/2002/07/owl#versionInfo> ?v } }",
        union_default=False,
    )
    assert max(r["v"] for r in rows) == remote.version()
    other.close()


def test_a_large_write_streams_in_one_transaction(remote):
    lines = [_line(i, i) for i in range(150_000)]
    assert remote.replace_graphs({G1: lines}) == 150_000
    assert remote.select(f"SELECT (COUNT(*) AS ?n) WHERE {{ GRAPH <{G1}> {{ ?s ?p ?o }} }}") == [
        {"n": 150_000}
    ]


# Errors


def test_syntax_errors_are_query_errors_with_the_servers_message(store):
    with pytest.raises(QueryError) as query:
        store.query("SELECT WHERE {")
    with pytest.raises(QueryError):
        store.update("INSERT DATA {")
    if isinstance(store, RemoteStore):
        assert "1:15" in query.value.message  # the server's own position


def test_an_unreachable_server_is_a_store_error_naming_its_url():
    url = f"http://127.0.0.1:{free_port()}"
    store = RemoteStore(url)
    for call in (store.version, store.graphs, lambda: store.update("CLEAR DEFAULT")):
        with pytest.raises(StoreError) as caught:
            call()
        assert url in caught.value.message
    with pytest.raises(StoreError), store.stream_query("ASK {}", "application/sparql-results+json"):
        pass


def test_a_wrong_endpoint_is_a_store_error(remote_url):
    store = RemoteStore(remote_url, query_url=remote_url + "/nothing")
    with pytest.raises(StoreError) as caught:
        store.version()
    assert "404" in caught.value.message and not isinstance(caught.value, QueryError)


@pytest.fixture(scope="module")
def slow_server():
    """A server that stops queries after 1 s, holding 2,000 triples to join with themselves."""
    with OxigraphServer(timeout_s=1) as server:
        store = RemoteStore(server.url)
        store.replace_graphs({G1: [_line(i, i) for i in range(2000)]})
        store.close()
        yield server


HEAVY = "SELECT (COUNT(*) AS ?n) WHERE { ?a ?p ?b . ?c ?q ?d . ?e ?r ?f }"


@pytest.mark.slow
def test_a_query_past_the_servers_time_limit_is_a_timeout(slow_server):
    store = RemoteStore(slow_server.url)
    with pytest.raises(QueryTimeoutError):
        store.query(HEAVY)
    with pytest.raises(QueryTimeoutError):
        list(store.select_lexical(HEAVY))
    with (
        pytest.raises(QueryTimeoutError),
        store.stream_query(HEAVY, "application/sparql-results+json"),
    ):
        pytest.fail("no byte of a stopped query may reach the caller")
    store.close()


def test_stream_query_stops_at_its_own_deadline(slow_server):
    store = RemoteStore(slow_server.url)
    with (
        pytest.raises(QueryTimeoutError) as caught,
        store.stream_query(HEAVY, "application/sparql-results+json", timeout_s=0.3),
    ):
        pytest.fail("no byte of a stopped query may reach the caller")
    assert "0.3 s" in caught.value.message
    store.close()


# stream_query: the passthrough for the SPARQL endpoint


def test_stream_query_passes_the_servers_answer_through(both):
    _, remote = both
    query = "SELECT ?s WHERE { ?s ?p ?o } ORDER BY ?s"
    with remote.stream_query(query, "text/csv") as (content_type, chunks):
        body = b"".join(chunks)
    assert content_type.startswith("text/csv")
    assert body.splitlines()[0] == b"s" and len(body.splitlines()) == 8
    accept = "application/sparql-results+json, text/turtle"
    with remote.stream_query("CONSTRUCT WHERE { ?s ?p ?o }", accept) as (content_type, chunks):
        turtle = b"".join(chunks)
    assert content_type == "text/turtle"
    assert len(list(ox.parse(turtle, ox.RdfFormat.TURTLE))) == 7
    with remote.stream_query(
        "SELECT ?s WHERE { ?s ?p ?o }", "text/tab-separated-values", default_graphs=[G1]
    ) as (_, chunks):
        assert len(b"".join(chunks).splitlines()) == 1 + 3
    with remote.stream_query(
        "SELECT ?s WHERE { ?s ?p ?o }", "text/tab-separated-values", union_default=False
    ) as (_, chunks):
        assert b"".join(chunks) == b"?s\n"


def test_stream_query_streams_a_large_answer_whole(remote):
    remote.replace_graphs({G1: [_line(i, i) for i in range(20_000)]})
    query = "SELECT ?s ?o WHERE { ?s ?p ?o }"
    with remote.stream_query(query, "application/sparql-results+json") as (_, chunks):
        pieces = list(chunks)
    assert len(pieces) > 2
    solutions = ox.parse_query_results(b"".join(pieces), ox.QueryResultsFormat.JSON)
    assert len(list(solutions)) == 20_001


def test_stream_query_raises_refusals_before_the_first_byte(remote):
    with pytest.raises(QueryError), remote.stream_query("SELECT WHERE {", "text/csv"):
        pytest.fail("unreachable")
    # A result type that does not fit the query form: the server's 406.
    with (
        pytest.raises(QueryError) as caught,
        remote.stream_query("CONSTRUCT WHERE { ?s ?p ?o }", "text/csv"),
    ):
        pytest.fail("unreachable")
    assert "accept" in caught.value.message.lower()


# The Graph Store Protocol helpers


def test_put_post_dump_and_delete_a_graph(store):
    g = "https://w3id.org/waitr/graph/test/gsp"
    turtle = b"@prefix e: <http://example.org/> . e:a e:b <relative> , 1 ."
    assert not store.graph_exists(g)
    with pytest.raises(NotFoundError):
        store.dump_graph(g, ox.RdfFormat.N_TRIPLES)
    v0 = store.version()
    assert store.put_graph(g, turtle, ox.RdfFormat.TURTLE) is True
    assert store.graph_exists(g)
    v1 = store.version()
    assert v1 > v0
    dumped = store.dump_graph(g, ox.RdfFormat.N_TRIPLES).decode()
    # Relative IRIs resolve against the graph's IRI.
    assert "<https://w3id.org/waitr/graph/test/relative>" in dumped
    assert len(dumped.splitlines()) == 2
    assert (
        store.post_graph(g, f"<{EX}c> <{EX}d> <{EX}e> .".encode(), ox.RdfFormat.N_TRIPLES) is False
    )
    assert store.version() > v1
    for fmt in (ox.RdfFormat.TURTLE, ox.RdfFormat.RDF_XML, ox.RdfFormat.JSON_LD):
        assert len(list(ox.parse(store.dump_graph(g, fmt), fmt))) == 3
    assert (
        store.put_graph(g, f"<{EX}x> <{EX}y> <{EX}z> .".encode(), ox.RdfFormat.N_TRIPLES) is False
    )
    assert store.dump_graph(g, ox.RdfFormat.N_TRIPLES).decode().count("\n") == 1
    v2 = store.version()
    assert store.delete_graph(g) is True
    assert not store.graph_exists(g) and g not in store.graphs()
    assert store.version() > v2
    assert store.delete_graph(g) is False


def test_an_empty_document_still_creates_the_graph(store):
    g = "https://w3id.org/waitr/graph/test/empty"
    assert store.put_graph(g, b"", ox.RdfFormat.TURTLE) is True
    assert store.graph_exists(g)
    assert store.dump_graph(g, ox.RdfFormat.N_TRIPLES) == b""
    assert store.post_graph(g + "2", b"", ox.RdfFormat.N_TRIPLES) is True


def test_the_default_graph(store):
    assert store.graph_exists(None)
    triple = f"<{EX}d> <{EX}p> <{EX}o> ."
    assert store.put_graph(None, triple.encode(), ox.RdfFormat.N_TRIPLES) is False
    assert (
        store.post_graph(None, triple.replace("/o>", "/o2>").encode(), ox.RdfFormat.N_TRIPLES)
        is False
    )
    assert (
        len(list(ox.parse(store.dump_graph(None, ox.RdfFormat.TURTLE), ox.RdfFormat.TURTLE))) == 2
    )
    assert store.delete_graph(None) is True
    assert store.dump_graph(None, ox.RdfFormat.N_TRIPLES) == b""
    assert store.graph_exists(None)


def test_bad_rdf_writes_nothing(store):
    g = "https://w3id.org/waitr/graph/test/bad"
    store.put_graph(g, f"<{EX}a> <{EX}b> <{EX}c> .".encode(), ox.RdfFormat.N_TRIPLES)
    before = store.dump_graph(g, ox.RdfFormat.N_TRIPLES), store.version()
    broken = f"<{EX}a> <{EX}b> <{EX}new> .\n<{EX}a> <{EX}b> .".encode()
    for write in (store.put_graph, store.post_graph):
        with pytest.raises(InvalidRequestError) as caught:
            write(g, broken, ox.RdfFormat.N_TRIPLES)
        assert "line 2" in caught.value.message  # the parser's own message
    with pytest.raises(InvalidRequestError):
        store.put_graph(
            g, b"GRAPH <http://g> { <http://a> <http://b> <http://c> }", ox.RdfFormat.TRIG
        )
    with pytest.raises(InvalidRequestError):
        store.put_graph("not an IRI", b"", ox.RdfFormat.TURTLE)
    assert (store.dump_graph(g, ox.RdfFormat.N_TRIPLES), store.version()) == before
    assert not store.graph_exists(g + "-other")


# Opening, and a real ingest through the server


def test_open_store_opens_a_remote_store_with_its_endpoints(remote_url):
    default = open_store(remote_url + "/", base_iri="https://example.org/kg/")
    assert isinstance(default, RemoteStore)
    assert (default.query_url, default.update_url, default.gsp_url) == (
        remote_url + "/query",
        remote_url + "/update",
        remote_url + "/store",
    )
    assert default.meta_graph == "https://example.org/kg/graph/meta"
    # Explicit endpoints win, and they are the ones used.
    proxy = open_store(
        "http://127.0.0.1:9/unused",
        base_iri="https://example.org/kg/",
        query_url=remote_url + "/query",
        update_url=remote_url + "/update",
        gsp_url=remote_url + "/store",
    )
    proxy.put_graph(G1, f"<{EX}a> <{EX}b> <{EX}c> .".encode(), ox.RdfFormat.N_TRIPLES)
    assert default.graph_exists(G1) and proxy.version() == default.version() > 0
    with pytest.raises(InvalidRequestError):
        open_store("ftp://example.org/")


@pytest.mark.slow
def test_an_ingest_through_the_server_gives_the_same_graph_and_pathlets(remote, small_synth):
    embedded = EmbeddedStore(None)
    for s in (embedded, remote):
        run_ingest(s, str(small_synth), dataset="small")
    assert remote.graphs() == embedded.graphs()
    count = "SELECT ?g (COUNT(*) AS ?n) WHERE { GRAPH ?g { ?s ?p ?o } } GROUP BY ?g"
    assert sorted(map(tuple, (r.values() for r in remote.select(count)))) == sorted(
        map(tuple, (r.values() for r in embedded.select(count)))
    )
    assert list_datasets(remote) == list_datasets(embedded)
    window = list_frames(remote, "small")[:3]
    assert window == list_frames(embedded, "small")[:3]
    here, there = (fetch_pathlet(s, "small", window, WHOLE, 55.6) for s in (embedded, remote))
    assert there.nodes == here.nodes and there.hazards == here.hazards
    assert {g: sorted(e) for g, e in there.edges.items()} == {
        g: sorted(e) for g, e in here.edges.items()
    }
    assert {g: sorted(e) for g, e in there.events.items()} == {
        g: sorted(e) for g, e in here.events.items()
    }


def test_the_servers_own_graph_store_sees_what_the_store_wrote(remote):
    remote.put_graph(G1, f"<{EX}a> <{EX}b> <{EX}c> .".encode(), ox.RdfFormat.N_TRIPLES)
    answer = httpx.get(remote.gsp_url, params={"graph": G1}, headers={"accept": "text/turtle"})
    assert answer.status_code == 200 and f"<{EX}c>" in answer.text
