"""No page on another site can make a browser change the graph, keys or no keys."""

import httpx
import pytest

EVIL = "https://evil.example"
FRONT_END = "https://mission-control.example"
COUNT = "SELECT (COUNT(*) AS ?n) WHERE { GRAPH ?g { ?s ?p ?o } }"
NOTE = '<urn:note:1> <http://www.w3.org/2000/01/rdf-schema#comment> "from a page" .\n'


@pytest.fixture
def server(live, ingested_copy, empty_db_url):
    """A live server in open mode (no keys) whose CORS list names one front end."""
    return live(store_url=ingested_copy, database_url=empty_db_url, cors_origins=FRONT_END)


def _quads(url: str) -> int:
    r = httpx.post(url + "/sparql", data={"query": COUNT}, headers={"accept": "text/csv"})
    assert r.status_code == 200, r.text
    return int(r.text.splitlines()[1])


def _drop_all(url: str, headers: dict) -> httpx.Response:
    """The form a hostile page submits: a urlencoded SPARQL update."""
    return httpx.post(url + "/sparql", data={"update": "DROP ALL"}, headers=headers)


def _replacing_upload(url: str, small_synth, headers: dict) -> httpx.Response:
    """A multipart form with a file and replace=true, as a page's form can send."""
    with small_synth.open("rb") as f:
        files = {"file": ("small.nc", f, "application/octet-stream")}
        data = {"dataset": "small", "replace": "true"}
        return httpx.post(url + "/v1/ingest", files=files, data=data, headers=headers)


def _plain_triples(url: str, headers: dict) -> httpx.Response:
    """N-Triples sent as text/plain, the one RDF type a page may send without asking."""
    headers = {"content-type": "text/plain", **headers}
    return httpx.post(url + "/graph-store?default", content=NOTE, headers=headers)


def _refused(r: httpx.Response) -> str:
    assert r.status_code == 403, r.text
    body = r.json()["error"]
    assert body["code"] == "cross_site_request"
    return body["message"]


def test_writes_from_other_sites_pages_are_refused_and_change_nothing(server, small_synth):
    url = server.url
    before = _quads(url)
    hostile = [{"origin": EVIL}, {"origin": "null"}, {"sec-fetch-site": "cross-site"}]
    for headers in hostile:
        assert headers.get("origin", "another site") in _refused(_drop_all(url, headers))
        _refused(_replacing_upload(url, small_synth, headers))
        _refused(_plain_triples(url, headers))
    # The other write methods too, on every route (the guard runs before routing).
    assert httpx.delete(url + "/graph-store?default", headers={"origin": EVIL}).status_code == 403
    assert httpx.put(url + "/v1/nowhere", headers={"origin": EVIL}).status_code == 403
    assert _quads(url) == before
    assert httpx.get(url + "/v1/ingest").json() == []
    # A client that is not a browser sends no Origin: text/plain is no RDF type any more.
    plain = _plain_triples(url, {})
    assert plain.status_code == 415, plain.text
    assert "text/plain" not in plain.json()["error"]["message"].split("send one of")[1]
    assert _quads(url) == before


def test_the_services_own_pages_and_listed_front_ends_may_write(server):
    url = server.url
    before = _quads(url)
    insert = "INSERT DATA { GRAPH <urn:g:page> { <urn:a> <urn:b> <urn:c> } }"
    allowed = [
        {"origin": url, "sec-fetch-site": "same-origin"},  # the YASGUI page, the map
        {"origin": FRONT_END, "sec-fetch-site": "same-site"},  # in WAITR_CORS_ORIGINS
        {"origin": "https://waitr.example", "x-forwarded-host": "waitr.example"},  # a proxy
        {},  # curl, httpx, mission control's own client
    ]
    for n, headers in enumerate(allowed):
        r = httpx.post(
            url + "/sparql",
            data={"update": insert.replace("urn:a", f"urn:a{n}")},
            headers=headers,
        )
        assert r.status_code == 204, (headers, r.text)
    assert _quads(url) == before + 4
    # A listed front end's preflight is answered, and its write carries the CORS header.
    r = httpx.post(
        url + "/sparql",
        data={"update": "CLEAR GRAPH <urn:g:page>"},
        headers={"origin": FRONT_END},
    )
    assert r.status_code == 204
    assert r.headers["access-control-allow-origin"] == FRONT_END
    assert _quads(url) == before
    # Reads are never refused, whatever the page: a cross-site GET changes nothing.
    got = httpx.get(url + "/v1/datasets", headers={"origin": EVIL, "sec-fetch-site": "cross-site"})
    assert got.status_code == 200
