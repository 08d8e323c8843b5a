"""The /sparql endpoint through a live server: the SPARQL 1.1 Protocol, formats, limits."""

import json
import os
import shutil
import threading
import time

import httpx
import pyoxigraph as ox
import pytest

from tests.conftest import make_settings
from tests.harness import STORE_KINDS, running

WAITR = "https://w3id.org/waitr/ont#"
COUNT_FRAMES = f"PREFIX waitr: <{WAITR}> SELECT (COUNT(?f) AS ?n) WHERE {{ ?f a waitr:TimeFrame }}"
# Every triple against every triple against every triple: far more work than any deadline.
ENDLESS = "SELECT (COUNT(*) AS ?n) WHERE { ?a ?b ?c . ?d ?e ?f . ?g ?h ?i }"
SD = "http://www.w3.org/ns/sparql-service-description#"


def _count(response) -> int:
    assert response.status_code == 200, response.text
    return int(response.json()["results"]["bindings"][0]["n"]["value"])


def _error(response, status: int, code: str) -> str:
    assert response.status_code == status, response.text
    body = response.json()["error"]
    assert body["code"] == code and body["message"]
    return body["message"]


@pytest.fixture(scope="module", params=STORE_KINDS)
def server(request, tmp_path_factory, ingested_kg):
    """One live server over a copy of the ingested store for the read-mostly tests."""
    folder = tmp_path_factory.mktemp("sparql")
    shutil.copytree(ingested_kg, folder / "kg")
    with running(make_settings(folder, sparql_max_rows=5000), request.param) as live_server:
        yield live_server


@pytest.fixture
def url(server) -> str:
    return server.url + "/sparql"


def _frame_graphs(url: str) -> list[str]:
    rows = httpx.get(url, params={"query": f"SELECT ?g WHERE {{ ?f <{WAITR}frameGraph> ?g }}"})
    return sorted(b["g"]["value"] for b in rows.json()["results"]["bindings"])


# --- queries -----------------------------------------------------------------------------------


def test_query_by_get_post_form_and_post_direct(url):
    by_get = httpx.get(url, params={"query": COUNT_FRAMES})
    assert by_get.headers["content-type"].startswith("application/sparql-results+json")
    assert by_get.headers["vary"] == "Accept"
    assert _count(by_get) == 6
    assert _count(httpx.post(url, data={"query": COUNT_FRAMES})) == 6
    direct = httpx.post(
        url, content=COUNT_FRAMES, headers={"content-type": "application/sparql-query"}
    )
    assert _count(direct) == 6


@pytest.mark.parametrize(
    ("accept", "media"),
    [
        ("application/sparql-results+json", "application/sparql-results+json"),
        ("application/json", "application/sparql-results+json"),
        ("application/sparql-results+xml", "application/sparql-results+xml"),
        ("text/csv", "text/csv"),
        ("text/tab-separated-values", "text/tab-separated-values"),
        ("text/csv;q=0.5, application/sparql-results+xml", "application/sparql-results+xml"),
        ("application/sparql-results+xml;q=0.2, text/csv;q=0.9", "text/csv"),
        ("image/png, */*;q=0.1", "application/sparql-results+json"),
        ("", "application/sparql-results+json"),
    ],
)
def test_select_formats_by_accept(url, accept, media):
    r = httpx.get(url, params={"query": COUNT_FRAMES}, headers={"accept": accept})
    assert r.status_code == 200 and r.headers["content-type"].startswith(media)
    parsed_format = {
        "application/sparql-results+json": ox.QueryResultsFormat.JSON,
        "application/sparql-results+xml": ox.QueryResultsFormat.XML,
        "text/tab-separated-values": ox.QueryResultsFormat.TSV,
    }.get(media)
    if parsed_format is None:
        assert r.text.splitlines() == ["n", "6"]
    else:
        rows = list(ox.parse_query_results(r.content, format=parsed_format))
        assert int(rows[0]["n"].value) == 6


def test_format_parameter_wins_over_accept(url):
    r = httpx.get(
        url, params={"query": COUNT_FRAMES, "format": "tsv"}, headers={"accept": "text/csv"}
    )
    assert r.headers["content-type"].startswith("text/tab-separated-values")
    r = httpx.get(url, params={"query": COUNT_FRAMES, "format": "application/sparql-results+xml"})
    assert r.headers["content-type"].startswith("application/sparql-results+xml")
    _error(httpx.get(url, params={"query": COUNT_FRAMES, "format": "png"}), 400, "query_error")


