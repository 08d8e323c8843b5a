"""Several `waitr serve` processes over one graph server and one database, under contention.

Real processes only: an `oxigraph serve` of a copy of the ingested store, `waitr serve`
replicas on their own ports, httpx clients in threads, raw sockets that hang up. Every test
runs on SQLite and, with WAITR_TEST_DATABASE_URL set, on PostgreSQL.
"""

import json
import os
import random
import re
import shutil
import signal
import socket
import threading
import time
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
import sqlalchemy as sa

from app.config import Settings
from app.db import UTCDateTime, utcnow
from app.geo import KM_PER_DEG_LAT, haversine_km
from tests.conftest import REPO
from tests.harness import OxigraphServer, WaitrServe

pytestmark = pytest.mark.slow

TOP = (
    "PREFIX waitr: <https://w3id.org/waitr/ont#> SELECT ?w ?lat ?lon WHERE { "
    "?w a waitr:Waypoint ; waitr:rank ?r ; waitr:lat ?lat ; waitr:lon ?lon } ORDER BY ?r LIMIT 20"
)

# Pairs of held, unexpired reservations of one waypoint whose intervals overlap: double bookings.
OVERLAPS = sa.text(
    "SELECT count(*) FROM reservation a JOIN reservation b ON a.waypoint = b.waypoint "
    "AND a.id < b.id AND a.status = 'held' AND b.status = 'held' "
    "AND a.expires_at > :now AND b.expires_at > :now "
    'AND a.start < b."end" AND b.start < a."end"'
).bindparams(sa.bindparam("now", type_=UTCDateTime()))

# Held reservations whose plan is missing or no longer active.
ORPHAN_HOLDS = sa.text(
    "SELECT count(*) FROM reservation r LEFT JOIN plan p ON p.id = r.plan_id "
    "WHERE r.status = 'held' AND (p.id IS NULL OR p.status <> 'active')"
)

# Active plans without a single held reservation (every plan here asks for reserve=true).
BARE_PLANS = sa.text(
    "SELECT count(*) FROM plan p WHERE p.status = 'active' AND NOT EXISTS "
    "(SELECT 1 FROM reservation r WHERE r.plan_id = p.id AND r.status = 'held')"
)

CLIENTS = 8
AGENTS = 3
HORIZON = 2
HOLDS_PER_PLAN = AGENTS * (HORIZON + 1)
CONTENDED = 4  # top waypoints every client starts its agents on

# What a request may legitimately get when others hold the waypoints (app/planning): every
# node near an agent's start is held by other plans at frame 0 (place_agents, in
# app/planning/problem.py: a ReservationConflictError); or the planner finds no path around the
# nodes held in later frames (NoFeasiblePlanError). Losing races cannot refuse a plan: the last
# attempt locks other holds out. place_agents' 422 for a crowded start cannot happen here: it
# is for nodes taken by the request's own agents, and the contended waypoints lie much farther
# apart than two agents' snapping distance.
REFUSALS = {(409, "reservation_conflict"), (409, "no_feasible_plan")}
# How far place_agents looks for a start node: 1.5 lattice spacings of the default settings.
SNAP_KM = 1.5 * Settings().bridge_spacing_deg * KM_PER_DEG_LAT

# The replica's answer has to stay the same this long before it counts as idle: longer than a
# plan over a warm pathlet cache takes.
IDLE_S = 2.0

# The last line of a traceback in a replica's log: "sqlalchemy.exc.OperationalError: ...".
EXCEPTION = re.compile(r"^(?:[a-z_]\w*\.)*[A-Z]\w*(?:Error|Exception): .*$", re.MULTILINE)

IDEMPOTENCY = "Idempotency-Key" in (REPO / "app" / "api" / "plans.py").read_text()


class Replica(WaitrServe):
    """One `waitr serve` child process."""

    def exceptions(self) -> Counter:
        """The exceptions its log reports (the last line of each traceback), counted."""
        return Counter(EXCEPTION.findall(self.log.read_text(errors="replace")))


