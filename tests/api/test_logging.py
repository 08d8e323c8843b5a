"""The request log of `waitr serve`: JSON lines, request ids, roles, never a key or a traceback
in a response."""

import json
import sqlite3
import time
from pathlib import Path

import httpx
import pytest

from tests.api.test_auth import bearer, make_key
from tests.conftest import cli_env
from tests.harness import WaitrServe

pytestmark = pytest.mark.process


@pytest.fixture
def server(tmp_path):
    """`waitr serve` on an empty store and SQLite, its stderr in a file: (url, log, db, key)."""
    database = tmp_path / "waitr.db"
    database_url = f"sqlite:///{database}"
    key = make_key(database_url, "planner", name="ops-planner")
    log = tmp_path / "server.log"
    env = {
        "WAITR_DATABASE_URL": database_url,
        "WAITR_STORE_URL": f"oxigraph:{tmp_path / 'kg'}",
        "WAITR_AUTH_CACHE_S": "0",
    }
    with WaitrServe(cli_env(env), log, timeout_s=120) as server:
        yield server.url, log, database, key


def lines(log: Path) -> list[dict]:
    """Every line of the log, each parsed as JSON (a line that is not JSON fails the test)."""
    return [json.loads(line) for line in log.read_text().splitlines() if line.strip()]


def request_lines(log: Path, request_id: str) -> list[dict]:
    """The request-log lines of one request, once the server has written them."""
    deadline = time.monotonic() + 10
    while True:
        found = [e for e in lines(log) if e.get("request_id") == request_id and "status" in e]
        if found or time.monotonic() > deadline:
            return found
        time.sleep(0.05)


def test_each_request_gets_one_line_with_its_id_role_and_duration(server):
    url, log, _, key = server
    r = httpx.get(url + "/v1/reservations", headers={**bearer(key), "X-Request-ID": "mc-42.a"})
    assert r.status_code == 200 and r.headers["x-request-id"] == "mc-42.a"
    [entry] = request_lines(log, "mc-42.a")
    assert entry["method"] == "GET" and entry["path"] == "/v1/reservations"
    assert entry["status"] == 200 and entry["duration_ms"] >= 0
    assert entry["role"] == "planner" and entry["key_name"] == "ops-planner"
    assert entry["level"] == "INFO" and entry["time"].endswith("+00:00")
    # Refused requests are logged too, without a role; a made-up id is replaced by ours.
    r = httpx.get(url + "/v1/reservations", headers={"X-Request-ID": "no spaces allowed"})
    assert r.status_code == 401
    rid = r.headers["x-request-id"]
    assert rid != "no spaces allowed" and len(rid) == 32
    assert r.json()["error"]["code"] == "unauthorized"
    [entry] = request_lines(log, rid)
    assert entry["status"] == 401 and entry["role"] is None
    # The key is never logged, not even in a query string; queries are not logged either.
    headers = {**bearer(key), "X-Request-ID": "asked"}
    httpx.get(url + "/sparql", params={"query": "ASK {}", "secret": key}, headers=headers)
    assert request_lines(log, "asked")[0]["path"] == "/sparql"
    text = log.read_text()
    assert key not in text and "ASK" not in text


def test_an_internal_error_is_logged_with_its_traceback_and_answered_without_it(server):
    url, log, database, key = server
    # A real fault: the table the request reads is gone from under the running service.
    with sqlite3.connect(database) as conn:
        conn.execute("ALTER TABLE reservation RENAME TO reservation_gone")
    r = httpx.get(url + "/v1/reservations", headers={**bearer(key), "X-Request-ID": "boom-1"})
    assert r.status_code == 500
    body = r.json()
    assert body["error"]["code"] == "internal_error" and "boom-1" in body["error"]["message"]
    assert "Traceback" not in r.text and "reservation_gone" not in r.text
    assert "sqlite" not in r.text.lower()
    assert r.headers["x-request-id"] == "boom-1"
    errors = [e for e in lines(log) if e.get("request_id") == "boom-1" and "exception" in e]
    assert len(errors) == 1 and errors[0]["level"] == "ERROR"
    assert "Traceback" in errors[0]["exception"] and "reservation" in errors[0]["exception"]
    [entry] = request_lines(log, "boom-1")
    assert entry["status"] == 500
