"""/sparql latency and throughput against `oxigraph serve` and rdflib-endpoint (JSON lines).

    python bench/bench_sparql.py [--quick] [--requests N] [--cell-seconds S] [--rounds R]
                                 [--sizes demo x10] [--workdir DIR]

What is measured, and how:

- Data. `demo` is the store `waitr serve --demo` builds (app.demo.ensure_demo_data into an
  EmbeddedStore on disk, the ontology in graph/tbox, default settings), dumped to N-Quads. `x10`
  is that data ten times over: the data-set graphs (static, frames, temporal) and the prov graph
  again as copies 1..9, with "gulf-demo" renamed "gulf-demo-{k}" in every IRI and literal and the
  ingest-run and source IRIs suffixed "-{k}", so that each copy is a data set of its own (the
  ontology and the version counter once). No query names a copy, so each reads ten times the
  data; the one-triple lookup names copy 0's data set and still finds one triple. "triples" in
  the lines is the number of quads loaded. With --workdir, the built data are kept there and
  reused by later runs (the demo is synthesised from the day it is built).
- Servers, each a subprocess on a free loopback port: this service (`waitr serve` on a copy of
  the store, a scratch SQLite database, default settings but WAITR_LOG_LEVEL=WARNING and
  WAITR_ACCESS_LOG=false (oxigraph serve logs no line per request either), no other
  WAITR_* from this shell; endpoint /sparql); `oxigraph serve --union-default-graph` on a
  directory filled by `oxigraph load` from the N-Quads (/query); rdflib-endpoint, a SparqlEndpoint
  over an rdflib Dataset parsed from the same N-Quads with the union of its graphs as default
  graph, under uvicorn (/). Every query is a POST of application/sparql-query, Accept SPARQL JSON
  (Turtle for the CONSTRUCT). Once all are up (waitr: /readyz, so that its first query, which
  takes the analyst snapshot, comes later), the bench waits until their process trees are idle
  (RocksDB compacts a store it has just opened): settle_s in the setup line.
- Check. Before any timing, each query runs once on every server: the row counts (solutions, or
  distinct triples of the CONSTRUCT) must agree, and so must the values (rows compared as sets,
  numbers by value; rdflib's Turtle writer rounds doubles to 7 significant digits, which the
  check line reports as such). A mismatch or an error is printed on stderr, in its check line
  and in the summary; rdflib-endpoint past its budget leaves that query unchecked (listed).
- Cells. Per size, query and concurrency (1 and 8 clients: threads, each with its own
  persistent httpx.Client), waitr and `oxigraph serve` take turns: the cell's --requests and
  --cell-seconds are split into --rounds, and in each round one server runs its share, then
  the other (the idle one waits), so that a drift of the machine's speed falls on both alike.
  rdflib-endpoint's cells run afterwards, in one round each. In every share the clients warm up
  (2 requests each, none for a query that took over a second in the check), then send requests
  until the share's requests are done or its seconds have passed, each client at least one.
  p50 and p95 are over the timed requests that answered 200; rps = answered requests / wall time.
  At 8 clients waitr runs sparql_max_concurrent (2) queries at once and queues the others, where
  `oxigraph serve` runs all eight on the two cores: a queue finishes half its requests sooner, so
  for heavy queries there read rps next to p50.
- rdflib-endpoint runs each query on its event loop, one at a time, for up to seconds each. A
  request past --rdflib-timeout is abandoned and its row says budget_hit, with the timeout as a
  lower bound; the server is then restarted, cheaply: it serves from a child forked off a parent
  that parsed the data once. A cell whose single round (concurrency x the check's time) would
  pass that timeout is not run, and says budget_hit with the check's time as a lower bound. Over
  --rdflib-max-quads rdflib-endpoint is not started (parsing the x10 graph would take many
  minutes and gigabytes); its rows say skipped, with the reason.
- Comparisons per size, query and concurrency: waitr p50 / oxigraph p50 (target <= 1.5); on
  aggregates and joins rdflib p50 / waitr p50 against rdflib p50 / oxigraph p50 (target: waitr's
  at least oxigraph's; lower bounds when rdflib hit its budget). Then one summary line.
- Floor, on the first size: one client sends waitr's GET /healthz (a FastAPI route answering
  from memory), the one-triple lookup to `oxigraph serve` and the same lookup to waitr, taking
  turns in --rounds of 500 each; the line gives their p50s. It shows what the service's HTTP
  stack costs before any SPARQL, against oxigraph's whole lookup.
- Timeout, on the first size: a query that cannot finish is sent to /sparql with timeout=1. The
  line has the status (target 503) and message, the time to the answer, and the CPU time of the
  service's whole process tree (utime+stime+cutime+cstime of the server and its descendants,
  from /proc, so a killed and reaped worker's time stays counted), sampled every 50 ms from the
  request on: idle_after_deadline_ms is the start of the first 100 ms window, on that grid and
  from the deadline on, in which the tree used under 5% of a core (target: under 1000 ms; the
  kernel counts CPU in 10 ms ticks).
"""

import argparse
import glob
import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path

import httpx
import numpy as np
import pyoxigraph as ox

from app.config import Settings
from app.demo import DEMO_DATASET, ensure_demo_data
from app.kg.namespace import graph_iri, iri
from app.kg.ontology import ensure_tbox
from app.kg.store import EmbeddedStore

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from tests.harness import free_port  # noqa: E402

BIN = Path(sys.executable).parent
SERVERS = ("waitr", "oxigraph", "rdflib-endpoint")
CONCURRENCY = (1, 8)
COPIES = 10
RATIO_TARGET = 1.5
JSON_RESULTS = "application/sparql-results+json"
TURTLE = "text/turtle"
XSD = "http://www.w3.org/2001/XMLSchema#"
NUMERIC = {XSD + t for t in ("integer", "decimal", "double", "float", "int", "long", "short")}
PREFIXES = """PREFIX waitr: <https://w3id.org/waitr/ont#>
PREFIX geo: <http://www.opengis.net/ont/geosparql#>
"""
# Every triple against every triple against every triple: far more work than any deadline.
ENDLESS = "SELECT (COUNT(*) AS ?n) WHERE { ?a ?b ?c . ?d ?e ?f . ?g ?h ?i }"
TIMEOUT_S = 1.0
SAMPLE_S = 0.05
IDLE_WINDOW_S = 0.1
IDLE_CORES = 0.05
IDLE_TARGET_MS = 1000.0


