"""`waitr serve` killed (SIGKILL) mid-ingest, mid-plan-commit and mid-SPARQL-update loses nothing.

Real processes only: `waitr serve` on an on-disk store (oxigraph:DIR) and a database (a SQLite
file, and PostgreSQL with WAITR_TEST_DATABASE_URL set), killed while clients talk to it, then
started again on the same store and database. After each restart the store opens, /readyz
answers, what was acknowledged is there and what was cut off is wholly there or wholly absent.
"""

import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
import sqlalchemy as sa

from app.db import session_factory, utcnow
from app.ingest.job_store import (
    claim_job,
    create_job,
    fail_jobs_of_dead_workers,
    get_job,
    update_job,
)
from app.ingest.worker_identity import this_worker, worker_is_dead
from app.kg.namespace import WAITR, graph_iri, iri
from tests.api.test_replicas import BARE_PLANS, ORPHAN_HOLDS, OVERLAPS, replica_env, scalar
from tests.conftest import REPO, run_waitr
from tests.db_helpers import sqlite_url
from tests.harness import WaitrServe

pytestmark = pytest.mark.process

# Every named graph and its size: what an interrupted write must leave as it was.
GRAPH_SIZES = "SELECT ?g (COUNT(*) AS ?n) WHERE { GRAPH ?g { ?s ?p ?o } } GROUP BY ?g"

# Plans that lack a reservation of one of their steps (each step holds its node): half plans.
PARTIAL_PLANS = sa.text(
    "SELECT count(*) FROM plan p WHERE (SELECT count(*) FROM plan_step s WHERE s.plan_id = p.id)"
    " <> (SELECT count(*) FROM reservation r WHERE r.plan_id = p.id)"
)

# Plans whose graph may not show their latest revision yet (the sweep heals them).
BEHIND = sa.text(
    "SELECT count(*) FROM plan WHERE graph_revision IS NULL OR graph_revision <> revision"
)

START_TIMEOUT_S = 120
WAIT_TIMEOUT_S = 180


class Service(WaitrServe):
    """`waitr serve` over one store and database: started, killed and started again."""

    def __init__(self, env: dict[str, str], folder: Path) -> None:
        super().__init__(env, folder / "serve.log", ready_path="/readyz", timeout_s=START_TIMEOUT_S)
        self.folder = folder

    def kill(self) -> int:
        """SIGKILL the server and reap it."""
        status = super().kill()
        assert status == -signal.SIGKILL, self.tail()
        return status


@contextmanager
def service_over_copy(ingested_kg: Path, database_url: str, folder: Path) -> Iterator[Service]:
    """A service (not started) over a fresh on-disk copy of the ingested store."""
    store = folder / "kg"
    shutil.copytree(ingested_kg, store)
    server = Service(replica_env(f"oxigraph:{store}", database_url, folder), folder)
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def service(ingested_kg, database, tmp_path) -> Iterator[Service]:
    """A service over a copy of the ingested store, on SQLite and on PostgreSQL."""
    with service_over_copy(ingested_kg, database[0], tmp_path) as server:
        yield server


@pytest.fixture
def sqlite_service(ingested_kg, tmp_path) -> Iterator[Service]:
    """A service over a copy of the ingested store, on SQLite only (for store-only checks)."""
    with service_over_copy(ingested_kg, sqlite_url(tmp_path), tmp_path) as server:
        yield server


@pytest.fixture(scope="module")
def big_source(tmp_path_factory) -> Path:
    """Two days of the whole Gulf, made by `waitr synth`: its ingest runs for a few seconds."""
    path = tmp_path_factory.mktemp("gulf") / "gulf.nc"
    done = run_waitr("synth", path, "--seed", "5", "--frames", "2")
    assert done.returncode == 0, done.stderr
    return path


