"""What both stores share: the SharedStore base, SELECT rows as Python values, and the
SPARQL text of graph writes (app.kg.store is the embedded store, app.kg.remote the remote one).
"""

import time
from collections.abc import Iterable
from contextlib import contextmanager

import pyoxigraph as ox

from app.errors import BusyError, InvalidRequestError
from app.kg.namespace import iri
from app.kg.sparql_text import matches_patterns, without_trailing_semicolon
from app.kg.staging import Staging
from app.kg.terms import integer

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


def lexical(cell: str) -> str | None:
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
