"""API keys and roles through a live server: 401, 403, ownership, revocation, the schema."""

import hashlib

import httpx
import pytest
import sqlalchemy as sa
from fastapi.routing import APIRoute

from app import auth
from app.api.errors import flat_routes
from app.api.security import PUBLIC, ROUTE_ROLES
from app.db import make_engine, session_factory, upgrade
from app.main import create_app
from tests.api.test_plans import SPARQL_TOP, agents

COUNT = "SELECT (COUNT(*) AS ?n) WHERE { ?s ?p ?o }"
MARK = "INSERT DATA { GRAPH <urn:auth-test> { <urn:a> <urn:b> <urn:c> } }"

# One request per route and role: (method, path, extra request arguments).
REQUESTS = [
    ("GET", "/v1/plans/nope", {}),
    ("GET", "/v1/reservations", {}),
    ("GET", "/v1/reservations/nope", {}),
    ("GET", "/v1/ingest", {}),
    ("GET", "/v1/ingest/nope", {}),
    ("GET", "/v1/waypoints", {}),
    ("GET", "/graph-store?graph=urn:none", {}),
    ("HEAD", "/graph-store?graph=urn:none", {}),
    ("POST", "/v1/plans", {"json": {}}),
    ("POST", "/v1/plans/nope/replan", {}),
    ("DELETE", "/v1/plans/nope", {}),
    ("DELETE", "/v1/reservations/nope", {}),
    ("POST", "/v1/ingest", {"json": {}}),
    (
        "PUT",
        "/graph-store?graph=urn:none",
        {"content": b"", "headers": {"content-type": "text/turtle"}},
    ),
    (
        "POST",
        "/graph-store?graph=urn:none",
        {"content": b"", "headers": {"content-type": "text/turtle"}},
    ),
    ("DELETE", "/graph-store?graph=urn:none", {}),
]
NEEDS = {"GET": "analyst", "HEAD": "analyst"}
ADMIN_ONLY = {
    ("POST", "/v1/ingest"),
    ("PUT", "/graph-store"),
    ("POST", "/graph-store"),
    ("DELETE", "/graph-store"),
}


def needed_role(method: str, path: str) -> str:
    """The role a request of REQUESTS needs, as the issue states it (not read from the table)."""
    route = path.split("?")[0]
    if (method, route) in ADMIN_ONLY:
        return "admin"
    return NEEDS.get(method, "planner")


def make_key(database_url: str, role: str, name: str | None = None) -> str:
    """A new key of role in the database at database_url."""
    upgrade(database_url)
    engine = make_engine(database_url)
    try:
        with session_factory(engine)() as session:
            return auth.create_key(session=session, role=role, name=name)[1]
    finally:
        engine.dispose()


