"""No injection: hostile strings in every field that takes one are refused, and change nothing.

Every field of every endpoint that takes a string is sent each hostile value (quotes,
braces, '#', newlines, angle brackets, a SPARQL update, unicode, NUL, a very long string;
IRIs also after a valid IRI). Each answer must be a 4xx with the JSON error body naming the
field, and leave the database without a new row; after each field the store must hold what
it held (quads per graph, the version graph, the default graph), and at the end the digest
of every quad must be the same. Servers: the embedded store on SQLite, and a RemoteStore over
`oxigraph serve` on PostgreSQL (with WAITR_TEST_DATABASE_URL set; SQLite otherwise).
"""

import hashlib
import json
import os
import shutil
import time
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import httpx
import pytest
import sqlalchemy as sa

from tests.conftest import make_settings
from tests.db_helpers import PG_ENV, postgres_base_url, postgres_schema_url, sqlite_url
from tests.harness import running

WAITR = "https://w3id.org/waitr/"
STATIC = WAITR + "graph/static/small"
META = WAITR + "graph/meta"

HOSTILE = {
    "quote": "auv'1",
    "double-quote": 'auv"1',
    "brace": "auv}1",
    "hash": "auv#1",
    "newline": "auv\n1",
    # Python's "$" matches before a final newline: a pattern checked with re.match lets it in.
    "final-newline": "auv-1\n",
    "angles": "<auv-1>",
    "insert": '> . } ; INSERT DATA { GRAPH <urn:waitr:evil> { <urn:a> <urn:b> "c" } } #',
    "space": "auv 1",
    "backslash": "auv\\1",
    "e-acute": "auv\u00e9",
    "rtl-override": "auv\u202e1",
    "zero-width": "auv\u200b1",
    "emoji": "auv\U0001f680",
    "nul": "auv\x001",
    "long": "a" * 5000,
    "empty": "",
}
# Hostile even after a valid IRI: characters that no IRI may hold (RFC 3987).
NOT_IN_IRIS = [
    "double-quote",
    "brace",
    "newline",
    "final-newline",
    "angles",
    "insert",
    "space",
    "backslash",
    "rtl-override",
    "nul",
]
TABLES = ("plan", "plan_step", "reservation", "agent", "ingest_job")
TURTLE = b"<urn:waitr:test:a> <urn:waitr:test:p> <urn:waitr:test:b> ."
# An update that writes whenever it runs (WHERE {} has one solution), with or without USING.
PROBE_UPDATE = "INSERT { GRAPH <urn:waitr:test:probe> { <urn:a> <urn:b> <urn:c> } } WHERE { }"
PER_GRAPH = "SELECT ?g (COUNT(*) AS ?n) WHERE { GRAPH ?g { ?s ?p ?o } } GROUP BY ?g ORDER BY ?g"
META_TRIPLES = f"SELECT ?s ?p ?o WHERE {{ GRAPH <{META}> {{ ?s ?p ?o }} }} ORDER BY ?s ?p ?o"
EVERY_QUAD = "SELECT ?g ?s ?p ?o WHERE { GRAPH ?g { ?s ?p ?o } }"
TOP = (
    "PREFIX waitr: <https://w3id.org/waitr/ont#> SELECT ?lat ?lon WHERE "
    "{ ?w waitr:rank 1 ; waitr:lat ?lat ; waitr:lon ?lon }"
)


@dataclass
class Target:
    """A live server, its database, and what its store and database held at the start."""

    client: httpx.Client
    engine: sa.Engine
    position: dict
    small_synth: Path
    fingerprint: tuple = ()
    digest: str = ""
    rows: dict | None = None


def _sparql(target: Target, query: str, accept: str = "application/sparql-results+json"):
    r = target.client.get("/sparql", params={"query": query}, headers={"accept": accept})
    assert r.status_code == 200, r.text
    return r


def _default_graph(target: Target) -> list[str]:
    r = target.client.get("/graph-store", params={"default": ""}, headers={"accept": "text/plain"})
    assert r.status_code == 200, r.text
    return sorted(r.text.splitlines())


def fingerprint(target: Target) -> tuple:
    """Quads per named graph, the version graph's triples, and the default graph."""
    per_graph = _sparql(target, PER_GRAPH).json()["results"]["bindings"]
    meta = _sparql(target, META_TRIPLES).json()["results"]["bindings"]
    return (
        tuple((b["g"]["value"], int(b["n"]["value"])) for b in per_graph),
        tuple(tuple(b[k]["value"] for k in "spo") for b in meta),
        tuple(_default_graph(target)),
    )


