"""The knowledge-graph store: with app.kg.staging and app.kg.remote, all that talks to one."""

import threading
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, TypeAlias

import pyoxigraph as ox

from app.errors import BusyError, InvalidRequestError, NotFoundError, QueryError, StoreError
from app.kg.namespace import BASE_IRI, graph_iri, iri
from app.kg.rehearsal import rehearse
from app.kg.sparql_text import matches_patterns, without_trailing_semicolon
from app.kg.staging import BulkStaging, Staging, recover_journals
from app.kg.terms import integer

if TYPE_CHECKING:
    from app.kg.remote import RemoteStore

# Either store: everything above the store layer works on both.
AnyStore: TypeAlias = "EmbeddedStore | RemoteStore"

ONTOLOGY_DIR = Path(__file__).resolve().parent.parent.parent / "ontology"
XSD = "http://www.w3.org/2001/XMLSchema#"
# The store's own version counter, in graph/meta (waitr:kgVersion is what a plan records).
VERSION_INFO = "http://www.w3.org/2002/07/owl#versionInfo"
# A Graph Store document up to this many triples writes in well under a second (measured: a
# PUT of 20k, 0.22 s): no deadline needed. A larger one is kept to the SPARQL deadline.
HEAVY_WRITE_TRIPLES = 20_000


def to_python(term):
    """A pyoxigraph term as a Python value: IRIs as str, literals by their datatype."""
    if term is None:
        return None
    if isinstance(term, ox.Literal):
        dt = term.datatype.value
        if dt in (XSD + "integer", XSD + "int", XSD + "long"):
            return int(term.value)
        if dt in (XSD + "double", XSD + "float", XSD + "decimal"):
            return float(term.value)
        if dt == XSD + "boolean":
            return term.value in ("true", "1")
        return term.value
    return term.value


def solution_rows(solutions) -> list[dict[str, object]]:
    """SELECT solutions as dicts of Python values (unbound variables left out)."""
    names = [v.value for v in solutions.variables]
    rows = []
    for solution in solutions:
        row = {}
        for name in names:
            value = solution[name]
            if value is not None:
                row[name] = to_python(value)
        rows.append(row)
    return rows


def _lexical(cell: str) -> str | None:
    """The lexical form of one TSV cell: <iri> -> iri, "v"^^<type> -> v, bare numbers as is."""
    if not cell:
        return None
    if cell[0] == "<":
        return cell[1:-1]
    if cell[0] == '"':
        return cell[1 : cell.index('"', 1)]
    return cell