def test_ask(url):
    r = httpx.get(url, params={"query": f"ASK {{ ?f a <{WAITR}TimeFrame> }}"})
    assert r.json() == {"head": {}, "boolean": True}
    r = httpx.get(
        url, params={"query": "ASK { <urn:x> <urn:y> <urn:z> }"}, headers={"accept": "text/xml"}
    )
    assert "<boolean>false</boolean>" in r.text


@pytest.mark.parametrize(
    ("accept", "rdf_format"),
    [
        ("text/turtle", ox.RdfFormat.TURTLE),
        ("application/n-triples", ox.RdfFormat.N_TRIPLES),
        ("application/rdf+xml", ox.RdfFormat.RDF_XML),
        ("application/ld+json", ox.RdfFormat.JSON_LD),
    ],
)
def test_construct_in_every_rdf_format(url, accept, rdf_format):
    query = f"CONSTRUCT {{ ?f a <{WAITR}TimeFrame> }} WHERE {{ ?f a <{WAITR}TimeFrame> }}"
    r = httpx.get(url, params={"query": query}, headers={"accept": accept})
    assert r.status_code == 200 and r.headers["content-type"].startswith(accept)
    triples = list(ox.parse(r.content, format=rdf_format))
    assert len(triples) == 6
    assert {t.object.value for t in triples} == {WAITR + "TimeFrame"}


def test_no_acceptable_format_is_406(url):
    r = httpx.get(url, params={"query": COUNT_FRAMES}, headers={"accept": "image/png"})
    assert "image/png" in _error(r, 406, "not_acceptable")
    construct = "CONSTRUCT { ?s ?p ?o } WHERE { ?s ?p ?o } LIMIT 1"
    r = httpx.get(url, params={"query": construct}, headers={"accept": "text/csv"})
    _error(r, 406, "not_acceptable")


def test_default_graph_is_the_union_unless_a_dataset_is_named(url):
    graph = _frame_graphs(url)[0]
    count = "SELECT (COUNT(*) AS ?n) {FROM} WHERE {{ ?s ?p ?o }}"
    union = _count(httpx.get(url, params={"query": count.format(FROM="")}))
    one = _count(httpx.get(url, params={"query": count.format(FROM=f"FROM <{graph}>")}))
    assert 0 < one < union
    by_protocol = httpx.get(
        url, params={"query": count.format(FROM=""), "default-graph-uri": graph}
    )
    assert _count(by_protocol) == one
    # The protocol's dataset wins over the query's own FROM (SPARQL 1.1 Protocol 2.1.4).
    other = _frame_graphs(url)[1]
    query = count.format(FROM=f"FROM <{other}>")
    assert _count(httpx.get(url, params={"query": query, "default-graph-uri": graph})) == one


def test_named_graph_uri_limits_graph_patterns(url):
    first, second = _frame_graphs(url)[:2]
    query = "SELECT DISTINCT ?g WHERE { GRAPH ?g { ?s ?p ?o } }"
    r = httpx.post(url, data={"query": query, "named-graph-uri": [first, second]})
    assert sorted(b["g"]["value"] for b in r.json()["results"]["bindings"]) == [first, second]


def test_large_results_stream_from_a_spool_file(url, server):
    # About 2 MB of JSON: past the worker's in-memory spool, so it is served from a file.
    query = "SELECT ?s ?p ?o WHERE { ?s ?p ?o } LIMIT 5000"
    r = httpx.get(url, params={"query": query})
    assert r.status_code == 200 and len(r.content) > 1 << 20
    assert len(r.json()["results"]["bindings"]) == 5000 == int(r.headers["x-result-rows"])
    spool = server.app.state.analyst.spool
    deadline = time.monotonic() + 5
    while any(spool.iterdir()) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(spool.iterdir()), "the spool file outlived its response"


# --- protocol errors ---------------------------------------------------------------------------


def test_syntax_errors_and_bad_parameters_are_400(url):
    # Oxigraph's parser says where and what it expected, on either store.
    assert "expected" in _error(
        httpx.get(url, params={"query": "SELECT WHERE {"}), 400, "query_error"
    )
    r = httpx.get(url, params=[("query", COUNT_FRAMES), ("query", COUNT_FRAMES)])
    assert "2 times" in _error(r, 400, "query_error")
    r = httpx.post(url, data={"query": COUNT_FRAMES, "update": "CLEAR ALL"})
    _error(r, 400, "query_error")
    graph = _frame_graphs(url)[0]
    r = httpx.post(
        url + "?default-graph-uri=urn:other",
        data={"query": COUNT_FRAMES, "default-graph-uri": graph},
    )
    assert "different graphs" in _error(r, 400, "query_error")
    r = httpx.get(url, params={"query": COUNT_FRAMES, "timeout": "soon"})
    assert "timeout" in _error(r, 400, "query_error")
    r = httpx.get(url, params={"query": "INSERT DATA { <urn:a> <urn:b> <urn:c> }"})
    assert "update" in _error(r, 400, "query_error")
    _error(httpx.post(url, data={"format": "json"}), 400, "query_error")