def digest(target: Target) -> str:
    """SHA-256 of every quad of the named graphs, sorted, and of the default graph."""
    tsv = _sparql(target, EVERY_QUAD, accept="text/tab-separated-values").text.splitlines()
    lines = sorted(tsv[1:]) + ["--default--"] + _default_graph(target)
    return hashlib.sha256("\n".join(lines).encode()).hexdigest()


def row_counts(target: Target) -> dict[str, int]:
    """Rows per table of the service's database."""
    with target.engine.connect() as conn:
        return {t: conn.execute(sa.text(f"SELECT count(*) FROM {t}")).scalar() for t in TABLES}


def _servers() -> list:
    """Each store kind once, and each database once (PostgreSQL when the run has one)."""
    remote = pytest.param(("remote", "sqlite"), id="remote-sqlite")
    if os.environ.get(PG_ENV):
        remote = pytest.param(("remote", "postgresql"), id="remote-pg", marks=pytest.mark.postgres)
    return [pytest.param(("embedded", "sqlite"), id="embedded-sqlite"), remote]


@pytest.fixture(scope="module", params=_servers())
def target(request, tmp_path_factory, ingested_kg, small_synth):
    """One live server over a copy of the ingested store for every case of this module."""
    store_kind, database = request.param
    folder = tmp_path_factory.mktemp(f"injection-{store_kind}-{database}")
    with ExitStack() as stack:
        # The database first: set up first, it goes last, after the server has stopped.
        if database == "sqlite":
            db_url = sqlite_url(folder)
        else:
            db_url = stack.enter_context(postgres_schema_url(postgres_base_url()))
        copy = folder / "kg"
        shutil.copytree(ingested_kg, copy)
        settings = make_settings(
            folder,
            store_url=f"oxigraph:{copy}",
            database_url=db_url,
            ingest_upload_dir=str(folder / "uploads"),
            sparql_max_rows=5_000_000,
        )
        server = stack.enter_context(running(settings, store_kind))
        engine = stack.enter_context(_engine(db_url))
        client = stack.enter_context(httpx.Client(base_url=server.url, timeout=120))
        top = client.get("/sparql", params={"query": TOP}).json()["results"]["bindings"][0]
        position = {"lat": float(top["lat"]["value"]), "lon": float(top["lon"]["value"])}
        t = Target(client, engine, position, small_synth)
        t.fingerprint, t.digest, t.rows = fingerprint(t), digest(t), row_counts(t)
        yield t


@contextmanager
def _engine(url: str):
    engine = sa.create_engine(url)
    try:
        yield engine
    finally:
        engine.dispose()


# --- the cases: (name, field the error must name, how to send a value) -------------------


def plan_body(target: Target, **changes) -> dict:
    """A plan request that the service would accept, with changes."""
    agent = {"id": "auv-1", "position": target.position, "speed_mps": 1.0}
    agent.update(changes.pop("agent", {}))
    return {"agents": [agent], "horizon": 2, **changes}


def _path(value: str) -> str:
    return quote(value, safe="")


def _upload(target: Target, **fields) -> httpx.Response:
    files = {"file": ("x.nc", b"not netcdf: never read, as the form is refused first")}
    return target.client.post("/v1/ingest", files=files, data=fields)


