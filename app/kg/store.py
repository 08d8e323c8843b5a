"""The knowledge-graph store: the only module that talks to a store (embedded Oxigraph)."""

import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

import pyoxigraph as ox

from app.errors import InvalidRequestError, QueryError, StoreError
from app.kg.namespace import BASE_IRI, graph_iri, iri
from app.kg.terms import integer

ONTOLOGY_DIR = Path(__file__).resolve().parent.parent.parent / "ontology"
XSD = "http://www.w3.org/2001/XMLSchema#"
# The store's own version counter, in graph/meta (waitr:kgVersion is what a plan records).
VERSION_INFO = "http://www.w3.org/2002/07/owl#versionInfo"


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


def _lexical(cell: str) -> str | None:
    """The lexical form of one TSV cell: <iri> -> iri, "v"^^<type> -> v, bare numbers as is."""
    if not cell:
        return None
    if cell[0] == "<":
        return cell[1:-1]
    if cell[0] == '"':
        return cell[1 : cell.index('"', 1)]
    return cell


class EmbeddedStore:
    """pyoxigraph's Store on disk (RocksDB) or in memory."""

    def __init__(self, path: str | None = None, *, base_iri: str = BASE_IRI) -> None:
        if path:
            Path(path).mkdir(parents=True, exist_ok=True)
        try:
            self._store = ox.Store(path) if path else ox.Store()
        except OSError as exc:
            raise StoreError(f"cannot open the store at {path}: {exc}") from exc
        self.base_iri = base_iri
        self.meta_graph = graph_iri("meta", base=base_iri)
        self._write_lock = threading.Lock()

    # Reading

    def query(self, sparql: str, *, union_default: bool = True, **kwargs):
        """Run a SPARQL query on Oxigraph's engine (the union of graphs is the default graph)."""
        try:
            return self._store.query(sparql, use_default_graph_as_union=union_default, **kwargs)
        except SyntaxError as exc:
            raise QueryError(f"SPARQL syntax error: {exc}") from exc
        except OSError as exc:
            raise StoreError(f"query failed: {exc}") from exc

    def select(self, sparql: str, **kwargs) -> list[dict[str, object]]:
        """A SELECT query's rows as dicts of Python values (unbound variables left out)."""
        solutions = self.query(sparql, **kwargs)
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

    def version(self) -> int:
        """The graph version: grows on every write that changes data sets or plans."""
        rows = self.select(
            f"SELECT (MAX(?v) AS ?version) WHERE {{ GRAPH <{self.meta_graph}> "
            f"{{ ?s <{VERSION_INFO}> ?v }} }}",
            union_default=False,
        )
        return int(rows[0].get("version", 0)) if rows else 0

    def __len__(self) -> int:
        return len(self._store)

    # Writing

    def update(self, sparql: str) -> None:
        """Run a SPARQL update (one transaction) and bump the version."""
        with self._write_lock:
            self._update(sparql + " ; " + self._version_update())

    def replace_graphs(
        self,
        graphs: dict[str, Iterable[str]],
        *,
        drop: Iterable[str] = (),
        append: dict[str, Iterable[str]] | None = None,
        bump_version: bool = True,
    ) -> int:
        """Atomically replace named graphs with N-Triples lines, drop others, append to some.

        Readers see every graph old or every graph new, never a mix; a failure writes nothing.
        bump_version is off for writes that cannot change planning (plan records).
        Returns the number of quads written.
        """
        with self._write_lock:
            existing = set(self.graphs())
            replaced = (set(graphs) | set(drop)) & existing
            if bump_version:
                replaced.add(self.meta_graph)
            lines = _merge(graphs, append or {})
            written = sum(len(v) for v in lines.values())
            if bump_version:
                lines[self.meta_graph] = [self._version_line()]
            if not replaced - {self.meta_graph}:
                # Nothing to remove but old versions (MAX wins): one transactional load.
                try:
                    self._store.load(_graph_blocks(lines), ox.RdfFormat.TRIG, lenient=True)
                except (SyntaxError, OSError) as exc:
                    raise StoreError(f"writing the graphs failed: {exc}") from exc
                return written
            drops = " ; ".join(f"DROP SILENT GRAPH <{g}>" for g in sorted(replaced))
            self._update(f"{drops} ; INSERT DATA {{ {_graph_blocks(lines)} }}")
            return written

    def load_turtle(self, path: Path, graph: str) -> None:
        """Replace a graph with a Turtle file's content (the ontology into tbox)."""
        text = path.read_text(encoding="utf-8")
        with self._write_lock:
            scratch = ox.Store()
            scratch.load(text, ox.RdfFormat.TURTLE, to_graph=ox.NamedNode(graph))
            lines = [f"{q.subject} {q.predicate} {q.object} ." for q in scratch]
            body = _graph_blocks({graph: lines})
            self._update(f"DROP SILENT GRAPH <{graph}> ; INSERT DATA {{ {body} }}")

    def _update(self, sparql: str) -> None:
        """One SPARQL update through Oxigraph, errors mapped to domain errors."""
        try:
            self._store.update(sparql)
        except SyntaxError as exc:
            raise QueryError(f"SPARQL update syntax error: {exc}") from exc
        except OSError as exc:
            raise StoreError(f"update failed: {exc}") from exc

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

    def close(self) -> None:
        """Flush to disk."""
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


def _graph_blocks(graphs: dict[str, list[str]]) -> str:
    """N-Triples lines per graph as GRAPH blocks: the body of INSERT DATA, and valid TriG."""
    return "\n".join(f"GRAPH <{g}> {{\n" + "\n".join(lines) + "\n}" for g, lines in graphs.items())


def open_store(url: str, *, base_iri: str = BASE_IRI) -> EmbeddedStore:
    """The store WAITR_STORE_URL names: oxigraph:PATH (on disk) or memory:."""
    if url == "memory:":
        return EmbeddedStore(None, base_iri=base_iri)
    if url.startswith("oxigraph:"):
        return EmbeddedStore(url.removeprefix("oxigraph:"), base_iri=base_iri)
    if url.startswith(("http://", "https://")):
        raise InvalidRequestError(
            "WAITR_STORE_URL: remote SPARQL stores are not available in this version; "
            "use oxigraph:PATH or memory:"
        )
    raise InvalidRequestError(f"WAITR_STORE_URL {url!r}: expected oxigraph:PATH or memory:")