def wait_for(what: str, check: Callable[[], object], timeout_s: float = WAIT_TIMEOUT_S):
    """Poll check until it returns something truthy; that value (fail after timeout_s)."""
    deadline = time.monotonic() + timeout_s
    while not (value := check()):
        assert time.monotonic() < deadline, f"waited {timeout_s:g} s for {what}"
        time.sleep(0.02)
    return value


def graph_sizes(url: str) -> dict[str, int]:
    """Every named graph of the store and its number of triples, through /sparql."""
    r = httpx.get(url + "/sparql", params={"query": GRAPH_SIZES}, timeout=60)
    assert r.status_code == 200, r.text
    rows = r.json()["results"]["bindings"]
    return {row["g"]["value"]: int(row["n"]["value"]) for row in rows}


def job(url: str, job_id: str) -> dict:
    """GET /v1/ingest/{id}."""
    r = httpx.get(f"{url}/v1/ingest/{job_id}", timeout=30)
    assert r.status_code == 200, r.text
    return r.json()


# --- 1. ingest ------------------------------------------------------------------------------


@pytest.mark.slow
def test_a_service_killed_mid_ingest_keeps_its_graph_and_fails_the_job(service, big_source):
    """Killed while its graphs are being loaded: the graph is as before, the job failed."""
    # The default stale time (60 s): a restarted service on the same host must not need it.
    service.env.pop("WAITR_INGEST_STALE_AFTER_S", None)
    service.start()
    before = graph_sizes(service.url)
    body = {"source": str(big_source), "dataset": "gulf"}
    posted = httpx.post(service.url + "/v1/ingest", json=body, timeout=30)
    assert posted.status_code == 202, posted.text
    job_id = posted.json()["id"]

    # Killed in the write stage (progress 0.65 on), when graphs are loaded ahead of the commit;
    # before 0.95, the last graph's load, so the commit is a whole graph load away.
    def writing() -> dict | None:
        seen = job(service.url, job_id)
        assert seen["status"] in ("queued", "running"), (seen, service.tail())
        return seen if seen["status"] == "running" and seen["progress"] >= 0.65 else None

    progress = wait_for("the job's write stage", writing)["progress"]
    service.kill()
    assert progress < 0.95, "the job was about to commit: make the source bigger"

    service.start()
    after = graph_sizes(service.url)
    assert after == before, {g: n for g, n in after.items() if before.get(g) != n}
    # A job of the dead process on this host is failed at start-up, not after its heartbeat
    # goes stale.
    failed = job(service.url, job_id)
    assert failed["status"] == "failed", failed
    assert failed["error"].startswith("interrupted"), failed
    assert failed["finished_at"] is not None

    again = httpx.post(service.url + "/v1/ingest", json=body, timeout=30)
    assert again.status_code == 202, again.text
    again_id = again.json()["id"]

    def finished() -> dict | None:
        seen = job(service.url, again_id)
        return seen if seen["status"] in ("succeeded", "failed") else None

    done = wait_for("the second ingest", finished)
    assert done["status"] == "succeeded", (done, service.tail())
    grown = graph_sizes(service.url)
    assert set(grown) > set(before)
    assert not [g for g in grown if "/graph/journal/" in g]
    # The first job stays failed: its data came in by the second.
    assert job(service.url, job_id)["status"] == "failed"


WHO_AM_I = "from app.ingest.worker_identity import this_worker; print(this_worker(), flush=True)"


def worker_of(process: subprocess.Popen) -> str:
    """The worker identity a child running WHO_AM_I prints."""
    return process.stdout.readline().strip()