def bearer(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


@pytest.fixture
def keyed(live, ingested_kg, tmp_path, empty_db_url):
    """A live server with one key per role (and a second planner): (server, keys by name)."""
    import shutil

    copy = tmp_path / "kg-copy"
    shutil.copytree(ingested_kg, copy)
    keys = {
        role: make_key(empty_db_url, role, name=f"{role}-key")
        for role in ("analyst", "planner", "admin")
    }
    keys["planner2"] = make_key(empty_db_url, "planner", name="planner-two")
    server = live(store_url=f"oxigraph:{copy}", database_url=empty_db_url, auth_cache_s=0)
    server.database_url = empty_db_url
    return server, keys


def test_an_open_service_needs_no_key_but_refuses_a_wrong_one(served):
    assert httpx.get(served.url + "/v1/reservations").status_code == 200
    r = httpx.get(served.url + "/v1/reservations", headers=bearer("waitr_made-up"))
    assert r.status_code == 401 and r.json()["error"]["code"] == "unauthorized"


def test_every_route_refuses_strangers_and_roles_below_its_own(keyed):
    server, keys = keyed
    ranks = ["analyst", "planner", "admin"]
    for method, path, extra in REQUESTS:
        url = server.url + path
        for headers in ({}, bearer("waitr_not-a-key"), {"Authorization": "Basic abc"}):
            r = httpx.request(
                method,
                url,
                headers={**extra.get("headers", {}), **headers},
                **{k: v for k, v in extra.items() if k != "headers"},
            )
            assert r.status_code == 401, (method, path, headers, r.text)
            assert r.headers["www-authenticate"].startswith("Bearer")
            if method != "HEAD":
                assert r.json()["error"]["code"] == "unauthorized"
        need = needed_role(method, path)
        for role in ranks:
            headers = {**extra.get("headers", {}), **bearer(keys[role])}
            args = {k: v for k, v in extra.items() if k != "headers"}
            r = httpx.request(method, url, headers=headers, **args)
            if ranks.index(role) < ranks.index(need):
                assert r.status_code == 403, (method, path, role, r.text)
                if method != "HEAD":
                    assert r.json()["error"]["code"] == "forbidden"
                    assert need in r.json()["error"]["message"]
            else:
                assert r.status_code not in (401, 403), (method, path, role, r.text)


def test_a_wrong_method_is_405_naming_the_methods_of_the_path(served):
    r = httpx.put(served.url + "/v1/plans/x")
    assert r.status_code == 405 and r.headers["allow"] == "DELETE, GET"
    assert r.json()["error"]["code"] == "method_not_allowed"
    assert httpx.patch(served.url + "/v1/ingest").headers["allow"] == "GET, POST"


def test_a_service_started_with_keys_stays_closed_when_they_are_all_revoked(
    live, tmp_path, empty_db_url
):
    make_key(empty_db_url, "admin", name="only")
    server = live(database_url=empty_db_url, auth_cache_s=0)
    engine = make_engine(empty_db_url)
    try:
        with session_factory(engine)() as session:
            auth.revoke_key(session=session, key="only")
    finally:
        engine.dispose()
    # No request with a key came first: the ring knows from its start that keys exist.
    assert httpx.get(server.url + "/v1/reservations").status_code == 401
    assert httpx.get(server.url + "/sparql", params={"query": "ASK {}"}).status_code == 401


def test_strangers_get_401_before_any_parameter_is_parsed(keyed):
    server, _ = keyed
    for params in ({"timeout": "soon"}, {"update": "CLEAR ALL"}, {"default-graph-uri": "x y"}):
        r = httpx.get(server.url + "/sparql", params=params)
        assert r.status_code == 401, (params, r.text)


def test_sparql_queries_need_analyst_and_updates_admin(keyed):
    server, keys = keyed
    url = server.url + "/sparql"
    assert httpx.get(url, params={"query": COUNT}).status_code == 401
    assert httpx.post(url, data={"query": COUNT}).status_code == 401
    assert (
        httpx.get(url, params={"query": COUNT}, headers=bearer(keys["analyst"])).status_code == 200
    )
    # The YASGUI page is public; the service description (it lists the graphs) is not.
    assert httpx.get(url, headers={"accept": "text/html"}).status_code == 200
    assert httpx.get(url, headers={"accept": "text/turtle"}).status_code == 401
    update = {"content-type": "application/sparql-update"}
    for role in ("analyst", "planner"):
        r = httpx.post(url, content=MARK, headers={**update, **bearer(keys[role])})
        assert r.status_code == 403 and r.json()["error"]["code"] == "forbidden"
        r = httpx.post(url, data={"update": MARK}, headers=bearer(keys[role]))
        assert r.status_code == 403
    ask = {"query": "ASK { GRAPH <urn:auth-test> { ?s ?p ?o } }"}
    assert httpx.get(url, params=ask, headers=bearer(keys["admin"])).json()["boolean"] is False
    r = httpx.post(url, content=MARK, headers={**update, **bearer(keys["admin"])})
    assert r.status_code == 204
    assert httpx.get(url, params=ask, headers=bearer(keys["analyst"])).json()["boolean"] is True


def test_planners_change_only_their_own_plans_and_admins_any(keyed):
    server, keys = keyed
    url = server.url
    tops = top_waypoints_with(url, keys["analyst"])
    body = {"agents": agents(tops[:2]), "planner": "greedy", "horizon": 2}
    r = httpx.post(url + "/v1/plans", json=body, headers=bearer(keys["planner"]), timeout=120)
    assert r.status_code == 201, r.text
    plan = r.json()
    held = plan["reservations"][0]["id"]
    other = bearer(keys["planner2"])
    for method, path in (
        ("DELETE", f"/v1/plans/{plan['id']}"),
        ("POST", f"/v1/plans/{plan['id']}/replan"),
        ("DELETE", f"/v1/reservations/{held}"),
    ):
        r = httpx.request(method, url + path, headers=other, timeout=120)
        assert r.status_code == 403, r.text
        assert "owner" in r.json()["error"]["message"]
    # Nothing changed; any analyst may read it.
    got = httpx.get(url + f"/v1/plans/{plan['id']}", headers=bearer(keys["analyst"])).json()
    assert got["status"] == "active"
    assert {x["status"] for x in got["reservations"]} == {"held"}
    # The owner re-plans; the new plan is still the owner's, and not the other planner's.
    r = httpx.post(
        url + f"/v1/plans/{plan['id']}/replan", headers=bearer(keys["planner"]), timeout=120
    )
    assert r.status_code == 201, r.text
    new = r.json()["id"]
    assert httpx.delete(url + f"/v1/plans/{new}", headers=other).status_code == 403
    # An admin may release anyone's plan.
    assert httpx.delete(url + f"/v1/plans/{new}", headers=bearer(keys["admin"])).status_code == 204


def top_waypoints_with(url: str, key: str) -> list[dict]:
    """The top waypoints, asked for with an analyst's key."""
    r = httpx.get(url + "/sparql", params={"query": SPARQL_TOP}, headers=bearer(key))
    assert r.status_code == 200, r.text
    return [
        {"lat": float(b["lat"]["value"]), "lon": float(b["lon"]["value"])}
        for b in r.json()["results"]["bindings"]
    ]


def test_idempotency_keys_belong_to_the_caller(keyed):
    server, keys = keyed
    url = server.url
    tops = top_waypoints_with(url, keys["analyst"])
    same = {"Idempotency-Key": "mission-1"}
    one = {"agents": agents(tops[:1], prefix="one"), "planner": "greedy", "horizon": 2}
    two = {"agents": agents(tops[3:4], prefix="two"), "planner": "greedy", "horizon": 2}
    a = httpx.post(
        url + "/v1/plans", json=one, headers={**same, **bearer(keys["planner"])}, timeout=120
    )
    b = httpx.post(
        url + "/v1/plans", json=two, headers={**same, **bearer(keys["planner2"])}, timeout=120
    )
    assert a.status_code == 201 and b.status_code == 201, (a.text, b.text)
    assert a.json()["id"] != b.json()["id"] and "idempotent-replayed" not in b.headers
    again = httpx.post(
        url + "/v1/plans", json=one, headers={**same, **bearer(keys["planner"])}, timeout=120
    )
    assert again.json()["id"] == a.json()["id"] and again.headers["idempotent-replayed"] == "true"


def test_a_revoked_key_is_refused_and_the_last_revocation_does_not_open_the_service(keyed):
    server, keys = keyed
    url = server.url + "/v1/reservations"
    assert httpx.get(url, headers=bearer(keys["analyst"])).status_code == 200
    engine = make_engine(server.database_url)
    try:
        with session_factory(engine)() as session:
            for row in auth.list_keys(session=session):
                auth.revoke_key(session=session, key=row.id)
        for key in keys.values():
            r = httpx.get(url, headers=bearer(key))
            assert r.status_code == 401 and "revoked" in r.json()["error"]["message"]
        assert httpx.get(url).status_code == 401
        # Only the digests are stored: no key appears anywhere in the database.
        with engine.connect() as conn:
            rows = conn.execute(sa.text("SELECT * FROM api_key")).all()
        text = repr(rows)
        for key in keys.values():
            assert key not in text and hashlib.sha256(key.encode()).hexdigest() in text
    finally:
        engine.dispose()


def test_every_route_has_a_role_and_the_schema_documents_it():
    app = create_app()
    routes = {
        (method, route.path)
        for route in flat_routes(app.routes)
        if isinstance(route, APIRoute)
        for method in route.methods
    }
    assert routes == set(ROUTE_ROLES), "a route was added or removed without ROUTE_ROLES"
    schema = app.openapi()
    assert schema["components"]["securitySchemes"]["bearerAuth"]["scheme"] == "bearer"
    for path, operations in schema["paths"].items():
        for method, operation in operations.items():
            role = ROUTE_ROLES[(method.upper(), path)]
            if role is PUBLIC and path != "/sparql":
                assert operation["security"] == []
                continue
            assert {"bearerAuth": []} in operation["security"]
            assert {"401", "403"} <= set(operation["responses"]), (method, path)
            assert "Access:" in operation["description"]