def test_update_by_get_is_405(url):
    r = httpx.get(url, params={"update": "CLEAR ALL"})
    _error(r, 405, "method_not_allowed")
    assert "POST" in r.headers["allow"]


def test_wrong_or_missing_media_type_is_415(url):
    _error(
        httpx.post(url, content="x", headers={"content-type": "text/plain"}),
        415,
        "unsupported_media_type",
    )
    _error(httpx.post(url, content=COUNT_FRAMES), 415, "unsupported_media_type")


def test_forms_past_the_parser_limits_are_400_with_the_error_body(url):
    graphs = [f"urn:g:{i}" for i in range(1000)]
    many = httpx.post(url, data={"query": COUNT_FRAMES, "named-graph-uri": graphs})
    assert "fields" in _error(many, 400, "http_error")


def test_bodies_and_queries_over_their_limits_are_413(url):
    huge = COUNT_FRAMES + " #" + "x" * (1 << 20)
    assert "limit" in _error(httpx.post(url, data={"query": huge}), 413, "payload_too_large")
    direct = {"content-type": "application/sparql-query"}
    assert "limit" in _error(
        httpx.post(url, content=huge, headers=direct), 413, "payload_too_large"
    )
    # Under the body limit (1 MiB) but over the text limit (100,000 characters).
    long = COUNT_FRAMES + " #" + "x" * 100_000
    refused = httpx.post(url, content=long, headers=direct)
    assert "WAITR_SPARQL_MAX_QUERY_CHARS" in _error(refused, 413, "payload_too_large")
    update = {"content-type": "application/sparql-update"}
    refused = httpx.post(
        url, content="CLEAR SILENT GRAPH <urn:x> #" + "x" * 100_000, headers=update
    )
    assert "update" in _error(refused, 413, "payload_too_large")
    # Just under the text limit, the query runs.
    fits = COUNT_FRAMES + " #" + "x" * (99_990 - len(COUNT_FRAMES))
    assert _count(httpx.post(url, content=fits, headers=direct)) == 6


def test_federated_queries_and_bad_bytes_are_refused(url):
    service = "SELECT * WHERE { SERVICE <http://127.0.0.1:9/sparql> { ?s ?p ?o } }"
    assert "SERVICE" in _error(httpx.get(url, params={"query": service}), 400, "query_error")
    r = httpx.post(
        url, content=b"SELECT \xff", headers={"content-type": "application/sparql-query"}
    )
    assert "UTF-8" in _error(r, 400, "query_error")


def test_updates_that_would_fetch_urls_are_refused(url):
    update = {"content-type": "application/sparql-update"}
    for text in (
        "LOAD <http://127.0.0.1:9/x.ttl>",
        "load silent <http://127.0.0.1:9/x.ttl> INTO GRAPH <urn:g>",
        "INSERT { ?s ?p ?o } WHERE { SERVICE <http://127.0.0.1:9/sparql> { ?s ?p ?o } }",
    ):
        r = httpx.post(url, content=text, headers=update)
        assert "fetch a URL" in _error(r, 400, "query_error"), text
    # The words inside strings, IRIs and names are data, not keywords.
    fine = 'INSERT DATA { GRAPH <urn:load> { <urn:SERVICE> <urn:p> "LOAD SERVICE" } }'
    assert httpx.post(url, content=fine, headers=update).status_code == 204


# --- service description -----------------------------------------------------------------------