def test_only_jobs_of_ended_workers_on_this_host_fail_at_once(database):
    """A job whose worker process has ended fails; live, foreign and unknown workers keep theirs."""
    _, engine = database
    sessions = session_factory(engine)
    python = [sys.executable, "-c"]
    ended = subprocess.Popen([*python, WHO_AM_I], cwd=REPO, stdout=subprocess.PIPE, text=True)
    # Alive until its stdin closes.
    alive = subprocess.Popen(
        [*python, WHO_AM_I + "; import sys; sys.stdin.read()"],
        cwd=REPO,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        dead_worker, live_worker = worker_of(ended), worker_of(alive)
        assert ended.wait(timeout=60) == 0
        me = this_worker()
        assert me and dead_worker and live_worker
        elsewhere = "elsewhere " + " ".join(dead_worker.split(" ")[1:])
        workers = {
            "dead": dead_worker,
            "dead-running": dead_worker,
            "dead-succeeded": dead_worker,
            "alive": live_worker,
            "me": me,
            "elsewhere": elsewhere,
            "unknown": None,
        }
        with sessions() as session:
            ids = {
                name: create_job(session=session, source=name, worker=worker).id
                for name, worker in workers.items()
            }
            claim_job(session=session, job_id=ids["dead-running"])
            update_job(session=session, job_id=ids["dead-succeeded"], status="succeeded")
            assert fail_jobs_of_dead_workers(session=session, is_dead=worker_is_dead) == 2
            # Once failed, they are not failed again.
            assert fail_jobs_of_dead_workers(session=session, is_dead=worker_is_dead) == 0
            jobs = {name: get_job(session=session, job_id=i) for name, i in ids.items()}
    finally:
        alive.stdin.close()
        alive.wait(timeout=60)
    assert {name for name, j in jobs.items() if j.status == "failed"} == {"dead", "dead-running"}
    assert jobs["dead"].error.startswith("interrupted") and jobs["dead"].finished_at
    assert jobs["dead-succeeded"].status == "succeeded"
    assert {jobs[name].status for name in ("alive", "me", "elsewhere", "unknown")} == {"queued"}


# --- 2. plan commits ------------------------------------------------------------------------

TOP = (
    "PREFIX waitr: <https://w3id.org/waitr/ont#> SELECT ?lat ?lon WHERE { "
    "?w a waitr:Waypoint ; waitr:rank ?r ; waitr:lat ?lat ; waitr:lon ?lon } ORDER BY ?r LIMIT 12"
)
PLAN_CLIENTS = 6
HORIZON = 2
ROUNDS = 3
# Which graph each reservation's copy lives in, and the status it shows.
PLAN_GRAPHS = (
    f"SELECT ?g ?r ?status WHERE {{ GRAPH ?g {{ ?r <{WAITR.forPlan}> ?p ; "
    f'<{WAITR.status}> ?status }} FILTER(STRSTARTS(STR(?g), "{graph_iri("plan", "")}")) }}'
)


@dataclass
class Outcomes:
    """What the plan clients were told."""

    created: dict[str, dict] = field(default_factory=dict)  # plan id -> its 201 body
    deleted: set[str] = field(default_factory=set)  # plans whose DELETE got 204
    deleting: set[str] = field(default_factory=set)  # plans whose DELETE was cut off
    refused: int = 0  # 409: others held the waypoints
    cut_off: int = 0  # POSTs whose connection broke: committed or not, unknown
    server_errors: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)


def top_positions(url: str) -> list[dict]:
    """The data set's top waypoints as positions."""
    r = httpx.get(url + "/sparql", params={"query": TOP}, timeout=60)
    assert r.status_code == 200, r.text
    rows = r.json()["results"]["bindings"]
    return [{"lat": float(b["lat"]["value"]), "lon": float(b["lon"]["value"])} for b in rows]


