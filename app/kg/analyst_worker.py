"""An analyst-query worker process: runs one query at a time on a read-only store snapshot.

It lives in its own process so that a query past its deadline can be stopped by killing the
process (Oxigraph's Python API cannot cancel a running query) and so that analysts' CPU never
holds the service's interpreter. Only the standard library and pyoxigraph are imported here:
workers start fast and stay small.

Results are written by Oxigraph's writers into a spool: memory up to SPOOL_MEMORY_BYTES, then a
file in the spool folder that the parent streams to the client and deletes. Solutions are first
written as TSV, which counts rows exactly (one line per row), and converted to the asked format
by Oxigraph's parser and writer, so the row limit is known before a byte goes out.
"""

import os
import pickle
import struct
import sys
import tempfile

import pyoxigraph as ox

SPOOL_MEMORY_BYTES = 1 << 20
HEAD = struct.Struct("<Q")  # the length of each message on the pipes
RESULT_FORMATS = {
    "json": ox.QueryResultsFormat.JSON,
    "xml": ox.QueryResultsFormat.XML,
    "csv": ox.QueryResultsFormat.CSV,
    "tsv": ox.QueryResultsFormat.TSV,
}
GRAPH_FORMATS = {
    "turtle": ox.RdfFormat.TURTLE,
    "ntriples": ox.RdfFormat.N_TRIPLES,
    "xml": ox.RdfFormat.RDF_XML,
    "jsonld": ox.RdfFormat.JSON_LD,
}


class TooManyRows(Exception):
    """The result passed the row limit."""


class Spool:
    """A write-only byte sink kept in memory while small, then in a file of the spool folder."""

    def __init__(self, folder: str) -> None:
        self.folder = folder
        self.chunks: list[bytes] = []
        self.size = 0
        self.file = None
        self.path: str | None = None

    def write(self, data: bytes) -> int:
        """Append bytes (the writers call this)."""
        data = bytes(data)
        if self.file is None and self.size + len(data) > SPOOL_MEMORY_BYTES:
            fd, self.path = tempfile.mkstemp(prefix="sparql-", suffix=".out", dir=self.folder)
            self.file = os.fdopen(fd, "wb")
            self.file.writelines(self.chunks)
            self.chunks = []
        if self.file is None:
            self.chunks.append(data)
        else:
            self.file.write(data)
        self.size += len(data)
        return len(data)

    def flush(self) -> None:
        """Nothing to do until the end (the writers call this)."""

    def result(self) -> tuple[str, bytes | str]:
        """("bytes", content) when small, else ("file", path)."""
        if self.file is None:
            return "bytes", b"".join(self.chunks)
        self.file.close()
        return "file", self.path

    def reader(self) -> dict:
        """Keyword arguments of Oxigraph's parsers that read the content back."""
        if self.file is None:
            return {"input": b"".join(self.chunks)}
        self.file.close()
        return {"path": self.path}

    def discard(self) -> None:
        """Remove the spool file, if any (again: nothing)."""
        if self.file is not None:
            self.file.close()
            if os.path.exists(self.path):
                os.unlink(self.path)


class RowCounter(Spool):
    """A TSV spool that counts rows and stops the writer past the limit."""

    def __init__(self, folder: str, max_rows: int) -> None:
        super().__init__(folder)
        self.max_rows = max_rows
        self.lines = 0

    def write(self, data: bytes) -> int:
        """Append and count lines (the first is the header)."""
        self.lines += bytes(data).count(b"\n")
        if self.lines - 1 > self.max_rows:
            raise TooManyRows()
        return super().write(data)

    @property
    def rows(self) -> int:
        """Rows written so far."""
        return max(0, self.lines - 1)


def _open(snapshot: str, kind: str):
    if kind == "rocksdb":
        return ox.Store.read_only(snapshot)
    store = ox.Store()
    store.load(path=snapshot, format=ox.RdfFormat.N_QUADS)
    return store


def _graphs(names):
    return None if names is None else [ox.NamedNode(g) for g in names]


def _counted(triples, max_rows: int, seen: list[int]):
    for triple in triples:
        seen[0] += 1
        if seen[0] > max_rows:
            raise TooManyRows()
        yield triple


