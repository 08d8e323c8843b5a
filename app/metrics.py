"""The service's Prometheus metrics: one registry per app, and the recorder the domain calls.

The domain (planning, ingest) is handed a Recorder: the base class here records nothing, so
the CLI and tests that build services by hand need no metrics; Metrics records into its own
CollectorRegistry, so that many apps in one process (the tests) never share counters. Every
replica serves its own counters: Prometheus scrapes each one and sums them.
"""

import logging
from collections.abc import Callable

from prometheus_client import (
    CONTENT_TYPE_PLAIN_0_0_4,
    CollectorRegistry,
    Counter,
    GCCollector,
    Histogram,
    PlatformCollector,
    ProcessCollector,
    disable_created_metrics,
    generate_latest,
)
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.registry import Collector

log = logging.getLogger("waitr.metrics")

# No *_created series beside each counter and histogram: they double the series for a start
# time that process_start_time_seconds already gives (a process-wide switch of the client).
disable_created_metrics()

# The classic text format, which every Prometheus server reads.
CONTENT_TYPE = CONTENT_TYPE_PLAIN_0_0_4
# Plans take from milliseconds (greedy, cached pathlet) to the oracle's time limit.
PLANNING_BUCKETS = (0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 20, 30, 60, 120)
# Ingests take seconds (a small file) to an hour (an archive).
INGEST_BUCKETS = (0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600, 1800, 3600)
# Analysts' queries: lookups of a millisecond up to the endpoint's deadline (30 s default).
SPARQL_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60)
# Methods any client may send: anything else is counted as "other", so that made-up
# methods cannot create series without bound.
METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "DELETE", "PATCH", "OPTIONS"})


class Recorder:
    """What the domain reports as it works; this one records nothing."""

    def plan_finished(self, *, planner: str, outcome: str, seconds: float) -> None:
        """A plan request ended: outcome 'ok', 'replayed' or the error's code."""

    def reservation_conflict(self) -> None:
        """A hold was refused because another plan holds the waypoint."""

    def reservations_held(self, count: int) -> None:
        """A plan took count holds."""

    def ingest_finished(self, *, status: str, seconds: float | None, quads: int = 0) -> None:
        """An ingest job ended as status; seconds is None for a job that never ran."""


NO_METRICS = Recorder()