def post_plans(url: str, positions: list[dict], got: Outcomes, stop: threading.Event, k: int):
    """One client: plans of one or two agents until stop, deleting about a third of them."""
    rng = random.Random(k)
    with httpx.Client(timeout=120) as http:
        n = 0
        while not stop.is_set():
            n += 1
            agents = [
                {"id": f"c{k}-{n}-{i}", "position": p, "speed_mps": 1.0}
                for i, p in enumerate(rng.sample(positions, rng.choice((1, 2))))
            ]
            try:
                r = http.post(url + "/v1/plans", json={"agents": agents, "horizon": HORIZON})
            except httpx.TransportError:
                with got.lock:
                    got.cut_off += 1
                return  # the server is gone
            with got.lock:
                if r.status_code == 201:
                    got.created[r.json()["id"]] = r.json()
                elif r.status_code == 409:
                    got.refused += 1
                else:
                    got.server_errors.append(f"{r.status_code} {r.text}")
            if r.status_code != 201 or rng.random() >= 1 / 3:
                continue
            plan_id = r.json()["id"]
            try:
                gone = http.delete(f"{url}/v1/plans/{plan_id}")
            except httpx.TransportError:
                with got.lock:
                    got.deleting.add(plan_id)
                return
            with got.lock:
                if gone.status_code == 204:
                    got.deleted.add(plan_id)
                else:
                    got.server_errors.append(f"DELETE {gone.status_code} {gone.text}")


def check_plans(service: Service, engine: sa.Engine, got: Outcomes) -> None:
    """Every acknowledged plan whole, no hold without its plan, no plan without its holds."""
    assert scalar(engine, OVERLAPS, now=utcnow()) == 0
    assert scalar(engine, ORPHAN_HOLDS) == 0
    assert scalar(engine, BARE_PLANS) == 0
    assert scalar(engine, PARTIAL_PLANS) == 0
    with engine.connect() as conn:
        stored = set(conn.execute(sa.text("SELECT id FROM plan")).scalars())
    # A plan committed without an answer can only come from a request the kill cut off.
    assert got.created.keys() <= stored
    assert len(stored - got.created.keys()) <= got.cut_off
    with httpx.Client(timeout=60) as http:
        for plan_id, created in got.created.items():
            r = http.get(f"{service.url}/v1/plans/{plan_id}")
            assert r.status_code == 200, r.text
            plan = r.json()
            if plan_id in got.deleted:
                expected = {"released"}
            elif plan_id in got.deleting:
                # Killed mid-delete: released, or not, but wholly either way.
                expected = {"active", "released"}
            else:
                expected = {"active"}
            assert plan["status"] in expected, plan
            statuses = {x["id"]: x["status"] for x in plan["reservations"]}
            assert set(statuses) == {x["id"] for x in created["reservations"]}, plan
            kept = "held" if plan["status"] == "active" else "released"
            assert set(statuses.values()) == {kept}, plan


def check_plan_graphs(service: Service, engine: sa.Engine) -> None:
    """Once the sweep has healed them, each plan graph shows what the database holds."""
    wait_for("the plan graphs to catch up", lambda: scalar(engine, BEHIND) == 0)
    query = sa.text("SELECT id, plan_id, status FROM reservation")
    with engine.connect() as conn:
        rows = conn.execute(query).all()
    in_database: dict[str, dict[str, str]] = {}
    for r in rows:
        in_database.setdefault(graph_iri("plan", r.plan_id), {})[iri("reservation", r.id)] = (
            r.status
        )
    r = httpx.get(service.url + "/sparql", params={"query": PLAN_GRAPHS}, timeout=60)
    assert r.status_code == 200, r.text
    in_graphs: dict[str, dict[str, str]] = {}
    for b in r.json()["results"]["bindings"]:
        in_graphs.setdefault(b["g"]["value"], {})[b["r"]["value"]] = b["status"]["value"]
    assert in_graphs == in_database


