"""/metrics through live servers: exact deltas of the counters each kind of work moves."""

import os
import shutil
import subprocess
from collections import Counter

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from app.planning.models import PlanRequest
from tests.api.test_auth import bearer, make_key
from tests.api.test_ingest_jobs import upload, wait_for
from tests.api.test_plan_conflicts import RivalBetween
from tests.api.test_plans import agents, top_waypoints
from tests.api.test_sparql import ENDLESS
from tests.conftest import make_settings
from tests.harness import running
from tests.readme import blocks, substitute

COUNT_FRAMES = (
    "PREFIX waitr: <https://w3id.org/waitr/ont#> "
    "SELECT (COUNT(?f) AS ?n) WHERE { ?f a waitr:TimeFrame }"
)
# The README's Monitoring commands are tagged with this file.
README_ADDRESS = "http://127.0.0.1:8000"


def readme_command(url: str, *, keyed: bool) -> str:
    """The README's command for an open (or a keyed) service, pointed at url."""
    texts = substitute(blocks("tests/api/test_metrics.py"), {README_ADDRESS: url})
    (command,) = [text for text in texts if ("Bearer" in text) == keyed]
    return command


def run_shell(command: str, **env) -> subprocess.CompletedProcess:
    """Run a README command as a reader's shell does (pipefail: curl's failure counts)."""
    return subprocess.run(
        ["bash", "-c", "set -euo pipefail\n" + command],
        capture_output=True,
        text=True,
        env={**os.environ, **env},
    )