@dataclass(frozen=True)
class Query:
    """One query of the mix; kind says which comparison it is in."""

    name: str
    kind: str  # lookup, aggregate, join, construct
    text: str

    @property
    def accept(self) -> str:
        """The result format asked for."""
        return TURTLE if self.kind == "construct" else JSON_RESULTS


QUERIES = [
    Query(
        "lookup",
        "lookup",
        f"SELECT ?radius WHERE {{ <{iri('dataset', DEMO_DATASET)}> waitr:observationRadiusKm "
        "?radius }",
    ),
    Query(
        "waypoint_by_rank",
        "lookup",
        "SELECT ?waypoint ?lat ?lon ?covered WHERE {\n"
        "  ?waypoint waitr:rank 3 ; waitr:lat ?lat ; waitr:lon ?lon ;\n"
        "            waitr:coveredEvents ?covered\n"
        "}",
    ),
    Query(
        "count_events",
        "aggregate",
        "SELECT (COUNT(?poi) AS ?events) WHERE { ?poi a waitr:PointOfInterest }",
    ),
    Query(
        "events_per_frame",
        "aggregate",
        "SELECT ?frame (COUNT(?poi) AS ?events) WHERE {\n"
        "  ?poi a waitr:PointOfInterest ; waitr:inFrame ?frame\n"
        "} GROUP BY ?frame ORDER BY ?frame",
    ),
    Query(
        # Frame 1's strongest events: every pattern in the one frame graph.
        "join_in_frame",
        "join",
        "SELECT ?poi ?lat ?lon ?value WHERE {\n"
        "  GRAPH ?g {\n"
        "    ?frame waitr:frameIndex 1 .\n"
        "    ?poi waitr:inFrame ?frame ; waitr:lat ?lat ; waitr:lon ?lon ;\n"
        "         waitr:eventValue ?value\n"
        "  }\n"
        "} ORDER BY DESC(?value) ?poi LIMIT 100",
    ),
    Query(
        # A waypoint's states in consecutive frames (two frame graphs) where its events grew.
        "join_across_frames",
        "join",
        "SELECT ?waypoint ?index ?before ?after WHERE {\n"
        "  ?waypoint a waitr:Waypoint .\n"
        "  ?s1 waitr:stateOf ?waypoint ; waitr:inFrame ?f1 ; waitr:eventDensity ?before .\n"
        "  ?s2 waitr:stateOf ?waypoint ; waitr:inFrame ?f2 ; waitr:eventDensity ?after .\n"
        "  ?f1 waitr:frameIndex ?index . ?f2 waitr:frameIndex ?next .\n"
        "  FILTER(?next = ?index + 1 && ?after > ?before)\n"
        "} ORDER BY ?waypoint ?index",
    ),
    Query(
        "construct_hazards",
        "construct",
        "CONSTRUCT {\n"
        "  ?hazard a waitr:StrongCurrentHazard ; waitr:inFrame ?frame ;\n"
        "          waitr:severity ?severity ; waitr:lat ?lat ; waitr:lon ?lon ; geo:asWKT ?wkt\n"
        "} WHERE {\n"
        "  ?hazard a waitr:StrongCurrentHazard ; waitr:inFrame ?frame ;\n"
        "          waitr:severity ?severity ; waitr:lat ?lat ; waitr:lon ?lon ;\n"
        "          geo:hasGeometry/geo:asWKT ?wkt\n"
        "}",
    ),
]
PRIME = Query("prime", "lookup", "ASK {}")


def emit(record: dict) -> None:
    """One JSON line on stdout, flushed (the run is long)."""
    print(json.dumps(record), flush=True)


def shout(message: str) -> None:
    """A problem the reader must not miss, on stderr."""
    print(f"bench_sparql: *** {message}", file=sys.stderr, flush=True)


# Data


def _once(marker: Path, build) -> bool:
    """Run build unless marker exists (a finished earlier build); True if it ran."""
    if marker.exists():
        return False
    build()
    marker.touch()
    return True


def build_demo(folder: Path) -> Path:
    """The service's demo store under folder/kg (built once); returns its N-Quads dump."""
    store_dir, dump = folder / "kg", folder / "demo.nq"

    def build() -> None:
        shutil.rmtree(store_dir, ignore_errors=True)
        store = EmbeddedStore(str(store_dir))
        ensure_tbox(store)
        # The defaults, whatever WAITR_* this shell has: the service as `make serve` runs it.
        ensure_demo_data(store, Settings.model_construct(demo_dir=str(folder / "netcdf")))
        store.close()
        # The last reference: RocksDB lets go of the directory.
        del store
        ox.Store.read_only(str(store_dir)).dump(str(dump), format=ox.RdfFormat.N_QUADS)

    _once(folder / "demo.done", build)
    return dump


def write_x10(demo: Path, target: Path) -> None:
    """The demo N-Quads ten times over, copies 1..9 renamed as the module docstring says."""
    single = tuple(f"<{graph_iri(name)}> ." for name in ("tbox", "meta"))
    run_iri = re.compile(r"(<https://w3id\.org/waitr/id/(?:ingest|source)/[^>]*)>")
    blank = re.compile(r"(^| )_:(\w+)")
    with target.open("w", encoding="utf-8") as out:
        with demo.open(encoding="utf-8") as copy0:
            shutil.copyfileobj(copy0, out)
        for k in range(1, COPIES):
            with demo.open(encoding="utf-8") as source:
                for original in source:
                    if original.rstrip().endswith(single):
                        continue
                    line = original.replace(DEMO_DATASET, f"{DEMO_DATASET}-{k}")
                    if "/id/ingest/" in line or "/id/source/" in line:
                        line = run_iri.sub(rf"\1-{k}>", line)
                    if "_:" in line:
                        line = blank.sub(rf"\1_:\2x{k}", line)
                    # Unchanged: a quad of the shared prov graph about shared things (software).
                    if line != original:
                        out.write(line)