def test_bare_get_describes_the_service(url):
    r = httpx.get(url, headers={"accept": "text/turtle"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/turtle")
    graph = list(ox.parse(r.content, format=ox.RdfFormat.TURTLE))
    endpoints = {t.object.value for t in graph if t.predicate.value == SD + "endpoint"}
    assert endpoints == {url}
    languages = {t.object.value for t in graph if t.predicate.value == SD + "supportedLanguage"}
    assert languages == {SD + "SPARQL11Query", SD + "SPARQL11Update"}
    names = {t.object.value for t in graph if t.predicate.value == SD + "name"}
    assert set(_frame_graphs(url)) <= names
    as_jsonld = httpx.get(url, headers={"accept": "application/ld+json"})
    assert as_jsonld.headers["content-type"].startswith("application/ld+json")
    assert len(list(ox.parse(as_jsonld.content, format=ox.RdfFormat.JSON_LD))) == len(graph)
    # A client that takes anything gets Turtle, not the browser page.
    assert (
        httpx.get(url, headers={"accept": "*/*"}).headers["content-type"].startswith("text/turtle")
    )


# --- updates -----------------------------------------------------------------------------------


@pytest.fixture
def fresh(live, ingested_kg, tmp_path):
    """A live server over its own copy of the store, for tests that write."""
    copy = tmp_path / "kg-copy"
    shutil.copytree(ingested_kg, copy)
    return live(store_url=f"oxigraph:{copy}")


def _ask(url: str, pattern: str) -> bool:
    return httpx.get(url, params={"query": f"ASK {{ {pattern} }}"}).json()["boolean"]


def test_updates_by_form_and_direct(fresh):
    url = fresh.url + "/sparql"
    r = httpx.post(
        url, data={"update": "INSERT DATA { GRAPH <urn:g:notes> { <urn:a> <urn:b> 1 } }"}
    )
    assert r.status_code == 204, r.text
    assert _ask(url, "GRAPH <urn:g:notes> { <urn:a> <urn:b> 1 }")
    direct = httpx.post(
        url,
        content="DELETE DATA { GRAPH <urn:g:notes> { <urn:a> <urn:b> 1 } } # done",
        headers={"content-type": "application/sparql-update"},
    )
    assert direct.status_code == 204, direct.text
    assert not _ask(url, "<urn:a> <urn:b> 1")


def test_a_bad_update_changes_nothing(fresh):
    url = fresh.url + "/sparql"
    before = _count(httpx.get(url, params={"query": "SELECT (COUNT(*) AS ?n) { ?s ?p ?o }"}))
    r = httpx.post(url, data={"update": "INSERT DATA { <urn:a> <urn:b> 1 } ; DELETE nonsense"})
    _error(r, 400, "query_error")
    after = _count(httpx.get(url, params={"query": "SELECT (COUNT(*) AS ?n) { ?s ?p ?o }"}))
    assert before == after


def test_using_graph_uri_sets_the_update_dataset(fresh):
    url = fresh.url + "/sparql"
    setup = (
        "INSERT DATA { GRAPH <urn:g:one> { <urn:a> <urn:p> 1 } "
        "GRAPH <urn:g:two> { <urn:b> <urn:p> 2 } }"
    )
    assert httpx.post(url, data={"update": setup}).status_code == 204
    copy = "INSERT { GRAPH <urn:g:copy> { ?s <urn:p> ?o } } WHERE { ?s <urn:p> ?o }"
    r = httpx.post(url, data={"update": copy, "using-graph-uri": "urn:g:one"})
    assert r.status_code == 204, r.text
    assert _ask(url, "GRAPH <urn:g:copy> { <urn:a> <urn:p> 1 }")
    assert not _ask(url, "GRAPH <urn:g:copy> { <urn:b> <urn:p> 2 }")
    twice = "INSERT { <urn:x> <urn:p> ?o } USING <urn:g:two> WHERE { ?s <urn:p> ?o }"
    r = httpx.post(url, data={"update": twice, "using-graph-uri": "urn:g:one"})
    assert "USING" in _error(r, 400, "query_error")


def test_an_update_is_seen_by_the_next_query(fresh):
    # Queries run on a snapshot by graph version: an update must make a new one.
    url = fresh.url + "/sparql"
    assert not _ask(url, "<urn:new> <urn:p> 1")
    httpx.post(url, data={"update": "INSERT DATA { <urn:new> <urn:p> 1 }"})
    assert _ask(url, "<urn:new> <urn:p> 1")


# --- limits ------------------------------------------------------------------------------------


def test_row_limit_fails_loudly(live, ingested_kg, tmp_path):
    copy = tmp_path / "kg-copy"
    shutil.copytree(ingested_kg, copy)
    url = live(store_url=f"oxigraph:{copy}", sparql_max_rows=6).url + "/sparql"
    frames = f"SELECT ?f WHERE {{ ?f a <{WAITR}TimeFrame> }}"
    assert len(httpx.get(url, params={"query": frames}).json()["results"]["bindings"]) == 6
    for fmt in ("json", "xml", "csv", "tsv"):
        r = httpx.get(url, params={"query": "SELECT * { ?s ?p ?o }", "format": fmt})
        assert "more than 6 rows" in _error(r, 400, "too_many_rows")
    r = httpx.get(url, params={"query": "CONSTRUCT { ?s ?p ?o } WHERE { ?s ?p ?o }"})
    _error(r, 400, "too_many_rows")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A killed child that nobody has reaped yet is a zombie: it uses no CPU.
    with open(f"/proc/{pid}/stat") as stat:
        return stat.read().split(") ")[1][0] != "Z"


def _local_only(request) -> None:
    if request.node.callspec.params.get("live") == "remote":
        pytest.skip("on a remote store the SPARQL server's own timeout stops its queries")


@pytest.mark.slow
def test_a_query_past_its_deadline_is_stopped(request, live, ingested_kg, tmp_path):
    _local_only(request)
    copy = tmp_path / "kg-copy"
    shutil.copytree(ingested_kg, copy)
    server = live(store_url=f"oxigraph:{copy}", sparql_timeout_s=2.0, sparql_max_concurrent=1)
    url = server.url + "/sparql"
    assert _count(httpx.get(url, params={"query": COUNT_FRAMES})) == 6
    (pid,) = server.app.state.analyst.worker_pids()
    # The request asks for more than the server allows: the server's 2 s apply.
    r = httpx.get(url, params={"query": ENDLESS, "timeout": "100"}, timeout=30)
    assert "2 s deadline" in _error(r, 503, "query_timeout")
    assert not _alive(pid), "the timed-out worker is still running"
    # A request may lower the deadline, and the endpoint goes on answering.
    r = httpx.get(url, params={"query": ENDLESS, "timeout": "0.5"}, timeout=30)
    assert "0.5 s deadline" in _error(r, 503, "query_timeout")
    assert _count(httpx.get(url, params={"query": COUNT_FRAMES})) == 6


@pytest.mark.slow
def test_queries_beyond_the_cap_wait_then_give_up(request, live, ingested_kg, tmp_path):
    _local_only(request)
    copy = tmp_path / "kg-copy"
    shutil.copytree(ingested_kg, copy)
    server = live(store_url=f"oxigraph:{copy}", sparql_max_concurrent=1)
    url = server.url + "/sparql"
    slow = threading.Thread(
        target=httpx.get,
        args=(url,),
        kwargs={"params": {"query": ENDLESS, "timeout": "3"}, "timeout": 30},
    )
    slow.start()
    time.sleep(0.5)
    r = httpx.get(url, params={"query": COUNT_FRAMES, "timeout": "0.5"})
    assert "busy" in _error(r, 503, "busy")
    slow.join()
    # Plans and other endpoints do not wait for analyst slots.
    assert _count(httpx.get(url, params={"query": COUNT_FRAMES})) == 6


# --- CORS --------------------------------------------------------------------------------------


def test_cors_allows_only_listed_origins(live, ingested_kg, tmp_path):
    copy = tmp_path / "kg-copy"
    shutil.copytree(ingested_kg, copy)
    server = live(store_url=f"oxigraph:{copy}", cors_origins="https://analysts.example")
    url = server.url + "/sparql"
    preflight = httpx.options(
        url,
        headers={
            "origin": "https://analysts.example",
            "access-control-request-method": "POST",
            "access-control-request-headers": "content-type",
        },
    )
    assert preflight.status_code == 200
    assert preflight.headers["access-control-allow-origin"] == "https://analysts.example"
    r = httpx.get(
        url, params={"query": COUNT_FRAMES}, headers={"origin": "https://analysts.example"}
    )
    assert r.headers["access-control-allow-origin"] == "https://analysts.example"
    other = httpx.get(
        url, params={"query": COUNT_FRAMES}, headers={"origin": "https://evil.example"}
    )
    assert "access-control-allow-origin" not in other.headers
    assert json.loads(other.text)["results"]  # the query itself still answers


# --- plans -------------------------------------------------------------------------------------


def test_plans_are_visible_to_analysts(served):
    url = served.url + "/sparql"
    tops = httpx.get(
        url,
        params={
            "query": f"PREFIX waitr: <{WAITR}> SELECT ?lat ?lon WHERE "
            "{ ?w waitr:rank 1 ; waitr:lat ?lat ; waitr:lon ?lon }"
        },
    ).json()["results"]["bindings"][0]
    position = {"lat": float(tops["lat"]["value"]), "lon": float(tops["lon"]["value"])}
    plan = httpx.post(
        served.url + "/v1/plans",
        json={"agents": [{"id": "analyst.auv-1", "position": position, "speed_mps": 1.0}]},
        timeout=120,
    ).json()
    query = (
        f"PREFIX waitr: <{WAITR}> SELECT (COUNT(?r) AS ?n) WHERE {{ "
        f"GRAPH <https://w3id.org/waitr/graph/plan/{plan['id']}> "
        '{ ?r a waitr:Reservation ; waitr:status "held" } }'
    )
    assert _count(httpx.get(url, params={"query": query})) == len(plan["reservations"])