def replica_env(store_url: str, database_url: str, folder: Path) -> dict[str, str]:
    """A replica's environment: none of the caller's WAITR_* settings, uploads in folder."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAITR_")}
    return {
        **env,
        "WAITR_STORE_URL": store_url,
        "WAITR_DATABASE_URL": database_url,
        # Each replica clears stale uploads at start: never the developer's ./var/uploads.
        "WAITR_INGEST_UPLOAD_DIR": str(folder / "uploads"),
        "WAITR_DEMO_DIR": str(folder / "demo"),
        "WAITR_ACCESS_LOG": "false",
        "WAITR_LOG_LEVEL": "WARNING",
    }


@contextmanager
def replicas(count: int, store_url: str, database_url: str, folder: Path) -> Iterator[list]:
    """count `waitr serve` processes started together; yielded once each answers /healthz."""
    env = replica_env(store_url, database_url, folder)
    with ExitStack() as stack:
        started = []
        for i in range(count):
            replica = Replica(env, folder / f"replica-{i}.log", timeout_s=120)
            # Registered at once, so a failure further on still stops every child.
            stack.callback(replica.stop)
            started.append(replica.spawn())
        for replica in started:
            replica.wait_until_up()
        yield started


@pytest.fixture
def graph(ingested_kg, tmp_path) -> Iterator[OxigraphServer]:
    """`oxigraph serve` over a fresh copy of the ingested store."""
    copy = tmp_path / "kg-copy"
    shutil.copytree(ingested_kg, copy)
    with OxigraphServer(copy) as server:
        yield server


def scalar(engine: sa.Engine, query, **params) -> int:
    """One number from the database."""
    with engine.connect() as conn:
        return int(conn.execute(query, params).scalar_one())


def held_reservations(engine: sa.Engine) -> dict[str, str]:
    """The held reservations in the database: id -> plan_id."""
    query = sa.text("SELECT id, plan_id FROM reservation WHERE status = 'held'")
    with engine.connect() as conn:
        return dict(conn.execute(query).all())


def reservations(engine: sa.Engine) -> dict[str, tuple[str, str]]:
    """Every reservation in the database: id -> (plan_id, status)."""
    query = sa.text("SELECT id, plan_id, status FROM reservation")
    with engine.connect() as conn:
        return {r.id: (r.plan_id, r.status) for r in conn.execute(query)}


def plan_statuses(engine: sa.Engine) -> dict[str, str]:
    """Every plan in the database: id -> status."""
    with engine.connect() as conn:
        return dict(conn.execute(sa.text("SELECT id, status FROM plan")).all())


def plans_of_agents(engine: sa.Engine, agent_ids: list[str]) -> set[str]:
    """The plans that have a step of any of these agents."""
    query = sa.text("SELECT DISTINCT plan_id FROM plan_step WHERE agent_id IN :ids").bindparams(
        sa.bindparam("ids", expanding=True)
    )
    with engine.connect() as conn:
        return set(conn.execute(query, {"ids": agent_ids}).scalars())


def assert_consistent(engine: sa.Engine) -> None:
    """No double booking, no hold without an active plan, no active plan without holds."""
    assert scalar(engine, OVERLAPS, now=utcnow()) == 0
    assert scalar(engine, ORPHAN_HOLDS) == 0
    assert scalar(engine, BARE_PLANS) == 0


def top_waypoints(url: str) -> list[dict]:
    """The data set's top waypoints in rank order, through a replica's SPARQL endpoint."""
    r = httpx.get(url + "/sparql", params={"query": TOP}, timeout=60)
    assert r.status_code == 200, r.text
    return [
        {"lat": float(b["lat"]["value"]), "lon": float(b["lon"]["value"])}
        for b in r.json()["results"]["bindings"]
    ]


def closest_km(positions: list[dict]) -> float:
    """The distance between the two closest positions."""
    return min(
        float(haversine_km(a["lat"], a["lon"], b["lat"], b["lon"]))
        for i, a in enumerate(positions)
        for b in positions[i + 1 :]
    )


def far_from(tops: list[dict], contended: list[dict]) -> dict:
    """The top waypoint farthest from every contended one: its frame-0 nodes are all free."""

    def nearest(p: dict) -> float:
        return min(closest_km([p, c]) for c in contended)

    return max(tops, key=nearest)


def plan_body(prefix: str, positions: list[dict], **extra) -> dict:
    """A plan request for one agent per position, named prefix-0, prefix-1, ..."""
    agents = [
        {"id": f"{prefix}-{i}", "position": {"lat": p["lat"], "lon": p["lon"]}, "speed_mps": 1.0}
        for i, p in enumerate(positions)
    ]
    return {"agents": agents, "horizon": HORIZON, **extra}


def check_refusal(r: httpx.Response) -> tuple[int, str]:
    """A refused plan's status and code, asserting it is one contention explains."""
    assert r.headers["content-type"].startswith("application/json"), r.text
    error = r.json()["error"]
    assert set(error) == {"code", "message", "details"}, error
    key = (r.status_code, error["code"])
    assert key in REFUSALS, r.text
    return key


