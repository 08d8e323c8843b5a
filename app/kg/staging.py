"""Big writes in two phases: new graphs loaded ahead, then one small commit.

Oxigraph's transactions hold all they write in memory and write about 35k quads/s here; its
bulk loader writes 135k quads/s in flat memory but is not transactional. An ingest therefore
bulk-loads the graphs it creates (frames, new or rewriting one under a name of the run, and a
new data set's static graph) one by one, and writes the rest (the state that lists the data
set's frames and their graphs, the temporal graph, provenance, the version) in one
transaction: the commit. Until the commit nothing links the new graphs to their data set, so
the service neither lists nor plans on them; the commit switches the links, and only it takes
the store's write lock.

Each graph loaded ahead is first named in the run's journal graph, graph/journal/{run}. A
failed run drops what its journal names at once, and a killed one leaves a journal that the
next writable open of the store finds and undoes (recover_journals): the store is as it was
before the run. The commit rewrites the journal to name the graphs it retires instead (those
of the frames it rewrote, which nothing links to any more); the run then drops them one
transaction each, and the journal last, so a kill in between leaves them to the next open.
"""

import logging
from collections.abc import Iterable
from concurrent.futures import Future, ThreadPoolExecutor

import pyoxigraph as ox

from app.errors import StoreError
from app.kg.namespace import WAITR, graph_iri, iri

log = logging.getLogger(__name__)


def journals_query(base: str) -> str:
    """Every journal graph and the graphs it names (only graphs under graph/journal/ count)."""
    prefix = graph_iri("journal", "", base=base)
    return (
        f"SELECT ?journal ?graph WHERE {{ GRAPH ?journal {{ ?run ?names ?graph }} "
        f"VALUES ?names {{ <{WAITR.createsGraph}> <{WAITR.retiresGraph}> }} "
        f'FILTER(STRSTARTS(STR(?journal), "{prefix}")) }}'
    )


class Staging:
    """Graphs gathered for one commit: what a store without a bulk loader (remote) does."""

    def __init__(self, store) -> None:
        self.store = store
        self.gathered: dict[str, list[str]] = {}
        self.committed = False

    def add(self, graph: str, lines: list[str]) -> None:
        """A graph new to the store, to be written by the commit at the latest."""
        self.gathered[graph] = lines

    def wait(self) -> None:
        """Nothing is loaded ahead: there is nothing to wait for."""

    def commit(
        self,
        graphs: dict[str, Iterable[str]],
        *,
        retire: Iterable[str] = (),
        append: dict[str, Iterable[str]] | None = None,
        patches: Iterable[str] = (),
    ) -> int:
        """Write graphs (and what was added) and drop those retired in one transaction;
        returns the quads written."""
        written = self.store.replace_graphs(
            {**self.gathered, **graphs}, drop=retire, append=append, patches=patches
        )
        self.committed = True
        return written

    def rollback(self) -> None:
        """Forget what was added (nothing of it reached the store)."""
        self.gathered.clear()

    def __enter__(self) -> "Staging":
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if not self.committed:
            self.rollback()