class Metrics(Recorder):
    """The metric objects of one app, in a registry of its own."""

    def __init__(self, *, process: bool = True) -> None:
        self.registry = CollectorRegistry()
        self._active: Collector | None = None
        self._http_children: dict[tuple, tuple] = {}
        if process:
            ProcessCollector(registry=self.registry)
            PlatformCollector(registry=self.registry)
            GCCollector(registry=self.registry)
        r = self.registry
        self.http_requests = Counter(
            "waitr_http_requests",
            "HTTP requests answered, by method, route template and status",
            ["method", "route", "status"],
            registry=r,
        )
        self.http_duration = Histogram(
            "waitr_http_request_duration_seconds",
            "Time from a request's arrival to the end of its response, by route template",
            ["method", "route"],
            registry=r,
        )
        self.plans = Counter(
            "waitr_plans",
            "Plan requests (new plans and re-plans) by planner and outcome (ok, replayed, or "
            "the error code: reservation_conflict, busy, invalid_request, ...)",
            ["planner", "outcome"],
            registry=r,
        )
        self.planning_duration = Histogram(
            "waitr_planning_duration_seconds",
            "Time to make and hold a plan (successful plans), by planner",
            ["planner"],
            buckets=PLANNING_BUCKETS,
            registry=r,
        )
        self.conflicts = Counter(
            "waitr_reservation_conflicts",
            "Holds refused because another plan holds the waypoint (retried ones included)",
            registry=r,
        )
        self.held = Counter("waitr_reservations_held", "Reservations held by plans", registry=r)
        self.ingest_jobs = Counter(
            "waitr_ingest_jobs",
            "Ingest jobs of this process that ended, by status (succeeded, failed)",
            ["status"],
            registry=r,
        )
        self.ingest_duration = Histogram(
            "waitr_ingest_duration_seconds",
            "Time an ingest job ran, succeeded or failed",
            buckets=INGEST_BUCKETS,
            registry=r,
        )
        self.ingest_quads = Counter(
            "waitr_ingest_quads", "Quads written to the graph by ingest jobs", registry=r
        )
        self.sparql_queries = Counter(
            "waitr_sparql_queries",
            "SPARQL requests run, by kind (select, ask, construct, describe, update) and "
            "outcome (ok, or the error code: query_timeout, busy, too_many_rows, ...)",
            ["kind", "outcome"],
            registry=r,
        )
        self.sparql_duration = Histogram(
            "waitr_sparql_query_duration_seconds",
            "Time a SPARQL request spent in its engine (waiting for a slot included), by kind",
            ["kind"],
            buckets=SPARQL_BUCKETS,
            registry=r,
        )
        self.sparql_timeouts = Counter(
            "waitr_sparql_timeouts", "SPARQL requests stopped at their deadline", registry=r
        )

    def request_finished(
        self, *, method: str, route: str, status: int | None, seconds: float
    ) -> None:
        """An HTTP request ended (route: its template, or 'unmatched'; status None: no answer)."""
        labels = (method if method in METHODS else "other", route, status)
        children = self._http_children.get(labels)
        if children is None:
            # labels() costs as much as the counting: look each series up once. The keys are
            # bounded (route templates, methods, statuses), so the dict is too.
            method, route = labels[:2]
            children = self._http_children[labels] = (
                self.http_requests.labels(method, route, "none" if status is None else str(status)),
                self.http_duration.labels(method, route),
            )
        children[0].inc()
        children[1].observe(seconds)

    def plan_finished(self, *, planner: str, outcome: str, seconds: float) -> None:
        """A plan request ended: outcome 'ok', 'replayed' or the error's code."""
        self.plans.labels(planner, outcome).inc()
        if outcome == "ok":
            self.planning_duration.labels(planner).observe(seconds)

    def reservation_conflict(self) -> None:
        """A hold was refused because another plan holds the waypoint."""
        self.conflicts.inc()

    def reservations_held(self, count: int) -> None:
        """A plan took count holds."""
        self.held.inc(count)

    def ingest_finished(self, *, status: str, seconds: float | None, quads: int = 0) -> None:
        """An ingest job ended as status; seconds is None for a job that never ran."""
        self.ingest_jobs.labels(status).inc()
        if seconds is not None:
            self.ingest_duration.observe(seconds)
        self.ingest_quads.inc(quads)

    def sparql_finished(self, *, kind: str, outcome: str, seconds: float) -> None:
        """A SPARQL query or update left its engine: outcome 'ok' or the error's code."""
        self.sparql_queries.labels(kind, outcome).inc()
        self.sparql_duration.labels(kind).observe(seconds)
        if outcome == "query_timeout":
            self.sparql_timeouts.inc()

    def watch_active_reservations(self, count: Callable[[], int]) -> None:
        """Report count() (held and not expired, in the database) as a gauge at each scrape."""
        # An app started again (its lifespan run twice) watches its new database only.
        if self._active is not None:
            self.registry.unregister(self._active)
        self._active = _ActiveReservations(count)
        self.registry.register(self._active)

    def render(self) -> bytes:
        """The exposition of every metric, in the text format of CONTENT_TYPE."""
        return generate_latest(self.registry)


class _ActiveReservations(Collector):
    """The gauge of reservations held now: one indexed COUNT in the database per scrape.

    Every replica reports the same number (the database is shared): take max(), not sum().
    A database that does not answer leaves the gauge out of that scrape, not the scrape.
    """

    def __init__(self, count: Callable[[], int]) -> None:
        self.count = count

    def describe(self):
        """No samples at registration: the database may not be reachable then."""
        return []

    def collect(self):
        """The gauge, read from the database now."""
        try:
            value = self.count()
        except Exception:  # noqa: BLE001 - a scrape must not fail with the database
            log.warning("could not count active reservations for /metrics", exc_info=True)
            return
        gauge = GaugeMetricFamily(
            "waitr_reservations_active",
            "Reservations held and not expired, in the shared database (same on every replica)",
        )
        gauge.add_metric([], value)
        yield gauge
