"""A database that goes away or stays locked: 503s with Retry-After, never a 500, and ready
only once plans work again."""

import sqlite3
import time

import httpx
import pytest
from sqlalchemy import create_engine
from sqlalchemy.engine import make_url

from tests.api.test_auth import bearer, make_key
from tests.api.test_plans import agents
from tests.db_helpers import postgres_base_url, postgres_schema_url
from tests.tcp_relay import TcpRelay

POSITION = {"lat": 25.0, "lon": -87.0}


def _plan(url: str, name: str) -> httpx.Response:
    body = {"agents": agents([POSITION], prefix=name), "reserve": False}
    return httpx.post(url + "/v1/plans", json=body, timeout=60)


def _unavailable(r: httpx.Response) -> None:
    assert r.status_code == 503, r.text
    assert r.json()["error"]["code"] == "database_unavailable"
    assert int(r.headers["retry-after"]) > 0


@pytest.fixture
def relayed_postgres():
    """A fresh PostgreSQL schema reached through a relay the test can cut: (URL, relay)."""
    with postgres_schema_url(postgres_base_url()) as url:
        parsed = make_url(url)
        relay = TcpRelay(parsed.host or "127.0.0.1", parsed.port or 5432).up()
        try:
            yield parsed.set(host="127.0.0.1", port=relay.port).render_as_string(False), relay
        finally:
            relay.down()


@pytest.mark.postgres
def test_while_the_database_is_away_every_route_is_a_503(live, ingested_copy, relayed_postgres):
    url, relay = relayed_postgres
    server = live(store_url=ingested_copy, database_url=url)
    assert _plan(server.url, "before").status_code == 201
    relay.down()
    _unavailable(_plan(server.url, "away"))
    _unavailable(httpx.get(server.url + "/v1/reservations"))
    _unavailable(httpx.get(server.url + "/v1/ingest"))
    ready = httpx.get(server.url + "/readyz")
    assert ready.status_code == 503
    error = ready.json()["error"]
    assert error["details"] == {"store": "ok", "database": "unavailable"}
    # Without a key the answer names the dependency, never its host, port or database.
    assert str(relay.port) not in ready.text and "127.0.0.1" not in ready.text
    # The store does not need the database: the graph still answers (open mode, no key).
    count = httpx.get(server.url + "/sparql", params={"query": "ASK { ?s ?p ?o }"})
    assert count.status_code == 200
    relay.up()
    deadline = time.monotonic() + 30
    while httpx.get(server.url + "/readyz").status_code != 200:
        assert time.monotonic() < deadline, "not ready again within 30 s"
        time.sleep(0.2)
    # Ready means plans work: the first one after it succeeds.
    assert _plan(server.url, "after").status_code == 201


def test_a_write_lock_held_past_its_wait_is_a_503(live, ingested_copy, tmp_path):
    db = tmp_path / "w.db"
    server = live(store_url=ingested_copy, database_url=f"sqlite:///{db}", database_lock_wait_s=1.0)
    assert _plan(server.url, "before").status_code == 201
    # Another process's writer keeps SQLite's write lock (a stuck job, a manual session).
    holder = sqlite3.connect(db, isolation_level=None, check_same_thread=False)
    holder.execute("BEGIN IMMEDIATE")
    try:
        started = time.monotonic()
        _unavailable(_plan(server.url, "locked"))
        assert time.monotonic() - started < 20  # the wait is bounded by the setting
        # Reads are not held up by a writer (WAL).
        assert httpx.get(server.url + "/v1/reservations").status_code == 200
    finally:
        holder.rollback()
        holder.close()
    assert _plan(server.url, "after").status_code == 201


@pytest.mark.postgres
def test_a_postgres_lock_held_past_its_wait_is_a_503(live, ingested_copy):
    with postgres_schema_url(postgres_base_url()) as url:
        server = live(store_url=ingested_copy, database_url=url, database_lock_wait_s=1.0)
        assert _plan(server.url, "before").status_code == 201
        holder = create_engine(url)
        try:
            with holder.connect() as connection:
                # Another session keeps the plans table to itself (a long report, a migration
                # by hand): a plan's writes would wait for it without a bound.
                connection.exec_driver_sql("LOCK TABLE plan IN EXCLUSIVE MODE")
                _unavailable(_plan(server.url, "locked"))
                connection.rollback()
        finally:
            holder.dispose()
        assert _plan(server.url, "after").status_code == 201


@pytest.mark.postgres
def test_readiness_gives_the_cause_to_an_admin_only(live, ingested_copy, relayed_postgres):
    url, relay = relayed_postgres
    keys = {role: make_key(url, role) for role in ("admin", "analyst")}
    server = live(store_url=ingested_copy, database_url=url, auth_cache_s=120.0)
    for key in keys.values():  # known to the service before the database goes
        assert httpx.get(server.url + "/v1/reservations", headers=bearer(key)).status_code == 200
    relay.down()
    try:
        answers = {
            who: httpx.get(server.url + "/readyz", headers=bearer(key) if key else {})
            for who, key in (("nobody", None), *keys.items())
        }
    finally:
        relay.up()
    for who, r in answers.items():
        assert r.status_code == 503, (who, r.text)
        details = r.json()["error"]["details"]
        assert (details["store"], details["database"]) == ("ok", "unavailable")
        assert ("causes" in details) == (who == "admin"), who
    assert str(relay.port) in answers["admin"].json()["error"]["details"]["causes"]["database"]
    assert str(relay.port) not in answers["analyst"].text + answers["nobody"].text
