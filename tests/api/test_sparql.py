"""The /sparql endpoint through a live server: GET, POST form, POST direct, formats, errors."""

import httpx

COUNT_FRAMES = (
    "PREFIX waitr: <https://w3id.org/waitr/ont#> "
    "SELECT (COUNT(?f) AS ?n) WHERE { ?f a waitr:TimeFrame }"
)


def _count(response) -> int:
    return int(response.json()["results"]["bindings"][0]["n"]["value"])


def test_query_by_get_post_form_and_post_direct(served):
    url = served.url + "/sparql"
    by_get = httpx.get(url, params={"query": COUNT_FRAMES})
    assert by_get.status_code == 200
    assert by_get.headers["content-type"].startswith("application/sparql-results+json")
    assert _count(by_get) == 6
    by_form = httpx.post(url, data={"query": COUNT_FRAMES})
    assert _count(by_form) == 6
    direct = httpx.post(
        url, content=COUNT_FRAMES, headers={"content-type": "application/sparql-query"}
    )
    assert _count(direct) == 6


def test_formats_by_accept_and_by_parameter(served):
    url = served.url + "/sparql"
    csv = httpx.get(url, params={"query": COUNT_FRAMES}, headers={"accept": "text/csv"})
    assert csv.headers["content-type"].startswith("text/csv")
    assert csv.text.splitlines() == ["n", "6"]
    xml = httpx.get(url, params={"query": COUNT_FRAMES, "format": "xml"})
    assert "<sparql" in xml.text
    construct = httpx.get(
        url,
        params={"query": "CONSTRUCT { ?s a ?t } WHERE { ?s a ?t } LIMIT 3"},
        headers={"accept": "text/turtle"},
    )
    assert construct.status_code == 200 and construct.headers["content-type"].startswith(
        "text/turtle"
    )
    refused = httpx.get(url, params={"query": COUNT_FRAMES}, headers={"accept": "image/png"})
    assert refused.status_code == 406 and refused.json()["error"]["code"] == "not_acceptable"


def test_errors(served):
    url = served.url + "/sparql"
    bad = httpx.get(url, params={"query": "SELECT WHERE {"})
    assert bad.status_code == 400 and bad.json()["error"]["code"] == "query_error"
    assert httpx.get(url).status_code == 400
    wrong_type = httpx.post(url, content="x", headers={"content-type": "text/plain"})
    assert wrong_type.status_code == 415


def test_plans_are_visible_to_analysts(served):
    tops = httpx.get(
        served.url + "/sparql",
        params={
            "query": "PREFIX waitr: <https://w3id.org/waitr/ont#> SELECT ?lat ?lon WHERE "
            "{ ?w waitr:rank 1 ; waitr:lat ?lat ; waitr:lon ?lon }"
        },
    ).json()["results"]["bindings"][0]
    position = {"lat": float(tops["lat"]["value"]), "lon": float(tops["lon"]["value"])}
    plan = httpx.post(
        served.url + "/v1/plans",
        json={"agents": [{"id": 'analyst\'s "AUV"', "position": position, "speed_mps": 1.0}]},
        timeout=120,
    ).json()
    query = (
        "PREFIX waitr: <https://w3id.org/waitr/ont#> SELECT (COUNT(?r) AS ?n) WHERE { "
        f"GRAPH <https://w3id.org/waitr/graph/plan/{plan['id']}> "
        '{ ?r a waitr:Reservation ; waitr:status "held" } }'
    )
    assert _count(httpx.get(served.url + "/sparql", params={"query": query})) == len(
        plan["reservations"]
    )


def test_a_query_that_names_its_dataset_gets_that_dataset(served):
    frames = httpx.get(
        served.url + "/sparql",
        params={"query": "SELECT ?g WHERE { ?f <https://w3id.org/waitr/ont#frameGraph> ?g }"},
    ).json()["results"]["bindings"]
    graph = sorted(b["g"]["value"] for b in frames)[0]
    count = "SELECT (COUNT(*) AS ?n) {FROM} WHERE {{ ?s ?p ?o }}"
    union = _count(httpx.get(served.url + "/sparql", params={"query": count.format(FROM="")}))
    one = _count(
        httpx.get(served.url + "/sparql", params={"query": count.format(FROM=f"FROM <{graph}>")})
    )
    assert 0 < one < union


def test_federated_queries_and_bad_bytes_are_refused(served):
    url = served.url + "/sparql"
    service = "SELECT * WHERE { SERVICE <http://127.0.0.1:9/sparql> { ?s ?p ?o } }"
    r = httpx.get(url, params={"query": service})
    assert r.status_code == 400 and "SERVICE" in r.json()["error"]["message"]
    r = httpx.post(
        url, content=b"SELECT \xff", headers={"content-type": "application/sparql-query"}
    )
    assert r.status_code == 400 and "UTF-8" in r.json()["error"]["message"]