SEND = {
    "plan.agent-id": (
        "agents.0.id",
        lambda t, v: t.client.post("/v1/plans", json=plan_body(t, agent={"id": v})),
    ),
    "plan.dataset": (
        "dataset",
        lambda t, v: t.client.post("/v1/plans", json=plan_body(t, dataset=v)),
    ),
    "plan.planner": (
        "planner",
        lambda t, v: t.client.post("/v1/plans", json=plan_body(t, planner=v)),
    ),
    "plan.predictor": (
        "predictor",
        lambda t, v: t.client.post("/v1/plans", json=plan_body(t, predictor=v)),
    ),
    "plan.get": ("plan_id", lambda t, v: t.client.get(f"/v1/plans/{_path(v)}")),
    "plan.delete": ("plan_id", lambda t, v: t.client.delete(f"/v1/plans/{_path(v)}")),
    "plan.replan": ("plan_id", lambda t, v: t.client.post(f"/v1/plans/{_path(v)}/replan")),
    "reservations.agent-id": (
        "agent_id",
        lambda t, v: t.client.get("/v1/reservations", params={"agent_id": v}),
    ),
    "reservations.plan-id": (
        "plan_id",
        lambda t, v: t.client.get("/v1/reservations", params={"plan_id": v}),
    ),
    "reservations.status": (
        "status",
        lambda t, v: t.client.get("/v1/reservations", params={"status": v}),
    ),
    "reservation.get": (
        "reservation_id",
        lambda t, v: t.client.get(f"/v1/reservations/{_path(v)}"),
    ),
    "reservation.delete": (
        "reservation_id",
        lambda t, v: t.client.delete(f"/v1/reservations/{_path(v)}"),
    ),
    "ingest.json-dataset": (
        "dataset",
        lambda t, v: t.client.post("/v1/ingest", json={"source": str(t.small_synth), "dataset": v}),
    ),
    "ingest.json-variable": (
        "event_variable",
        lambda t, v: t.client.post(
            "/v1/ingest", json={"source": str(t.small_synth), "event_variable": v}
        ),
    ),
    "ingest.form-dataset": ("dataset", lambda t, v: _upload(t, dataset=v)),
    "ingest.form-variable": ("event_variable", lambda t, v: _upload(t, event_variable=v)),
    "ingest.get": ("job_id", lambda t, v: t.client.get(f"/v1/ingest/{_path(v)}")),
    "waypoints.dataset": (
        "dataset",
        lambda t, v: t.client.get("/v1/waypoints", params={"dataset": v}),
    ),
    "waypoints.frame": (
        "frame",
        lambda t, v: t.client.get("/v1/waypoints", params={"frame": v}),
    ),
    "sparql.timeout": (
        "timeout",
        lambda t, v: t.client.get("/sparql", params={"query": "ASK {}", "timeout": v}),
    ),
}
# Fields that take an IRI: each value is also sent after a valid IRI.
SEND_IRI = {
    "reservations.waypoint": (
        "waypoint",
        lambda t, v: t.client.get("/v1/reservations", params={"waypoint": v}),
    ),
    "graph-store.get": (
        "graph",
        lambda t, v: t.client.get("/graph-store", params={"graph": v}),
    ),
    "graph-store.head": (
        None,
        lambda t, v: t.client.head("/graph-store", params={"graph": v}),
    ),
    "graph-store.put": (
        "graph",
        lambda t, v: t.client.put(
            "/graph-store",
            params={"graph": v},
            content=TURTLE,
            headers={"content-type": "text/turtle"},
        ),
    ),
    "graph-store.post": (
        "graph",
        lambda t, v: t.client.post(
            "/graph-store",
            params={"graph": v},
            content=TURTLE,
            headers={"content-type": "text/turtle"},
        ),
    ),
    "graph-store.delete": (
        "graph",
        lambda t, v: t.client.delete("/graph-store", params={"graph": v}),
    ),
    "sparql.using-graph-uri": (
        "using-graph-uri",
        lambda t, v: t.client.post("/sparql", data={"update": PROBE_UPDATE, "using-graph-uri": v}),
    ),
    "sparql.using-named-graph-uri": (
        "using-named-graph-uri",
        lambda t, v: t.client.post(
            "/sparql", data={"update": PROBE_UPDATE, "using-named-graph-uri": v}
        ),
    ),
    # The analyst engine refuses these, in words of its own (no field named).
    "sparql.default-graph-uri": (
        None,
        lambda t, v: t.client.get("/sparql", params={"query": "ASK {}", "default-graph-uri": v}),
    ),
    "sparql.named-graph-uri": (
        None,
        lambda t, v: t.client.get("/sparql", params={"query": "ASK {}", "named-graph-uri": v}),
    ),
    "sparql.post-default-graph-uri": (
        None,
        lambda t, v: t.client.post("/sparql", data={"query": "ASK {}", "default-graph-uri": v}),
    ),
}
# Cases with the value in the URL's path: an empty one would name another route.
IN_PATH = {"plan.get", "plan.delete", "plan.replan", "reservation.get", "reservation.delete"}
IN_PATH.add("ingest.get")
# Where "" means "the default", as a form's empty field does.
EMPTY_IS_DEFAULT = {"sparql.timeout", "ingest.json-dataset", "ingest.form-dataset"}
# Valid for pyoxigraph, refused by app.kg.terms.check_iri only, which /sparql does not use yet.
PYOXIGRAPH_ACCEPTS = {"rtl-override"}
UNCHECKED_BY_SPARQL = {
    "sparql.default-graph-uri",
    "sparql.named-graph-uri",
    "sparql.post-default-graph-uri",
}


def _values(endpoint: str) -> list[tuple[str, str]]:
    """(name, value) of the hostile values an endpoint is sent."""
    values = [
        (name, value)
        for name, value in HOSTILE.items()
        if not (name == "empty" and (endpoint in IN_PATH or endpoint in EMPTY_IS_DEFAULT))
    ]
    if endpoint in SEND_IRI:
        values += [
            (f"iri-{name}", STATIC + HOSTILE[name])
            for name in NOT_IN_IRIS
            if not (name in PYOXIGRAPH_ACCEPTS and endpoint in UNCHECKED_BY_SPARQL)
        ]
    return values