def check_created(r: httpx.Response) -> dict:
    """A 201's plan, asserting that it holds every step of every agent."""
    plan = r.json()
    assert plan["status"] == "active" and len(plan["agents"]) == AGENTS, r.text
    assert len(plan["reservations"]) == HOLDS_PER_PLAN, r.text
    for held in plan["reservations"]:
        assert held["plan_id"] == plan["id"] and held["status"] == "held", r.text
    return plan


@dataclass
class Burst:
    """What the clients of a burst got back."""

    created: list[dict] = field(default_factory=list)
    refused: Counter = field(default_factory=Counter)
    server_errors: list[str] = field(default_factory=list)  # bodies of 5xx answers
    unreachable: int = 0  # connection refused: the request never reached a server
    cut_off: int = 0  # the connection broke after the request may have been sent
    deleted: set[str] = field(default_factory=set)  # plans released by their client


def burst(urls, positions, *, requests_each=None, until=None, churn=False, into=None) -> Burst:
    """CLIENTS threads posting plans round-robin over urls, each from its own httpx client.

    requests_each: how many each client posts; until: a threading.Event that stops them
    instead (then connection errors are counted, not raised). churn: each client deletes
    every plan it got straight away, so that the waypoints never run out. into: the Burst
    to fill as answers come (for a caller that watches it), a new one if None.
    """
    result = into if into is not None else Burst()
    lock = threading.Lock()
    failures: list[BaseException] = []
    # Every client starts together, so the first plans race for the same nodes.
    gate = threading.Barrier(CLIENTS)

    def more(n: int) -> bool:
        return not until.is_set() if until is not None else n < requests_each

    def client(k: int) -> None:
        rng = random.Random(k)
        with httpx.Client(timeout=60) as http:
            gate.wait()
            n = 0
            while more(n):
                url = urls[(k + n) % len(urls)]
                body = plan_body(f"c{k}-{n}", rng.sample(positions, AGENTS))
                n += 1
                try:
                    r = http.post(url + "/v1/plans", json=body)
                except httpx.ConnectError:
                    if until is None:
                        raise
                    with lock:
                        result.unreachable += 1
                    continue
                except httpx.TransportError:
                    if until is None:
                        raise
                    with lock:
                        result.cut_off += 1
                    continue
                if r.status_code >= 500:
                    # Never legitimate; collected, so the test can show the replicas' logs.
                    with lock:
                        result.server_errors.append(f"{r.status_code} {r.text}")
                    continue
                if r.status_code != 201:
                    key = check_refusal(r)
                    with lock:
                        result.refused[key] += 1
                    continue
                plan = check_created(r)
                with lock:
                    result.created.append(plan)
                if churn:
                    try:
                        gone = http.delete(f"{url}/v1/plans/{plan['id']}")
                    except httpx.TransportError:
                        continue  # the replica died: the plan stays as it was, or released
                    assert gone.status_code == 204, gone.text
                    with lock:
                        result.deleted.add(plan["id"])

    def run(k: int) -> None:
        try:
            client(k)
        except BaseException as exc:  # re-raised in the test's thread below
            failures.append(exc)
            gate.abort()

    threads = [threading.Thread(target=run, args=(k,)) for k in range(CLIENTS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if failures:
        raise failures[0]
    return result


def test_two_replicas_never_double_book_under_contention(graph, database, tmp_path):
    """Two replicas, 8 clients, 200 plans on the same few waypoints: no overlap, nothing lost."""
    url, engine = database
    with replicas(2, graph.url, url, tmp_path) as running:
        urls = [r.url for r in running]
        contended = top_waypoints(urls[0])[:CONTENDED]
        # Far apart, so that only other plans' holds can crowd an agent's start (REFUSALS).
        assert closest_km(contended) > 2 * SNAP_KM
        # No deletes: the holds pile up until the waypoints run out.
        got = burst(urls, contended, requests_each=200 // CLIENTS)
        failures = [r.exceptions() for r in running]

    assert not got.server_errors, (got.server_errors[:3], failures)
    assert failures == [Counter(), Counter()]
    assert len(got.created) + sum(got.refused.values()) == 200
    assert got.created, got.refused
    # Contention was real: some plans were refused because others held the waypoints.
    assert got.refused, "no request was refused: the clients did not contend"
    # What the clients were told holds together: no node is held twice in one frame.
    pairs = [(r["waypoint"], r["start"]) for p in got.created for r in p["reservations"]]
    assert len(pairs) == len(set(pairs))

    assert_consistent(engine)
    held = held_reservations(engine)
    statuses = plan_statuses(engine)
    for plan in got.created:
        assert statuses[plan["id"]] == "active"
        for r in plan["reservations"]:
            assert held.get(r["id"]) == plan["id"], r
    # And nothing is held that no client was told about.
    assert len(held) == sum(len(p["reservations"]) for p in got.created)
    assert set(statuses) == {p["id"] for p in got.created}


def test_a_replica_killed_mid_burst_leaves_whole_plans(graph, database, tmp_path):
    """SIGKILL one of two replicas while clients post and delete: every plan is all or nothing."""
    url, engine = database
    with replicas(2, graph.url, url, tmp_path) as running:
        urls = [r.url for r in running]
        tops = top_waypoints(urls[0])
        contended = tops[:CONTENDED]
        done = threading.Event()
        with ThreadPoolExecutor(1) as pool:
            # Clients delete what they get, so that plans are being held and released when
            # the kill lands, and the waypoints never run out.
            got = Burst()
            clients = pool.submit(burst, urls, contended, until=done, churn=True, into=got)
            try:
                time.sleep(1.5)
                os.kill(running[1].process.pid, signal.SIGKILL)
                # The clients go on until one has found the replica dead (on a loaded machine
                # each may wait seconds on the survivor first): the kill lands mid-burst.
                deadline = time.monotonic() + 60
                while got.unreachable == 0 and time.monotonic() < deadline:
                    time.sleep(0.1)
            finally:
                done.set()
            clients.result()
        assert running[1].process.wait(timeout=10) == -signal.SIGKILL
        # The clients kept sending to the dead replica: refused connections, not failures.
        assert got.unreachable > 0
        survivor = running[0]
        fresh = httpx.post(
            survivor.url + "/v1/plans",
            json=plan_body("fresh", [far_from(tops, contended)]),
            timeout=60,
        )
        assert fresh.status_code == 201, fresh.text
        fresh = fresh.json()
        failures = [r.exceptions() for r in running]

    assert not got.server_errors, (got.server_errors[:3], failures)
    assert failures == [Counter(), Counter()]
    assert got.created, got.refused
    assert_consistent(engine)
    statuses = plan_statuses(engine)
    rows = reservations(engine)
    by_plan: dict[str, list[str]] = {}
    for plan_id, status in rows.values():
        by_plan.setdefault(plan_id, []).append(status)
    for plan in got.created:
        assert plan["id"] in statuses
        for r in plan["reservations"]:
            assert rows[r["id"]][0] == plan["id"]
        if plan["id"] in got.deleted:
            assert statuses[plan["id"]] == "released"
    # All or nothing: an active plan holds every reservation it has, a released one none.
    for plan_id, status in statuses.items():
        if plan_id == fresh["id"]:
            continue
        kept = "held" if status == "active" else "released"
        assert by_plan.get(plan_id) == [kept] * HOLDS_PER_PLAN, (plan_id, status)
    # A plan the killed replica committed without answering can only come from a request cut
    # off mid-flight.
    unheard = set(statuses) - {p["id"] for p in got.created} - {fresh["id"]}
    assert len(unheard) <= got.cut_off, (unheard, got.cut_off)


def send_and_hang_up(url: str, body: dict, headers: dict[str, str] | None = None) -> None:
    """Send a whole POST /v1/plans on a raw socket and close it without reading the answer."""
    host, port = url.removeprefix("http://").split(":")
    payload = json.dumps(body).encode()
    lines = [
        "POST /v1/plans HTTP/1.1",
        f"Host: {host}:{port}",
        "Content-Type: application/json",
        f"Content-Length: {len(payload)}",
        *(f"{k}: {v}" for k, v in (headers or {}).items()),
    ]
    request = ("\r\n".join(lines) + "\r\n\r\n").encode() + payload
    with socket.create_connection((host, int(port))) as sock:
        sock.sendall(request)


def wait_until_idle(url: str) -> list[dict]:
    """Poll GET /v1/reservations until its answer stays the same for IDLE_S; that answer."""
    deadline = time.monotonic() + 60
    last, since = None, time.monotonic()
    while time.monotonic() < deadline:
        r = httpx.get(url + "/v1/reservations", timeout=30)
        assert r.status_code == 200, r.text
        now = r.json()
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= IDLE_S:
            return now
        time.sleep(0.1)
    raise AssertionError("the replica's reservations kept changing for a minute")


def warm_up(url: str, positions: list[dict]) -> None:
    """Plan once from the same positions and release it, so the next plan hits a warm cache."""
    r = httpx.post(url + "/v1/plans", json=plan_body("warm", positions), timeout=60)
    assert r.status_code == 201, r.text
    assert httpx.delete(f"{url}/v1/plans/{r.json()['id']}").status_code == 204


def test_a_client_hanging_up_mid_request_leaves_no_partial_plan(graph, database, tmp_path):
    """A POST whose client closes the socket at once: no plan, or one plan with all its holds."""
    url, engine = database
    with replicas(1, graph.url, url, tmp_path) as (replica,):
        tops = top_waypoints(replica.url)
        warm_up(replica.url, tops[:AGENTS])
        body = plan_body("gone", tops[:AGENTS])
        send_and_hang_up(replica.url, body)
        listed = wait_until_idle(replica.url)

        stored = plans_of_agents(engine, [a["id"] for a in body["agents"]])
        assert len(stored) <= 1, stored
        held = held_reservations(engine)
        if stored:
            (plan_id,) = stored
            plan = httpx.get(replica.url + f"/v1/plans/{plan_id}").json()
            assert plan["status"] == "active"
            assert {r["status"] for r in plan["reservations"]} == {"held"}
            assert {r["id"] for r in plan["reservations"]} == set(held)
            assert set(held.values()) == {plan_id} and len(held) == HOLDS_PER_PLAN
        else:
            assert held == {}
        # The API says what the database says.
        assert {r["id"] for r in listed if r["status"] == "held"} == set(held)
        assert_consistent(engine)
        # The service takes the next request as usual.
        again = httpx.post(replica.url + "/v1/plans", json=plan_body("next", tops[3:4]))
        assert again.status_code == 201, again.text
        assert replica.exceptions() == Counter(), replica.tail()


@pytest.mark.skipif(
    not IDEMPOTENCY,
    reason="POST /v1/plans takes no Idempotency-Key header yet (not in app/api/plans.py)",
)
def test_a_keyed_retry_after_a_hang_up_holds_one_plan(graph, database, tmp_path):
    """Hang up on a keyed POST, retry it with the key: one plan, its holds and nothing more."""
    url, engine = database
    with replicas(1, graph.url, url, tmp_path) as (replica,):
        tops = top_waypoints(replica.url)
        warm_up(replica.url, tops[:AGENTS])
        body = plan_body("keyed", tops[:AGENTS])
        key = {"Idempotency-Key": "replicas-test-retry-1"}
        send_and_hang_up(replica.url, body, key)
        # The retry may arrive while the first request is still being planned.
        retry = httpx.post(replica.url + "/v1/plans", json=body, headers=key, timeout=60)
        assert retry.status_code == 201, retry.text
        plan = retry.json()
        wait_until_idle(replica.url)

        agent_ids = [a["id"] for a in body["agents"]]
        assert plans_of_agents(engine, agent_ids) == {plan["id"]}
        held = held_reservations(engine)
        assert held == {r["id"]: plan["id"] for r in plan["reservations"]}
        assert len(held) == HOLDS_PER_PLAN
        # Once more with the same key and body: the same plan, nothing more held.
        again = httpx.post(replica.url + "/v1/plans", json=body, headers=key, timeout=60)
        assert again.status_code == 201, again.text
        assert again.json()["id"] == plan["id"]
        # The same key on another request is refused.
        other = httpx.post(
            replica.url + "/v1/plans", json={**body, "horizon": HORIZON + 1}, headers=key
        )
        assert other.status_code == 422, other.text
        assert other.json()["error"]["code"] == "invalid_request", other.text
        assert held_reservations(engine) == held
        assert plans_of_agents(engine, agent_ids) == {plan["id"]}
        assert_consistent(engine)