def count_lines(path: Path) -> int:
    """Quads in an N-Quads file (one a line)."""
    with path.open("rb") as f:
        return sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 24), b""))


def prepare(size: str, root: Path) -> dict:
    """The data of one size: waitr's store, oxigraph's directory, the N-Quads; built once."""
    start = time.perf_counter()
    demo_nq = build_demo(root / "demo")
    folder = root / size
    folder.mkdir(parents=True, exist_ok=True)
    if size == "demo":
        nquads, store = demo_nq, root / "demo" / "kg"
    else:
        nquads, store = folder / "x10.nq", folder / "kg"
        _once(folder / "x10.done", lambda: write_x10(demo_nq, nquads))
    oxigraph_dir = folder / "oxigraph"
    loader = None
    if not (folder / "oxigraph.done").exists():
        shutil.rmtree(oxigraph_dir, ignore_errors=True)
        # In parallel with the store load below: two cores, two loads.
        loader = subprocess.Popen(
            [str(BIN / "oxigraph"), "load", "--location", str(oxigraph_dir), "--file", str(nquads)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
    if size != "demo":

        def load_store() -> None:
            shutil.rmtree(store, ignore_errors=True)
            loaded = ox.Store(str(store))
            loaded.bulk_load(path=str(nquads), format=ox.RdfFormat.N_QUADS)
            loaded.flush()

        _once(folder / "kg.done", load_store)
    if loader is not None:
        _, err = loader.communicate()
        if loader.returncode != 0:
            raise RuntimeError(f"oxigraph load failed: {err.decode(errors='replace')[-2000:]}")
        (folder / "oxigraph.done").touch()
    return {
        "store": store,
        "oxigraph_dir": oxigraph_dir,
        "nquads": nquads,
        "triples": count_lines(nquads),
        "prepare_s": round(time.perf_counter() - start, 1),
    }


# Servers


@dataclass
class Server:
    """One SPARQL server subprocess (its own process group) and its query endpoint."""

    name: str
    url: str
    process: subprocess.Popen
    log: Path
    info: dict = field(default_factory=dict)
    # Polled for readiness instead of a query (waitr: a query would take its snapshot early).
    health_url: str | None = None

    def client(self, timeout: float) -> httpx.Client:
        """A persistent client for one benchmark thread."""
        return httpx.Client(timeout=timeout)

    def ask(self, client: httpx.Client, query: Query) -> httpx.Response:
        """Send one query by POST (application/sparql-query) and read the whole answer."""
        return client.post(
            self.url,
            content=(PREFIXES + query.text).encode(),
            headers={"content-type": "application/sparql-query", "accept": query.accept},
        )

    def wait_ready(self, seconds: float) -> None:
        """Poll (health_url, else ASK {}) until a 200; RuntimeError if it exits or stalls."""
        deadline = time.monotonic() + seconds
        with httpx.Client(timeout=5) as client:
            while True:
                if self.process.poll() is not None:
                    raise RuntimeError(
                        f"{self.name} exited with {self.process.returncode}: {self.tail()}"
                    )
                try:
                    if self.health_url:
                        response = client.get(self.health_url)
                    else:
                        response = self.ask(client, PRIME)
                    if response.status_code == 200:
                        return
                except httpx.TransportError:
                    pass
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{self.name} not ready after {seconds:g} s: {self.tail()}")
                time.sleep(0.25)

    def restart(self) -> None:
        """Only rdflib-endpoint can: a fresh child of its loaded parent."""
        raise NotImplementedError(self.name)

    def tail(self) -> str:
        """The end of the server's log."""
        try:
            return self.log.read_text(errors="replace")[-1500:]
        except OSError:
            return ""

    def stop(self) -> None:
        """SIGTERM (waitr then closes its query workers), then SIGKILL the process group."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                pass
        try:
            os.killpg(self.process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.process.wait()


class RdflibServer(Server):
    """rdflib-endpoint: a parent holding the parsed data forks the child that serves."""

    def restart(self) -> None:
        """Kill the serving child (stuck in a query) and fork a new one from the parent."""
        self.process.stdin.write(b"restart\n")
        self.process.stdin.flush()
        if self.process.stdout.readline().strip() != b"restarted":
            raise RuntimeError(f"rdflib-endpoint did not restart: {self.tail()}")
        self.info["restarts"] = self.info.get("restarts", 0) + 1

    def stop(self) -> None:
        """Close the parent's stdin (it kills its child and exits), then as any server."""
        try:
            self.process.stdin.close()
            self.process.wait(timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            pass
        super().stop()


def _popen(cmd: list[str], log: Path, **kwargs) -> subprocess.Popen:
    """A server subprocess in its own session (so its whole tree can be stopped by its id)."""
    with log.open("wb") as out:
        return subprocess.Popen(cmd, stdout=kwargs.pop("stdout", out), stderr=out, **kwargs)


def start_waitr(store: Path, scratch: Path) -> Server:
    """`waitr serve` on a copy of the store, with a scratch SQLite database."""
    copy = scratch / "waitr-kg"
    shutil.copytree(store, copy)
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAITR_")}
    env.update(
        WAITR_STORE_URL=f"oxigraph:{copy}",
        WAITR_DATABASE_URL=f"sqlite:///{scratch / 'waitr.db'}",
        WAITR_LOG_LEVEL="WARNING",
        # `oxigraph serve` logs no line per request either.
        WAITR_ACCESS_LOG="false",
    )
    cmd = [str(BIN / "waitr"), "serve", "--host", "127.0.0.1", "--port", str(port)]
    # cwd: the scratch folder, so that no .env of the checkout changes the settings.
    log = scratch / "waitr.log"
    process = _popen(cmd, log, env=env, cwd=scratch, start_new_session=True)
    defaults = Settings.model_construct()
    return Server(
        "waitr",
        f"http://127.0.0.1:{port}/sparql",
        process,
        log,
        {
            "version": version("waitr-kg"),
            "pyoxigraph": ox.__version__,
            "sparql_max_concurrent": defaults.sparql_max_concurrent,
            "sparql_timeout_s": defaults.sparql_timeout_s,
        },
        health_url=f"http://127.0.0.1:{port}/readyz",
    )


def start_oxigraph(location: Path, scratch: Path) -> Server:
    """`oxigraph serve --union-default-graph` on the loaded directory."""
    port = free_port()
    cmd = [
        str(BIN / "oxigraph"),
        "serve",
        "--location",
        str(location),
        "--bind",
        f"127.0.0.1:{port}",
        "--union-default-graph",
    ]
    log = scratch / "oxigraph.log"
    process = _popen(cmd, log, start_new_session=True)
    info = {"version": version("oxigraph")}
    return Server("oxigraph", f"http://127.0.0.1:{port}/query", process, log, info)


def start_rdflib(nquads: Path, scratch: Path) -> RdflibServer:
    """rdflib-endpoint on the N-Quads, through this script's --serve-rdflib mode."""
    port = free_port()
    cmd = [sys.executable, str(Path(__file__).resolve()), "--serve-rdflib", str(nquads), str(port)]
    log = scratch / "rdflib-endpoint.log"
    process = _popen(
        cmd,
        log,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        cwd=scratch,
        start_new_session=True,
    )
    info = {"version": version("rdflib-endpoint"), "rdflib": version("rdflib")}
    return RdflibServer("rdflib-endpoint", f"http://127.0.0.1:{port}/", process, log, info)


def serve_rdflib(nquads: str, port: int) -> None:
    """The rdflib-endpoint peer: parse once, then serve from forked children (stdin: restart)."""
    import uvicorn
    from rdflib import Dataset
    from rdflib_endpoint import SparqlEndpoint

    start = time.perf_counter()
    dataset = Dataset(default_union=True)
    dataset.parse(nquads, format="nquads")
    parsed_s = time.perf_counter() - start
    # Built here, not per child: its service description counts every graph's triples.
    app = SparqlEndpoint(graph=dataset)
    listener = socket.socket()
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.bind(("127.0.0.1", port))
    listener.listen(128)
    print(
        json.dumps(
            {
                "triples": len(dataset),
                "parse_s": round(parsed_s, 1),
                "ready_s": round(time.perf_counter() - start, 1),
            }
        ),
        flush=True,
    )

    def fork() -> int:
        pid = os.fork()
        if pid == 0:
            # stdout is the pipe to the bench: keep the child's output off it.
            os.dup2(2, 1)
            config = uvicorn.Config(app, log_level="warning", access_log=False)
            try:
                uvicorn.Server(config).run(sockets=[listener])
            finally:
                os._exit(0)
        return pid

    child = fork()
    for line in sys.stdin:
        if line.strip() == "restart":
            os.kill(child, signal.SIGKILL)
            os.waitpid(child, 0)
            child = fork()
            print("restarted", flush=True)
    os.kill(child, signal.SIGKILL)
    os.waitpid(child, 0)


# Results


def _literal(value: str, datatype: str | None, digits: int | None) -> str:
    """A literal's value as compared across servers: numbers by value, to `digits` if given."""
    if datatype in NUMERIC:
        try:
            number = float(value)
        except ValueError:
            return value
        return repr(number) if digits is None else f"{number:.{digits - 1}e}"
    return value


def _json_term(term: dict, digits: int | None) -> str:
    if term["type"] == "bnode":
        return "_:"
    if term["type"] in ("literal", "typed-literal"):
        return _literal(term["value"], term.get("datatype"), digits)
    return term["value"]


def _ox_term(term, digits: int | None) -> str:
    if isinstance(term, ox.BlankNode):
        return "_:"
    if isinstance(term, ox.Literal):
        return _literal(term.value, term.datatype.value, digits)
    return term.value


def canonical(query: Query, body: bytes, digits: int | None = None) -> tuple[int, list]:
    """Row count (distinct triples for CONSTRUCT) and the rows as comparable sorted values."""
    if query.kind == "construct":
        triples = {
            tuple(_ox_term(term, digits) for term in (t.subject, t.predicate, t.object))
            for t in ox.parse(body, format=ox.RdfFormat.TURTLE)
        }
        return len(triples), sorted(triples)
    bindings = json.loads(body)["results"]["bindings"]
    rows = [tuple(sorted((k, _json_term(v, digits)) for k, v in row.items())) for row in bindings]
    return len(rows), sorted(rows)


def _same(values: dict) -> bool:
    return all(v == next(iter(values.values())) for v in values.values())


def check(size: str, servers: dict[str, Server], timeouts: dict[str, float]) -> dict:
    """Run each query once everywhere, compare the results; per server and query: seconds."""
    single: dict[tuple[str, str], float] = {}
    agree, notes, unchecked = True, [], []
    for query in QUERIES:
        rows, bodies, seconds, problems, late = {}, {}, {}, [], []
        for name, server in servers.items():
            with server.client(timeouts[name]) as client:
                start = time.perf_counter()
                try:
                    response = server.ask(client, query)
                except httpx.TimeoutException:
                    seconds[name] = None
                    single[(name, query.name)] = math.inf
                    if isinstance(server, RdflibServer):
                        # Its budget, not a failure: this server's results stay unchecked.
                        late.append(name)
                        unchecked.append(f"{size}/{query.name}/{name}")
                        server.restart()
                    else:
                        problems.append(f"{name}: no answer within {timeouts[name]:g} s")
                    continue
                took = time.perf_counter() - start
            seconds[name] = round(took, 4)
            single[(name, query.name)] = took
            if response.status_code != 200:
                problems.append(f"{name}: HTTP {response.status_code} {response.text[:500]!r}")
                continue
            bodies[name] = response.content
            rows[name], _ = canonical(query, response.content)
        rows_agree = len(set(rows.values())) <= 1 and len(rows) + len(late) == len(servers)
        exact = {n: canonical(query, b)[1] for n, b in bodies.items()}
        values_agree: bool | str = _same(exact)
        if not values_agree:
            # rdflib's Turtle writer prints doubles with 7 significant digits: agreeing there
            # is agreeing on the data.
            rounded = {n: canonical(query, b, digits=7)[1] for n, b in bodies.items()}
            if _same(rounded):
                values_agree = "to 7 significant digits"
                differ = (
                    [n for n in exact if exact[n] != exact["waitr"]] if "waitr" in exact else []
                )
                notes.append(f"{size}/{query.name}: {', '.join(differ)} round numbers")
        if not (rows_agree and values_agree) or problems:
            agree = False
            shout(
                f"{size}/{query.name}: results differ or failed: rows {rows}, values agree "
                f"{values_agree}; {'; '.join(problems) or 'no errors'}; "
                f"first rows: { ({n: v[:2] for n, v in exact.items()}) }"
            )
        emit(
            {
                "bench": "sparql_check",
                "size": size,
                "query": query.name,
                "rows": rows,
                "rows_agree": rows_agree,
                "values_agree": values_agree,
                "unchecked": late,
                "seconds": seconds,
                "problems": problems,
            }
        )
    return {"single": single, "agree": agree, "notes": notes, "unchecked": unchecked}


# Timing


@dataclass
class Cell:
    """What the clients of one cell saw."""

    latencies: list[float] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    timeouts: int = 0
    wall: float = 0.0


def run_cell(
    server: Server,
    query: Query,
    concurrency: int,
    requests: int,
    seconds: float,
    timeout: float,
    warmup: int,
) -> Cell:
    """Clients warm up, then send requests until `requests` or `seconds` (each at least one)."""
    cell = Cell()
    lock = threading.Lock()
    state = {"issued": 0, "start": 0.0, "stop": 0.0, "end": 0.0}

    def begin() -> None:
        state["start"] = time.perf_counter()
        state["stop"] = state["start"] + seconds

    barrier = threading.Barrier(concurrency, action=begin)

    def client_loop() -> None:
        with server.client(timeout) as client:
            try:
                for _ in range(warmup):
                    server.ask(client, query)
            except httpx.TimeoutException:
                with lock:
                    cell.timeouts += 1
            except httpx.HTTPError as exc:
                with lock:
                    cell.errors.append(f"warm-up: {exc!r}")
            barrier.wait()
            sent = 0
            while True:
                with lock:
                    over = time.perf_counter() > state["stop"] and sent > 0
                    if state["issued"] >= requests or over:
                        return
                    state["issued"] += 1
                sent += 1
                start = time.perf_counter()
                try:
                    response = server.ask(client, query)
                except httpx.TimeoutException:
                    with lock:
                        cell.timeouts += 1
                    return
                except httpx.TransportError as exc:
                    with lock:
                        cell.errors.append(repr(exc))
                    return
                took = time.perf_counter() - start
                with lock:
                    state["end"] = max(state["end"], time.perf_counter())
                    if response.status_code == 200:
                        cell.latencies.append(took)
                    else:
                        cell.errors.append(f"HTTP {response.status_code}: {response.text[:300]}")

    threads = [threading.Thread(target=client_loop) for _ in range(concurrency)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    cell.wall = max(0.0, state["end"] - state["start"])
    return cell


def cell_row(size: str, triples: int, server: str, query: Query, concurrency: int) -> dict:
    """The fields every cell line starts with."""
    return {
        "bench": "sparql",
        "size": size,
        "triples": triples,
        "server": server,
        "query": query.name,
        "kind": query.kind,
        "concurrency": concurrency,
    }


def _skip_reason(server: Server, alone: float, concurrency: int, timeout: float) -> dict | None:
    """The row fields of a cell not run (no answer in the check, or over rdflib's budget)."""
    if math.isinf(alone):
        return {
            "lower_bound_ms": round(timeout * 1000, 1),
            "note": f"the check got no answer within the {timeout:g} s budget",
        }
    if isinstance(server, RdflibServer) and concurrency * alone > timeout:
        return {
            "lower_bound_ms": round(alone * 1000, 1),
            "note": (
                f"not run: {concurrency} requests one at a time at {alone:.1f} s each "
                f"would pass the {timeout:g} s budget"
            ),
        }
    return None


def _merge(cells: list[Cell]) -> Cell:
    """The rounds of one server's cell as one cell."""
    merged = Cell()
    for cell in cells:
        merged.latencies += cell.latencies
        merged.errors += cell.errors
        merged.timeouts += cell.timeouts
        merged.wall += cell.wall
    return merged


def time_servers(
    size: str,
    triples: int,
    servers: list[Server],
    single: dict,
    args,
    timeouts: dict[str, float],
    rounds: int,
) -> list[dict]:
    """Every cell of these servers, taking turns in rounds; one line per server and cell.

    Each cell's requests and seconds are split into rounds, and in each round every server
    runs its share in turn: a slow drift of the machine's speed then falls on all alike.
    """
    for server in servers:
        # Start every query worker and connection the cells will use before timing anything.
        run_cell(server, PRIME, max(CONCURRENCY), 2 * max(CONCURRENCY), 5.0, 60.0, 0)
    rows = []
    for query in QUERIES:
        for concurrency in CONCURRENCY:
            skips = {
                s.name: _skip_reason(s, single[(s.name, query.name)], concurrency, timeouts[s.name])
                for s in servers
            }
            timed = [s for s in servers if skips[s.name] is None]
            cells: dict[str, list[Cell]] = {s.name: [] for s in timed}
            for _ in range(rounds):
                for server in timed:
                    alone = single[(server.name, query.name)]
                    cells[server.name].append(
                        run_cell(
                            server,
                            query,
                            concurrency,
                            max(args.requests // rounds, concurrency),
                            args.cell_seconds / rounds,
                            timeouts[server.name],
                            2 if alone < 1.0 else 0,
                        )
                    )
                    if cells[server.name][-1].timeouts and isinstance(server, RdflibServer):
                        server.restart()
            for server in servers:
                row = cell_row(size, triples, server.name, query, concurrency)
                if skips[server.name] is not None:
                    row.update(p50_ms=None, p95_ms=None, rps=None, requests=0, budget_hit=True)
                    row.update(skips[server.name])
                else:
                    cell = _merge(cells[server.name])
                    row.update(_cell_fields(cell, rounds, timeouts[server.name]))
                    _report(cell, f"{size}/{server.name}/{query.name}/c{concurrency}", server)
                emit(row)
                rows.append(row)
    return rows


def _cell_fields(cell: Cell, rounds: int, timeout: float) -> dict:
    """A timed cell's figures."""
    lat = np.array(cell.latencies) * 1000
    fields = {
        "p50_ms": round(float(np.percentile(lat, 50)), 3) if lat.size else None,
        "p95_ms": round(float(np.percentile(lat, 95)), 3) if lat.size else None,
        "rps": round(lat.size / cell.wall, 2) if lat.size and cell.wall else None,
        "requests": int(lat.size),
        "rounds": rounds,
        "budget_hit": cell.timeouts > 0,
    }
    if cell.timeouts:
        fields["timeouts"] = cell.timeouts
        fields["lower_bound_ms"] = round(timeout * 1000, 1)
    if cell.errors:
        fields["errors"] = len(cell.errors)
        fields["first_error"] = cell.errors[0][:300]
    return fields


def _report(cell: Cell, where: str, server: Server) -> None:
    """Shout about errors, and timeouts where they are not rdflib-endpoint's budget."""
    if cell.timeouts and not isinstance(server, RdflibServer):
        shout(f"{where}: requests timed out")
    if cell.errors:
        shout(f"{where}: {cell.errors[0]}")


def skipped_rows(size: str, triples: int, server: str, reason: str) -> list[dict]:
    """Lines for a server that was not run at this size, saying why."""
    rows = []
    for query in QUERIES:
        for concurrency in CONCURRENCY:
            row = cell_row(size, triples, server, query, concurrency)
            row.update(p50_ms=None, p95_ms=None, rps=None, requests=0, skipped=reason)
            emit(row)
            rows.append(row)
    return rows


def _speed(row: dict) -> tuple[float | None, bool]:
    """A row's p50 for comparisons, or its lower bound: (ms, is a lower bound)."""
    if row.get("p50_ms") is not None and not row.get("budget_hit"):
        return row["p50_ms"], False
    if row.get("lower_bound_ms") is not None:
        bound = row["lower_bound_ms"]
        return max(bound, row.get("p50_ms") or 0.0), True
    return None, False


def compare(size: str, rows: list[dict]) -> list[dict]:
    """One comparison line per query and concurrency."""
    index = {(r["server"], r["query"], r["concurrency"]): r for r in rows}
    lines = []
    for query in QUERIES:
        for concurrency in CONCURRENCY:
            waitr = index[("waitr", query.name, concurrency)].get("p50_ms")
            oxigraph = index[("oxigraph", query.name, concurrency)].get("p50_ms")
            line = {
                "bench": "sparql_compare",
                "size": size,
                "query": query.name,
                "kind": query.kind,
                "concurrency": concurrency,
                "waitr_over_oxigraph": round(waitr / oxigraph, 2) if waitr and oxigraph else None,
                "target": RATIO_TARGET,
            }
            ratio = line["waitr_over_oxigraph"]
            line["within_target"] = None if ratio is None else ratio <= RATIO_TARGET
            if query.kind in ("aggregate", "join"):
                rdflib, bound = _speed(index[("rdflib-endpoint", query.name, concurrency)])
                if rdflib is not None and waitr and oxigraph:
                    line["rdflib_over_waitr"] = round(rdflib / waitr, 1)
                    line["rdflib_over_oxigraph"] = round(rdflib / oxigraph, 1)
                    line["rdflib_lower_bound"] = bound
                    # The same rdflib figure on both sides: a lower bound compares as well.
                    line["speedup_at_least_oxigraphs"] = rdflib / waitr >= rdflib / oxigraph
                else:
                    line["speedup_at_least_oxigraphs"] = None
            emit(line)
            lines.append(line)
    return lines


# Timeout


def _tree(pid: int) -> list[int]:
    """pid and all its descendants, from /proc/<pid>/task/*/children."""
    found, todo = [], [pid]
    while todo:
        p = todo.pop()
        found.append(p)
        for children in glob.glob(f"/proc/{p}/task/*/children"):
            try:
                with open(children) as f:
                    todo.extend(int(c) for c in f.read().split())
            except OSError:
                continue
    return found


def tree_cpu_s(pid: int) -> float:
    """CPU seconds of a process tree, reaped children included (cutime, cstime)."""
    ticks = 0
    for p in _tree(pid):
        try:
            with open(f"/proc/{p}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        # After the name: state is field 3, so utime (14) .. cstime (17) are 11..14 here.
        ticks += sum(int(x) for x in fields[11:15])
    return ticks / os.sysconf("SC_CLK_TCK")


def bench_timeout(size: str, server: Server) -> dict:
    """A query that cannot finish, with timeout=1: status, answer time, CPU of the tree."""
    pid = server.process.pid
    answer: dict = {}

    def request() -> None:
        with httpx.Client(timeout=60) as client:
            try:
                response = client.post(
                    server.url,
                    params={"timeout": f"{TIMEOUT_S:g}"},
                    content=ENDLESS.encode(),
                    headers={"content-type": "application/sparql-query", "accept": JSON_RESULTS},
                )
                answer.update(status=response.status_code, text=response.text)
            except httpx.HTTPError as exc:
                answer.update(status=None, text=repr(exc))
            answer["at"] = time.perf_counter()

    samples = [(time.perf_counter(), tree_cpu_s(pid))]
    start = samples[0][0]
    deadline = start + TIMEOUT_S
    thread = threading.Thread(target=request)
    thread.start()
    tick = start
    # Long enough after the deadline to see the idle window even if the answer is late.
    while time.perf_counter() < deadline + 3.0 or (thread.is_alive() and tick < start + 60):
        tick += SAMPLE_S
        time.sleep(max(0.0, tick - time.perf_counter()))
        samples.append((time.perf_counter(), tree_cpu_s(pid)))
    thread.join()
    times = np.array([t for t, _ in samples])
    cpu = np.array([c for _, c in samples])
    busy = (times >= start + 0.2) & (times <= deadline)
    cores_before = None
    if busy.sum() >= 2:
        first, last = np.flatnonzero(busy)[[0, -1]]
        cores_before = float((cpu[last] - cpu[first]) / (times[last] - times[first]))
    idle_after_ms = None
    for i in np.flatnonzero(times >= deadline):
        later = np.flatnonzero(times >= times[i] + IDLE_WINDOW_S - 1e-3)
        if not later.size:
            break
        j = later[0]
        if (cpu[j] - cpu[i]) / (times[j] - times[i]) < IDLE_CORES:
            idle_after_ms = float(times[i] - deadline) * 1000
            break
    cores_after = None
    if "at" in answer:
        after_answer = np.flatnonzero(times >= answer["at"] + IDLE_WINDOW_S)
        if after_answer.size >= 2:
            first, last = after_answer[[0, -1]]
            cores_after = float((cpu[last] - cpu[first]) / (times[last] - times[first]))
    try:
        error = json.loads(answer["text"])["error"]
    except (ValueError, KeyError, TypeError):
        error = {"code": None, "message": answer.get("text", "")[:500]}
    with server.client(30) as client:
        after = server.ask(client, QUERIES[0]).status_code
    record = {
        "bench": "sparql_timeout",
        "size": size,
        "server": server.name,
        "query": ENDLESS,
        "timeout_s": TIMEOUT_S,
        "status": answer.get("status"),
        "code": error.get("code"),
        "message": error.get("message"),
        "answer_s": round(answer["at"] - start, 3) if "at" in answer else None,
        "cpu_cores_before_deadline": None if cores_before is None else round(cores_before, 2),
        "idle_after_deadline_ms": None if idle_after_ms is None else round(idle_after_ms),
        "cpu_cores_after_answer": None if cores_after is None else round(cores_after, 3),
        "target_ms": IDLE_TARGET_MS,
        "status_after": after,
    }
    record["met"] = (
        record["status"] == 503
        and bool(record["message"])
        and idle_after_ms is not None
        and idle_after_ms <= IDLE_TARGET_MS
    )
    if not record["met"]:
        shout(f"timeout: {record}")
    emit(record)
    return record


# Run


def bench_floor(size: str, waitr: Server, oxigraph: Server, rounds: int) -> dict:
    """What waitr's HTTP stack costs alone: its /healthz next to the one-triple lookup on both.

    /healthz is a FastAPI route that answers from memory: the floor under every request to the
    service, before any SPARQL. One client, the three request kinds taking turns in rounds.
    """
    lookup = QUERIES[0]
    health = waitr.health_url.rsplit("/", 1)[0] + "/healthz"
    kinds = {
        "waitr_healthz": lambda c: c.get(health),
        "oxigraph_lookup": lambda c: oxigraph.ask(c, lookup),
        "waitr_lookup": lambda c: waitr.ask(c, lookup),
    }
    times: dict[str, list[float]] = {k: [] for k in kinds}
    with httpx.Client(timeout=60) as client:
        for _ in range(rounds):
            for name, send in kinds.items():
                for _ in range(20):
                    send(client)
                for _ in range(500):
                    start = time.perf_counter()
                    send(client).raise_for_status()
                    times[name].append(time.perf_counter() - start)
    p50 = {k: round(float(np.percentile(np.array(v) * 1000, 50)), 3) for k, v in times.items()}
    line = {"bench": "sparql_floor", "size": size, "concurrency": 1}
    line.update({f"{k}_p50_ms": v for k, v in p50.items()})
    line["healthz_over_oxigraph_lookup"] = round(p50["waitr_healthz"] / p50["oxigraph_lookup"], 2)
    emit(line)
    return line


def settle(servers: list[Server], limit_s: float = 300.0) -> float:
    """Wait until no server's process tree uses CPU (RocksDB compacts a store it opens)."""
    start = time.monotonic()
    last = {s.name: tree_cpu_s(s.process.pid) for s in servers}
    while time.monotonic() - start < limit_s:
        time.sleep(1.0)
        now = {s.name: tree_cpu_s(s.process.pid) for s in servers}
        if all(now[n] - last[n] < IDLE_CORES for n in now):
            break
        last = now
    return round(time.monotonic() - start, 1)


def rss_mb(pid: int) -> float | None:
    """Resident memory of one process."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return round(int(line.split()[1]) / 1024, 1)
    except OSError:
        pass
    return None


@dataclass
class Run:
    """What every size adds to the summary."""

    rows: list = field(default_factory=list)
    lines: list = field(default_factory=list)
    agree: bool = True
    notes: list = field(default_factory=list)
    unchecked: list = field(default_factory=list)
    timeout: dict | None = None
    rdflib_restarts: int = 0
    # rdflib-endpoint's parse on the demo: quads per second and bytes per quad.
    rdflib_rate: tuple[float, float] | None = None


def _rdflib_skip(triples: int, args, run: Run) -> str:
    """Why rdflib-endpoint is not started at this size."""
    reason = f"not started: {triples} quads > --rdflib-max-quads {args.rdflib_max_quads}"
    if run.rdflib_rate:
        per_s, per_quad = run.rdflib_rate
        reason += (
            f" (at the demo's rate its parse would take about {triples / per_s / 60:.0f} min "
            f"and {triples * per_quad / 1e9:.0f} GB)"
        )
    return reason + "; raise the limit to include it"


def run_size(size: str, root: Path, args, run: Run) -> None:
    """Prepare, start the servers, check, time, compare one size; stop the servers."""
    data = prepare(size, root)
    triples = data["triples"]
    timeouts = {"waitr": 120.0, "oxigraph": 120.0, "rdflib-endpoint": args.rdflib_timeout}
    with tempfile.TemporaryDirectory(prefix=f"bench-sparql-{size}-") as tmp, ExitStack() as stack:
        scratch = Path(tmp)
        peers: dict[str, Server] = {}
        rdflib_skip = _rdflib_skip(triples, args, run) if triples > args.rdflib_max_quads else None
        if rdflib_skip is None:
            # First: its parse is the longest start, and the others start meanwhile.
            peers["rdflib-endpoint"] = start_rdflib(data["nquads"], scratch)
            stack.callback(peers["rdflib-endpoint"].stop)
        waitr = start_waitr(data["store"], scratch)
        stack.callback(waitr.stop)
        oxigraph = start_oxigraph(data["oxigraph_dir"], scratch)
        stack.callback(oxigraph.stop)
        servers = {"waitr": waitr, "oxigraph": oxigraph, **peers}
        waitr.wait_ready(120)
        oxigraph.wait_ready(120)
        if "rdflib-endpoint" in servers:
            rdflib = servers["rdflib-endpoint"]
            rdflib.wait_ready(3600)
            rdflib.info.update(json.loads(rdflib.process.stdout.readline()))
            rdflib.info["rss_mb"] = rss_mb(rdflib.process.pid)
            if rdflib.info["rss_mb"]:
                run.rdflib_rate = (
                    triples / max(rdflib.info["parse_s"], 1e-3),
                    rdflib.info["rss_mb"] * 1e6 / triples,
                )
        settle_s = settle(list(servers.values()))
        emit(
            {
                "bench": "sparql_setup",
                "size": size,
                "triples": triples,
                "prepare_s": data["prepare_s"],
                "settle_s": settle_s,
                "servers": {n: {"url": s.url, **s.info} for n, s in servers.items()},
                "rdflib_skipped": rdflib_skip,
                "requests": args.requests,
                "cell_seconds": args.cell_seconds,
                "rdflib_timeout_s": args.rdflib_timeout,
            }
        )
        checked = check(size, servers, timeouts)
        run.agree = run.agree and checked["agree"]
        run.notes += checked["notes"]
        run.unchecked += checked["unchecked"]
        # waitr and oxigraph take turns; rdflib-endpoint, restarted after a budget hit, alone.
        rows = time_servers(
            size, triples, [waitr, oxigraph], checked["single"], args, timeouts, args.rounds
        )
        if "rdflib-endpoint" in servers:
            rdflib = [servers["rdflib-endpoint"]]
            rows += time_servers(size, triples, rdflib, checked["single"], args, timeouts, 1)
        if rdflib_skip:
            rows += skipped_rows(size, triples, "rdflib-endpoint", rdflib_skip)
        run.rows += rows
        if "rdflib-endpoint" in servers:
            run.rdflib_restarts += servers["rdflib-endpoint"].info.get("restarts", 0)
        run.lines += compare(size, rows)
        if run.timeout is None:
            run.timeout = bench_timeout(size, waitr)
            bench_floor(size, waitr, oxigraph, args.rounds)


def summary(run: Run, start: float) -> None:
    """Which targets are met, and where not."""
    misses, unmeasured, slower, unknown = [], [], [], []
    for line in run.lines:
        where = f"{line['size']}/{line['query']}/c{line['concurrency']}"
        if line["within_target"] is None:
            unmeasured.append(where)
        elif not line["within_target"]:
            misses.append(f"{where}: {line['waitr_over_oxigraph']}x")
        if "speedup_at_least_oxigraphs" in line:
            if line["speedup_at_least_oxigraphs"] is None:
                unknown.append(where)
            elif not line["speedup_at_least_oxigraphs"]:
                slower.append(
                    f"{where}: {line['rdflib_over_waitr']}x vs {line['rdflib_over_oxigraph']}x"
                )
    problems = [
        f"{r['size']}/{r['server']}/{r['query']}/c{r['concurrency']}"
        for r in run.rows
        if r.get("errors") or (r.get("timeouts") and r["server"] != "rdflib-endpoint")
    ]

    def met(missed: list, not_measured: list) -> bool | None:
        # None: nothing missed, but not every cell could be measured.
        return False if missed else (None if not_measured else True)

    emit(
        {
            "bench": "sparql_summary",
            "within_1_5x_of_oxigraph": {
                "met": met(misses, unmeasured),
                "misses": misses,
                "unmeasured": unmeasured,
            },
            "rdflib_speedup_at_least_oxigraphs": {
                "met": met(slower, unknown),
                "misses": slower,
                "unmeasured": unknown,
            },
            "timeout_503_idle_within_1s": None if run.timeout is None else run.timeout["met"],
            "results_agree": run.agree,
            "result_notes": run.notes,
            "results_unchecked": run.unchecked,
            "cells_with_errors": problems,
            "rdflib_restarts": run.rdflib_restarts,
            "seconds": round(time.perf_counter() - start, 1),
        }
    )


def main() -> None:
    """Parse the arguments and run every size (or serve rdflib-endpoint, for the bench)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few requests, demo size only")
    parser.add_argument("--requests", type=int, help="timed requests per cell (default 2000)")
    parser.add_argument("--sizes", nargs="+", choices=["demo", "x10"], help="default both")
    parser.add_argument("--cell-seconds", type=float, help="time budget of a cell (default 6)")
    parser.add_argument(
        "--rounds",
        type=int,
        default=4,
        help="turns waitr and oxigraph take in each cell (default 4)",
    )
    parser.add_argument(
        "--rdflib-timeout", type=float, help="rdflib-endpoint's budget per request (default 60)"
    )
    parser.add_argument(
        "--rdflib-max-quads",
        type=int,
        default=1_000_000,
        help="start rdflib-endpoint only on graphs up to this size",
    )
    parser.add_argument("--workdir", type=Path, help="keep the built data here and reuse it")
    parser.add_argument(
        "--serve-rdflib", nargs=2, metavar=("NQUADS", "PORT"), help=argparse.SUPPRESS
    )
    args = parser.parse_args()
    if args.serve_rdflib:
        serve_rdflib(args.serve_rdflib[0], int(args.serve_rdflib[1]))
        return
    quick = args.quick
    args.requests = args.requests or (20 if quick else 2000)
    args.cell_seconds = args.cell_seconds or (2.0 if quick else 6.0)
    args.rdflib_timeout = args.rdflib_timeout or (20.0 if quick else 60.0)
    sizes = args.sizes or (["demo"] if quick else ["demo", "x10"])
    start = time.perf_counter()
    run = Run()
    with tempfile.TemporaryDirectory(prefix="bench-sparql-") as tmp:
        root = args.workdir or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        for size in sizes:
            run_size(size, root, args, run)
    summary(run, start)


if __name__ == "__main__":
    main()
