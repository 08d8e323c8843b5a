"""/graph-store through a live server: the SPARQL 1.1 Graph Store HTTP Protocol."""

import httpx
import pyoxigraph as ox
import pytest

GRAPH = "urn:waitr:test:notes"
TURTLE = b"<urn:a> <urn:p> 1 . <urn:b> <urn:p> 2 ."
MORE = b'<urn:c> <urn:p> "three" .'
NTRIPLES = b'<urn:d> <urn:p> <urn:e> .\n<urn:c> <urn:p> "three" .\n'


@pytest.fixture
def store_url(live, tmp_path) -> str:
    return live(store_url=f"oxigraph:{tmp_path / 'kg'}").url + "/graph-store"


def _triples(response) -> set[tuple[str, str, str]]:
    assert response.status_code == 200, response.text
    parsed = ox.parse(
        response.content,
        format=ox.RdfFormat.from_media_type(response.headers["content-type"].split(";")[0]),
    )
    return {(t.subject.value, t.predicate.value, t.object.value) for t in parsed}


def test_put_get_post_delete_a_named_graph(store_url):
    params = {"graph": GRAPH}
    assert httpx.get(store_url, params=params).status_code == 404
    put = httpx.put(
        store_url, params=params, content=TURTLE, headers={"content-type": "text/turtle"}
    )
    assert put.status_code == 201
    assert _triples(httpx.get(store_url, params=params)) == {
        ("urn:a", "urn:p", "1"),
        ("urn:b", "urn:p", "2"),
    }
    again = httpx.put(
        store_url, params=params, content=MORE, headers={"content-type": "text/turtle"}
    )
    assert again.status_code == 204
    assert _triples(httpx.get(store_url, params=params)) == {("urn:c", "urn:p", "three")}
    post = httpx.post(
        store_url,
        params=params,
        content=NTRIPLES,
        headers={"content-type": "application/n-triples"},
    )
    assert post.status_code == 204
    # Merged: the triple already there stays once.
    assert _triples(httpx.get(store_url, params=params)) == {
        ("urn:c", "urn:p", "three"),
        ("urn:d", "urn:p", "urn:e"),
    }
    head = httpx.head(store_url, params=params)
    assert (
        head.status_code == 200 and head.content == b"" and int(head.headers["content-length"]) > 0
    )
    assert httpx.delete(store_url, params=params).status_code == 204
    assert httpx.get(store_url, params=params).status_code == 404
    assert httpx.delete(store_url, params=params).status_code == 404


@pytest.mark.parametrize(
    "accept", ["text/turtle", "application/n-triples", "application/rdf+xml", "application/ld+json"]
)
def test_graphs_in_every_rdf_format(store_url, accept):
    params = {"graph": GRAPH}
    httpx.put(store_url, params=params, content=TURTLE, headers={"content-type": "text/turtle"})
    r = httpx.get(store_url, params=params, headers={"accept": accept})
    assert r.headers["content-type"].startswith(accept) and r.headers["vary"] == "Accept"
    assert len(_triples(r)) == 2


def test_the_default_graph(store_url):
    put = httpx.put(store_url + "?default", content=TURTLE, headers={"content-type": "text/turtle"})
    assert put.status_code in (201, 204)
    assert len(_triples(httpx.get(store_url + "?default"))) == 2
    # Written by the graph store, seen by the SPARQL endpoint.
    sparql = store_url.replace("/graph-store", "/sparql")
    ask = httpx.get(sparql, params={"query": "ASK { <urn:a> <urn:p> 1 }"})
    assert ask.json()["boolean"] is True


def test_bad_requests_change_nothing(store_url):
    params = {"graph": GRAPH}
    httpx.put(store_url, params=params, content=TURTLE, headers={"content-type": "text/turtle"})
    bad = httpx.put(
        store_url, params=params, content=b"<urn:a> <urn:p", headers={"content-type": "text/turtle"}
    )
    assert bad.status_code == 400 and bad.json()["error"]["code"] == "bad_request"
    assert len(_triples(httpx.get(store_url, params=params))) == 2
    wrong = httpx.put(
        store_url, params=params, content=TURTLE, headers={"content-type": "image/png"}
    )
    assert wrong.status_code == 415
    for query in ("", "?graph=urn:x&default", "?graph=not%20an%20iri"):
        r = httpx.get(store_url + query)
        assert r.status_code == 400 and r.json()["error"]["code"] == "bad_request", query
    refused = httpx.get(store_url, params=params, headers={"accept": "image/png"})
    assert refused.status_code == 406
