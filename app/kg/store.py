"""The embedded knowledge-graph store (pyoxigraph on disk or in memory); with app.kg.staging,
app.kg.remote and app.kg.shared_store, all that talks to a store."""

import threading
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, TypeAlias

import pyoxigraph as ox

from app.errors import NotFoundError, QueryError, StoreError
from app.kg.namespace import BASE_IRI, graph_iri
from app.kg.rehearsal import rehearse
from app.kg.shared_store import SharedStore, clear_graph_update, graph_node, lexical
from app.kg.staging import BulkStaging, Staging, recover_journals

if TYPE_CHECKING:
    from app.kg.remote import RemoteStore

# Either store: everything above the store layer works on both.
AnyStore: TypeAlias = "EmbeddedStore | RemoteStore"

ONTOLOGY_DIR = Path(__file__).resolve().parent.parent.parent / "ontology"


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
            yield [lexical(cell) for cell in line.split("\t")]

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


def _graph_blocks(graphs: dict[str, list[str]]) -> str:
    """N-Triples lines per graph as GRAPH blocks: the body of INSERT DATA, and valid TriG."""
    return "\n".join(f"GRAPH <{g}> {{\n" + "\n".join(lines) + "\n}" for g, lines in graphs.items())