class SharedStore:
    """What both stores do alike: SELECT rows, the version, graph replacement and writes.

    Each store gives its own query(), graphs(), graph_exists(), _update (of text or bytes),
    _replace and _write_lock.
    """

    def select(self, sparql: str, **kwargs) -> list[dict[str, object]]:
        """A SELECT query's rows as dicts of Python values (unbound variables left out)."""
        return solution_rows(self.query(sparql, **kwargs))

    @contextmanager
    def _writing(self, wait_s: float | None):
        """Hold the write lock; with wait_s, refuse (BusyError, a 503) after waiting that long:
        a replacing ingest's commit may hold it for minutes, and a request must not wait."""
        if not self._write_lock.acquire(timeout=-1 if wait_s is None else wait_s):
            raise BusyError(
                f"the store is busy with another write (an ingest's commit, a large update) "
                f"for longer than {wait_s:g} s; try again shortly"
            )
        try:
            yield
        finally:
            self._write_lock.release()

    def version(self) -> int:
        """The graph version: grows on every write that changes data sets or plans."""
        rows = self.select(
            f"SELECT (MAX(?v) AS ?version) WHERE {{ GRAPH <{self.meta_graph}> "
            f"{{ ?s <{VERSION_INFO}> ?v }} }}",
            union_default=False,
        )
        return int(rows[0].get("version", 0)) if rows else 0

    def replace_graphs(
        self,
        graphs: dict[str, Iterable[str]],
        *,
        drop: Iterable[str] = (),
        append: dict[str, Iterable[str]] | None = None,
        patches: Iterable[str] = (),
        bump_version: bool = True,
    ) -> int:
        """Atomically replace named graphs with N-Triples lines, drop others, append to some.

        patches: SPARQL update operations (DELETE WHERE and the like, built from checked
        terms) run first in the same transaction, for small changes to graphs kept otherwise.
        Readers see every graph old or every graph new, never a mix; a failure writes nothing.
        bump_version is off for writes that cannot change planning (plan records).
        Returns the number of quads written.
        """
        with self._write_lock:
            replaced = self._existing(set(graphs) | set(drop))
            if bump_version:
                replaced.add(self.meta_graph)
            lines = _merge(graphs, append or {})
            written = sum(len(v) for v in lines.values())
            if bump_version:
                lines[self.meta_graph] = [self._version_line()]
            patches = list(patches)
            if not replaced - {self.meta_graph} and not patches:
                # Nothing to remove but old versions: the highest version is the one read.
                replaced = set()
            self._replace(sorted(replaced), lines, patches)
            return written

    def _existing(self, graphs: set[str]) -> set[str]:
        """Which of graphs exist, each by an index lookup (listing every graph instead would
        grow with the plans, one graph each)."""
        wanted, found = sorted(graphs), set()
        for start in range(0, len(wanted), 200):
            values = " ".join(f"<{g}>" for g in wanted[start : start + 200])
            rows = self.select(
                f"SELECT ?g WHERE {{ VALUES ?g {{ {values} }} "
                "FILTER EXISTS { GRAPH ?g { } } }",
                union_default=False,
            )
            found.update(row["g"] for row in rows)
        return found

    def staging(self, run_id: str) -> Staging:
        """Where a big write gathers its new graphs before one commit (see app.kg.staging)."""
        return Staging(self)

    def _next_version(self) -> int:
        """A version above the current one; time-based so replicas rarely collide."""
        return max(self.version() + 1, time.time_ns() // 1000)

    def _version_line(self) -> str:
        """The N-Triples line that records a new version in the meta graph."""
        store = iri("store", base=self.base_iri)
        return f"<{store}> <{VERSION_INFO}> {integer(self._next_version())} ."

    def _version_update(self) -> str:
        """SPARQL update operations that replace the version triple."""
        return (
            f"DROP SILENT GRAPH <{self.meta_graph}> ; "
            f"INSERT DATA {{ GRAPH <{self.meta_graph}> {{ {self._version_line()} }} }}"
        )

    def update(
        self, sparql: str, wait_s: float | None = None, timeout_s: float | None = None
    ) -> None:
        """Run a SPARQL update (one transaction) and bump the version.

        wait_s: how long to wait for another write to end (None: as long as it takes).
        timeout_s: the update's deadline (None: none); QueryTimeoutError past it. How it is
        kept is each store's own (_write_within).
        """
        with self._writing(wait_s):
            # On lines of their own: a final comment or ';' of the caller's text must not
            # swallow or break the version operations.
            body = without_trailing_semicolon(sparql)
            self._write_within(
                body + "\n;\n" + self._version_update(),
                timeout_s,
                heavy=matches_patterns(body),
                caller=True,
            )

    def put_graph(
        self,
        graph: str | None,
        data: bytes,
        format: ox.RdfFormat,
        wait_s: float | None = None,
        timeout_s: float | None = None,
    ) -> bool:
        """Replace a graph with an RDF document in one transaction; True if it was created.

        wait_s: how long to wait for another write to end (None: as long as it takes);
        timeout_s: the write's deadline, as for update()."""
        return self._write_graph(graph, data, format, True, wait_s, timeout_s)

    def post_graph(
        self,
        graph: str | None,
        data: bytes,
        format: ox.RdfFormat,
        wait_s: float | None = None,
        timeout_s: float | None = None,
    ) -> bool:
        """Add an RDF document to a graph in one transaction; True if it was created."""
        return self._write_graph(graph, data, format, False, wait_s, timeout_s)

    def delete_graph(self, graph: str | None, wait_s: float | None = None) -> bool:
        """Remove a graph (empty the default graph) and bump the version; False if absent."""
        with self._writing(wait_s):
            if not self.graph_exists(graph):
                return False
            self._update(drop_graph_update(graph) + "\n;\n" + self._version_update())
            return True

    def _write_graph(
        self,
        graph: str | None,
        data: bytes,
        format: ox.RdfFormat,
        replace: bool,
        wait_s: float | None,
        timeout_s: float | None,
    ) -> bool:
        """Parse first (bad RDF writes nothing), then one update with the version bump."""
        ntriples = graph_payload(data, format, graph)
        with self._writing(wait_s):
            created = not self.graph_exists(graph)
            pieces = graph_write_update(graph, ntriples, replace=replace)
            body = [*pieces, b"\n;\n", self._version_update().encode()]
            heavy = ntriples.count(b"\n") > HEAVY_WRITE_TRIPLES
            self._write_within(body, timeout_s, heavy=heavy, caller=False)
            return created


class EmbeddedStore(SharedStore):
    """pyoxigraph's Store on disk (RocksDB) or in memory."""

    def __init__(
        self, path: str | None = None, *, base_iri: str = BASE_IRI, read_only: bool = False
    ) -> None:
        if read_only:
            # Takes no lock: it opens next to the process that writes the store.
            if not path or not (Path(path) / "CURRENT").exists():
                raise StoreError(f"no store at {path}")
        elif path:
            Path(path).mkdir(parents=True, exist_ok=True)
        try:
            if read_only:
                self._store = ox.Store.read_only(path)
            else:
                self._store = ox.Store(path) if path else ox.Store()
        except OSError as exc:
            raise StoreError(f"cannot open the store at {path}: {exc}") from exc
        self.base_iri = base_iri
        self.path = path or None
        self.read_only = read_only
        # Counts this process's writes (every one, plan records included): what snapshots
        # for analyst queries are keyed by.
        self.revision = 0
        self.meta_graph = graph_iri("meta", base=base_iri)
        self._write_lock = threading.Lock()
        self._staging_lock = threading.Lock()
        self.recovered: list[str] = []
        if not read_only:
            # An ingest killed before its commit left graphs that nothing links to: undo it.
            self.recovered = recover_journals(self._store, base_iri)

    def staging(self, run_id: str) -> Staging:
        """New graphs are bulk-loaded ahead of the commit, under a journal."""
        if self.read_only:
            return Staging(self)
        return BulkStaging(self, run_id)

    # Reading

    def query(self, sparql: str, *, union_default: bool = True, **kwargs):
        """Run a SPARQL query on Oxigraph's engine (the union of graphs is the default graph)."""
        try:
            return self._store.query(sparql, use_default_graph_as_union=union_default, **kwargs)
        except SyntaxError as exc:
            raise QueryError(f"SPARQL syntax error: {exc}") from exc
        except OSError as exc:
            raise StoreError(f"query failed: {exc}") from exc

    def select_lexical(self, sparql: str, **kwargs) -> Iterator[list[str | None]]:
        """A SELECT's rows as lexical forms, for queries that bind only IRIs and numbers.

        Oxigraph writes the results as TSV in Rust, which is several times faster than making
        a Python object for every term: this is what pathlet extraction reads.
        """
        body = self.query(sparql, **kwargs).serialize(format=ox.QueryResultsFormat.TSV)
        for line in body.decode("utf-8").splitlines()[1:]:
            yield [_lexical(cell) for cell in line.split("\t")]

    def graphs(self) -> list[str]:
        """IRIs of every named graph."""
        return sorted(g.value for g in self._store.named_graphs() if isinstance(g, ox.NamedNode))

    def __len__(self) -> int:
        return len(self._store)

    # Writing

    def _write_within(
        self, body: str | list[bytes], timeout_s: float | None, *, heavy: bool, caller: bool
    ) -> None:
        """Run an update whose caller holds the write lock, within timeout_s if it is heavy.

        A heavy one (patterns to match, a large document) is first rehearsed on a copy of the
        store that is stopped at the deadline (app.kg.rehearsal): past it, QueryTimeoutError
        and nothing changed. Others are bounded by their size and run at once.
        """
        if timeout_s is not None and heavy:
            rehearse(self, body, timeout_s)
        self._update(body)

    def _replace(
        self, replaced: list[str], lines: dict[str, list[str]], patches: list[str]
    ) -> None:
        """Apply the patches, drop the replaced graphs and write the lines, in one transaction."""
        if not replaced and not patches:
            try:
                self._store.load(_graph_blocks(lines), ox.RdfFormat.TRIG, lenient=True)
            except (SyntaxError, OSError) as exc:
                raise StoreError(f"writing the graphs failed: {exc}") from exc
            self.revision += 1
            return
        operations = [*patches, *(clear_graph_update(g, g in lines) for g in replaced)]
        self._update(f"{' ; '.join(operations)} ; INSERT DATA {{ {_graph_blocks(lines)} }}")

    def load_turtle(self, path: Path, graph: str) -> None:
        """Replace a graph with a Turtle file's content (the ontology into tbox)."""
        text = path.read_text(encoding="utf-8")
        with self._write_lock:
            scratch = ox.Store()
            scratch.load(text, ox.RdfFormat.TURTLE, to_graph=ox.NamedNode(graph))
            lines = [f"{q.subject} {q.predicate} {q.object} ." for q in scratch]
            body = _graph_blocks({graph: lines})
            self._update(f"DROP SILENT GRAPH <{graph}> ; INSERT DATA {{ {body} }}")

    def _update(self, body: str | Iterable[bytes]) -> None:
        """One SPARQL update through Oxigraph, errors mapped to domain errors."""
        sparql = body if isinstance(body, str) else b"".join(body).decode()
        try:
            self._store.update(sparql)
        except SyntaxError as exc:
            raise QueryError(f"SPARQL update syntax error: {exc}") from exc
        except OSError as exc:
            raise StoreError(f"update failed: {exc}") from exc
        self.revision += 1

    # Graph Store Protocol

    def graph_exists(self, graph: str | None) -> bool:
        """True if the named graph exists (None, the default graph, always does)."""
        if graph is None:
            return True
        try:
            return self._store.contains_named_graph(graph_node(graph))
        except OSError as exc:
            raise StoreError(f"reading the graph list failed: {exc}") from exc

    def dump_graph(self, graph: str | None, format: ox.RdfFormat) -> bytes:
        """One graph's triples in an RDF format; NotFoundError if it does not exist."""
        if not self.graph_exists(graph):
            raise NotFoundError(f"graph {graph} does not exist")
        source = graph_node(graph) if graph is not None else ox.DefaultGraph()
        try:
            return self._store.dump(format=format, from_graph=source)
        except OSError as exc:
            raise StoreError(f"reading graph {graph} failed: {exc}") from exc

    def snapshot(self, target: Path) -> str:
        """A read-only copy of the store at target, for other processes; returns its kind.

        On disk: a RocksDB checkpoint (hard links, so cheap), "rocksdb". In memory: an N-Quads
        dump, "nquads".
        """
        try:
            if self.path:
                self._store.backup(str(target))
                return "rocksdb"
            self._store.dump(str(target), ox.RdfFormat.N_QUADS)
            return "nquads"
        except OSError as exc:
            raise StoreError(f"cannot snapshot the store to {target}: {exc}") from exc

    def close(self) -> None:
        """Flush to disk (a read-only store has nothing to flush)."""
        if self.read_only:
            return
        try:
            self._store.flush()
        except OSError:
            pass


def _merge(*maps: dict[str, Iterable[str]]) -> dict[str, list[str]]:
    """Lines of several graph maps, concatenated per graph."""
    merged: dict[str, list[str]] = {}
    for mapping in maps:
        for graph, lines in mapping.items():
            merged.setdefault(graph, []).extend(lines)
    return merged


def clear_graph_update(graph: str, refilled: bool) -> str:
    """The update operation that empties a graph before it is written again, or drops it.

    Oxigraph's DROP GRAPH makes the INSERT DATA that follows it in one update about twice as
    slow (measured: 3.0 s against 1.5 s for 100k triples); DELETE WHERE empties the graph
    without that cost, and the graph's new triples keep it in the store's list of graphs.
    """
    if refilled:
        return f"DELETE WHERE {{ GRAPH <{graph}> {{ ?s ?p ?o }} }}"
    return f"DROP SILENT GRAPH <{graph}>"


def _graph_blocks(graphs: dict[str, list[str]]) -> str:
    """N-Triples lines per graph as GRAPH blocks: the body of INSERT DATA, and valid TriG."""
    return "\n".join(f"GRAPH <{g}> {{\n" + "\n".join(lines) + "\n}" for g, lines in graphs.items())


def graph_node(graph: str) -> ox.NamedNode:
    """A graph IRI as a term; InvalidRequestError if it is not a valid IRI."""
    try:
        return ox.NamedNode(graph)
    except ValueError as exc:
        raise InvalidRequestError(f"graph {graph!r} is not a valid IRI: {exc}") from exc


def graph_payload(data: bytes, format: ox.RdfFormat, graph: str | None) -> bytes:
    """A Graph Store request's RDF document as N-Triples; InvalidRequestError if it is bad."""
    # Relative IRIs resolve against the graph's IRI, as the Graph Store Protocol says.
    base = graph_node(graph).value if graph is not None else None
    try:
        triples = ox.parse(data, format, base_iri=base, without_named_graphs=True)
        return ox.serialize(triples, format=ox.RdfFormat.N_TRIPLES) or b""
    except (SyntaxError, ValueError) as exc:
        raise InvalidRequestError(f"the {format.name} document does not parse: {exc}") from exc


def drop_graph_update(graph: str | None) -> str:
    """The SPARQL operation that removes a named graph or empties the default graph."""
    return "DROP SILENT DEFAULT" if graph is None else f"DROP SILENT GRAPH {graph_node(graph)}"


def graph_write_update(graph: str | None, ntriples: bytes, *, replace: bool) -> list[bytes]:
    """A SPARQL update, in pieces, that writes N-Triples into a graph (replacing it if asked)."""
    head = drop_graph_update(graph) + " ;\n" if replace else ""
    if graph is None:
        return [f"{head}INSERT DATA {{\n".encode(), ntriples, b"\n}"]
    node = graph_node(graph)
    # CREATE makes the graph exist even when the document is empty.
    head += f"CREATE SILENT GRAPH {node} ;\nINSERT DATA {{ GRAPH {node} {{\n"
    return [head.encode(), ntriples, b"\n} }"]


def open_store(
    url: str,
    *,
    base_iri: str = BASE_IRI,
    query_url: str | None = None,
    update_url: str | None = None,
    gsp_url: str | None = None,
) -> "EmbeddedStore | RemoteStore":
    """The store WAITR_STORE_URL names: oxigraph:PATH (on disk), memory:, or http(s)://."""
    if url == "memory:":
        return EmbeddedStore(None, base_iri=base_iri)
    if url.startswith("oxigraph:"):
        return EmbeddedStore(url.removeprefix("oxigraph:"), base_iri=base_iri)
    if url.startswith(("http://", "https://")):
        # Imported here: app.kg.remote builds on this module.
        from app.kg.remote import RemoteStore

        return RemoteStore(
            url, base_iri=base_iri, query_url=query_url, update_url=update_url, gsp_url=gsp_url
        )
    raise InvalidRequestError(
        f"WAITR_STORE_URL {url!r}: expected oxigraph:PATH, memory: or an http(s):// URL"
    )


def open_configured_store(settings):
    """The store the settings name (WAITR_STORE_URL and its endpoints)."""
    return open_store(
        settings.store_url,
        base_iri=settings.base_iri,
        query_url=settings.store_query_url,
        update_url=settings.store_update_url,
        gsp_url=settings.store_gsp_url,
    )