def write_graph(triples, fmt: str, max_rows: int, folder: str) -> tuple[Spool, int]:
    """Triples in the named RDF format, counted against the row limit."""
    spool, seen = Spool(folder), [0]
    try:
        ox.serialize(_counted(triples, max_rows, seen), spool, format=GRAPH_FORMATS[fmt])
    except BaseException:
        spool.discard()
        raise
    return spool, seen[0]


def from_tsv(counter: RowCounter, fmt: str, folder: str) -> Spool:
    """Counted TSV solutions in the named results format (the TSV itself for "tsv")."""
    if fmt == "tsv":
        return counter
    spool = Spool(folder)
    try:
        parsed = ox.parse_query_results(**counter.reader(), format=ox.QueryResultsFormat.TSV)
        parsed.serialize(spool, format=RESULT_FORMATS[fmt])
    except BaseException:
        spool.discard()
        raise
    finally:
        counter.discard()
    return spool


def run(store, job: dict, folder: str) -> tuple:
    """Run one job; ("ok", kind, payload, rows) or ("error", code, message)."""
    options = {"use_default_graph_as_union": job["union"]}
    if job.get("default_graphs") is not None:
        options = {"default_graph": _graphs(job["default_graphs"])}
    if job.get("named_graphs") is not None:
        options["named_graphs"] = _graphs(job["named_graphs"])
    max_rows = job["max_rows"]
    try:
        results = store.query(job["query"], **options)
        if isinstance(results, ox.QueryBoolean):
            spool = Spool(folder)
            results.serialize(spool, format=RESULT_FORMATS[job["format"]])
            return ("ok", *spool.result(), 1)
        if isinstance(results, ox.QueryTriples):
            spool, rows = write_graph(results, job["format"], max_rows, folder)
            return ("ok", *spool.result(), rows)
        counter = RowCounter(folder, max_rows)
        try:
            results.serialize(counter, format=ox.QueryResultsFormat.TSV)
        except (OSError, ValueError, RuntimeError):
            counter.discard()
            if counter.lines - 1 > max_rows:
                raise TooManyRows() from None
            raise
        return ("ok", *from_tsv(counter, job["format"], folder).result(), counter.rows)
    except TooManyRows:
        return ("error", "too_many_rows", f"the result has more than {max_rows} rows")
    except SyntaxError as exc:
        return ("error", "syntax", f"SPARQL syntax error: {exc}")
    except (OSError, ValueError, RuntimeError) as exc:
        return ("error", "failed", f"the query failed while running: {exc}")


def frame(message) -> bytes:
    """One message as bytes: its pickle, prefixed by the pickle's length."""
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    return HEAD.pack(len(data)) + data


def send(stream, message) -> None:
    """Write one framed message."""
    stream.write(frame(message))
    stream.flush()


def receive(stream):
    """Read one message written by send; EOFError when the other side has gone."""
    head = stream.read(HEAD.size)
    if len(head) < HEAD.size:
        raise EOFError
    (size,) = HEAD.unpack(head)
    data = stream.read(size)
    if len(data) < size:
        raise EOFError
    return pickle.loads(data)


def serve(inbox, outbox, folder: str) -> None:
    """Answer jobs from the parent until it closes the pipe."""
    store, opened = None, None
    while True:
        try:
            job = receive(inbox)
        except EOFError:
            return
        try:
            if job["snapshot"] != opened:
                store, opened = None, None
                store = _open(job["snapshot"], job["snapshot_kind"])
                opened = job["snapshot"]
            answer = run(store, job, folder)
        except (OSError, ValueError, SyntaxError) as exc:
            answer = ("error", "failed", f"the query could not run: {exc}")
        send(outbox, answer)


def die_with_parent(parent: int) -> None:
    """Have Linux kill this worker as soon as the service that started it dies.

    Without it a worker deep in a long query would run on, orphaned, until the query ended.
    """
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:
        # The service died before the request above took effect.
        os._exit(1)


if __name__ == "__main__":
    if len(sys.argv) > 2:
        die_with_parent(int(sys.argv[2]))
    serve(sys.stdin.buffer, sys.stdout.buffer, sys.argv[1])