class BulkStaging(Staging):
    """Graphs bulk-loaded into an embedded store ahead of the commit, under a journal.

    Loading runs on a thread of its own, one graph at a time, so that the caller builds the
    next graph while Oxigraph (which releases the GIL) loads this one.
    """

    def __init__(self, store, run_id: str) -> None:
        super().__init__(store)
        # One run at a time per store: a journal found now is one whose rollback failed, and
        # it must go before this run reuses any graph it names.
        store._staging_lock.acquire()
        try:
            # Not under the write lock, which only the commit takes: what a journal names is
            # linked from nothing, and the staging lock keeps other runs out.
            if recover_journals(store._store, store.base_iri):
                store.revision += 1
        except BaseException:
            store._staging_lock.release()
            raise
        self.journal = graph_iri("journal", run_id, base=store.base_iri)
        self.run = iri("ingest", run_id, base=store.base_iri)
        self.loaded = 0
        self._loader = ThreadPoolExecutor(1, thread_name_prefix="bulk-load")
        self._pending: Future | None = None

    def add(self, graph: str, lines: list[str]) -> None:
        """Start loading a graph new to the store (after the one before it is loaded)."""
        self.wait()
        body = ("\n".join(lines) + "\n").encode()
        self._pending = self._loader.submit(self._load, graph, body)

    def _load(self, graph: str, body: bytes) -> None:
        """Name the graph in the journal, then bulk-load it."""
        raw = self.store._store
        try:
            raw.update(
                f"INSERT DATA {{ GRAPH <{self.journal}> {{ "
                f"<{self.run}> <{WAITR.createsGraph}> <{graph}> }} }}"
            )
            # lenient: no IRI check, 15% faster. The lines are the ingest's own, built from
            # checked names and numbers; a malformed line still fails the parse.
            raw.bulk_load(body, ox.RdfFormat.N_TRIPLES, to_graph=ox.NamedNode(graph), lenient=True)
        except (SyntaxError, OSError, ValueError) as exc:
            raise StoreError(f"loading graph {graph} failed: {exc}") from exc
        self.loaded += 1

    def wait(self) -> None:
        """Wait until every graph added so far is loaded; a loading error is raised here."""
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def commit(self, graphs, *, retire=(), append=None, patches=()) -> int:
        """Write the rest in one transaction that turns the journal into the list of graphs
        retired; then drop those, one transaction each, and the journal."""
        self.wait()
        self._loader.shutdown()
        retire = list(retire)
        try:
            if not self.loaded and not retire:
                return super().commit(graphs, append=append, patches=patches)
            retiring = [f"<{self.run}> <{WAITR.retiresGraph}> <{graph}> ." for graph in retire]
            # Listed, the journal is rewritten (or dropped, with nothing to retire).
            journal = {self.journal: retiring} if retiring else {}
            written = self.store.replace_graphs(
                {**graphs, **journal},
                drop=[] if retiring else [self.journal],
                append=append,
                patches=patches,
            )
            self.committed = True
            if retiring:
                self._retire(retire)
            return written
        finally:
            if self.committed:
                self.store._staging_lock.release()

    def _retire(self, graphs: list[str]) -> None:
        """Drop retired graphs, each under the write lock for as long as it takes, then the
        journal; readers go through the links the commit switched, so none reads them now."""
        raw = self.store._store
        try:
            for graph in [*graphs, self.journal]:
                with self.store._write_lock:
                    raw.update(f"DROP SILENT GRAPH <{graph}>")
                    self.store.revision += 1
        except OSError:
            # Committed all the same: the journal stays, and the next run or open drops them.
            log.exception("dropping the graphs ingest run %s retired failed", self.journal)

    def rollback(self) -> None:
        """Drop every graph the journal names, and the journal."""
        try:
            self.wait()
        except Exception:  # noqa: BLE001 - the run is failing already; its error is raised
            pass
        self._loader.shutdown()
        try:
            recover_journals(self.store._store, self.store.base_iri, only=self.journal)
            # Analyst snapshots are keyed by the revision: none may keep the dropped graphs.
            self.store.revision += 1
        finally:
            self.store._staging_lock.release()

    def __exit__(self, kind, exc, tb) -> None:
        if self.committed:
            return
        try:
            self.rollback()
        except Exception:
            if exc is None:
                raise
            # The run's own error is what its user must see; the journal stays, and the next
            # run or writable open of the store undoes it.
            log.exception("undoing ingest run %s failed", self.journal)


def recover_journals(raw: ox.Store, base: str, only: str | None = None) -> list[str]:
    """Drop the graphs of ingests that never committed, and their journals; returns journals.

    raw is an open pyoxigraph Store; only limits the work to one journal.
    """
    journals: dict[str, list[str]] = {}
    for row in raw.query(journals_query(base)):
        journals.setdefault(row["journal"].value, []).append(row["graph"].value)
    if only is not None:
        journals = {j: g for j, g in journals.items() if j == only}
    if not journals:
        return []
    try:
        # One graph per transaction, each a few MB of deletes rather than all at once; a
        # graph nothing links to can go in any order, and the journal goes last, so a kill
        # during this leaves a journal that still names what is left.
        for journal, graphs in journals.items():
            for graph in graphs:
                raw.update(f"DROP SILENT GRAPH <{graph}>")
            raw.update(f"DROP SILENT GRAPH <{journal}>")
    except OSError as exc:
        raise StoreError(f"undoing an unfinished ingest failed: {exc}") from exc
    return sorted(journals)