@pytest.mark.slow
def test_plans_committed_before_a_kill_survive_it_whole(service, database):
    """Clients post and delete plans; the server is killed three times mid-stream."""
    _, engine = database
    service.env["WAITR_RESERVATION_SWEEP_S"] = "0.5"
    rng = random.Random(7)
    got = Outcomes()
    service.start()
    positions = top_positions(service.url)
    for round_ in range(ROUNDS):
        stop = threading.Event()
        seen = len(got.created)
        with ThreadPoolExecutor(PLAN_CLIENTS) as pool:
            clients = [
                pool.submit(post_plans, service.url, positions, got, stop, 100 * round_ + k)
                for k in range(PLAN_CLIENTS)
            ]
            try:
                # A few plans made in this round, then the kill at a random moment, with every
                # client's request in flight or on its way.
                wait_for("plans in this round", lambda seen=seen: len(got.created) >= seen + 3)
                time.sleep(rng.uniform(0.0, 1.5))
                service.kill()
            finally:
                stop.set()
            for client in clients:
                client.result()
        assert not got.server_errors, (got.server_errors[:3], service.tail())
        service.start()
        check_plans(service, engine, got)
    # Every kill cut requests off.
    assert got.cut_off + len(got.deleting) >= ROUNDS, got
    check_plan_graphs(service, engine)
    # The service plans as before.
    last = httpx.post(
        service.url + "/v1/plans",
        json={"agents": [{"id": "after", "position": positions[-1], "speed_mps": 1.0}]},
        timeout=120,
    )
    assert last.status_code in (201, 409), last.text


# --- 3. SPARQL updates ------------------------------------------------------------------------

TRIPLES_PER_UPDATE = 20_000
UPDATE_CLIENTS = 2
MARKER = "https://example.org/crash/"


def batch_update(marker: str) -> str:
    """INSERT DATA of TRIPLES_PER_UPDATE triples into the marker's own graph."""
    lines = "\n".join(f"<{marker}/s{i}> <{MARKER}value> {i} ." for i in range(TRIPLES_PER_UPDATE))
    return f"INSERT DATA {{ GRAPH <{marker}> {{\n{lines}\n}} }}"


def post_updates(url: str, k: int, stop: threading.Event, acked: list, cut_off: list) -> None:
    """One client: numbered updates until stop or until the server goes away."""
    with httpx.Client(timeout=120) as http:
        n = 0
        while not stop.is_set():
            marker = f"{MARKER}{k}/{n}"
            n += 1
            try:
                r = http.post(
                    url + "/sparql",
                    content=batch_update(marker),
                    headers={"content-type": "application/sparql-update"},
                )
            except httpx.TransportError:
                cut_off.append(marker)
                return
            assert r.status_code == 204, r.text
            acked.append(marker)


@pytest.mark.slow
def test_sparql_updates_are_whole_or_absent_after_a_kill(sqlite_service):
    """Clients post big INSERT DATA updates; the kill keeps each whole or leaves it out."""
    sqlite_service.env.update(
        {"WAITR_SPARQL_MAX_QUERY_CHARS": "4000000", "WAITR_MAX_BODY_KB": "8192"}
    )
    sqlite_service.start()
    acked: list[str] = []
    cut_off: list[str] = []
    stop = threading.Event()
    with ThreadPoolExecutor(UPDATE_CLIENTS) as pool:
        clients = [
            pool.submit(post_updates, sqlite_service.url, k, stop, acked, cut_off)
            for k in range(UPDATE_CLIENTS)
        ]
        try:
            wait_for("a few updates", lambda: len(acked) >= 3)
            time.sleep(random.Random(11).uniform(0.0, 1.0))
            sqlite_service.kill()
        finally:
            stop.set()
        for client in clients:
            client.result()
    assert cut_off, "no update was cut off by the kill"

    sqlite_service.start()
    sizes = {g: n for g, n in graph_sizes(sqlite_service.url).items() if g.startswith(MARKER)}
    for marker in acked:
        assert sizes.get(marker) == TRIPLES_PER_UPDATE, marker
    for marker in cut_off:
        assert sizes.get(marker, 0) in (0, TRIPLES_PER_UPDATE), (marker, sizes.get(marker))
    assert set(sizes) <= set(acked) | set(cut_off)
    # And the store takes writes again.
    r = httpx.post(
        sqlite_service.url + "/sparql",
        content=batch_update(f"{MARKER}after"),
        headers={"content-type": "application/sparql-update"},
        timeout=120,
    )
    assert r.status_code == 204, r.text
    assert graph_sizes(sqlite_service.url)[f"{MARKER}after"] == TRIPLES_PER_UPDATE