def _refusal_problem(response: httpx.Response, field: str | None, head: bool) -> str | None:
    """What is wrong with a response that should be a 4xx with the JSON error body, if any."""
    if not 400 <= response.status_code < 500:
        return f"status {response.status_code}: {response.text[:300]}"
    if head:
        return None
    if not response.headers.get("content-type", "").startswith("application/json"):
        return f"content type {response.headers.get('content-type')!r}"
    body = response.json()
    if set(body) != {"error"} or set(body["error"]) != {"code", "message", "details"}:
        return f"not the error body: {body}"
    if not body["error"]["code"] or not body["error"]["message"]:
        return f"no code or message: {body}"
    if field is not None and field not in json.dumps(body):
        return f"the error does not name {field!r}: {body}"
    return None


def _assert_refused(response: httpx.Response, field: str | None = None) -> None:
    problem = _refusal_problem(response, field, head=False)
    assert problem is None, problem


@pytest.mark.parametrize("endpoint", [*SEND, *SEND_IRI])
def test_hostile_values_are_refused_and_change_nothing(target, endpoint):
    field, send = {**SEND, **SEND_IRI}[endpoint]
    problems = {}
    for name, value in _values(endpoint):
        problem = _refusal_problem(send(target, value), field, head=endpoint == "graph-store.head")
        rows = row_counts(target)
        if rows != target.rows:
            problem = f"the database changed: {target.rows} -> {rows}; {problem or 'refused'}"
            # Later values and fields are judged on their own changes.
            target.rows = rows
        if problem is not None:
            problems[name] = problem
    store = fingerprint(target)
    changed, target.fingerprint = store != target.fingerprint, store
    assert problems == {}
    assert not changed, "the store changed"


@pytest.mark.parametrize("endpoint", sorted(UNCHECKED_BY_SPARQL))
def test_sparql_refuses_dataset_iris_with_bidi_controls(target, endpoint):
    """RFC 3987 forbids bidirectional formatting characters; pyoxigraph lets them in."""
    _, send = SEND_IRI[endpoint]
    _assert_refused(send(target, STATIC + HOSTILE["rtl-override"]))


def test_hostile_source_paths_are_only_paths(target):
    """A source is a path or URL: a hostile one is a file that is not there, nothing more."""
    client = target.client
    controls = ("newline", "nul")
    sources = [v for k, v in HOSTILE.items() if k not in controls and v and len(v) < 4096]
    jobs = []
    for source in sources:
        r = client.post("/v1/ingest", json={"source": "/no/such/dir/" + source, "dataset": "x"})
        assert r.status_code == 202, r.text
        jobs.append(r.json()["id"])
    for name in controls:
        r = client.post("/v1/ingest", json={"source": "/no/such/dir/" + HOSTILE[name]})
        _assert_refused(r, "control characters")
    # Every job runs, and fails, in the worker; waiting for them is not a timing claim.
    deadline = time.monotonic() + 120
    pending = set(jobs)
    while pending and time.monotonic() < deadline:
        pending = {j for j in pending if client.get(f"/v1/ingest/{j}").json()["status"] != "failed"}
        time.sleep(0.1)
    assert not pending, f"jobs not failed within 120 s: {sorted(pending)}"
    assert fingerprint(target) == target.fingerprint
    counts = row_counts(target)
    assert counts == {**target.rows, "ingest_job": target.rows["ingest_job"] + len(jobs)}
    target.rows = counts


def test_every_quad_is_as_it_was(target):
    """After every hostile case above: not one quad of the store changed."""
    assert digest(target) == target.digest


def test_the_same_fields_take_plain_values(target):
    """The requests above differ from accepted ones only in the hostile value (last: it plans)."""
    client = target.client
    assert client.get("/v1/waypoints", params={"dataset": "small"}).status_code == 200
    plain = {"agent_id": "auv-1", "plan_id": "p.1~x", "waypoint": STATIC + "#w1"}
    r = client.get("/v1/reservations", params=plain)
    assert r.status_code == 200 and r.json() == [], r.text
    assert client.get("/v1/plans/no-such-plan").status_code == 404
    assert client.get("/v1/reservations/no-such-reservation").status_code == 404
    assert client.get("/v1/ingest/no-such-job").status_code == 404
    assert client.get("/graph-store", params={"graph": STATIC}).status_code == 200
    dataset = {"query": "ASK {}", "default-graph-uri": STATIC, "timeout": "5"}
    assert client.get("/sparql", params=dataset).status_code == 200
    r = client.post("/v1/plans", json=plan_body(target, dataset="small"))
    assert r.status_code == 201, r.text