def scrape(url: str, headers: dict | None = None) -> Counter:
    """Every sample of /metrics, keyed by (sample name, sorted label pairs)."""
    r = httpx.get(url + "/metrics", headers=headers or {})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "text/plain; version=0.0.4; charset=utf-8"
    samples = Counter()
    for family in text_string_to_metric_families(r.text):
        for s in family.samples:
            samples[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return samples


def key(name: str, **labels) -> tuple:
    """The key of one sample in what scrape returns."""
    return (name, tuple(sorted(labels.items())))


def delta(before: Counter, after: Counter, name: str, **labels) -> float:
    """How much one sample grew between two scrapes (absent: zero)."""
    return after[key(name, **labels)] - before[key(name, **labels)]


@pytest.fixture(scope="module")
def server(tmp_path_factory, ingested_kg):
    """One live server over a copy of the ingested store (embedded, SQLite)."""
    folder = tmp_path_factory.mktemp("metrics")
    shutil.copytree(ingested_kg, folder / "kg")
    with running(make_settings(folder), "embedded") as live_server:
        yield live_server


def test_a_request_counts_once_under_its_route_template_and_status(server):
    url = server.url
    before = scrape(url)
    assert httpx.get(url + "/healthz").status_code == 200
    for plan_id in ("nope-1", "nope-2"):
        assert httpx.get(f"{url}/v1/plans/{plan_id}").status_code == 404
    assert httpx.put(url + "/v1/plans/x").status_code == 405
    assert httpx.get(url + "/no/such/path").status_code == 404
    # A method outside the usual ones counts as "other": made-up methods add no series.
    assert httpx.request("PROPFIND", url + "/healthz").status_code == 405
    # /sparql is served by its lane, ahead of routing: it still counts under its route.
    assert httpx.get(url + "/sparql", params={"query": COUNT_FRAMES}).status_code == 200
    assert httpx.post(url + "/sparql", data={"query": COUNT_FRAMES}).status_code == 200
    after = scrape(url)

    def requests(method, route, status):
        return delta(before, after, "waitr_http_requests_total", method=method, route=route,
                     status=status)  # fmt: skip

    assert requests("GET", "/healthz", "200") == 1
    assert requests("GET", "/v1/plans/{plan_id}", "404") == 2
    assert requests("PUT", "/v1/plans/{plan_id}", "405") == 1
    assert requests("GET", "unmatched", "404") == 1
    assert requests("other", "/healthz", "405") == 1
    assert requests("GET", "/sparql", "200") == 1
    assert requests("POST", "/sparql", "200") == 1
    # The first scrape counts itself once it has answered: seen by the second.
    assert requests("GET", "/metrics", "200") == 1
    # Never a raw path as a label.
    routes = {dict(labels).get("route") for name, labels in after if "http" in name}
    assert not {r for r in routes if r and ("nope" in r or "/no/" in r)}
    hist = "waitr_http_request_duration_seconds_count"
    assert delta(before, after, hist, method="GET", route="/v1/plans/{plan_id}") == 2
    assert delta(before, after, hist, method="GET", route="unmatched") == 1
    assert after[key("waitr_http_request_duration_seconds_sum", method="GET",
                     route="/healthz")] > 0  # fmt: skip
    # The process collectors come along.
    assert after[key("process_resident_memory_bytes")] > 0
    assert any(name == "python_info" for name, _ in after)


def test_plans_count_by_planner_and_time_their_planning(server):
    url = server.url
    tops = top_waypoints(url)
    before = scrape(url)
    held = 0
    for planner, positions in (("waitr", tops[:2]), ("greedy", tops[2:3])):
        body = {"agents": agents(positions, prefix=planner), "planner": planner, "horizon": 3}
        r = httpx.post(url + "/v1/plans", json=body, timeout=120)
        assert r.status_code == 201, r.text
        held += len(r.json()["reservations"])
    # Over the service's limits: refused, counted by its code, not timed.
    too_long = {"agents": agents(tops[:1], prefix="long"), "planner": "greedy", "horizon": 999}
    assert httpx.post(url + "/v1/plans", json=too_long).status_code == 422
    after = scrape(url)
    assert held == 2 * 4 + 1 * 4
    for planner in ("waitr", "greedy"):
        assert delta(before, after, "waitr_plans_total", planner=planner, outcome="ok") == 1
        count = "waitr_planning_duration_seconds_count"
        assert delta(before, after, count, planner=planner) == 1
        assert delta(before, after, "waitr_planning_duration_seconds_sum", planner=planner) > 0
        # The duration lands in one bucket: +Inf grows by one as well.
        bucket = "waitr_planning_duration_seconds_bucket"
        assert delta(before, after, bucket, planner=planner, le="+Inf") == 1
    outcome = {"planner": "greedy", "outcome": "invalid_request"}
    assert delta(before, after, "waitr_plans_total", **outcome) == 1
    assert delta(before, after, "waitr_reservations_held_total") == held
    assert delta(before, after, "waitr_reservation_conflicts_total") == 0
    # The gauge reads the database: every hold of the module's plans is active.
    with server.app.state.planning.sessions() as session:
        from app.holds import repository as rsv

        active = len(rsv.list_reservations(session=session, active=True))
    assert after[key("waitr_reservations_active")] == active >= held


def test_a_plan_that_loses_a_waypoint_to_another_counts_a_conflict(server):
    # Another plan takes a waypoint of this one between its planning and its holds.
    base = server.app.state.planning
    service = RivalBetween(base, rivals=1)
    service.metrics = base.metrics  # the app's registry, scraped below
    request = PlanRequest.model_validate(
        {"agents": agents(top_waypoints(server.url)[3:5], prefix="lost"), "horizon": 3}
    )
    before = scrape(server.url)
    plan = service.create_plan(request)
    after = scrape(server.url)
    assert service.attempts == 2
    assert delta(before, after, "waitr_reservation_conflicts_total") == 1
    assert delta(before, after, "waitr_plans_total", planner="waitr", outcome="ok") == 1
    # Only the holds of the plan that was made count (the rival held through the database).
    assert delta(before, after, "waitr_reservations_held_total") == len(plan.reservations) == 8


def test_sparql_queries_count_by_kind_and_outcome_and_timeouts_count(server):
    url = server.url + "/sparql"
    before = scrape(server.url)
    assert httpx.get(url, params={"query": COUNT_FRAMES}).status_code == 200
    assert httpx.get(url, params={"query": "ASK { ?s ?p ?o }"}).status_code == 200
    assert httpx.get(url, params={"query": "SELECT * WHERE { ?s"}).status_code == 400
    r = httpx.get(url, params={"query": ENDLESS, "timeout": "0.5"}, timeout=30)
    assert r.status_code == 503 and r.json()["error"]["code"] == "query_timeout"
    update = "INSERT DATA { GRAPH <urn:metrics> { <urn:a> <urn:b> <urn:c> } }"
    assert httpx.post(url, data={"update": update}).status_code == 204
    after = scrape(server.url)

    def queries(kind, outcome):
        return delta(before, after, "waitr_sparql_queries_total", kind=kind, outcome=outcome)

    assert queries("select", "ok") == 1
    assert queries("ask", "ok") == 1
    assert queries("select", "query_error") == 1
    assert queries("select", "query_timeout") == 1
    assert queries("update", "ok") == 1
    assert delta(before, after, "waitr_sparql_timeouts_total") == 1
    durations = "waitr_sparql_query_duration_seconds_count"
    assert delta(before, after, durations, kind="select") == 3
    # The timed-out query ran until its deadline: half a second at least.
    assert delta(before, after, "waitr_sparql_query_duration_seconds_sum", kind="select") >= 0.5


def test_an_ingest_job_counts_its_duration_and_quads(tmp_path, small_synth):
    settings = make_settings(
        tmp_path, store_url="memory:", ingest_upload_dir=str(tmp_path / "uploads")
    )
    with running(settings, "embedded") as live_server:
        url = live_server.url
        before = scrape(url)
        r = upload(url, small_synth, dataset="metered")
        assert r.status_code == 202, r.text
        done, _ = wait_for(url, r.json()["id"])
        assert done["status"] == "succeeded", done["error"]
        bad = tmp_path / "bad.nc"
        bad.write_bytes(b"not a netCDF file")
        failed, _ = wait_for(url, upload(url, bad).json()["id"])
        assert failed["status"] == "failed"
        after = scrape(url)
    assert delta(before, after, "waitr_ingest_jobs_total", status="succeeded") == 1
    assert delta(before, after, "waitr_ingest_jobs_total", status="failed") == 1
    assert delta(before, after, "waitr_ingest_duration_seconds_count") == 2
    assert delta(before, after, "waitr_ingest_duration_seconds_sum") > 0
    quads = done["counts"]["quads"]
    assert quads > 0 and delta(before, after, "waitr_ingest_quads_total") == quads


@pytest.mark.process
def test_metrics_need_the_analyst_role_when_the_service_has_keys(tmp_path):
    database = f"sqlite:///{tmp_path / 'keys.db'}"
    analyst = make_key(database, "analyst")
    settings = make_settings(tmp_path, store_url="memory:", database_url=database, auth_cache_s=0)
    with running(settings, "embedded") as live_server:
        r = httpx.get(live_server.url + "/metrics")
        assert r.status_code == 401 and r.json()["error"]["code"] == "unauthorized"
        samples = scrape(live_server.url, bearer(analyst))
        refused = key("waitr_http_requests_total", method="GET", route="/metrics", status="401")
        assert samples[refused] == 1
        # The README's command with a key, as an operator runs it.
        done = run_shell(readme_command(live_server.url, keyed=True), WAITR_KEY=analyst)
        assert done.returncode == 0, done.stderr
        assert 'route="/metrics",status="200"' in done.stdout


@pytest.mark.process
def test_the_readme_command_shows_plan_counts(server):
    body = {"agents": agents(top_waypoints(server.url)[5:6], prefix="readme"), "reserve": False}
    assert httpx.post(server.url + "/v1/plans", json=body, timeout=120).status_code == 201
    done = run_shell(readme_command(server.url, keyed=False))
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert 'waitr_plans_total{outcome="ok",planner="waitr"}' in {
        ln.rsplit(" ", 1)[0] for ln in lines
    }


def test_the_schema_documents_metrics_as_text(server):
    schema = httpx.get(server.url + "/openapi.json").json()
    operation = schema["paths"]["/metrics"]["get"]
    assert "text/plain" in operation["responses"]["200"]["content"]
    assert {"401", "403"} <= set(operation["responses"]) and "503" not in operation["responses"]
